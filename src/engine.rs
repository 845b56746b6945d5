//! The engine: a scene's resources on one device and the stages that run on them, frame by
//! frame. A frame is one interaction: manipulation, then ChainMail to equilibrium, then the
//! constraint check. With `verify`, the CPU reference runs the same frame beside it.

use glam::{UVec3, Vec3};
use serde::Serialize;

use crate::error::{Error, Result};
use crate::grid::{DisplacementField, ForwardGrid, GridGeometry, ModelBox, Region, TissueCoefficients};
use crate::reference::{self, ChainMailReport, ViolationReport};
use crate::scene::{Interaction, InteractionKind, Scene};
use crate::stages::chainmail::ChainMailStage;
use crate::stages::check::ConstraintCheck;
use crate::stages::manipulate::{self, Grab, GrabStage, Pins};
use crate::stages::tissue::{self, TissueImage, VolumeImage};
use crate::vk::Context;
use crate::volume::Volume;

/// Links violated by more than this (in units of h) mean the constraints do not all hold.
pub const VIOLATION_TOL_H: f32 = 1e-4;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FrameStatus {
    /// No element moved and every link holds.
    Equilibrium,
    /// No element moved but links are still violated: pins that pull against each other.
    StuckWithViolations,
    /// The pass cap was reached while elements still moved.
    PassCap,
}

/// GPU against CPU reference for one frame.
#[derive(Clone, Debug, Serialize)]
pub struct Verification {
    /// Largest displacement difference, in units of the smallest h.
    pub max_diff_h: f64,
    pub cpu_passes: u32,
    pub gpu_passes: u32,
    pub cpu_ms: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct FrameReport {
    pub index: usize,
    pub at: [f32; 3],
    #[serde(rename = "move")]
    pub mv: [f32; 3],
    pub pinned: Vec<[u32; 3]>,
    #[serde(flatten)]
    pub chainmail: ChainMailReport,
    pub status: FrameStatus,
    pub batches: u32,
    pub chainmail_gpu_ms: f64,
    pub violation: ViolationReport,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub verification: Option<Verification>,
}

pub struct Engine {
    pub ctx: Context,
    pub scene: Scene,
    pub geometry: GridGeometry,
    pub volume_dims: UVec3,
    pub tissue: TissueImage,
    pub forward: ForwardGrid,
    _volume: VolumeImage,
    grab: GrabStage,
    chainmail: ChainMailStage,
    check: ConstraintCheck,
    pins: Pins,
    /// The CPU reference's state, when verifying.
    cpu: Option<CpuMirror>,
    frames: usize,
}

struct CpuMirror {
    field: DisplacementField,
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

    pub fn with_volume(ctx: Context, scene: Scene, volume: Volume, verify: bool) -> Result<Self> {
        scene.validate()?;
        scene.validate_for_device(ctx.info())?;
        let model_box = volume.model_box()?;
        scene.validate_interactions(&model_box)?;
        let geometry = scene.geometry(model_box)?;
        let volume_image = VolumeImage::upload(&ctx, &volume)?;
        let tissue = tissue::compute(&ctx, &volume_image, volume.dims, &geometry, &scene.materials)?;
        let cpu = if verify {
            let means = reference::tissue::box_filter(&volume.data, volume.dims, geometry.dims);
            let coeff = TissueCoefficients::classify(&means, &scene.materials);
            Some(CpuMirror { field: DisplacementField::at_rest(geometry), coeff, pass_counter: 1 })
        } else {
            None
        };
        Self::assemble(ctx, scene, geometry, volume.dims, volume_image, tissue, cpu)
    }

    /// An engine over given tissue coefficients (tests and synthetic materials): the volume is
    /// a single voxel and the coefficients are uploaded directly.
    pub fn with_coefficients(
        ctx: Context,
        scene: Scene,
        model_box: ModelBox,
        coeff: TissueCoefficients,
        verify: bool,
    ) -> Result<Self> {
        scene.validate_for_device(ctx.info())?;
        scene.validate_interactions(&model_box)?;
        let geometry = scene.geometry(model_box)?;
        if coeff.coeff.len() != geometry.len() {
            return Err(Error::Check(format!("{} coefficients for {} elements", coeff.coeff.len(), geometry.len())));
        }
        let dummy = Volume::new(UVec3::ONE, glam::DVec3::ONE, vec![0.0], "synthetic")?;
        let volume_image = VolumeImage::upload(&ctx, &dummy)?;
        let tissue = TissueImage::upload(&ctx, &geometry, &coeff)?;
        let cpu = verify.then(|| CpuMirror { field: DisplacementField::at_rest(geometry), coeff, pass_counter: 1 });
        Self::assemble(ctx, scene, geometry, UVec3::ONE, volume_image, tissue, cpu)
    }

