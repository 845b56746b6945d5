//! Where a volume sits in the patient's world: the frame that ITK and 3D Slicer place an image
//! by. World coordinates are LPS millimetres (ITK's convention: +x towards the patient's left,
//! +y posterior, +z superior). Voxel `(i, j, k)`'s centre lies at
//! `origin + direction · (i·sx, j·sy, k·sz)`: the columns of `direction` are the unit directions
//! of the index axes in the world.
//!
//! NIfTI stores RAS (`+x` right-to-left reversed: `x_ras = −x_lps`, `y_ras = −y_lps`); the
//! conversions here flip the first two rows, as ITK's NIfTI reader does.

use glam::{DMat3, DVec3};

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Frame {
    /// The centre of voxel (0, 0, 0), LPS mm.
    pub origin: DVec3,
    /// Unit index-axis directions (columns), LPS; orthonormal.
    pub direction: DMat3,
}

impl Default for Frame {
    /// ITK's default for an image with no orientation: the index axes along L, P, S.
    fn default() -> Self {
        Self { origin: DVec3::ZERO, direction: DMat3::IDENTITY }
    }
}

/// LPS ↔ RAS: negate x and y.
const FLIP: DVec3 = DVec3::new(-1.0, -1.0, 1.0);

impl Frame {
    /// From an origin and index-axis directions, which must be orthonormal within `1e-4`
    /// (directions of any length are normalised first). None: degenerate or sheared.
    pub fn new(origin: DVec3, axes: [DVec3; 3]) -> Option<Self> {
        let cols = axes.map(|a| a.normalize_or_zero());
        let d = DMat3::from_cols(cols[0], cols[1], cols[2]);
        let frame = Self { origin, direction: d };
        (origin.is_finite() && frame.is_orthonormal()).then_some(frame)
    }

    pub fn is_orthonormal(&self) -> bool {
        let d = self.direction;
        let e = d.transpose() * d - DMat3::IDENTITY;
        let worst = [e.x_axis, e.y_axis, e.z_axis].iter().map(|c| c.abs().max_element()).fold(0.0, f64::max);
        worst < 1e-4 && d.determinant().abs() > 0.5
    }

    /// The frame of a NIfTI affine given in RAS: `p_ras = m · index + t`, where the columns of
    /// `m` are the index axes scaled by the voxel size.
    pub fn from_ras(m: DMat3, t: DVec3) -> Option<Self> {
        let flip = |v: DVec3| v * FLIP;
        Self::new(flip(t), [flip(m.x_axis), flip(m.y_axis), flip(m.z_axis)])
    }

    /// Unit index-axis directions in RAS (columns).
    pub fn direction_ras(&self) -> DMat3 {
        DMat3::from_cols(self.direction.x_axis * FLIP, self.direction.y_axis * FLIP, self.direction.z_axis * FLIP)
    }

    pub fn origin_ras(&self) -> DVec3 {
        self.origin * FLIP
    }

    /// World (LPS mm) position of a point given in the index-aligned frame (mm along the index
    /// axes from voxel (0, 0, 0)'s centre).
    pub fn to_world(&self, local_mm: DVec3) -> DVec3 {
        self.origin + self.direction * local_mm
    }

    /// A vector given along the index axes (mm), in LPS.
    pub fn vector_to_world(&self, local_mm: DVec3) -> DVec3 {
        self.direction * local_mm
    }

    /// The same directions with the origin moved to `local_mm` (a grid of its own, such as the
    /// deformation grid, that sits inside the volume).
    pub fn shifted(&self, local_mm: DVec3) -> Self {
        Self { origin: self.to_world(local_mm), direction: self.direction }
    }

