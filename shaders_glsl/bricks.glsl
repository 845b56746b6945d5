// Bricked grid storage: a grid of B^3-element bricks, of which only the resident ones have
// memory. The page table (r32ui, one texel per brick) holds each brick's slot in the pool or
// NOT_RESIDENT; a slot is a B^3 block of a 3D atlas image (several atlases share one page table:
// the forward grid's A, B and start). A brick that is not resident reads as zero displacement.
// The includer defines PAGE_BINDING and BRICKS_BINDING first. Mirrored by src/grid/bricks.rs.

#include "bricks_page.glsl"

struct BrickState {
    uint capacity;      // slots in the pool
    uint free_count;    // free slots: the first free_count entries of the free stack
    uint resident;      // entries of the resident list; with the next two, indirect arguments
    uint one_r1;        // (resident, 1, 1) of passes over every resident brick
    uint one_r2;
    uint peak;          // most bricks ever resident at once
    uint requested;     // entries of the request list since the last allocation step
    uint fresh;         // bricks the last allocation step made resident; with the next two,
    uint one_f1;        // indirect arguments (fresh, 1, 1) of the pass that initialises them
    uint one_f2;
    uint full;          // 1 once an allocation was refused in this frame for want of a free slot
    uint refused;       // bricks refused, in total (each at most once per frame)
    uint released;      // bricks released, in total
    uint allocated;     // bricks made resident, in total
    uint brick_count;   // bricks in the brick grid
    uint off_resident;  // offsets into `data` of the lists below
    uint off_fresh;
    uint off_slot_brick;
    uint off_request_flag;
    uint off_request_list;
    uint first_fresh;   // inverse pool: index in the resident list of the first brick made
                        // resident in this frame (inverse_release.comp, after the frame's first
                        // release step); the bricks from there on start their inversion cold
};
// data: free stack [capacity], resident list [capacity] (brick indices), fresh list [capacity]
// (slots), slot -> brick [capacity], request flags [brick_count] (0 free to ask, 1 asked since
// the last allocation step, 2 refused this frame), request list [brick_count].
layout(set = 0, binding = BRICKS_BINDING, std430) coherent buffer Bricks {
    BrickState bs;
    uint data[];
};

// Asks for brick bc to become resident (once per allocation step).
void request_brick(ivec3 bc, ivec3 bdims) {
    if (any(lessThan(bc, ivec3(0))) || any(greaterThanEqual(bc, bdims))) return;
    uint b = brick_index(bc, bdims);
    if (imageLoad(page_table, bc).r != NOT_RESIDENT) return;
    if (atomicCompSwap(data[bs.off_request_flag + b], 0u, 1u) == 0u) {
        uint i = atomicAdd(bs.requested, 1u);
        data[bs.off_request_list + i] = b;
    }
}

// The faces of its brick that element e lies on, as bits: 2a the low face of axis a, 2a + 1
// the high one (-x, +x, -y, +y, -z, +z).
uint brick_faces(ivec3 e) {
    ivec3 l = e - (e / BRICK) * BRICK;
    uvec3 lo = uvec3(equal(l, ivec3(0)));
    uvec3 hi = uvec3(equal(l, ivec3(BRICK - 1)));
    return lo.x | (hi.x << 1) | (lo.y << 2) | (hi.y << 3) | (lo.z << 4) | (hi.z << 5);
}

// Asks for the bricks across the faces `faces` (brick_faces' bits) of brick bc: what
// request_across_faces asks for each element, once for a workgroup whose elements all lie in
// brick bc. A kernel ORs its elements' faces together and calls this from one invocation: on
// lavapipe every storage-buffer read and atomic of request_brick is a loop over the
// subgroup's lanes, paid by every element that reaches the call, masked or not
// (docs/PERFORMANCE.md, "Bricked passes: one request per workgroup").
void request_faces(ivec3 bc, uint faces, ivec3 bdims) {
    if ((faces & 1u) != 0u) request_brick(bc - ivec3(1, 0, 0), bdims);
    if ((faces & 2u) != 0u) request_brick(bc + ivec3(1, 0, 0), bdims);
    if ((faces & 4u) != 0u) request_brick(bc - ivec3(0, 1, 0), bdims);
    if ((faces & 8u) != 0u) request_brick(bc + ivec3(0, 1, 0), bdims);
    if ((faces & 16u) != 0u) request_brick(bc - ivec3(0, 0, 1), bdims);
    if ((faces & 32u) != 0u) request_brick(bc + ivec3(0, 0, 1), bdims);
}

// An element on a brick face that moved (or is pinned) asks for the neighbour bricks across
// the faces it touches, so that the next pass can reach its neighbours there.
void request_across_faces(ivec3 e, ivec3 bdims) {
    ivec3 bc = e / BRICK;
    ivec3 l = e - bc * BRICK;
    for (int a = 0; a < 3; a++) {
        ivec3 step = ivec3(0); step[a] = 1;
        if (l[a] == 0) request_brick(bc - step, bdims);
        if (l[a] == BRICK - 1) request_brick(bc + step, bdims);
    }
}
