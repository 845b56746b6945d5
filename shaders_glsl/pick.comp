#version 460
// variants: BRICKED
#define INVERSE_PAGE_BINDING 6
// Stage 1, the paper's collision pick: one invocation casts the ray from the drag's start pixel
// through the deformed volume (through the inverse grid) and stops at the first sample whose TF
// opacity is above zero. CPU reference: reference::raymarch::pick.
#include "render_common.glsl"

layout(local_size_x = 1) in;
layout(set = 0, binding = 4, std430) readonly buffer Tf { vec4 tf_table[]; };
layout(set = 0, binding = 5, std430) writeonly buffer Hit {
    uint hit;       // 1 = collision
    float t;        // distance from the eye
    float _p0, _p1;
    vec4 deformed;  // the hit in deformed model space
    vec4 rest;      // where that tissue rests
} result;

float tf_alpha(float s) {
    int n = P.viewport.z;
    float q = clamp(s, 0.0, 1.0) * float(n - 1);
    int i = min(int(floor(q)), n - 2);
    float f = q - float(i);
    return tf_table[i].a + (tf_table[i + 1].a - tf_table[i].a) * f;
}

void main() {
    vec3 o, d;
    pixel_ray(P.pick.xy, o, d);
    result.hit = 0u;
    float t0, t1;
    if (!box_hit(o, d, t0, t1)) return;
    for (float t = t0; t <= t1; t += P.pick.z) {
        vec3 y = o + d * t;
        if (tf_alpha(scalar_at(y)) > 0.0) {
            result.hit = 1u;
            result.t = t;
            result.deformed = vec4(y, 0.0);
            result.rest = vec4(source_point(y), 0.0);
            return;
        }
    }
}
