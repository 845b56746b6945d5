//! View-aligned proxy slices: planes perpendicular to the view direction, cut against the model
//! box, back to front, as triangle lists. The proxy geometry is never deformed.

use glam::Vec3;

/// The slice planes of the box `[0, extent]`: plane `k` lies at depth `near + (k + 0.5) spacing`
/// along `forward` from `eye`, for `k < count`. `None` when the box is behind the eye.
pub fn slice_planes(extent: Vec3, eye: Vec3, forward: Vec3, spacing: f32) -> Option<(f32, u32)> {
    let d: Vec<f32> = (0..8).map(|i| (corner(i, Vec3::ZERO, extent) - eye).dot(forward)).collect();
    let near = d.iter().cloned().fold(f32::INFINITY, f32::min).max(0.0);
    let far = d.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
    if !(far > near) || !(spacing > 0.0) {
        return None;
    }
    Some((near, ((far - near) / spacing).ceil() as u32))
}

fn corner(i: usize, a: Vec3, b: Vec3) -> Vec3 {
    Vec3::new(
        if i & 1 == 0 { a.x } else { b.x },
        if (i >> 1) & 1 == 0 { a.y } else { b.y },
        if (i >> 2) & 1 == 0 { a.z } else { b.z },
    )
}

/// Triangles (three vertices each) of every slice through the box `[0, extent]`, planes
/// `spacing` apart along `forward`, farthest first. Also returns the number of slices.
pub fn slice_triangles(extent: Vec3, eye: Vec3, forward: Vec3, spacing: f32) -> (Vec<[f32; 3]>, u32) {
    slice_triangles_clipped(extent, eye, forward, spacing, |_| Some((Vec3::ZERO, extent)))
}

/// The same slices (at the planes of [`slice_planes`]), each cut against the box `clip(k)`
/// (inside the model box) instead: a plane without a box, or that misses its box, is left out.
pub fn slice_triangles_clipped(
    extent: Vec3,
    eye: Vec3,
    forward: Vec3,
    spacing: f32,
    clip: impl Fn(u32) -> Option<(Vec3, Vec3)>,
) -> (Vec<[f32; 3]>, u32) {
    let mut out = Vec::new();
    let mut count = 0;
    let Some((near, n)) = slice_planes(extent, eye, forward, spacing) else { return (out, 0) };
    const EDGES: [(usize, usize); 12] =
        [(0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7), (0, 4), (1, 5), (2, 6), (3, 7)];
    for k in (0..n).rev() {
        let Some((lo, hi)) = clip(k) else { continue };
        if !hi.cmpgt(lo).all() {
            continue;
        }
        let corners: [Vec3; 8] = std::array::from_fn(|i| corner(i, lo, hi));
        let depths: [f32; 8] = std::array::from_fn(|i| (corners[i] - eye).dot(forward));
        let depth = near + (k as f32 + 0.5) * spacing;
        let mut pts: Vec<Vec3> = Vec::with_capacity(6);
        for &(a, b) in &EDGES {
            let (da, db) = (depths[a] - depth, depths[b] - depth);
            if (da <= 0.0 && db > 0.0) || (da > 0.0 && db <= 0.0) {
                let t = da / (da - db);
                pts.push(corners[a] + (corners[b] - corners[a]) * t);
            }
        }
        if pts.len() < 3 {
            continue;
        }
        let centroid = pts.iter().fold(Vec3::ZERO, |s, p| s + *p) / pts.len() as f32;
        let u = (pts[0] - centroid).normalize_or_zero();
        let w = forward.cross(u);
        pts.sort_by(|p, q| {
            let (dp, dq) = (*p - centroid, *q - centroid);
            dp.dot(w).atan2(dp.dot(u)).total_cmp(&dq.dot(w).atan2(dq.dot(u)))
        });
        for i in 1..pts.len() - 1 {
            for p in [pts[0], pts[i], pts[i + 1]] {
                out.push(p.to_array());
            }
        }
        count += 1;
    }
    (out, count)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slices_cover_the_box_back_to_front() {
        let eye = Vec3::new(0.5, -2.0, 0.5);
        let fwd = (Vec3::splat(0.5) - eye).normalize();
        let (tris, n) = slice_triangles(Vec3::ONE, eye, fwd, 0.1);
        assert_eq!(n, 10, "a face-on unit cube is 1 deep");
        assert_eq!(tris.len() % 3, 0);
        let first = Vec3::from_array(tris[0]);
        let last = Vec3::from_array(*tris.last().unwrap());
        assert!((first - eye).dot(fwd) > (last - eye).dot(fwd), "farthest first");
        // Every vertex lies on the box.
        assert!(tris.iter().all(|p| p.iter().all(|&c| (-1e-5..=1.0 + 1e-5).contains(&c))));
    }

    #[test]
    fn clipped_slices_keep_the_planes_and_stay_in_the_clip_box() {
        let eye = Vec3::new(0.5, -2.0, 0.5);
        let fwd = (Vec3::splat(0.5) - eye).normalize();
        let (full, _) = slice_triangles(Vec3::ONE, eye, fwd, 0.1);
        let (lo, hi) = (Vec3::new(0.2, 0.33, 0.1), Vec3::new(0.7, 0.61, 0.9));
        let (tris, n) = slice_triangles_clipped(Vec3::ONE, eye, fwd, 0.1, |_| Some((lo, hi)));
        // The planes at depths 0.05 + 0.1 k from the box's near face (y = 0) that cross
        // y in [0.33, 0.61]: k = 3, 4, 5 (y = 0.35, 0.45, 0.55).
        assert_eq!(n, 3);
        let depth = |p: &[f32; 3]| (Vec3::from_array(*p) - eye).dot(fwd);
        let planes_full: Vec<i64> = full.iter().map(|p| (depth(p) * 1e4).round() as i64).collect();
        for p in &tris {
            assert!(
                planes_full.contains(&((depth(p) * 1e4).round() as i64)),
                "a clipped slice is on a full one's plane"
            );
            let v = Vec3::from_array(*p);
            assert!(v.cmpge(lo - 1e-5).all() && v.cmple(hi + 1e-5).all(), "{v} in the clip box");
        }
    }
}
