//! Built-in phantoms in Hounsfield-like units, generated deterministically at any size and
//! spacing. Shapes are defined in normalised coordinates of the volume's extent, so every size
//! shows the same anatomy.

use glam::{DVec3, UVec3};

use super::Volume;
use crate::error::{Error, Result};

pub const AIR: f32 = -1000.0;
/// Skin and the fat beneath it (CT shows subcutaneous fat at about -100 HU).
pub const SKIN: f32 = -60.0;
pub const BRAIN: f32 = 35.0;
pub const SOFT_TISSUE: f32 = 40.0;
pub const BONE: f32 = 1000.0;

pub const NAMES: [&str; 3] = ["head", "sphere", "slab"];

/// `name` without the `phantom:` prefix.
pub fn generate(name: &str, dims: UVec3, spacing: DVec3) -> Result<Volume> {
    let f: fn(DVec3, f64) -> f32 = match name {
        "head" => head,
        "sphere" => sphere,
        "slab" => slab,
        _ => {
            return Err(Error::input(
                "volume.source",
                format!(
                    "unknown phantom `phantom:{name}`; available: {}",
                    NAMES.map(|n| format!("phantom:{n}")).join(", ")
                ),
            ))
        }
    };
    super::check_dims(dims, "volume.size")?;
    super::check_spacing(spacing, "volume.spacing")?;
    let n = super::voxel_count(dims, "volume.size")?;
    if n > (1 << 30) {
        return Err(Error::input("volume.size", format!("{dims} is more than 2^30 voxels for a phantom")));
    }
    // Boundaries are smoothed over about one voxel (the half-width `w`, in normalised units), so
    // that interpolated surfaces are smooth rather than terraced; values are whole units.
    let w = 0.75 / dims.max_element() as f64;
    let mut data = Vec::with_capacity(n as usize);
    let inv = DVec3::ONE / dims.as_dvec3();
    for z in 0..dims.z {
        for y in 0..dims.y {
            for x in 0..dims.x {
                let p = (UVec3::new(x, y, z).as_dvec3() + 0.5) * inv;
                data.push(f(p, w).round());
            }
        }
    }
    Volume::new(dims, spacing, data, format!("phantom:{name}"))
}

/// 0 well inside (d < -w), 1 well outside (d > w), smooth in between.
fn step(d: f64, w: f64) -> f32 {
    let t = ((d + w) / (2.0 * w)).clamp(0.0, 1.0);
    (t * t * (3.0 - 2.0 * t)) as f32
}

/// Approximate signed distance to the surface `|(p - c) / radii| = level` (positive outside).
fn ellipsoid_distance(p: DVec3, c: DVec3, radii: DVec3, level: f64) -> f64 {
    let q = (p - c) / radii;
    let r = q.length();
    let grad = ((p - c) / (radii * radii)).length() / r.max(1e-12);
    (r - level) / grad.max(1e-12)
}

/// A soft-tissue sphere (radius 0.35 of the extent) in air.
fn sphere(p: DVec3, w: f64) -> f32 {
    let d = (p - 0.5).length() - 0.35;
    SOFT_TISSUE + (AIR - SOFT_TISSUE) * step(d, w)
}

/// A soft-tissue slab filling the lower half (z < 0.5) with a bone plate at its bottom.
fn slab(p: DVec3, w: f64) -> f32 {
    BONE + (SOFT_TISSUE - BONE) * step(p.z - 0.08, w) + (AIR - SOFT_TISSUE) * step(p.z - 0.5, w)
}

/// A head: skin, a skull shell, brain, a nose in front (+y, anterior as in RAS, the frame of
/// NIfTI data and of the Cranium CT) and two eyes in sockets through the skull. x is
/// left-right, y back-front, z bottom-top.
fn head(p: DVec3, w: f64) -> f32 {
    let c = DVec3::new(0.5, 0.48, 0.5);
    let radii = DVec3::new(0.36, 0.42, 0.40);
    let nose_c = DVec3::new(0.5, c.y + radii.y - 0.02, 0.46);
    let nose_r = DVec3::new(0.055, 0.09, 0.10);
    let brain = ellipsoid_distance(p, c, radii, 0.80);
    let skull = ellipsoid_distance(p, c, radii, 0.90);
    let outer = ellipsoid_distance(p, c, radii, 1.0).min(ellipsoid_distance(p, nose_c, nose_r, 1.0));
    let head = BRAIN + (BONE - BRAIN) * step(brain, w) + (SKIN - BONE) * step(skull, w);
    // Eyes: soft tissue replacing skull and brain in two spheres behind the front of the skull.
    let eye = |x: f64| (p - DVec3::new(x, c.y + 0.31, 0.58)).length() - 0.075;
    let inside_eye = 1.0 - step(eye(0.5 - 0.13).min(eye(0.5 + 0.13)), w);
    let head = head + (SOFT_TISSUE - head) * inside_eye;
    head + (AIR - head) * step(outer, w)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn head_has_every_tissue_and_is_deterministic() {
        let a = generate("head", UVec3::splat(64), DVec3::ONE).unwrap();
        let b = generate("head", UVec3::splat(64), DVec3::ONE).unwrap();
        assert_eq!(a, b);
        for t in [AIR, SKIN, BRAIN, BONE] {
            assert!(a.data.contains(&t), "missing {t}");
        }
        // The nose sticks out in front of the head ellipsoid, at high y.
        let nose = a.data[(30 * 64 + 58) * 64 + 32];
        assert_eq!(nose, SKIN);
    }

    #[test]
    fn unknown_phantom_lists_the_known_ones() {
        let e = generate("torso", UVec3::splat(8), DVec3::ONE).unwrap_err().to_string();
        assert!(e.contains("volume.source") && e.contains("phantom:head"), "{e}");
    }
}
