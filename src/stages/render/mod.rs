//! Stage 5, rendering (`slice.vert` + `slice.frag`, `raycast.comp`), the pre-integration table
//! (`preintegrate.comp`) and the drag's collision pick (`pick.comp`). All read the volume
//! through the inverse grid: one trilinear lookup added to the texture coordinate.
//!
//! CPU references: `reference::raymarch` (ray casting and picking), `reference::preintegrate`.

use bytemuck::{Pod, Zeroable};
use glam::{Mat4, Vec2, Vec3};

use crate::error::{Error, Result};
use crate::grid::InverseGrid;
use crate::reference::occupancy::{block_dims, block_side, zero_runs};
use crate::reference::raymarch::{PickHit, AMBIENT, DIFFUSE, OPAQUE, SHININESS, SPECULAR};
use crate::render::camera::View;
use crate::render::png::RgbaImage;
use crate::render::slices::{slice_planes, slice_triangles, slice_triangles_clipped};
use crate::shaders;
use crate::stages::tissue::VolumeImage;
use crate::vk::{
    vk, Access, Blend, Bound, Buffer, ComputePipeline, Context, DescriptorSet, Dim, GraphicsPipeline, Image,
    MemoryLocation, Named, Sampler, SetCache, TimestampPool,
};
use crate::volume::transfer::{OpticalTf, OPACITY_UNIT_LENGTH};

mod occupancy;
mod pick;
mod settings;
pub use occupancy::{cells_to_draw, slice_boxes, RenderStats};
mod table;
use pick::PickResult;
pub use settings::*;
mod resample;

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    view_proj: [[f32; 4]; 4],
    inv_view_proj: [[f32; 4]; 4],
    eye: [f32; 4],
    forward: [f32; 4],
    grad_step: [f32; 4],
    box_extent: [f32; 4],
    value_map: [f32; 4],
    flags: [i32; 4],
    viewport: [i32; 4],
    pick: [f32; 4],
    shading: [f32; 4],
    inverse_dims: [i32; 4],
    runs: [[f32; 4]; 4],
    skip: [i32; 4],
    cells: [i32; 4],
    cell_size: [f32; 4],
    volume_dims: [i32; 4],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct PreintPush {
    sizes: [i32; 4],
    params: [f32; 4],
}

/// The renderer's GPU resources; the target images follow the viewport.
pub struct Renderer {
    slices: GraphicsPipeline,
    raycast: ComputePipeline,
    pick: ComputePipeline,
    resample: ComputePipeline,
    preint_pipeline: ComputePipeline,
    params: Buffer,
    tf_buffer: Buffer,
    preint: Image,
    preint_set: DescriptorSet,
    pick_result: Buffer,
    pick_readback: Buffer,
    linear: Sampler,
    timestamps: TimestampPool,
    /// The renders' and the picker's descriptor sets, made again only when what they bind changes.
    slice_sets: SetCache,
    raycast_sets: SetCache,
    pick_sets: SetCache,
    /// Slices of the last slice render (0 after a ray-cast one).
    pub last_slices: u32,
    /// What the last render did (samples, skips, early terminations).
    pub last_stats: RenderStats,
    occupancy: occupancy::Occupancy,
    stats: Buffer,
    stats_readback: Buffer,
    /// Render targets by size, the current one first: a few are kept, so that the viewer's
    /// interactive resolution does not make them again at every change (and never destroys
    /// one the presenter may still be copying from).
    targets: Vec<Target>,
    /// (TF, slab) the table was built for.
    built_for: Option<(OpticalTf, f32)>,
    tf: OpticalTf,
    hardware_inverse_filter: bool,
}

struct Target {
    width: u32,
    height: u32,
    color: Image,
    storage: Image,
    readback: Buffer,
    vertices: Option<Buffer>,
}

const COLOR_FORMAT: vk::Format = vk::Format::R16G16B16A16_SFLOAT;
/// Render targets kept (by size).
const KEPT_TARGETS: usize = 4;

