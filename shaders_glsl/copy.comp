#version 460
// The bandwidth yardstick of `vkdeform bench`: copies one RGBA32F 3D image into another, one
// texel per invocation (16 bytes read, 16 written). Stage bandwidths are reported as a fraction
// of what this kernel reaches on the same device in the same run.
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(set = 0, binding = 0, rgba32f) uniform readonly image3D src;
layout(set = 0, binding = 1, rgba32f) uniform writeonly image3D dst;

layout(push_constant) uniform Push { ivec4 dims; } pc;

void main() {
    ivec3 e = ivec3(gl_GlobalInvocationID);
    if (any(greaterThanEqual(e, pc.dims.xyz))) return;
    imageStore(dst, e, imageLoad(src, e));
}
