#version 460
// variants: BRICKED
// Tissue coefficients: box-filters the volume down to the grid's resolution and classifies the
// mean through the deformation transfer function (first matching material wins; no match takes
// the last material). Output: the per-element material index, one byte per element packed four
// to a word in a storage buffer (rows padded to whole words; the host copies the buffer into the
// R8_UINT index image, so no optional storage-image format is needed). One invocation handles
// four elements along x, for one z-slab of the grid at a time. A cell of many voxels is summed a
// few rows per dispatch (push `rows`), into `partial` between them, so that no shader run passes
// a loop-iteration budget (lavapipe's loop cap; `stages::tissue::SumPlan`); the last dispatch of
// a slab classifies. Dense grids: at setup, and it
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
// The box sums so far of the slab's elements (four per packed word), between the dispatches of
// one slab; unused when a slab is summed in one dispatch.
layout(set = 0, binding = 4, std430) buffer Partial { float partial[]; };
#ifndef BRICKED
layout(set = 0, binding = 5, rgba32f) uniform writeonly image3D forward_a;
layout(set = 0, binding = 6, rgba32f) uniform writeonly image3D forward_b;
#endif

layout(push_constant) uniform Push {
    ivec4 grid;     // xyz = grid dims, w = material count
    ivec4 vol;      // xyz = volume dims
    vec4 map;       // x = scale, y = offset: a texel t means the intensity t * scale + offset
    ivec4 slab;     // x = first z of this slab, y = words per row, z = slab depth
    ivec4 rows;     // x = the first row of each cell this dispatch sums, y = how many rows,
                    // z = 1 when it is the slab's first dispatch, w = 1 when its last
} pc;

#define CLASSIFY_VOLUME volume
#include "classify.glsl"

// Sums this dispatch's rows of element g's cell (slot `p` of `partial`); on the slab's last
// dispatch, classifies it and returns its material.
uint classify(ivec3 g, uint p) {
    ivec2 rx = cell_range(g.x, pc.grid.x, pc.vol.x);
    ivec2 ry = cell_range(g.y, pc.grid.y, pc.vol.y);
    ivec2 rz = cell_range(g.z, pc.grid.z, pc.vol.z);
    precise float sum = box_sum_rows(pc.rows.z != 0 ? 0.0 : partial[p], rx, ry, rz, pc.map.xy, pc.rows.x, pc.rows.y);
    if (pc.rows.w == 0) {
        partial[p] = sum;
        return 0u;
    }
    precise float n = float((rx.y - rx.x) * (ry.y - ry.x) * (rz.y - rz.x));
    bool matched;
    uint m = material_of_mean(sum / n, pc.grid.w, matched);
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
    uint at = uint((w.z * pc.grid.y + w.y) * pc.slab.y + w.x);
    uint word = 0u;
    for (int i = 0; i < 4; i++) {
        ivec3 g = g0 + ivec3(i, 0, 0);
        if (g.x < pc.grid.x) word |= classify(g, at * 4u + uint(i)) << (8 * i);
    }
    if (pc.rows.w != 0) packed_index[at] = word;
}
