#version 460
// Link-constraint check: the largest violation of any link's box, in units of the link's rest
// spacing, the number of links violated by more than `tol`, and the number of non-finite texels.
// Each link is checked once, from its lower element (+x, +y, +z neighbours). Also counts the
// elements where the forward map x + d(x) folds (Jacobian determinant <= 0, central differences).
#include "common.glsl"

layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(set = 0, binding = 0, rgba32f) uniform readonly image3D grid;
#define MATERIAL_INDEX_BINDING 1
#define MATERIAL_TABLE_BINDING 3
#include "tissue.glsl"
layout(set = 0, binding = 2, std430) buffer Result {
    uint max_violation_bits;   // float bits of the largest violation (non-negative, so uint order works)
    uint violated_links;
    uint non_finite;
    uint folded;
} r;

layout(push_constant) uniform Push {
    ivec4 dims;   // xyz = grid dims
    vec4 h;       // xyz = rest spacing, w = tolerance in units of h
} pc;

shared uint g_max;
shared uint g_count;
shared uint g_nan;
shared uint g_folded;

float jacobian_det(ivec3 e) {
    vec3 cols[3];
    for (int a = 0; a < 3; a++) {
        int n = pc.dims[a];
        vec3 col = vec3(0.0);
        if (n > 1) {
            ivec3 lo = e, hi = e;
            float span = pc.h[a];
            if (e[a] == 0) { hi[a] = 1; }
            else if (e[a] == n - 1) { lo[a] = n - 2; }
            else { lo[a] = e[a] - 1; hi[a] = e[a] + 1; span = 2.0 * pc.h[a]; }
            precise vec3 diff = imageLoad(grid, hi).xyz - imageLoad(grid, lo).xyz;
            precise vec3 c = diff / span;
            col = c;
        }
        col[a] += 1.0;
        cols[a] = col;
    }
    precise vec3 cr = cross(cols[1], cols[2]);
    precise float det = cols[0].x * cr.x + cols[0].y * cr.y + cols[0].z * cr.z;
    return det;
}

void main() {
    if (gl_LocalInvocationIndex == 0) { g_max = 0u; g_count = 0u; g_nan = 0u; g_folded = 0u; }
    barrier();
    ivec3 e = ivec3(gl_GlobalInvocationID);
    if (all(lessThan(e, pc.dims.xyz))) {
        vec4 te = imageLoad(grid, e);
        if (any(isnan(te.xyz)) || any(isinf(te.xyz))) {
            atomicAdd(g_nan, 1u);
        } else {
            if (!(jacobian_det(e) > 0.0)) atomicAdd(g_folded, 1u);
            vec3 ce = coeff_at(e);
            for (int axis = 0; axis < 3; axis++) {
                ivec3 n = e + AXIS_STEP[axis];
                if (n[axis] >= pc.dims[axis]) continue;
                vec4 tn = imageLoad(grid, n);
                vec3 link = link_coefficients(ce, coeff_at(n));
                float worst = 0.0;
                for (int c = 0; c < 3; c++) {
                    vec2 b = allowed_offset(link, axis, 1, c, pc.h[axis]);
                    precise float off = te[c] - tn[c];
                    worst = max(worst, max(b.x - off, off - b.y));
                }
                precise float v = worst / pc.h[axis];
                if (!(isnan(v) || isinf(v))) {
                    atomicMax(g_max, floatBitsToUint(max(v, 0.0)));
                    if (v > pc.h.w) atomicAdd(g_count, 1u);
                }
            }
        }
    }
    barrier();
    if (gl_LocalInvocationIndex == 0) {
        if (g_max > 0u) atomicMax(r.max_violation_bits, g_max);
        if (g_count > 0u) atomicAdd(r.violated_links, g_count);
        if (g_nan > 0u) atomicAdd(r.non_finite, g_nan);
        if (g_folded > 0u) atomicAdd(r.folded, g_folded);
    }
}
