//! `--export DIR`: `grid.json`, `forward.f32`, `coeff.f32` and `inverse.f32` (see docs/FORMATS.md).
//! Every file is written to a temporary name and renamed into place.

use std::io::Write;
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::engine::{Engine, FrameReport};
use crate::error::{Error, Result};

pub const FORWARD_FILE: &str = "forward.f32";
pub const COEFF_FILE: &str = "coeff.f32";
pub const INVERSE_FILE: &str = "inverse.f32";
pub const DEFORMED_FILE: &str = "deformed.nii.gz";
pub const DISPLACEMENT_FILE: &str = "displacement.nii.gz";
pub const GRID_FILE: &str = "grid.json";

#[derive(Serialize)]
pub struct GridJson<'a> {
    pub format: &'static str,
    pub version: u32,
    pub dims: [u32; 3],
    pub inverse_dims: [u32; 3],
    #[serde(rename = "box")]
    pub model_box: [f32; 3],
    pub spacing: [f32; 3],
    pub texel: &'static str,
    pub files: serde_json::Value,
    pub device: String,
    /// Passes over all frames.
    pub passes: u32,
    /// Every frame reached equilibrium.
    pub converged: bool,
    /// Elements moved per pass, all frames in order.
    pub moved_counts: Vec<u32>,
    /// Pinned elements after the last frame.
    pub pinned: Vec<[u32; 3]>,
    /// Both grids' storage and memory after the last frame.
    pub memory: crate::engine::MemoryReport,
    pub frames: &'a [FrameReport],
}

/// Writes `bytes` to `dir/name` atomically (temporary file, then rename).
pub fn write_atomic(dir: &Path, name: &str, bytes: &[u8]) -> Result<PathBuf> {
    let target = dir.join(name);
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    let write = || -> std::io::Result<()> {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, &target)
    };
    write().map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        Error::io(&target, e)
    })?;
    Ok(target)
}

pub fn texels_le(texels: &[[f32; 4]]) -> Vec<u8> {
    let mut out = Vec::with_capacity(texels.len() * 16);
    for t in texels {
        for v in t {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    out
}

/// Gathers everything first, then writes; nothing is written if reading back fails.
pub fn export(dir: &Path, engine: &mut Engine, frames: &[FrameReport]) -> Result<Vec<PathBuf>> {
    let forward = engine.read_forward()?;
    let inverse = engine.read_inverse()?;
    let coeff = engine.read_tissue()?;
    let g = engine.geometry;
    let json = GridJson {
        format: "vkdeform-grid",
        version: 1,
        dims: g.dims.to_array(),
        inverse_dims: engine.inverse.geometry.dims.to_array(),
        model_box: g.model_box.extent.to_array(),
        spacing: g.spacing().to_array(),
        texel: "4 x f32 little-endian per element, x fastest, then y, then z",
        files: serde_json::json!({
            "forward": FORWARD_FILE,
            "coeff": COEFF_FILE,
            "inverse": INVERSE_FILE,
            "deformed_volume": DEFORMED_FILE,
            "displacement_field": DISPLACEMENT_FILE,
        }),
        device: engine.ctx.info().name.clone(),
        passes: frames.iter().map(|f| f.chainmail.passes).sum(),
        converged: frames.iter().all(|f| f.chainmail.converged),
        moved_counts: frames.iter().flat_map(|f| f.chainmail.moved_per_pass.iter().copied()).collect(),
        pinned: engine.pinned().iter().map(|e| e.to_array()).collect(),
        memory: engine.memory()?,
        frames,
    };
    let text = serde_json::to_string_pretty(&json).map_err(|e| Error::Check(format!("grid.json: {e}")))?;
    let fwd = texels_le(&forward.texels);
    let co = texels_le(&coeff.texels());
    let inv = texels_le(&inverse.texels);
    let deformed = engine.resample_deformed()?;
    // The displacement field in mm, in the volume's frame: voxel (0, 0, 0)'s centre at the origin,
    // grid element j's centre at (j + 0.5) h - 0.5 voxel.
    let mm = engine.mm_per_model_unit();
    let h_mm = g.spacing().as_dvec3() * mm;
    let origin = h_mm * 0.5 - engine.volume_spacing * 0.5;
    let vectors: Vec<[f32; 3]> =
        (0..forward.texels.len()).map(|i| (forward.displacement(i) * mm as f32).to_array()).collect();
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    crate::volume::nifti::write_scalar(&dir.join(DEFORMED_FILE), engine.volume_dims, engine.volume_spacing, &deformed)?;
    crate::volume::nifti::write_vector_at(&dir.join(DISPLACEMENT_FILE), g.dims, h_mm, origin, &vectors)?;
    Ok(vec![
        write_atomic(dir, FORWARD_FILE, &fwd)?,
        write_atomic(dir, COEFF_FILE, &co)?,
        write_atomic(dir, INVERSE_FILE, &inv)?,
        write_atomic(dir, GRID_FILE, text.as_bytes())?,
        dir.join(DEFORMED_FILE),
        dir.join(DISPLACEMENT_FILE),
    ])
}
