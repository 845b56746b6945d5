// The relaxation rule, written once for relax.comp (one element per invocation, neighbours
// from the image) and relax_block.comp (8³ blocks in shared memory). CPU twin:
// reference::relax::relaxed_texel, the same float operations in the same order. Needs
// common.glsl (link_coefficients, link_interval, narrow_box).

// Bits of `mode`: the rule (bit 0: 0 median, 1 Gibson), constrained (bit 1).
const int RELAX_GIBSON = 1;
const int RELAX_CONSTRAINED = 2;

// The median of an even count: the mean of the middle two.
float middle_two(float a, float b) {
    precise float m = (a + b) * 0.5;
    return m;
}

void sort2(inout vec3 a, inout vec3 b) {
    vec3 lo = min(a, b);
    b = max(a, b);
    a = lo;
}

// v[i] for i in 0..3 by selects, not by a dynamic index (which would put the array in memory).
vec3 pick4(vec3 v[6], int i) {
    return i == 0 ? v[0] : i == 1 ? v[1] : i == 2 ? v[2] : v[3];
}

// The per-axis median of the n (1..6) values of v that exist (bit k of `have`): the middle
// one for an odd count, the mean of the middle two for an even one. Missing values are taken as
// +inf, so that a sorting network over all six (12 compare-exchanges, each axis at once, no
// branch) puts the n existing values first, in order; the middle ones are then v[(n - 1) / 2]
// and v[n / 2]. The CPU reference sorts the existing values alone: the same order, so the same
// result (up to the sign of a zero: min and max may return either of -0 and +0, where the CPU's
// sort keeps both; the two compare equal).
vec3 median_present(vec3 dn6[6], uint have, int n) {
    vec3 v[6];
    vec3 inf = vec3(uintBitsToFloat(0x7f800000u));
    v[0] = mix(inf, dn6[0], bvec3((have & 1u) != 0u));
    v[1] = mix(inf, dn6[1], bvec3((have & 2u) != 0u));
    v[2] = mix(inf, dn6[2], bvec3((have & 4u) != 0u));
    v[3] = mix(inf, dn6[3], bvec3((have & 8u) != 0u));
    v[4] = mix(inf, dn6[4], bvec3((have & 16u) != 0u));
    v[5] = mix(inf, dn6[5], bvec3((have & 32u) != 0u));
    sort2(v[0], v[5]); sort2(v[1], v[3]); sort2(v[2], v[4]);
    sort2(v[1], v[2]); sort2(v[3], v[4]);
    sort2(v[0], v[3]); sort2(v[2], v[5]);
    sort2(v[0], v[1]); sort2(v[2], v[3]); sort2(v[4], v[5]);
    sort2(v[1], v[2]); sort2(v[3], v[4]);
    vec3 a = pick4(v, (n - 1) >> 1);
    if ((n & 1) == 1) return a;
    vec3 b = pick4(v, n >> 1);
    return vec3(middle_two(a.x, b.x), middle_two(a.y, b.y), middle_two(a.z, b.z));
}

// Gibson's rule: adds to `sum` this neighbour's violation of the equilibrium box (band_co as
// link coefficients), each axis at once.
void fold_gibson(inout vec3 sum, vec3 d, vec3 dn, vec3 band_co, bool present, int axis, int dir, float h) {
    vec3 bl, bh;
    link_interval(band_co, axis, dir, h, bl, bh);
    precise vec3 off = d - dn;
    precise vec3 fix = min(max(off, bl), bh) - off;
    precise vec3 added = sum + fix;
    sum = mix(sum, added, bvec3(present));
}

// The relaxed displacement of an element at `d` with coefficients `ce`, from its neighbours:
// neighbour k (-x, +x, -y, +y, -z, +z) exists when bit k of `have` is set (n of them, at
// least 1), at displacement dn6[k] with coefficients cn6[k] (used only when constrained).
// `keep_on_empty`: a component whose box is empty stays (red-black and block schedules, whose
// neighbours stay while it moves); else it takes the bound of larger magnitude (Jacobi).
// Written without loops or branches over the neighbours: a missing one is masked by selects,
// and each of the six is a call with constant arguments, which the compiler folds. On lavapipe
// the branches per neighbour cost about a quarter of the pass (a branch costs its code whether a
// lane takes it or not; docs/PERFORMANCE.md, "The relaxation rule without branches"), and a
// loop over the six, even marked [[unroll]], was seen left rolled by the SPIR-V optimiser, its
// arrays then indexed at run time.
vec3 relax_rule(vec3 d, vec3 ce, vec3 dn6[6], vec3 cn6[6], uint have, int n, int mode, vec3 h, float band,
                bool keep_on_empty) {
    vec3 nd = d;
    bool gibson = (mode & RELAX_GIBSON) != 0;
    bool constrained = (mode & RELAX_CONSTRAINED) != 0;
    vec3 lo = vec3(-uintBitsToFloat(0x7f800000u));
    vec3 hi = vec3(uintBitsToFloat(0x7f800000u));
    if (constrained) {
        narrow_box(lo, hi, ce, cn6[0], dn6[0], (have & 1u) != 0u, 0, -1, h.x);
        narrow_box(lo, hi, ce, cn6[1], dn6[1], (have & 2u) != 0u, 0, 1, h.x);
        narrow_box(lo, hi, ce, cn6[2], dn6[2], (have & 4u) != 0u, 1, -1, h.y);
        narrow_box(lo, hi, ce, cn6[3], dn6[3], (have & 8u) != 0u, 1, 1, h.y);
        narrow_box(lo, hi, ce, cn6[4], dn6[4], (have & 16u) != 0u, 2, -1, h.z);
        narrow_box(lo, hi, ce, cn6[5], dn6[5], (have & 32u) != 0u, 2, 1, h.z);
    }
    if (gibson) {
        vec3 band_co = vec3(1.0 - band, 1.0 + band, band);
        precise vec3 sum = vec3(0.0);
        fold_gibson(sum, d, dn6[0], band_co, (have & 1u) != 0u, 0, -1, h.x);
        fold_gibson(sum, d, dn6[1], band_co, (have & 2u) != 0u, 0, 1, h.x);
        fold_gibson(sum, d, dn6[2], band_co, (have & 4u) != 0u, 1, -1, h.y);
        fold_gibson(sum, d, dn6[3], band_co, (have & 8u) != 0u, 1, 1, h.y);
        fold_gibson(sum, d, dn6[4], band_co, (have & 16u) != 0u, 2, -1, h.z);
        fold_gibson(sum, d, dn6[5], band_co, (have & 32u) != 0u, 2, 1, h.z);
        precise vec3 mean = sum / float(n);
        precise vec3 r = d + mean;
        nd = r;
    } else {
        nd = median_present(dn6, have, n);
    }
    if (constrained) {
        bvec3 box = lessThanEqual(lo, hi);
        vec3 jacobi = mix(hi, lo, greaterThanEqual(abs(lo), abs(hi)));  // Jacobi: as before
        vec3 empty = keep_on_empty ? d : jacobi;
        vec3 clamped = min(max(nd, lo), hi);
        nd = mix(empty, clamped, box);
    }
    return nd;
}

// The move of `nd` from `d` in units of h (the largest axis), or -1 when every axis moved at
// most eps * h (the move is dropped).
float relax_move_h(vec3 d, vec3 nd, vec3 h, float eps) {
    precise vec3 delta = abs(nd - d);
    precise vec3 tol = eps * h;
    if (!any(greaterThan(delta, tol))) return -1.0;
    precise vec3 rel = delta / h;
    return max(rel.x, max(rel.y, rel.z));
}