impl Renderer {
    /// The renderer for `inverse` (dense, or bricked: then the shaders look the inverse grid up
    /// through its page table).
    /// Whether the inverse lookup is by hand (eight fetches): asked for, or the inverse grid's
    /// format cannot be linearly filtered on this device, or the grid is bricked.
    pub fn uses_manual_filter(&self, s: &RenderSettings, inverse: &InverseGrid) -> bool {
        s.inverse_filter == InverseFilter::Manual || !self.hardware_inverse_filter || inverse.is_bricked()
    }

    pub fn new(ctx: &Context, tf: &OpticalTf, inverse: &InverseGrid) -> Result<Self> {
        let pool = inverse.pool();
        let spec: Vec<u32> = pool.map(|p| p.layout.spec([1, 1, 1]).to_vec()).unwrap_or_default();
        let pick_code = |dense: &'static crate::vk::Shader, bricked: &'static crate::vk::Shader| {
            if pool.is_some() {
                bricked
            } else {
                dense
            }
        };
        let slices = GraphicsPipeline::new(
            ctx,
            "render slices",
            (&shaders::SLICE_VERT, pick_code(&shaders::SLICE_FRAG, &shaders::SLICE_BRICKED_FRAG)),
            0,
            COLOR_FORMAT,
            Blend::PremultipliedOver,
            &spec,
        )?;
        let raycast = ComputePipeline::new(
            ctx,
            "render raycast",
            pick_code(&shaders::RAYCAST_COMP, &shaders::RAYCAST_BRICKED_COMP),
            0,
            &spec,
        )?;
        let pick = ComputePipeline::new(
            ctx,
            "manipulation pick",
            pick_code(&shaders::PICK_COMP, &shaders::PICK_BRICKED_COMP),
            0,
            &spec,
        )?;
        let resample = ComputePipeline::new(
            ctx,
            "resample deformed volume",
            pick_code(&shaders::RESAMPLE_COMP, &shaders::RESAMPLE_BRICKED_COMP),
            0,
            &spec,
        )?;
        let preint_pipeline = ComputePipeline::new(
            ctx,
            "pre-integration",
            &shaders::PREINTEGRATE_COMP,
            std::mem::size_of::<PreintPush>() as u32,
            &[],
        )?;
        let params = Buffer::new(
            ctx,
            "render params",
            std::mem::size_of::<Params>() as u64,
            vk::BufferUsageFlags::UNIFORM_BUFFER | vk::BufferUsageFlags::TRANSFER_DST,
            MemoryLocation::GpuOnly,
        )?;
        let tf_buffer = Buffer::storage(ctx, "optical TF table", (TF_TABLE * 16) as u64)?;
        let preint = Image::new(
            ctx,
            "pre-integration table",
            Dim::D2,
            [PREINT_TABLE as u32, PREINT_TABLE as u32, 1],
            vk::Format::R32G32B32A32_SFLOAT,
            vk::ImageUsageFlags::STORAGE | vk::ImageUsageFlags::SAMPLED | vk::ImageUsageFlags::TRANSFER_SRC,
        )?;
        let preint_set = DescriptorSet::new(
            ctx,
            &preint_pipeline,
            "pre-integration set",
            &[("Tf", Bound::StorageBuffer(&tf_buffer)), ("table", Bound::StorageImage(&preint))],
        )?;
        let pick_result = Buffer::storage(ctx, "pick result", std::mem::size_of::<PickResult>() as u64)?;
        let pick_readback = Buffer::readback(ctx, "pick readback", std::mem::size_of::<PickResult>() as u64)?;
        let linear = Sampler::new(ctx, "render sampler (linear, clamped)", true)?;
        let timestamps = TimestampPool::new(ctx, "render timestamps", 2)?;
        let occupancy = occupancy::Occupancy::new(ctx, pool.is_some(), &spec)?;
        let stats = Buffer::storage(ctx, "render statistics", 32)?;
        let stats_readback = Buffer::readback(ctx, "render statistics readback", 32)?;
        Ok(Self {
            slices,
            raycast,
            pick,
            resample,
            preint_pipeline,
            params,
            tf_buffer,
            preint,
            preint_set,
            pick_result,
            pick_readback,
            linear,
            timestamps,
            slice_sets: SetCache::new(),
            raycast_sets: SetCache::new(),
            pick_sets: SetCache::new(),
            last_slices: 0,
            last_stats: RenderStats::default(),
            occupancy,
            stats,
            stats_readback,
            targets: Vec::new(),
            built_for: None,
            tf: tf.clone(),
            // RGBA16F must support linear filtering (Vulkan's required format features).
            hardware_inverse_filter: inverse.is_half() || ctx.info().rgba32f_linear_filter,
        })
    }

