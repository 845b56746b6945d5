//! Built-in phantoms in Hounsfield-like units, generated deterministically at any size and
//! spacing. Shapes are defined in normalised coordinates of the volume's extent, so every size
//! shows the same anatomy.

use glam::{DVec3, UVec3};

use super::Volume;
use crate::error::{Error, Result};

pub const AIR: f32 = -1000.0;
pub const SKIN: f32 = 20.0;
pub const BRAIN: f32 = 35.0;
pub const SOFT_TISSUE: f32 = 40.0;
pub const BONE: f32 = 1000.0;

pub const NAMES: [&str; 3] = ["head", "sphere", "slab"];

/// `name` without the `phantom:` prefix.
pub fn generate(name: &str, dims: UVec3, spacing: DVec3) -> Result<Volume> {
    let f: fn(DVec3) -> f32 = match name {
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
    let mut data = Vec::with_capacity(n as usize);
    let inv = DVec3::ONE / dims.as_dvec3();
    for z in 0..dims.z {
        for y in 0..dims.y {
            for x in 0..dims.x {
                let p = (UVec3::new(x, y, z).as_dvec3() + 0.5) * inv;
                data.push(f(p));
            }
        }
    }
    Volume::new(dims, spacing, data, format!("phantom:{name}"))
}

/// A soft-tissue sphere (radius 0.35 of the extent) in air.
fn sphere(p: DVec3) -> f32 {
    if (p - 0.5).length() <= 0.35 {
        SOFT_TISSUE
    } else {
        AIR
    }
}

/// A soft-tissue slab filling the lower half (z < 0.5) with a bone plate at its bottom.
fn slab(p: DVec3) -> f32 {
    if p.z < 0.08 {
        BONE
    } else if p.z < 0.5 {
        SOFT_TISSUE
    } else {
        AIR
    }
}

/// A head: skin, a skull shell, brain, and a nose in front (-y). x is left-right, y
/// front-back, z bottom-top.
fn head(p: DVec3) -> f32 {
    let c = DVec3::new(0.5, 0.52, 0.5);
    let radii = DVec3::new(0.36, 0.42, 0.40);
    let r = ((p - c) / radii).length();
    let nose_c = DVec3::new(0.5, c.y - radii.y + 0.02, 0.46);
    let nose = ((p - nose_c) / DVec3::new(0.055, 0.09, 0.10)).length();
    if r <= 0.80 {
        BRAIN
    } else if r <= 0.90 {
        BONE
    } else if r <= 1.0 || nose <= 1.0 {
        SKIN
    } else {
        AIR
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn head_has_every_tissue_and_is_deterministic() {
        let a = generate("head", UVec3::splat(32), DVec3::ONE).unwrap();
        let b = generate("head", UVec3::splat(32), DVec3::ONE).unwrap();
        assert_eq!(a, b);
        for t in [AIR, SKIN, BRAIN, BONE] {
            assert!(a.data.contains(&t), "missing {t}");
        }
        // The nose sticks out in front of the head ellipsoid, at low y.
        let nose = a.data[(15 * 32 + 2) * 32 + 16];
        assert_eq!(nose, SKIN);
    }

    #[test]
    fn unknown_phantom_lists_the_known_ones() {
        let e = generate("torso", UVec3::splat(8), DVec3::ONE).unwrap_err().to_string();
        assert!(e.contains("volume.source") && e.contains("phantom:head"), "{e}");
    }
}
