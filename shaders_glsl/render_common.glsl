// Shared by the renderer's shaders (slice.frag, raycast.comp, pick.comp). The deformed volume at
// a point y of the model box is the original volume at x = y + u(y), u the inverse grid: one
// trilinear lookup added to the texture coordinate. The CPU twin is src/reference/raymarch.rs.

layout(set = 0, binding = 0, std140) uniform Params {
    mat4 view_proj;
    mat4 inv_view_proj;
    vec4 eye;        // xyz = eye (model space), w = slab (sample spacing, model units)
    vec4 forward;    // xyz = unit view direction
    vec4 grad_step;  // xyz = gradient central-difference step per axis: one voxel (model units)
    vec4 box_extent; // xyz = model box, w = opacity at which ray marching stops
    vec4 value_map;  // x = texel scale, y = texel offset (texel -> intensity), z = TF lo, w = 1 / (TF hi - lo)
    ivec4 flags;     // x = deform, y = illumination, z = manual inverse filtering, w = pre-integration table size
    ivec4 viewport;  // x = width, y = height, z = TF table size
    vec4 pick;       // xy = pixel, z = step
    vec4 shading;    // x = ambient, y = diffuse, z = specular, w = shininess
    ivec4 inverse_dims;  // xyz = inverse grid elements (bricked: the atlas is not the grid)
    vec4 runs[4];        // the TF's zero runs, (lo, hi) normalised-scalar pairs (occupancy)
    ivec4 skip;          // x = leap over empty cells, y = zero runs in `runs`
    ivec4 cells;         // xyz = deformed-space cells per axis, w = voxels per cell side
    vec4 cell_size;      // xyz = a cell's size (model units)
    ivec4 volume_dims;   // xyz = volume voxels
} P;

// 1 + the zero run that holds the scalar range [smin, smax], or 0 (reference::occupancy).
uint zero_run_of(float smin, float smax) {
    for (int k = 0; k < P.skip.y; k++) {
        vec2 r = (k & 1) == 0 ? P.runs[k >> 1].xy : P.runs[k >> 1].zw;
        if (smin >= r.x && smax <= r.y) return uint(k + 1);
    }
    return 0u;
}

layout(set = 0, binding = 1) uniform sampler3D volume_tex;
layout(set = 0, binding = 2) uniform sampler3D inverse_tex;
layout(set = 0, binding = 3) uniform sampler2D preint_tex;

// Bricked inverse grid (the includer defines BRICKED and INVERSE_PAGE_BINDING): `inverse_tex`
// is the pool's atlas, found through the page table; a brick that is not resident has u = 0.
#ifdef BRICKED
#define PAGE_BINDING INVERSE_PAGE_BINDING
#define PAGE_QUALIFIER readonly
#include "bricks_page.glsl"
vec3 inverse_texel(ivec3 j) {
    uint s = slot_of(j);
    return s == NOT_RESIDENT ? vec3(0.0) : texelFetch(inverse_tex, texel_in(s, j), 0).xyz;
}
#else
vec3 inverse_texel(ivec3 j) { return texelFetch(inverse_tex, j, 0).xyz; }
#endif

// Trilinear lookup of the inverse grid at normalised coordinates c, with texel centres at the
// cell centres and clamping at the edges: by the sampler, or by hand from eight texels (always,
// when bricked).
vec3 inverse_at(vec3 c) {
#ifndef BRICKED
    if (P.flags.z == 0) return texture(inverse_tex, c).xyz;
#endif
    ivec3 n = P.inverse_dims.xyz;
    vec3 q = c * vec3(n) - 0.5;
    vec3 b = floor(q);
    vec3 f = q - b;
    ivec3 i0 = clamp(ivec3(b), ivec3(0), n - 1);
    ivec3 i1 = clamp(ivec3(b) + 1, ivec3(0), n - 1);
    // Beyond the first or last centre the clamped texels coincide, as with clamp-to-edge.
    vec3 v000 = inverse_texel(ivec3(i0.x, i0.y, i0.z));
    vec3 v100 = inverse_texel(ivec3(i1.x, i0.y, i0.z));
    vec3 v010 = inverse_texel(ivec3(i0.x, i1.y, i0.z));
    vec3 v110 = inverse_texel(ivec3(i1.x, i1.y, i0.z));
    vec3 v001 = inverse_texel(ivec3(i0.x, i0.y, i1.z));
    vec3 v101 = inverse_texel(ivec3(i1.x, i0.y, i1.z));
    vec3 v011 = inverse_texel(ivec3(i0.x, i1.y, i1.z));
    vec3 v111 = inverse_texel(ivec3(i1.x, i1.y, i1.z));
    vec3 c00 = mix(v000, v100, f.x), c10 = mix(v010, v110, f.x);
    vec3 c01 = mix(v001, v101, f.x), c11 = mix(v011, v111, f.x);
    return mix(mix(c00, c10, f.y), mix(c01, c11, f.y), f.z);
}

// Where the deformed volume at y comes from.
vec3 source_point(vec3 y) {
    if (P.flags.x == 0) return y;
    return y + inverse_at(y / P.box_extent.xyz);
}

float intensity_at(vec3 y) {
    float t = texture(volume_tex, source_point(y) / P.box_extent.xyz).r;
    return t * P.value_map.x + P.value_map.y;
}

// The TF's domain mapped to [0, 1].
float scalar_at(vec3 y) {
    return clamp((intensity_at(y) - P.value_map.z) * P.value_map.w, 0.0, 1.0);
}

vec4 preintegrated(float sf, float sb) {
    float n = float(P.flags.w);
    return texture(preint_tex, (vec2(sf, sb) * (n - 1.0) + 0.5) / n);
}

// Gradient illumination on the fly, on the deformed volume (central differences, headlight).
vec4 shade(vec4 c, vec3 y, vec3 dir) {
    vec3 e = P.grad_step.xyz;
    vec3 g = vec3(scalar_at(y + vec3(e.x, 0, 0)) - scalar_at(y - vec3(e.x, 0, 0)),
                  scalar_at(y + vec3(0, e.y, 0)) - scalar_at(y - vec3(0, e.y, 0)),
                  scalar_at(y + vec3(0, 0, e.z)) - scalar_at(y - vec3(0, 0, e.z))) / e;
    float len = length(g);
    if (!(len > 1e-6)) return c;
    float ndl = abs(dot(g / len, -dir));
    float k = P.shading.x + P.shading.y * ndl;
    float spec = P.shading.z * pow(ndl, P.shading.w) * c.a;
    return vec4(c.rgb * k + spec, c.a);
}

// Entry and exit of the ray o + t d with the model box (t >= 0); false when it misses.
bool box_hit(vec3 o, vec3 d, out float t0, out float t1) {
    vec3 inv = 1.0 / d;
    vec3 a = (vec3(0.0) - o) * inv;
    vec3 b = (P.box_extent.xyz - o) * inv;
    vec3 lo = min(a, b), hi = max(a, b);
    t0 = max(max(max(lo.x, lo.y), lo.z), 0.0);
    t1 = min(min(hi.x, hi.y), hi.z);
    return t1 > t0;
}

// The ray through pixel p (pixel units; p + 0.5 is a pixel centre).
void pixel_ray(vec2 p, out vec3 o, out vec3 d) {
    vec2 ndc = 2.0 * p / vec2(P.viewport.xy) - 1.0;
    vec4 far = P.inv_view_proj * vec4(ndc, 1.0, 1.0);
    o = P.eye.xyz;
    d = normalize(far.xyz / far.w - o);
}