    /// Descriptor sets made so far by the slice renderer, the ray caster and the picker (each
    /// makes one again only when what it binds changes).
    pub fn descriptor_sets_made(&self) -> [u64; 3] {
        [self.slice_sets.made(), self.raycast_sets.made(), self.pick_sets.made()]
    }

    pub fn set_tf(&mut self, tf: &OpticalTf) {
        self.tf = tf.clone();
    }

    pub fn tf(&self) -> &OpticalTf {
        &self.tf
    }

    fn params(
        &self,
        volume: &VolumeImage,
        inverse: &InverseGrid,
        view: &View,
        s: &RenderSettings,
        pick: [f32; 4],
    ) -> Params {
        let box_extent = inverse.geometry.model_box.extent;
        let inverse_dims = inverse.geometry.dims;
        let (lo, hi) = self.tf.domain();
        let grad_step = box_extent / volume.dims.as_vec3();
        let manual = self.uses_manual_filter(s, inverse);
        let m = |m: Mat4| m.to_cols_array_2d();
        let (runs, n_runs) = occupancy::packed_runs(&zero_runs(&self.tf.table(TF_TABLE)));
        let side = block_side(volume.dims);
        let cells = block_dims(volume.dims, side);
        let cell_size = box_extent / volume.dims.as_vec3() * side as f32;
        Params {
            view_proj: m(view.view_proj),
            inv_view_proj: m(view.inv_view_proj),
            eye: view.eye.extend(s.slab).to_array(),
            forward: view.forward.extend(0.0).to_array(),
            grad_step: grad_step.extend(0.0).to_array(),
            box_extent: box_extent.extend(OPAQUE).to_array(),
            value_map: [volume.scale, volume.offset, lo, 1.0 / (hi - lo)],
            flags: [i32::from(s.deform), i32::from(s.illumination), i32::from(manual), PREINT_TABLE as i32],
            viewport: [s.width as i32, s.height as i32, TF_TABLE as i32, 0],
            pick,
            shading: [AMBIENT, DIFFUSE, SPECULAR, SHININESS],
            inverse_dims: [inverse_dims.x as i32, inverse_dims.y as i32, inverse_dims.z as i32, 0],
            runs,
            skip: [i32::from(s.skip), n_runs, 0, 0],
            cells: [cells.x as i32, cells.y as i32, cells.z as i32, side as i32],
            cell_size: cell_size.extend(0.0).to_array(),
            volume_dims: [volume.dims.x as i32, volume.dims.y as i32, volume.dims.z as i32, 0],
        }
    }

    fn target(&mut self, ctx: &Context, width: u32, height: u32) -> Result<()> {
        if let Some(i) = self.targets.iter().position(|t| t.width == width && t.height == height) {
            let t = self.targets.remove(i);
            self.targets.insert(0, t);
            return Ok(());
        }
        if self.targets.len() >= KEPT_TARGETS {
            // The oldest may still be the source of a presenter's copy in flight.
            ctx.wait_idle()?;
            self.targets.pop();
        }
        let color = Image::new(
            ctx,
            "render target (slices)",
            Dim::D2,
            [width, height, 1],
            COLOR_FORMAT,
            vk::ImageUsageFlags::COLOR_ATTACHMENT | vk::ImageUsageFlags::TRANSFER_SRC,
        )?;
        let storage = Image::new(
            ctx,
            "render target (ray casting)",
            Dim::D2,
            [width, height, 1],
            vk::Format::R32G32B32A32_SFLOAT,
            vk::ImageUsageFlags::STORAGE | vk::ImageUsageFlags::TRANSFER_SRC,
        )?;
        let readback = Buffer::readback(ctx, "render readback", width as u64 * height as u64 * 16)?;
        self.targets.insert(0, Target { width, height, color, storage, readback, vertices: None });
        Ok(())
    }

