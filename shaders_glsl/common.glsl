// Shared definitions of vkdeform's kernels. The Rust mirrors are in src/stages/ and src/grid/.

// Forward-grid texel: xyz = displacement in model units, w = flags as uint bits.
#define PINNED_BIT 0x80000000u   // pinned by the active grab
#define FIXED_BIT 0x40000000u    // its material is marked fixed = true: never moves
#define HELD_BITS 0xc0000000u    // pinned or fixed
#define PASS_MASK 0x3fffffffu    // global pass number of its last ChainMail move (0 = never)

// The ChainMail link rule. For the link from element e to its neighbour n = e + dir * axis,
// returns the interval that component c of d_e - d_n must lie in. `co` = (amin, amax, shear)
// already averaged over the two elements; h = rest spacing along `axis`.
vec2 allowed_offset(vec3 co, int axis, int dir, int c, float h) {
    if (c == axis) {
        precise float stretch = (co.y - 1.0) * h;
        precise float squeeze = (1.0 - co.x) * h;
        return dir > 0 ? vec2(-stretch, squeeze) : vec2(-squeeze, stretch);
    }
    precise float s = co.z * h;
    return vec2(-s, s);
}

vec3 link_coefficients(vec3 a, vec3 b) {
    precise vec3 sum = a + b;
    precise vec3 link = sum * 0.5;
    return link;
}

const ivec3 AXIS_STEP[3] = ivec3[3](ivec3(1, 0, 0), ivec3(0, 1, 0), ivec3(0, 0, 1));
