// Tissue coefficients: each element's material and the material table. The includer defines
// MATERIAL_INDEX_BINDING and MATERIAL_TABLE_BINDING first, and when BRICKED also
// MATERIAL_ATLAS_BINDING and TISSUE_VOLUME_BINDING, after including bricks.glsl.
//
// Dense: the material index (an R8_UINT image over the whole grid, read through a sampler with
// texelFetch, so no optional storage format is needed), classified at setup by tissue.comp.
// BRICKED: nothing is classified up front. A brick's materials are computed when it becomes
// resident (brick_init.comp) into the material atlas (R32_UINT, one texel per element of a
// slot, beside the pool's other atlases); an element of a brick that is not resident is
// classified where it is read. The source is the volume (`tissue_volume`, classified as
// tissue.comp does) or, for given coefficients, `material_index` over the whole grid.
struct MaterialEntry {
    float lo, hi;          // intensity range, inclusive
    float amin, amax;
    float shear, anchored; // anchored: 1 = a fixed material, never moves
    float _p1, _p2;
};
// grid.xyz: grid dims, grid.w: material count; vol.xyz: volume dims, vol.w: the source
// (0: the volume, 1: the given index); map: a volume texel t means t * map.x + map.y.
struct TissueHeader { ivec4 grid; ivec4 vol; vec4 map; };
layout(set = 0, binding = MATERIAL_INDEX_BINDING) uniform usampler3D material_index;
layout(set = 0, binding = MATERIAL_TABLE_BINDING, std430) readonly buffer MaterialTable {
    TissueHeader tissue;
    MaterialEntry materials[];
};
// The same materials' (amin, amax, shear, anchored) as a uniform block (stages::tissue
// MaterialCoefficients), for the per-element lookups of the grid kernels (coeff_of_material).
// On lavapipe (Mesa 22.3) a storage-buffer read is a loop over the subgroup's lanes, each with
// its bounds check, three per lookup; a uniform-block read at a run-time index is a gather
// (docs/PERFORMANCE.md, "Relaxation in runs along z; the coefficients in a uniform block").
// Read only at run-time indices: lavapipe compiles a shader again, with the value folded in,
// at every bind for a uniform read at a constant offset that decides a branch or a loop, and
// the header (material count, source) does, so it stays in the storage block. The includer defines
// MATERIAL_COEFF_BINDING. stages::tissue::MAX_TABLE entries (256, what the one-byte index
// holds); those past the table's materials are zero.
#define MAX_TABLE 256
layout(set = 0, binding = MATERIAL_COEFF_BINDING, std140) uniform MaterialCoefficients {
    vec4 material_coeff[MAX_TABLE];
};

#ifdef BRICKED
#ifndef MATERIAL_ATLAS_QUALIFIER
#define MATERIAL_ATLAS_QUALIFIER readonly
#endif
layout(set = 0, binding = MATERIAL_ATLAS_BINDING, r32ui) uniform MATERIAL_ATLAS_QUALIFIER uimage3D material_atlas;
layout(set = 0, binding = TISSUE_VOLUME_BINDING) uniform sampler3D tissue_volume;
#define CLASSIFY_VOLUME tissue_volume
#include "classify.glsl"

// The material of element e from the source, not from the atlas.
uint source_material(ivec3 e) {
    if (tissue.vol.w == 1) return texelFetch(material_index, e, 0).r;
    bool matched;
    return classify_element(e, tissue.grid.xyz, tissue.vol.xyz, tissue.map.xy, tissue.grid.w, matched);
}

#ifndef MATERIAL_ATLAS_WRITER
uint material_of(ivec3 e) {
    uint s = slot_of(e);
    return s == NOT_RESIDENT ? source_material(e) : imageLoad(material_atlas, texel_in(s, e)).r;
}
// The material of element e of a resident brick whose slot `sl` the caller knows: the atlas
// alone, without material_of's branch that classifies an element of a brick that is not
// resident (on lavapipe a branch costs its code whether a lane takes it or not).
uint material_in(uint sl, ivec3 e) { return imageLoad(material_atlas, texel_in(sl, e)).r; }
#endif
#else
uint material_of(ivec3 e) { return texelFetch(material_index, e, 0).r; }
uint material_in(uint sl, ivec3 e) { return material_of(e); }
#endif

// (amin, amax, shear) of material k.
vec3 coeff_of_material(uint k) {
    return material_coeff[k].xyz;
}

#ifndef MATERIAL_ATLAS_WRITER
// (amin, amax, shear) of element e.
vec3 coeff_at(ivec3 e) { return coeff_of_material(material_of(e)); }
#endif

#ifdef MATERIAL_NEIGHBOURS_BINDING
// Dense grids whose table has at most 16 materials (PACKED_NEIGHBOURS, set by the stage): each
// element's material and its six neighbours' in one texel (material_neighbours.comp: bits 0-3
// its own, 4 + 4k .. 7 + 4k neighbour k's, its own where there is none). Otherwise a placeholder,
// never read. The includer defines MATERIAL_NEIGHBOURS_BINDING and takes constant_id 3.
layout(constant_id = 3) const bool PACKED_NEIGHBOURS = false;
layout(set = 0, binding = MATERIAL_NEIGHBOURS_BINDING, r32ui) uniform readonly uimage3D material_neighbours;
#endif

#ifndef MATERIAL_ATLAS_WRITER
// The materials of element e (`me`) and of its six neighbours k = -x, +x, -y, +y, -z, +z
// (`mq`), read at qc[k] (clamped into the grid) where bit k of `have` says neighbour k exists;
// returns whether an existing neighbour has another material (a mixed link). One texel when
// the materials are packed, else seven reads of the index (or, BRICKED, the atlas).
bool materials_around(ivec3 e, ivec3 qc[6], uint have, out uint me, out uint mq[6]) {
#ifdef MATERIAL_NEIGHBOURS_BINDING
    if (PACKED_NEIGHBOURS) {
        uint code = imageLoad(material_neighbours, e).r;
        me = code & 15u;
        // Written out, not a loop (the includer may not enable loop attributes, and a loop over
        // the six was seen left rolled by the optimiser, its arrays then indexed at run time).
        mq[0] = (code >> 4) & 15u;
        mq[1] = (code >> 8) & 15u;
        mq[2] = (code >> 12) & 15u;
        mq[3] = (code >> 16) & 15u;
        mq[4] = (code >> 20) & 15u;
        mq[5] = (code >> 24) & 15u;
        // A missing neighbour is coded as e's own material.
        return (code >> 4) != me * 0x111111u;
    }
#endif
    me = material_of(e);
    mq[0] = material_of(qc[0]);
    mq[1] = material_of(qc[1]);
    mq[2] = material_of(qc[2]);
    mq[3] = material_of(qc[3]);
    mq[4] = material_of(qc[4]);
    mq[5] = material_of(qc[5]);
    // Neighbour k differs and exists (bit k of `have`), per axis for the lower and upper ones.
    uvec3 lower = uvec3(notEqual(uvec3(mq[0], mq[2], mq[4]), uvec3(me))) & (uvec3(have) >> uvec3(0u, 2u, 4u));
    uvec3 upper = uvec3(notEqual(uvec3(mq[1], mq[3], mq[5]), uvec3(me))) & (uvec3(have) >> uvec3(1u, 3u, 5u));
    return any(notEqual((lower | upper) & 1u, uvec3(0u)));
}
#endif