    /// Renders one frame. Returns the image
    /// and the GPU milliseconds of the render pass.
    pub fn render(
        &mut self,
        ctx: &Context,
        volume: &VolumeImage,
        inverse: &InverseGrid,
        view: &View,
        s: &RenderSettings,
    ) -> Result<(RgbaImage, f64)> {
        let (image, ms) = self.render_into(ctx, volume, inverse, view, s, true)?;
        Ok((image.expect("read back"), ms))
    }

    /// Renders one frame for display: no readback. The frame stays in [`Self::displayed`]
    /// (in TransferRead) for the presenter to copy. Returns the GPU milliseconds.
    pub fn render_for_display(
        &mut self,
        ctx: &Context,
        volume: &VolumeImage,
        inverse: &InverseGrid,
        view: &View,
        s: &RenderSettings,
    ) -> Result<f64> {
        Ok(self.render_into(ctx, volume, inverse, view, s, false)?.1)
    }

    /// The image the last render wrote (in TransferRead): the slice target's colour image or
    /// the ray caster's storage image.
    pub fn displayed(&self, mode: RenderMode) -> Option<&Image> {
        let t = self.targets.first()?;
        match mode {
            RenderMode::Slices if t.color.written() => Some(&t.color),
            RenderMode::Raycast if t.storage.written() => Some(&t.storage),
            _ => None,
        }
    }

