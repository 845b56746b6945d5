#version 460
#extension GL_EXT_control_flow_attributes : require
// variants: BRICKED
// One pass of the block schedule of the parallel ChainMail rule (stage 2; CPU twin:
// src/reference/block.rs). One workgroup per 8³ block: in a run's first pass every block that
// meets the active region (dense) or every 8³ block of a resident brick there (BRICKED; a 16³
// brick has eight); after it, the blocks the previous pass listed (BlockSchedule below). The
// block and a halo of its face neighbours are read from `src` into shared memory; the rule
// (chainmail_rule.glsl, as in chainmail.comp) is applied to the block's elements in local
// iterations, red-black: iteration t rules on the elements whose x + y + z has the parity of
// t, in place, between barriers (their neighbours are all of the other colour), until an
// iteration after both colours' first moves nothing or the cap (`pc.dims.w >> 1`, at least 2)
// ran; then the elements that moved in this pass or the previous one are written to `dst` (the
// others agree in both images). The halo stays as `src` had it: a move across a face reaches
// the next block in the next pass, as the global rule's moves reach the next element.
//
// Waking as in chainmail.comp: in the first local iteration of its colour a neighbour that
// moved in the previous pass (or is pinned) wakes an element; in a later one a neighbour of the
// block that moved in the iteration before (the mover sets its bit) or a pinned one. An element
// that moved carries this pass's number. Moves of at most eps * h are dropped.
//
// Shared memory: 10³ elements of displacement (3 floats) and a word of facts (16,000 bytes), a
// 16-material table, 512 wake bits and counters: 16,316 bytes, under the 16 KiB every Vulkan
// device has.
#include "common.glsl"
#include "chainmail_rule.glsl"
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
#ifdef BRICKED
#define MARKS_BINDING 10
#else
#define MARKS_BINDING 6
#endif
#include "tissue.glsl"
#include "grid_io.glsl"
GRID_LOADER(load_src, src)

// The block schedule of the passes after a run's first: `sched[b]` (the latest pass block b
// was put on a list for), then two lists of block indices by pass parity, `block_count` each.
// A pass appends the blocks of the next pass to the other parity's list (counted in
// `s.block_list`), the one-thread step dispatches that many workgroups.
layout(set = 0, binding = MARKS_BINDING, std430) coherent buffer BlockSchedule { uint sched[]; };

layout(push_constant) uniform Push {
    ivec4 dims;   // xyz = grid dims, w = repair (bit 0) | local iteration cap << 1
    vec4 h;       // xyz = rest spacing, w = eps (relative to h)
} pc;

const int B = 8;             // block side (CHAINMAIL_BLOCK)
const int S = B + 2;         // with the halo
const uint NS = uint(S * S * S);
const uint NB = uint(B * B * B);
const uint PER = NB / 64u;   // block elements per invocation (64 invocations: check_workgroup)

// The facts word of a shared element.
const uint MAT_MASK = 0xffffu;        // material index
const uint EXISTS = 1u << 16;         // inside the grid (corners and edges of the halo are not read)
const uint PINNED = 1u << 17;
const uint HELD = 1u << 18;           // pinned or fixed: never moves
const uint WOKE_PASS = 1u << 19;      // moved in the previous pass
const uint PIN_ADJ = 1u << 25;        // block elements: a neighbour is pinned (awake in every iteration)
const uint MOVED_BEFORE = 1u << 21;   // moved in this deformation: its start texel is saved
const uint MOVED_NOW = 1u << 22;      // moved in this pass
const uint REPAIR = 1u << 23;         // awake in the first local iteration (repair, in the region)

shared float sx[NS];
shared float sy[NS];
shared float sz[NS];
shared uint sinfo[NS];
shared uint g_eval[3];
shared uint g_mov[3];
shared uint s_awake[NB / 32u];  // bit i: block element i is woken for its colour's next iteration
shared uint g_max_move;
shared uint g_min[3];
shared uint g_max[3];
shared uint g_processed;
shared uint g_faces;  // bit f: an element on face f (-x, +x, -y, +y, -z, +z) moved in this pass
// The material table's (amin, amax, shear) when it has at most CACHED_MATERIALS entries.
const uint CACHED_MATERIALS = 16u;
shared float m_amin[CACHED_MATERIALS];
shared float m_amax[CACHED_MATERIALS];
shared float m_shear[CACHED_MATERIALS];

int sidx(ivec3 l) { return (l.x + 1) + S * ((l.y + 1) + S * (l.z + 1)); }

const int NSTEP[6] = int[6](-1, 1, -S, S, -S * S, S * S);

