// Tissue coefficients: a per-element material index (an R8_UINT image, read through a sampler
// with texelFetch, so no optional storage format is needed) and the material table. The
// includer defines MATERIAL_INDEX_BINDING and MATERIAL_TABLE_BINDING first.
struct MaterialEntry {
    float lo, hi;          // intensity range, inclusive
    float amin, amax;
    float shear, anchored; // anchored: 1 = a fixed material, never moves
    float _p1, _p2;
};
layout(set = 0, binding = MATERIAL_INDEX_BINDING) uniform usampler3D material_index;
layout(set = 0, binding = MATERIAL_TABLE_BINDING, std430) readonly buffer MaterialTable { MaterialEntry materials[]; };

// (amin, amax, shear) of element e.
vec3 coeff_at(ivec3 e) {
    MaterialEntry m = materials[texelFetch(material_index, e, 0).r];
    return vec3(m.amin, m.amax, m.shear);
}
