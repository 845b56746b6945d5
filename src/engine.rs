//! The engine: a scene's resources on one device and the stages that run on them, frame by
//! frame. A frame is one interaction: manipulation, ChainMail to equilibrium, `relax_steps`
//! relaxation passes, the constraint and fold check, and inversion. After the last interaction,
//! idle relaxation runs until the largest move is at most epsilon (an extra frame). With
//! `verify`, the CPU references run every frame beside the GPU.

use glam::{UVec3, Vec3};
use serde::Serialize;

use crate::device_settings::DeviceSettings;
use crate::error::{Error, Result};
use crate::grid::Material;
use crate::grid::{DisplacementField, ForwardGrid, GridGeometry, InverseGrid, ModelBox, Region, TissueCoefficients};
use crate::reference::invert::{InverseStats, InvertSettings};
use crate::reference::raymarch::PickHit;
use crate::reference::{self, PassReport, ViolationReport};
use crate::render::png::RgbaImage;
use crate::render::Camera;
use crate::scene::{Interaction, Scene};
use crate::stages::chainmail::ChainMailStage;
use crate::stages::check::ConstraintCheck;
use crate::stages::invert::InvertStage;
use crate::stages::manipulate::{self, Grab, GrabStage, Pins};
use crate::stages::relax::RelaxStage;
use crate::stages::render::{RenderMode, RenderSettings, Renderer};
use crate::stages::tissue::{self, TissueImage, VolumeImage};
use crate::vk::{Context, TimestampPool};
use crate::volume::transfer::OpticalTf;
use crate::volume::Volume;

