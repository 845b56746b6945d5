//! The engine: a scene's resources on one device and the stages that run on them, frame by
//! frame. A frame is one interaction: manipulation, ChainMail to equilibrium, `relax_steps`
//! relaxation passes, the constraint and fold check, and inversion. After the last interaction,
//! idle relaxation runs until the largest move is at most epsilon (an extra frame). With
//! `verify`, the CPU references run every frame beside the GPU.

use glam::{UVec3, Vec3};

mod frame;
mod report;
mod verify;

pub use report::*;
use verify::CpuMirror;
pub use verify::{max_diff_h, max_diff_h_with};

use crate::device_settings::DeviceSettings;
use crate::error::{Error, Result};
use crate::grid::Material;
use crate::grid::{DisplacementField, ForwardGrid, GridGeometry, InverseGrid, ModelBox, Region, TissueCoefficients};
use crate::reference::invert::InvertSettings;
use crate::reference::raymarch::PickHit;
use crate::reference::relax::RelaxSettings;
use crate::reference::{self, ChainMailSchedule, ChainMailSettings, PassReport, ViolationReport};
use crate::render::png::RgbaImage;
use crate::render::Camera;
use crate::scene::{Interaction, Scene};
use crate::stages::chainmail::ChainMailStage;
use crate::stages::check::ConstraintCheck;
use crate::stages::invert::InvertStage;
use crate::stages::manipulate::{self, Grab, GrabStage, Pins};
use crate::stages::relax::RelaxStage;
use crate::stages::render::{RenderMode, RenderSettings, Renderer};
use crate::stages::tissue::{self, MaterialNeighbours, TissueImage, VolumeImage};
use crate::vk::{Context, TimestampPool};
use crate::volume::transfer::OpticalTf;
use crate::volume::Volume;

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
    /// The preset fitted to the volume (`auto`, `mri-head`), with why it was chosen.
    pub preset: Option<crate::volume::preset::PresetChoice>,
    pub tissue: TissueImage,
    /// Dense grids: each element's material and its neighbours' in one texel (read by
    /// relaxation and the global ChainMail pass).
    pub material_neighbours: Option<MaterialNeighbours>,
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
    /// Wall time of pool growth since the last frame report took it, ms.
    growth_ms: f64,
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
        let preset = scene.resolve_preset(&volume)?;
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
        forward.attach_tissue(&ctx, &tissue.sources(&volume_image, forward.is_bricked()))?;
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
        e.preset = preset;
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
        if scene.preset_is_fitted() {
            return Err(Error::input(
                "transfer_function.preset",
                "`auto` and `mri-head` are fitted to a volume; an engine over given coefficients has none",
            ));
        }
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
        forward.attach_tissue(&ctx, &tissue.sources(&volume_image, forward.is_bricked()))?;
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
        // NaN never reaches the kernels: GLSL's min/max (the ChainMail and relaxation boxes)
        // are undefined on NaN, so an uploaded field is the one place it is refused.
        if let Some(i) = field.texels.iter().position(|t| !t[..3].iter().all(|v| v.is_finite())) {
            let t = field.texels[i];
            return Err(Error::input(
                "forward field",
                format!(
                    "element {} has displacement ({}, {}, {}): every component must be finite",
                    field.geometry.coord(i),
                    t[0],
                    t[1],
                    t[2]
                ),
            ));
        }
        // Bricked: the field replaces the whole state, so every brick is released first, and the
        // pool grows (up to its budget) until the field's bricks fit.
        if let Some(pool) = self.forward.pool() {
            pool.reset(&self.ctx)?;
        }
        let needed = self.forward.bricks_needed(field).len() as u32;
        while self.forward.pool().is_some_and(|p| p.layout.capacity < needed) && self.grow_forward()? {}
        self.forward.upload(&self.ctx, field)?;
        self.pins = Pins { pinned: field.pinned().into_iter().map(|e| (e, true)).collect() };
        self.deformed = Region { min: UVec3::ZERO, max: self.geometry.dims };
        if let Some(m) = &mut self.cpu {
            m.field = field.clone();
        }
        Ok(())
    }

    /// Tests only: after [`Self::set_forward`] (which marks the whole grid deformed), the
    /// deformed region, as grabs would have left it: the next frame's relaxation starts from it
    /// grown by one element. So a test can run relaxation over a region that starts where a
    /// grab's would, for example at an odd x.
    #[doc(hidden)]
    pub fn set_deformed_region(&mut self, region: Region) -> Result<()> {
        if region.is_empty() || region.max.cmpgt(self.geometry.dims).any() {
            return Err(Error::Check(format!(
                "deformed region {region:?} is empty or leaves the grid of {}",
                self.geometry.dims
            )));
        }
        self.deformed = region;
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
            let brick = forward.pool().map(|p| p.layout.brick).unwrap_or(8);
            let (_, cap) = scene.grid.capacities(brick);
            InverseGrid::new_bricked(
                &ctx,
                inverse_geometry,
                brick,
                (cap, scene.grid.pool_chunk),
                scene.grid.precision(),
            )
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
        let tissue_bound = tissue.bound(&forward, &volume_image);
        let load = crate::stages::chainmail::BlockLoad {
            local_cap: p.chainmail_local_cap,
            materials: tissue.materials.len() as u32,
            lazy_cell: tissue.lazy.then(|| crate::stages::tissue::SumPlan::new(geometry.dims, volume_dims).max_cell),
        };
        let material_neighbours =
            if forward.is_bricked() { None } else { Some(MaterialNeighbours::new(&ctx, &tissue, geometry.dims)?) };
        let chainmail =
            ChainMailStage::new(&ctx, &forward, &tissue_bound, material_neighbours.as_ref(), p.max_passes, &load)?;
        let relax_cap = p.relax_passes_per_frame().max(p.relax_idle_max_passes);
        let relax = RelaxStage::new(&ctx, &forward, &tissue_bound, material_neighbours.as_ref(), relax_cap)?;
        let check = ConstraintCheck::new(&ctx, &forward, &tissue_bound)?;
        drop(tissue_bound);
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
            preset: None,
            tissue,
            material_neighbours,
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
            growth_ms: 0.0,
        })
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

    pub fn read_forward(&self) -> Result<DisplacementField> {
        self.forward.read(&self.ctx)
    }

    pub fn read_inverse(&self) -> Result<DisplacementField> {
        self.inverse.read(&self.ctx)
    }

    /// Invocations per 8³ block of the block ChainMail pass: the context's, or more where this
    /// scene's loops need them under lavapipe's loop cap (`stages::chainmail::fit_block_workgroup`).
    pub fn chainmail_block_workgroup(&self) -> u32 {
        self.chainmail.block_workgroup()
    }

    /// Every element's coefficients. A bricked grid, classified brick by brick as its bricks
    /// become resident, is classified whole for this (on demand, `tissue.comp`).
    pub fn read_tissue(&self) -> Result<TissueCoefficients> {
        self.tissue.read(&self.ctx, &self.volume_image, &self.forward)
    }

    /// Bricked: each resident element and its material as the material atlas holds it (what
    /// the kernels use); None when dense.
    pub fn read_resident_materials(&self) -> Result<Option<Vec<(UVec3, u32)>>> {
        self.forward.read_resident_materials(&self.ctx)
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

    /// Benchmarks: with the CPU references on, also run and time the paper's global ChainMail
    /// rule beside a block-scheduled one (`Verification::cpu_global_rule`).
    pub fn time_global_rule(&mut self, on: bool) {
        if let Some(m) = &mut self.cpu {
            m.time_global_rule = on;
        }
    }

    /// Switches the CPU references off (after a verified frame, so that timing runs alone).
    pub fn set_verify(&mut self, on: bool) {
        if !on {
            self.cpu = None;
        }
    }

    /// Back to rest: both grids at rest (fixed flags kept), no pins, no deformed region; the CPU
    /// mirror too. The pass numbers go on. (Benchmarks repeat the same frame from here.)
    /// Bricked: every brick is released (a brick made resident again starts at rest with its
    /// fixed flags, `brick_init.comp`), so nothing of the grid's size is read or written.
    pub fn reset(&mut self) -> Result<()> {
        if let Some(pool) = self.forward.pool() {
            pool.reset(&self.ctx)?;
        } else {
            let tissue = self.read_tissue()?;
            let mut rest = DisplacementField::at_rest(self.geometry);
            rest.set_fixed(&tissue.fixed);
            self.forward.upload(&self.ctx, &rest)?;
        }
        self.inverse.clear(&self.ctx)?;
        self.pins = Pins::default();
        self.deformed = Region::EMPTY;
        self.last_violation = ViolationReport::default();
        if let Some(m) = &mut self.cpu {
            let mut rest = DisplacementField::at_rest(self.geometry);
            rest.set_fixed(&m.coeff.fixed);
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

    /// Bricked: grows the forward pool by one step and makes every set over its atlases again.
    /// False when dense or at the budget.
    fn grow_forward(&mut self) -> Result<bool> {
        let t0 = std::time::Instant::now();
        let sources = self.tissue.sources(&self.volume_image, true);
        if !self.forward.grow(&self.ctx, &sources)? {
            return Ok(false);
        }
        let tissue = self.tissue.bound(&self.forward, &self.volume_image);
        self.grab.rebind(&self.ctx, &self.forward)?;
        self.chainmail.rebind(&self.ctx, &self.forward, &tissue, self.material_neighbours.as_ref())?;
        self.relax.rebind(&self.ctx, &self.forward, &tissue, self.material_neighbours.as_ref())?;
        self.check.rebind(&self.ctx, &self.forward, &tissue)?;
        self.invert.rebind(&self.ctx, &self.forward, &self.inverse)?;
        self.growth_ms += t0.elapsed().as_secs_f64() * 1e3;
        Ok(true)
    }

    /// Bricked: grows the inverse pool by one step and makes the inversion's sets again (the
    /// renderer's follow the atlas by id). False when dense or at the budget.
    fn grow_inverse(&mut self) -> Result<bool> {
        let t0 = std::time::Instant::now();
        if !self.inverse.grow(&self.ctx)? {
            return Ok(false);
        }
        self.invert.rebind(&self.ctx, &self.forward, &self.inverse)?;
        self.growth_ms += t0.elapsed().as_secs_f64() * 1e3;
        Ok(true)
    }

    /// Both grids' memory now (one small read-back each when bricked).
    pub fn memory(&mut self) -> Result<MemoryReport> {
        let total = |p: Option<&crate::grid::bricks::BrickPool>| p.map(|p| p.layout.brick_count()).unwrap_or(0);
        let (ft, it) = (total(self.forward.pool()), total(self.inverse.pool()));
        let forward = GridMemory::of(self.forward.brick_stats(&self.ctx)?, self.forward.dense_bytes(), ft);
        let inverse = GridMemory::of(self.inverse.brick_stats(&self.ctx)?, self.inverse.dense_bytes(), it);
        Ok(MemoryReport { forward, inverse })
    }
}

/// The forward grid the scene asks for: dense, or bricked with the budget's capacity.
fn make_forward(ctx: &Context, scene: &Scene, geometry: GridGeometry) -> Result<ForwardGrid> {
    let made = if scene.grid.bricked() {
        let brick = scene.grid.brick_for(ctx.info());
        let (cap, _) = scene.grid.capacities(brick);
        ForwardGrid::new_bricked(ctx, geometry, brick, cap, scene.grid.pool_chunk)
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
