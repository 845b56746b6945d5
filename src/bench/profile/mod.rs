//! `vkdeform bench`: where the time goes. One frame of the demo (the first scripted drag on the
//! head phantom or a CT: pick, grab, ChainMail, relaxation, checks, inversion, rendering) is
//! repeated from rest: warm-up iterations first (the first one verified against the CPU
//! references, which also gives the CPU comparison), then `iterations` timed ones. Per stage:
//! the median and spread of the GPU time, the passes and elements processed, the bytes read and
//! written (a model per kernel, below), and the effective bandwidth as a fraction of the copy
//! kernel's, measured on the same device in the same run.
//!
//! The byte model counts the texels each kernel reads and writes per element it processes, not
//! what the caches make of them: ChainMail and Jacobi relaxation read the element and its six
//! neighbours (7 x 16 B) and seven one-byte material indices (dense grids with packed
//! materials: one 4-byte word), and write 16 B (the block schedules and red-black relaxation:
//! `chainmail_bytes`, `relax_bytes`); the check reads
//! ten texels (the links and the central differences, 160 B); the inversion reads 16 B (the warm
//! start) per element, 8 x 16 B (a trilinear forward lookup) per iteration and writes 16 B; a
//! slice fragment reads the inverse grid (8 x 16 B), two volume samples (2 x 8 x 2 B), a table
//! entry (16 B), with illumination six more volume samples for the gradient (6 x 8 x 2 B), and
//! blends into an RGBA16F target (8 B read, 8 B written). Fragments are the drawn slices'
//! projected area in pixels (clipped by empty-space skipping; those the shader discards after
//! one cell lookup included), an upper bound.

mod output;

use std::path::PathBuf;

use serde::Serialize;

use super::copy::{self, median, CopyBandwidth};
use super::Provenance;
use crate::demo::{self, DemoOptions};
use crate::engine::{Engine, FrameReport};
use crate::error::{Error, Result};
use crate::scene::{Precision, Storage};
use crate::stages::render::RenderMode;
use crate::vk::Context;
pub use output::{csv, table};

/// Bytes per processed element, per kernel (see the module documentation).
pub const PASS_READ_BYTES: u64 = 7 * 16 + 7;
/// Dense relaxation and the global ChainMail pass with packed materials (`MaterialNeighbours`):
/// seven texels and one word.
pub const PACKED_READ_BYTES: u64 = 7 * 16 + 4;
pub const PASS_WRITE_BYTES: u64 = 16;
pub const CHECK_READ_BYTES: u64 = 10 * 16;
pub const INVERT_LOOKUP_BYTES: u64 = 8 * 16;
/// With an RGBA32F inverse grid (8 taps of 16 bytes); RGBA16F taps take 8 bytes.
pub const FRAGMENT_READ_BYTES: u64 = 8 * 16 + 2 * 8 * 2 + 16;
pub const FRAGMENT_GRADIENT_BYTES: u64 = 6 * 8 * 2;
pub const FRAGMENT_BLEND_BYTES: u64 = 8;

#[derive(Clone, Debug)]
pub struct ProfileBench {
    pub volume: Option<PathBuf>,
    pub phantom_size: u32,
    pub grid: u32,
    pub storage: Option<Storage>,
    pub memory_budget: Option<f64>,
    pub width: u32,
    pub height: u32,
    pub illumination: bool,
    pub mode: RenderMode,
    pub warmup: u32,
    pub iterations: u32,
    /// ChainMail's schedule (`--schedule`) and the block schedule's local iteration cap
    /// (`--local-cap`; None: the scene's default).
    pub schedule: crate::reference::ChainMailSchedule,
    pub local_cap: Option<u32>,
    /// Relaxation's schedule (`--relax-schedule`; None: the scene's default).
    pub relax_schedule: Option<crate::reference::relax::RelaxSchedule>,
    /// Edge of the copy kernel's RGBA32F image.
    pub copy_size: u32,
    /// Storage of the inverse grid.
    pub precision: Precision,
}

