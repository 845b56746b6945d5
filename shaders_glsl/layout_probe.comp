#version 460
// variants: BUFFER
// Storage images against storage buffers for the grid kernels' access patterns (`vkdeform
// bench --layouts`, src/bench/layouts.rs). Over a grid of RGBA32F texels, one invocation per
// texel either copies it (mode 0: 16 bytes read, 16 written) or reads it and its six face
// neighbours, clamped at the faces, and writes their sum (mode 1: ChainMail's and relaxation's
// stencil). Images: a 3D storage image. BUFFER: a storage buffer in brick-linear order (8³
// bricks, each 512 consecutive texels, x fastest), the layout a bricked pool would use.
layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

#ifdef BUFFER
layout(set = 0, binding = 0, std430) readonly buffer Src { vec4 src[]; };
layout(set = 0, binding = 1, std430) writeonly buffer Dst { vec4 dst[]; };
#else
layout(set = 0, binding = 0, rgba32f) uniform readonly image3D src;
layout(set = 0, binding = 1, rgba32f) uniform writeonly image3D dst;
#endif

layout(push_constant) uniform Push { ivec4 dims; } pc;  // xyz = texels per axis (multiples of 8), w = mode

#ifdef BUFFER
uint at(ivec3 e) {
    ivec3 nb = pc.dims.xyz / 8;
    ivec3 b = e / 8;
    ivec3 l = e - b * 8;
    return uint((b.x + nb.x * (b.y + nb.y * b.z)) * 512 + l.x + 8 * (l.y + 8 * l.z));
}
vec4 load(ivec3 e) { return src[at(e)]; }
void store(ivec3 e, vec4 v) { dst[at(e)] = v; }
#else
vec4 load(ivec3 e) { return imageLoad(src, e); }
void store(ivec3 e, vec4 v) { imageStore(dst, e, v); }
#endif

const ivec3 STEP[3] = ivec3[3](ivec3(1, 0, 0), ivec3(0, 1, 0), ivec3(0, 0, 1));

void main() {
    ivec3 e = ivec3(gl_GlobalInvocationID);
    if (any(greaterThanEqual(e, pc.dims.xyz))) return;
    vec4 v = load(e);
    if (pc.dims.w == 1) {
        for (int a = 0; a < 3; a++) {
            v += load(max(e - STEP[a], ivec3(0)));
            v += load(min(e + STEP[a], pc.dims.xyz - 1));
        }
    }
    store(e, v);
}
