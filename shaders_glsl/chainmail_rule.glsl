// The parallel ChainMail rule for one element (stage 2), written once for both schedules:
// chainmail.comp (the paper's global passes, neighbours read from the source image) and
// chainmail_block.comp (local iterations in shared memory). CPU twin: reference::parallel::rule,
// the same float operations in the same order. Needs common.glsl (narrow_box).
//
// Use: rule_open(lo, hi); narrow_box(...) (common.glsl) for each neighbour; then
// rule_choose(d, d0, lo, hi) and rule_move_h(d, v, h).

// The box of all displacements: nothing constrains an element yet.
void rule_open(out vec3 lo, out vec3 hi) {
    lo = vec3(-uintBitsToFloat(0x7f800000u));
    hi = vec3(uintBitsToFloat(0x7f800000u));
}

// The box is empty on some axis: the conflict choice below measures from the start `d0`.
bool rule_conflict(vec3 lo, vec3 hi) {
    return any(greaterThan(lo, hi));
}

// The new displacement of an element at `d` that stood at `d0` when this deformation began:
// clamped into the box; on an empty axis the bound farther from `d0`.
vec3 rule_choose(vec3 d, vec3 d0, vec3 lo, vec3 hi) {
    // Both choices on every axis, then a select (no branch per component).
    vec3 clamped = min(max(d, lo), hi);
    precise vec3 dl = abs(lo - d0);
    precise vec3 dh = abs(hi - d0);
    vec3 farther = mix(hi, lo, greaterThanEqual(dl, dh));
    return mix(farther, clamped, lessThanEqual(lo, hi));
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
