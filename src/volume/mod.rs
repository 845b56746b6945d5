//! Volumes: intensities on a regular grid with a physical spacing, from files or phantoms.

pub mod frame;
pub mod metaimage;
pub mod nifti;
pub mod nrrd;
pub mod phantom;
pub mod preset;
pub mod raw;
mod samples;
pub mod transfer;

use std::path::Path;

use glam::{DVec3, UVec3};

use crate::error::{Error, Result};
use crate::grid::ModelBox;
pub use frame::Frame;

/// A scalar volume, x fastest, in its own units (Hounsfield units for CT and the phantoms).
#[derive(Clone, Debug, PartialEq)]
pub struct Volume {
    pub dims: UVec3,
    /// Voxel size in millimetres.
    pub spacing: DVec3,
    pub data: Vec<f32>,
    /// Where it came from, for reports.
    pub source: String,
    /// Where it sits in the world (LPS mm): from the file's orientation (NIfTI qform/sform,
    /// MetaImage `Offset`/`TransformMatrix`, NRRD `space origin`/`space directions`), else
    /// ITK's default (origin 0, axes along L, P, S). Exports carry it.
    pub frame: Frame,
}

impl Volume {
    pub fn new(dims: UVec3, spacing: DVec3, data: Vec<f32>, source: impl Into<String>) -> Result<Self> {
        check_dims(dims, "volume.size")?;
        check_spacing(spacing, "volume.spacing")?;
        let expected = voxel_count(dims, "volume.size")?;
        if data.len() as u64 != expected {
            return Err(Error::input(
                "volume",
                format!("{} values do not fill dims {dims} ({expected} voxels)", data.len()),
            ));
        }
        Ok(Self { dims, spacing, data, source: source.into(), frame: Frame::default() })
    }

    pub fn with_frame(mut self, frame: Frame) -> Self {
        self.frame = frame;
        self
    }

    /// Physical size in millimetres.
    pub fn extent_mm(&self) -> DVec3 {
        self.dims.as_dvec3() * self.spacing
    }

    pub fn model_box(&self) -> Result<ModelBox> {
        ModelBox::from_physical(self.extent_mm())
    }

    pub fn range(&self) -> (f32, f32) {
        self.data.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &v| (lo.min(v), hi.max(v)))
    }
}

pub fn check_dims(dims: UVec3, key: &str) -> Result<()> {
    if dims.min_element() == 0 {
        return Err(Error::input(key, format!("every dimension must be at least 1, got {dims}")));
    }
    Ok(())
}

pub fn check_spacing(spacing: DVec3, key: &str) -> Result<()> {
    if !spacing.is_finite() || spacing.min_element() <= 0.0 {
        return Err(Error::input(key, format!("spacing must be finite and positive, got {spacing}")));
    }
    Ok(())
}

/// Voxel count, refusing products that overflow or exceed what one 3D image can address.
pub fn voxel_count(dims: UVec3, key: &str) -> Result<u64> {
    (dims.x as u64)
        .checked_mul(dims.y as u64)
        .and_then(|v| v.checked_mul(dims.z as u64))
        .filter(|&v| v <= (1u64 << 34))
        .ok_or_else(|| Error::input(key, format!("dims {dims} have too many voxels")))
}

/// Loads a volume file by its extension: `.nii`/`.nii.gz` (NIfTI-1), `.mha`/`.mhd` (MetaImage),
/// `.nrrd`/`.nhdr` (NRRD).
/// Whether `load_file` reads this file by its extension (no raw keys needed).
pub fn is_known_format(path: &Path) -> bool {
    let name = path.file_name().map(|n| n.to_string_lossy().to_ascii_lowercase()).unwrap_or_default();
    [".nii", ".nii.gz", ".mha", ".mhd", ".nrrd", ".nhdr"].iter().any(|e| name.ends_with(e))
}

pub fn load_file(path: &Path) -> Result<Volume> {
    let name = path.file_name().map(|n| n.to_string_lossy().to_ascii_lowercase()).unwrap_or_default();
    let ends = |ext: &str| name.ends_with(ext);
    if ends(".nii") || ends(".nii.gz") {
        nifti::load(path)
    } else if ends(".mha") || ends(".mhd") {
        metaimage::load(path)
    } else if ends(".nrrd") || ends(".nhdr") {
        nrrd::load(path)
    } else {
        Err(Error::input(
            "volume.source",
            format!(
                "{}: unknown extension (expected .nii, .nii.gz, .mha, .mhd, .nrrd or .nhdr); raw files need dims, \
                 type and spacing in the scene",
                path.display()
            ),
        ))
    }
}
