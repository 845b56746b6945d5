// The parallel ChainMail rule for one element (stage 2), written once for both schedules:
// chainmail.comp (the paper's global passes, neighbours read from the source image) and
// chainmail_block.comp (local iterations in shared memory). CPU twin: reference::parallel::rule,
// the same float operations in the same order. Needs common.glsl (link_coefficients,
// allowed_offset).
//
// Use: rule_open(lo, hi); rule_narrow(...) for each neighbour in the grid; then
// rule_choose(d, d0, lo, hi) and rule_move_h(d, v, h).

// The box of all displacements: nothing constrains an element yet.
void rule_open(out vec3 lo, out vec3 hi) {
    lo = vec3(-uintBitsToFloat(0x7f800000u));
    hi = vec3(uintBitsToFloat(0x7f800000u));
}

// Narrows [lo, hi] to what the neighbour along `axis` in direction `dir` (-1 or 1) at
// displacement `dn` allows, for an element of coefficients `ce` (amin, amax, shear) and a
// neighbour of `cn`; `h` is the rest spacing along `axis`.
void rule_narrow(inout vec3 lo, inout vec3 hi, vec3 ce, vec3 cn, vec3 dn, int axis, int dir, float h) {
    vec3 link = link_coefficients(ce, cn);
    for (int c = 0; c < 3; c++) {
        vec2 bo = allowed_offset(link, axis, dir, c, h);
        precise float lc = dn[c] + bo.x;
        precise float uc = dn[c] + bo.y;
        lo[c] = max(lo[c], lc);
        hi[c] = min(hi[c], uc);
    }
}

// The box is empty on some axis: the conflict choice below measures from the start `d0`.
bool rule_conflict(vec3 lo, vec3 hi) {
    return any(greaterThan(lo, hi));
}

// The new displacement of an element at `d` that stood at `d0` when this deformation began:
// clamped into the box; on an empty axis the bound farther from `d0`.
vec3 rule_choose(vec3 d, vec3 d0, vec3 lo, vec3 hi) {
    vec3 v;
    for (int c = 0; c < 3; c++) {
        if (lo[c] <= hi[c]) {
            v[c] = min(max(d[c], lo[c]), hi[c]);
        } else {
            precise float dl = abs(lo[c] - d0[c]);
            precise float dh = abs(hi[c] - d0[c]);
            v[c] = dl >= dh ? lo[c] : hi[c];
        }
    }
    return v;
}

// The move from `d` to `v` in units of the spacing `h.xyz` (the largest axis), or -1 when it is
// at most `h.w * h` on every axis (dropped).
float rule_move_h(vec3 d, vec3 v, vec4 h) {
    precise vec3 delta = abs(v - d);
    precise vec3 tol = h.w * h.xyz;
    if (!any(greaterThan(delta, tol))) return -1.0;
    precise vec3 rel = delta / h.xyz;
    return max(rel.x, max(rel.y, rel.z));
}
