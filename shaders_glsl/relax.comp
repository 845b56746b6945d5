#version 460
#extension GL_EXT_control_flow_attributes : require
// variants: BRICKED RED_BLACK
// Stage 3, relaxation: one pass over the active region. Pinned and fixed elements stay. Every
// other element moves to
//   median rule (0): the per-axis median of the positions its neighbours imply (a neighbour
//                    implies its own displacement), the mean of the middle two for an even count;
//   Gibson's rule (1): its displacement plus the mean of its neighbours' violations of the
//                    equilibrium box (on-axis [1 - band, 1 + band] h, lateral band h).
// When constrained (the default), the result is then clamped into the box the ChainMail links to
// all six neighbours allow, so relaxation smooths within the tissue's limits instead of undoing
// them. A component whose box is empty (links already violated on entry) stays where it is.
// Corrections of at most eps * h are dropped (the texel is kept bit for bit). Flags are kept.
//
// Jacobi (this file without RED_BLACK; dense or BRICKED): every element of the region, each
// clamped against its neighbours' old positions while they move too (it can break links; kept
// for measurement), reading `src` and writing every element to `dst` (ping-pong, as ChainMail).
//
// RED_BLACK (the default schedule on dense grids; bricked grids run it in tiles,
// relax_block.comp): a pass relaxes only the elements of one colour, colour (x + y + z) & 1 ==
// (pass - first_pass) & 1. The six neighbours of an element all have the other colour, so none of
// them moves in the same pass and the clamp holds against the positions they keep: a pass cannot
// break a link that held when it began. Two consecutive passes that move nothing (one of each
// colour) are a fixed point of the rule. Invocation (i, y, j) of the region takes the pairs of
// elements 2i and 2i + 1 (from the region's start) of row y in the RUN_Z layers from
// j * RUN_Z, one layer after another (`--z-run`; pass_state.glsl, RunCount): in each it
// relaxes the one of the pass's colour, so every lane of a subgroup runs the rule (one element
// per invocation would leave half of them idle on a checkerboard). No invocation reads an element another one writes, so an element that
// moved is written to both images in place and the others are not written at all: the images
// agree after every pass, as in relax_block.comp.
// Materials: dense grids of at most 16 materials read an element's material and its six
// neighbours' as one texel (tissue.glsl, materials_around); others read them from the index (or,
// BRICKED, the atlas), seven reads. The coefficients (tissue.glsl's uniform block) are read
// for the element and, only for mixed links, for its neighbours.
// The rule itself is relax_rule.glsl (shared with relax_block.comp). CPU reference: reference::relax.
#include "common.glsl"
#ifdef BRICKED
#define MATERIAL_COEFF_BINDING 9
#else
#define MATERIAL_COEFF_BINDING 6
#endif
#include "pass_state.glsl"

layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

#ifdef RED_BLACK
// Read, and written where an element moved (see above); both images agree on entry to a pass.
layout(set = 0, binding = 0, rgba32f) uniform image3D src;
#else
layout(set = 0, binding = 0, rgba32f) uniform readonly image3D src;
#endif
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
#ifndef BRICKED
#define MATERIAL_NEIGHBOURS_BINDING 5
#endif
#include "tissue.glsl"
#include "grid_io.glsl"
#include "relax_rule.glsl"
GRID_LOADER(load_src, src)

layout(push_constant) uniform Push {
    ivec4 dims;   // xyz = grid dims, w = rule (0 median, 1 gibson) | 2 if constrained
    vec4 h;       // xyz = rest spacing, w = eps (relative to h)
    vec4 band;    // x = Gibson equilibrium band (units of h)
} pc;

shared uint g_moved;
shared uint g_processed;
shared uint g_max_move;
shared uint g_min[3];
shared uint g_max[3];

#ifdef RED_BLACK
const bool red_black = true;
#else
const bool red_black = false;
#endif

