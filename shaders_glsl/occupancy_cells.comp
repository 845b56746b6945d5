#version 460
// variants: BRICKED
#define INVERSE_PAGE_BINDING 6
// Empty-space skipping, step 2, after every deformation: the class of each deformed-space cell
// (the volume's blocks, in model space). Over a cell the inverse grid's trilinear lookup lies,
// per axis, between the least and the largest texel it touches; so the cell's source points lie
// in the cell grown by those bounds. If every rest block the volume's trilinear lookups read
// there lies in one zero run of the TF, the cell gets that run's class (1-based), else 0.
// CPU twin: reference::occupancy::cell_classes.
#include "render_common.glsl"

layout(local_size_x = 4, local_size_y = 4, local_size_z = 4) in;
layout(set = 0, binding = 4, std430) readonly buffer Ranges { vec2 block_range[]; };
layout(set = 0, binding = 5, std430) writeonly buffer Cells { uint cell_class[]; };

const float VOXEL_MARGIN = 0.01;
const uint MAX_BLOCKS = 4096u;

void main() {
    ivec3 cell = ivec3(gl_GlobalInvocationID);
    ivec3 nb = P.cells.xyz;
    if (any(greaterThanEqual(cell, nb))) return;
    ivec3 dims = P.volume_dims.xyz;
    int B = P.cells.w;
    vec3 voxel = P.box_extent.xyz / vec3(dims);
    vec3 lo = vec3(cell * B) * voxel;
    vec3 hi = vec3(min((cell + 1) * B, dims)) * voxel;
    vec3 umin = vec3(0.0), umax = vec3(0.0);
    if (P.flags.x != 0) {
        ivec3 n = P.inverse_dims.xyz;
        vec3 ca = lo / P.box_extent.xyz, cb = hi / P.box_extent.xyz;
        ivec3 a = clamp(ivec3(floor(ca * vec3(n) - 0.5)), ivec3(0), n - 1);
        ivec3 b = clamp(ivec3(floor(cb * vec3(n) - 0.5)) + 1, ivec3(0), n - 1);
        umin = vec3(3.0e38);
        umax = vec3(-3.0e38);
        for (int z = a.z; z <= b.z; z++)
            for (int y = a.y; y <= b.y; y++)
                for (int x = a.x; x <= b.x; x++) {
                    vec3 d = inverse_texel(ivec3(x, y, z));
                    umin = min(umin, d);
                    umax = max(umax, d);
                }
    }
    vec3 vlo = (lo + umin) / voxel - 0.5 - VOXEL_MARGIN;
    vec3 vhi = (hi + umax) / voxel - 0.5 + VOXEL_MARGIN;
    ivec3 last = dims - 1;
    ivec3 j0 = clamp(ivec3(floor(vlo)), ivec3(0), last);
    ivec3 j1 = clamp(ivec3(floor(vhi)) + 1, ivec3(0), last);
    // A cell on the grid's boundary reaches beyond the box, where lookups clamp to it.
    j0 = mix(j0, ivec3(0), equal(cell, ivec3(0)));
    j1 = mix(j1, last, equal(cell, nb - 1));
    ivec3 b0 = j0 / B, b1 = j1 / B;
    uvec3 count = uvec3(b1 - b0 + 1);
    uint idx = uint(cell.x + nb.x * (cell.y + nb.y * cell.z));
    if (count.x * count.y * count.z > MAX_BLOCKS) {
        cell_class[idx] = 0u;
        return;
    }
    uint cls = 0xffffffffu;
    for (int z = b0.z; z <= b1.z; z++)
        for (int y = b0.y; y <= b1.y; y++)
            for (int x = b0.x; x <= b1.x; x++) {
                vec2 r = block_range[x + nb.x * (y + nb.y * z)];
                float s0 = clamp((r.x - P.value_map.z) * P.value_map.w, 0.0, 1.0);
                float s1 = clamp((r.y - P.value_map.z) * P.value_map.w, 0.0, 1.0);
                uint k = zero_run_of(min(s0, s1), max(s0, s1));
                if (k == 0u || (cls != 0xffffffffu && k != cls)) {
                    cell_class[idx] = 0u;
                    return;
                }
                cls = k;
            }
    cell_class[idx] = cls;
}
