#version 460
// The allocation step of a bricked grid, between passes: takes a slot from the free stack for
// every requested brick that is not resident, writes the page table, appends the brick to the
// resident list and to the fresh list (for brick_init.comp), and sets the init pass's indirect
// arguments. When the free stack runs dry the brick stays non-resident, `full` is set and the
// brick's request flag stays at 2 until the frame ends (BrickPool::record_begin_frame clears
// it), so a brick is refused, and counted in `refused`, once per frame however many passes ask
// for it: the deformation stops growing there. One workgroup.
#define PAGE_BINDING 0
#define BRICKS_BINDING 1
#include "bricks.glsl"

layout(local_size_x = 256) in;

layout(push_constant) uniform Push { ivec4 grid_dims; } pc;

shared uint g_taken;
shared uint g_fresh;

void main() {
    uint lid = gl_LocalInvocationIndex;
    if (lid == 0u) { g_taken = 0u; g_fresh = 0u; }
    barrier();
    uint n = bs.requested;
    uint free0 = bs.free_count;
    uint resident0 = bs.resident;
    ivec3 bdims = brick_dims(pc.grid_dims.xyz);
    for (uint i = lid; i < n; i += 256u) {
        uint b = data[bs.off_request_list + i];
        data[bs.off_request_flag + b] = 0u;
        ivec3 bc = brick_coord(b, bdims);
        if (imageLoad(page_table, bc).r != NOT_RESIDENT) continue;
        uint k = atomicAdd(g_taken, 1u);
        if (k >= free0) {
            atomicAdd(bs.refused, 1u);
            bs.full = 1u;
            data[bs.off_request_flag + b] = 2u;  // refused: not asked for again this frame
            continue;
        }
        uint slot = data[free0 - 1u - k];
        imageStore(page_table, bc, uvec4(slot));
        uint f = atomicAdd(g_fresh, 1u);
        data[bs.off_fresh + f] = slot;
        data[bs.off_slot_brick + slot] = b;
        data[bs.off_resident + resident0 + f] = b;
    }
    barrier();
    if (lid == 0u) {
        bs.free_count = free0 - min(g_taken, free0);
        bs.resident = resident0 + g_fresh;
        bs.peak = max(bs.peak, bs.resident);
        bs.allocated += g_fresh;
        bs.fresh = g_fresh;
        bs.requested = 0u;
    }
}