    fn render_into(
        &mut self,
        ctx: &Context,
        volume: &VolumeImage,
        inverse: &InverseGrid,
        view: &View,
        s: &RenderSettings,
        read: bool,
    ) -> Result<(Option<RgbaImage>, f64)> {
        if s.width == 0 || s.height == 0 || s.width > 16384 || s.height > 16384 {
            return Err(Error::input("render.viewport", format!("{}x{} is not a usable viewport", s.width, s.height)));
        }
        if !(s.slab > 0.0 && s.slab.is_finite()) {
            return Err(Error::input("render.slab", format!("must be a positive number, got {}", s.slab)));
        }
        self.ensure_table(ctx, s.slab)?;
        self.occupancy.ensure_ranges(ctx, volume)?;
        self.target(ctx, s.width, s.height)?;
        let box_extent = inverse.geometry.model_box.extent;
        let params = self.params(volume, inverse, view, s, [0.0; 4]);
        self.last_slices = 0;
        let mut stats = RenderStats::default();
        let period = ctx.info().timestamp_period_ns;
        if s.mode == RenderMode::Slices {
            // The cells first (their classes come back to the host, which clips the slices).
            let clip = if s.skip {
                stats.occupancy_ms = self.classify_cells(ctx, volume, inverse, &params, true)?;
                let grid = self.occupancy.grid.as_ref().expect("made by ensure_ranges");
                let classes: Vec<u32> = grid.readback.read()?;
                stats.cells = classes.len() as u64;
                stats.empty_cells = classes.iter().filter(|&&k| k != 0).count() as u64;
                let cell = Vec3::from_array([params.cell_size[0], params.cell_size[1], params.cell_size[2]]);
                let planes = slice_planes(box_extent, view.eye, view.forward, s.slab);
                match (segment_reach(box_extent, view.eye, view.forward, s.slab), planes) {
                    (Some(reach), Some((near, n))) => Some(slice_boxes(
                        &classes,
                        grid.dims,
                        cell,
                        box_extent,
                        reach,
                        view.eye,
                        view.forward,
                        near,
                        s.slab,
                        n,
                    )),
                    _ => None,
                }
            } else {
                None
            };
            let full = slice_triangles(box_extent, view.eye, view.forward, s.slab);
            let (tris, n_slices) = match &clip {
                None => full.clone(),
                Some(boxes) => {
                    slice_triangles_clipped(box_extent, view.eye, view.forward, s.slab, |k| boxes[k as usize])
                }
            };
            stats.slices = n_slices;
            stats.slices_unclipped = full.1;
            let drawn = projected_area(&tris, view);
            stats.samples = 2 * drawn;
            stats.skipped = 2 * projected_area(&full.0, view).saturating_sub(drawn);
            self.last_slices = n_slices;
            let target = self.targets.first_mut().expect("created above");
            let bytes = (tris.len().max(3) * 12) as u64;
            if target.vertices.as_ref().map(|v| v.size() < bytes).unwrap_or(true) {
                target.vertices = Some(Buffer::new(
                    ctx,
                    "proxy slices",
                    bytes,
                    vk::BufferUsageFlags::VERTEX_BUFFER,
                    MemoryLocation::CpuToGpu,
                )?);
            }
            target.vertices.as_mut().expect("created above").write(0, bytemuck::cast_slice(&tris))?;
            let n = tris.len() as u32;
            let grid = self.occupancy.grid.as_ref().expect("made by ensure_ranges");
            let bound = render_bindings(
                shared_bindings(&self.params, volume, inverse, &self.linear, &self.preint),
                &[("Cells", Bound::StorageBuffer(&grid.classes))],
                inverse,
            );
            let set = self.slice_sets.graphics(ctx, &self.slices, "render slices set", &bound)?;
            let (color, readback, vertices) =
                (&target.color, &target.readback, target.vertices.as_ref().expect("created above"));
            let (pipeline, params_buf) = (&self.slices, &self.params);
            let ts = &self.timestamps;
            ctx.submit("stage 5: render slices", |rec| {
                rec.reset_queries(ts, 0, 2);
                rec.begin_label("stage 5: rendering (slices)");
                if !s.skip {
                    // (With skipping, the classification's submission uploaded them.)
                    rec.update_buffer(params_buf, 0, bytemuck::bytes_of(&params));
                }
                // Declared ahead, so that the barriers come before the first stamp, not in the
                // timed region (begin_rendering declares the same, and needs none then).
                rec.uses_of(set);
                rec.use_image(color, &[Access::ColorAttachmentWrite]);
                rec.write_timestamp(ts, 0);
                rec.begin_rendering(color, [0.0; 4], &[set]);
                if n > 0 {
                    rec.bind_graphics(pipeline, set);
                    rec.bind_vertex_buffer(vertices);
                    rec.draw(n, 0);
                }
                rec.end_rendering();
                rec.write_timestamp(ts, 1);
                if read {
                    rec.copy_image_to_buffer(color, readback);
                    rec.use_buffer(readback, &[Access::HostRead]);
                }
                rec.end_label();
                Ok(())
            })?;
            let t = self.timestamps.ticks(2)?;
            let ms = TimestampPool::ms_between(&t, 0, 1, period) + stats.occupancy_ms;
            self.last_stats = stats;
            if !read {
                return Ok((None, ms));
            }
            let half: Vec<u16> = target.readback.read()?;
            let pixels = half
                .chunks_exact(4)
                .take((s.width * s.height) as usize)
                .map(|c| [f16_to_f32(c[0]), f16_to_f32(c[1]), f16_to_f32(c[2]), f16_to_f32(c[3])])
                .collect();
            return Ok((Some(RgbaImage { width: s.width, height: s.height, pixels }), ms));
        }
        if s.skip {
            stats.occupancy_ms = self.classify_cells(ctx, volume, inverse, &params, true)?;
            let classes: Vec<u32> = self.occupancy.grid.as_ref().expect("made by ensure_ranges").readback.read()?;
            stats.cells = classes.len() as u64;
            stats.empty_cells = classes.iter().filter(|&&k| k != 0).count() as u64;
        }
        let target = self.targets.first_mut().expect("created above");
        let grid = self.occupancy.grid.as_ref().expect("made by ensure_ranges");
        let bound = render_bindings(
            shared_bindings(&self.params, volume, inverse, &self.linear, &self.preint),
            &[
                ("target", Bound::StorageImage(&target.storage)),
                ("Cells", Bound::StorageBuffer(&grid.classes)),
                ("Stats", Bound::StorageBuffer(&self.stats)),
            ],
            inverse,
        );
        let set = self.raycast_sets.compute(ctx, &self.raycast, "render raycast set", &bound)?;
        let (storage, readback) = (&target.storage, &target.readback);
        let (pipeline, ts, stats_buf, stats_rb) = (&self.raycast, &self.timestamps, &self.stats, &self.stats_readback);
        let params_buf = &self.params;
        ctx.submit("stage 5: render raycast", |rec| {
            rec.reset_queries(ts, 0, 2);
            rec.begin_label("stage 5: rendering (ray casting)");
            if !s.skip {
                rec.update_buffer(params_buf, 0, bytemuck::bytes_of(&params));
            }
            rec.fill_buffer(stats_buf, 0);
            // Declared ahead, so that the barriers come before the first stamp, not in the timed
            // region (the dispatch declares the same, and needs none then).
            rec.uses_of(set);
            rec.write_timestamp(ts, 0);
            rec.bind_compute(pipeline, set);
            rec.dispatch([s.width.div_ceil(8), s.height.div_ceil(8), 1]);
            rec.write_timestamp(ts, 1);
            rec.copy_buffer(stats_buf, stats_rb, 0, 0, 32);
            rec.use_buffer(stats_rb, &[Access::HostRead]);
            if read {
                rec.copy_image_to_buffer(storage, readback);
                rec.use_buffer(readback, &[Access::HostRead]);
            }
            rec.end_label();
            Ok(())
        })?;
        let t = self.timestamps.ticks(2)?;
        let ms = TimestampPool::ms_between(&t, 0, 1, period) + stats.occupancy_ms;
        let c: Vec<u32> = self.stats_readback.read()?;
        stats.samples = c[0] as u64 | (c[1] as u64) << 32;
        stats.skipped = c[2] as u64 | (c[3] as u64) << 32;
        stats.rays = c[4] as u64;
        stats.terminated = c[5] as u64;
        stats.leaps = c[6] as u64;
        self.last_stats = stats;
        if !read {
            return Ok((None, ms));
        }
        let px: Vec<[f32; 4]> = target.readback.read()?;
        let pixels = px.into_iter().take((s.width * s.height) as usize).collect();
        Ok((Some(RgbaImage { width: s.width, height: s.height, pixels }), ms))
    }

