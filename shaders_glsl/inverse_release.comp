#version 460
// Releases inverse bricks that no resident forward brick reaches any more (inverse_reach.glsl):
// where every forward element is at rest or not resident, x + d(x) = y has x = y, so u = 0
// there, which is what a brick that is not resident reads as. Mode 0 (one workgroup per
// resident inverse brick) marks, mode 1 (one workgroup) compacts (brick_compact.glsl). Runs
// before inverse_request.comp, with the same bindings and push constants (w of inv_dims: mode).
#define PAGE_BINDING 0
#define BRICKS_BINDING 1
#include "bricks.glsl"

layout(local_size_x = 64) in;

layout(set = 0, binding = 2, std430) readonly buffer ForwardBricks { uint fwd_words[]; };
layout(set = 0, binding = 3, std430) readonly buffer Check { uint check_words[]; };

layout(push_constant) uniform Push {
    ivec4 fwd_dims;
    ivec4 inv_dims;  // xyz = inverse dims, w = mode
    vec4 box;
} pc;

#include "inverse_reach.glsl"
#include "brick_compact.glsl"

shared uint g_keep;

void main() {
    ivec3 ibd = brick_dims(pc.inv_dims.xyz);
    uint lid = gl_LocalInvocationIndex;
    if (pc.inv_dims.w == 0) {
        if (lid == 0u) g_keep = 0u;
        barrier();
        uint ib = data[bs.off_resident + gl_WorkGroupID.x];
        ivec3 ic = brick_coord(ib, ibd);
        // Resident forward bricks: word 2 of the header is their count, the list at word 15.
        uint nf = fwd_words[2];
        for (uint i = lid; i < nf; i += 64u) {
            ivec3 b0, b1;
            inverse_bricks_reached(fwd_words[BRICK_STATE_WORDS + fwd_words[15] + i], b0, b1);
            if (all(greaterThanEqual(ic, b0)) && all(lessThanEqual(ic, b1))) atomicOr(g_keep, 1u);
        }
        barrier();
        if (lid == 0u) {
            uint slot = imageLoad(page_table, ic).r;
            data[bs.off_fresh + slot] = g_keep == 0u ? 1u : 0u;
        }
        return;
    }
    compact_released(ibd);
    // Mode 2: the frame's first release step; what the allocations after it append starts here.
    if (pc.inv_dims.w == 2 && lid == 0u) bs.first_fresh = bs.resident;
}