impl Default for ProfileBench {
    fn default() -> Self {
        Self {
            volume: None,
            phantom_size: 128,
            grid: 32,
            storage: None,
            memory_budget: None,
            width: 512,
            height: 512,
            illumination: false,
            mode: RenderMode::Slices,
            warmup: 1,
            iterations: 5,
            copy_size: 128,
            precision: Precision::F32,
            schedule: crate::reference::ChainMailSchedule::Block,
            local_cap: None,
            relax_schedule: None,
        }
    }
}

/// One stage over the timed iterations.
#[derive(Clone, Debug, Serialize)]
pub struct StageProfile {
    pub stage: &'static str,
    pub median_ms: f64,
    pub min_ms: f64,
    pub max_ms: f64,
    /// Passes (ChainMail, relaxation), iterations (inversion) or slices (rendering) of one frame.
    pub passes: u64,
    /// Elements (or fragments) processed in one frame.
    pub elements: u64,
    pub bytes_read: u64,
    pub bytes_written: u64,
    /// (read + written) / median time; None when the stage moves under 64 KiB or takes under
    /// MIN_TIMED_MS, too little to say.
    pub gbps: Option<f64>,
    /// `gbps` over the copy kernel's.
    pub copy_fraction: Option<f64>,
}

/// GPU time over CPU reference time, from the verified warm-up frame (same scene, same inputs,
/// results compared).
#[derive(Clone, Debug, Serialize)]
pub struct CpuComparison {
    pub chainmail_gpu_ms: f64,
    pub chainmail_cpu_ms: f64,
    pub chainmail_gpu_over_cpu: f64,
    pub relax_gpu_ms: f64,
    pub relax_cpu_ms: f64,
    pub invert_gpu_ms: f64,
    pub invert_cpu_ms: f64,
    /// Largest GPU-CPU differences of that frame (units of h): forward after ChainMail and
    /// relaxation, and inverse where both converged.
    pub forward_max_diff_h: f64,
    pub inverse_max_diff_h: f64,
    pub cpu_chainmail_passes: u32,
    pub gpu_chainmail_passes: u32,
    /// The paper's global rule on the CPU from the same input (when the block schedule ran):
    /// its passes, time, GPU time over it, and its equilibrium against the block schedule's.
    pub global_cpu_passes: Option<u32>,
    pub global_cpu_ms: Option<f64>,
    pub chainmail_gpu_over_global_cpu: Option<f64>,
    pub global_max_diff_h: Option<f64>,
}

/// What ChainMail dispatched in one frame (the first timed one): global dispatches (passes),
/// local iterations over all blocks, rule applications, and the modelled bytes.
#[derive(Clone, Debug, Serialize)]
pub struct ChainMailDispatches {
    pub schedule: crate::reference::ChainMailSchedule,
    pub local_cap: u32,
    /// Invocations per 8³ block of the block pass (`Engine::chainmail_block_workgroup`).
    pub block_workgroup: u32,
    pub dispatches: u32,
    pub local_iterations: u64,
    /// Rule applications (awake elements ruled on), block schedule only.
    pub evaluated: u64,
    /// Elements read and written by the passes (each pass: its blocks' elements, or the region's).
    pub processed: u64,
    pub bytes_read: u64,
    pub bytes_written: u64,
}

/// Relaxation's schedule and what it dispatched in the first timed frame.
#[derive(Clone, Debug, Serialize)]
pub struct RelaxDispatches {
    pub schedule: crate::reference::relax::RelaxSchedule,
    /// Block schedule: red-black sweeps of a block per pass (at most).
    pub local_sweeps: u32,
    pub dispatches: u32,
    /// Block schedule: sweeps that ruled on an element, over the frame's blocks.
    pub local_iterations: u64,
    /// Block schedule: rule applications (elements relaxed, moved or not).
    pub evaluated: u64,
    /// Moves (an element that moves in two sweeps counts twice).
    pub moved: u64,
    pub processed: u64,
    pub bytes_read: u64,
    pub bytes_written: u64,
}

