#version 460
// Restores the state from before the current deformation (a grab whose ChainMail the full pool
// cut short): every element whose deformation-start texel carries this deformation's marker
// (its first pass number, written by grab.comp for the grabbed elements and by chainmail.comp
// the first time an element moves) gets its start displacement and its held flags back, in both
// ping-pong atlases. The pass bits are kept: they lie before every later deformation's first
// pass. One workgroup per resident brick, dispatched indirectly.
#include "common.glsl"
#define PAGE_BINDING 0
#define BRICKS_BINDING 1
#include "bricks.glsl"

layout(local_size_x = 64) in;

layout(set = 0, binding = 2, rgba32f) uniform image3D pool_a;
layout(set = 0, binding = 3, rgba32f) uniform image3D pool_b;
layout(set = 0, binding = 4, rgba32f) uniform readonly image3D pool_start;

layout(push_constant) uniform Push {
    ivec4 grid_dims;   // xyz = grid dims, w = the deformation's first pass
} pc;

void main() {
    uint b = data[bs.off_resident + gl_WorkGroupID.x];
    ivec3 bdims = brick_dims(pc.grid_dims.xyz);
    ivec3 bc = brick_coord(b, bdims);
    uint slot = imageLoad(page_table, bc).r;
    uint marker = uint(pc.grid_dims.w) & PASS_MASK;
    uint count = uint(BRICK * BRICK * BRICK);
    for (uint i = gl_LocalInvocationIndex; i < count; i += 64u) {
        ivec3 l = ivec3(int(i) % BRICK, (int(i) / BRICK) % BRICK, int(i) / (BRICK * BRICK));
        ivec3 t = slot_origin(slot) + l;
        vec4 st = imageLoad(pool_start, t);
        uint m = floatBitsToUint(st.w);
        if ((m & PASS_MASK) != marker) continue;
        vec4 cur = imageLoad(pool_a, t);
        uint pass_bits = floatBitsToUint(cur.w) & PASS_MASK;
        vec4 v = vec4(st.xyz, uintBitsToFloat((m & HELD_BITS) | pass_bits));
        imageStore(pool_a, t, v);
        imageStore(pool_b, t, v);
    }
}
