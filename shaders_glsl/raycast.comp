#version 460
// variants: BRICKED
#define INVERSE_PAGE_BINDING 7
// Stage 5, second mode: ray casting through the inverse grid in the same frame structure, for
// comparison with the slices. Front-to-back compositing of pre-integrated segments of length
// `slab`, sampled at t0 + k slab from the box entry t0; stops at the opacity threshold. With
// skipping on, a ray in a cell of nonzero class (occupancy_cells.comp) walks the run of cells
// of that class and leaps over the segments whose both ends lie in it: each adds exactly zero,
// and the samples stay where they were, so the image does not change. CPU reference:
// reference::occupancy::march.
#include "render_common.glsl"

layout(local_size_x = 8, local_size_y = 8) in;
layout(set = 0, binding = 4, rgba32f) uniform writeonly image2D target;
#define CELLS_BINDING 5
#include "cells.glsl"
// [0, 1] samples (low, high word), [2, 3] segments skipped (low, high), [4] rays that hit the
// box, [5] rays stopped by the opacity threshold, [6] leaps.
layout(set = 0, binding = 6, std430) buffer Stats { uint stats[]; };

shared uint wg[5];

// From cell c of class `cls`: where the ray leaves the run of cells of that class (<= t1).
float run_end(vec3 o, vec3 d, ivec3 c, uint cls, float t1) {
    ivec3 n = P.cells.xyz;
    int axis;
    for (int i = 0; i < n.x + n.y + n.z; i++) {
        float t = cell_exit(o, d, c, axis);
        if (t >= t1) return t1;
        c[axis] += d[axis] > 0.0 ? 1 : -1;
        if (c[axis] < 0 || c[axis] >= n[axis] || class_at(c) != cls) return t;
    }
    return min(t1, cell_exit(o, d, c, axis));
}

void add64(uint lo, uint v) {
    uint old = atomicAdd(stats[lo], v);
    if (old > 0xffffffffu - v) atomicAdd(stats[lo + 1], 1u);
}

void main() {
    if (gl_LocalInvocationIndex < 5) wg[gl_LocalInvocationIndex] = 0u;
    barrier();
    ivec2 p = ivec2(gl_GlobalInvocationID.xy);
    if (all(lessThan(p, P.viewport.xy))) {
        vec3 o, d;
        pixel_ray(vec2(p) + 0.5, o, d);
        vec4 acc = vec4(0.0);
        float t0, t1;
        uint samples = 0u, skipped = 0u, leaps = 0u;
        bool hit = box_hit(o, d, t0, t1);
        float t = t0;
        if (hit) {
            int k = 0;
            float sf = scalar_at(o + d * t);
            samples++;
            float next_check = -3.0e38;
            float slab = P.eye.w;
            while (t < t1 && acc.a < P.box_extent.w) {
                if (P.skip.x != 0 && t >= next_check) {
                    ivec3 c = cell_of(o + d * t);
                    uint cls = class_at(c);
                    if (cls == 0u) {
                        int axis;
                        next_check = cell_exit(o, d, c, axis);
                    } else {
                        float t_end = run_end(o, d, c, cls, t1);
                        int kj = int(floor((t_end - t0) / slab - 1e-3));
                        next_check = t_end;
                        if (kj > k) {
                            skipped += uint(kj - k);
                            leaps++;
                            k = kj;
                            t = t0 + float(k) * slab;
                            sf = scalar_at(o + d * t);
                            samples++;
                        }
                    }
                }
                float tn = t0 + float(k + 1) * slab;
                float sb = scalar_at(o + d * tn);
                samples++;
                vec4 c = preintegrated(sf, sb);
                if (P.flags.y != 0 && c.a > 0.0) c = shade(c, o + d * t, d);
                acc += (1.0 - acc.a) * c;
                sf = sb;
                k++;
                t = tn;
            }
        }
        imageStore(target, p, acc);
        atomicAdd(wg[0], samples);
        atomicAdd(wg[1], skipped);
        atomicAdd(wg[2], hit ? 1u : 0u);
        atomicAdd(wg[3], hit && acc.a >= P.box_extent.w && t < t1 ? 1u : 0u);
        atomicAdd(wg[4], leaps);
    }
    barrier();
    if (gl_LocalInvocationIndex == 0) {
        add64(0, wg[0]);
        add64(2, wg[1]);
        atomicAdd(stats[4], wg[2]);
        atomicAdd(stats[5], wg[3]);
        atomicAdd(stats[6], wg[4]);
    }
}
