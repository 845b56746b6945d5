// The second half of releasing bricks (forward: brick_release.comp, inverse:
// inverse_release.comp): with a release mark per slot in the fresh list's space (1 = release;
// no allocation runs between marking and this), one workgroup of 64 gives the marked slots
// back to the free stack, clears their page-table entries and compacts the resident list in
// order. The includer has included bricks.glsl; call from uniform control flow.
shared uint g_count;

void compact_released(ivec3 bdims) {
    uint lid = gl_LocalInvocationIndex;
    if (lid == 0u) g_count = 0u;
    barrier();
    uint n = bs.resident;
    uint free0 = bs.free_count;
    for (uint i = lid; i < n; i += 64u) {
        uint b = data[bs.off_resident + i];
        ivec3 bc = brick_coord(b, bdims);
        uint slot = imageLoad(page_table, bc).r;
        if (data[bs.off_fresh + slot] == 1u) {
            imageStore(page_table, bc, uvec4(NOT_RESIDENT));
            uint k = atomicAdd(g_count, 1u);
            data[free0 + k] = slot;
        }
    }
    memoryBarrierImage();
    memoryBarrierBuffer();
    barrier();
    // Keep the rest, in order (one invocation; resident lists are short).
    if (lid == 0u) {
        uint kept = 0u;
        for (uint i = 0u; i < n; i++) {
            uint b = data[bs.off_resident + i];
            if (imageLoad(page_table, brick_coord(b, bdims)).r != NOT_RESIDENT) {
                data[bs.off_resident + kept] = b;
                kept++;
            }
        }
        bs.resident = kept;
        bs.free_count = free0 + g_count;
        bs.released += g_count;
    }
}
