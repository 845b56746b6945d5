#version 460
// variants: BRICKED
#define INVERSE_PAGE_BINDING 5
// Stage 5, second mode: ray casting through the inverse grid in the same frame structure, for
// comparison with the slices. Front-to-back compositing of pre-integrated segments of length
// `slab` from the box entry; stops at the opacity threshold. CPU reference: reference::raymarch.
#include "render_common.glsl"

layout(local_size_x = 8, local_size_y = 8) in;
layout(set = 0, binding = 4, rgba32f) uniform writeonly image2D target;

void main() {
    ivec2 p = ivec2(gl_GlobalInvocationID.xy);
    if (any(greaterThanEqual(p, P.viewport.xy))) return;
    vec3 o, d;
    pixel_ray(vec2(p) + 0.5, o, d);
    vec4 acc = vec4(0.0);
    float t0, t1;
    if (box_hit(o, d, t0, t1)) {
        float t = t0;
        float sf = scalar_at(o + d * t);
        while (t < t1 && acc.a < P.box_extent.w) {
            float tn = t + P.eye.w;
            float sb = scalar_at(o + d * tn);
            vec4 c = preintegrated(sf, sb);
            if (P.flags.y != 0 && c.a > 0.0) c = shade(c, o + d * t, d);
            acc += (1.0 - acc.a) * c;
            sf = sb;
            t = tn;
        }
    }
    imageStore(target, p, acc);
}
