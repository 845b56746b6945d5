#version 460
// variants: BRICKED F16 BRICKED+F16
// Stage 4, inversion: one dispatch, the iteration inside the shader. For each inverse-grid
// element at rest position y, find x with x + d(x) = y, iterating on u = x - y:
//   fixed point: u <- u - w * F(u), F(u) = u + d(y + u)   (w = 1: the paper's x <- y - d(x))
//   Newton:      u <- u - (I + grad d)^-1 F(u), damped fixed point where that is singular,
//                halving the step (up to 4 times) while the residual does not shrink, then
//                taking a half fixed-point step
// from u = 0, or from last frame's u when warm-starting. d is the forward grid, trilinear
// (sample.glsl). Stops after `iterations` or when |F(u)| <= tol (units of the forward grid's
// smallest h). Stores (u, residual); reduces the largest residual, a log histogram, the number
// not converged, iteration counts, and per-workgroup residual sums (for the mean).
// BRICKED: the forward grid is read through its page table (a brick that is not resident is at
// rest), and one workgroup runs per resident inverse brick, writing into the inverse atlas;
// elements of inverse bricks that are not resident have u = 0 exactly and are not evaluated:
// the statistics (and `evaluated`) are over the resident bricks' elements only.
// F16: the inverse grid is RGBA16F. The result u is rounded to half precision first and the
// residual evaluated again at the rounded u, so the stored residual is that of the stored map;
// the residual is rounded too, and the reductions see the stored value.
// CPU reference: reference::invert.

layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(set = 0, binding = 0, rgba32f) uniform readonly image3D grid_image;   // forward grid
#ifdef F16
layout(set = 0, binding = 1, rgba16f) uniform image3D inverse_grid;
#else
layout(set = 0, binding = 1, rgba32f) uniform image3D inverse_grid;
#endif
layout(set = 0, binding = 2, std430) buffer Stats {
    uint max_residual_bits;
    uint not_converged;
    uint non_finite;
    uint iterations_max;
    uint iterations_total;
    uint elements;
    float sum_residual;      // written by invert_reduce.comp
    float mean_residual;     // written by invert_reduce.comp
    uint evaluated;          // elements this dispatch inverted
    uint iterations_total_hi;  // carries of iterations_total: the sum is 64-bit
    uint _p1, _p2;
    uint hist[176];
} stats;
layout(set = 0, binding = 3, std430) writeonly buffer Partials { float partial_sum[]; };

layout(push_constant) uniform Push {
    ivec4 fwd_dims;    // xyz = forward dims, w = method (0 fixed point, 1 Newton)
    ivec4 inv_dims;    // xyz = inverse dims, w = iterations
    vec4 inv_h;        // xyz = 1 / forward spacing, w = tolerance (units of h_min)
    vec4 params;       // x = damping, y = warm start (1/0), z = 1 / h_min
} pc;

ivec3 grid_dims;
#ifdef BRICKED
#define PAGE_BINDING 4
#define PAGE_QUALIFIER readonly
#include "bricks_page.glsl"
vec4 fetch_forward(ivec3 e) {
    uint s_ = slot_of(e);
    return s_ == NOT_RESIDENT ? vec4(0.0) : imageLoad(grid_image, texel_in(s_, e));
}
#define GRID_FETCH(e) fetch_forward(e)
// The inverse pool: its page table, bookkeeping (BrickState header of BRICK_STATE_WORDS = 21 words, then data) and
// atlas layout (same brick size as the forward pool).
layout(constant_id = 6) const int INV_ATLAS_X = 16;
layout(constant_id = 7) const int INV_ATLAS_Y = 16;
layout(set = 0, binding = 5, r32ui) uniform readonly uimage3D inverse_page;
layout(set = 0, binding = 6, std430) readonly buffer InverseBricks { uint inv_words[]; };
ivec3 inv_texel(uint s, ivec3 j) {
    ivec3 o = ivec3(int(s % uint(INV_ATLAS_X)), int((s / uint(INV_ATLAS_X)) % uint(INV_ATLAS_Y)), int(s / uint(INV_ATLAS_X * INV_ATLAS_Y))) * BRICK;
    return o + (j - (j / BRICK) * BRICK);
}
#endif
#include "sample.glsl"

// Quarter-octave bins from the float's bits (see reference::invert::hist_bin).
#define BINS 176
#define EXP_LO 93

shared uint g_hist[BINS];
shared float g_sum[64];
shared uint g_max;
shared uint g_nc;
shared uint g_nan;
shared uint g_itmax;
shared uint g_ittot;

int hist_bin(float r) {
    if (isnan(r) || isinf(r)) return BINS - 1;
    int key = int(floatBitsToUint(max(r, 0.0)) >> 21) - EXP_LO * 4;
    return clamp(key, 0, BINS - 1);
}

