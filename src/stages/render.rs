//! Stage 5, rendering (`slice.vert` + `slice.frag`, `raycast.comp`), the pre-integration table
//! (`preintegrate.comp`) and the drag's collision pick (`pick.comp`). All read the volume
//! through the inverse grid: one trilinear lookup added to the texture coordinate.
//!
//! CPU references: `reference::raymarch` (ray casting and picking), `reference::preintegrate`.

use bytemuck::{Pod, Zeroable};
use glam::{Mat4, Vec2, Vec3};
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::grid::InverseGrid;
use crate::reference::raymarch::{PickHit, AMBIENT, DIFFUSE, OPAQUE, SHININESS, SPECULAR};
use crate::render::camera::View;
use crate::render::png::RgbaImage;
use crate::render::slices::slice_triangles;
use crate::shaders;
use crate::stages::tissue::VolumeImage;
use crate::vk::{
    vk, Access, Barrier, Blend, Bound, Buffer, ComputePipeline, Context, DescriptorSet, Dim, GraphicsPipeline, Image,
    MemoryLocation, Sampler, TimestampPool,
};
use crate::volume::transfer::{OpticalTf, OPACITY_UNIT_LENGTH};

/// Entries of the optical TF's 1D table and of the pre-integration table's side.
pub const TF_TABLE: usize = 256;
pub const PREINT_TABLE: usize = 256;

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RenderMode {
    /// View-aligned slices, pre-integrated (the paper's).
    #[default]
    Slices,
    /// Ray casting in a compute shader, for comparison.
    Raycast,
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum InverseFilter {
    /// The sampler's trilinear filtering (needs linear filtering of RGBA32F).
    #[default]
    Hardware,
    /// Eight texel fetches and trilinear weights in the shader.
    Manual,
}

/// How to render one frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RenderSettings {
    pub width: u32,
    pub height: u32,
    /// Sample spacing (model units): the slices' distance and the ray step.
    pub slab: f32,
    pub illumination: bool,
    pub mode: RenderMode,
    pub inverse_filter: InverseFilter,
    /// Look up the inverse grid (false: the undeformed volume).
    pub deform: bool,
}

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
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct PreintPush {
    sizes: [i32; 4],
    params: [f32; 4],
}

#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
struct PickResult {
    hit: u32,
    t: f32,
    _pad: [f32; 2],
    deformed: [f32; 4],
    rest: [f32; 4],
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
    /// Slices of the last slice render (0 after a ray-cast one).
    pub last_slices: u32,
    target: Option<Target>,
    /// (TF, slab) the table was built for.
    built_for: Option<(OpticalTf, f32)>,
    tf: OpticalTf,
    preint_used: bool,
    hardware_inverse_filter: bool,
}

struct Target {
    width: u32,
    height: u32,
    color: Image,
    storage: Image,
    readback: Buffer,
    vertices: Option<Buffer>,
    color_used: bool,
    storage_used: bool,
}