/// Links violated by more than this (in units of h) mean the constraints do not all hold.
pub const VIOLATION_TOL_H: f32 = 1e-4;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FrameStatus {
    /// ChainMail stopped because no element moved, and every link held.
    Equilibrium,
    /// No element moved but links were still violated: pins that pull against each other.
    StuckWithViolations,
    /// The pass cap was reached while elements still moved.
    PassCap,
    /// Bricked: the pool ran out of slots, so the deformation could not reach where it had to,
    /// and the grab was undone: the grid keeps the state from before it.
    PoolFull,
    /// ChainMail left every link held but links were violated after relaxation: only the
    /// Jacobi schedule or unconstrained relaxation can do this.
    RelaxationViolations,
    /// One pinned set only, but the frame started from links an earlier frame left violated
    /// (conflicting pins whose un-held set has been released since, a Jacobi or unconstrained
    /// relaxation, a loaded field) and ChainMail's repair pass could not restore them all.
    InheritedViolations,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FrameKind {
    Grab,
    /// A mouse drag: collision pick, then a grab at the hit (or "no collision").
    Drag,
    /// Relaxation after the last interaction, until the largest move is at most epsilon.
    IdleRelaxation,
}

/// GPU against CPU references for one frame.
#[derive(Clone, Debug, Serialize)]
pub struct Verification {
    /// Largest forward-displacement difference after ChainMail and relaxation, in units of h.
    pub forward_max_diff_h: f64,
    /// Largest inverse-displacement difference over the elements both sides inverted to within
    /// the tolerance, in units of h. (Where the iteration diverges, its iterates are chaotic and
    /// are not compared; `inverse_converged_mismatch` counts disagreement on convergence.)
    pub inverse_max_diff_h: f64,
    /// Largest difference of the per-element inverse residual over the same elements, in h.
    pub residual_max_diff_h: f64,
    /// Elements that converged on one side only.
    pub inverse_converged_mismatch: u32,
    pub cpu_chainmail_passes: u32,
    pub cpu_relax_passes: u32,
    /// The CPU references' statistics of the same inversion.
    pub cpu_inverse: InverseStats,
    pub cpu_chainmail_ms: f64,
    pub cpu_relax_ms: f64,
    pub cpu_invert_ms: f64,
}

/// What a drag's collision pick found.
#[derive(Clone, Debug, Serialize)]
pub struct PickReport {
    pub from: [f32; 2],
    pub to: [f32; 2],
    /// False: the ray met no tissue (TF opacity above zero); nothing was grabbed.
    pub hit: bool,
    /// Distance from the eye to the hit, model units.
    pub t: f32,
    /// The hit in deformed (displayed) model space, and where that tissue rests.
    pub deformed: [f32; 3],
    pub rest: [f32; 3],
    pub gpu_ms: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct FrameReport {
    pub index: usize,
    pub kind: FrameKind,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pick: Option<PickReport>,
    /// GPU time of stage 1: the collision pick (drags) and the grab.
    pub manipulation_gpu_ms: f64,
    pub at: [f32; 3],
    #[serde(rename = "move")]
    pub mv: [f32; 3],
    pub pinned: Vec<[u32; 3]>,
    #[serde(flatten)]
    pub chainmail: PassReport,
    pub status: FrameStatus,
    /// Link violations right after ChainMail (they decide `status`).
    pub chainmail_violation: ViolationReport,
    pub batches: u32,
    pub chainmail_gpu_ms: f64,
    pub relax: PassReport,
    pub relax_gpu_ms: f64,
    /// Link violations and folds after relaxation.
    pub violation: ViolationReport,
    pub inverse: InverseStats,
    pub invert_gpu_ms: f64,
    /// GPU time of the constraint and fold checks (after ChainMail and after relaxation).
    pub check_gpu_ms: f64,
    /// Elements the ChainMail and relaxation passes processed (read, ruled on, written).
    pub chainmail_processed: u64,
    pub relax_processed: u64,
    /// Bricked: allocations the full pool refused during this frame (0 when dense). With
    /// refusals but no violated link the result stands; otherwise the grab was undone.
    pub bricks_refused: u32,
    /// The grab was undone for want of pool slots (status `pool_full`).
    pub rolled_back: bool,
    /// Bricked: inverse-grid brick requests the full inverse pool refused in this frame. Where
    /// they were refused the inverse reads as zero, so the rendering shows that tissue undeformed.
    pub inverse_bricks_refused: u32,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub verification: Option<Verification>,
}

/// One grid's memory: what is resident now and at peak against the dense grid of the same
/// dims. Dense grids are always fully resident.
#[derive(Clone, Debug, Serialize)]
pub struct GridMemory {
    pub storage: &'static str,
    /// Brick side (0 when dense).
    pub brick: u32,
    pub bricks_total: u32,
    pub bricks_capacity: u32,
    pub bricks_resident: u32,
    pub bricks_peak: u32,
    pub bricks_released: u32,
    pub bricks_refused: u32,
    /// Bytes of the resident elements' layers (all of them when dense).
    pub resident_bytes: u64,
    pub peak_bytes: u64,
    /// Bytes the dense grid of the same dims takes.
    pub dense_bytes: u64,
    /// Bytes allocated on the device (the pool at capacity, page table, bookkeeping).
    pub reserved_bytes: u64,
}

impl GridMemory {
    fn of(stats: Option<crate::grid::bricks::BrickStats>, dense_bytes: u64, bricks_total: u32) -> Self {
        match stats {
            None => Self {
                storage: "dense",
                brick: 0,
                bricks_total: 0,
                bricks_capacity: 0,
                bricks_resident: 0,
                bricks_peak: 0,
                bricks_released: 0,
                bricks_refused: 0,
                resident_bytes: dense_bytes,
                peak_bytes: dense_bytes,
                dense_bytes,
                reserved_bytes: dense_bytes,
            },
            Some(s) => Self {
                storage: "bricked",
                brick: s.brick,
                bricks_total,
                bricks_capacity: s.capacity,
                bricks_resident: s.resident,
                bricks_peak: s.peak,
                bricks_released: s.released,
                bricks_refused: s.refused,
                resident_bytes: s.resident_bytes,
                peak_bytes: s.peak_bytes,
                dense_bytes: s.dense_bytes,
                reserved_bytes: s.reserved_bytes,
            },
        }
    }

    /// Resident bytes as a fraction of dense.
    pub fn resident_fraction(&self) -> f64 {
        self.resident_bytes as f64 / self.dense_bytes.max(1) as f64
    }

    /// One line for the console.
    pub fn describe(&self, name: &str) -> String {
        let mib = |b: u64| b as f64 / 1048576.0;
        if self.storage == "dense" {
            return format!("{name}: dense, {:.2} MiB", mib(self.dense_bytes));
        }
        format!(
            "{name}: bricked {b}^3, {r} of {t} bricks resident (peak {p}, capacity {c}, released {rel}, refused {ref_}); \
             {rb:.2} MiB resident ({pct:.2}% of dense {db:.2} MiB), peak {pb:.2} MiB, {res:.2} MiB reserved",
            b = self.brick,
            r = self.bricks_resident,
            t = self.bricks_total,
            p = self.bricks_peak,
            c = self.bricks_capacity,
            rel = self.bricks_released,
            ref_ = self.bricks_refused,
            rb = mib(self.resident_bytes),
            pct = 100.0 * self.resident_fraction(),
            db = mib(self.dense_bytes),
            pb = mib(self.peak_bytes),
            res = mib(self.reserved_bytes),
        )
    }
}

/// Memory of both grids.
#[derive(Clone, Debug, Serialize)]
pub struct MemoryReport {
    pub forward: GridMemory,
    pub inverse: GridMemory,
}

pub struct Engine {
    pub ctx: Context,
    pub scene: Scene,
    pub materials: Vec<Material>,
    pub tf: OpticalTf,
    pub geometry: GridGeometry,
    pub volume_dims: UVec3,
    /// Voxel size of the volume in millimetres.
    pub volume_spacing: glam::DVec3,
    /// Where the volume sits in the world (LPS), for exports.
    pub volume_frame: crate::volume::Frame,
    pub tissue: TissueImage,
    pub forward: ForwardGrid,
    pub inverse: InverseGrid,
    pub volume_image: VolumeImage,
    renderer: Renderer,
    timer: TimestampPool,
    grab: GrabStage,
    chainmail: ChainMailStage,
    relax: RelaxStage,
    check: ConstraintCheck,
    invert: InvertStage,
    pins: Pins,
    /// Every element displaced so far lies inside (union of all ChainMail and relaxation regions).
    deformed: Region,
    /// The CPU references' state, when verifying.
    cpu: Option<CpuMirror>,
    frames: usize,
    /// The last frame's final constraint check (what the next idle frame starts from).
    last_violation: ViolationReport,
}

struct CpuMirror {
    field: DisplacementField,
    inverse: DisplacementField,
    coeff: TissueCoefficients,
    pass_counter: u32,
}

impl Engine {
    /// Validates the scene against the device and builds every resource.
    pub fn new(ctx: Context, scene: Scene, verify: bool) -> Result<Self> {
        scene.validate()?;
        scene.validate_for_device(ctx.info())?;
        let volume = scene.load_volume()?;
        Self::with_volume(ctx, scene, volume, verify)
    }

    pub fn with_volume(ctx: Context, mut scene: Scene, volume: Volume, verify: bool) -> Result<Self> {
        DeviceSettings::for_context(&ctx).apply(&mut scene);
        scene.validate()?;
        scene.validate_for_device(ctx.info())?;
        let model_box = volume.model_box()?;
        scene.validate_interactions(&model_box)?;
        let geometry = scene.geometry(model_box)?;
        let inverse_geometry = scene.inverse_geometry(model_box)?;
        let volume_image = VolumeImage::upload(&ctx, &volume)?;
        let mut forward = make_forward(&ctx, &scene, geometry)?;
        let (_, materials) = scene.transfer_functions()?;
        let tissue = tissue::compute(&ctx, &volume_image, volume.dims, &forward, &materials)?;
        forward.attach_tissue(&ctx, &tissue.index, &tissue.sampler, &tissue.table)?;
        let cpu = if verify {
            let means = reference::tissue::box_filter(&volume.data, volume.dims, geometry.dims);
            let coeff = TissueCoefficients::classify(&means, &materials);
            Some(CpuMirror::new(geometry, inverse_geometry, coeff))
        } else {
            None
        };
        let mut e = Self::assemble(ctx, scene, forward, inverse_geometry, volume.dims, volume_image, tissue, cpu)?;
        e.volume_spacing = volume.spacing;
        e.volume_frame = volume.frame;
        Ok(e)
    }

    /// An engine over given tissue coefficients (tests and synthetic materials): the volume is
    /// a single voxel and the coefficients (with their fixed flags) are uploaded directly.
    pub fn with_coefficients(
        ctx: Context,
        scene: Scene,
        model_box: ModelBox,
        coeff: TissueCoefficients,
        verify: bool,
    ) -> Result<Self> {
        let mut scene = scene;
        DeviceSettings::for_context(&ctx).apply(&mut scene);
        scene.validate()?;
        scene.validate_for_device(ctx.info())?;
        scene.validate_interactions(&model_box)?;
        let geometry = scene.geometry(model_box)?;
        let inverse_geometry = scene.inverse_geometry(model_box)?;
        if coeff.coeff.len() != geometry.len() {
            return Err(Error::Check(format!("{} coefficients for {} elements", coeff.coeff.len(), geometry.len())));
        }
        let dummy = Volume::new(UVec3::ONE, glam::DVec3::ONE, vec![0.0], "synthetic")?;
        let volume_image = VolumeImage::upload(&ctx, &dummy)?;
        let tissue = TissueImage::upload(&ctx, &geometry, &coeff)?;
        let mut forward = make_forward(&ctx, &scene, geometry)?;
        forward.attach_tissue(&ctx, &tissue.index, &tissue.sampler, &tissue.table)?;
        if !forward.is_bricked() {
            let mut rest = DisplacementField::at_rest(geometry);
            rest.set_fixed(&coeff.fixed);
            forward.upload(&ctx, &rest)?;
        }
        let cpu = verify.then(|| CpuMirror::new(geometry, inverse_geometry, coeff));
        Self::assemble(ctx, scene, forward, inverse_geometry, UVec3::ONE, volume_image, tissue, cpu)
    }

    /// Replaces the forward grid's state (both images), e.g. with a hand-made field. Pins are
    /// taken from the field's flags; the CPU mirror gets the same field.
    pub fn set_forward(&mut self, field: &DisplacementField) -> Result<()> {
        if field.geometry != self.geometry {
            return Err(Error::Check("field geometry differs from the engine's grid".into()));
        }
        self.forward.upload(&self.ctx, field)?;
        self.pins = Pins { pinned: field.pinned().into_iter().map(|e| (e, true)).collect() };
        self.deformed = Region { min: UVec3::ZERO, max: self.geometry.dims };
        if let Some(m) = &mut self.cpu {
            m.field = field.clone();
        }
        Ok(())
    }

    #[allow(clippy::too_many_arguments)]
    fn assemble(
        ctx: Context,
        scene: Scene,
        forward: ForwardGrid,
        inverse_geometry: GridGeometry,
        volume_dims: UVec3,
        volume_image: VolumeImage,
        tissue: TissueImage,
        cpu: Option<CpuMirror>,
    ) -> Result<Self> {
        let geometry = forward.geometry;
        let (tf, materials) = scene.transfer_functions()?;
        let p = &scene.pipeline;
        let mut inverse = if forward.is_bricked() {
            let brick = forward.pool.as_ref().map(|p| p.layout.brick).unwrap_or(8);
            let (_, cap) = scene.grid.capacities(brick);
            InverseGrid::new_bricked(&ctx, inverse_geometry, brick, cap, scene.grid.precision())
        } else {
            InverseGrid::new(&ctx, inverse_geometry, scene.grid.precision())
        }
        .map_err(|e| {
            let texel = scene.grid.precision().inverse_texel_bytes();
            grid_oom(e, "inverse grid", &scene, inverse_geometry.dims, texel)
        })?;
        let renderer = Renderer::new(&ctx, &tf, &inverse)?;
        let timer = TimestampPool::new(&ctx, "manipulation timestamps", 2)?;
        let grab = GrabStage::new(&ctx, &forward)?;
        let chainmail = ChainMailStage::new(&ctx, &forward, &tissue, p.max_passes)?;
        let relax = RelaxStage::new(&ctx, &forward, &tissue, p.relax_passes_per_frame().max(p.relax_idle_max_passes))?;
        let check = ConstraintCheck::new(&ctx, &forward, &tissue)?;
        inverse.attach(&ctx, &forward, check.result())?;
        let invert = InvertStage::new(&ctx, &forward, &inverse)?;
        Ok(Self {
            ctx,
            scene,
            materials,
            tf,
            geometry,
            volume_dims,
            volume_spacing: glam::DVec3::ONE,
            volume_frame: crate::volume::Frame::default(),
            tissue,
            forward,
            inverse,
            volume_image,
            renderer,
            timer,
            grab,
            chainmail,
            relax,
            check,
            invert,
            pins: Pins::default(),
            deformed: Region::EMPTY,
            cpu,
            frames: 0,
            last_violation: ViolationReport::default(),
        })
    }

    /// Runs every interaction of the scene, one frame each, then idle relaxation (if enabled).
    pub fn run_scene(&mut self) -> Result<Vec<FrameReport>> {
        let interactions = self.scene.interactions.clone();
        let mut frames = interactions.iter().map(|i| self.interact(i)).collect::<Result<Vec<_>>>()?;
        if self.scene.pipeline.relax_idle_max_passes > 0 && !frames.is_empty() {
            frames.push(self.idle_relaxation()?);
        }
        Ok(frames)
    }

    pub fn interact(&mut self, it: &Interaction) -> Result<FrameReport> {
        match *it {
            Interaction::Grab { at, mv, hold } => {
                self.grab(Grab { at: Vec3::from_array(at), mv: Vec3::from_array(mv), hold })
            }
            Interaction::Drag { from, to, hold } => {
                self.drag(glam::Vec2::from_array(from), glam::Vec2::from_array(to), hold)
            }
        }
    }

    /// The paper's manipulation: a ray from pixel `from` through the deformed volume (the
    /// scene's camera and viewport) finds the first tissue; the move to pixel `to` at that
    /// depth becomes a grab of the elements nearest where that tissue rests.
    pub fn drag(&mut self, from: glam::Vec2, to: glam::Vec2, hold: bool) -> Result<FrameReport> {
        let settings = self.scene.render.settings();
        let view = self.scene.camera.view(self.geometry.model_box.extent, settings.width, settings.height);
        let (hit, pick_ms) = self.pick(&view, &settings, from)?;
        let mut pick = PickReport {
            from: from.to_array(),
            to: to.to_array(),
            hit: hit.is_some(),
            t: 0.0,
            deformed: [0.0; 3],
            rest: [0.0; 3],
            gpu_ms: pick_ms,
        };
        let Some(hit) = hit else {
            let mut report = self.relax_and_invert(0)?;
            report.kind = FrameKind::Drag;
            report.pick = Some(pick);
            report.manipulation_gpu_ms = pick_ms;
            return Ok(report);
        };
        pick.t = hit.t;
        pick.deformed = hit.deformed.to_array();
        pick.rest = hit.rest.to_array();
        let target = view.at_depth(to, hit.deformed);
        let at = hit.rest.clamp(Vec3::ZERO, self.geometry.model_box.extent);
        let mut report = self.grab(Grab { at, mv: target - hit.deformed, hold })?;
        report.kind = FrameKind::Drag;
        report.manipulation_gpu_ms += pick_ms;
        report.pick = Some(pick);
        Ok(report)
    }

    /// The collision pick at `pixel` (the drag's start), marching at half the slab.
    pub fn pick(
        &mut self,
        view: &crate::render::camera::View,
        settings: &RenderSettings,
        pixel: glam::Vec2,
    ) -> Result<(Option<PickHit>, f64)> {
        self.renderer.pick(&self.ctx, &self.volume_image, &self.inverse, view, settings, pixel, settings.slab * 0.5)
    }

    /// Renders the deformed volume (stage 5) with `camera`; returns the image and GPU ms.
    pub fn render(&mut self, camera: &Camera, settings: &RenderSettings) -> Result<(RgbaImage, f64)> {
        let view = camera.view(self.geometry.model_box.extent, settings.width, settings.height);
        self.renderer.render(&self.ctx, &self.volume_image, &self.inverse, &view, settings)
    }

    /// Renders for display (no readback); the frame stays in [`Self::displayed`]. GPU ms.
    pub fn render_for_display(&mut self, camera: &Camera, settings: &RenderSettings) -> Result<f64> {
        let view = camera.view(self.geometry.model_box.extent, settings.width, settings.height);
        self.renderer.render_for_display(&self.ctx, &self.volume_image, &self.inverse, &view, settings)
    }

    /// The last rendered frame on the GPU (in TransferRead), for the presenter.
    pub fn displayed(&self, mode: RenderMode) -> Option<&crate::vk::Image> {
        self.renderer.displayed(mode)
    }

    /// Builds the pre-integration table for `slab` if needed; returns its GPU ms.
    pub fn prepare_render(&mut self, slab: f32) -> Result<f64> {
        self.renderer.ensure_table(&self.ctx, slab)
    }

    pub fn renderer(&self) -> &Renderer {
        &self.renderer
    }

    /// The deformed volume resampled on the volume's own grid (for export).
    pub fn resample_deformed(&mut self) -> Result<Vec<f32>> {
        self.renderer.resample(&self.ctx, &self.volume_image, &self.inverse)
    }

    /// Millimetres per model unit: the volume's longest physical axis.
    pub fn mm_per_model_unit(&self) -> f64 {
        (self.volume_dims.as_dvec3() * self.volume_spacing).max_element()
    }

    /// One frame: grab, ChainMail to equilibrium (or the cap), relaxation, check, inversion.
    pub fn grab(&mut self, g: Grab) -> Result<FrameReport> {
        let key = format!("interaction[{}]", self.frames);
        if !self.geometry.model_box.contains(g.at) {
            return Err(Error::input(&format!("{key}.at"), format!("grab point {} lies outside the model box", g.at)));
        }
        if !g.mv.is_finite() {
            return Err(Error::input(&format!("{key}.move"), format!("must be finite, got {}", g.mv)));
        }
        let pins_before = self.pins.clone();
        let entries = self.pins.entries_for(&self.geometry, &g);
        // Held pins of earlier grabs besides this grab's own: pins that can pull against each other.
        let own = self.geometry.nearest_eight(g.at);
        let several_sets = self.pins.pinned.iter().any(|(e, _)| !own.contains(e));
        let entering_violated = self.last_violation.violated_links > 0;
        self.forward.begin_frame(&self.ctx)?;
        let refused_before = self.forward.refused(&self.ctx)?;
        if self.forward.is_bricked() {
            // Each pin's brick, and those across the faces it touches, must be resident (per
            // pin: two pinned sets far apart do not ask for the bricks between them).
            let pins: Vec<UVec3> = self.pins.pinned.iter().map(|&(e, _)| e).collect();
            self.forward.make_resident_around(&self.ctx, &pins)?;
            let refused = self.forward.refused(&self.ctx)? - refused_before;
            if refused > 0 {
                // Not even the grabbed elements fit: nothing was grabbed.
                self.pins = pins_before;
                return self.pool_full_frame(g, refused, 0.0, PassReport::default(), 0, 0.0);
            }
        }
        let first_pass = self.chainmail.next_pass();
        let (forward, grab, timer) = (&self.forward, &self.grab, &self.timer);
        self.ctx.submit("stage 1: grab", |rec| {
            rec.reset_queries(timer, 0, 2);
            rec.write_timestamp(timer, 0);
            grab.record(rec, forward, &entries, g.mv, first_pass)?;
            rec.write_timestamp(timer, 1);
            Ok(())
        })?;
        let t = self.timer.ticks(2)?;
        let grab_ms = TimestampPool::ms_between(&t, 0, 1, self.ctx.info().timestamp_period_ns);
        let pinned = self.pins.elements();
        let mut initial = Region::EMPTY;
        for &e in &pinned {
            initial.include(e);
        }
        let mut initial = initial.grown(self.geometry.dims);
        let p = self.scene.pipeline.clone();
        let mut cm_settings = p.chainmail();
        if entering_violated {
            // Links an earlier frame left violated (pins that pulled against each other): rule on
            // every element they can touch again, so that a single grab does not inherit them.
            cm_settings.repair = true;
            initial = initial.union(&self.deformed.grown(self.geometry.dims));
        }
        let cm = self.chainmail.run(&self.ctx, &mut self.forward, initial, &cm_settings, p.batch)?;
        let cm_violation = self.check.run(&self.ctx, &self.forward, VIOLATION_TOL_H)?;
        let cm_check_ms = self.check.last_ms;
        let refused = self.forward.refused(&self.ctx)? - refused_before;
        if refused > 0 && (cm_violation.violated_links > 0 || !cm.report.converged) {
            // The full pool cut the deformation short: undo it, keep the earlier state.
            self.forward.restore(&self.ctx, first_pass)?;
            self.pins = pins_before;
            if let Some(m) = &mut self.cpu {
                m.pass_counter = self.chainmail.next_pass();
            }
            return self.pool_full_frame(g, refused, grab_ms, cm.report, cm.batches, cm.gpu_ms);
        }
        self.deformed = self.deformed.union(&region_of(&cm.report));
        let mut cpu_cm = None;
        if let Some(m) = &mut self.cpu {
            manipulate::apply_cpu(&mut m.field, &entries, g.mv);
            let t0 = std::time::Instant::now();
            let r = reference::parallel_chainmail_over(
                &mut m.field,
                &m.coeff.coeff,
                &cm_settings,
                &mut m.pass_counter,
                initial,
            );
            cpu_cm = Some((r.passes, t0.elapsed().as_secs_f64() * 1e3));
        }
        let mut report = self.finish_frame(
            FrameKind::Grab,
            p.relax_passes_per_frame(),
            cm.report,
            cm_violation,
            cm.batches,
            cm.gpu_ms,
            cpu_cm,
        )?;
        if report.status == FrameStatus::StuckWithViolations && !several_sets && entering_violated {
            report.status = FrameStatus::InheritedViolations;
        }
        report.at = g.at.to_array();
        report.mv = g.mv.to_array();
        report.manipulation_gpu_ms = grab_ms;
        report.bricks_refused += refused;
        report.check_gpu_ms += cm_check_ms;
        report.chainmail_processed = cm.processed_total;
        Ok(report)
    }

    /// The frame of a grab the full pool refused: the grid holds the state from before it; the
    /// check and the inversion run on that state (no relaxation).
    fn pool_full_frame(
        &mut self,
        g: Grab,
        refused: u32,
        grab_ms: f64,
        chainmail: PassReport,
        batches: u32,
        chainmail_gpu_ms: f64,
    ) -> Result<FrameReport> {
        let violation = self.check.run(&self.ctx, &self.forward, VIOLATION_TOL_H)?;
        let mut report =
            self.finish_frame(FrameKind::Grab, 0, chainmail, violation, batches, chainmail_gpu_ms, None)?;
        report.status = FrameStatus::PoolFull;
        report.rolled_back = true;
        report.bricks_refused = refused;
        report.at = g.at.to_array();
        report.mv = g.mv.to_array();
        report.manipulation_gpu_ms = grab_ms;
        Ok(report)
    }

    /// Relaxation until the largest move is at most epsilon (or the idle cap), then check and
    /// inversion: what happens while no interaction is pending.
    pub fn idle_relaxation(&mut self) -> Result<FrameReport> {
        self.relax_and_invert(self.scene.pipeline.relax_idle_max_passes)
    }

    /// A frame without interaction: up to `relax_passes` relaxation passes (0: none), then
    /// the constraint and fold check and the inversion.
    /// Its `chainmail_violation` is the state it started from (the last frame's final check), so
    /// links broken before it are reported as stuck, not as broken by this relaxation.
    pub fn relax_and_invert(&mut self, relax_passes: u32) -> Result<FrameReport> {
        let passes = relax_passes;
        self.forward.begin_frame(&self.ctx)?;
        let idle = PassReport { converged: true, ..Default::default() };
        let entering = self.last_violation;
        self.finish_frame(FrameKind::IdleRelaxation, passes, idle, entering, 0, 0.0, None)
    }

    #[allow(clippy::too_many_arguments)]
    fn finish_frame(
        &mut self,
        kind: FrameKind,
        relax_passes: u32,
        chainmail: PassReport,
        chainmail_violation: ViolationReport,
        batches: u32,
        chainmail_gpu_ms: f64,
        cpu_chainmail: Option<(u32, f64)>,
    ) -> Result<FrameReport> {
        let p = self.scene.pipeline.clone();
        let relax_initial = self.deformed.grown(self.geometry.dims);
        let refused_before = self.forward.refused(&self.ctx)?;
        let relax = if relax_passes > 0 && !relax_initial.is_empty() {
            self.relax.run(&self.ctx, &mut self.forward, relax_initial, &p.relax(), relax_passes, p.batch)?
        } else {
            Default::default()
        };
        self.deformed = self.deformed.union(&region_of(&relax.report));
        if relax_passes > 0 {
            // Bricks whose elements and neighbours all came back to rest give their slots back.
            self.forward.release_at_rest(&self.ctx, self.scene.grid.release_epsilon)?;
        }
        let bricks_refused = self.forward.refused(&self.ctx)? - refused_before;
        let violation = self.check.run(&self.ctx, &self.forward, VIOLATION_TOL_H)?;
        let inverse_refused_before = self.inverse.refused(&self.ctx)?;
        self.inverse.update_residency(&self.ctx, &self.forward, self.check.result())?;
        let inverse_bricks_refused = self.inverse.refused(&self.ctx)? - inverse_refused_before;
        let invert_settings = InvertSettings { half: self.inverse.is_half(), ..p.invert() };
        let inv = self.invert.run(&self.ctx, &self.forward, &self.inverse, &invert_settings)?;
        let status = if !chainmail.converged {
            FrameStatus::PassCap
        } else if chainmail_violation.violated_links > 0 {
            FrameStatus::StuckWithViolations
        } else if violation.violated_links > 0 {
            FrameStatus::RelaxationViolations
        } else {
            FrameStatus::Equilibrium
        };
        self.last_violation = violation;
        let verification = match &mut self.cpu {
            None => None,
            Some(m) => {
                let t0 = std::time::Instant::now();
                let cpu_relax = if relax_passes > 0 && !relax_initial.is_empty() {
                    reference::relax::relax(&mut m.field, &m.coeff.coeff, relax_initial, &p.relax(), relax_passes)
                } else {
                    PassReport::default()
                };
                let cpu_relax_ms = t0.elapsed().as_secs_f64() * 1e3;
                let t1 = std::time::Instant::now();
                let (inverse, cpu_inverse) =
                    reference::invert::invert(&m.field, self.inverse.geometry, Some(&m.inverse), &invert_settings);
                let cpu_invert_ms = t1.elapsed().as_secs_f64() * 1e3;
                m.inverse = inverse;
                let gpu_forward = self.forward.read(&self.ctx)?;
                let gpu_inverse = self.inverse.read(&self.ctx)?;
                let (cpu_chainmail_passes, cpu_chainmail_ms) = cpu_chainmail.unwrap_or((0, 0.0));
                let tol = p.invert_tol;
                let h = self.geometry.spacing().min_element() as f64;
                let (mut inv_diff, mut res_diff, mut mismatch) = (0.0f64, 0.0f64, 0u32);
                for (a, b) in gpu_inverse.texels.iter().zip(&m.inverse.texels) {
                    let (ca, cb) = (a[3] <= tol, b[3] <= tol);
                    if ca && cb {
                        let d = (0..3).map(|c| (a[c] as f64 - b[c] as f64).abs()).fold(0.0, f64::max);
                        inv_diff = inv_diff.max(d / h);
                        res_diff = res_diff.max((a[3] as f64 - b[3] as f64).abs());
                    } else if ca != cb {
                        mismatch += 1;
                    }
                }
                Some(Verification {
                    forward_max_diff_h: max_diff_h(&gpu_forward, &m.field),
                    inverse_max_diff_h: inv_diff,
                    residual_max_diff_h: res_diff,
                    inverse_converged_mismatch: mismatch,
                    cpu_chainmail_passes,
                    cpu_relax_passes: cpu_relax.passes,
                    cpu_inverse,
                    cpu_chainmail_ms,
                    cpu_relax_ms,
                    cpu_invert_ms,
                })
            }
        };
        let report = FrameReport {
            index: self.frames,
            kind,
            pick: None,
            manipulation_gpu_ms: 0.0,
            at: [0.0; 3],
            mv: [0.0; 3],
            pinned: self.pins.elements().iter().map(|e| e.to_array()).collect(),
            chainmail,
            status,
            chainmail_violation,
            batches,
            chainmail_gpu_ms,
            relax: relax.report,
            relax_gpu_ms: relax.gpu_ms,
            violation,
            inverse: inv.stats,
            invert_gpu_ms: inv.gpu_ms,
            check_gpu_ms: self.check.last_ms,
            chainmail_processed: 0,
            relax_processed: relax.processed_total,
            bricks_refused,
            rolled_back: false,
            inverse_bricks_refused,
            verification,
        };
        self.frames += 1;
        Ok(report)
    }

    pub fn read_forward(&self) -> Result<DisplacementField> {
        self.forward.read(&self.ctx)
    }

    pub fn read_inverse(&self) -> Result<DisplacementField> {
        self.inverse.read(&self.ctx)
    }

    pub fn read_tissue(&self) -> Result<TissueCoefficients> {
        self.tissue.read(&self.ctx)
    }

    /// The CPU reference's forward field, when verifying.
    pub fn cpu_field(&self) -> Option<&DisplacementField> {
        self.cpu.as_ref().map(|m| &m.field)
    }

    /// The CPU reference's inverse field, when verifying.
    pub fn cpu_inverse(&self) -> Option<&DisplacementField> {
        self.cpu.as_ref().map(|m| &m.inverse)
    }

    pub fn pinned(&self) -> Vec<UVec3> {
        self.pins.elements()
    }

    /// Switches the CPU references off (after a verified frame, so that timing runs alone).
    pub fn set_verify(&mut self, on: bool) {
        if !on {
            self.cpu = None;
        }
    }

    /// Back to rest: both grids at rest (fixed flags kept), no pins, no deformed region; the CPU
    /// mirror too. The pass numbers go on. (Benchmarks repeat the same frame from here.)
    pub fn reset(&mut self) -> Result<()> {
        let tissue = self.read_tissue()?;
        let mut rest = DisplacementField::at_rest(self.geometry);
        rest.set_fixed(&tissue.fixed);
        self.forward.upload(&self.ctx, &rest)?;
        self.inverse.clear(&self.ctx)?;
        self.pins = Pins::default();
        self.deformed = Region::EMPTY;
        self.last_violation = ViolationReport::default();
        if let Some(m) = &mut self.cpu {
            m.field = rest;
            m.inverse = DisplacementField::at_rest(self.inverse.geometry);
        }
        Ok(())
    }

    /// Tests only: every later ChainMail, relaxation and inversion run starts its 64-bit totals
    /// (moves, iterations) at `bias` instead of 0 and takes it off again, so that a test on a
    /// small grid crosses the 2^32 boundary the totals of a 512³ grid cross.
    #[doc(hidden)]
    pub fn set_total_bias(&mut self, bias: u64) {
        self.chainmail.set_total_bias(bias);
        self.relax.set_total_bias(bias);
        self.invert.set_iterations_bias(bias);
    }

    /// Both grids' memory now (one small read-back each when bricked).
    pub fn memory(&mut self) -> Result<MemoryReport> {
        let total =
            |p: &Option<crate::grid::bricks::BrickPool>| p.as_ref().map(|p| p.layout.brick_count()).unwrap_or(0);
        let (ft, it) = (total(&self.forward.pool), total(&self.inverse.pool));
        let forward = GridMemory::of(self.forward.brick_stats(&self.ctx)?, self.forward.dense_bytes(), ft);
        let inverse = GridMemory::of(self.inverse.brick_stats(&self.ctx)?, self.inverse.dense_bytes(), it);
        Ok(MemoryReport { forward, inverse })
    }
}

impl CpuMirror {
    fn new(geometry: GridGeometry, inverse: GridGeometry, coeff: TissueCoefficients) -> Self {
        let mut field = DisplacementField::at_rest(geometry);
        field.set_fixed(&coeff.fixed);
        Self { field, inverse: DisplacementField::at_rest(inverse), coeff, pass_counter: 1 }
    }
}

fn region_of(r: &PassReport) -> Region {
    Region { min: r.region[0].into(), max: r.region[1].into() }
}

/// Largest per-component displacement difference in units of the smallest rest spacing.
pub fn max_diff_h(a: &DisplacementField, b: &DisplacementField) -> f64 {
    max_diff_h_with(a, b, a.geometry.spacing().min_element())
}

/// Largest per-component displacement difference in units of `h`.
pub fn max_diff_h_with(a: &DisplacementField, b: &DisplacementField, h: f32) -> f64 {
    a.texels
        .iter()
        .zip(&b.texels)
        .map(|(x, y)| (0..3).map(|c| (x[c] as f64 - y[c] as f64).abs()).fold(0.0, f64::max))
        .fold(0.0, f64::max)
        / h as f64
}

/// The forward grid the scene asks for: dense, or bricked with the budget's capacity.
fn make_forward(ctx: &Context, scene: &Scene, geometry: GridGeometry) -> Result<ForwardGrid> {
    let made = if scene.grid.bricked() {
        let brick = scene.grid.brick_for(ctx.info());
        let (cap, _) = scene.grid.capacities(brick);
        ForwardGrid::new_bricked(ctx, geometry, brick, cap)
    } else {
        ForwardGrid::new(ctx, geometry)
    };
    // Dense: A, B and the deformation start, RGBA32F each.
    made.map_err(|e| grid_oom(e, "forward grid", scene, geometry.dims, 48))
}

/// Turns an out-of-memory error while making a grid into one that names the grid, its size
/// and what would fit: a grid of half the resolution, or bricks (or a smaller budget).
fn grid_oom(e: Error, grid: &str, scene: &Scene, dims: UVec3, bytes_per_element: u64) -> Error {
    let what = match e {
        Error::OutOfDeviceMemory { what, .. } => what,
        e => return e,
    };
    let n = |d: UVec3| d.x as u64 * d.y as u64 * d.z as u64;
    let mib = |b: u64| b as f64 / 1048576.0;
    let dense = n(dims) * bytes_per_element;
    let half = (dims / 2).max(UVec3::ONE);
    let half_mib = mib(n(half) * bytes_per_element);
    let (storage, advice) = if scene.grid.bricked() {
        let budget = scene.grid.budget_mib();
        (
            format!("bricked, pool budget {budget:.0} MiB"),
            format!(
                "lower `grid.memory_budget` (--memory-budget) below {budget:.0} MiB, or use a {}x{}x{} grid",
                half.x, half.y, half.z
            ),
        )
    } else {
        (
            "dense".to_string(),
            format!(
                "a {}x{}x{} grid needs {half_mib:.1} MiB; or `grid.storage = \"bricked\"` (--storage bricked) keeps \
                 memory only for the bricks the deformation reaches",
                half.x, half.y, half.z
            ),
        )
    };
    Error::GridOutOfMemory {
        grid: grid.to_string(),
        dims: format!("{}x{}x{} elements", dims.x, dims.y, dims.z),
        storage,
        mib: mib(dense),
        what,
        advice,
    }
}
