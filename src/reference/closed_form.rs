//! The exact equilibrium of one grab in homogeneous material.
//!
//! The axes decouple: `u_a(e) = sign(D_a) * max(0, |D_a| - dist_a(e))`, where `dist_a` is the
//! weighted L1 distance from `e` to the pinned block with weights `(1 - amin) h_a` per on-axis
//! step ahead of the push, `(amax - 1) h_a` per on-axis step behind it, and `shear h_b` per
//! lateral step along axis `b`.

use glam::{UVec3, Vec3};

use crate::grid::{Coefficients, GridGeometry, Region};

pub fn homogeneous_grab(geometry: &GridGeometry, c: &Coefficients, pinned: &Region, mv: Vec3) -> Vec<Vec3> {
    (0..geometry.len()).map(|idx| homogeneous_grab_at(geometry, c, pinned, mv, geometry.coord(idx))).collect()
}

/// The closed form at one element (for grids too large to hold a dense answer).
pub fn homogeneous_grab_at(geometry: &GridGeometry, c: &Coefficients, pinned: &Region, mv: Vec3, e: UVec3) -> Vec3 {
    let h = geometry.spacing();
    let mut u = Vec3::ZERO;
    for a in 0..3 {
        let push = mv[a];
        if push == 0.0 {
            continue;
        }
        let mut dist = 0.0f64;
        for b in 0..3 {
            let (steps, forward) = if e[b] >= pinned.max[b] {
                (e[b] - (pinned.max[b] - 1), true)
            } else if e[b] < pinned.min[b] {
                (pinned.min[b] - e[b], false)
            } else {
                (0, true)
            };
            let w = if b == a {
                let ahead = forward == (push > 0.0);
                if ahead {
                    (1.0 - c.amin as f64) * h[a] as f64
                } else {
                    (c.amax as f64 - 1.0) * h[a] as f64
                }
            } else {
                c.shear as f64 * h[b] as f64
            };
            dist += steps as f64 * w;
        }
        u[a] = (push.signum() as f64 * (push.abs() as f64 - dist).max(0.0)) as f32;
    }
    u
}
