//! Trilinear lookups in a grid whose texel centres are the cell centres, clamped at the edges,
//! with the position split into an integer base and a small fraction so that precision does
//! not depend on the grid's size. The CPU twin of `sample.glsl`.

use glam::{IVec3, Mat3, Vec3};

use crate::grid::DisplacementField;

/// Per axis: the two texels and the weight of the second, for position `base + frac`
/// (in texel-index units, texel `i` at `i`).
#[inline]
pub fn axis_taps(base: i32, frac: f32, n: u32) -> (u32, u32, f32, bool) {
    if n == 1 {
        return (0, 0, 0.0, false);
    }
    let fl = frac.floor();
    let i = base + fl as i32;
    let f = frac - fl;
    let last = n as i32 - 1;
    if i < 0 {
        (0, 1, 0.0, false)
    } else if i >= last {
        (last as u32 - 1, last as u32, 1.0, false)
    } else {
        (i as u32, i as u32 + 1, f, true)
    }
}

#[inline]
fn lerp(a: f32, b: f32, t: f32) -> f32 {
    a + (b - a) * t
}

/// The displacement at `base + frac` and its gradient `J[c][a] = d d_c / d x_a` in model units
/// (zero across clamped axes).
pub fn trilinear(field: &DisplacementField, base: IVec3, frac: Vec3) -> (Vec3, Mat3) {
    let g = field.geometry;
    let inv_h = Vec3::ONE / g.spacing();
    let (x0, x1, fx, ix) = axis_taps(base.x, frac.x, g.dims.x);
    let (y0, y1, fy, iy) = axis_taps(base.y, frac.y, g.dims.y);
    let (z0, z1, fz, iz) = axis_taps(base.z, frac.z, g.dims.z);
    let nx = g.dims.x as usize;
    let nxy = nx * g.dims.y as usize;
    let at = |x: u32, y: u32, z: u32| field.displacement(x as usize + nx * y as usize + nxy * z as usize);
    let (v000, v100, v010, v110) = (at(x0, y0, z0), at(x1, y0, z0), at(x0, y1, z0), at(x1, y1, z0));
    let (v001, v101, v011, v111) = (at(x0, y0, z1), at(x1, y0, z1), at(x0, y1, z1), at(x1, y1, z1));
    let mut d = Vec3::ZERO;
    let mut j = Mat3::ZERO;
    for c in 0..3 {
        let c00 = lerp(v000[c], v100[c], fx);
        let c10 = lerp(v010[c], v110[c], fx);
        let c01 = lerp(v001[c], v101[c], fx);
        let c11 = lerp(v011[c], v111[c], fx);
        let c0 = lerp(c00, c10, fy);
        let c1 = lerp(c01, c11, fy);
        d[c] = lerp(c0, c1, fz);
        // Derivatives along each axis (index units), then to model units.
        let dx = {
            let e0 = lerp(v100[c] - v000[c], v110[c] - v010[c], fy);
            let e1 = lerp(v101[c] - v001[c], v111[c] - v011[c], fy);
            lerp(e0, e1, fz)
        };
        let dy = {
            let e0 = lerp(v010[c] - v000[c], v110[c] - v100[c], fx);
            let e1 = lerp(v011[c] - v001[c], v111[c] - v101[c], fx);
            lerp(e0, e1, fz)
        };
        let dz = {
            let e0 = lerp(v001[c] - v000[c], v101[c] - v100[c], fx);
            let e1 = lerp(v011[c] - v010[c], v111[c] - v110[c], fx);
            lerp(e0, e1, fy)
        };
        let grad = Vec3::new(
            if ix { dx * inv_h.x } else { 0.0 },
            if iy { dy * inv_h.y } else { 0.0 },
            if iz { dz * inv_h.z } else { 0.0 },
        );
        // Row c of the Jacobian.
        j.x_axis[c] = grad.x;
        j.y_axis[c] = grad.y;
        j.z_axis[c] = grad.z;
    }
    (d, j)
}

/// A texture sampler's linear filtering at normalised coordinates `c` (texel centres at
/// `(i + 0.5) / n`, clamp to edge), on scalar data, x fastest: what `texture()` on a 3D image
/// computes, in full precision.
pub fn linear_3d(data: &[f32], dims: glam::UVec3, c: Vec3) -> f32 {
    let q = c * dims.as_vec3() - 0.5;
    let i0 = q.floor();
    let f = q - i0;
    let clampi = |v: f32, n: u32| (v as i64).clamp(0, n as i64 - 1) as usize;
    let (nx, ny, nz) = (dims.x, dims.y, dims.z);
    let xs = [clampi(i0.x, nx), clampi(i0.x + 1.0, nx)];
    let ys = [clampi(i0.y, ny), clampi(i0.y + 1.0, ny)];
    let zs = [clampi(i0.z, nz), clampi(i0.z + 1.0, nz)];
    let at = |x: usize, y: usize, z: usize| data[x + nx as usize * (y + ny as usize * z)];
    let l = |a: f32, b: f32, t: f32| a + (b - a) * t;
    let c00 = l(at(xs[0], ys[0], zs[0]), at(xs[1], ys[0], zs[0]), f.x);
    let c10 = l(at(xs[0], ys[1], zs[0]), at(xs[1], ys[1], zs[0]), f.x);
    let c01 = l(at(xs[0], ys[0], zs[1]), at(xs[1], ys[0], zs[1]), f.x);
    let c11 = l(at(xs[0], ys[1], zs[1]), at(xs[1], ys[1], zs[1]), f.x);
    l(l(c00, c10, f.y), l(c01, c11, f.y), f.z)
}

/// The same for the xyz of a displacement field (the inverse grid sampled by the renderer).
pub fn linear_3d_vec(field: &DisplacementField, c: Vec3) -> Vec3 {
    let g = field.geometry;
    let q = c * g.dims.as_vec3() - 0.5;
    let base = q.floor();
    let (d, _) = trilinear(field, base.as_ivec3(), q - base);
    d
}
