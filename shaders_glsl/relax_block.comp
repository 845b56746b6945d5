#version 460
#extension GL_EXT_control_flow_attributes : require
// variants: BRICKED BRICKED+RED_BLACK
// One pass of relaxation in blocks (stage 3; CPU twin: src/reference/relax_block.rs). One
// workgroup per 8³ block that meets the active region (dense) or per 8³ block of a resident
// brick there (BRICKED; a 16³ brick has eight). The blocks are coloured like a checkerboard,
// (bx + by + bz) & 1; pass p of a run (from 0) relaxes the blocks of colour p & 1, and the
// others return at once. A relaxing block reads itself and its face halo into shared memory
// and runs red-black sweeps over its elements (all of them, in the region or not): sweep t
// applies the rule of relax_rule.glsl (as relax.comp) to the elements whose x + y + z has the
// parity of t, in place, between barriers, until two sweeps in a row move nothing or the cap
// (`pc.dims.w >> 2`, at least 2) ran. Pinned and fixed elements stay; moves of at most eps * h
// are dropped; flags are kept.
//
// Every element moves while its six neighbours stay: inside the block they have the other
// element colour, across a face they lie in a block of the other block colour, which does not
// run in this pass. So a constrained pass keeps every link that held when it began. For the
// same reason no workgroup reads an element that another one writes, so a block writes the
// elements that moved to both images (`src` too): the images agree after every pass, and the
// blocks that do not run need not copy anything.
//
// RED_BLACK (a variant, the red-black schedule on bricked grids): the pass of relax.comp in
// tiles. Every block that meets the region runs (no block colours), one sweep of the element
// colour (x + y + z) & 1 == pass & 1, over the elements of the region only; its neighbours have
// the other colour and do not move in this pass, so the result is relax.comp's, element for
// element, and so are the counts (the region's elements processed, those that moved).
//
// Shared memory: 10³ elements of displacement (3 floats) and a word of facts, one uvec4 each
// (16,000 bytes), and counters (60): 16,060 bytes, under the 16 KiB every Vulkan device has.
// The coefficients come from tissue.glsl's uniform block.
#include "common.glsl"
#ifdef BRICKED
#define MATERIAL_COEFF_BINDING 9
#else
#define MATERIAL_COEFF_BINDING 5
#endif
#include "pass_state.glsl"

layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

// Read and written (see above); both images agree on entry to a pass.
layout(set = 0, binding = 0, rgba32f) uniform image3D src;
layout(set = 0, binding = 1, rgba32f) uniform writeonly image3D dst;
layout(set = 0, binding = 2, std430) coherent buffer State { PassState s; };
#ifdef BRICKED
#define PAGE_BINDING 5
#define BRICKS_BINDING 6
#include "bricks.glsl"
#define MATERIAL_ATLAS_BINDING 7
#define TISSUE_VOLUME_BINDING 8
#endif
#define MATERIAL_INDEX_BINDING 3
#define MATERIAL_TABLE_BINDING 4
#include "tissue.glsl"
#include "grid_io.glsl"
#include "relax_rule.glsl"
GRID_LOADER(load_src, src)

layout(push_constant) uniform Push {
    ivec4 dims;   // xyz = grid dims, w = rule (0 median, 1 gibson) | 2 if constrained | sweeps << 2
    vec4 h;       // xyz = rest spacing, w = eps (relative to h)
    vec4 band;    // x = Gibson equilibrium band (units of h)
} pc;

const int B = 8;             // block side (RELAX_BLOCK)
const int S = B + 2;         // with the halo
const uint NS = uint(S * S * S);
const uint NB = uint(B * B * B);
const uint PER = NB / 64u;   // block elements per invocation (64 invocations: check_workgroup)

// The facts word of a shared element.
const uint MAT_MASK = 0xffffu;   // material index
const uint EXISTS = 1u << 16;    // inside the grid (corners and edges of the halo are not read)
const uint HELD = 1u << 17;      // pinned or fixed: never moves
const uint MOVED = 1u << 18;     // moved in a sweep of this pass

