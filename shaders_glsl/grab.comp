#version 460
// Manipulation (stage 1): pins grid elements and moves them, or releases pins. Writes both
// ping-pong images so that they keep agreeing outside the ChainMail region.
#include "common.glsl"

layout(local_size_x = 64) in;

layout(set = 0, binding = 0, rgba32f) uniform image3D grid_a;
layout(set = 0, binding = 1, rgba32f) uniform image3D grid_b;
struct GrabEntry {
    uint x, y, z;
    uint op;       // 1 = pin and add `move`, 2 = release the pin
};
layout(set = 0, binding = 2, std430) readonly buffer Entries { GrabEntry entries[]; };

layout(push_constant) uniform Push {
    vec4 move;     // xyz = displacement added to pinned elements
    uvec4 count;   // x = number of entries
} pc;

void main() {
    uint i = gl_GlobalInvocationID.x;
    if (i >= pc.count.x) return;
    GrabEntry g = entries[i];
    ivec3 e = ivec3(g.x, g.y, g.z);
    vec4 t = imageLoad(grid_a, e);
    uint flags = floatBitsToUint(t.w);
    if (g.op == 1u) {
        precise vec3 d = t.xyz + pc.move.xyz;
        t = vec4(d, uintBitsToFloat(flags | PINNED_BIT));
    } else {
        t.w = uintBitsToFloat(flags & ~PINNED_BIT);
    }
    imageStore(grid_a, e, t);
    imageStore(grid_b, e, t);
}
