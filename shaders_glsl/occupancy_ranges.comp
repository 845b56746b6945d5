#version 460
// Empty-space skipping, step 1: the intensity range (min, max) of every rest block of the
// volume, BLOCK^3 voxels. Built once per volume. CPU twin: reference::occupancy::rest_ranges.
layout(local_size_x = 4, local_size_y = 4, local_size_z = 4) in;

layout(set = 0, binding = 0) uniform sampler3D volume_tex;
layout(set = 0, binding = 1, std430) writeonly buffer Ranges { vec2 block_range[]; };

layout(push_constant) uniform Push {
    ivec4 dims;     // xyz = volume voxels, w = block side
    ivec4 blocks;   // xyz = blocks per axis
    vec4 value_map; // x = texel scale, y = texel offset (texel -> intensity)
} pc;

void main() {
    ivec3 b = ivec3(gl_GlobalInvocationID);
    if (any(greaterThanEqual(b, pc.blocks.xyz))) return;
    int n = pc.dims.w;
    ivec3 lo = b * n;
    ivec3 hi = min(lo + n, pc.dims.xyz);
    float vmin = 3.0e38, vmax = -3.0e38;
    for (int z = lo.z; z < hi.z; z++)
        for (int y = lo.y; y < hi.y; y++)
            for (int x = lo.x; x < hi.x; x++) {
                float v = texelFetch(volume_tex, ivec3(x, y, z), 0).r * pc.value_map.x + pc.value_map.y;
                vmin = min(vmin, v);
                vmax = max(vmax, v);
            }
    block_range[b.x + pc.blocks.x * (b.y + pc.blocks.y * b.z)] = vec2(vmin, vmax);
}
