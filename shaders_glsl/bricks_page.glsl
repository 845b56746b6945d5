// The page table of a bricked grid and the slot arithmetic (see bricks.glsl). The includer
// defines PAGE_BINDING, and PAGE_QUALIFIER if not `coherent` (e.g. `readonly`).
#ifndef PAGE_QUALIFIER
#define PAGE_QUALIFIER coherent
#endif
layout(constant_id = 3) const int BRICK = 8;     // elements per brick side
layout(constant_id = 4) const int ATLAS_X = 16;  // slots per atlas row
layout(constant_id = 5) const int ATLAS_Y = 16;  // slot rows per atlas layer

const uint NOT_RESIDENT = 0xffffffffu;

layout(set = 0, binding = PAGE_BINDING, r32ui) uniform PAGE_QUALIFIER uimage3D page_table;

ivec3 brick_dims(ivec3 grid_dims) { return (grid_dims + BRICK - 1) / BRICK; }

ivec3 brick_coord(uint b, ivec3 bdims) {
    return ivec3(int(b % uint(bdims.x)), int((b / uint(bdims.x)) % uint(bdims.y)), int(b / uint(bdims.x * bdims.y)));
}

uint brick_index(ivec3 bc, ivec3 bdims) { return uint(bc.x + bdims.x * (bc.y + bdims.y * bc.z)); }

ivec3 slot_origin(uint s) {
    return ivec3(int(s % uint(ATLAS_X)), int((s / uint(ATLAS_X)) % uint(ATLAS_Y)), int(s / uint(ATLAS_X * ATLAS_Y))) * BRICK;
}

uint slot_of(ivec3 e) { return imageLoad(page_table, e / BRICK).r; }

// The atlas texel of element e in slot s.
ivec3 texel_in(uint s, ivec3 e) { return slot_origin(s) + (e - (e / BRICK) * BRICK); }

// Words of the BrickState header ahead of `data` (bricks.glsl), for kernels that read another
// pool's bookkeeping as raw words; word 2 is `resident`, 15 `off_resident`, 20 `first_fresh`.
#define BRICK_STATE_WORDS 21u
#define BRICK_FIRST_FRESH_WORD 20u
