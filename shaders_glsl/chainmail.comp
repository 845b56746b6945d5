#version 460
// variants: BRICKED
// One pass of the parallel, inverted ChainMail rule (stage 2). Reads `src` (the previous pass)
// and writes `dst`; the images swap after each pass with a barrier (stages/passes.rs).
//
// An element that is neither pinned nor fixed and has a neighbour that moved in the previous pass
// (pinned neighbours count as just moved) intersects the boxes all six neighbours allow, clamps
// into that box per axis, and on an empty axis takes the bound farther from where it was when this
// deformation began (its rest position, for a first deformation): the larger displacement wins.
// The first time an element moves in a deformation it saves that start into `start`. Corrections
// of at most eps * h are dropped: the element keeps its old texel bit for bit and does not count.
//
// Repair (dims.w = 1): in the run's first pass every element of the region is awake, so links
// left violated by an earlier frame (pins that pulled against each other, since released) are
// ruled on again; the engine asks for it when the last frame ended with violated links.
//
// Dense: one invocation per run of RUN_Z elements along z of the active region (`--z-run`,
// vk::z_run_for: 16 on a CPU device, 1 on a GPU; pass_state.glsl, RunCount), the six
// neighbours read without a branch, their materials packed in one texel where the table has at most 16 (tissue.glsl,
// materials_around), and the material table only for a link between two materials. BRICKED:
// one workgroup per resident brick, neighbours across brick faces through the page table, and a
// moved (or pinned) element on a brick face requests the brick across it for the next pass.
#extension GL_EXT_control_flow_attributes : require
#include "common.glsl"
#include "chainmail_rule.glsl"
#ifdef BRICKED
#define MATERIAL_COEFF_BINDING 10
#else
#define MATERIAL_COEFF_BINDING 7
#endif
#include "pass_state.glsl"

layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(set = 0, binding = 0, rgba32f) uniform readonly image3D src;
layout(set = 0, binding = 1, rgba32f) uniform writeonly image3D dst;
layout(set = 0, binding = 3, std430) coherent buffer State { PassState s; };
layout(set = 0, binding = 4, rgba32f) uniform image3D start;
#ifdef BRICKED
#define PAGE_BINDING 6
#define BRICKS_BINDING 7
#include "bricks.glsl"
#define MATERIAL_ATLAS_BINDING 8
#define TISSUE_VOLUME_BINDING 9
#endif
#define MATERIAL_INDEX_BINDING 2
#define MATERIAL_TABLE_BINDING 5
#ifndef BRICKED
#define MATERIAL_NEIGHBOURS_BINDING 6
#endif
#include "tissue.glsl"
#include "grid_io.glsl"
GRID_LOADER(load_src, src)

layout(push_constant) uniform Push {
    ivec4 dims;   // xyz = grid dims, w = 1: repair (every element awake in the first pass)
    vec4 h;       // xyz = rest spacing, w = eps (relative to h)
} pc;

shared uint g_moved;
shared uint g_processed;
shared uint g_max_move;
shared uint g_min[3];
shared uint g_max[3];

