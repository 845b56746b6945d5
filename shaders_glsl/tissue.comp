#version 460
// variants: BRICKED
// Tissue coefficients: box-filters the volume down to the grid's resolution and classifies the
// mean through the deformation transfer function (first matching material wins; no match takes
// the last material). Output: the per-element material index (r8ui). It also initialises
// both forward-grid images at rest, with the FIXED flag on elements of a fixed material (dense
// grids; BRICKED, bricks are initialised when they become resident, by brick_init.comp).
// The CPU reference is reference::tissue::box_filter + grid::TissueCoefficients::classify.

#include "common.glsl"

layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(set = 0, binding = 0) uniform sampler3D volume;
layout(set = 0, binding = 1, r8ui) uniform writeonly uimage3D material_out;
struct MaterialEntry {
    float lo, hi;          // intensity range, inclusive
    float amin, amax;
    float shear, anchored, _p1, _p2;   // anchored: 1 = a fixed material, never moves
};
layout(set = 0, binding = 2, std430) readonly buffer Materials { MaterialEntry materials[]; };
layout(set = 0, binding = 3, std430) buffer Stats { uint unmatched; } stats;
layout(set = 0, binding = 4, rgba32f) uniform writeonly image3D forward_a;
layout(set = 0, binding = 5, rgba32f) uniform writeonly image3D forward_b;

layout(push_constant) uniform Push {
    ivec4 grid;     // xyz = grid dims, w = material count
    ivec4 vol;      // xyz = volume dims
    vec4 map;       // x = scale, y = offset: a texel t means the intensity t * scale + offset
} pc;

// Voxel range [lo, hi) covered by grid cell i along one axis (see reference::tissue).
ivec2 cell_range(int i, int n, int v) {
    int lo = (i * v) / n;
    int hi = ((i + 1) * v + n - 1) / n;
    hi = max(hi, lo + 1);
    return ivec2(min(lo, v - 1), min(hi, v));
}

void main() {
    ivec3 g = ivec3(gl_GlobalInvocationID);
    if (any(greaterThanEqual(g, pc.grid.xyz))) return;
    ivec2 rx = cell_range(g.x, pc.grid.x, pc.vol.x);
    ivec2 ry = cell_range(g.y, pc.grid.y, pc.vol.y);
    ivec2 rz = cell_range(g.z, pc.grid.z, pc.vol.z);
    precise float sum = 0.0;
    for (int z = rz.x; z < rz.y; z++)
        for (int y = ry.x; y < ry.y; y++)
            for (int x = rx.x; x < rx.y; x++)
                sum += texelFetch(volume, ivec3(x, y, z), 0).r * pc.map.x + pc.map.y;
    precise float count = float((rx.y - rx.x) * (ry.y - ry.x) * (rz.y - rz.x));
    precise float mean = sum / count;
    int m = pc.grid.w - 1;
    bool matched = false;
    for (int k = 0; k < pc.grid.w; k++) {
        if (mean >= materials[k].lo && mean <= materials[k].hi) { m = k; matched = true; break; }
    }
    if (!matched) atomicAdd(stats.unmatched, 1u);
    MaterialEntry mat = materials[m];
    imageStore(material_out, g, uvec4(uint(m)));
#ifndef BRICKED
    vec4 rest = vec4(0.0, 0.0, 0.0, uintBitsToFloat(mat.anchored != 0.0 ? FIXED_BIT : 0u));
    imageStore(forward_a, g, rest);
    imageStore(forward_b, g, rest);
#endif
}