void axis_base(int j, int ni, int nf, out int base, out float frac) {
    precise float ratio = float(nf) / float(ni);
    precise float q = (float(j) + 0.5) * ratio - 0.5;
    float b = floor(q);
    base = int(b);
    precise float f = q - b;
    frac = f;
}

void evaluate(ivec3 base, vec3 frac, vec3 u, out vec3 f, out float r, out mat3 grad) {
    precise vec3 q = frac + u * pc.inv_h.xyz;
    vec3 d = trilinear_grad(base, q, pc.inv_h.xyz, grad);
    precise vec3 fu = u + d;
    f = fu;
    precise float len = sqrt(fu.x * fu.x + fu.y * fu.y + fu.z * fu.z);
    precise float rr = len * pc.params.z;
    r = rr;
}

// Solves (I + grad) x = f by cofactors, in the same order of operations as the CPU reference
// (reference::invert::newton_step); false where the determinant is below 1e-6 or not finite.
bool newton_step(mat3 g, vec3 f, out vec3 x) {
    // a_rc = d(x + d(x))_r / dx_c; g[c][r] holds d d_r / d x_c.
    precise float a00 = g[0][0] + 1.0, a01 = g[1][0], a02 = g[2][0];
    precise float a10 = g[0][1], a11 = g[1][1] + 1.0, a12 = g[2][1];
    precise float a20 = g[0][2], a21 = g[1][2], a22 = g[2][2] + 1.0;
    precise float c00 = a11 * a22 - a12 * a21;
    precise float c01 = a12 * a20 - a10 * a22;
    precise float c02 = a10 * a21 - a11 * a20;
    precise float c10 = a02 * a21 - a01 * a22;
    precise float c11 = a00 * a22 - a02 * a20;
    precise float c12 = a01 * a20 - a00 * a21;
    precise float c20 = a01 * a12 - a02 * a11;
    precise float c21 = a02 * a10 - a00 * a12;
    precise float c22 = a00 * a11 - a01 * a10;
    precise float det = a00 * c00 + a01 * c01 + a02 * c02;
    x = vec3(0.0);
    if (!(abs(det) > 1e-6) || isnan(det) || isinf(det)) return false;
    precise float inv = 1.0 / det;
    precise vec3 r = vec3((c00 * f.x + c10 * f.y + c20 * f.z) * inv,
                          (c01 * f.x + c11 * f.y + c21 * f.z) * inv,
                          (c02 * f.x + c12 * f.y + c22 * f.z) * inv);
    x = r;
    return true;
}

// Warm starts read last frame's u; a slot made resident this frame holds no state of its brick
// (it may be a released brick's slot), so it starts from u = 0 (bricked: `warm_slot`).
bool warm_slot = true;

// Inverts element j, stored at texel t of the inverse image (or atlas).
void process(ivec3 j, ivec3 t) {
    atomicAdd(stats.evaluated, 1u);
    ivec3 base; vec3 frac;
    for (int a = 0; a < 3; a++) {
        int b; float f;
        axis_base(j[a], pc.inv_dims[a], pc.fwd_dims[a], b, f);
        base[a] = b; frac[a] = f;
    }
    vec3 u = vec3(0.0);
    if (pc.params.y != 0.0 && warm_slot) u = imageLoad(inverse_grid, t).xyz;
    vec3 f; float r; mat3 grad;
    evaluate(base, frac, u, f, r, grad);
    uint k = 0u;
    uint iters = uint(pc.inv_dims.w);
    bool newton = pc.fwd_dims.w == 1;
    while (!(r <= pc.inv_h.w) && k < iters && !(isnan(r) || isinf(r))) {
        precise vec3 step_v = f * pc.params.x;
        if (newton) {
            vec3 d;
            if (newton_step(grad, f, d)) step_v = d;
        }
        precise vec3 un = u - step_v;
        vec3 fn_; float rn; mat3 gn;
        evaluate(base, frac, un, fn_, rn, gn);
        k++;
        // Newton backtracks: halve the step while the residual does not shrink (at most 4
        // times), then falls back to a half fixed-point step (kinks defeat Newton).
        int halvings = 0;
        while (newton && !(rn < r) && halvings < 5 && k < iters) {
            step_v = halvings < 4 ? step_v * 0.5 : f * 0.5;
            precise vec3 ub = u - step_v;
            un = ub;
            evaluate(base, frac, un, fn_, rn, gn);
            k++;
            halvings++;
        }
        u = un; f = fn_; r = rn; grad = gn;
    }
#ifdef F16
    u = vec3(unpackHalf2x16(packHalf2x16(u.xy)), unpackHalf2x16(packHalf2x16(vec2(u.z, 0.0))).x);
    evaluate(base, frac, u, f, r, grad);
    r = unpackHalf2x16(packHalf2x16(vec2(r, 0.0))).x;   // the residual as stored, for the reductions too
#endif
    imageStore(inverse_grid, t, vec4(u, r));
    atomicAdd(g_hist[hist_bin(r)], 1u);
    if (isnan(r) || isinf(r)) {
        atomicAdd(g_nan, 1u);
        atomicAdd(g_nc, 1u);
    } else {
        if (r > pc.inv_h.w) atomicAdd(g_nc, 1u);
        atomicMax(g_max, floatBitsToUint(r));
        g_sum[gl_LocalInvocationIndex] += r;
        atomicMax(g_itmax, k);
        atomicAdd(g_ittot, k);
    }
}

