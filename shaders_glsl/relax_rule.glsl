// The relaxation rule, written once for relax.comp (one element per invocation, neighbours
// from the image) and relax_block.comp (8³ blocks in shared memory). CPU twin:
// reference::relax::relaxed_texel, the same float operations in the same order. Needs
// common.glsl (link_coefficients, allowed_offset).

// Bits of `mode`: the rule (bit 0: 0 median, 1 Gibson), constrained (bit 1).
const int RELAX_GIBSON = 1;
const int RELAX_CONSTRAINED = 2;

// The median of an even count: the mean of the middle two.
float middle_two(float a, float b) {
    precise float m = (a + b) * 0.5;
    return m;
}

float median_of(float v[6], int n) {
    // Insertion sort of the first n values; n is 1..6.
    for (int i = 1; i < n; i++) {
        float x = v[i];
        int j = i - 1;
        while (j >= 0 && v[j] > x) { v[j + 1] = v[j]; j--; }
        v[j + 1] = x;
    }
    if ((n & 1) == 1) return v[n >> 1];
    return middle_two(v[(n >> 1) - 1], v[n >> 1]);
}

void sort2(inout vec3 a, inout vec3 b) {
    vec3 lo = min(a, b);
    b = max(a, b);
    a = lo;
}

// The per-axis median of six values (an element with all six neighbours: every element but
// those on the grid's faces). A sorting network (12 compare-exchanges, no branch, each axis at
// once), where the insertion sort of median_of branches per value: the same middle two values,
// so the same result (up to the sign of a zero: min and max may return either of -0 and +0,
// where the CPU's sort keeps both; the two compare equal).
vec3 median6(vec3 v[6]) {
    sort2(v[0], v[5]); sort2(v[1], v[3]); sort2(v[2], v[4]);
    sort2(v[1], v[2]); sort2(v[3], v[4]);
    sort2(v[0], v[3]); sort2(v[2], v[5]);
    sort2(v[0], v[1]); sort2(v[2], v[3]); sort2(v[4], v[5]);
    sort2(v[1], v[2]); sort2(v[3], v[4]);
    return vec3(middle_two(v[2].x, v[3].x), middle_two(v[2].y, v[3].y), middle_two(v[2].z, v[3].z));
}

// The relaxed displacement of an element at `d` with coefficients `ce`, from its neighbours:
// neighbour k (-x, +x, -y, +y, -z, +z) exists when bit k of `have` is set (n of them, at
// least 1), at displacement dn6[k] with coefficients cn6[k] (read only when constrained).
// `keep_on_empty`: a component whose box is empty stays (red-black and block schedules, whose
// neighbours stay while it moves); else it takes the bound of larger magnitude (Jacobi).
vec3 relax_rule(vec3 d, vec3 ce, vec3 dn6[6], vec3 cn6[6], uint have, int n, int mode, vec3 h, float band,
                bool keep_on_empty) {
    vec3 nd = d;
    precise vec3 sum = vec3(0.0);
    vec3 band_co = vec3(1.0 - band, 1.0 + band, band);
    bool gibson = (mode & RELAX_GIBSON) != 0;
    bool constrained = (mode & RELAX_CONSTRAINED) != 0;
    vec3 lo = vec3(-uintBitsToFloat(0x7f800000u));
    vec3 hi = vec3(uintBitsToFloat(0x7f800000u));
    [[unroll]] for (int k = 0; k < 6; k++) {
        if ((have & (1u << k)) == 0u) continue;
        int axis = k >> 1;
        int dir = ((k & 1) == 0) ? -1 : 1;
        vec3 dn = dn6[k];
        if (constrained) {
            vec3 link = link_coefficients(ce, cn6[k]);
            [[unroll]] for (int c = 0; c < 3; c++) {
                vec2 b = allowed_offset(link, axis, dir, c, h[axis]);
                precise float l = dn[c] + b.x;
                precise float u = dn[c] + b.y;
                lo[c] = max(lo[c], l);
                hi[c] = min(hi[c], u);
            }
        }
        if (gibson) {
            [[unroll]] for (int c = 0; c < 3; c++) {
                vec2 b = allowed_offset(band_co, axis, dir, c, h[axis]);
                precise float off = d[c] - dn[c];
                precise float fix = min(max(off, b.x), b.y) - off;
                sum[c] += fix;
            }
        }
    }
    if (gibson) {
        precise vec3 mean = sum / float(n);
        precise vec3 r = d + mean;
        nd = r;
    } else if (n == 6) {
        nd = median6(dn6);
    } else {
        // On a face: the existing neighbours in order, as the CPU reference lists them.
        float vx[6]; float vy[6]; float vz[6];
        int m = 0;
        for (int k = 0; k < 6; k++) {
            if ((have & (1u << k)) == 0u) continue;
            vx[m] = dn6[k].x; vy[m] = dn6[k].y; vz[m] = dn6[k].z;
            m++;
        }
        nd = vec3(median_of(vx, n), median_of(vy, n), median_of(vz, n));
    }
    if (constrained) {
        [[unroll]] for (int c = 0; c < 3; c++) {
            if (lo[c] <= hi[c]) nd[c] = min(max(nd[c], lo[c]), hi[c]);
            else if (keep_on_empty) nd[c] = d[c];
            else nd[c] = abs(lo[c]) >= abs(hi[c]) ? lo[c] : hi[c];  // Jacobi: as before
        }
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
