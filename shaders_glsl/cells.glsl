// The deformed-space cells' classes (occupancy_cells.comp) as the renderers read them: 0 may
// show something; k > 0 holds only scalars of the TF's zero run k. The includer defines
// CELLS_BINDING and includes render_common.glsl first. CPU twin: reference::occupancy::CellGrid.
layout(set = 0, binding = CELLS_BINDING, std430) readonly buffer Cells { uint cell_class[]; };

// The cell holding p, clamped to the grid (a point beyond the box belongs to the boundary
// cell, whose class covers it).
ivec3 cell_of(vec3 p) {
    return clamp(ivec3(floor(p / P.cell_size.xyz)), ivec3(0), P.cells.xyz - 1);
}

uint class_at(ivec3 c) {
    return cell_class[c.x + P.cells.x * (c.y + P.cells.y * c.z)];
}

// Where the ray o + t d leaves cell c, and across which axis.
float cell_exit(vec3 o, vec3 d, ivec3 c, out int axis) {
    float best = 3.0e38;
    axis = 0;
    for (int a = 0; a < 3; a++) {
        if (d[a] != 0.0) {
            float face = float(c[a] + (d[a] > 0.0 ? 1 : 0)) * P.cell_size[a];
            float t = (face - o[a]) / d[a];
            if (t < best) { best = t; axis = a; }
        }
    }
    return best;
}