void main() {
    grid_dims = pc.fwd_dims.xyz;
    uint lid = gl_LocalInvocationIndex;
    for (uint b = lid; b < BINS; b += gl_WorkGroupSize.x * gl_WorkGroupSize.y * gl_WorkGroupSize.z) g_hist[b] = 0u;
    if (lid == 0) { g_max = 0u; g_nc = 0u; g_nan = 0u; g_itmax = 0u; g_ittot = 0u; }
    g_sum[lid] = 0.0;
    barrier();
#ifdef BRICKED
    ivec3 ibd = (pc.inv_dims.xyz + BRICK - 1) / BRICK;
    uint brick = inv_words[BRICK_STATE_WORDS + inv_words[15] + gl_WorkGroupID.x];
    ivec3 bc = ivec3(int(brick % uint(ibd.x)), int((brick / uint(ibd.x)) % uint(ibd.y)), int(brick / uint(ibd.x * ibd.y)));
    uint sl = imageLoad(inverse_page, bc).r;
    // Warm start: not for a slot made resident in this frame (its texels are a released brick's,
    // or nothing). The allocation steps append the bricks they make resident to the end of the
    // resident list (brick_alloc.comp), and nothing reorders it after the frame's first release
    // step, which noted where they begin (`first_fresh`): so those are the entries from there
    // on, also when the pool grew and a second step allocated more. (It was a search of the last
    // step's fresh list by one invocation of every workgroup: fresh x resident iterations, past
    // lavapipe's loop cap for 65 535 fresh bricks, and blind to a first step before a growth.)
    warm_slot = gl_WorkGroupID.x < inv_words[BRICK_FIRST_FRESH_WORD];
    // The workgroup's sides as scalars: a vector of them is a specialization-constant composite,
    // which the specialization folding in the validation layer's SPIRV-Tools (1.3.239) emits
    // before a constant it refers to (invalid SPIR-V, VUID-...-06719, docs/TESTING.md).
    int ls_x = int(gl_WorkGroupSize.x), ls_y = int(gl_WorkGroupSize.y), ls_z = int(gl_WorkGroupSize.z);
    for (int z = 0; z < BRICK; z += ls_z)
        for (int y = 0; y < BRICK; y += ls_y)
            for (int x = 0; x < BRICK; x += ls_x) {
                ivec3 j = bc * BRICK + ivec3(x, y, z) + ivec3(gl_LocalInvocationID);
                if (any(greaterThanEqual(j, pc.inv_dims.xyz))) continue;
                process(j, inv_texel(sl, j));
            }
#else
    ivec3 j = ivec3(gl_GlobalInvocationID);
    if (all(lessThan(j, pc.inv_dims.xyz))) process(j, j);
#endif
    barrier();
    // Tree sum of the workgroup's residuals (64 invocations).
    for (uint stride = 32u; stride > 0u; stride >>= 1) {
        if (lid < stride) g_sum[lid] += g_sum[lid + stride];
        barrier();
    }
    uint group = gl_WorkGroupID.x + gl_NumWorkGroups.x * (gl_WorkGroupID.y + gl_NumWorkGroups.y * gl_WorkGroupID.z);
    if (lid == 0) {
        partial_sum[group] = g_sum[0];
        if (g_max > 0u) atomicMax(stats.max_residual_bits, g_max);
        if (g_nc > 0u) atomicAdd(stats.not_converged, g_nc);
        if (g_nan > 0u) atomicAdd(stats.non_finite, g_nan);
        atomicMax(stats.iterations_max, g_itmax);
        // 64-bit sum in two words: each add that wraps the low word carries one into the high.
        uint before = atomicAdd(stats.iterations_total, g_ittot);
        if (before + g_ittot < before) atomicAdd(stats.iterations_total_hi, 1u);
    }
    for (uint b = lid; b < BINS; b += gl_WorkGroupSize.x * gl_WorkGroupSize.y * gl_WorkGroupSize.z) {
        if (g_hist[b] > 0u) atomicAdd(stats.hist[b], g_hist[b]);
    }
}