    fn assemble(
        ctx: Context,
        scene: Scene,
        geometry: GridGeometry,
        volume_dims: UVec3,
        volume_image: VolumeImage,
        tissue: TissueImage,
        cpu: Option<CpuMirror>,
    ) -> Result<Self> {
        let forward = ForwardGrid::new(&ctx, geometry)?;
        let grab = GrabStage::new(&ctx, &forward)?;
        let chainmail = ChainMailStage::new(&ctx, &forward, &tissue, scene.pipeline.max_passes)?;
        let check = ConstraintCheck::new(&ctx, &forward, &tissue)?;
        Ok(Self {
            ctx,
            scene,
            geometry,
            volume_dims,
            tissue,
            forward,
            _volume: volume_image,
            grab,
            chainmail,
            check,
            pins: Pins::default(),
            cpu,
            frames: 0,
        })
    }

    /// Runs every interaction of the scene, one frame each.
    pub fn run_scene(&mut self) -> Result<Vec<FrameReport>> {
        let interactions = self.scene.interactions.clone();
        interactions.iter().map(|i| self.interact(i)).collect()
    }

    pub fn interact(&mut self, it: &Interaction) -> Result<FrameReport> {
        match it.kind {
            InteractionKind::Grab => {
                self.grab(Grab { at: Vec3::from_array(it.at), mv: Vec3::from_array(it.mv), hold: it.hold })
            }
        }
    }

    /// One frame: grab, ChainMail to equilibrium (or the cap), constraint check.
    pub fn grab(&mut self, g: Grab) -> Result<FrameReport> {
        let key = format!("interaction[{}]", self.frames);
        if !self.geometry.model_box.contains(g.at) {
            return Err(Error::input(&format!("{key}.at"), format!("grab point {} lies outside the model box", g.at)));
        }
        if !g.mv.is_finite() {
            return Err(Error::input(&format!("{key}.move"), format!("must be finite, got {}", g.mv)));
        }
        let entries = self.pins.entries_for(&self.geometry, &g);
        let forward = &self.forward;
        let grab = &self.grab;
        self.ctx.submit("stage 1: grab", |rec| grab.record(rec, forward, &entries, g.mv))?;
        let pinned = self.pins.elements();
        let mut initial = Region::EMPTY;
        for &e in &pinned {
            initial.include(e);
        }
        let initial = initial.grown(self.geometry.dims);
        let settings = self.scene.pipeline.chainmail();
        let gpu = self.chainmail.run(&self.ctx, &mut self.forward, initial, &settings, self.scene.pipeline.batch)?;
        let violation = self.check.run(&self.ctx, &self.forward, &self.tissue, VIOLATION_TOL_H)?;
        let status = if !gpu.report.converged {
            FrameStatus::PassCap
        } else if violation.violated_links > 0 {
            FrameStatus::StuckWithViolations
        } else {
            FrameStatus::Equilibrium
        };
        let verification = match &mut self.cpu {
            None => None,
            Some(m) => {
                manipulate::apply_cpu(&mut m.field, &entries, g.mv);
                let t0 = std::time::Instant::now();
                let cpu = reference::parallel_chainmail(&mut m.field, &m.coeff.coeff, &settings, &mut m.pass_counter);
                let cpu_ms = t0.elapsed().as_secs_f64() * 1e3;
                let gpu_field = self.forward.read(&self.ctx)?;
                Some(Verification {
                    max_diff_h: max_diff_h(&gpu_field, &m.field),
                    cpu_passes: cpu.passes,
                    gpu_passes: gpu.report.passes,
                    cpu_ms,
                })
            }
        };
        let report = FrameReport {
            index: self.frames,
            at: g.at.to_array(),
            mv: g.mv.to_array(),
            pinned: pinned.iter().map(|e| e.to_array()).collect(),
            chainmail: gpu.report,
            status,
            batches: gpu.batches,
            chainmail_gpu_ms: gpu.gpu_ms,
            violation,
            verification,
        };
        self.frames += 1;
        Ok(report)
    }

    pub fn read_forward(&self) -> Result<DisplacementField> {
        self.forward.read(&self.ctx)
    }

    pub fn read_tissue(&self) -> Result<TissueCoefficients> {
        self.tissue.read(&self.ctx)
    }

    /// The CPU reference's field, when verifying.
    pub fn cpu_field(&self) -> Option<&DisplacementField> {
        self.cpu.as_ref().map(|m| &m.field)
    }

    pub fn pinned(&self) -> Vec<UVec3> {
        self.pins.elements()
    }
}

/// Largest per-component displacement difference in units of the smallest rest spacing.
pub fn max_diff_h(a: &DisplacementField, b: &DisplacementField) -> f64 {
    let h = a.geometry.spacing().min_element() as f64;
    a.texels
        .iter()
        .zip(&b.texels)
        .map(|(x, y)| (0..3).map(|c| (x[c] as f64 - y[c] as f64).abs()).fold(0.0, f64::max))
        .fold(0.0, f64::max)
        / h
}