// An element: xyz = its displacement's float bits, w = its facts word. One 16-byte word, so
// that a neighbour is one shared load (on lavapipe each shared access is a loop over the
// subgroup's lanes: four arrays were four; docs/PERFORMANCE.md, "Bricked passes: one request
// per workgroup").
shared uvec4 sd[NS];
shared uint g_eval[3];
shared uint g_mov[3];
shared uint g_max_move;
shared uint g_min[3];
shared uint g_max[3];
shared uint g_processed;
shared uint g_requests;  // BRICKED: brick_faces bits of the moved elements (request_faces)

#ifdef RED_BLACK
const bool red_black = true;
#else
const bool red_black = false;
#endif

bool in_region(ivec3 e, ivec3 rmin, ivec3 rmax) { return all(greaterThanEqual(e, rmin)) && all(lessThan(e, rmax)); }

int sidx(ivec3 l) { return (l.x + 1) + S * ((l.y + 1) + S * (l.z + 1)); }

const int NSTEP[6] = int[6](-1, 1, -S, S, -S * S, S * S);

// The coefficients of a shared element's material: tissue.glsl's uniform block (a gather on
// lavapipe, where a copy in shared memory cost three loops over the lanes per lookup).
vec3 coeff_of(uint info) { return coeff_of_material(info & MAT_MASK); }

uint facts(uint material, vec4 t) {
    return EXISTS | (material & MAT_MASK) | ((floatBitsToUint(t.w) & HELD_BITS) != 0u ? HELD : 0u);
}

// One sweep: relaxes the block's elements of `colour` (RED_BLACK: those in the region) in
// place; `ev` rule applications, `mvc` moves, `mm` the largest move (units of h).
void sweep(uint colour, uint lid, uint wg, ivec3 base, ivec3 rmin, ivec3 rmax, int mode, bool constrained,
           inout uint ev, inout uint mvc, inout float mm) {
    [[unroll]] for (uint k = 0u; k < PER / 2u; k++) {
        uint j = lid + k * wg;
        int y = int(j >> 2) & 7, z = int(j >> 5);
        ivec3 l = ivec3(2 * int(j & 3u) + ((y + z + int(colour)) & 1), y, z);
        int si = sidx(l);
        uvec4 me = sd[si];
        uint info = me.w;
        if ((info & EXISTS) == 0u || (info & HELD) != 0u) continue;
        if (red_black && !in_region(base + l, rmin, rmax)) continue;
        ev++;
        vec3 d = uintBitsToFloat(me.xyz);
        vec3 dn6[6];
        vec3 cn6[6];
        uint have = 0u;
        int n = 0;
        // A neighbour outside the grid (zero in shared memory) is masked by selects, not
        // skipped by a branch (see relax_rule).
        [[unroll]] for (int q = 0; q < 6; q++) {
            int ns = si + NSTEP[q];
            uvec4 nq = sd[ns];
            uint ni = nq.w;
            bool present = (ni & EXISTS) != 0u;
            vec3 dq = uintBitsToFloat(nq.xyz);
            vec3 cq = coeff_of(ni);
            dn6[q] = present ? dq : vec3(0.0);
            cn6[q] = present ? cq : vec3(0.0);
            have |= present ? 1u << q : 0u;
            n += present ? 1 : 0;
        }
        if (n == 0) continue;
        vec3 ce = constrained ? coeff_of(info) : vec3(0.0);
        vec3 nd = relax_rule(d, ce, dn6, cn6, have, n, mode, pc.h.xyz, pc.band.x, true);
        float mh = relax_move_h(d, nd, pc.h.xyz, pc.h.w);
        if (mh < 0.0) continue;
        // In place: no element of this colour reads it in this sweep.
        sd[si] = uvec4(floatBitsToUint(nd), info | MOVED);
        mvc++;
        mm = max(mm, mh);
    }
}

