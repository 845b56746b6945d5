//! Built-in phantoms in Hounsfield-like units (and one MRI-like head, `mri-head`), generated
//! deterministically at any size and spacing. Shapes are defined in normalised coordinates of
//! the volume's extent, so every size shows the same anatomy.

use glam::{DVec3, UVec3};

use super::Volume;
use crate::error::{Error, Result};

pub const AIR: f32 = -1000.0;
/// Skin and the fat beneath it (CT shows subcutaneous fat at about -100 HU).
pub const SKIN: f32 = -60.0;
pub const BRAIN: f32 = 35.0;
pub const SOFT_TISSUE: f32 = 40.0;
pub const BONE: f32 = 1000.0;

pub const NAMES: [&str; 4] = ["head", "mri-head", "sphere", "slab"];

/// The intensities of a head's tissues.
struct Tissues {
    air: f32,
    skin: f32,
    brain: f32,
    soft: f32,
    bone: f32,
}

const CT: Tissues = Tissues { air: AIR, skin: SKIN, brain: BRAIN, soft: SOFT_TISSUE, bone: BONE };
/// T1-weighted MRI on a 0..255 scale, as a u8 NIfTI has it: fat under the skin bright, brain
/// mid-grey, cortical bone and the eyes' fluid dark, background near 0 (plus noise, below).
const MRI_T1: Tissues = Tissues { air: 0.0, skin: 210.0, brain: 115.0, soft: 35.0, bone: 25.0 };

/// `name` without the `phantom:` prefix.
pub fn generate(name: &str, dims: UVec3, spacing: DVec3) -> Result<Volume> {
    let f: fn(DVec3, f64) -> f32 = match name {
        "head" => head,
        "mri-head" => mri_head,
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
    head_of(&CT, p, w)
}

/// The same head as an MRI scanner's T1 image: no negative values, a noisy background (Rician
/// noise of a magnitude image, modelled as a deterministic hash of the position, 0 to 12).
fn mri_head(p: DVec3, w: f64) -> f32 {
    let q = (p * 1e4).as_ivec3();
    let mut hsh = (q.x as u32).wrapping_mul(0x9e37_79b1)
        ^ (q.y as u32).wrapping_mul(0x85eb_ca77)
        ^ (q.z as u32).wrapping_mul(0xc2b2_ae3d);
    hsh ^= hsh >> 15;
    hsh = hsh.wrapping_mul(0x2c1b_3c6d);
    hsh ^= hsh >> 12;
    let noise = (hsh % 13) as f32;
    (head_of(&MRI_T1, p, w) + noise).clamp(0.0, 255.0)
}

fn head_of(t: &Tissues, p: DVec3, w: f64) -> f32 {
    let c = DVec3::new(0.5, 0.48, 0.5);
    let radii = DVec3::new(0.36, 0.42, 0.40);
    let nose_c = DVec3::new(0.5, c.y + radii.y - 0.02, 0.46);
    let nose_r = DVec3::new(0.055, 0.09, 0.10);
    let brain = ellipsoid_distance(p, c, radii, 0.80);
    let skull = ellipsoid_distance(p, c, radii, 0.90);
    let outer = ellipsoid_distance(p, c, radii, 1.0).min(ellipsoid_distance(p, nose_c, nose_r, 1.0));
    let head = t.brain + (t.bone - t.brain) * step(brain, w) + (t.skin - t.bone) * step(skull, w);
    // Eyes: soft tissue replacing skull and brain in two spheres behind the front of the skull.
    let eye = |x: f64| (p - DVec3::new(x, c.y + 0.31, 0.58)).length() - 0.075;
    let inside_eye = 1.0 - step(eye(0.5 - 0.13).min(eye(0.5 + 0.13)), w);
    let head = head + (t.soft - head) * inside_eye;
    head + (t.air - head) * step(outer, w)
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
