// Trilinear lookups in a grid image whose texel centres are the cell centres, clamped at the
// edges. Positions are split into an integer base and a small fraction (texel-index units),
// so precision does not depend on the grid's size. CPU twin: src/reference/sample.rs.
// Needs `grid_dims` (ivec3) and either `grid_image` (an rgba32f image3D) or GRID_FETCH(e)
// (a bricked forward grid) defined by the includer.
#ifndef GRID_FETCH
#define GRID_FETCH(e) imageLoad(grid_image, e)
#endif

struct Taps { int i0; int i1; float f; bool inner; };

Taps axis_taps(int base, float frac, int n) {
    Taps t;
    if (n == 1) { t.i0 = 0; t.i1 = 0; t.f = 0.0; t.inner = false; return t; }
    float fl = floor(frac);
    int i = base + int(fl);
    precise float f = frac - fl;
    int last = n - 1;
    if (i < 0) { t.i0 = 0; t.i1 = 1; t.f = 0.0; t.inner = false; }
    else if (i >= last) { t.i0 = last - 1; t.i1 = last; t.f = 1.0; t.inner = false; }
    else { t.i0 = i; t.i1 = i + 1; t.f = f; t.inner = true; }
    return t;
}

float lerp_p(float a, float b, float t) {
    precise float r = a + (b - a) * t;
    return r;
}

// Displacement at base + frac; `grad[a]` = d d / d x_a in model units (zero across clamped axes).
// `inv_h` = 1 / h per axis, computed on the host: multiplying keeps GPU and CPU bit-identical
// (drivers may lower a division to a reciprocal and a multiply).
vec3 trilinear_grad(ivec3 base, vec3 frac, vec3 inv_h, out mat3 grad) {
    Taps tx = axis_taps(base.x, frac.x, grid_dims.x);
    Taps ty = axis_taps(base.y, frac.y, grid_dims.y);
    Taps tz = axis_taps(base.z, frac.z, grid_dims.z);
    vec3 v000 = GRID_FETCH(ivec3(tx.i0, ty.i0, tz.i0)).xyz;
    vec3 v100 = GRID_FETCH(ivec3(tx.i1, ty.i0, tz.i0)).xyz;
    vec3 v010 = GRID_FETCH(ivec3(tx.i0, ty.i1, tz.i0)).xyz;
    vec3 v110 = GRID_FETCH(ivec3(tx.i1, ty.i1, tz.i0)).xyz;
    vec3 v001 = GRID_FETCH(ivec3(tx.i0, ty.i0, tz.i1)).xyz;
    vec3 v101 = GRID_FETCH(ivec3(tx.i1, ty.i0, tz.i1)).xyz;
    vec3 v011 = GRID_FETCH(ivec3(tx.i0, ty.i1, tz.i1)).xyz;
    vec3 v111 = GRID_FETCH(ivec3(tx.i1, ty.i1, tz.i1)).xyz;
    vec3 d;
    for (int c = 0; c < 3; c++) {
        float c00 = lerp_p(v000[c], v100[c], tx.f);
        float c10 = lerp_p(v010[c], v110[c], tx.f);
        float c01 = lerp_p(v001[c], v101[c], tx.f);
        float c11 = lerp_p(v011[c], v111[c], tx.f);
        float c0 = lerp_p(c00, c10, ty.f);
        float c1 = lerp_p(c01, c11, ty.f);
        d[c] = lerp_p(c0, c1, tz.f);
        float dx = lerp_p(lerp_p(v100[c] - v000[c], v110[c] - v010[c], ty.f),
                          lerp_p(v101[c] - v001[c], v111[c] - v011[c], ty.f), tz.f);
        float dy = lerp_p(lerp_p(v010[c] - v000[c], v110[c] - v100[c], tx.f),
                          lerp_p(v011[c] - v001[c], v111[c] - v101[c], tx.f), tz.f);
        float dz = lerp_p(lerp_p(v001[c] - v000[c], v101[c] - v100[c], tx.f),
                          lerp_p(v011[c] - v010[c], v111[c] - v110[c], tx.f), ty.f);
        // grad[a][c]: column a holds d/dx_a of all components.
        grad[0][c] = tx.inner ? dx * inv_h.x : 0.0;
        grad[1][c] = ty.inner ? dy * inv_h.y : 0.0;
        grad[2][c] = tz.inner ? dz * inv_h.z : 0.0;
    }
    return d;
}
