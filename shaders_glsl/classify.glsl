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

// The material of element g of a grid of dims `grid` over a volume of dims `vol`, whose texel t
// means the intensity t * map.x + map.y; `count` materials. `matched` says whether a range held
// the mean.
uint classify_element(ivec3 g, ivec3 grid, ivec3 vol, vec2 map, int count, out bool matched) {
    ivec2 rx = cell_range(g.x, grid.x, vol.x);
    ivec2 ry = cell_range(g.y, grid.y, vol.y);
    ivec2 rz = cell_range(g.z, grid.z, vol.z);
    precise float sum = 0.0;
    for (int z = rz.x; z < rz.y; z++)
        for (int y = ry.x; y < ry.y; y++)
            for (int x = rx.x; x < rx.y; x++)
                sum += texelFetch(CLASSIFY_VOLUME, ivec3(x, y, z), 0).r * map.x + map.y;
    precise float n = float((rx.y - rx.x) * (ry.y - ry.x) * (rz.y - rz.x));
    precise float mean = sum / n;
    matched = false;
    for (int k = 0; k < count; k++) {
        if (mean >= materials[k].lo && mean <= materials[k].hi) { matched = true; return uint(k); }
    }
    return uint(count - 1);
}
