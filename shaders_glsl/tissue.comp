#version 460
// variants: BRICKED
// Tissue coefficients: box-filters the volume down to the grid's resolution and classifies the
// mean through the deformation transfer function (first matching material wins; no match takes
// the last material). Output: the per-element material index, one byte per element packed four
// to a word in a storage buffer (rows padded to whole words; the host copies the buffer into the
// R8_UINT index image, so no optional storage-image format is needed). One invocation handles
// four elements along x, for one z-slab of the grid at a time. Dense grids: at setup, and it
// also initialises both forward-grid images at rest, with the FIXED flag on elements of a fixed
// material. BRICKED: the classification alone, on demand (a read-back of the whole grid's
// materials); a bricked grid classifies a brick when it becomes resident (brick_init.comp).
// The CPU reference is reference::tissue::box_filter + grid::TissueCoefficients::classify.

#include "common.glsl"

layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(set = 0, binding = 0) uniform sampler3D volume;
layout(set = 0, binding = 1, std430) writeonly buffer MaterialOut { uint packed_index[]; };
struct MaterialEntry {
    float lo, hi;          // intensity range, inclusive
    float amin, amax;
    float shear, anchored, _p1, _p2;   // anchored: 1 = a fixed material, never moves
};
struct TissueHeader { ivec4 grid; ivec4 vol; vec4 map; };   // see tissue.glsl
layout(set = 0, binding = 2, std430) readonly buffer Materials { TissueHeader tissue; MaterialEntry materials[]; };
layout(set = 0, binding = 3, std430) buffer Stats { uint unmatched; } stats;
#ifndef BRICKED
layout(set = 0, binding = 4, rgba32f) uniform writeonly image3D forward_a;
layout(set = 0, binding = 5, rgba32f) uniform writeonly image3D forward_b;
#endif

layout(push_constant) uniform Push {
    ivec4 grid;     // xyz = grid dims, w = material count
    ivec4 vol;      // xyz = volume dims
    vec4 map;       // x = scale, y = offset: a texel t means the intensity t * scale + offset
    ivec4 slab;     // x = first z of this slab, y = words per row, z = slab depth
} pc;

#define CLASSIFY_VOLUME volume
#include "classify.glsl"

uint classify(ivec3 g) {
    bool matched;
    uint m = classify_element(g, pc.grid.xyz, pc.vol.xyz, pc.map.xy, pc.grid.w, matched);
    if (!matched) atomicAdd(stats.unmatched, 1u);
#ifndef BRICKED
    vec4 rest = vec4(0.0, 0.0, 0.0, uintBitsToFloat(materials[m].anchored != 0.0 ? FIXED_BIT : 0u));
    imageStore(forward_a, g, rest);
    imageStore(forward_b, g, rest);
#endif
    return m;
}

void main() {
    ivec3 w = ivec3(gl_GlobalInvocationID);   // (word along x, y, z within the slab)
    if (w.x >= pc.slab.y || w.y >= pc.grid.y || w.z >= pc.slab.z) return;
    ivec3 g0 = ivec3(w.x * 4, w.y, w.z + pc.slab.x);
    uint word = 0u;
    for (int i = 0; i < 4; i++) {
        ivec3 g = g0 + ivec3(i, 0, 0);
        if (g.x < pc.grid.x) word |= classify(g) << (8 * i);
    }
    packed_index[(w.z * pc.grid.y + w.y) * pc.slab.y + w.x] = word;
}
