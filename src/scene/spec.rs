//! The parts of a scene file: volume, grid, interactions, transfer function, render and
//! pipeline settings, each with its defaults and the checks of its own keys.

use serde::{Deserialize, Serialize};

use glam::Vec3;

use crate::error::{Error, Result};
use crate::reference::invert::{InvertMethod, InvertSettings};
use crate::reference::relax::{RelaxRule, RelaxSchedule, RelaxSettings};
use crate::reference::{ChainMailSchedule, ChainMailSettings};
use crate::stages::render::{InverseFilter, RenderMode, RenderSettings};
use crate::vk::DeviceInfo;
use crate::volume::raw::{Endian, VoxelType};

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
    /// Bricked: bricks per growth step of the pools. A pool starts with one step's slots and
    /// doubles (in whole steps) when a frame needs more, up to `memory_budget`, keeping what it
    /// grew to (a high-water mark). Default 512 (at least the budget's slots / 512, one atlas
    /// layer per step).
    #[serde(default)]
    pub pool_chunk: Option<u32>,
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
            pool_chunk: None,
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
        // Forward: A, B and start (RGBA32F) and the material atlas (R32_UINT) per element.
        let slot = (3.0 * 16.0 + 4.0) * (brick as f64).powi(3);
        let inverse_slot = self.precision().inverse_texel_bytes() as f64 * (brick as f64).powi(3);
        ((budget * 0.75 / slot) as u32, (budget * 0.25 / inverse_slot) as u32)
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
    /// Empty-space skipping through the deformation (the image does not change).
    #[serde(default = "default_skip")]
    pub skip: bool,
}

fn default_skip() -> bool {
    true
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
            skip: true,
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
            skip: self.skip,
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
    /// `block` (default: each pass iterates the rule to a local fixed point inside every 8³
    /// block of the active region, in shared memory) or `global` (the paper's one rule
    /// application per element per pass).
    #[serde(default)]
    pub chainmail_schedule: ChainMailSchedule,
    /// Block schedule: most local iterations of a block per pass (1 = the global rule's passes).
    #[serde(default = "default_local_cap")]
    pub chainmail_local_cap: u32,
    /// `median` (the paper's) or `gibson`.
    #[serde(default)]
    pub relax_rule: RelaxRule,
    /// Relaxation steps per frame (the paper uses 5; 0 switches relaxation off). A step relaxes
    /// every element once: two passes (one per colour) when red-black, one when Jacobi.
    #[serde(default = "default_relax_steps")]
    pub relax_steps: u32,
    /// `red_black` (default: no two neighbours move in the same pass, so a constrained pass
    /// cannot break a link), `block` (one colour of a checkerboard over 8³ blocks per pass, each
    /// block sweeping red-black `2 relax_steps` times in shared memory: two passes per frame;
    /// cannot break a link either) or `jacobi` (the old schedule, which can; kept for
    /// measurement).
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
fn default_local_cap() -> u32 {
    crate::reference::parallel::DEFAULT_LOCAL_CAP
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
            chainmail_schedule: ChainMailSchedule::default(),
            chainmail_local_cap: default_local_cap(),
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
        ChainMailSettings {
            max_passes: self.max_passes,
            epsilon: self.epsilon,
            repair: false,
            schedule: self.chainmail_schedule,
            local_cap: self.chainmail_local_cap,
        }
    }

    pub fn relax(&self) -> RelaxSettings {
        RelaxSettings {
            rule: self.relax_rule,
            band: self.relax_band,
            constrained: self.relax_constrained,
            epsilon: self.relax_epsilon,
            schedule: self.relax_schedule,
            local_sweeps: self.relax_steps.saturating_mul(2).max(2),
        }
    }

    /// Idle relaxation's settings: as a frame's, but the block schedule sweeps each block twice
    /// a pass (one red-black step), so that a pass of idle relaxation relaxes each element of
    /// its blocks once, as a red-black pass does the elements of its colour, and
    /// `relax_idle_max_passes` caps the same work under either schedule.
    pub fn relax_idle(&self) -> RelaxSettings {
        RelaxSettings { local_sweeps: 2, ..self.relax() }
    }

    /// Relaxation passes of one frame: `relax_steps` steps of the schedule's passes each, or
    /// for blocks one pass per block colour, each block sweeping `relax_steps` times per colour.
    pub fn relax_passes_per_frame(&self) -> u32 {
        match self.relax_schedule {
            RelaxSchedule::RedBlack => self.relax_steps.saturating_mul(2),
            RelaxSchedule::Jacobi => self.relax_steps,
            RelaxSchedule::Block => 2 * u32::from(self.relax_steps > 0),
        }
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

pub(super) fn check_move(mv: Vec3, key: &str) -> Result<()> {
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

pub(super) fn finite3(v: [f32; 3], key: &str) -> Result<Vec3> {
    let v = Vec3::from_array(v);
    if !v.is_finite() {
        return Err(Error::input(key, format!("must be finite numbers, got {v}")));
    }
    Ok(v)
}
