//! View-aligned proxy slices: planes perpendicular to the view direction, cut against the model
//! box, back to front, as triangle lists. The proxy geometry is never deformed.

use glam::Vec3;

/// Triangles (three vertices each) of every slice through the box `[0, extent]`, planes
/// `spacing` apart along `forward`, farthest first. Also returns the number of slices.
pub fn slice_triangles(extent: Vec3, eye: Vec3, forward: Vec3, spacing: f32) -> (Vec<[f32; 3]>, u32) {
    let corners: Vec<Vec3> =
        (0..8).map(|i| Vec3::new((i & 1) as f32, ((i >> 1) & 1) as f32, ((i >> 2) & 1) as f32) * extent).collect();
    let depths: Vec<f32> = corners.iter().map(|c| (*c - eye).dot(forward)).collect();
    let near = depths.iter().cloned().fold(f32::INFINITY, f32::min).max(0.0);
    let far = depths.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
    let mut out = Vec::new();
    let mut count = 0;
    if !(far > near) || !(spacing > 0.0) {
        return (out, 0);
    }
    let n = ((far - near) / spacing).ceil() as u32;
    const EDGES: [(usize, usize); 12] =
        [(0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7), (0, 4), (1, 5), (2, 6), (3, 7)];
    for k in (0..n).rev() {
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
}
