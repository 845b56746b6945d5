#version 460
// variants: BRICKED
// Link-constraint check: the largest violation of any link's box, in units of the link's rest
// spacing, the number of links violated by more than `tol`, the number of non-finite texels,
// the elements where the forward map x + d(x) folds (Jacobian determinant <= 0, central
// differences), and the largest displacement component (model units; it dilates the inverse
// grid's residency). Each link is checked once, from its lower element (+x, +y, +z neighbours).
// BRICKED: one workgroup per resident brick; a link to a lower neighbour in a brick that is not
// resident (hence not checked there) is checked from this side.
#include "common.glsl"

layout(local_size_x_id = 0, local_size_y_id = 1, local_size_z_id = 2) in;

layout(set = 0, binding = 0, rgba32f) uniform readonly image3D grid;
layout(set = 0, binding = 2, std430) buffer Result {
    uint max_violation_bits;   // float bits of the largest violation (non-negative, so uint order works)
    uint violated_links;
    uint non_finite;
    uint folded;
    uint max_displacement_bits;  // float bits of the largest |d| component, model units
    uint _p0, _p1, _p2;
} r;
#ifdef BRICKED
#define PAGE_BINDING 4
#define BRICKS_BINDING 5
#include "bricks.glsl"
#define MATERIAL_ATLAS_BINDING 6
#define TISSUE_VOLUME_BINDING 7
#endif
#define MATERIAL_INDEX_BINDING 1
#define MATERIAL_TABLE_BINDING 3
#include "tissue.glsl"
#include "grid_io.glsl"
GRID_LOADER(load, grid)

layout(push_constant) uniform Push {
    ivec4 dims;   // xyz = grid dims
    vec4 h;       // xyz = rest spacing, w = tolerance in units of h
} pc;

shared uint g_max;
shared uint g_count;
shared uint g_nan;
shared uint g_folded;
shared uint g_disp;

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
            precise vec3 diff = load(hi).xyz - load(lo).xyz;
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

// The link from lower element `lo_e` to its +axis neighbour.
void check_link(ivec3 lo_e, vec4 tl, vec4 tu, int axis) {
    // A non-finite end breaks the link, said explicitly: GLSL's max() is undefined on NaN.
    if (any(isnan(tl.xyz)) || any(isinf(tl.xyz)) || any(isnan(tu.xyz)) || any(isinf(tu.xyz))) {
        atomicAdd(g_count, 1u);
        return;
    }
    vec3 link = link_coefficients(coeff_at(lo_e), coeff_at(lo_e + AXIS_STEP[axis]));
    float worst = 0.0;
    for (int c = 0; c < 3; c++) {
        vec2 b = allowed_offset(link, axis, 1, c, pc.h[axis]);
        precise float off = tl[c] - tu[c];
        worst = max(worst, max(b.x - off, off - b.y));
    }
    precise float v = worst / pc.h[axis];
    if (!(isnan(v) || isinf(v))) {
        atomicMax(g_max, floatBitsToUint(max(v, 0.0)));
        if (v > pc.h.w) atomicAdd(g_count, 1u);
    }
}

void process(ivec3 e, vec4 te) {
    if (any(isnan(te.xyz)) || any(isinf(te.xyz))) {
        atomicAdd(g_nan, 1u);
        return;
    }
    atomicMax(g_disp, floatBitsToUint(max(max(abs(te.x), abs(te.y)), abs(te.z))));
    if (!(jacobian_det(e) > 0.0)) atomicAdd(g_folded, 1u);
    for (int axis = 0; axis < 3; axis++) {
        ivec3 n = e + AXIS_STEP[axis];
        if (n[axis] < pc.dims[axis]) check_link(e, te, load(n), axis);
#ifdef BRICKED
        ivec3 m = e - AXIS_STEP[axis];
        if (m[axis] >= 0 && slot_of(m) == NOT_RESIDENT) check_link(m, vec4(0.0), te, axis);
#endif
    }
}

void main() {
    if (gl_LocalInvocationIndex == 0) { g_max = 0u; g_count = 0u; g_nan = 0u; g_folded = 0u; g_disp = 0u; }
    barrier();
#ifdef BRICKED
    ivec3 bdims = brick_dims(pc.dims.xyz);
    uint b = data[bs.off_resident + gl_WorkGroupID.x];
    ivec3 base = brick_coord(b, bdims) * BRICK;
    uint sl = imageLoad(page_table, base / BRICK).r;
    // The workgroup's sides as scalars: a vector of them is a specialization-constant composite,
    // which the specialization folding in the validation layer's SPIRV-Tools (1.3.239) emits
    // before a constant it refers to (invalid SPIR-V, VUID-...-06719, docs/TESTING.md).
    int ls_x = int(gl_WorkGroupSize.x), ls_y = int(gl_WorkGroupSize.y), ls_z = int(gl_WorkGroupSize.z);
    for (int z = 0; z < BRICK; z += ls_z)
        for (int y = 0; y < BRICK; y += ls_y)
            for (int x = 0; x < BRICK; x += ls_x) {
                ivec3 e = base + ivec3(x, y, z) + ivec3(gl_LocalInvocationID);
                if (any(greaterThanEqual(e, pc.dims.xyz))) continue;
                process(e, GRID_LOAD_IN(grid, sl, e));
            }
#else
    ivec3 e = ivec3(gl_GlobalInvocationID);
    if (all(lessThan(e, pc.dims.xyz))) process(e, imageLoad(grid, e));
#endif
    barrier();
    if (gl_LocalInvocationIndex == 0) {
        if (g_max > 0u) atomicMax(r.max_violation_bits, g_max);
        if (g_count > 0u) atomicAdd(r.violated_links, g_count);
        if (g_nan > 0u) atomicAdd(r.non_finite, g_nan);
        if (g_folded > 0u) atomicAdd(r.folded, g_folded);
        if (g_disp > 0u) atomicMax(r.max_displacement_bits, g_disp);
    }
}