#[derive(Clone, Debug, Serialize)]
pub struct ProfileReport {
    pub provenance: Provenance,
    pub scene: String,
    pub grid: u32,
    pub storage: &'static str,
    /// Of the inverse grid.
    pub precision: Precision,
    pub viewport: [u32; 2],
    pub illumination: bool,
    pub mode: String,
    /// ChainMail's schedule and what it dispatched in the first timed frame.
    pub chainmail: ChainMailDispatches,
    /// Relaxation's schedule and what it dispatched in the first timed frame.
    pub relax: RelaxDispatches,
    pub warmup: u32,
    pub iterations: u32,
    pub copy: CopyBandwidth,
    pub stages: Vec<StageProfile>,
    /// The whole frame (sum of the stages) per timed iteration.
    pub frame_ms: Vec<f64>,
    pub cpu: CpuComparison,
    /// Host time recording command buffers per frame (median).
    pub host_recording_ms: HostRecording,
    /// What the last timed render did (samples, skips, rays stopped early).
    pub render_stats: crate::stages::render::RenderStats,
}

/// Host-side cost of recording a frame's command buffers, ms (medians over the timed frames).
#[derive(Clone, Debug, Serialize)]
pub struct HostRecording {
    /// Stages 1 to 4 (every batch of the pass loops, the checks, the inversion).
    pub deform: f64,
    pub render: f64,
}

impl ProfileBench {
    pub fn validate(&self) -> Result<()> {
        for (k, v, lo, hi) in [
            ("--grid", self.grid, 2, 512),
            ("--size", self.width, 16, 4096),
            ("--iterations", self.iterations, 1, 1000),
            ("--warmup", self.warmup, 1, 100),
            ("--copy-size", self.copy_size, 8, 512),
            ("--local-cap", self.local_cap.unwrap_or(2), 2, 4096),
        ] {
            if !(lo..=hi).contains(&v) {
                return Err(Error::input(k, format!("must lie in {lo}..={hi}, got {v}")));
            }
        }
        Ok(())
    }

    fn demo_options(&self) -> DemoOptions {
        DemoOptions {
            volume: self.volume.clone(),
            phantom_size: self.phantom_size,
            grid: self.grid,
            width: self.width,
            height: self.height,
            illumination: self.illumination,
            mode: self.mode,
            verify: true,
            progress: false,
            storage: self.storage,
            memory_budget: self.memory_budget,
            ..DemoOptions::default()
        }
    }

    /// The engine of the bench: the demo's scene with its first drag only and no idle relaxation.
    pub fn engine(&self, ctx: &Context) -> Result<Engine> {
        let o = self.demo_options();
        let mut scene = demo::scene_for(&o);
        scene.pipeline.relax_idle_max_passes = 0;
        scene.interactions.truncate(1);
        scene.grid.precision = Some(self.precision);
        scene.pipeline.chainmail_schedule = self.schedule;
        if let Some(cap) = self.local_cap {
            scene.pipeline.chainmail_local_cap = cap;
        }
        if let Some(r) = self.relax_schedule {
            scene.pipeline.relax_schedule = r;
        }
        scene.validate()?;
        scene.validate_for_device(ctx.info())?;
        let volume = match &o.volume {
            Some(p) if !scene.volume.source.starts_with("phantom:") => crate::volume::load_file(p)?,
            _ => scene.load_volume()?,
        };
        Engine::with_volume(ctx.clone(), scene, volume, true)
    }

