//! A CPU reference renderer and picker: ray marching through the deformed volume with
//! pre-integrated classification, the algorithm `raycast.comp` and `pick.comp` run.
//!
//! The deformed volume at a point `y` of the box is the original volume at `x = y + u(y)`,
//! `u` the inverse grid (one trilinear lookup); the proxy space is never deformed.

use glam::{UVec3, Vec2, Vec3};

use super::preintegrate;
use super::sample::{linear_3d, linear_3d_vec};
use crate::grid::DisplacementField;
use crate::render::camera::View;
use crate::render::png::RgbaImage;

/// Everything the renderer reads.
pub struct Scene<'a> {
    pub volume: &'a [f32],
    pub volume_dims: UVec3,
    pub box_extent: Vec3,
    /// `None`: the undeformed volume.
    pub inverse: Option<&'a DisplacementField>,
    /// The optical TF's domain: intensity `lo` maps to 0, `hi` to 1.
    pub tf_domain: (f32, f32),
    /// The optical TF as a 1D table (for picking).
    pub tf_table: &'a [[f32; 4]],
    /// The pre-integration table and its size.
    pub preint: &'a [[f32; 4]],
    pub preint_n: usize,
    /// Sample spacing along a ray (model units); the table is for this slab thickness.
    pub slab: f32,
    pub illumination: bool,
}

/// Ray marching stops once this opacity is reached.
pub const OPAQUE: f32 = 0.99;
/// Phong terms of the gradient illumination (headlight).
pub const AMBIENT: f32 = 0.3;
pub const DIFFUSE: f32 = 0.7;
pub const SPECULAR: f32 = 0.2;
pub const SHININESS: f32 = 20.0;

impl Scene<'_> {
    /// Where the deformed volume at `y` comes from.
    pub fn source_point(&self, y: Vec3) -> Vec3 {
        match self.inverse {
            Some(inv) => y + linear_3d_vec(inv, y / self.box_extent),
            None => y,
        }
    }

    /// Intensity of the deformed volume at `y`.
    pub fn intensity(&self, y: Vec3) -> f32 {
        linear_3d(self.volume, self.volume_dims, self.source_point(y) / self.box_extent)
    }

    /// Normalised scalar (the TF's domain to [0, 1]) at `y`.
    pub fn scalar(&self, y: Vec3) -> f32 {
        let (lo, hi) = self.tf_domain;
        ((self.intensity(y) - lo) / (hi - lo)).clamp(0.0, 1.0)
    }

    /// Central-difference steps of the gradient: one voxel per axis (a smaller step shows the
    /// trilinear cells, whose gradients jump at every cell face).
    pub fn gradient_step(&self) -> Vec3 {
        self.box_extent / self.volume_dims.as_vec3()
    }

    /// Shades a premultiplied colour at `y`, seen along `dir`.
    pub fn shade(&self, c: [f32; 4], y: Vec3, dir: Vec3) -> [f32; 4] {
        let e = self.gradient_step();
        let g = Vec3::new(
            self.scalar(y + Vec3::X * e.x) - self.scalar(y - Vec3::X * e.x),
            self.scalar(y + Vec3::Y * e.y) - self.scalar(y - Vec3::Y * e.y),
            self.scalar(y + Vec3::Z * e.z) - self.scalar(y - Vec3::Z * e.z),
        ) / e;
        let len = g.length();
        if !(len > 1e-6) {
            return c;
        }
        let ndl = (g / len).dot(-dir).abs();
        let k = AMBIENT + DIFFUSE * ndl;
        let spec = SPECULAR * ndl.powf(SHININESS) * c[3];
        [c[0] * k + spec, c[1] * k + spec, c[2] * k + spec, c[3]]
    }
}

/// Entry and exit distances of a ray with the box `[0, extent]`, if it hits.
pub fn box_hit(o: Vec3, d: Vec3, extent: Vec3) -> Option<(f32, f32)> {
    let inv = Vec3::ONE / d;
    let t0 = (Vec3::ZERO - o) * inv;
    let t1 = (extent - o) * inv;
    let near = t0.min(t1).max_element().max(0.0);
    let far = t0.max(t1).min_element();
    (far > near).then_some((near, far))
}

/// One pixel: front-to-back compositing of pre-integrated segments of length `slab`, sampled at
/// `t0 + k slab` from the box entry `t0` (without skipping: `occupancy::march`).
pub fn march(scene: &Scene, o: Vec3, d: Vec3) -> [f32; 4] {
    super::occupancy::march(scene, None, o, d).0
}

pub fn render(scene: &Scene, view: &View) -> RgbaImage {
    let mut pixels = Vec::with_capacity((view.width * view.height) as usize);
    for py in 0..view.height {
        for px in 0..view.width {
            let (o, d) = view.ray(Vec2::new(px as f32 + 0.5, py as f32 + 0.5));
            pixels.push(march(scene, o, d));
        }
    }
    RgbaImage { width: view.width, height: view.height, pixels }
}

/// The first point along the ray through `pixel` whose TF opacity is above zero.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PickHit {
    /// Distance from the eye along the (unit) ray.
    pub t: f32,
    /// The hit in deformed (displayed) model space.
    pub deformed: Vec3,
    /// Where that tissue rests: `deformed + u(deformed)`.
    pub rest: Vec3,
}

/// Marches at `step` from the box entry; `None` is "no collision".
pub fn pick(scene: &Scene, view: &View, pixel: Vec2, step: f32) -> Option<PickHit> {
    let (o, d) = view.ray(pixel);
    let (t0, t1) = box_hit(o, d, scene.box_extent)?;
    let mut t = t0;
    while t <= t1 {
        let y = o + d * t;
        if preintegrate::tf_lookup(scene.tf_table, scene.scalar(y))[3] > 0.0 {
            return Some(PickHit { t, deformed: y, rest: scene.source_point(y) });
        }
        t += step;
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_hit_enters_and_leaves() {
        let (a, b) = box_hit(Vec3::new(0.5, -1.0, 0.5), Vec3::Y, Vec3::ONE).unwrap();
        assert!((a - 1.0).abs() < 1e-6 && (b - 2.0).abs() < 1e-6);
        assert!(box_hit(Vec3::new(2.0, -1.0, 0.5), Vec3::Y, Vec3::ONE).is_none());
    }
}