// Puts block c on the list of pass q, once.
void schedule_block(ivec3 c, ivec3 nblocks, uint block_count, uint q) {
    if (any(lessThan(c, ivec3(0))) || any(greaterThanEqual(c, nblocks))) return;
    uint b = uint(c.x + nblocks.x * (c.y + nblocks.y * c.z));
    if (atomicMax(sched[b], q) < q) {
        uint i = atomicAdd(s.block_list[q & 1u], 1u);
        sched[block_count + (q & 1u) * block_count + i] = b;
    }
}

bool cached_table() { return uint(tissue.grid.w) <= CACHED_MATERIALS; }

vec3 coeff_of(uint info) {
    uint k = info & MAT_MASK;
    if (cached_table()) return vec3(m_amin[k], m_amax[k], m_shear[k]);
    MaterialEntry m = materials[k];
    return vec3(m.amin, m.amax, m.shear);
}

void main() {
    uint lid = gl_LocalInvocationIndex;
    uint wg = gl_WorkGroupSize.x * gl_WorkGroupSize.y * gl_WorkGroupSize.z;
    uint pass = s.pass;
    bool repair = (pc.dims.w & 1) != 0 && pass == s.first_pass;
    uint cap = max(uint(pc.dims.w) >> 1, 2u);
    ivec3 dims = pc.dims.xyz;
    ivec3 rmin = ivec3(s.region_min_x, s.region_min_y, s.region_min_z);
    ivec3 rmax = ivec3(s.region_max_x, s.region_max_y, s.region_max_z);
    ivec3 nblocks = (dims + B - 1) / B;
    uint block_count = uint(nblocks.x * nblocks.y * nblocks.z);
    ivec3 base;
    uint sl = 0u;
#ifdef BRICKED
    ivec3 bdims = brick_dims(dims);
#endif
    if (pass == s.first_pass) {
        // The run's first pass: every block that meets the active region (its pins grown by one,
        // or the deformed region of a repair). Uniform over the workgroup, so returning before
        // the barriers is allowed.
#ifdef BRICKED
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
        if (any(greaterThanEqual(base, min(rmax, dims))) || any(lessThanEqual(base + B, rmin))) return;
    } else {
        // Later passes: the blocks the previous pass listed, each a block that moved in it or
        // one across a face on which an element moved. Any other block could only rule again on
        // elements beside a pin with the inputs it was already clamped to, which changes
        // nothing, and both images agree on it.
        uint b = sched[block_count + (pass & 1u) * block_count + gl_WorkGroupID.x];
        ivec3 bc = ivec3(int(b) % nblocks.x, (int(b) / nblocks.x) % nblocks.y, int(b) / (nblocks.x * nblocks.y));
        base = bc * B;
#ifdef BRICKED
        sl = imageLoad(page_table, base / BRICK).r;
        if (sl == NOT_RESIDENT) return;  // refused by the full pool: its elements stay at rest
#endif
    }
    ivec3 bc = base / B;

    if (lid == 0u) {
        g_eval[0] = 0u; g_eval[1] = 0u; g_mov[0] = 0u; g_mov[1] = 0u;
        g_max_move = 0u; g_processed = 0u; g_faces = 0u;
        g_min[0] = 0xffffffffu; g_min[1] = 0xffffffffu; g_min[2] = 0xffffffffu;
        g_max[0] = 0u; g_max[1] = 0u; g_max[2] = 0u;
    }
    if (lid < NB / 32u) s_awake[lid] = 0u;
    if (lid < CACHED_MATERIALS && cached_table() && lid < uint(tissue.grid.w)) {
        MaterialEntry m = materials[lid];
        m_amin[lid] = m.amin; m_amax[lid] = m.amax; m_shear[lid] = m.shear;
    }
    // Load the block and its face halo.
    for (uint i = lid; i < NS; i += wg) {
        ivec3 l = ivec3(int(i) % S, (int(i) / S) % S, int(i) / (S * S)) - 1;
        ivec3 e = base + l;
        int outside = int(l.x < 0 || l.x >= B) + int(l.y < 0 || l.y >= B) + int(l.z < 0 || l.z >= B);
        uint info = 0u;
        vec3 d = vec3(0.0);
        if (outside <= 1 && all(greaterThanEqual(e, ivec3(0))) && all(lessThan(e, dims))) {
            vec4 t = load_src(e);
            uint f = floatBitsToUint(t.w);
            uint np = f & PASS_MASK;
            info = EXISTS | (material_of(e) & MAT_MASK);
            if ((f & PINNED_BIT) != 0u) info |= PINNED;
            if ((f & HELD_BITS) != 0u) info |= HELD;
            if (np != 0u && np + 1u == pass) info |= WOKE_PASS;
            if (np != 0u && np >= s.first_pass) info |= MOVED_BEFORE;
            if (repair && all(greaterThanEqual(e, rmin)) && all(lessThan(e, rmax))) info |= REPAIR;
            d = t.xyz;
        }
        sx[i] = d.x; sy[i] = d.y; sz[i] = d.z;
        sinfo[i] = info;
    }
    barrier();

    // Who is awake in the first local iteration of its colour (a neighbour moved in the
    // previous pass or is pinned, or a repair): bits of `s_awake`; who beside a pin (awake in
    // every one): PIN_ADJ in the element's facts. Read from the neighbours once. Later local
    // iterations are woken by the elements that move, which set their neighbours' bits.
    uint first_bits[PER];
    [[unroll]] for (uint k = 0u; k < PER; k++) {
        uint i = lid + k * wg;
        ivec3 l = ivec3(int(i) % B, (int(i) / B) % B, int(i) / (B * B));
        int si = sidx(l);
        uint info = sinfo[si];
        first_bits[k] = 0u;
        if ((info & EXISTS) == 0u || (info & HELD) != 0u) continue;
        bool awake = (info & REPAIR) != 0u;
        bool pin_adj = false;
        [[unroll]] for (int n = 0; n < 6; n++) {
            uint ni = sinfo[si + NSTEP[n]];
            bool exists = (ni & EXISTS) != 0u;
            awake = awake || (exists && (ni & (PINNED | WOKE_PASS)) != 0u);
            pin_adj = pin_adj || (exists && (ni & PINNED) != 0u);
        }
        first_bits[k] = (awake ? 1u : 0u) | (pin_adj ? PIN_ADJ : 0u);
    }
    barrier();
    [[unroll]] for (uint k = 0u; k < PER; k++) {
        if (first_bits[k] == 0u) continue;
        uint i = lid + k * wg;
        ivec3 l = ivec3(int(i) % B, (int(i) / B) % B, int(i) / (B * B));
        if ((first_bits[k] & PIN_ADJ) != 0u) sinfo[sidx(l)] |= PIN_ADJ;
        if ((first_bits[k] & 1u) != 0u) atomicOr(s_awake[i >> 5], 1u << (i & 31u));
    }
    barrier();

    // Local iterations, red-black: iteration t rules on the elements of colour t & 1 (the
    // parity of x + y + z), whose six neighbours are all of the other colour, so each updates
    // in place with one barrier per iteration. Invocation `lid` takes the colour's elements
    // lid, lid + 64, lid + 128 and lid + 192 of its 256: four consecutive invocations take the
    // four elements of one row's colour, so a subgroup holds one colour only.
    uint t = 0u;        // iterations run (both colours' first run even when empty)
    uint it = 0u;       // iterations that ruled on an element (reported)
    uint moved_sum = 0u;
    uint evaluated_sum = 0u;
    while (true) {
        uint colour = t & 1u;
        uint ev = 0u, mvc = 0u;
        float mm = 0.0;
        [[unroll]] for (uint k = 0u; k < PER / 2u; k++) {
            uint j = lid + k * wg;
            int y = int(j >> 2) & 7, z = int(j >> 5);
            ivec3 l = ivec3(2 * int(j & 3u) + ((y + z + int(colour)) & 1), y, z);
            uint i = uint(l.x + B * (l.y + B * l.z));
            int si = sidx(l);
            uint info = sinfo[si];
            if ((info & EXISTS) == 0u || (info & HELD) != 0u) continue;
            // Take this element's wake bit (neighbours of the other colour set bits only of
            // this colour's elements, in the other colour's iterations).
            bool woken = (atomicAnd(s_awake[i >> 5], ~(1u << (i & 31u))) & (1u << (i & 31u))) != 0u;
            if (!woken && (info & PIN_ADJ) == 0u) continue;
            vec3 d = vec3(sx[si], sy[si], sz[si]);
            ev++;
            vec3 ce = coeff_of(info);
            vec3 lo, hi;
            rule_open(lo, hi);
            [[unroll]] for (int n = 0; n < 6; n++) {
                int ns = si + NSTEP[n];
                uint ni = sinfo[ns];
                if ((ni & EXISTS) == 0u) continue;
                int axis = n >> 1;
                int dir = ((n & 1) == 0) ? -1 : 1;
                rule_narrow(lo, hi, ce, coeff_of(ni), vec3(sx[ns], sy[ns], sz[ns]), axis, dir, pc.h[axis]);
            }
            ivec3 e = base + l;
            // The start is read only where a conflict needs it (rule_choose ignores d0 else).
            vec3 d0 = d;
            if (rule_conflict(lo, hi) && (info & MOVED_BEFORE) != 0u) d0 = GRID_LOAD_IN(start, sl, e).xyz;
            vec3 v = rule_choose(d, d0, lo, hi);
            float mh = rule_move_h(d, v, pc.h);
            if (mh < 0.0) continue;
            if ((info & MOVED_BEFORE) == 0u) {
                // The start texel carries this deformation's marker and the held flags
                // (brick_restore.comp undoes a deformation from it), as in chainmail.comp.
                vec4 saved = vec4(d, uintBitsToFloat(s.first_pass & PASS_MASK));
#ifdef BRICKED
                if ((floatBitsToUint(GRID_LOAD_IN(start, sl, e).w) & PASS_MASK) != (s.first_pass & PASS_MASK))
                    GRID_STORE_IN(start, sl, e, saved);
#else
                GRID_STORE_IN(start, sl, e, saved);
#endif
            }
            mm = max(mm, mh);
            mvc++;
            // In place: no element of this colour reads it in this iteration.
            sx[si] = v.x; sy[si] = v.y; sz[si] = v.z;
            sinfo[si] = info | MOVED_NOW | MOVED_BEFORE;
            // Wake its neighbours in the block (the other colour) for the next iteration.
            [[unroll]] for (int n = 0; n < 6; n++) {
                ivec3 m = l + (((n & 1) == 0) ? -AXIS_STEP[n >> 1] : AXIS_STEP[n >> 1]);
                if (all(greaterThanEqual(m, ivec3(0))) && all(lessThan(m, ivec3(B)))) {
                    uint mi = uint(m.x + B * (m.y + B * m.z));
                    atomicOr(s_awake[mi >> 5], 1u << (mi & 31u));
                }
            }
        }
        // Counters in three slots: this iteration's, the next one's (cleared here), and the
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
            moved_sum += moved;
        }
        // Still when an iteration after both colours' first moved nothing: the other colour
        // has no wake bit left (only its pin neighbours, which rule as before).
        if ((moved == 0u && t >= 2u) || t >= cap) break;
    }

    // Write the block back; moved elements carry this pass's number.
    uint processed = 0u;
    for (uint k = 0u; k < PER; k++) {
        uint i = lid + k * wg;
        ivec3 l = ivec3(int(i) % B, (int(i) / B) % B, int(i) / (B * B));
        int si = sidx(l);
        uint info = sinfo[si];
        if ((info & EXISTS) == 0u) continue;
        ivec3 e = base + l;
        processed++;
        if ((info & MOVED_NOW) != 0u) {
            GRID_STORE_IN(dst, sl, e, vec4(sx[si], sy[si], sz[si], uintBitsToFloat(pass & PASS_MASK)));
            uvec3 eu = uvec3(e);
            atomicMin(g_min[0], eu.x); atomicMin(g_min[1], eu.y); atomicMin(g_min[2], eu.z);
            atomicMax(g_max[0], eu.x); atomicMax(g_max[1], eu.y); atomicMax(g_max[2], eu.z);
            uint faces = 0u;
            for (int a = 0; a < 3; a++) {
                if (l[a] == 0) faces |= 1u << (2 * a);
                if (l[a] == B - 1) faces |= 1u << (2 * a + 1);
            }
            if (faces != 0u) atomicOr(g_faces, faces);
        } else if ((info & WOKE_PASS) != 0u) {
            // Moved in the previous pass only: `dst` still holds its texel from before that, so
            // copy it over (the texel as read: its displacement and the previous pass's number).
            vec4 t = (info & HELD) != 0u ? GRID_LOAD_IN(src, sl, e)
                                         : vec4(sx[si], sy[si], sz[si], uintBitsToFloat((pass - 1u) & PASS_MASK));
            GRID_STORE_IN(dst, sl, e, t);
        }
        // Otherwise it moved neither now nor in the previous pass: both images hold the same
        // texel already (the block ran in every pass after its elements' last moves).
#ifdef BRICKED
        if ((info & (MOVED_NOW | PINNED)) != 0u) request_across_faces(e, bdims);
#endif
    }
    if (processed > 0u) atomicAdd(g_processed, processed);
    barrier();
    if (lid == 0u) {
        atomicAdd(s.processed, g_processed);
        if (it > 0u) {
            atomicAdd(s.local_iterations, it);
            atomicAdd(s.evaluated, evaluated_sum);
        }
        if (moved_sum > 0u) {
            // The next pass runs this block and those across the faces where elements moved.
            schedule_block(bc, nblocks, block_count, pass + 1u);
            for (int f = 0; f < 6; f++) {
                if ((g_faces & (1u << f)) == 0u) continue;
                ivec3 step = ((f & 1) == 0) ? -AXIS_STEP[f >> 1] : AXIS_STEP[f >> 1];
                schedule_block(bc + step, nblocks, block_count, pass + 1u);
            }
            atomicAdd(s.moved, moved_sum);
            atomicMax(s.max_move_bits, g_max_move);
            atomicMin(s.bbox_min_x, g_min[0]); atomicMin(s.bbox_min_y, g_min[1]); atomicMin(s.bbox_min_z, g_min[2]);
            atomicMax(s.bbox_max_x, g_max[0]); atomicMax(s.bbox_max_y, g_max[1]); atomicMax(s.bbox_max_z, g_max[2]);
        }
    }
}