    pub fn run(&self, ctx: &Context, mut progress: impl FnMut(&str)) -> Result<ProfileReport> {
        self.validate()?;
        progress("bandwidth of the copy kernel");
        // Timed five times now and twice after every timed frame, so that the stages' shares of
        // its bandwidth compare times of the same minutes (the median over all of them).
        let mut copy_kernel = copy::CopyKernel::new(ctx, self.copy_size)?;
        copy_kernel.time(ctx, 5)?;
        progress("building the scene");
        let mut engine = self.engine(ctx)?;
        engine.time_global_rule(true);
        let drag = engine.scene.interactions[0].clone();
        let settings = engine.scene.render.settings();
        let camera = engine.scene.camera;
        engine.prepare_render(settings.slab)?;
        let mut cpu = None;
        for w in 0..self.warmup {
            progress(&format!("warm-up {} of {}", w + 1, self.warmup));
            engine.reset()?;
            let f = engine.interact(&drag)?;
            engine.render(&camera, &settings)?;
            if w == 0 {
                cpu = Some(verify_first(&f)?);
                engine.set_verify(false);
            }
        }
        let mut frames = Vec::new();
        let mut render = Vec::new();
        let (mut rec_deform, mut rec_render) = (Vec::new(), Vec::new());
        for i in 0..self.iterations {
            progress(&format!("iteration {} of {}", i + 1, self.iterations));
            engine.reset()?;
            let r0 = ctx.recording_time();
            let f = engine.interact(&drag)?;
            let r1 = ctx.recording_time();
            let (_, ms) = engine.render(&camera, &settings)?;
            rec_deform.push((r1 - r0).as_secs_f64() * 1e3);
            rec_render.push((ctx.recording_time() - r1).as_secs_f64() * 1e3);
            render.push((ms, engine.renderer().last_slices, engine.renderer().last_stats.samples / 2));
            frames.push(f);
            copy_kernel.time(ctx, 2)?;
        }
        let copy = copy_kernel.bandwidth();
        drop(copy_kernel);
        let mut cpu = cpu.expect("one warm-up at least");
        // Elements one check visits: the grid, or the resident bricks' elements.
        let m = engine.memory()?;
        let checked = match m.forward.storage {
            "dense" => engine.geometry.len() as u64,
            _ => m.forward.bricks_resident as u64 * (m.forward.brick as u64).pow(3),
        };
        let bricked = m.forward.storage != "dense";
        let stages = stage_profiles(
            &frames,
            &render,
            checked,
            self,
            engine.scene.pipeline.relax_schedule,
            bricked,
            packed_materials(&engine),
            &copy,
        );
        cpu.chainmail_gpu_ms = stages[1].median_ms;
        cpu.chainmail_gpu_over_cpu = cpu.chainmail_gpu_ms / cpu.chainmail_cpu_ms.max(1e-9);
        cpu.chainmail_gpu_over_global_cpu = cpu.global_cpu_ms.map(|g| cpu.chainmail_gpu_ms / g.max(1e-9));
        let f0 = &frames[0];
        let (bytes_read, bytes_written) =
            chainmail_bytes(self.schedule, packed_materials(&engine), f0.chainmail_processed);
        let chainmail = ChainMailDispatches {
            schedule: self.schedule,
            local_cap: engine.scene.pipeline.chainmail_local_cap,
            block_workgroup: engine.chainmail_block_workgroup(),
            dispatches: f0.chainmail.passes,
            local_iterations: f0.chainmail.local_iterations_per_pass.iter().map(|&n| n as u64).sum(),
            evaluated: f0.chainmail.evaluated_total,
            processed: f0.chainmail_processed,
            bytes_read,
            bytes_written,
        };
        let relax_schedule = engine.scene.pipeline.relax_schedule;
        let (bytes_read, bytes_written) =
            relax_bytes(relax_schedule, bricked, packed_materials(&engine), f0.relax_processed, f0.relax.moved_total);
        let relax = RelaxDispatches {
            schedule: relax_schedule,
            local_sweeps: engine.scene.pipeline.relax().local_sweeps,
            dispatches: f0.relax.passes,
            local_iterations: f0.relax.local_iterations_per_pass.iter().map(|&n| n as u64).sum(),
            evaluated: f0.relax.evaluated_total,
            moved: f0.relax.moved_total,
            processed: f0.relax_processed,
            bytes_read,
            bytes_written,
        };
        cpu.relax_gpu_ms = stages[3].median_ms;
        cpu.invert_gpu_ms = stages[4].median_ms;
        let frame_ms = (0..frames.len())
            .map(|i| {
                let f = &frames[i];
                f.manipulation_gpu_ms
                    + f.chainmail_gpu_ms
                    + f.check_gpu_ms
                    + f.relax_gpu_ms
                    + f.invert_gpu_ms
                    + render[i].0
            })
            .collect();
        Ok(ProfileReport {
            provenance: Provenance::of(ctx),
            scene: engine.scene.volume.source.clone(),
            grid: self.grid,
            storage: if engine.forward.is_bricked() { "bricked" } else { "dense" },
            precision: self.precision,
            viewport: [self.width, self.height],
            illumination: self.illumination,
            mode: format!("{:?}", self.mode).to_lowercase(),
            warmup: self.warmup,
            iterations: self.iterations,
            copy,
            stages,
            frame_ms,
            cpu,
            host_recording_ms: HostRecording { deform: median(&mut rec_deform), render: median(&mut rec_render) },
            render_stats: engine.renderer().last_stats,
            chainmail,
            relax,
        })
    }
}

