#version 460
// The pre-integration table: entry (i, j) is the premultiplied colour and opacity of a slab of
// thickness `slab` through which the normalised scalar runs from i / (n - 1) (front) to
// j / (n - 1) (back). Rebuilt when the TF or the slab changes. CPU reference:
// reference::preintegrate.
layout(local_size_x = 8, local_size_y = 8) in;

layout(set = 0, binding = 0, std430) readonly buffer Tf { vec4 tf_table[]; };
layout(set = 0, binding = 1, rgba32f) uniform writeonly image2D table;

layout(push_constant) uniform Push {
    ivec4 sizes;     // x = table size n, y = TF table size, z = integration steps
    vec4 params;     // x = slab, y = opacity unit length
} pc;

vec4 tf_lookup(float s) {
    int n = pc.sizes.y;
    float q = clamp(s, 0.0, 1.0) * float(n - 1);
    int i = min(int(floor(q)), n - 2);
    float f = q - float(i);
    return tf_table[i] + (tf_table[i + 1] - tf_table[i]) * f;
}

void main() {
    ivec2 ij = ivec2(gl_GlobalInvocationID.xy);
    int n = pc.sizes.x;
    if (any(greaterThanEqual(ij, ivec2(n)))) return;
    float sf = float(ij.x) / float(n - 1);
    float sb = float(ij.y) / float(n - 1);
    int steps = pc.sizes.z;
    float dt = pc.params.x / float(steps);
    vec3 c = vec3(0.0);
    float a = 0.0;
    float transmit = 1.0;
    for (int k = 0; k < steps; k++) {
        float t = (float(k) + 0.5) / float(steps);
        vec4 v = tf_lookup(sf + (sb - sf) * t);
        float extinction = -log(1.0 - min(v.a, 0.9999)) / pc.params.y;
        float alpha = 1.0 - exp(-extinction * dt);
        float w = transmit * alpha;
        c += w * v.rgb;
        a += w;
        transmit *= 1.0 - alpha;
    }
    imageStore(table, ij, vec4(c, a));
}