const COLOR_FORMAT: vk::Format = vk::Format::R16G16B16A16_SFLOAT;
const PREINT_REST: [Access; 2] = [Access::ComputeSampled, Access::FragmentSampled];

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
            &[Bound::StorageBuffer(&tf_buffer), Bound::StorageImage(&preint)],
        )?;
        let pick_result = Buffer::storage(ctx, "pick result", std::mem::size_of::<PickResult>() as u64)?;
        let pick_readback = Buffer::readback(ctx, "pick readback", std::mem::size_of::<PickResult>() as u64)?;
        let linear = Sampler::new(ctx, "render sampler (linear, clamped)", true)?;
        let timestamps = TimestampPool::new(ctx, "render timestamps", 2)?;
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
            last_slices: 0,
            target: None,
            built_for: None,
            tf: tf.clone(),
            preint_used: false,
            // RGBA16F must support linear filtering (Vulkan's required format features).
            hardware_inverse_filter: inverse.is_half() || ctx.info().rgba32f_linear_filter,
        })
    }

    pub fn set_tf(&mut self, tf: &OpticalTf) {
        self.tf = tf.clone();
    }

    pub fn tf(&self) -> &OpticalTf {
        &self.tf
    }

    /// Rebuilds the pre-integration table when the TF or the slab changed. Returns its GPU ms
    /// (0 when it was current).
    pub fn ensure_table(&mut self, ctx: &Context, slab: f32) -> Result<f64> {
        if self.built_for.as_ref().map(|(tf, s)| tf == &self.tf && *s == slab).unwrap_or(false) {
            return Ok(0.0);
        }
        let table = self.tf.table(TF_TABLE);
        let push = PreintPush {
            sizes: [PREINT_TABLE as i32, TF_TABLE as i32, crate::reference::preintegrate::STEPS as i32, 0],
            params: [slab, OPACITY_UNIT_LENGTH, 0.0, 0.0],
        };
        let from: &[Access] = if self.preint_used { &PREINT_REST } else { &[Access::Nothing] };
        let tf_from: &[Access] = if self.preint_used { &[Access::ComputeRead] } else { &[Access::Nothing] };
        ctx.submit("pre-integration table", |rec| {
            rec.reset_queries(&self.timestamps, 0, 2);
            rec.write_timestamp(&self.timestamps, 0);
            rec.begin_label("pre-integration table");
            rec.buffer_barrier(&self.tf_buffer, tf_from, &[Access::TransferWrite]);
            rec.update_buffer(&self.tf_buffer, 0, bytemuck::cast_slice(&table));
            rec.barrier(&[
                Barrier::Buffer { buffer: &self.tf_buffer, from: &[Access::TransferWrite], to: &[Access::ComputeRead] },
                Barrier::Image { image: &self.preint, from, to: &[Access::ComputeWrite] },
            ]);
            rec.bind_compute(&self.preint_pipeline, &self.preint_set);
            rec.push(&self.preint_pipeline, &push);
            let g = (PREINT_TABLE as u32).div_ceil(8);
            rec.dispatch([g, g, 1]);
            rec.image_barrier(&self.preint, &[Access::ComputeWrite], &PREINT_REST);
            rec.end_label();
            rec.write_timestamp(&self.timestamps, 1);
            Ok(())
        })?;
        self.preint_used = true;
        self.built_for = Some((self.tf.clone(), slab));
        let t = self.timestamps.ticks(2)?;
        Ok(TimestampPool::ms_between(&t, 0, 1, ctx.info().timestamp_period_ns))
    }

    /// The pre-integration table as the GPU built it (for tests).
    pub fn read_table(&self, ctx: &Context) -> Result<Vec<[f32; 4]>> {
        ctx.submit("read pre-integration table", |rec| {
            rec.image_barrier(&self.preint, &PREINT_REST, &[Access::TransferRead]);
            Ok(())
        })?;
        let t = ctx.read_image(&self.preint, Access::TransferRead)?;
        ctx.submit("pre-integration table back", |rec| {
            rec.image_barrier(&self.preint, &[Access::TransferRead], &PREINT_REST);
            Ok(())
        })?;
        Ok(t)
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
        }
    }

    fn target(&mut self, ctx: &Context, width: u32, height: u32) -> Result<()> {
        if self.target.as_ref().map(|t| t.width == width && t.height == height).unwrap_or(false) {
            return Ok(());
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
        self.target = Some(Target {
            width,
            height,
            color,
            storage,
            readback,
            vertices: None,
            color_used: false,
            storage_used: false,
        });
        Ok(())
    }

    /// Renders one frame. `inverse` rests in ComputeWrite and returns there. Returns the image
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
        let t = self.target.as_ref()?;
        match mode {
            RenderMode::Slices if t.color_used => Some(&t.color),
            RenderMode::Raycast if t.storage_used => Some(&t.storage),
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
        self.target(ctx, s.width, s.height)?;
        let box_extent = inverse.geometry.model_box.extent;
        let params = self.params(volume, inverse, view, s, [0.0; 4]);
        self.last_slices = 0;
        let target = self.target.as_mut().expect("created above");
        if s.mode == RenderMode::Slices {
            let (tris, n_slices) = slice_triangles(box_extent, view.eye, view.forward, s.slab);
            self.last_slices = n_slices;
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
            let shared = shared_bindings(&self.params, volume, inverse, &self.linear, &self.preint);
            let mut bound: Vec<Bound<'_>> = shared.iter().map(Bound::reborrow).collect();
            if let Some(p) = inverse.pool() {
                bound.push(Bound::StorageImage(&p.page));
            }
            let set = DescriptorSet::for_graphics(ctx, &self.slices, "render slices set", &bound)?;
            let (color, readback, vertices) =
                (&target.color, &target.readback, target.vertices.as_ref().expect("created above"));
            let color_from: &[Access] = if target.color_used { &[Access::TransferRead] } else { &[Access::Nothing] };
            let params_buf = &self.params;
            let pipeline = &self.slices;
            let ts = &self.timestamps;
            ctx.submit("stage 5: render slices", |rec| {
                rec.reset_queries(ts, 0, 2);
                rec.begin_label("stage 5: rendering (slices)");
                upload_params(rec, params_buf, &params);
                rec.barrier(&[
                    Barrier::Buffer { buffer: params_buf, from: &[Access::TransferWrite], to: &[Access::UniformRead] },
                    Barrier::Image {
                        image: &inverse.image,
                        from: &[Access::ComputeWrite],
                        to: &[Access::FragmentSampled],
                    },
                    Barrier::Image { image: color, from: color_from, to: &[Access::ColorAttachmentWrite] },
                ]);
                if let Some(p) = inverse.pool() {
                    rec.image_barrier(&p.page, &[Access::ComputeReadWrite], &[Access::FragmentRead]);
                }
                rec.write_timestamp(ts, 0);
                rec.begin_rendering(color, [0.0; 4]);
                rec.bind_graphics(pipeline, &set);
                rec.bind_vertex_buffer(vertices);
                rec.draw(n, 0);
                rec.end_rendering();
                rec.write_timestamp(ts, 1);
                if let Some(p) = inverse.pool() {
                    rec.image_barrier(&p.page, &[Access::FragmentRead], &[Access::ComputeReadWrite]);
                }
                rec.barrier(&[
                    Barrier::Image {
                        image: &inverse.image,
                        from: &[Access::FragmentSampled],
                        to: &[Access::ComputeWrite],
                    },
                    Barrier::Image { image: color, from: &[Access::ColorAttachmentWrite], to: &[Access::TransferRead] },
                ]);
                if read {
                    rec.copy_image_to_buffer(color, readback);
                    rec.buffer_barrier(readback, &[Access::TransferWrite], &[Access::HostRead]);
                }
                rec.end_label();
                Ok(())
            })?;
            target.color_used = true;
            let t = self.timestamps.ticks(2)?;
            let ms = TimestampPool::ms_between(&t, 0, 1, ctx.info().timestamp_period_ns);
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
        let set = compute_set(
            ctx,
            &self.raycast,
            &shared_bindings(&self.params, volume, inverse, &self.linear, &self.preint),
            "render raycast set",
            &[Bound::StorageImage(&target.storage)],
            inverse,
        )?;
        let (storage, readback) = (&target.storage, &target.readback);
        let from: &[Access] = if target.storage_used { &[Access::TransferRead] } else { &[Access::Nothing] };
        let (params_buf, pipeline, ts) = (&self.params, &self.raycast, &self.timestamps);
        ctx.submit("stage 5: render raycast", |rec| {
            rec.reset_queries(ts, 0, 2);
            rec.begin_label("stage 5: rendering (ray casting)");
            upload_params(rec, params_buf, &params);
            rec.barrier(&[
                Barrier::Buffer { buffer: params_buf, from: &[Access::TransferWrite], to: &[Access::UniformRead] },
                Barrier::Image { image: &inverse.image, from: &[Access::ComputeWrite], to: &[Access::ComputeSampled] },
                Barrier::Image { image: storage, from, to: &[Access::ComputeWrite] },
            ]);
            rec.write_timestamp(ts, 0);
            rec.bind_compute(pipeline, &set);
            rec.dispatch([s.width.div_ceil(8), s.height.div_ceil(8), 1]);
            rec.write_timestamp(ts, 1);
            rec.barrier(&[
                Barrier::Image { image: &inverse.image, from: &[Access::ComputeSampled], to: &[Access::ComputeWrite] },
                Barrier::Image { image: storage, from: &[Access::ComputeWrite], to: &[Access::TransferRead] },
            ]);
            if read {
                rec.copy_image_to_buffer(storage, readback);
                rec.buffer_barrier(readback, &[Access::TransferWrite], &[Access::HostRead]);
            }
            rec.end_label();
            Ok(())
        })?;
        target.storage_used = true;
        let t = self.timestamps.ticks(2)?;
        let ms = TimestampPool::ms_between(&t, 0, 1, ctx.info().timestamp_period_ns);
        if !read {
            return Ok((None, ms));
        }
        let px: Vec<[f32; 4]> = target.readback.read()?;
        let pixels = px.into_iter().take((s.width * s.height) as usize).collect();
        Ok((Some(RgbaImage { width: s.width, height: s.height, pixels }), ms))
    }

    /// The deformed volume resampled on the volume's own grid (voxel centres), with the inverse
    /// grid interpolated in the shader; for export.
    pub fn resample(&mut self, ctx: &Context, volume: &VolumeImage, inverse: &InverseGrid) -> Result<Vec<f32>> {
        let s = RenderSettings {
            width: 1,
            height: 1,
            slab: 1.0 / 256.0,
            illumination: false,
            mode: RenderMode::Raycast,
            inverse_filter: InverseFilter::Manual,
            deform: true,
        };
        self.ensure_table(ctx, s.slab)?;
        let box_extent = inverse.geometry.model_box.extent;
        let view = crate::render::Camera::default().view(box_extent, 1, 1);
        let params = self.params(volume, inverse, &view, &s, [0.0; 4]);
        let out = Image::new(
            ctx,
            "deformed volume",
            Dim::D3,
            volume.dims.to_array(),
            vk::Format::R32_SFLOAT,
            vk::ImageUsageFlags::STORAGE | vk::ImageUsageFlags::TRANSFER_SRC,
        )?;
        let set = compute_set(
            ctx,
            &self.resample,
            &shared_bindings(&self.params, volume, inverse, &self.linear, &self.preint),
            "resample set",
            &[Bound::StorageImage(&out)],
            inverse,
        )?;
        let (params_buf, pipeline) = (&self.params, &self.resample);
        ctx.submit("resample deformed volume", |rec| {
            rec.begin_label("resample deformed volume");
            upload_params(rec, params_buf, &params);
            rec.barrier(&[
                Barrier::Buffer { buffer: params_buf, from: &[Access::TransferWrite], to: &[Access::UniformRead] },
                Barrier::Image { image: &inverse.image, from: &[Access::ComputeWrite], to: &[Access::ComputeSampled] },
                Barrier::Image { image: &out, from: &[Access::Nothing], to: &[Access::ComputeWrite] },
            ]);
            rec.bind_compute(pipeline, &set);
            rec.dispatch(super::groups_for(volume.dims, [4, 4, 4])); // resample.comp: 4x4x4
            rec.image_barrier(&inverse.image, &[Access::ComputeSampled], &[Access::ComputeWrite]);
            rec.end_label();
            Ok(())
        })?;
        ctx.read_image(&out, Access::ComputeWrite)
    }

    /// The collision pick at `pixel`: the first sample along its ray through the deformed
    /// volume with TF opacity above zero, marching at `step`. Returns the hit and GPU ms.
    pub fn pick(
        &mut self,
        ctx: &Context,
        volume: &VolumeImage,
        inverse: &InverseGrid,
        view: &View,
        s: &RenderSettings,
        pixel: Vec2,
        step: f32,
    ) -> Result<(Option<PickHit>, f64)> {
        self.ensure_table(ctx, s.slab)?;
        let params = self.params(volume, inverse, view, s, [pixel.x, pixel.y, step, 0.0]);
        let set = compute_set(
            ctx,
            &self.pick,
            &shared_bindings(&self.params, volume, inverse, &self.linear, &self.preint),
            "pick set",
            &[Bound::StorageBuffer(&self.tf_buffer), Bound::StorageBuffer(&self.pick_result)],
            inverse,
        )?;
        let (params_buf, pipeline, ts, result, readback, tf) =
            (&self.params, &self.pick, &self.timestamps, &self.pick_result, &self.pick_readback, &self.tf_buffer);
        ctx.submit("stage 1: collision pick", |rec| {
            rec.reset_queries(ts, 0, 2);
            rec.begin_label("stage 1: manipulation (collision pick)");
            upload_params(rec, params_buf, &params);
            rec.barrier(&[
                Barrier::Buffer { buffer: params_buf, from: &[Access::TransferWrite], to: &[Access::UniformRead] },
                Barrier::Buffer { buffer: result, from: &[Access::TransferRead], to: &[Access::ComputeWrite] },
                Barrier::Buffer { buffer: tf, from: &[Access::ComputeRead], to: &[Access::ComputeRead] },
                Barrier::Image { image: &inverse.image, from: &[Access::ComputeWrite], to: &[Access::ComputeSampled] },
            ]);
            rec.write_timestamp(ts, 0);
            rec.bind_compute(pipeline, &set);
            rec.dispatch([1, 1, 1]);
            rec.write_timestamp(ts, 1);
            rec.barrier(&[
                Barrier::Image { image: &inverse.image, from: &[Access::ComputeSampled], to: &[Access::ComputeWrite] },
                Barrier::Buffer { buffer: result, from: &[Access::ComputeWrite], to: &[Access::TransferRead] },
            ]);
            rec.copy_buffer(result, readback, 0, 0, result.size());
            rec.buffer_barrier(readback, &[Access::TransferWrite], &[Access::HostRead]);
            rec.end_label();
            Ok(())
        })?;
        let r: Vec<PickResult> = self.pick_readback.read()?;
        let t = self.timestamps.ticks(2)?;
        let ms = TimestampPool::ms_between(&t, 0, 1, ctx.info().timestamp_period_ns);
        let r = r[0];
        let hit = (r.hit == 1).then(|| PickHit {
            t: r.t,
            deformed: Vec3::new(r.deformed[0], r.deformed[1], r.deformed[2]),
            rest: Vec3::new(r.rest[0], r.rest[1], r.rest[2]),
        });
        Ok((hit, ms))
    }
}

/// IEEE half to single precision.
pub fn f16_to_f32(h: u16) -> f32 {
    let sign = ((h >> 15) as u32) << 31;
    let exp = ((h >> 10) & 0x1f) as u32;
    let mant = (h & 0x3ff) as u32;
    let bits = match exp {
        0 if mant == 0 => sign,
        0 => {
            // Subnormal: normalise.
            let mut e = 127 - 15 + 1;
            let mut m = mant;
            while m & 0x400 == 0 {
                m <<= 1;
                e -= 1;
            }
            sign | (e << 23) | ((m & 0x3ff) << 13)
        }
        31 => sign | 0x7f80_0000 | (mant << 13),
        _ => sign | ((exp + 127 - 15) << 23) | (mant << 13),
    };
    f32::from_bits(bits)
}

#[cfg(test)]
mod tests {
    use super::f16_to_f32;

    #[test]
    fn halves_convert() {
        assert_eq!(f16_to_f32(0x3c00), 1.0);
        assert_eq!(f16_to_f32(0xc000), -2.0);
        assert_eq!(f16_to_f32(0x3555), 0.333_251_95);
        assert_eq!(f16_to_f32(0x0001), 5.960_464_5e-8);
        assert!(f16_to_f32(0x7c00).is_infinite());
    }
}

/// Writes the frame's parameters (the uniform buffer rests in UniformRead; the caller's next
/// barrier makes the write visible as UniformRead again).
fn upload_params(rec: &mut crate::vk::Recorder<'_>, params_buf: &Buffer, params: &Params) {
    rec.buffer_barrier(params_buf, &[Access::UniformRead], &[Access::TransferWrite]);
    rec.update_buffer(params_buf, 0, bytemuck::bytes_of(params));
}

/// A compute pass's descriptor set: the shared bindings, then `extra`.
fn compute_set(
    ctx: &Context,
    pipeline: &ComputePipeline,
    shared: &[Bound<'_>; 4],
    name: &str,
    extra: &[Bound<'_>],
    inverse: &InverseGrid,
) -> Result<DescriptorSet> {
    let mut bound: Vec<Bound<'_>> = shared.iter().map(Bound::reborrow).collect();
    bound.extend(extra.iter().map(Bound::reborrow));
    if let Some(p) = inverse.pool() {
        bound.push(Bound::StorageImage(&p.page));
    }
    DescriptorSet::new(ctx, pipeline, name, &bound)
}

/// The bindings every render shader starts with: parameters, volume, inverse grid,
/// pre-integration table (render_common.glsl's order).
fn shared_bindings<'a>(
    params: &'a Buffer,
    volume: &'a VolumeImage,
    inverse: &'a InverseGrid,
    linear: &'a Sampler,
    preint: &'a Image,
) -> [Bound<'a>; 4] {
    [
        Bound::UniformBuffer(params),
        Bound::SampledImage(&volume.image, &volume.linear),
        Bound::SampledImage(&inverse.image, linear),
        Bound::SampledImage(preint, linear),
    ]
}
