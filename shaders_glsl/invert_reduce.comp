#version 460
// Sums the per-workgroup residual sums of invert.comp and writes the mean residual over the
// elements invert.comp evaluated (all on a dense grid, the resident bricks' on a bricked one).
layout(local_size_x = 256) in;

layout(set = 0, binding = 0, std430) buffer Stats {
    uint max_residual_bits;
    uint not_converged;
    uint non_finite;
    uint iterations_max;
    uint iterations_total;
    uint elements;
    float sum_residual;
    float mean_residual;
    uint evaluated;
    uint iterations_total_hi;  // carries of iterations_total: the sum is 64-bit
    uint _p1, _p2;
    uint hist[176];
} stats;
layout(set = 0, binding = 1, std430) readonly buffer Partials { float partial_sum[]; };

layout(push_constant) uniform Push { uvec4 counts; } pc;   // x = partial sums, y = elements

shared float g_sum[256];

void main() {
    uint lid = gl_LocalInvocationIndex;
    float s = 0.0;
    for (uint i = lid; i < pc.counts.x; i += 256u) s += partial_sum[i];
    g_sum[lid] = s;
    barrier();
    for (uint stride = 128u; stride > 0u; stride >>= 1) {
        if (lid < stride) g_sum[lid] += g_sum[lid + stride];
        barrier();
    }
    if (lid == 0) {
        stats.sum_residual = g_sum[0];
        stats.elements = pc.counts.y;
        stats.mean_residual = stats.evaluated > 0u ? g_sum[0] / float(stats.evaluated) : 0.0;
    }
}
