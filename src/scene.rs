//! Scene files (TOML): the volume, the grid, the deformation transfer function (materials),
//! the interactions and the pipeline settings. Every key is checked; a bad one is refused with
//! an error that names it.

use std::path::{Path, PathBuf};

use glam::{DVec3, UVec3, Vec3};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::grid::coefficients::validate_materials;
use crate::grid::{GridGeometry, Material, ModelBox};
use crate::reference::invert::{InvertMethod, InvertSettings};
use crate::reference::relax::{RelaxRule, RelaxSchedule, RelaxSettings};
use crate::reference::ChainMailSettings;
use crate::render::Camera;
use crate::stages::render::{InverseFilter, RenderMode, RenderSettings};
use crate::vk::DeviceInfo;
use crate::volume::raw::{Endian, VoxelType};
use crate::volume::transfer::OpticalTf;
use crate::volume::{phantom, raw, Volume};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scene {
    pub volume: VolumeSpec,
    pub grid: GridSpec,
    #[serde(default, rename = "material")]
    pub materials: Vec<Material>,
    #[serde(default, rename = "interaction")]
    pub interactions: Vec<Interaction>,
    #[serde(default)]
    pub pipeline: PipelineSpec,
    #[serde(default)]
    pub transfer_function: TransferFunctionSpec,
    #[serde(default)]
    pub camera: Camera,
    #[serde(default)]
    pub render: RenderSpec,
    /// The scene file's directory; relative volume paths resolve against it.
    #[serde(skip)]
    pub base_dir: PathBuf,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VolumeSpec {
    /// `phantom:NAME` or a file path.
    pub source: String,
    /// Phantom size in voxels.
    #[serde(default)]
    pub size: Option<[u32; 3]>,
    /// Voxel size in millimetres (phantoms default to 1 mm; raw files need it).
    #[serde(default)]
    pub spacing: Option<[f64; 3]>,
    /// Raw files: voxel counts.
    #[serde(default)]
    pub dims: Option<[u32; 3]>,
    /// Raw files: u8, u16, i16 or f32.
    #[serde(default, rename = "type")]
    pub voxel_type: Option<VoxelType>,
    /// Raw files: little (default) or big.
    #[serde(default)]
    pub endian: Option<Endian>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridSpec {
    pub dims: [u32; 3],
    /// Resolution of the inverse grid (default: the forward grid's).
    #[serde(default)]
    pub inverse_dims: Option<[u32; 3]>,
    /// `dense`, `bricked` (only bricks the deformation reaches have memory) or `auto`.
    #[serde(default)]
    pub storage: Storage,
    /// Brick side, 8 or 16 (default: 16 on discrete GPUs, 8 elsewhere).
    #[serde(default)]
    pub brick: Option<u32>,
    /// MiB for the bricked pools (forward three quarters, inverse one quarter).
    /// Default: chosen from the device (a quarter of its device-local memory, at most 512).
    #[serde(default)]
    pub memory_budget: Option<f64>,
    /// Bricked: after relaxation, a brick whose elements and face neighbours all lie within
    /// this many h of rest (and are unpinned) is released, its slot back to the pool.
    #[serde(default = "default_release_epsilon")]
    pub release_epsilon: f32,
    /// Storage of the inverse grid, which rendering reads: `f32` (RGBA32F) or `f16` (RGBA16F,
    /// half the memory and bandwidth, always linearly filterable). The forward grid stays
    /// RGBA32F: its `w` holds 32 bits of flags and pass markers.
    /// Default: chosen from the device (f16 on integrated and embedded GPUs).
    #[serde(default)]
    pub precision: Option<Precision>,
}

pub use crate::grid::Precision;

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Storage {
    Dense,
    Bricked,
    /// Bricked for grids of more than 128³ elements or whose dense grids exceed the budget.
    #[default]
    Auto,
}

fn default_release_epsilon() -> f32 {
    1e-6
}

impl GridSpec {
    pub fn new(dims: [u32; 3]) -> Self {
        Self {
            dims,
            inverse_dims: None,
            storage: Storage::Auto,
            brick: None,
            memory_budget: None,
            release_epsilon: default_release_epsilon(),
            precision: None,
        }
    }

    /// Bytes of the dense grids (forward A, B and start, 16 per texel; inverse, 16 or 8).
    pub fn dense_bytes(&self) -> u64 {
        let f: u64 = self.dims.iter().map(|&d| d as u64).product();
        let i: u64 = self.inverse_dims.unwrap_or(self.dims).iter().map(|&d| d as u64).product();
        3 * f * 16 + i * self.precision().inverse_texel_bytes()
    }

    /// The inverse grid's precision (f32 until the device's choice is applied).
    pub fn precision(&self) -> Precision {
        self.precision.unwrap_or_default()
    }

    /// The pool budget in MiB (512 until the device's choice is applied).
    pub fn budget_mib(&self) -> f64 {
        self.memory_budget.unwrap_or(crate::grid::bricks::DEFAULT_MEMORY_BUDGET_MIB)
    }

    /// Whether the grids are bricked.
    pub fn bricked(&self) -> bool {
        match self.storage {
            Storage::Dense => false,
            Storage::Bricked => true,
            Storage::Auto => {
                let f: u64 = self.dims.iter().map(|&d| d as u64).product();
                f > 128 * 128 * 128 || self.dense_bytes() as f64 > self.budget_mib() * 1048576.0
            }
        }
    }

    /// Brick side for a device.
    pub fn brick_for(&self, info: &DeviceInfo) -> u32 {
        self.brick.unwrap_or(if info.device_type == crate::vk::DeviceType::DiscreteGpu { 16 } else { 8 })
    }

    /// (forward, inverse) pool capacities in bricks from the budget.
    pub fn capacities(&self, brick: u32) -> (u32, u32) {
        let budget = self.budget_mib() * 1048576.0;
        let slot = 16.0 * (brick as f64).powi(3);
        let inverse_slot = self.precision().inverse_texel_bytes() as f64 * (brick as f64).powi(3);
        ((budget * 0.75 / (3.0 * slot)) as u32, (budget * 0.25 / inverse_slot) as u32)
    }
}

/// One frame's interaction.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum Interaction {
    /// Grab the eight elements nearest a model-space point and move them.
    Grab {
        /// Model-space point (rest coordinates).
        at: [f32; 3],
        /// Displacement in model units added to the grabbed elements.
        #[serde(rename = "move")]
        mv: [f32; 3],
        /// Keep these elements pinned in later interactions (default: released after this one).
        #[serde(default)]
        hold: bool,
    },
    /// The paper's mouse drag: a ray from the `from` pixel through the deformed volume finds the
    /// first tissue (TF opacity above zero); the move to the `to` pixel at that depth becomes a
    /// grab there.
    Drag {
        /// Pixels in the viewport, origin top left.
        from: [f32; 2],
        to: [f32; 2],
        #[serde(default)]
        hold: bool,
    },
}

impl Interaction {
    pub fn grab(at: [f32; 3], mv: [f32; 3], hold: bool) -> Self {
        Interaction::Grab { at, mv, hold }
    }
}

/// `preset` or explicit `points`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TransferFunctionSpec {
    /// `ct-head`: optical TF and materials for CT heads in Hounsfield units; `mri-head`: fitted
    /// to the volume's histogram; `auto`: `ct-head` for Hounsfield units, else `mri-head`.
    #[serde(default)]
    pub preset: Option<String>,
    /// `[value, r, g, b, alpha]` rows in increasing order of value.
    #[serde(default)]
    pub points: Option<Vec<[f32; 5]>>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RenderSpec {
    #[serde(default = "default_viewport")]
    pub width: u32,
    #[serde(default = "default_viewport")]
    pub height: u32,
    /// Sample spacing in model units (the slices' distance, the ray step).
    #[serde(default = "default_slab")]
    pub slab: f32,
    #[serde(default)]
    pub illumination: bool,
    #[serde(default)]
    pub mode: RenderMode,
    #[serde(default)]
    pub inverse_filter: InverseFilter,
}

fn default_viewport() -> u32 {
    512
}
fn default_slab() -> f32 {
    1.0 / 256.0
}

impl Default for RenderSpec {
    fn default() -> Self {
        Self {
            width: 512,
            height: 512,
            slab: default_slab(),
            illumination: false,
            mode: RenderMode::default(),
            inverse_filter: InverseFilter::default(),
        }
    }
}

impl RenderSpec {
    pub fn settings(&self) -> RenderSettings {
        RenderSettings {
            width: self.width,
            height: self.height,
            slab: self.slab,
            illumination: self.illumination,
            mode: self.mode,
            inverse_filter: self.inverse_filter,
            deform: true,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PipelineSpec {
    #[serde(default = "default_max_passes")]
    pub max_passes: u32,
    /// ChainMail passes recorded per submission; the host reads the counters once per batch.
    #[serde(default = "default_batch")]
    pub batch: u32,
    /// Corrections of at most `epsilon * h` are dropped (ChainMail and relaxation).
    #[serde(default = "default_epsilon")]
    pub epsilon: f32,
    /// `median` (the paper's) or `gibson`.
    #[serde(default)]
    pub relax_rule: RelaxRule,
    /// Relaxation steps per frame (the paper uses 5; 0 switches relaxation off). A step relaxes
    /// every element once: two passes (one per colour) when red-black, one when Jacobi.
    #[serde(default = "default_relax_steps")]
    pub relax_steps: u32,
    /// `red_black` (default: no two neighbours move in the same pass, so a constrained pass
    /// cannot break a link) or `jacobi` (the old schedule, which can; kept for measurement).
    #[serde(default)]
    pub relax_schedule: RelaxSchedule,
    /// Gibson's equilibrium band, in units of h.
    #[serde(default = "default_relax_band")]
    pub relax_band: f32,
    /// Keep relaxed elements inside the ChainMail limits of their links (default true).
    #[serde(default = "default_true")]
    pub relax_constrained: bool,
    /// Relaxation drops moves of at most this (units of h); idle relaxation stops once no
    /// element moves more.
    #[serde(default = "default_relax_epsilon")]
    pub relax_epsilon: f32,
    /// Idle relaxation after the last interaction, until no element moves more than
    /// relax_epsilon (two quiet passes when red-black) or this many passes ran (0: none).
    #[serde(default = "default_relax_idle")]
    pub relax_idle_max_passes: u32,
    /// Inversion iterations per element.
    #[serde(default = "default_invert_iterations")]
    pub invert_iterations: u32,
    /// Inversion stops when |x + d(x) - y| is at most this, in units of the smallest h.
    #[serde(default = "default_invert_tol")]
    pub invert_tol: f32,
    /// Step factor of the fixed-point iteration (1 = the paper's, undamped).
    #[serde(default = "default_invert_damping")]
    pub invert_damping: f32,
    /// `fixed_point` (the paper's) or `newton`.
    #[serde(default)]
    pub invert_method: InvertMethod,
    /// Start each inversion from the previous frame's inverse.
    #[serde(default)]
    pub invert_warm_start: bool,
}

/// Largest grab move per component, in model units (the box's longest axis is 1).
pub const MAX_MOVE: f32 = 10.0;

fn default_max_passes() -> u32 {
    10_000
}
fn default_batch() -> u32 {
    32
}
fn default_epsilon() -> f32 {
    1e-6
}
fn default_true() -> bool {
    true
}
fn default_relax_epsilon() -> f32 {
    1e-5
}
fn default_relax_steps() -> u32 {
    5
}
fn default_relax_band() -> f32 {
    0.05
}
fn default_relax_idle() -> u32 {
    1000
}
fn default_invert_iterations() -> u32 {
    InvertSettings::default().iterations
}
fn default_invert_tol() -> f32 {
    InvertSettings::default().tol_h
}
fn default_invert_damping() -> f32 {
    1.0
}

impl Default for PipelineSpec {
    fn default() -> Self {
        Self {
            max_passes: default_max_passes(),
            batch: default_batch(),
            epsilon: default_epsilon(),
            relax_rule: RelaxRule::default(),
            relax_steps: default_relax_steps(),
            relax_schedule: RelaxSchedule::default(),
            relax_band: default_relax_band(),
            relax_constrained: true,
            relax_epsilon: default_relax_epsilon(),
            relax_idle_max_passes: default_relax_idle(),
            invert_iterations: default_invert_iterations(),
            invert_tol: default_invert_tol(),
            invert_damping: default_invert_damping(),
            invert_method: InvertMethod::default(),
            invert_warm_start: false,
        }
    }
}

impl PipelineSpec {
    pub fn chainmail(&self) -> ChainMailSettings {
        ChainMailSettings { max_passes: self.max_passes, epsilon: self.epsilon, repair: false }
    }

    pub fn relax(&self) -> RelaxSettings {
        RelaxSettings {
            rule: self.relax_rule,
            band: self.relax_band,
            constrained: self.relax_constrained,
            epsilon: self.relax_epsilon,
            schedule: self.relax_schedule,
        }
    }

    /// Relaxation passes of one frame: `relax_steps` steps of the schedule's passes each.
    pub fn relax_passes_per_frame(&self) -> u32 {
        let per_step = match self.relax_schedule {
            RelaxSchedule::RedBlack => 2,
            RelaxSchedule::Jacobi => 1,
        };
        self.relax_steps.saturating_mul(per_step)
    }

    pub fn invert(&self) -> InvertSettings {
        InvertSettings {
            iterations: self.invert_iterations,
            tol_h: self.invert_tol,
            damping: self.invert_damping,
            method: self.invert_method,
            warm_start: self.invert_warm_start,
            half: false,
        }
    }
}

fn check_move(mv: Vec3, key: &str) -> Result<()> {
    if !mv.is_finite() {
        return Err(Error::input(key, format!("must be finite numbers, got {mv}")));
    }
    if mv.abs().max_element() > MAX_MOVE {
        return Err(Error::input(
            key,
            format!("{mv} is absurd: components must lie within ±{MAX_MOVE} model units (the box is at most 1)"),
        ));
    }
    Ok(())
}

fn finite3(v: [f32; 3], key: &str) -> Result<Vec3> {
    let v = Vec3::from_array(v);
    if !v.is_finite() {
        return Err(Error::input(key, format!("must be finite numbers, got {v}")));
    }
    Ok(v)
}

impl Scene {
    pub fn parse(text: &str, origin: &str) -> Result<Self> {
        let scene: Scene =
            toml::from_str(text).map_err(|e| Error::input(origin, e.to_string().trim_end().to_string()))?;
        Ok(scene)
    }

    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let mut s = Self::parse(&text, &path.display().to_string())?;
        s.base_dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        Ok(s)
    }

    /// Checks everything that needs no device and no volume data.
    pub fn validate(&self) -> Result<()> {
        let g = UVec3::from_array(self.grid.dims);
        if g.min_element() == 0 {
            return Err(Error::input("grid.dims", format!("every dimension must be at least 1, got {g}")));
        }
        if self.preset_is_fitted() {
            // The preset's materials come with the volume; the scene's own must be sound now.
            if !self.materials.is_empty() {
                validate_materials(&self.materials)?;
            }
            if let Some(points) = &self.transfer_function.points {
                OpticalTf::from_rows(points, "transfer_function.points")?;
            }
        } else {
            let (_, materials) = self.transfer_functions()?;
            validate_materials(&materials)?;
        }
        self.camera.validate("camera")?;
        let r = &self.render;
        if r.width == 0 || r.height == 0 || r.width > 8192 || r.height > 8192 {
            return Err(Error::input(
                "render.width",
                format!("the viewport must be 1..=8192 pixels a side, got {}x{}", r.width, r.height),
            ));
        }
        if !(r.slab.is_finite() && r.slab >= 1e-4 && r.slab <= 0.25) {
            return Err(Error::input("render.slab", format!("must lie in [1e-4, 0.25] model units, got {}", r.slab)));
        }
        let p = &self.pipeline;
        if p.max_passes == 0 || p.max_passes > 1_000_000 {
            return Err(Error::input(
                "pipeline.max_passes",
                format!("must be between 1 and 1000000, got {}", p.max_passes),
            ));
        }
        if p.batch == 0 || p.batch > 1024 {
            return Err(Error::input("pipeline.batch", format!("must be between 1 and 1024, got {}", p.batch)));
        }
        if !p.epsilon.is_finite() || p.epsilon < 0.0 || p.epsilon > 0.1 {
            return Err(Error::input(
                "pipeline.epsilon",
                format!("must lie in [0, 0.1] (units of h), got {}", p.epsilon),
            ));
        }
        if !p.relax_epsilon.is_finite() || p.relax_epsilon < 0.0 || p.relax_epsilon > 1.0 {
            return Err(Error::input(
                "pipeline.relax_epsilon",
                format!("must lie in [0, 1] (units of h), got {}", p.relax_epsilon),
            ));
        }
        if p.relax_steps > 100_000 {
            return Err(Error::input("pipeline.relax_steps", format!("must be at most 100000, got {}", p.relax_steps)));
        }
        if p.relax_idle_max_passes > 1_000_000 {
            return Err(Error::input(
                "pipeline.relax_idle_max_passes",
                format!("must be at most 1000000, got {}", p.relax_idle_max_passes),
            ));
        }
        if !p.relax_band.is_finite() || !(0.0..=1.0).contains(&p.relax_band) {
            return Err(Error::input(
                "pipeline.relax_band",
                format!("must lie in [0, 1] (units of h), got {}", p.relax_band),
            ));
        }
        if p.invert_iterations > 100_000 {
            return Err(Error::input(
                "pipeline.invert_iterations",
                format!("must be at most 100000, got {}", p.invert_iterations),
            ));
        }
        if !p.invert_tol.is_finite() || p.invert_tol < 0.0 {
            return Err(Error::input(
                "pipeline.invert_tol",
                format!("must be a finite number >= 0, got {}", p.invert_tol),
            ));
        }
        if !p.invert_damping.is_finite() || !(p.invert_damping > 0.0 && p.invert_damping <= 2.0) {
            return Err(Error::input(
                "pipeline.invert_damping",
                format!("must lie in (0, 2] (1 = undamped), got {}", p.invert_damping),
            ));
        }
        let budget = self.grid.budget_mib();
        if !budget.is_finite() || budget <= 0.0 {
            return Err(Error::input("grid.memory_budget", format!("must be a positive number of MiB, got {budget}")));
        }
        let r = self.grid.release_epsilon;
        if !r.is_finite() || !(0.0..=0.1).contains(&r) {
            return Err(Error::input("grid.release_epsilon", format!("must lie in [0, 0.1] (units of h), got {r}")));
        }
        if let Some(b) = self.grid.brick {
            if b != 8 && b != 16 {
                return Err(Error::input("grid.brick", format!("must be 8 or 16, got {b}")));
            }
        }
        if self.grid.bricked() {
            for b in [self.grid.brick.unwrap_or(8), self.grid.brick.unwrap_or(16)] {
                let (f, i) = self.grid.capacities(b);
                if f < 1 || i < 1 {
                    let need = 16.0 * (b as f64).powi(3) * 4.0 / 1048576.0;
                    return Err(Error::input(
                        "grid.memory_budget",
                        format!(
                            "{} MiB is below one brick per pool ({need:.3} MiB for {b}³ bricks); raise it or use storage = \"dense\"",
                            self.grid.budget_mib()
                        ),
                    ));
                }
            }
        }
        if let Some(d) = self.grid.inverse_dims {
            if d.contains(&0) {
                return Err(Error::input(
                    "grid.inverse_dims",
                    format!("every dimension must be at least 1, got {d:?}"),
                ));
            }
        }
        let v = &self.volume;
        if let Some(s) = v.spacing {
            let s = DVec3::from_array(s);
            if !s.is_finite() || s.min_element() <= 0.0 {
                return Err(Error::input("volume.spacing", format!("must be finite and positive, got {s}")));
            }
        }
        if let Some(name) = v.source.strip_prefix("phantom:") {
            if !phantom::NAMES.contains(&name) {
                phantom::generate(name, UVec3::ONE, DVec3::ONE)?;
            }
            if v.size.is_none() {
                return Err(Error::input("volume.size", "a phantom needs size = [x, y, z]"));
            }
            for (k, set) in [("volume.dims", v.dims.is_some()), ("volume.type", v.voxel_type.is_some())] {
                if set {
                    return Err(Error::input(k, "only raw files take this key; phantoms use size"));
                }
            }
        } else if crate::volume::is_known_format(Path::new(&v.source)) {
            for (k, set) in [
                ("volume.dims", v.dims.is_some()),
                ("volume.type", v.voxel_type.is_some()),
                ("volume.size", v.size.is_some()),
                ("volume.spacing", v.spacing.is_some()),
            ] {
                if set {
                    return Err(Error::input(k, format!("`{}` carries its own header; remove this key", v.source)));
                }
            }
        } else {
            for (k, missing) in [
                ("volume.dims", v.dims.is_none()),
                ("volume.type", v.voxel_type.is_none()),
                ("volume.spacing", v.spacing.is_none()),
            ] {
                if missing {
                    return Err(Error::input(k, format!("a raw volume (`{}`) needs dims, type and spacing", v.source)));
                }
            }
        }
        if let Some(size) = v.size.or(v.dims) {
            let key = if v.size.is_some() { "volume.size" } else { "volume.dims" };
            crate::volume::check_dims(UVec3::from_array(size), key)?;
            crate::volume::voxel_count(UVec3::from_array(size), key)?;
        }
        let r = &self.render;
        for (i, it) in self.interactions.iter().enumerate() {
            match it {
                Interaction::Grab { at, mv, .. } => {
                    finite3(*at, &format!("interaction[{i}].at"))?;
                    check_move(Vec3::from_array(*mv), &format!("interaction[{i}].move"))?;
                }
                Interaction::Drag { from, to, .. } => {
                    for (k, p) in [("from", from), ("to", to)] {
                        let inside = p.iter().all(|v| v.is_finite())
                            && (0.0..=r.width as f32).contains(&p[0])
                            && (0.0..=r.height as f32).contains(&p[1]);
                        if !inside {
                            return Err(Error::input(
                                &format!("interaction[{i}].{k}"),
                                format!("{p:?} must be a pixel inside the {}x{} viewport", r.width, r.height),
                            ));
                        }
                    }
                }
            }
        }
        Ok(())
    }

    /// The physical extent without loading the volume (for the model box).
    pub fn volume_extent_mm(&self) -> Option<DVec3> {
        let dims = self.volume.size.or(self.volume.dims)?;
        let spacing = self.volume.spacing.unwrap_or([1.0; 3]);
        Some(UVec3::from_array(dims).as_dvec3() * DVec3::from_array(spacing))
    }

    /// Whether the preset is fitted to the volume (`auto`, `mri-head`) and not yet resolved.
    pub fn preset_is_fitted(&self) -> bool {
        self.transfer_function.preset.as_deref().is_some_and(|p| crate::volume::preset::FITTED.contains(&p))
    }

    /// Resolves a fitted preset against the loaded volume: the scene then carries the chosen
    /// preset (or the fitted transfer function's points and materials), unless it gives its own
    /// points or materials, which win as they do over any preset. Returns what was chosen.
    pub fn resolve_preset(
        &mut self,
        volume: &crate::volume::Volume,
    ) -> Result<Option<crate::volume::preset::PresetChoice>> {
        if !self.preset_is_fitted() {
            return Ok(None);
        }
        let requested = self.transfer_function.preset.clone().unwrap_or_default();
        let choice = crate::volume::preset::choose(&requested, volume)?;
        if choice.name == "mri-head" {
            if self.transfer_function.points.is_none() {
                let rows = choice.tf.points.iter().map(|p| [p.value, p.rgb[0], p.rgb[1], p.rgb[2], p.alpha]).collect();
                self.transfer_function.points = Some(rows);
            }
            if self.materials.is_empty() {
                self.materials = choice.materials.clone();
            }
            self.transfer_function.preset = None;
        } else {
            self.transfer_function.preset = Some(choice.name.to_string());
        }
        Ok(Some(choice))
    }

    /// The optical TF and the materials: a preset gives both; explicit `points` replace the
    /// preset's optical TF and `[[material]]` entries its materials. Without a preset, the
    /// optical TF is the `ct-head` one and the materials are the scene's.
    pub fn transfer_functions(&self) -> Result<(OpticalTf, Vec<crate::grid::Material>)> {
        let tfs = &self.transfer_function;
        let (mut tf, mut materials) = OpticalTf::preset(tfs.preset.as_deref().unwrap_or("ct-head"))?;
        if let Some(points) = &tfs.points {
            tf = OpticalTf::from_rows(points, "transfer_function.points")?;
        }
        if !self.materials.is_empty() || tfs.preset.is_none() {
            materials = self.materials.clone();
        }
        Ok((tf, materials))
    }

    /// Checks grabs against the model box.
    pub fn validate_interactions(&self, model_box: &ModelBox) -> Result<()> {
        for (i, it) in self.interactions.iter().enumerate() {
            let Interaction::Grab { at, .. } = it else { continue };
            let at = finite3(*at, &format!("interaction[{i}].at"))?;
            if !model_box.contains(at) {
                return Err(Error::input(
                    &format!("interaction[{i}].at"),
                    format!("grab point {at} lies outside the model box [0, {}]", model_box.extent),
                ));
            }
        }
        Ok(())
    }

    /// Checks the grid and volume against the device's limits.
    pub fn validate_for_device(&self, info: &DeviceInfo) -> Result<()> {
        let max = info.max_image_dimension_3d;
        let g = UVec3::from_array(self.grid.dims);
        if g.max_element() > max {
            return Err(Error::input(
                "grid.dims",
                format!("{g} exceeds the device's maxImageDimension3D of {max} on `{}`", info.name),
            ));
        }
        if let Some(d) = self.grid.inverse_dims {
            let d = UVec3::from_array(d);
            if d.max_element() > max {
                return Err(Error::input(
                    "grid.inverse_dims",
                    format!("{d} exceeds the device's maxImageDimension3D of {max} on `{}`", info.name),
                ));
            }
        }
        let bytes = g.as_u64vec3().element_product() * 16;
        if !self.grid.bricked() && info.max_memory_allocation_size > 0 && bytes > info.max_memory_allocation_size {
            return Err(Error::input(
                "grid.dims",
                format!(
                    "{g} needs {} MiB per RGBA32F grid image, over the device's maxMemoryAllocationSize of {} MiB; use a coarser grid or storage = \"bricked\"",
                    bytes >> 20,
                    info.max_memory_allocation_size >> 20
                ),
            ));
        }
        if let Some(v) = self.volume.size.or(self.volume.dims) {
            let v = UVec3::from_array(v);
            if v.max_element() > max {
                return Err(Error::input(
                    "volume",
                    format!("dims {v} exceed the device's maxImageDimension3D of {max} on `{}`", info.name),
                ));
            }
        }
        Ok(())
    }

    pub fn load_volume(&self) -> Result<Volume> {
        let v = &self.volume;
        let spacing = DVec3::from_array(v.spacing.unwrap_or([1.0; 3]));
        if let Some(name) = v.source.strip_prefix("phantom:") {
            let size = v.size.ok_or_else(|| Error::input("volume.size", "a phantom needs size = [x, y, z]"))?;
            return phantom::generate(name, UVec3::from_array(size), spacing);
        }
        let path = self.base_dir.join(&v.source);
        if crate::volume::is_known_format(&path) {
            return crate::volume::load_file(&path);
        }
        let dims = v.dims.ok_or_else(|| Error::input("volume.dims", "a raw volume needs dims"))?;
        let ty = v.voxel_type.ok_or_else(|| Error::input("volume.type", "a raw volume needs type"))?;
        raw::load(&path, UVec3::from_array(dims), ty, spacing, v.endian.unwrap_or_default())
    }

    pub fn geometry(&self, model_box: ModelBox) -> Result<GridGeometry> {
        GridGeometry::new(UVec3::from_array(self.grid.dims), model_box)
    }

    pub fn inverse_geometry(&self, model_box: ModelBox) -> Result<GridGeometry> {
        GridGeometry::new(UVec3::from_array(self.grid.inverse_dims.unwrap_or(self.grid.dims)), model_box).map_err(|e| {
            match e {
                Error::Input { message, .. } => Error::Input { key: "grid.inverse_dims".into(), message },
                e => e,
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
[volume]
source = "phantom:sphere"
size = [16, 16, 16]

[grid]
dims = [8, 8, 8]

[[material]]
range = [-2000, 3000]
amin = 0.8
amax = 1.2
shear = 0.1

[[interaction]]
kind = "grab"
at = [0.5, 0.5, 0.5]
move = [0.05, 0, 0]
"#;

    fn err(text: &str) -> String {
        match Scene::parse(text, "t.toml").and_then(|s| s.validate().map(|_| s)) {
            Ok(_) => panic!("accepted:\n{text}"),
            Err(e) => {
                assert!(e.is_user_input());
                e.to_string()
            }
        }
    }

    #[test]
    fn good_scene_parses() {
        let s = Scene::parse(GOOD, "t").unwrap();
        s.validate().unwrap();
        assert_eq!(s.pipeline.max_passes, 10_000);
        assert_eq!(s.interactions[0], Interaction::grab([0.5, 0.5, 0.5], [0.05, 0.0, 0.0], false));
    }

    #[test]
    fn bad_scenes_name_the_key() {
        assert!(err(&GOOD.replace("dims = [8, 8, 8]", "dims = [8, 8, 8]\ncolour = 1")).contains("colour"));
        assert!(err(&GOOD.replace("amin = 0.8", "amin = 1.5")).contains("material[0].amin"));
        assert!(err(&GOOD.replace("amax = 1.2", "amax = 0.5")).contains("material[0].amax"));
        assert!(err(&GOOD.replace("shear = 0.1", "shear = -0.1")).contains("material[0].shear"));
        assert!(err(&GOOD.replace("shear = 0.1", "shear = nan")).contains("material[0]"));
        assert!(err(&GOOD.replace("dims = [8, 8, 8]", "dims = [8, 0, 8]")).contains("grid.dims"));
        assert!(err(&GOOD.replace("move = [0.05, 0, 0]", "move = [nan, 0, 0]")).contains("interaction[0].move"));
        assert!(err(&GOOD.replace("kind = \"grab\"", "kind = \"poke\"")).contains("poke"));
    }

    #[test]
    fn grab_outside_the_box_is_refused() {
        let s = Scene::parse(&GOOD.replace("at = [0.5, 0.5, 0.5]", "at = [0.5, 1.5, 0.5]"), "t").unwrap();
        let e = s.validate_interactions(&ModelBox::unit()).unwrap_err().to_string();
        assert!(e.contains("interaction[0].at") && e.contains("outside"), "{e}");
    }
}
