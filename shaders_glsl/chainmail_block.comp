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
// block that moved in the iteration before (the mover lists it) or a pinned one. An element
// that moved carries this pass's number. Moves of at most eps * h are dropped.
//
// Shared memory: 10³ elements of displacement (3 floats) and a word of facts (16,000 bytes), the
// 256-material table (4,096), 512 wake bits and 512 pin bits (128), three iteration lists of
// 256 (3,072) and counters (80): 23,376 bytes (CHAINMAIL_BLOCK_SHARED_BYTES in
// stages/chainmail.rs, checked against the device's limit; Vulkan promises only 16 KiB,
// lavapipe and the GPUs of this decade have 32 KiB or more).
//
// Workgroup: `wg` invocations per block, any number (the pipeline gives [wg, 1, 1]; the grid
// kernels' shape does not apply): 64 on a GPU, 16 on a CPU device (vk/options.rs,
// block_workgroup_for, says why not eight on lavapipe), more for a scene whose loops
// would pass lavapipe's loop cap (stages/chainmail.rs, block_loop_iterations, counts this
// kernel's loops: keep it true when a loop is added here).
#include "common.glsl"
#include "chainmail_rule.glsl"
#ifdef BRICKED
#define MATERIAL_COEFF_BINDING 11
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

// The facts word of a shared element.
const uint MAT_MASK = 0xffffu;        // material index
const uint EXISTS = 1u << 16;         // inside the grid (corners and edges of the halo are not read)
const uint PINNED = 1u << 17;
const uint HELD = 1u << 18;           // pinned or fixed: never moves
const uint WOKE_PASS = 1u << 19;      // moved in the previous pass
const uint FIXED = 1u << 20;          // of a fixed material (with PINNED: the held bits as read)
const uint MOVED_BEFORE = 1u << 21;   // moved in this deformation: its start texel is saved
const uint MOVED_NOW = 1u << 22;      // moved in this pass
const uint REPAIR = 1u << 23;         // awake in the first local iteration (repair, in the region)

// An element: xyz = its displacement's float bits, w = its facts word. One 16-byte word, so that
// a neighbour is one shared load (on lavapipe each is a loop over the subgroup's lanes).
shared uvec4 sd[NS];
// The material table's (amin, amax, shear), all of it (stages/tissue.rs MAX_TABLE: 256
// materials fit the one-byte index): one shared load per lookup, and no second path for large
// tables (on lavapipe a branch costs its code whether taken or not).
const uint MAX_MATERIALS = 256u;
shared vec4 m_coeff[MAX_MATERIALS];  // 16-byte words first: no padding before the words after
shared uint g_eval[3];
shared uint g_mov[3];
shared uint s_awake[NB / 32u];   // bit i: block element i is on a list of an iteration to come
shared uint s_pin_adj[NB / 32u]; // bit i: a neighbour of block element i is pinned (awake in every iteration)
// The elements each local iteration rules on, as lists: iteration t reads list t % 3 (its
// length in s_count[t % 4]); movers of iteration t append the neighbours they wake to list
// t + 1, an element beside a pin appends itself to list t + 2. So list u is written in
// iterations u - 2 and u - 1 and read in u; with three lists and four counts a list is written
// again only after the barrier that ends its reading, and a count is reset (in iteration u + 1,
// as u + 4's) only after every invocation read it.
shared uint s_list[3][NB / 2u];
shared uint s_count[4];
shared uint g_max_move;
shared uint g_min[3];
shared uint g_max[3];
shared uint g_processed;
shared uint g_faces;  // bit f: an element on face f (-x, +x, -y, +y, -z, +z) moved in this pass
shared uint g_requests;  // BRICKED: brick_faces bits of the moved or pinned elements (request_faces)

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

vec3 coeff_of(uint info) { return m_coeff[info & (MAX_MATERIALS - 1u)].xyz; }

// Narrows [lo, hi] by neighbour n (0..5: -x, +x, -y, +y, -z, +z) of the shared element si;
// one outside the grid (EXISTS clear) leaves it unchanged. Called with constant n.
void narrow_by(inout vec3 lo, inout vec3 hi, vec3 ce, int si, int n) {
    uvec4 nv = sd[si + NSTEP[n]];
    int axis = n >> 1;
    narrow_box(lo, hi, ce, coeff_of(nv.w), uintBitsToFloat(nv.xyz), (nv.w & EXISTS) != 0u, axis,
               (n & 1) == 0 ? -1 : 1, pc.h[axis]);
}

