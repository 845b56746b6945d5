#version 460
// variants: BRICKED
// Manipulation (stage 1): pins grid elements and moves them, or releases pins. Writes both
// ping-pong images so that they keep agreeing outside the ChainMail region. BRICKED: the
// elements' bricks were made resident first (the host asks for them), found in the page table.
#include "common.glsl"

layout(local_size_x = 64) in;

layout(set = 0, binding = 0, rgba32f) uniform image3D grid_a;
layout(set = 0, binding = 1, rgba32f) uniform image3D grid_b;
struct GrabEntry {
    uint x, y, z;
    uint op;       // 1 = pin and add `move`, 2 = release the pin
};
layout(set = 0, binding = 2, std430) readonly buffer Entries { GrabEntry entries[]; };

#ifdef BRICKED
#define PAGE_BINDING 3
#include "bricks_page.glsl"
// The deformation-start atlas: a grabbed element's texel before the grab, with the marker of
// the deformation that follows (pc.count.y, its first pass), for brick_restore.comp.
layout(set = 0, binding = 4, rgba32f) uniform writeonly image3D start;
#endif
#include "grid_io.glsl"

layout(push_constant) uniform Push {
    vec4 move;     // xyz = displacement added to pinned elements
    uvec4 count;   // x = number of entries, y = the following deformation's first pass (BRICKED)
} pc;

void main() {
    uint i = gl_GlobalInvocationID.x;
    if (i >= pc.count.x) return;
    GrabEntry g = entries[i];
    ivec3 e = ivec3(g.x, g.y, g.z);
#ifdef BRICKED
    uint sl = slot_of(e);
    if (sl == NOT_RESIDENT) return;
#else
    uint sl = 0u;
#endif
    vec4 t = GRID_LOAD_IN(grid_a, sl, e);
    uint flags = floatBitsToUint(t.w);
#ifdef BRICKED
    GRID_STORE_IN(start, sl, e, vec4(t.xyz, uintBitsToFloat((flags & HELD_BITS) | (pc.count.y & PASS_MASK))));
#endif
    if (g.op == 1u) {
        precise vec3 d = t.xyz + pc.move.xyz;
        t = vec4(d, uintBitsToFloat(flags | PINNED_BIT));
    } else {
        t.w = uintBitsToFloat(flags & ~PINNED_BIT);
    }
    GRID_STORE_IN(grid_a, sl, e, t);
    GRID_STORE_IN(grid_b, sl, e, t);
}