// Updates element e (stored in slot `sl` when bricked); returns its move in units of h, or a
// negative number when it did not move.
float process(ivec3 e, uint sl, uint pass) {
    vec4 old = GRID_LOAD_IN(src, sl, e);
    uint flags = floatBitsToUint(old.w);
    vec4 outv = old;
    float move_h = -1.0;
    if ((flags & HELD_BITS) == 0u) {
#ifdef BRICKED
        // Bricked: a loop over the neighbours that is not unrolled, since each read goes
        // through the page table and material_of's lazy classification (six copies of them were
        // slower on lavapipe: docs/PERFORMANCE.md, "The global ChainMail pass without branches").
        vec4 n_tex[6];
        bool awake = pc.dims.w == 1 && pass == s.first_pass;
        for (int k = 0; k < 6; k++) {
            ivec3 n = e + (((k & 1) == 0) ? -AXIS_STEP[k >> 1] : AXIS_STEP[k >> 1]);
            bool exists = all(greaterThanEqual(n, ivec3(0))) && all(lessThan(n, pc.dims.xyz));
            n_tex[k] = exists ? load_src(n) : vec4(0.0, 0.0, 0.0, uintBitsToFloat(0xffffffffu));
            uint nf = floatBitsToUint(n_tex[k].w);
            if (exists) {
                uint np = nf & PASS_MASK;
                awake = awake || ((nf & PINNED_BIT) != 0u) || (np != 0u && np + 1u == pass);
            }
        }
        if (awake) {
            vec3 ce = coeff_at(e);
            vec3 lo, hi;
            rule_open(lo, hi);
            for (int k = 0; k < 6; k++) {
                int axis = k >> 1;
                int dir = ((k & 1) == 0) ? -1 : 1;
                ivec3 n = e + dir * AXIS_STEP[axis];
                if (any(lessThan(n, ivec3(0))) || any(greaterThanEqual(n, pc.dims.xyz))) continue;
                narrow_box(lo, hi, ce, coeff_at(n), n_tex[k].xyz, true, axis, dir, pc.h[axis]);
            }
#else
        // Dense: the six neighbours, each read at its nearest element inside the grid and masked
        // when outside (selects, not branches: on lavapipe a branch costs its code whether a
        // lane takes it or not; as relax.comp).
        vec4 n_tex[6];
        ivec3 nc[6];
        bool nx[6];
        bool awake = pc.dims.w == 1 && pass == s.first_pass;
        [[unroll]] for (int k = 0; k < 6; k++) {
            ivec3 n = e + (((k & 1) == 0) ? -AXIS_STEP[k >> 1] : AXIS_STEP[k >> 1]);
            nx[k] = all(greaterThanEqual(n, ivec3(0))) && all(lessThan(n, pc.dims.xyz));
            nc[k] = clamp(n, ivec3(0), pc.dims.xyz - 1);
            vec4 t = load_src(nc[k]);
            n_tex[k] = nx[k] ? t : vec4(0.0, 0.0, 0.0, uintBitsToFloat(0xffffffffu));
            uint nf = floatBitsToUint(t.w);
            uint np = nf & PASS_MASK;
            awake = awake || (nx[k] && (((nf & PINNED_BIT) != 0u) || (np != 0u && np + 1u == pass)));
        }
        if (awake) {
            // A neighbour of the element's material has its coefficients (the link's mean of
            // two equal values is exact); the table is read only where one differs.
            uint me;
            uint mq[6];
            uint have = 0u;
            [[unroll]] for (int k = 0; k < 6; k++) have |= nx[k] ? 1u << k : 0u;
            bool mixed = materials_around(e, nc, have, me, mq);
            vec3 ce = coeff_of_material(me);
            vec3 cn6[6];
            [[unroll]] for (int k = 0; k < 6; k++) cn6[k] = ce;
            if (mixed) {
                [[unroll]] for (int k = 0; k < 6; k++) cn6[k] = mq[k] == me ? ce : coeff_of_material(mq[k]);
            }
            vec3 lo, hi;
            rule_open(lo, hi);
            // Six calls with constant arguments (a loop over them was seen left rolled by the
            // SPIR-V optimiser: relax_rule.glsl); a neighbour outside the grid leaves the box.
            narrow_box(lo, hi, ce, cn6[0], n_tex[0].xyz, nx[0], 0, -1, pc.h.x);
            narrow_box(lo, hi, ce, cn6[1], n_tex[1].xyz, nx[1], 0, 1, pc.h.x);
            narrow_box(lo, hi, ce, cn6[2], n_tex[2].xyz, nx[2], 1, -1, pc.h.y);
            narrow_box(lo, hi, ce, cn6[3], n_tex[3].xyz, nx[3], 1, 1, pc.h.y);
            narrow_box(lo, hi, ce, cn6[4], n_tex[4].xyz, nx[4], 2, -1, pc.h.z);
            narrow_box(lo, hi, ce, cn6[5], n_tex[5].xyz, nx[5], 2, 1, pc.h.z);
#endif
            vec3 d = old.xyz;
            uint own = flags & PASS_MASK;
            bool moved_before = own != 0u && own >= s.first_pass;
            vec3 d0 = moved_before ? GRID_LOAD_IN(start, sl, e).xyz : d;
            vec3 nd = rule_choose(d, d0, lo, hi);
            float m = rule_move_h(d, nd, pc.h);
            if (!(m < 0.0)) {  // moved (rule_move_h gives -1 when not), as in chainmail_block.comp
                // The start texel carries this deformation's marker (its first pass) and the
                // held flags, so that brick_restore.comp can undo the deformation. A grabbed
                // element saved its start in grab.comp already.
                vec4 saved = vec4(d, uintBitsToFloat((flags & HELD_BITS) | (s.first_pass & PASS_MASK)));
#ifdef BRICKED
                if (!moved_before && (floatBitsToUint(GRID_LOAD_IN(start, sl, e).w) & PASS_MASK) != (s.first_pass & PASS_MASK))
                    GRID_STORE_IN(start, sl, e, saved);
#else
                if (!moved_before) GRID_STORE_IN(start, sl, e, saved);
#endif
                move_h = m;
                outv = vec4(nd, uintBitsToFloat((flags & HELD_BITS) | (pass & PASS_MASK)));
            }
        }
    }
    GRID_STORE_IN(dst, sl, e, outv);
#ifdef BRICKED
    if (move_h >= 0.0 || (flags & PINNED_BIT) != 0u) request_across_faces(e, brick_dims(pc.dims.xyz));
#endif
    return move_h;
}

#ifndef BRICKED
// The elements along z each invocation takes, one after another (dense only).
layout(constant_id = 4) const uint RUN_Z = 1u;
#endif

void count(ivec3 e, float move_h) {
    atomicAdd(g_moved, 1u);
    atomicMax(g_max_move, MOVE_BITS(move_h));
    uvec3 eu = uvec3(e);
    atomicMin(g_min[0], eu.x); atomicMin(g_min[1], eu.y); atomicMin(g_min[2], eu.z);
    atomicMax(g_max[0], eu.x); atomicMax(g_max[1], eu.y); atomicMax(g_max[2], eu.z);
}

void main() {
    if (gl_LocalInvocationIndex == 0) {
        g_moved = 0;
        g_processed = 0;
        g_max_move = 0;
        g_min[0] = 0xffffffffu; g_min[1] = 0xffffffffu; g_min[2] = 0xffffffffu;
        g_max[0] = 0u; g_max[1] = 0u; g_max[2] = 0u;
    }
    barrier();
    uint pass = s.pass;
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
                float m = process(e, sl, pass);
                if (m >= 0.0) count(e, m);
            }
    if (processed > 0u) atomicAdd(g_processed, processed);
#else
    uvec3 rmin = uvec3(s.region_min_x, s.region_min_y, s.region_min_z);
    uvec3 rmax = uvec3(s.region_max_x, s.region_max_y, s.region_max_z);
    uvec3 g = gl_GlobalInvocationID;
    uvec3 e0 = uvec3(rmin.xy + g.xy, rmin.z + g.z * RUN_Z);
    RunCount c = run_count();
    if (e0.x < rmax.x && e0.y < rmax.y) {
        uint run = min(RUN_Z, rmax.z - min(e0.z, rmax.z));
        for (uint k = 0u; k < run; k++) {
            uvec3 eu = uvec3(e0.xy, e0.z + k);
            c.processed++;
            float m = process(ivec3(eu), 0u, pass);
            if (m >= 0.0) run_moved(c, eu, m);
        }
    }
    FOLD_RUN(c);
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