// The facts word of element e at texel t, of material `material`, in pass `pass`.
uint element_info(vec4 t, uint material, ivec3 e, uint pass, bool repair, ivec3 rmin, ivec3 rmax) {
    uint f = floatBitsToUint(t.w);
    uint np = f & PASS_MASK;
    uint info = EXISTS | (material & MAT_MASK);
    if ((f & PINNED_BIT) != 0u) info |= PINNED;
    if ((f & HELD_BITS) != 0u) info |= HELD;
    if ((f & FIXED_BIT) != 0u) info |= FIXED;
    if (np != 0u && np + 1u == pass) info |= WOKE_PASS;
    if (np != 0u && np >= s.first_pass) info |= MOVED_BEFORE;
    if (repair && all(greaterThanEqual(e, rmin)) && all(lessThan(e, rmax))) info |= REPAIR;
    return info;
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
        g_max_move = 0u; g_processed = 0u; g_faces = 0u; g_requests = 0u;
        g_min[0] = 0xffffffffu; g_min[1] = 0xffffffffu; g_min[2] = 0xffffffffu;
        g_max[0] = 0u; g_max[1] = 0u; g_max[2] = 0u;
    }
    for (uint q = lid; q < NB / 32u; q += wg) { s_awake[q] = 0u; s_pin_adj[q] = 0u; }
    for (uint q = lid; q < 4u; q += wg) s_count[q] = 0u;
    for (uint q = lid; q < min(uint(tissue.grid.w), MAX_MATERIALS); q += wg) {
        m_coeff[q] = vec4(coeff_of_material(q), 0.0);
    }
    // Load the block, then its face halo (the halo's edges and corners are never read). The
    // block's own elements lie in its brick, whose slot is known: they read its atlas
    // (material_in) without material_of's classification of an element of a brick that is not
    // resident, which only the halo needs (on lavapipe a branch costs its code whether a lane
    // takes it or not, so the split also keeps that code out of the block's loop).
    for (uint i = lid; i < NB; i += wg) {
        ivec3 l = ivec3(int(i) % B, (int(i) / B) % B, int(i) / (B * B));
        ivec3 e = base + l;
        uint info = 0u;
        vec3 d = vec3(0.0);
        if (all(lessThan(e, dims))) {
            vec4 t = GRID_LOAD_IN(src, sl, e);
            info = element_info(t, material_in(sl, e), e, pass, repair, rmin, rmax);
            d = t.xyz;
        }
        sd[sidx(l)] = uvec4(floatBitsToUint(d), info);
    }
    for (uint i = lid; i < 6u * uint(B * B); i += wg) {
        ivec3 l = face_halo_element(i, B);
        ivec3 e = base + l;
        uint info = 0u;
        vec3 d = vec3(0.0);
        if (all(greaterThanEqual(e, ivec3(0))) && all(lessThan(e, dims))) {
            vec4 t = load_src(e);
            info = element_info(t, material_of(e), e, pass, repair, rmin, rmax);
            d = t.xyz;
        }
        sd[sidx(l)] = uvec4(floatBitsToUint(d), info);
    }
    barrier();

    // Who is awake in the first local iteration of its colour (a neighbour moved in the
    // previous pass or is pinned, or a repair): on the list of that iteration; who beside a pin
    // (awake in every one): a bit of `s_pin_adj`. Later local iterations are woken by the
    // elements that move, which put their neighbours on the next iteration's list.
    for (uint i = lid; i < NB; i += wg) {
        ivec3 l = ivec3(int(i) % B, (int(i) / B) % B, int(i) / (B * B));
        int si = sidx(l);
        uint info = sd[si].w;
        if ((info & EXISTS) == 0u || (info & HELD) != 0u) continue;
        bool awake = (info & REPAIR) != 0u;
        bool pin_adj = false;
        [[unroll]] for (int n = 0; n < 6; n++) {
            uint ni = sd[si + NSTEP[n]].w;
            bool exists = (ni & EXISTS) != 0u;
            awake = awake || (exists && (ni & (PINNED | WOKE_PASS)) != 0u);
            pin_adj = pin_adj || (exists && (ni & PINNED) != 0u);
        }
        uint bit = 1u << (i & 31u);
        if (pin_adj) atomicOr(s_pin_adj[i >> 5], bit);
        if (awake) {
            uint colour = uint(l.x + l.y + l.z) & 1u;
            s_list[colour][atomicAdd(s_count[colour], 1u)] = i;
            atomicOr(s_awake[i >> 5], bit);
        }
    }
    barrier();

    // Local iterations, red-black: iteration t rules on the elements of colour t & 1 (the
    // parity of x + y + z), whose six neighbours are all of the other colour, so each updates
    // in place with one barrier per iteration. The iteration takes only the elements on its
    // list, `wg` at a time: on a SIMD CPU (lavapipe) a branch costs its code whether a lane takes
    // it or not, and a loop stops when no lane of the subgroup goes on, so the work of an
    // iteration follows its awake elements, not the block's 256 of the colour.
    uint t = 0u;        // iterations run (both colours' first run even when empty)
    uint it = 0u;       // iterations that ruled on an element (reported)
    uint moved_sum = 0u;
    uint evaluated_sum = 0u;
    while (true) {
        uint ev = 0u, mvc = 0u;
        float mm = 0.0;
        uint n_list = s_count[t % 4u];
        uint ls = t % 3u;
        if (lid == 0u) s_count[(t + 3u) % 4u] = 0u;  // list t + 3's count: last read in t - 1
        for (uint q = lid; q < n_list; q += wg) {
            uint i = s_list[ls][q];
            ivec3 l = ivec3(int(i) & 7, (int(i) >> 3) & 7, int(i) >> 6);
            int si = sidx(l);
            uvec4 me = sd[si];
            uint info = me.w;
            uint bit = 1u << (i & 31u);
            if ((s_pin_adj[i >> 5] & bit) != 0u) {
                // Beside a pin: awake in every iteration of its colour (its bit stays set).
                s_list[(t + 2u) % 3u][atomicAdd(s_count[(t + 2u) % 4u], 1u)] = i;
            } else {
                atomicAnd(s_awake[i >> 5], ~bit);
            }
            vec3 d = uintBitsToFloat(me.xyz);
            ev++;
            vec3 ce = coeff_of(info);
            vec3 lo, hi;
            rule_open(lo, hi);
            // The six neighbours as straight-line code (a neighbour outside the grid is masked).
            narrow_by(lo, hi, ce, si, 0);
            narrow_by(lo, hi, ce, si, 1);
            narrow_by(lo, hi, ce, si, 2);
            narrow_by(lo, hi, ce, si, 3);
            narrow_by(lo, hi, ce, si, 4);
            narrow_by(lo, hi, ce, si, 5);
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
            sd[si] = uvec4(floatBitsToUint(v), info | MOVED_NOW | MOVED_BEFORE);
            // Wake its neighbours in the block (the other colour) for the next iteration.
            [[unroll]] for (int n = 0; n < 6; n++) {
                ivec3 m = l + (((n & 1) == 0) ? -AXIS_STEP[n >> 1] : AXIS_STEP[n >> 1]);
                if (all(greaterThanEqual(m, ivec3(0))) && all(lessThan(m, ivec3(B)))) {
                    uint mi = uint(m.x + B * (m.y + B * m.z));
                    uint mf = sd[sidx(m)].w;
                    if ((mf & EXISTS) == 0u || (mf & HELD) != 0u) continue;
                    uint mbit = 1u << (mi & 31u);
                    if ((atomicOr(s_awake[mi >> 5], mbit) & mbit) == 0u)
                        s_list[(t + 1u) % 3u][atomicAdd(s_count[(t + 1u) % 4u], 1u)] = mi;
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

    // Write the block back; moved elements carry this pass's number. The box and the faces of
    // the moves gather in registers, then go to shared memory once per invocation.
    uint processed = 0u;
    uvec3 box_lo = uvec3(0xffffffffu), box_hi = uvec3(0u);
    uint faces = 0u, requests = 0u;
    for (uint i = lid; i < NB; i += wg) {
        ivec3 l = ivec3(int(i) % B, (int(i) / B) % B, int(i) / (B * B));
        int si = sidx(l);
        uvec4 me = sd[si];
        uint info = me.w;
        if ((info & EXISTS) == 0u) continue;
        ivec3 e = base + l;
        processed++;
        bool now = (info & MOVED_NOW) != 0u;
        if (now || (info & WOKE_PASS) != 0u) {
            // Moved now, or in the previous pass only: then `dst` still holds its texel from
            // before that, so it gets the texel as read (its displacement, its held bits and
            // the previous pass's number). A held element never moves: its bits as read.
            uint held = ((info & PINNED) != 0u ? PINNED_BIT : 0u) | ((info & FIXED) != 0u ? FIXED_BIT : 0u);
            uint np = (now ? pass : pass - 1u) & PASS_MASK;
            GRID_STORE_IN(dst, sl, e, vec4(uintBitsToFloat(me.xyz), uintBitsToFloat(held | np)));
        }
        if (now) {
            box_lo = min(box_lo, uvec3(e));
            box_hi = max(box_hi, uvec3(e));
            [[unroll]] for (int a = 0; a < 3; a++) {
                faces |= (l[a] == 0 ? 1u : 0u) << (2 * a);
                faces |= (l[a] == B - 1 ? 1u : 0u) << (2 * a + 1);
            }
        }
        // Otherwise it moved neither now nor in the previous pass: both images hold the same
        // texel already (the block ran in every pass after its elements' last moves).
#ifdef BRICKED
        requests |= (info & (MOVED_NOW | PINNED)) != 0u ? brick_faces(e) : 0u;
#endif
    }
    if (box_hi.x >= box_lo.x) {
        atomicMin(g_min[0], box_lo.x); atomicMin(g_min[1], box_lo.y); atomicMin(g_min[2], box_lo.z);
        atomicMax(g_max[0], box_hi.x); atomicMax(g_max[1], box_hi.y); atomicMax(g_max[2], box_hi.z);
    }
    if (faces != 0u) atomicOr(g_faces, faces);
#ifdef BRICKED
    if (requests != 0u) atomicOr(g_requests, requests);
#endif
    if (processed > 0u) atomicAdd(g_processed, processed);
    barrier();
    if (lid == 0u) {
#ifdef BRICKED
        // The bricks across the faces its moved and pinned elements lie on (request_faces).
        if (g_requests != 0u) request_faces(base / BRICK, g_requests, bdims);
#endif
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
    LOOP_CAP_CANARY();
}
