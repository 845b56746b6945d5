// The GPU-side control block of a GPU-driven pass loop (ChainMail and relaxation), std430, all
// uint. Mirrored by `PassState` in src/stages/passes.rs, field for field.
struct PassState {
    uint pass;            // number of the pass now running (global per loop, never reset; starts at 1)
    uint dispatch_x;      // vkCmdDispatchIndirect arguments of the next pass
    uint dispatch_y;
    uint dispatch_z;
    uint moved;           // elements moved in the current pass (atomic)
    uint bbox_min_x;      // bounding box of this pass's moved elements (atomicMin / atomicMax),
    uint bbox_min_y;      // max inclusive
    uint bbox_min_z;
    uint bbox_max_x;
    uint bbox_max_y;
    uint bbox_max_z;
    uint region_min_x;    // active region: union of all regions so far, grown by one; max exclusive
    uint region_min_y;
    uint region_min_z;
    uint region_max_x;
    uint region_max_y;
    uint region_max_z;
    uint passes_run;      // passes of this run that had work
    uint moved_total;     // sum of moved counts, low word (moved_total_hi holds the carries)
    uint converged;       // 1 once a pass moved nothing
    uint last_moved;      // moved count of the last pass that ran
    uint max_passes;      // the pass cap: no pass runs beyond it
    uint log_capacity;    // entries of the per-pass log
    uint max_move_bits;   // float bits of this pass's largest move in units of h (atomicMax)
    uint last_max_move_bits;  // ... of the last pass that ran
    uint peak_max_move_bits;  // ... largest over the run
    uint first_pass;      // number of this run's first pass: flags >= it mean "moved in this run"
    uint processed;       // elements the current pass processed (atomic; logged by the step)
    uint moved_total_hi;  // high word of moved_total: the sum is 64-bit
    uint local_iterations;        // block schedule: local iterations of the current pass, over its blocks (atomic)
    uint evaluated;               // block schedule: rule applications of the current pass (atomic)
    uint local_iterations_total;  // ... over the run
    uint evaluated_total;         // ... over the run, low word (evaluated_total_hi holds the carries)
    uint evaluated_total_hi;
    uint block_list[2];           // block schedule: blocks listed for the passes of each parity (atomic)
    uint loop_cap;                // 1 once a pass kernel found its loops cut short (LOOP_CAP_CANARY)
};

// Lavapipe (Mesa's gallivm) counts the loop iterations of one subgroup's run of a shader and,
// past 65 535, ends every loop after its next iteration, silently. A loop of two iterations
// (a count the compiler cannot know) at the end of a pass kernel then runs once: the kernel's
// loops may have been cut short, and the pass loop stops with an error (stages::passes). On a
// driver without such a cap it always runs twice. Its count (2, or 3 in a run that began at
// pass 2^32 - 1) is read from the control block so that no compiler unrolls the loop; should one
// ever do so, `chainmail_gpu a_pass_cut_short_by_the_loop_cap_is_an_error_not_a_result` fails.
#define LOOP_CAP_CANARY() { \
    uint two_ = 2u + uint(s.first_pass == 0xffffffffu), ran_ = 0u; \
    for (uint i_ = 0u; i_ < two_; i_++) ran_++; \
    if (ran_ < two_) atomicOr(s.loop_cap, 1u); }

// Folds a thread's move (units of h, non-negative) into the workgroup's shared maximum.
#define MOVE_BITS(m) floatBitsToUint(max(m, 0.0))

// A run of elements along z that one invocation of a dense per-element pass takes (relax.comp
// RED_BLACK, chainmail.comp; RUN_Z, `--z-run`, vk::z_run_for): its moves are counted in
// registers and folded into the workgroup's shared counters (g_processed, g_moved, g_max_move,
// g_min, g_max, which the kernel declares) once per run: on lavapipe each shared atomic is a loop over
// the subgroup's lanes (docs/PERFORMANCE.md, "Relaxation in runs along z; the coefficients in
// a uniform block").
struct RunCount { uint processed; uint moved; float most; uvec3 lo; uvec3 hi; };
RunCount run_count() { return RunCount(0u, 0u, 0.0, uvec3(0xffffffffu), uvec3(0u)); }
void run_moved(inout RunCount c, uvec3 e, float move_h) {
    c.moved++;
    c.most = max(c.most, move_h);
    c.lo = min(c.lo, e);
    c.hi = max(c.hi, e);
}
#define FOLD_RUN(c) { \
    if ((c).processed > 0u) atomicAdd(g_processed, (c).processed); \
    if ((c).moved > 0u) { \
        atomicAdd(g_moved, (c).moved); \
        atomicMax(g_max_move, MOVE_BITS((c).most)); \
        atomicMin(g_min[0], (c).lo.x); atomicMin(g_min[1], (c).lo.y); atomicMin(g_min[2], (c).lo.z); \
        atomicMax(g_max[0], (c).hi.x); atomicMax(g_max[1], (c).hi.y); atomicMax(g_max[2], (c).hi.z); \
    } }