/// The first frame against the CPU references: the forward grid to 1e-5 h and the inverse to
/// 1e-5 h where both converged, else the bench stops.
fn verify_first(f: &FrameReport) -> Result<CpuComparison> {
    let v = f.verification.as_ref().ok_or_else(|| Error::Check("the warm-up frame was not verified".into()))?;
    if !(v.forward_max_diff_h <= 1e-5 && v.inverse_max_diff_h <= 1e-5) {
        return Err(Error::Check(format!(
            "bench: the GPU disagrees with the CPU references on the first frame (forward {:.3e} h, inverse {:.3e} h)",
            v.forward_max_diff_h, v.inverse_max_diff_h
        )));
    }
    Ok(CpuComparison {
        chainmail_gpu_ms: f.chainmail_gpu_ms,
        chainmail_cpu_ms: v.cpu_chainmail_ms,
        chainmail_gpu_over_cpu: 0.0,
        relax_gpu_ms: f.relax_gpu_ms,
        relax_cpu_ms: v.cpu_relax_ms,
        invert_gpu_ms: f.invert_gpu_ms,
        invert_cpu_ms: v.cpu_invert_ms,
        forward_max_diff_h: v.forward_max_diff_h,
        inverse_max_diff_h: v.inverse_max_diff_h,
        cpu_chainmail_passes: v.cpu_chainmail_passes,
        gpu_chainmail_passes: f.chainmail.passes,
        global_cpu_passes: v.cpu_global_rule.map(|g| g.passes),
        global_cpu_ms: v.cpu_global_rule.map(|g| g.ms),
        chainmail_gpu_over_global_cpu: None,
        global_max_diff_h: v.cpu_global_rule.map(|g| g.max_diff_h),
    })
}

/// ChainMail's modelled traffic per processed element. Global schedule: its texel and six
/// neighbours' (16 bytes each) and seven material indices read (`packed`, a dense grid's
/// materials packed per element: one 4-byte word), its texel written. Block
/// schedule (8³ blocks; processed = the elements of the blocks that ran): per block 512
/// elements and a 384-element halo read once (texel and material index, 17 bytes each), and at
/// most every element written (only those that moved in the pass or the one before are).
pub fn chainmail_bytes(schedule: crate::reference::ChainMailSchedule, packed: bool, processed: u64) -> (u64, u64) {
    let read = if packed { PACKED_READ_BYTES } else { PASS_READ_BYTES };
    match schedule {
        crate::reference::ChainMailSchedule::Global => (processed * read, processed * PASS_WRITE_BYTES),
        crate::reference::ChainMailSchedule::Block => (processed * 896 * 17 / 512, processed * PASS_WRITE_BYTES),
    }
}

/// Relaxation's modelled traffic, from the elements the passes processed (the region's, of both
/// colours, for the red-black passes; the blocks' for the block schedule) and the moves.
/// Jacobi: as the global ChainMail pass (its texel, six neighbours and seven material indices
/// read, its texel written). Red-black, dense (`relax.comp` RED_BLACK): the pass's colour, half
/// the processed elements, reads the same; the other colour is neither read nor written, and an
/// element that moved is written to both images. Red-black, bricked (the tiles) and blocks: per
/// 8³ block 512 elements and a 384-element halo read once (texel and material index, 17 bytes
/// each; for the tiles a lower bound, which counts the region's elements only), and the
/// elements that moved written to both images (for blocks an upper bound: an element that moved
/// in several sweeps is written once). `packed`: a dense grid's materials packed per element
/// (`MaterialNeighbours`), one word read in place of the seven indices (Jacobi and red-black).
pub fn relax_bytes(
    schedule: crate::reference::relax::RelaxSchedule,
    bricked: bool,
    packed: bool,
    processed: u64,
    moved: u64,
) -> (u64, u64) {
    use crate::reference::relax::RelaxSchedule;
    let written_twice = moved.min(processed) * 2 * PASS_WRITE_BYTES;
    let read = if packed && !bricked { PACKED_READ_BYTES } else { PASS_READ_BYTES };
    match schedule {
        RelaxSchedule::Jacobi => (processed * read, processed * PASS_WRITE_BYTES),
        RelaxSchedule::RedBlack if !bricked => (processed / 2 * read, written_twice),
        RelaxSchedule::RedBlack | RelaxSchedule::Block => (processed * 896 * 17 / 512, written_twice),
    }
}

