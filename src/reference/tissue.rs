//! Box filter of the volume down to the grid's resolution (the CPU twin of `tissue.comp`).
//!
//! Grid cell `i` of `n` along an axis of `v` voxels averages voxels `[i*v/n, ceil((i+1)*v/n))`
//! (at least one voxel), so a grid coarser than the volume averages whole blocks and a finer
//! grid takes the nearest voxel.

use glam::UVec3;

/// Voxel range `[lo, hi)` of grid cell `i` along one axis.
pub fn cell_range(i: u32, n: u32, v: u32) -> (u32, u32) {
    let (i, n, v) = (i as u64, n as u64, v as u64);
    let lo = (i * v) / n;
    let hi = ((i + 1) * v).div_ceil(n).max(lo + 1);
    (lo.min(v - 1) as u32, hi.min(v) as u32)
}

/// Mean intensity of each grid cell, x fastest, summed in the same order as the GPU.
pub fn box_filter(volume: &[f32], vol_dims: UVec3, grid_dims: UVec3) -> Vec<f32> {
    let mut out = Vec::with_capacity((grid_dims.x * grid_dims.y * grid_dims.z) as usize);
    let vx = vol_dims.x as usize;
    let vxy = vx * vol_dims.y as usize;
    for gz in 0..grid_dims.z {
        let rz = cell_range(gz, grid_dims.z, vol_dims.z);
        for gy in 0..grid_dims.y {
            let ry = cell_range(gy, grid_dims.y, vol_dims.y);
            for gx in 0..grid_dims.x {
                let rx = cell_range(gx, grid_dims.x, vol_dims.x);
                let mut sum = 0.0f32;
                for z in rz.0..rz.1 {
                    for y in ry.0..ry.1 {
                        let row = z as usize * vxy + y as usize * vx;
                        for x in rx.0..rx.1 {
                            sum += volume[row + x as usize];
                        }
                    }
                }
                let count = ((rx.1 - rx.0) * (ry.1 - ry.0) * (rz.1 - rz.0)) as f32;
                out.push(sum / count);
            }
        }
    }
    out
}

/// The CPU twin of `material_neighbours.comp`: per element (x fastest) its material in bits
/// 0-3 and neighbour k's (-x, +x, -y, +y, -z, +z) in bits 4 + 4k .. 7 + 4k, its own where the
/// neighbour would lie outside the grid. Materials must be below 16.
pub fn neighbour_codes(material: &[u32], dims: UVec3) -> Vec<u32> {
    let at = |x: u32, y: u32, z: u32| material[(x + dims.x * (y + dims.y * z)) as usize];
    let mut codes = Vec::with_capacity(material.len());
    for z in 0..dims.z {
        for y in 0..dims.y {
            for x in 0..dims.x {
                let own = at(x, y, z);
                let neighbours = [
                    (x > 0).then(|| at(x - 1, y, z)),
                    (x + 1 < dims.x).then(|| at(x + 1, y, z)),
                    (y > 0).then(|| at(x, y - 1, z)),
                    (y + 1 < dims.y).then(|| at(x, y + 1, z)),
                    (z > 0).then(|| at(x, y, z - 1)),
                    (z + 1 < dims.z).then(|| at(x, y, z + 1)),
                ];
                let code = neighbours.iter().enumerate().fold(own, |c, (k, m)| c | m.unwrap_or(own) << (4 + 4 * k));
                codes.push(code);
            }
        }
    }
    codes
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_tile_when_divisible_and_take_nearest_when_finer() {
        assert_eq!(cell_range(0, 4, 16), (0, 4));
        assert_eq!(cell_range(3, 4, 16), (12, 16));
        assert_eq!(cell_range(5, 8, 4), (2, 3));
        assert_eq!(cell_range(2, 3, 10), (6, 10));
    }

    #[test]
    fn box_filter_averages_blocks() {
        let dims = UVec3::new(4, 2, 1);
        let v: Vec<f32> = (0..8).map(|i| i as f32).collect();
        let m = box_filter(&v, dims, UVec3::new(2, 1, 1));
        assert_eq!(m, vec![(0.0 + 1.0 + 4.0 + 5.0) / 4.0, (2.0 + 3.0 + 6.0 + 7.0) / 4.0]);
    }
}
