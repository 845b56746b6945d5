#version 460
// Releases bricks that have returned to rest: a brick whose elements, and the elements just
// across its faces, all lie within eps * h of rest and none of which is pinned, gives its slot
// back to the free stack and leaves the page table and the resident list. Mode 0 (one workgroup
// per resident brick) marks; mode 1 (one workgroup) compacts the resident list.
#include "common.glsl"
#define PAGE_BINDING 0
#define BRICKS_BINDING 1
#include "bricks.glsl"

layout(local_size_x = 64) in;

layout(set = 0, binding = 2, rgba32f) uniform readonly image3D pool;

layout(push_constant) uniform Push {
    ivec4 grid_dims;   // xyz = grid dims, w = mode
    vec4 tol;          // xyz = eps * h per axis
} pc;

shared uint g_keep;
#include "brick_compact.glsl"

vec4 load(ivec3 e) {
    uint s = slot_of(e);
    return s == NOT_RESIDENT ? vec4(0.0) : imageLoad(pool, texel_in(s, e));
}

bool at_rest(vec4 t) {
    return (floatBitsToUint(t.w) & PINNED_BIT) == 0u && all(lessThanEqual(abs(t.xyz), pc.tol.xyz));
}

void main() {
    ivec3 bdims = brick_dims(pc.grid_dims.xyz);
    uint lid = gl_LocalInvocationIndex;
    // The release marks live in the fresh list's space, one per slot (no allocation runs now).
    if (pc.grid_dims.w == 0) {
        if (lid == 0u) g_keep = 0u;
        barrier();
        uint b = data[bs.off_resident + gl_WorkGroupID.x];
        ivec3 base = brick_coord(b, bdims) * BRICK;
        int side = BRICK + 2;
        uint count = uint(side * side * side);
        for (uint i = lid; i < count; i += 64u) {
            ivec3 l = ivec3(int(i) % side, (int(i) / side) % side, int(i) / (side * side)) - 1;
            ivec3 e = base + l;
            if (any(lessThan(e, ivec3(0))) || any(greaterThanEqual(e, pc.grid_dims.xyz))) continue;
            // Inside the brick, plus the one layer across each face (not the edges' corners).
            int outside = int(l.x < 0 || l.x >= BRICK) + int(l.y < 0 || l.y >= BRICK) + int(l.z < 0 || l.z >= BRICK);
            if (outside > 1) continue;
            if (!at_rest(load(e))) atomicOr(g_keep, 1u);
        }
        barrier();
        if (lid == 0u) {
            uint slot = imageLoad(page_table, brick_coord(b, bdims)).r;
            data[bs.off_fresh + slot] = g_keep == 0u ? 1u : 0u;
        }
        return;
    }
    // Mode 1: compaction, one workgroup.
    compact_released(bdims);
}
