#version 460
// variants: BRICKED
// The one-thread step after each pass of a GPU-driven loop (ChainMail, relaxation): logs the
// pass's moved count and largest move, grows the active region (union of all regions so far,
// grown by one element) and writes the next pass's vkCmdDispatchIndirect arguments. The loop has
// converged after `dims.w` consecutive passes that moved nothing (1 for ChainMail and Jacobi
// relaxation, 2 for red-black relaxation: one pass of each colour); then, or when the pass cap
// is reached, the next pass gets zero groups. The host reads this state
// once per batch of passes, never per pass. BRICKED: the next pass runs over every resident
// brick (the allocation step before this made the requested ones resident).
#include "pass_state.glsl"
#ifdef BRICKED
#define PAGE_BINDING 2
#define BRICKS_BINDING 3
#include "bricks.glsl"
#endif

layout(local_size_x = 1) in;

layout(set = 0, binding = 0, std430) coherent buffer State { PassState s; };
// Per pass that ran: (moved count, float bits of the largest move in units of h, elements
// processed, local iterations (block schedule; else 0)).
layout(set = 0, binding = 1, std430) buffer PassLog { uvec4 pass_log[]; };

layout(push_constant) uniform Push {
    uvec4 dims;        // xyz = grid dims, w = consecutive passes that move nothing to converge
    uvec4 local_size;  // xyz = the pass's workgroup size, w = block side of a block pass (bits 0-15;
                       // 0: per element) | EVERY_PASS_BLOCKS

} pc;

// Set in local_size.w: every pass runs the blocks that meet the region (relaxation in blocks),
// not the blocks the previous pass listed (ChainMail's block schedule).
const uint EVERY_PASS_BLOCKS = 1u << 16;

void main() {
    bool ran = s.dispatch_x > 0u && s.dispatch_y > 0u && s.dispatch_z > 0u;
    if (ran) {
        uint moved = s.moved;
        // The previous pass of this run moved nothing too (read before this pass is logged).
        bool quiet_before = s.passes_run > 0u && s.last_moved == 0u;
        if (s.passes_run < s.log_capacity) {
            pass_log[s.passes_run] = uvec4(moved, s.max_move_bits, s.processed, s.local_iterations);
        }
        s.last_max_move_bits = s.max_move_bits;
        s.peak_max_move_bits = max(s.peak_max_move_bits, s.max_move_bits);
        s.passes_run += 1u;
        uint before = s.moved_total;
        s.moved_total = before + moved;
        if (s.moved_total < before) s.moved_total_hi += 1u;
        s.local_iterations_total += s.local_iterations;
        uint ebefore = s.evaluated_total;
        s.evaluated_total = ebefore + s.evaluated;
        if (s.evaluated_total < ebefore) s.evaluated_total_hi += 1u;
        s.last_moved = moved;
        s.pass += 1u;
        if (moved == 0u) {
            if (pc.dims.w <= 1u || quiet_before) s.converged = 1u;
        } else {
            uvec3 bmin = uvec3(s.bbox_min_x, s.bbox_min_y, s.bbox_min_z);
            uvec3 bmax = uvec3(s.bbox_max_x, s.bbox_max_y, s.bbox_max_z) + 1u;
            uvec3 gmin = uvec3(max(ivec3(bmin) - 1, ivec3(0)));
            uvec3 gmax = min(bmax + 1u, pc.dims.xyz);
            uvec3 rmin = min(uvec3(s.region_min_x, s.region_min_y, s.region_min_z), gmin);
            uvec3 rmax = max(uvec3(s.region_max_x, s.region_max_y, s.region_max_z), gmax);
            s.region_min_x = rmin.x; s.region_min_y = rmin.y; s.region_min_z = rmin.z;
            s.region_max_x = rmax.x; s.region_max_y = rmax.y; s.region_max_z = rmax.z;
        }
    }
    uvec3 ext = uvec3(s.region_max_x - s.region_min_x, s.region_max_y - s.region_min_y, s.region_max_z - s.region_min_z);
    uvec3 groups = (ext + pc.local_size.xyz - 1u) / pc.local_size.xyz;
    uint block = pc.local_size.w & 0xffffu;
    bool listed = (pc.local_size.w & EVERY_PASS_BLOCKS) == 0u;
    if (block > 0u) {
        // Block schedule: one workgroup per block that meets the region.
        uvec3 rmin = uvec3(s.region_min_x, s.region_min_y, s.region_min_z);
        uvec3 rmax = uvec3(s.region_max_x, s.region_max_y, s.region_max_z);
        groups = (rmax + block - 1u) / block - rmin / block;
    }
#ifdef BRICKED
    uint per_brick = block > 0u ? (uint(BRICK) / block) * (uint(BRICK) / block) * (uint(BRICK) / block) : 1u;
    groups = uvec3(bs.resident * per_brick, 1u, 1u);
#endif
    if (block > 0u && ran && listed) {
        // Block schedule after the run's first pass: the blocks the last pass listed for this
        // one; the list it read is emptied for the pass after.
        groups = uvec3(s.block_list[s.pass & 1u], 1u, 1u);
        s.block_list[(s.pass + 1u) & 1u] = 0u;
    }
    if (s.converged != 0u || s.passes_run >= s.max_passes) {
        groups = uvec3(0u);
    }
    s.dispatch_x = groups.x; s.dispatch_y = groups.y; s.dispatch_z = groups.z;
    s.moved = 0u;
    s.processed = 0u;
    s.local_iterations = 0u;
    s.evaluated = 0u;
    s.max_move_bits = 0u;
    s.bbox_min_x = 0xffffffffu; s.bbox_min_y = 0xffffffffu; s.bbox_min_z = 0xffffffffu;
    s.bbox_max_x = 0u; s.bbox_max_y = 0u; s.bbox_max_z = 0u;
}
