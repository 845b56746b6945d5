//! Volumes: intensities on a regular grid with a physical spacing, from files or phantoms.

pub mod phantom;
pub mod raw;

use glam::{DVec3, UVec3};

use crate::error::{Error, Result};
use crate::grid::ModelBox;

/// A scalar volume, x fastest, in its own units (Hounsfield units for CT and the phantoms).
#[derive(Clone, Debug, PartialEq)]
pub struct Volume {
    pub dims: UVec3,
    /// Voxel size in millimetres.
    pub spacing: DVec3,
    pub data: Vec<f32>,
    /// Where it came from, for reports.
    pub source: String,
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
        Ok(Self { dims, spacing, data, source: source.into() })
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