    /// NIfTI's qform quaternion `(b, c, d)` and `qfac` of the RAS directions: `qfac = −1` when
    /// the frame is left-handed (the third column is negated before the rotation is taken).
    pub fn nifti_quaternion(&self) -> ([f64; 3], f64) {
        let mut r = self.direction_ras();
        let qfac = if r.determinant() < 0.0 {
            r.z_axis = -r.z_axis;
            -1.0
        } else {
            1.0
        };
        // Shepperd's method on the rotation matrix (r[col][row] in glam).
        let m = |row: usize, col: usize| r.col(col)[row];
        let trace = m(0, 0) + m(1, 1) + m(2, 2);
        let (a, b, c, d);
        if trace > 0.0 {
            let s = (trace + 1.0).sqrt() * 2.0;
            a = 0.25 * s;
            b = (m(2, 1) - m(1, 2)) / s;
            c = (m(0, 2) - m(2, 0)) / s;
            d = (m(1, 0) - m(0, 1)) / s;
        } else if m(0, 0) > m(1, 1) && m(0, 0) > m(2, 2) {
            let s = (1.0 + m(0, 0) - m(1, 1) - m(2, 2)).sqrt() * 2.0;
            a = (m(2, 1) - m(1, 2)) / s;
            b = 0.25 * s;
            c = (m(0, 1) + m(1, 0)) / s;
            d = (m(0, 2) + m(2, 0)) / s;
        } else if m(1, 1) > m(2, 2) {
            let s = (1.0 + m(1, 1) - m(0, 0) - m(2, 2)).sqrt() * 2.0;
            a = (m(0, 2) - m(2, 0)) / s;
            b = (m(0, 1) + m(1, 0)) / s;
            c = 0.25 * s;
            d = (m(1, 2) + m(2, 1)) / s;
        } else {
            let s = (1.0 + m(2, 2) - m(0, 0) - m(1, 1)).sqrt() * 2.0;
            a = (m(1, 0) - m(0, 1)) / s;
            b = (m(0, 2) + m(2, 0)) / s;
            c = (m(1, 2) + m(2, 1)) / s;
            d = 0.25 * s;
        }
        // NIfTI stores b, c, d with a ≥ 0 implied.
        let sign = if a < 0.0 { -1.0 } else { 1.0 };
        ([b * sign, c * sign, d * sign], qfac)
    }

    /// The RAS directions of a NIfTI qform (`a = sqrt(1 − b² − c² − d²)`), the third column
    /// times `qfac`.
    pub fn rotation_from_quaternion(b: f64, c: f64, d: f64, qfac: f64) -> DMat3 {
        let a = (1.0 - (b * b + c * c + d * d)).max(0.0).sqrt();
        let r0 = DVec3::new(a * a + b * b - c * c - d * d, 2.0 * (b * c - a * d), 2.0 * (b * d + a * c));
        let r1 = DVec3::new(2.0 * (b * c + a * d), a * a + c * c - b * b - d * d, 2.0 * (c * d - a * b));
        let r2 = DVec3::new(2.0 * (b * d - a * c), 2.0 * (c * d + a * b), a * a + d * d - c * c - b * b);
        // r0, r1, r2 are rows; glam builds from columns.
        let m = DMat3::from_cols(r0, r1, r2).transpose();
        DMat3::from_cols(m.x_axis, m.y_axis, m.z_axis * if qfac < 0.0 { -1.0 } else { 1.0 })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn oblique() -> Frame {
        // 30° about z, then 20° about x, left-handed (z flipped) to exercise qfac.
        let rz = DMat3::from_rotation_z(30f64.to_radians());
        let rx = DMat3::from_rotation_x(20f64.to_radians());
        let r = rx * rz;
        Frame::new(DVec3::new(-12.0, 7.5, 3.0), [r.x_axis, r.y_axis, -r.z_axis]).unwrap()
    }

    #[test]
    fn quaternion_round_trips_both_handednesses() {
        for f in [Frame::default(), oblique()] {
            let ([b, c, d], qfac) = f.nifti_quaternion();
            let back = Frame::rotation_from_quaternion(b, c, d, qfac);
            let diff = back - f.direction_ras();
            let worst =
                [diff.x_axis, diff.y_axis, diff.z_axis].iter().map(|v| v.abs().max_element()).fold(0.0, f64::max);
            assert!(worst < 1e-12, "{worst}");
        }
    }

    #[test]
    fn a_hand_worked_quaternion() {
        // b = 0, c = 0, d = sin(45°): 90° about z; RAS x axis → +y (anterior).
        let r = Frame::rotation_from_quaternion(0.0, 0.0, std::f64::consts::FRAC_1_SQRT_2, 1.0);
        assert!((r.x_axis - DVec3::Y).length() < 1e-12 && (r.y_axis + DVec3::X).length() < 1e-12);
    }

    #[test]
    fn ras_and_lps_differ_in_x_and_y() {
        let f = Frame::from_ras(DMat3::from_diagonal(DVec3::new(2.0, 3.0, 4.0)), DVec3::new(1.0, 2.0, 3.0)).unwrap();
        assert_eq!(f.origin, DVec3::new(-1.0, -2.0, 3.0));
        assert_eq!(f.direction, DMat3::from_diagonal(DVec3::new(-1.0, -1.0, 1.0)));
        assert_eq!(f.to_world(DVec3::new(2.0, 0.0, 0.0)), DVec3::new(-3.0, -2.0, 3.0));
    }

    #[test]
    fn sheared_axes_are_refused() {
        assert!(Frame::new(DVec3::ZERO, [DVec3::X, DVec3::new(1.0, 1.0, 0.0), DVec3::Z]).is_none());
        assert!(Frame::new(DVec3::ZERO, [DVec3::X, DVec3::ZERO, DVec3::Z]).is_none());
    }
}