/// Below this a stage's timestamps say little (lavapipe reported 0.02–1 ms for the same short
/// dispatch), so no bandwidth is derived from them.
pub const MIN_TIMED_MS: f64 = 1.0;

fn stage(
    name: &'static str,
    mut ms: Vec<f64>,
    passes: u64,
    elements: u64,
    read: u64,
    written: u64,
    copy: &CopyBandwidth,
) -> StageProfile {
    let (lo, hi) = ms.iter().fold((f64::INFINITY, 0.0f64), |(a, b), &x| (a.min(x), b.max(x)));
    let med = median(&mut ms);
    let moved = read + written;
    let gbps = (moved >= 1 << 16 && med >= MIN_TIMED_MS).then(|| moved as f64 / (med * 1e-3) / 1e9);
    StageProfile {
        stage: name,
        median_ms: med,
        min_ms: lo,
        max_ms: hi,
        passes,
        elements,
        bytes_read: read,
        bytes_written: written,
        gbps,
        copy_fraction: gbps.map(|g| g / copy.gbps),
    }
}

/// Whether the engine's dense kernels (relaxation, the global ChainMail pass) read packed
/// materials.
fn packed_materials(engine: &Engine) -> bool {
    engine.material_neighbours.as_ref().is_some_and(|n| n.packed)
}

fn stage_profiles(
    frames: &[FrameReport],
    render: &[(f64, u32, u64)],
    checked: u64,
    b: &ProfileBench,
    relax_schedule: crate::reference::relax::RelaxSchedule,
    bricked: bool,
    packed_materials: bool,
    copy: &CopyBandwidth,
) -> Vec<StageProfile> {
    let f = &frames[0];
    let col = |g: &dyn Fn(&FrameReport) -> f64| frames.iter().map(g).collect::<Vec<f64>>();
    let check_elements = 2 * checked;
    let inv = &f.inverse;
    let (relax_read, relax_written) =
        relax_bytes(relax_schedule, bricked, packed_materials, f.relax_processed, f.relax.moved_total);
    let slices = render[0].1 as u64;
    let fragments = if slices > 0 { render[0].2 } else { 0 };
    let frag_read = FRAGMENT_READ_BYTES - 8 * (16 - b.precision.inverse_texel_bytes())
        + if b.illumination { FRAGMENT_GRADIENT_BYTES } else { 0 };
    vec![
        stage("1 manipulation (pick + grab)", col(&|x| x.manipulation_gpu_ms), 1, 8, 0, 0, copy),
        stage(
            "2 ChainMail",
            col(&|x| x.chainmail_gpu_ms),
            f.chainmail.passes as u64,
            f.chainmail_processed,
            chainmail_bytes(b.schedule, packed_materials, f.chainmail_processed).0,
            chainmail_bytes(b.schedule, packed_materials, f.chainmail_processed).1,
            copy,
        ),
        stage(
            "constraint and fold checks",
            col(&|x| x.check_gpu_ms),
            2,
            check_elements,
            check_elements * CHECK_READ_BYTES,
            0,
            copy,
        ),
        stage(
            "3 relaxation",
            col(&|x| x.relax_gpu_ms),
            f.relax.passes as u64,
            f.relax_processed,
            relax_read,
            relax_written,
            copy,
        ),
        stage(
            "4 inversion",
            col(&|x| x.invert_gpu_ms),
            inv.iterations_max as u64,
            inv.evaluated as u64,
            inv.evaluated as u64 * b.precision.inverse_texel_bytes() + inv.iterations_total * INVERT_LOOKUP_BYTES,
            inv.evaluated as u64 * b.precision.inverse_texel_bytes(),
            copy,
        ),
        stage(
            "5 rendering",
            render.iter().map(|r| r.0).collect(),
            slices,
            fragments,
            fragments * (frag_read + FRAGMENT_BLEND_BYTES),
            fragments * FRAGMENT_BLEND_BYTES,
            copy,
        ),
    ]
}
