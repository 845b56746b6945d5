// Classification of one grid element (stage 0, tissue coefficients): the mean of the voxels its
// cell covers (a box filter), through the material list; the first material whose intensity
// range holds the mean wins, and no match takes the last material. Shared by tissue.comp (the
// whole grid at setup, dense grids) and tissue.glsl (bricked grids: a brick's elements when it
// becomes resident, and an element of a brick that is not). The includer declares
// `MaterialEntry materials[]` and defines CLASSIFY_VOLUME, the volume's sampler3D.
// CPU reference: reference::tissue::box_filter + grid::TissueCoefficients::classify.

// Voxel range [lo, hi) covered by grid cell i along one axis (see reference::tissue).
ivec2 cell_range(int i, int n, int v) {
    int lo = (i * v) / n;
    int hi = ((i + 1) * v + n - 1) / n;
    hi = max(hi, lo + 1);
    return ivec2(min(lo, v - 1), min(hi, v));
}

// `sum0` plus the box sum of rows [row0, row0 + rows) of the cell (rx, ry, rz), a row being one
// y and z of the cell (row r: y = ry.x + r % ny, z = rz.x + r / ny), its voxels added along x,
// one at a time, to the running sum: so a cell summed a few rows per dispatch (tissue.comp,
// which passes the sum so far as `sum0`) is added in the same order as in one loop and as the
// CPU reference. The split keeps each shader run under a loop-iteration budget (lavapipe ends
// the loops of a subgroup's run, silently, after 65 535 iterations in all;
// `stages::tissue::SumPlan`).
float box_sum_rows(float sum0, ivec2 rx, ivec2 ry, ivec2 rz, vec2 map, int row0, int rows) {
    int ny = ry.y - ry.x;
    int end = min(row0 + rows, ny * (rz.y - rz.x));
    precise float sum = sum0;
    for (int r = row0; r < end; r++) {
        int y = ry.x + r % ny, z = rz.x + r / ny;
        for (int x = rx.x; x < rx.y; x++)
            sum += texelFetch(CLASSIFY_VOLUME, ivec3(x, y, z), 0).r * map.x + map.y;
    }
    return sum;
}

// The material of a cell of mean `mean` among `count` materials: the first whose range holds
// it, else the last; `matched` says whether a range held it.
uint material_of_mean(float mean, int count, out bool matched) {
    matched = false;
    for (int k = 0; k < count; k++) {
        if (mean >= materials[k].lo && mean <= materials[k].hi) { matched = true; return uint(k); }
    }
    return uint(count - 1);
}

// The material of element g of a grid of dims `grid` over a volume of dims `vol`, whose texel t
// means the intensity t * map.x + map.y; `count` materials. `matched` says whether a range held
// the mean. The whole cell in one loop: bricked grids classify this way only cells of at most
// `stages::tissue::LAZY_MAX_CELL_VOXELS` voxels (larger cells are classified up front).
uint classify_element(ivec3 g, ivec3 grid, ivec3 vol, vec2 map, int count, out bool matched) {
    ivec2 rx = cell_range(g.x, grid.x, vol.x);
    ivec2 ry = cell_range(g.y, grid.y, vol.y);
    ivec2 rz = cell_range(g.z, grid.z, vol.z);
    precise float sum = box_sum_rows(0.0, rx, ry, rz, map, 0, (ry.y - ry.x) * (rz.y - rz.x));
    precise float n = float((rx.y - rx.x) * (ry.y - ry.x) * (rz.y - rz.x));
    return material_of_mean(sum / n, count, matched);
}