// Relaxes element e (stored in slot `sl` when bricked); returns its move in units of h, or a
// negative number when it stays. RED_BLACK: e has the pass's colour.
float process(ivec3 e, uint sl) {
    float move_h = -1.0;
    vec4 old = GRID_LOAD_IN(src, sl, e);
    uint flags = floatBitsToUint(old.w);
    vec4 outv = old;
    if ((flags & HELD_BITS) == 0u) {
        vec3 d = old.xyz;
        vec3 dn6[6];     // by neighbour k (static indices: registers), `have` bit k: it exists
        vec3 cn6[6];
        uint have = 0u;
        int n = 0;
        bool constrained = (pc.dims.w & RELAX_CONSTRAINED) != 0;
        ivec3 qc6[6];
        [[unroll]] for (int k = 0; k < 6; k++) {
            int axis = k >> 1;
            int dir = ((k & 1) == 0) ? -1 : 1;
            ivec3 q = e + dir * AXIS_STEP[axis];
            // A neighbour outside the grid is read at the nearest element and masked (a select,
            // not a branch: see relax_rule).
            bool inside = all(greaterThanEqual(q, ivec3(0))) && all(lessThan(q, pc.dims.xyz));
            qc6[k] = clamp(q, ivec3(0), pc.dims.xyz - 1);
            vec3 dq = load_src(qc6[k]).xyz;
            dn6[k] = inside ? dq : vec3(0.0);
            have |= inside ? 1u << k : 0u;
            n += inside ? 1 : 0;
        }
        uint me;
        uint mq[6];
        bool mixed = materials_around(e, qc6, have, me, mq);   // a neighbour of another material
        vec3 ce = constrained ? coeff_of_material(me) : vec3(0.0);
        // A neighbour of the element's material has its coefficients (the link's mean of two
        // equal values is exact); the table is read only where one differs.
        [[unroll]] for (int k = 0; k < 6; k++) cn6[k] = ce;
        if (constrained && mixed) {
            [[unroll]] for (int k = 0; k < 6; k++) cn6[k] = mq[k] == me ? ce : coeff_of_material(mq[k]);
        }
        if (n > 0) {
            vec3 nd = relax_rule(d, ce, dn6, cn6, have, n, pc.dims.w & 3, pc.h.xyz, pc.band.x, red_black);
            move_h = relax_move_h(d, nd, pc.h.xyz, pc.h.w);
            if (move_h >= 0.0) outv = vec4(nd, old.w);
        }
    }
#ifdef RED_BLACK
    if (move_h >= 0.0) {
        imageStore(src, e, outv);
        imageStore(dst, e, outv);
    }
#else
    GRID_STORE_IN(dst, sl, e, outv);
#endif
#ifdef BRICKED
    if (move_h >= 0.0) request_across_faces(e, brick_dims(pc.dims.xyz));
#endif
    return move_h;
}

void count(ivec3 e, float move_h) {
    uvec3 eu = uvec3(e);
    atomicAdd(g_moved, 1u);
    atomicMax(g_max_move, MOVE_BITS(move_h));
    atomicMin(g_min[0], eu.x); atomicMin(g_min[1], eu.y); atomicMin(g_min[2], eu.z);
    atomicMax(g_max[0], eu.x); atomicMax(g_max[1], eu.y); atomicMax(g_max[2], eu.z);
}

#ifdef RED_BLACK
// The elements along z each invocation relaxes, one after another (pass_state.glsl, RunCount).
layout(constant_id = 4) const uint RUN_Z = 1u;
#endif

