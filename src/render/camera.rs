//! An orbit camera around the model box's centre.
//!
//! Azimuth turns about the volume's z axis (superior), measured from the +y side (anterior in
//! RAS: the face of the head phantom and of the Cranium CT), elevation lifts above the
//! xy-plane; distance is in units of the box's diagonal, from the centre.

use glam::{Mat4, Vec2, Vec3, Vec4};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Camera {
    #[serde(default)]
    pub azimuth: f32,
    #[serde(default = "default_elevation")]
    pub elevation: f32,
    #[serde(default = "default_distance")]
    pub distance: f32,
    #[serde(default = "default_fov")]
    pub fov: f32,
}

fn default_elevation() -> f32 {
    10.0
}
fn default_distance() -> f32 {
    1.15
}
fn default_fov() -> f32 {
    35.0
}

impl Default for Camera {
    fn default() -> Self {
        Self { azimuth: 0.0, elevation: default_elevation(), distance: default_distance(), fov: default_fov() }
    }
}

/// Everything the shaders need about the view of one frame, in model space.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct View {
    pub eye: Vec3,
    pub centre: Vec3,
    /// Unit vector from the eye towards the centre.
    pub forward: Vec3,
    pub view_proj: Mat4,
    pub inv_view_proj: Mat4,
    pub width: u32,
    pub height: u32,
}

impl Camera {
    pub fn validate(&self, key: &str) -> Result<()> {
        let ok =
            self.azimuth.is_finite() && self.elevation.is_finite() && self.distance.is_finite() && self.fov.is_finite();
        if !ok {
            return Err(Error::input(key, "camera values must be finite"));
        }
        if !(-89.0..=89.0).contains(&self.elevation) {
            return Err(Error::input(
                &format!("{key}.elevation"),
                format!("must lie in [-89, 89] degrees, got {}", self.elevation),
            ));
        }
        if !(self.distance > 0.5 && self.distance <= 100.0) {
            return Err(Error::input(
                &format!("{key}.distance"),
                format!(
                    "must lie in (0.5, 100] box diagonals (the eye must be outside the box), got {}",
                    self.distance
                ),
            ));
        }
        if !(self.fov > 1.0 && self.fov < 170.0) {
            return Err(Error::input(&format!("{key}.fov"), format!("must lie in (1, 170) degrees, got {}", self.fov)));
        }
        Ok(())
    }

    pub fn view(&self, box_extent: Vec3, width: u32, height: u32) -> View {
        let centre = box_extent * 0.5;
        let (az, el) = (self.azimuth.to_radians(), self.elevation.to_radians());
        let dir = Vec3::new(-el.cos() * az.sin(), el.cos() * az.cos(), el.sin());
        let eye = centre + dir * self.distance * box_extent.length();
        let view = Mat4::look_at_rh(eye, centre, Vec3::Z);
        let near = (self.distance - 0.5).max(0.01) * box_extent.length() * 0.5;
        let far = (self.distance + 0.5) * box_extent.length() * 2.0;
        let mut proj = Mat4::perspective_rh(self.fov.to_radians(), width as f32 / height as f32, near, far);
        // Vulkan's clip space has y pointing down.
        proj.y_axis.y = -proj.y_axis.y;
        let view_proj = proj * view;
        View {
            eye,
            centre,
            forward: (centre - eye).normalize(),
            view_proj,
            inv_view_proj: view_proj.inverse(),
            width,
            height,
        }
    }
}

impl View {
    /// The ray through pixel `p` (pixel units, origin top left, `p + 0.5` is a pixel centre):
    /// origin at the eye, unit direction.
    pub fn ray(&self, p: Vec2) -> (Vec3, Vec3) {
        let ndc = Vec2::new(2.0 * p.x / self.width as f32 - 1.0, 2.0 * p.y / self.height as f32 - 1.0);
        let far = self.inv_view_proj * Vec4::new(ndc.x, ndc.y, 1.0, 1.0);
        let far = far.truncate() / far.w;
        (self.eye, (far - self.eye).normalize())
    }

    /// Projects a model-space point to pixel coordinates.
    pub fn project(&self, x: Vec3) -> Vec2 {
        let c = self.view_proj * x.extend(1.0);
        let ndc = c.truncate() / c.w;
        Vec2::new((ndc.x + 1.0) * 0.5 * self.width as f32, (ndc.y + 1.0) * 0.5 * self.height as f32)
    }

    /// The point on the ray through pixel `p` at the same view depth (distance along `forward`)
    /// as `at`: how a mouse position maps to model space at the depth of a picked point.
    pub fn at_depth(&self, p: Vec2, at: Vec3) -> Vec3 {
        let (o, d) = self.ray(p);
        let depth = (at - o).dot(self.forward);
        o + d * (depth / d.dot(self.forward))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_camera_looks_at_the_face_from_the_front() {
        let v = Camera::default().view(Vec3::ONE, 512, 512);
        assert!(v.eye.y > 1.0, "eye on the +y side: {}", v.eye);
        let c = v.project(Vec3::splat(0.5));
        assert!((c - Vec2::splat(256.0)).length() < 1e-3, "centre projects to the image centre: {c}");
        // Up is +z: a point above the centre appears above it (smaller pixel y).
        assert!(v.project(Vec3::new(0.5, 0.5, 0.8)).y < 256.0);
        let (o, d) = v.ray(Vec2::splat(256.0));
        assert!((o + d * (Vec3::splat(0.5) - o).length() - Vec3::splat(0.5)).length() < 1e-4);
    }

    #[test]
    fn at_depth_keeps_the_view_depth() {
        let v = Camera::default().view(Vec3::ONE, 256, 256);
        let p = Vec3::new(0.45, 0.2, 0.55);
        let q = v.at_depth(v.project(p) + Vec2::new(20.0, 0.0), p);
        assert!(((q - v.eye).dot(v.forward) - (p - v.eye).dot(v.forward)).abs() < 1e-4);
        assert!((v.at_depth(v.project(p), p) - p).length() < 1e-4);
    }
}
