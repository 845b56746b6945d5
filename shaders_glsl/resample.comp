#version 460
// variants: BRICKED
#define INVERSE_PAGE_BINDING 5
// Interchange: the deformed volume resampled on the volume's own grid, for export. Each voxel
// centre y takes the original volume at y + u(y) (trilinear in both). CPU reference:
// reference::raymarch::Scene::intensity.
#include "render_common.glsl"

layout(local_size_x = 4, local_size_y = 4, local_size_z = 4) in;
layout(set = 0, binding = 4, r32f) uniform writeonly image3D deformed;

void main() {
    ivec3 v = ivec3(gl_GlobalInvocationID);
    ivec3 n = textureSize(volume_tex, 0);
    if (any(greaterThanEqual(v, n))) return;
    vec3 y = (vec3(v) + 0.5) / vec3(n) * P.box_extent.xyz;
    imageStore(deformed, v, vec4(intensity_at(y)));
}
