#version 460
// variants: BRICKED
#define INVERSE_PAGE_BINDING 5
// Stage 5, slice-based pre-integrated volume rendering through the inverse grid. Each fragment
// looks up the deformed scalar on its slice (front) and where its viewing ray meets the next slice
// (back), and takes the slab's colour and opacity from the pre-integration table. Slices are
// drawn back to front with premultiplied "over" blending. With skipping on, a fragment whose
// two ends lie in cells of one nonzero class (occupancy_cells.comp) is a zero segment: it is
// discarded before any lookup, which leaves the image as it was.
#include "render_common.glsl"
#define CELLS_BINDING 4
#include "cells.glsl"

layout(location = 0) in vec3 model_pos;
layout(location = 0) out vec4 color;

void main() {
    vec3 y = model_pos;
    vec3 dir = normalize(y - P.eye.xyz);
    float cosang = max(dot(dir, P.forward.xyz), 1e-3);
    vec3 yb = y + dir * (P.eye.w / cosang);
    if (P.skip.x != 0) {
        uint k = class_at(cell_of(y));
        if (k != 0u && k == class_at(cell_of(yb))) discard;
    }
    vec4 c = preintegrated(scalar_at(y), scalar_at(yb));
    if (P.flags.y != 0 && c.a > 0.0) c = shade(c, y, dir);
    color = c;
}
