#version 460
// variants: BRICKED
// Link-constraint check: the largest violation of any link's box, in units of the link's rest
// spacing, the number of links violated by more than `tol`, the number of non-finite texels,
// the elements where the forward map x + d(x) folds (Jacobian determinant <= 0, central
// differences), and the largest displacement component (model units; it dilates the inverse
// grid's residency). Each link is checked once, from its lower element (+x, +y, +z neighbours).
// BRICKED: one workgroup per resident brick; a link to a lower neighbour in a brick that is not
// resident (hence not checked there) is checked from this side. The links that cross into a
// brick that is not resident (the other end at rest, classified from the source where it is
// read) are checked in a loop of their own over the brick's six faces, after the brick's
// elements: on lavapipe a branch costs its code whether a lane takes it or not, and the
// classification's loops inside the loop over the elements made the check 4x slower
// (docs/PERFORMANCE.md, "The bricked constraint check").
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
#ifdef BRICKED
#define MATERIAL_COEFF_BINDING 8
#else
#define MATERIAL_COEFF_BINDING 4
#endif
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

// The link from a lower element of coefficients `cl` at `tl` to its +axis neighbour (`cu`, `tu`).
void check_link(vec3 cl, vec3 cu, vec4 tl, vec4 tu, int axis) {
    // A non-finite end breaks the link, said explicitly: GLSL's max() is undefined on NaN.
    if (any(isnan(tl.xyz)) || any(isinf(tl.xyz)) || any(isnan(tu.xyz)) || any(isinf(tu.xyz))) {
        atomicAdd(g_count, 1u);
        return;
    }
    vec3 bl, bh;
    link_interval(link_coefficients(cl, cu), axis, 1, pc.h[axis], bl, bh);
    precise vec3 off = tl.xyz - tu.xyz;
    precise vec3 below = bl - off;
    precise vec3 above = off - bh;
    vec3 w = max(below, above);
    float worst = max(0.0, max(w.x, max(w.y, w.z)));
    precise float v = worst / pc.h[axis];
    if (!(isnan(v) || isinf(v))) {
        atomicMax(g_max, floatBitsToUint(max(v, 0.0)));
        if (v > pc.h.w) atomicAdd(g_count, 1u);
    }
}

// Element e (texel `te`; BRICKED: of the brick in slot `sl`) and its links to +x, +y, +z.
// BRICKED: only links whose other end is resident (materials from the atlas); those across a
// face into a brick that is not resident are check_faces' below.
void process(ivec3 e, vec4 te, uint sl) {
    if (any(isnan(te.xyz)) || any(isinf(te.xyz))) {
        atomicAdd(g_nan, 1u);
        return;
    }
    atomicMax(g_disp, floatBitsToUint(max(max(abs(te.x), abs(te.y)), abs(te.z))));
    if (!(jacobian_det(e) > 0.0)) atomicAdd(g_folded, 1u);
#ifdef BRICKED
    vec3 ce = coeff_of_material(imageLoad(material_atlas, texel_in(sl, e)).r);
#else
    vec3 ce = coeff_at(e);
#endif
    for (int axis = 0; axis < 3; axis++) {
        ivec3 n = e + AXIS_STEP[axis];
        if (n[axis] >= pc.dims[axis]) continue;
#ifdef BRICKED
        uint sn = slot_of(n);
        if (sn == NOT_RESIDENT) continue;
        vec3 cn = coeff_of_material(imageLoad(material_atlas, texel_in(sn, n)).r);
        check_link(ce, cn, te, imageLoad(grid, texel_in(sn, n)), axis);
#else
        check_link(ce, coeff_at(n), te, load(n), axis);
#endif
    }
}

#ifdef BRICKED
// The links from the faces of the brick at `base` (slot `sl`) to elements of bricks that are not
// resident (at rest, classified from the source): face f = 2 axis + (1 for the upper face),
// BRICK² elements each, `wg` at a time. An element that is not finite has its links counted by
// process() already (as there, none of them is checked).
void check_faces(ivec3 base, uint sl, uint lid, uint wg) {
    const uint FACE = uint(BRICK * BRICK);
    for (uint i = lid; i < 6u * FACE; i += wg) {
        int axis = int(i / FACE) >> 1;
        bool upper = ((i / FACE) & 1u) != 0u;
        uint k = i % FACE;
        ivec3 l = ivec3(0);
        l[axis] = upper ? BRICK - 1 : 0;
        l[(axis + 1) % 3] = int(k) % BRICK;
        l[(axis + 2) % 3] = int(k) / BRICK;
        ivec3 e = base + l;
        ivec3 o = upper ? e + AXIS_STEP[axis] : e - AXIS_STEP[axis];
        if (any(greaterThanEqual(e, pc.dims.xyz)) || o[axis] < 0 || o[axis] >= pc.dims[axis]) continue;
        if (slot_of(o) != NOT_RESIDENT) continue;
        vec4 te = GRID_LOAD_IN(grid, sl, e);
        if (any(isnan(te.xyz)) || any(isinf(te.xyz))) continue;
        vec3 ce = coeff_of_material(imageLoad(material_atlas, texel_in(sl, e)).r);
        vec3 co = coeff_of_material(source_material(o));
        if (upper) check_link(ce, co, te, vec4(0.0), axis);
        else check_link(co, ce, vec4(0.0), te, axis);
    }
}
#endif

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
                process(e, GRID_LOAD_IN(grid, sl, e), sl);
            }
    check_faces(base, sl, gl_LocalInvocationIndex, uint(ls_x * ls_y * ls_z));
#else
    ivec3 e = ivec3(gl_GlobalInvocationID);
    if (all(lessThan(e, pc.dims.xyz))) process(e, imageLoad(grid, e), 0u);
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
