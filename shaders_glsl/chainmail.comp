#version 460
// One pass of the parallel, inverted ChainMail rule (stage 2). Reads image `src` (the previous
// pass) and writes image `dst`; the images swap after each pass with a barrier (chainmail.rs).
//
// An element that is neither pinned nor fixed and has a neighbour that moved in the previous pass
// (pinned neighbours count as just moved) intersects the boxes all six neighbours allow, clamps
// into that box per axis, and on an empty axis takes the bound farther from where it was when this
// deformation began (its rest position, for a first deformation): the larger displacement wins.
// The first time an element moves in a deformation it saves that start into `start`. Corrections
// of at most eps * h are dropped: the element keeps its old texel bit for bit and does not count.
#include "common.glsl"
#include "pass_state.glsl"

layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(set = 0, binding = 0, rgba32f) uniform readonly image3D src;
layout(set = 0, binding = 1, rgba32f) uniform writeonly image3D dst;
#define MATERIAL_INDEX_BINDING 2
#define MATERIAL_TABLE_BINDING 5
#include "tissue.glsl"
layout(set = 0, binding = 3, std430) coherent buffer State { PassState s; };
layout(set = 0, binding = 4, rgba32f) uniform image3D start;

layout(push_constant) uniform Push {
    ivec4 dims;   // xyz = grid dims
    vec4 h;       // xyz = rest spacing, w = eps (relative to h)
} pc;

shared uint g_moved;
shared uint g_max_move;
shared uint g_min[3];
shared uint g_max[3];

void main() {
    if (gl_LocalInvocationIndex == 0) {
        g_moved = 0;
        g_max_move = 0;
        g_min[0] = 0xffffffffu; g_min[1] = 0xffffffffu; g_min[2] = 0xffffffffu;
        g_max[0] = 0u; g_max[1] = 0u; g_max[2] = 0u;
    }
    barrier();

    uint pass = s.pass;
    uvec3 rmin = uvec3(s.region_min_x, s.region_min_y, s.region_min_z);
    uvec3 rmax = uvec3(s.region_max_x, s.region_max_y, s.region_max_z);
    uvec3 eu = rmin + gl_GlobalInvocationID;
    bool inside = all(lessThan(eu, rmax));
    bool moved = false;
    float move_h = 0.0;
    if (inside) {
        ivec3 e = ivec3(eu);
        vec4 old = imageLoad(src, e);
        uint flags = floatBitsToUint(old.w);
        vec4 outv = old;
        if ((flags & HELD_BITS) == 0u) {
            vec4 n_tex[6];
            bool awake = false;
            for (int k = 0; k < 6; k++) {
                ivec3 n = e + (((k & 1) == 0) ? -AXIS_STEP[k >> 1] : AXIS_STEP[k >> 1]);
                bool exists = all(greaterThanEqual(n, ivec3(0))) && all(lessThan(n, pc.dims.xyz));
                n_tex[k] = exists ? imageLoad(src, n) : vec4(0.0, 0.0, 0.0, uintBitsToFloat(0xffffffffu));
                uint nf = floatBitsToUint(n_tex[k].w);
                if (exists) {
                    uint np = nf & PASS_MASK;
                    awake = awake || ((nf & PINNED_BIT) != 0u) || (np != 0u && np + 1u == pass);
                }
            }
            if (awake) {
                vec3 ce = coeff_at(e);
                vec3 lo = vec3(-uintBitsToFloat(0x7f800000u));
                vec3 hi = vec3(uintBitsToFloat(0x7f800000u));
                for (int k = 0; k < 6; k++) {
                    int axis = k >> 1;
                    int dir = ((k & 1) == 0) ? -1 : 1;
                    ivec3 n = e + dir * AXIS_STEP[axis];
                    if (any(lessThan(n, ivec3(0))) || any(greaterThanEqual(n, pc.dims.xyz))) continue;
                    vec3 link = link_coefficients(ce, coeff_at(n));
                    for (int c = 0; c < 3; c++) {
                        vec2 b = allowed_offset(link, axis, dir, c, pc.h[axis]);
                        precise float l = n_tex[k][c] + b.x;
                        precise float u = n_tex[k][c] + b.y;
                        lo[c] = max(lo[c], l);
                        hi[c] = min(hi[c], u);
                    }
                }
                vec3 d = old.xyz;
                uint own = flags & PASS_MASK;
                bool moved_before = own != 0u && own >= s.first_pass;
                vec3 d0 = moved_before ? imageLoad(start, e).xyz : d;
                vec3 nd;
                for (int c = 0; c < 3; c++) {
                    if (lo[c] <= hi[c]) {
                        nd[c] = min(max(d[c], lo[c]), hi[c]);
                    } else {
                        precise float dl = abs(lo[c] - d0[c]);
                        precise float dh = abs(hi[c] - d0[c]);
                        nd[c] = dl >= dh ? lo[c] : hi[c];
                    }
                }
                precise vec3 delta = abs(nd - d);
                precise vec3 tol = pc.h.w * pc.h.xyz;
                if (any(greaterThan(delta, tol))) {
                    moved = true;
                    if (!moved_before) imageStore(start, e, vec4(d, 0.0));
                    precise vec3 rel = delta / pc.h.xyz;
                    move_h = max(rel.x, max(rel.y, rel.z));
                    outv = vec4(nd, uintBitsToFloat((flags & HELD_BITS) | (pass & PASS_MASK)));
                }
            }
        }
        imageStore(dst, e, outv);
    }

    if (moved) {
        atomicAdd(g_moved, 1u);
        atomicMax(g_max_move, MOVE_BITS(move_h));
        atomicMin(g_min[0], eu.x); atomicMin(g_min[1], eu.y); atomicMin(g_min[2], eu.z);
        atomicMax(g_max[0], eu.x); atomicMax(g_max[1], eu.y); atomicMax(g_max[2], eu.z);
    }
    barrier();
    if (gl_LocalInvocationIndex == 0 && g_moved > 0u) {
        atomicAdd(s.moved, g_moved);
        atomicMax(s.max_move_bits, g_max_move);
        atomicMin(s.bbox_min_x, g_min[0]); atomicMin(s.bbox_min_y, g_min[1]); atomicMin(s.bbox_min_z, g_min[2]);
        atomicMax(s.bbox_max_x, g_max[0]); atomicMax(s.bbox_max_y, g_max[1]); atomicMax(s.bbox_max_z, g_max[2]);
    }
}