void main() {
    uint lid = gl_LocalInvocationIndex;
    uint wg = gl_WorkGroupSize.x * gl_WorkGroupSize.y * gl_WorkGroupSize.z;
    uint pass_in_run = s.pass - s.first_pass;
    ivec3 dims = pc.dims.xyz;
    ivec3 rmin = ivec3(s.region_min_x, s.region_min_y, s.region_min_z);
    ivec3 rmax = ivec3(s.region_max_x, s.region_max_y, s.region_max_z);
    ivec3 base;
    uint sl = 0u;
#ifdef BRICKED
    ivec3 bdims = brick_dims(dims);
    int nsub = BRICK / B;
    uint per_brick = uint(nsub * nsub * nsub);
    uint b = data[bs.off_resident + gl_WorkGroupID.x / per_brick];
    uint sub = gl_WorkGroupID.x % per_brick;
    ivec3 subc = ivec3(int(sub) % nsub, (int(sub) / nsub) % nsub, int(sub) / (nsub * nsub));
    base = brick_coord(b, bdims) * BRICK + subc * B;
    sl = imageLoad(page_table, base / BRICK).r;
#else
    base = (rmin / B) * B + ivec3(gl_WorkGroupID) * B;
#endif
    // Uniform over the workgroup, so returning before the barriers is allowed.
    if (any(greaterThanEqual(base, min(rmax, dims))) || any(lessThanEqual(base + B, rmin))) return;
    ivec3 bc = base / B;
    if (!red_black && uint((bc.x + bc.y + bc.z) & 1) != (pass_in_run & 1u)) return;

    int mode = pc.dims.w & 3;
    bool constrained = (mode & RELAX_CONSTRAINED) != 0;
    uint cap = max(uint(pc.dims.w) >> 2, 2u);
    if (lid == 0u) {
        g_eval[0] = 0u; g_eval[1] = 0u; g_mov[0] = 0u; g_mov[1] = 0u;
        g_max_move = 0u; g_processed = 0u; g_requests = 0u;
        g_min[0] = 0xffffffffu; g_min[1] = 0xffffffffu; g_min[2] = 0xffffffffu;
        g_max[0] = 0u; g_max[1] = 0u; g_max[2] = 0u;
    }
    // The block's own elements; each invocation keeps the flags of its eight for the write-back.
    uint wbits[PER];
    [[unroll]] for (uint k = 0u; k < PER; k++) {
        uint i = lid + k * wg;
        ivec3 l = ivec3(int(i) % B, (int(i) / B) % B, int(i) / (B * B));
        ivec3 e = base + l;
        uint info = 0u;
        vec3 d = vec3(0.0);
        wbits[k] = 0u;
        if (all(lessThan(e, dims))) {
            vec4 t = GRID_LOAD_IN(src, sl, e);
            info = facts(material_in(sl, e), t);  // its own brick: the atlas
            d = t.xyz;
            wbits[k] = floatBitsToUint(t.w);
        }
        sd[sidx(l)] = uvec4(floatBitsToUint(d), info);
    }
    // The face halo: 6 faces of 8 x 8.
    for (uint i = lid; i < 6u * uint(B * B); i += wg) {
        ivec3 l = face_halo_element(i, B);
        ivec3 e = base + l;
        uint info = 0u;
        vec3 d = vec3(0.0);
        if (all(greaterThanEqual(e, ivec3(0))) && all(lessThan(e, dims))) {
            vec4 t = load_src(e);
            info = facts(material_of(e), t);
            d = t.xyz;
        }
        sd[sidx(l)] = uvec4(floatBitsToUint(d), info);
    }
    barrier();

    // Sweeps, red-black: sweep t relaxes the elements of colour t & 1, whose six neighbours
    // are all of the other colour (in the block or the halo), in place, one barrier per sweep.
    // Invocation `lid` takes the colour's elements lid, lid + 64, lid + 128 and lid + 192 of
    // its 256 (four consecutive invocations take one row's four).
    uint t = 0u, quiet = 0u, it = 0u, moved_sum = 0u, evaluated_sum = 0u;
#ifdef RED_BLACK
    {
        // One sweep of the pass's colour; the barrier makes its moves visible to the write-back.
        uint ev = 0u, mvc = 0u;
        float mm = 0.0;
        sweep(pass_in_run & 1u, lid, wg, base, rmin, rmax, mode, constrained, ev, mvc, mm);
        if (mvc > 0u) {
            atomicAdd(g_mov[0], mvc);
            atomicMax(g_max_move, MOVE_BITS(mm));
        }
        barrier();
        moved_sum = g_mov[0];
    }
#else
    while (true) {
        uint colour = t & 1u;
        uint ev = 0u, mvc = 0u;
        float mm = 0.0;
        sweep(colour, lid, wg, base, rmin, rmax, mode, constrained, ev, mvc, mm);
        // Counters in three slots: this sweep's, the next one's (cleared here), and the
        // previous one's, which an invocation may still be reading.
        uint slot = t % 3u;
        if (ev > 0u) atomicAdd(g_eval[slot], ev);
        if (mvc > 0u) {
            atomicAdd(g_mov[slot], mvc);
            atomicMax(g_max_move, MOVE_BITS(mm));
        }
        if (lid == 0u) { g_eval[(t + 1u) % 3u] = 0u; g_mov[(t + 1u) % 3u] = 0u; }
        barrier();
        uint evaluated = g_eval[slot];
        uint moved = g_mov[slot];
        t++;
        if (evaluated > 0u) {
            it++;
            evaluated_sum += evaluated;
        }
        moved_sum += moved;
        quiet = moved == 0u ? quiet + 1u : 0u;
        if (quiet >= 2u || t >= cap) break;
    }
#endif

    // Write the elements that moved to both images (the others agree in both already). Their
    // box and the brick faces they lie on gather in registers, then go to shared memory once.
    uint processed = 0u;
    uvec3 box_lo = uvec3(0xffffffffu), box_hi = uvec3(0u);
    uint faces = 0u;
    [[unroll]] for (uint k = 0u; k < PER; k++) {
        uint i = lid + k * wg;
        ivec3 l = ivec3(int(i) % B, (int(i) / B) % B, int(i) / (B * B));
        int si = sidx(l);
        uvec4 me = sd[si];
        uint info = me.w;
        if ((info & EXISTS) == 0u) continue;
        if (red_black && !in_region(base + l, rmin, rmax)) continue;
        processed++;
        if ((info & MOVED) == 0u) continue;
        ivec3 e = base + l;
        vec4 v = vec4(uintBitsToFloat(me.xyz), uintBitsToFloat(wbits[k]));
        GRID_STORE_IN(src, sl, e, v);
        GRID_STORE_IN(dst, sl, e, v);
        box_lo = min(box_lo, uvec3(e));
        box_hi = max(box_hi, uvec3(e));
#ifdef BRICKED
        faces |= brick_faces(e);
#endif
    }
    if (box_hi.x >= box_lo.x) {
        atomicMin(g_min[0], box_lo.x); atomicMin(g_min[1], box_lo.y); atomicMin(g_min[2], box_lo.z);
        atomicMax(g_max[0], box_hi.x); atomicMax(g_max[1], box_hi.y); atomicMax(g_max[2], box_hi.z);
    }
#ifdef BRICKED
    if (faces != 0u) atomicOr(g_requests, faces);
#endif
    if (processed > 0u) atomicAdd(g_processed, processed);
    barrier();
    if (lid == 0u) {
#ifdef BRICKED
        if (g_requests != 0u) request_faces(base / BRICK, g_requests, bdims);
#endif
        atomicAdd(s.processed, g_processed);
        if (it > 0u) {
            atomicAdd(s.local_iterations, it);
            atomicAdd(s.evaluated, evaluated_sum);
        }
        if (moved_sum > 0u) {
            atomicAdd(s.moved, moved_sum);
            atomicMax(s.max_move_bits, g_max_move);
            atomicMin(s.bbox_min_x, g_min[0]); atomicMin(s.bbox_min_y, g_min[1]); atomicMin(s.bbox_min_z, g_min[2]);
            atomicMax(s.bbox_max_x, g_max[0]); atomicMax(s.bbox_max_y, g_max[1]); atomicMax(s.bbox_max_z, g_max[2]);
        }
    }
    LOOP_CAP_CANARY();
}