    /// Uploads `params` and classifies the deformed-space cells (`occupancy_cells.comp`);
    /// with `read`, copies the classes to their readback. Returns the pass's GPU ms.
    fn classify_cells(
        &mut self,
        ctx: &Context,
        volume: &VolumeImage,
        inverse: &InverseGrid,
        params: &Params,
        read: bool,
    ) -> Result<f64> {
        let grid = self.occupancy.grid.as_ref().expect("made by ensure_ranges");
        let bound = render_bindings(
            shared_bindings(&self.params, volume, inverse, &self.linear, &self.preint),
            &[("Ranges", Bound::StorageBuffer(&grid.ranges)), ("Cells", Bound::StorageBuffer(&grid.classes))],
            inverse,
        );
        let set =
            self.occupancy.cells_sets.compute(ctx, &self.occupancy.cells_pipeline, "occupancy cells set", &bound)?;
        let (pipeline, ts, params_buf) = (&self.occupancy.cells_pipeline, &self.timestamps, &self.params);
        let d = grid.dims;
        ctx.submit("occupancy: cells", |rec| {
            rec.reset_queries(ts, 0, 2);
            rec.begin_label("occupancy: deformed-space cells");
            rec.update_buffer(params_buf, 0, bytemuck::bytes_of(params));
            rec.uses_of(set);
            rec.write_timestamp(ts, 0);
            rec.bind_compute(pipeline, set);
            rec.dispatch([d.x.div_ceil(4), d.y.div_ceil(4), d.z.div_ceil(4)]);
            rec.write_timestamp(ts, 1);
            if read {
                rec.copy_buffer(&grid.classes, &grid.readback, 0, 0, grid.classes.size());
                rec.use_buffer(&grid.readback, &[Access::HostRead]);
            }
            rec.end_label();
            Ok(())
        })?;
        let t = self.timestamps.ticks(2)?;
        Ok(TimestampPool::ms_between(&t, 0, 1, ctx.info().timestamp_period_ns))
    }

