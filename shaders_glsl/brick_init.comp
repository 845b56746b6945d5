#version 460
// Initialises the bricks the last allocation step made resident: each element's material into
// the material atlas (classified from the volume, or taken from the given index: tissue.glsl),
// every element at rest with the FIXED flag where its material is fixed in both ping-pong
// atlases, and the start atlas zero. One workgroup per brick, dispatched indirectly.
#define BRICKED 1
#include "common.glsl"
#define PAGE_BINDING 0
#define BRICKS_BINDING 1
#include "bricks.glsl"
#define MATERIAL_INDEX_BINDING 4
#define MATERIAL_TABLE_BINDING 5
#define MATERIAL_COEFF_BINDING 9
#define MATERIAL_ATLAS_BINDING 7
#define TISSUE_VOLUME_BINDING 8
#define MATERIAL_ATLAS_QUALIFIER writeonly
#define MATERIAL_ATLAS_WRITER 1
#include "tissue.glsl"

layout(local_size_x = 64) in;

layout(set = 0, binding = 2, rgba32f) uniform writeonly image3D pool_a;
layout(set = 0, binding = 3, rgba32f) uniform writeonly image3D pool_b;
layout(set = 0, binding = 6, rgba32f) uniform writeonly image3D pool_start;

layout(push_constant) uniform Push { ivec4 grid_dims; } pc;

void main() {
    uint slot = data[bs.off_fresh + gl_WorkGroupID.x];
    uint b = data[bs.off_slot_brick + slot];
    ivec3 bdims = brick_dims(pc.grid_dims.xyz);
    ivec3 base = brick_coord(b, bdims) * BRICK;
    uint count = uint(BRICK * BRICK * BRICK);
    for (uint i = gl_LocalInvocationIndex; i < count; i += 64u) {
        ivec3 l = ivec3(int(i) % BRICK, (int(i) / BRICK) % BRICK, int(i) / (BRICK * BRICK));
        ivec3 e = base + l;
        uint flags = 0u;
        uint m = 0u;
        if (all(lessThan(e, pc.grid_dims.xyz))) {
            m = source_material(e);
            flags = materials[m].anchored != 0.0 ? FIXED_BIT : 0u;
        }
        vec4 rest = vec4(0.0, 0.0, 0.0, uintBitsToFloat(flags));
        ivec3 t = slot_origin(slot) + l;
        imageStore(pool_a, t, rest);
        imageStore(pool_b, t, rest);
        imageStore(pool_start, t, vec4(0.0));
        imageStore(material_atlas, t, uvec4(m));
    }
}
