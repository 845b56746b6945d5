// Shared definitions of vkdeform's kernels. The Rust mirrors are in src/stages/ and src/grid/.

// Forward-grid texel: xyz = displacement in model units, w = flags as uint bits.
#define PINNED_BIT 0x80000000u   // pinned by the active grab
#define FIXED_BIT 0x40000000u    // its material is marked fixed = true: never moves
#define HELD_BITS 0xc0000000u    // pinned or fixed
#define PASS_MASK 0x3fffffffu    // global pass number of its last ChainMail move (0 = never)

// The ChainMail link rule. For the link from element e to its neighbour n = e + dir * axis,
// the interval [bl, bh] that d_e - d_n must lie in, each component at once (on `axis`: stretch
// (amax - 1) h to squeeze (1 - amin) h; across it: shear h either way). `co` = (amin, amax,
// shear) already averaged over the two elements; h = rest spacing along `axis`. The Rust
// mirror is `Coefficients::allowed_offset`, one component at a time.
void link_interval(vec3 co, int axis, int dir, float h, out vec3 bl, out vec3 bh) {
    precise float s = co.z * h;
    precise float stretch = (co.y - 1.0) * h;
    precise float squeeze = (1.0 - co.x) * h;
    bl = vec3(-s);
    bh = vec3(s);
    bl[axis] = dir > 0 ? -stretch : -squeeze;
    bh[axis] = dir > 0 ? squeeze : stretch;
}

vec3 link_coefficients(vec3 a, vec3 b) {
    precise vec3 sum = a + b;
    precise vec3 link = sum * 0.5;
    return link;
}

const ivec3 AXIS_STEP[3] = ivec3[3](ivec3(1, 0, 0), ivec3(0, 1, 0), ivec3(0, 0, 1));

// Narrows the box [lo, hi] of displacements an element of coefficients `ce` may take by the
// link to its neighbour along `axis` on side `dir` (-1 or 1), at displacement `dn` with
// coefficients `cn` (h: the rest spacing along `axis`), by the interval link_interval gives.
// `present` false (no such neighbour): unchanged, by a select rather than a branch, so that a
// caller can run all six neighbours as straight-line code (the ChainMail and relaxation rules;
// on lavapipe a branch costs its code whether a lane takes it or not).
void narrow_box(inout vec3 lo, inout vec3 hi, vec3 ce, vec3 cn, vec3 dn, bool present, int axis, int dir,
                float h) {
    vec3 bl, bh;
    link_interval(link_coefficients(ce, cn), axis, dir, h, bl, bh);
    precise vec3 l = dn + bl;
    precise vec3 u = dn + bh;
    bvec3 p = bvec3(present);
    lo = mix(lo, max(lo, l), p);
    hi = mix(hi, min(hi, u), p);
}

// Element i (0 .. 6 b² - 1) of the face halo of a block of side b, in the block's coordinates
// (-1 .. b): face f = i / b² is on axis f / 2, below the block for an even f and above it for an
// odd one, and i % b² runs over the face's other two axes. The block kernels (chainmail_block.comp,
// relax_block.comp) load their halo in this order.
ivec3 face_halo_element(uint i, int b) {
    uint f = i / uint(b * b), u = i % uint(b * b);
    int axis = int(f >> 1);
    ivec3 l = ivec3(0);
    l[axis] = (f & 1u) == 0u ? -1 : b;
    l[(axis + 1) % 3] = int(u) % b;
    l[(axis + 2) % 3] = int(u) / b;
    return l;
}
