//! Raw volumes: a headerless file of `dims` voxels of one type, x fastest.

use std::path::Path;

use glam::{DVec3, UVec3};
use serde::{Deserialize, Serialize};

use super::Volume;
use crate::error::{Error, Result};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum VoxelType {
    U8,
    U16,
    I16,
    F32,
}

impl VoxelType {
    pub fn bytes(self) -> u64 {
        match self {
            VoxelType::U8 => 1,
            VoxelType::U16 | VoxelType::I16 => 2,
            VoxelType::F32 => 4,
        }
    }
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Endian {
    #[default]
    Little,
    Big,
}

pub fn load(path: &Path, dims: UVec3, ty: VoxelType, spacing: DVec3, endian: Endian) -> Result<Volume> {
    super::check_dims(dims, "volume.dims")?;
    super::check_spacing(spacing, "volume.spacing")?;
    let count = super::voxel_count(dims, "volume.dims")?;
    let expected = count
        .checked_mul(ty.bytes())
        .ok_or_else(|| Error::input("volume.dims", format!("{dims} overflows the byte count")))?;
    let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    if meta.len() != expected {
        return Err(Error::input(
            "volume",
            format!("{}: file has {} bytes but dims {dims} of {ty:?} need {expected}", path.display(), meta.len()),
        ));
    }
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    decode(&bytes, ty, endian, dims, spacing, path.display().to_string())
}

pub fn decode(
    bytes: &[u8],
    ty: VoxelType,
    endian: Endian,
    dims: UVec3,
    spacing: DVec3,
    source: String,
) -> Result<Volume> {
    let n = ty.bytes() as usize;
    let big = endian == Endian::Big;
    let data: Vec<f32> = bytes
        .chunks_exact(n)
        .map(|c| match (ty, big) {
            (VoxelType::U8, _) => c[0] as f32,
            (VoxelType::U16, false) => u16::from_le_bytes([c[0], c[1]]) as f32,
            (VoxelType::U16, true) => u16::from_be_bytes([c[0], c[1]]) as f32,
            (VoxelType::I16, false) => i16::from_le_bytes([c[0], c[1]]) as f32,
            (VoxelType::I16, true) => i16::from_be_bytes([c[0], c[1]]) as f32,
            (VoxelType::F32, false) => f32::from_le_bytes([c[0], c[1], c[2], c[3]]),
            (VoxelType::F32, true) => f32::from_be_bytes([c[0], c[1], c[2], c[3]]),
        })
        .collect();
    if let Some(i) = data.iter().position(|v| !v.is_finite()) {
        return Err(Error::input("volume", format!("{source}: voxel {i} is not a finite number")));
    }
    Volume::new(dims, spacing, data, source)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decodes_big_endian_i16() {
        let bytes = [0xff, 0x38, 0x00, 0x28]; // -200, 40
        let v = decode(&bytes, VoxelType::I16, Endian::Big, UVec3::new(2, 1, 1), DVec3::ONE, "t".into()).unwrap();
        assert_eq!(v.data, vec![-200.0, 40.0]);
    }

    #[test]
    fn size_mismatch_is_named() {
        let dir = std::env::temp_dir().join(format!("vkdeform-raw-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("short.raw");
        std::fs::write(&p, [0u8; 10]).unwrap();
        let e = load(&p, UVec3::new(2, 2, 2), VoxelType::U16, DVec3::ONE, Endian::Little).unwrap_err().to_string();
        assert!(e.contains("10 bytes") && e.contains("need 16"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