void main() {
    if (gl_LocalInvocationIndex == 0) {
        g_moved = 0; g_max_move = 0; g_processed = 0;
        g_min[0] = 0xffffffffu; g_min[1] = 0xffffffffu; g_min[2] = 0xffffffffu;
        g_max[0] = 0u; g_max[1] = 0u; g_max[2] = 0u;
    }
    barrier();
#ifdef BRICKED
    ivec3 bdims = brick_dims(pc.dims.xyz);
    uint b = data[bs.off_resident + gl_WorkGroupID.x];
    ivec3 base = brick_coord(b, bdims) * BRICK;
    uint sl = imageLoad(page_table, base / BRICK).r;
    // Only the active region is processed, as when dense (outside it both images agree, so
    // nothing is copied): a brick outside it has nothing to do.
    ivec3 rmin = ivec3(s.region_min_x, s.region_min_y, s.region_min_z);
    ivec3 rmax = ivec3(s.region_max_x, s.region_max_y, s.region_max_z);
    bool brick_active = all(lessThan(base, rmax)) && all(greaterThan(base + BRICK, rmin));
    // The workgroup's sides as scalars: a vector of them is a specialization-constant composite,
    // which the specialization folding in the validation layer's SPIRV-Tools (1.3.239) emits
    // before a constant it refers to (invalid SPIR-V, VUID-...-06719, docs/TESTING.md).
    int ls_x = int(gl_WorkGroupSize.x), ls_y = int(gl_WorkGroupSize.y), ls_z = int(gl_WorkGroupSize.z);
    uint processed = 0u;
    for (int z = 0; z < BRICK; z += ls_z)
        for (int y = 0; y < BRICK; y += ls_y)
            for (int x = 0; x < BRICK; x += ls_x) {
                ivec3 e = base + ivec3(x, y, z) + ivec3(gl_LocalInvocationID);
                if (!brick_active || any(greaterThanEqual(e, pc.dims.xyz))) continue;
                if (any(lessThan(e, rmin)) || any(greaterThanEqual(e, rmax))) continue;
                processed++;
                float m = process(e, sl);
                if (m >= 0.0) count(e, m);
            }
    if (processed > 0u) atomicAdd(g_processed, processed);
#elif defined(RED_BLACK)
    uvec3 rmin = uvec3(s.region_min_x, s.region_min_y, s.region_min_z);
    uvec3 rmax = uvec3(s.region_max_x, s.region_max_y, s.region_max_z);
    uvec3 g = gl_GlobalInvocationID;
    // The invocation's pair (x, y) and its run of RUN_Z elements along z from z0.
    uvec3 pair = uvec3(rmin.x + 2u * g.x, rmin.y + g.y, rmin.z + g.z * RUN_Z);
    uint colour = (s.pass - s.first_pass) & 1u;
    RunCount c = run_count();
    if (pair.x < rmax.x && pair.y < rmax.y) {
        uint here = pair.x + 1u < rmax.x ? 2u : 1u;   // how many of the pair are in the region
        uint run = min(RUN_Z, rmax.z - min(pair.z, rmax.z));
        for (uint k = 0u; k < run; k++) {
            uint z = pair.z + k;
            c.processed += here;
            // The pair's element of the pass's colour.
            uint x = pair.x + ((pair.x + pair.y + z + colour) & 1u);
            if (x < rmax.x) {
                ivec3 e = ivec3(x, pair.y, z);
                float m = process(e, 0u);
                if (m >= 0.0) run_moved(c, uvec3(e), m);
            }
        }
    }
    FOLD_RUN(c);
#else
    uvec3 rmin = uvec3(s.region_min_x, s.region_min_y, s.region_min_z);
    uvec3 rmax = uvec3(s.region_max_x, s.region_max_y, s.region_max_z);
    uvec3 eu = rmin + gl_GlobalInvocationID;
    if (all(lessThan(eu, rmax))) {
        ivec3 e = ivec3(eu);
        atomicAdd(g_processed, 1u);
        float m = process(e, 0u);
        if (m >= 0.0) count(e, m);
    }
#endif
    barrier();
    if (gl_LocalInvocationIndex == 0 && g_processed > 0u) atomicAdd(s.processed, g_processed);
    if (gl_LocalInvocationIndex == 0 && g_moved > 0u) {
        atomicAdd(s.moved, g_moved);
        atomicMax(s.max_move_bits, g_max_move);
        atomicMin(s.bbox_min_x, g_min[0]); atomicMin(s.bbox_min_y, g_min[1]); atomicMin(s.bbox_min_z, g_min[2]);
        atomicMax(s.bbox_max_x, g_max[0]); atomicMax(s.bbox_max_y, g_max[1]); atomicMax(s.bbox_max_z, g_max[2]);
    }
    LOOP_CAP_CANARY();
}
