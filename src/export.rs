//! `--export DIR`: `grid.json`, `forward.f32`, `coeff.f32`, `inverse.f32`, the deformed volume,
//! the pull-back transform that ITK and 3D Slicer apply (`transform.nii.gz`, `transform.mha`)
//! and the forward displacement field (see docs/FORMATS.md). Every file is written to a temporary
//! name and renamed into place.

use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::engine::{Engine, FrameReport};
use crate::error::{Error, Result};

pub const FORWARD_FILE: &str = "forward.f32";
pub const COEFF_FILE: &str = "coeff.f32";
pub const INVERSE_FILE: &str = "inverse.f32";
pub const DEFORMED_FILE: &str = "deformed.nii.gz";
/// The forward field (rest → deformed), on the deformation grid.
pub const FORWARD_DISPLACEMENT_FILE: &str = "forward_displacement.nii.gz";
/// The pull-back field (deformed → rest) on the inverse grid: what resampling needs.
pub const TRANSFORM_FILE: &str = "transform.nii.gz";
pub const TRANSFORM_MHA_FILE: &str = "transform.mha";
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

pub use crate::files::write_atomic;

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
            "transform": TRANSFORM_FILE,
            "transform_mha": TRANSFORM_MHA_FILE,
            "forward_displacement": FORWARD_DISPLACEMENT_FILE,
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
    let fields = Fields::of(engine, &forward, &inverse);
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let frame = engine.volume_frame;
    crate::volume::nifti::write_scalar_in(
        &dir.join(DEFORMED_FILE),
        engine.volume_dims,
        engine.volume_spacing,
        &frame,
        &deformed,
    )?;
    let (t, f) = (&fields.transform, &fields.forward);
    use crate::volume::{metaimage, nifti};
    nifti::write_displacement_in(&dir.join(TRANSFORM_FILE), t.dims, t.spacing_mm, &t.frame, &t.vectors)?;
    metaimage::write_vectors(&dir.join(TRANSFORM_MHA_FILE), t.dims, t.spacing_mm, &t.frame, &t.vectors)?;
    nifti::write_displacement_in(&dir.join(FORWARD_DISPLACEMENT_FILE), f.dims, f.spacing_mm, &f.frame, &f.vectors)?;
    Ok(vec![
        write_atomic(dir, FORWARD_FILE, &fwd)?,
        write_atomic(dir, COEFF_FILE, &co)?,
        write_atomic(dir, INVERSE_FILE, &inv)?,
        write_atomic(dir, GRID_FILE, text.as_bytes())?,
        dir.join(DEFORMED_FILE),
        dir.join(TRANSFORM_FILE),
        dir.join(TRANSFORM_MHA_FILE),
        dir.join(FORWARD_DISPLACEMENT_FILE),
    ])
}

/// Only the pull-back transform, `transform.nii.gz` and `transform.mha` (the demo's `--out`).
pub fn write_transform(dir: &Path, engine: &mut Engine) -> Result<Vec<PathBuf>> {
    let forward = engine.read_forward()?;
    let inverse = engine.read_inverse()?;
    let t = Fields::of(engine, &forward, &inverse).transform;
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let (nii, mha) = (dir.join(TRANSFORM_FILE), dir.join(TRANSFORM_MHA_FILE));
    crate::volume::nifti::write_displacement_in(&nii, t.dims, t.spacing_mm, &t.frame, &t.vectors)?;
    crate::volume::metaimage::write_vectors(&mha, t.dims, t.spacing_mm, &t.frame, &t.vectors)?;
    Ok(vec![nii, mha])
}

/// A vector field on a grid of its own, placed in the world: LPS mm vectors.
pub struct WorldField {
    pub dims: glam::UVec3,
    pub spacing_mm: glam::DVec3,
    pub frame: crate::volume::Frame,
    pub vectors: Vec<[f32; 3]>,
}

/// The two displacement fields of the current state, in the volume's world.
pub struct Fields {
    /// Pull-back `u(y) = x − y` at the inverse grid's elements: ITK's DisplacementFieldTransform
    /// maps a point `y` of the deformed volume to `y + u(y)`, where the original is sampled.
    pub transform: WorldField,
    /// Forward `d(x)` at the deformation grid's elements (rest → deformed).
    pub forward: WorldField,
}

impl Fields {
    pub fn of(
        engine: &Engine,
        forward: &crate::grid::DisplacementField,
        inverse: &crate::grid::DisplacementField,
    ) -> Self {
        // Model units → the volume's index-aligned frame in mm (voxel (0, 0, 0)'s centre at 0):
        // p_local = p_model · mm − voxel / 2; element j of a grid sits at (j + ½) h.
        let mm = engine.mm_per_model_unit();
        let place = |field: &crate::grid::DisplacementField| {
            let g = field.geometry;
            let h_mm = g.spacing().as_dvec3() * mm;
            let frame = engine.volume_frame.shifted(h_mm * 0.5 - engine.volume_spacing * 0.5);
            let vectors = (0..field.texels.len())
                .map(|i| {
                    let local = field.displacement(i).as_dvec3() * mm;
                    engine.volume_frame.vector_to_world(local).as_vec3().to_array()
                })
                .collect();
            WorldField { dims: g.dims, spacing_mm: h_mm, frame, vectors }
        };
        Self { transform: place(inverse), forward: place(forward) }
    }
}