    /// The rest blocks' intensity ranges and the deformed-space cells' classes of the last
    /// frame rendered with skipping, as the GPU built them (for tests).
    pub fn read_occupancy(&self, ctx: &Context) -> Result<(Vec<[f32; 2]>, Vec<u32>)> {
        let g =
            self.occupancy.grid.as_ref().ok_or_else(|| Error::Check("no occupancy grid yet: render first".into()))?;
        Ok((self.occupancy.read_ranges(ctx)?, ctx.read_buffer(&g.classes)?))
    }
}

/// The longest segment a slice fragment looks along (`slab / cos`, the angle to the view
/// direction), over the box; `None` when the eye is so close that it is unbounded.
fn segment_reach(extent: Vec3, eye: Vec3, forward: Vec3, slab: f32) -> Option<f32> {
    let mut cos = 1.0f32;
    for i in 0..8 {
        let c = Vec3::new((i & 1) as f32, ((i >> 1) & 1) as f32, ((i >> 2) & 1) as f32) * extent;
        cos = cos.min((c - eye).normalize_or_zero().dot(forward));
    }
    (cos > 0.1).then(|| slab / cos)
}

/// Pixels the triangles cover on screen (their projected area, rounded).
fn projected_area(tris: &[[f32; 3]], view: &View) -> u64 {
    let px = |p: [f32; 3]| {
        let c = view.view_proj * Vec3::from_array(p).extend(1.0);
        Vec2::new(c.x / c.w * 0.5 * view.width as f32, c.y / c.w * 0.5 * view.height as f32)
    };
    let mut area = 0.0f64;
    for t in tris.chunks_exact(3) {
        let (a, b, c) = (px(t[0]), px(t[1]), px(t[2]));
        area += ((b - a).perp_dot(c - a) as f64).abs() * 0.5;
    }
    area.round() as u64
}

/// A render shader's bindings: the shared ones, `extra`, and a bricked grid's page table.
fn render_bindings<'a>(shared: [Named<'a>; 4], extra: &[Named<'a>], inverse: &'a InverseGrid) -> Vec<Named<'a>> {
    let mut bound: Vec<Named<'a>> = shared.into_iter().collect();
    bound.extend(extra.iter().map(|(n, b)| (*n, b.reborrow())));
    if let Some(p) = inverse.pool() {
        bound.push(("page_table", Bound::StorageImage(&p.page)));
    }
    bound
}

/// The bindings every render shader has (render_common.glsl): parameters, volume, inverse
/// grid, pre-integration table.
fn shared_bindings<'a>(
    params: &'a Buffer,
    volume: &'a VolumeImage,
    inverse: &'a InverseGrid,
    linear: &'a Sampler,
    preint: &'a Image,
) -> [Named<'a>; 4] {
    [
        ("P", Bound::UniformBuffer(params)),
        ("volume_tex", Bound::SampledImage(&volume.image, &volume.linear)),
        ("inverse_tex", Bound::SampledImage(&inverse.image, linear)),
        ("preint_tex", Bound::SampledImage(preint, linear)),
    ]
}
