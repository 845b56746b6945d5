#version 460
// Dense grids of at most 16 materials: each element's material and its six face neighbours' in
// one word (stages::tissue::MaterialNeighbours), so that relax.comp and the global ChainMail pass
// (chainmail.comp) read one texel where they read seven bytes of the material index
// (tissue.glsl, materials_around). Bits 0-3: the element's material; bits 4 + 4k .. 7 + 4k:
// neighbour k's (k = 0 .. 5: -x, +x, -y, +y, -z, +z), the element's own where there is no such
// neighbour (outside the grid). Bits 28-31 are zero. Written once at setup (materials are
// attached to the grid's elements and never move). CPU reference:
// reference::tissue::neighbour_codes.
#include "common.glsl"

layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(set = 0, binding = 0) uniform usampler3D material_index;
layout(set = 0, binding = 1, r32ui) uniform writeonly uimage3D material_neighbours;

layout(push_constant) uniform Push { ivec4 dims; } pc;   // xyz = grid dims

void main() {
    ivec3 e = ivec3(gl_GlobalInvocationID);
    if (any(greaterThanEqual(e, pc.dims.xyz))) return;
    uint me = texelFetch(material_index, e, 0).r;
    uint code = me & 15u;
    for (int k = 0; k < 6; k++) {
        ivec3 q = e + (((k & 1) == 0) ? -1 : 1) * AXIS_STEP[k >> 1];
        bool inside = all(greaterThanEqual(q, ivec3(0))) && all(lessThan(q, pc.dims.xyz));
        uint m = texelFetch(material_index, clamp(q, ivec3(0), pc.dims.xyz - 1), 0).r;
        code |= ((inside ? m : me) & 15u) << (4 + 4 * k);
    }
    imageStore(material_neighbours, e, uvec4(code));
}
