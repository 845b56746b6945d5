//! The inverse deformation grid on the GPU: per element the inverse displacement `u(y) = x - y`
//! (model units) and, in `w`, the final residual of its inversion in units of the forward grid's
//! smallest spacing, in RGBA32F or (`grid.precision = "f16"`) RGBA16F. Dense: one 3D image. Bricked: an atlas of a brick pool, resident
//! where deformed tissue can map to (`inverse_request.comp`); elsewhere `u = 0`. The image rests
//! in `Access::ComputeWrite`, the pool's page table and bookkeeping in `POOL_REST`.

use bytemuck::{Pod, Zeroable};

use ash::vk;

use super::Precision;
use crate::error::Result;
use crate::grid::bricks::{BrickLayout, BrickPool, BrickStats, RESIDENT_ARGS};
use crate::grid::{DisplacementField, ForwardGrid, GridGeometry};
use crate::shaders;
use crate::vk::{Access, Barrier, BindingKind, Bound, Buffer, ComputePipeline, Context, DescriptorSet, Image};

pub struct InverseGrid {
    pub geometry: GridGeometry,
    pub image: Image,
    pub pool: Option<BrickPool>,
    /// Bricked: the residency step (release, then request) and its descriptor set, bound by
    /// [`InverseGrid::attach`].
    residency: Option<Residency>,
}

struct Residency {
    release: ComputePipeline,
    request: ComputePipeline,
    /// The same bindings serve both pipelines (same layout).
    set: Option<DescriptorSet>,
}

/// The bindings of `inverse_release.comp` and `inverse_request.comp`.
const RESIDENCY_BINDINGS: [BindingKind; 4] =
    [BindingKind::StorageImage, BindingKind::StorageBuffer, BindingKind::StorageBuffer, BindingKind::StorageBuffer];

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct RequestPush {
    fwd_dims: [i32; 4],
    inv_dims: [i32; 4],
    model_box: [f32; 4],
}

impl InverseGrid {
    pub fn new(ctx: &Context, geometry: GridGeometry, precision: Precision) -> Result<Self> {
        let image = Image::storage_3d(ctx, "inverse grid", geometry.dims.to_array(), format_of(precision))?;
        clear(ctx, &image, Access::Nothing)?;
        Ok(Self { geometry, image, pool: None, residency: None })
    }

    /// A bricked inverse grid with room for `capacity` resident bricks.
    pub fn new_bricked(
        ctx: &Context,
        geometry: GridGeometry,
        brick: u32,
        capacity: u32,
        precision: Precision,
    ) -> Result<Self> {
        let layout = BrickLayout::new(geometry.dims, brick, capacity, ctx.info().max_image_dimension_3d)?;
        let image = Image::storage_3d(ctx, "inverse pool", layout.atlas_extent(), format_of(precision))?;
        clear(ctx, &image, Access::Nothing)?;
        let pool = BrickPool::new(ctx, "inverse", layout, 1)?;
        let pipeline = |name: &str, code: &[u8]| {
            ComputePipeline::new(
                ctx,
                name,
                code,
                &RESIDENCY_BINDINGS,
                std::mem::size_of::<RequestPush>() as u32,
                &layout.spec([1, 1, 1]),
            )
        };
        let residency = Residency {
            release: pipeline("inverse release", shaders::INVERSE_RELEASE_COMP)?,
            request: pipeline("inverse residency", shaders::INVERSE_REQUEST_COMP)?,
            set: None,
        };
        Ok(Self { geometry, image, pool: Some(pool), residency: Some(residency) })
    }

    /// Binds the residency step to the forward pool and the constraint check's result.
    pub fn attach(&mut self, ctx: &Context, forward: &ForwardGrid, check_result: &Buffer) -> Result<()> {
        let (Some(pool), Some(r), Some(fpool)) = (&self.pool, &mut self.residency, &forward.pool) else {
            return Ok(());
        };
        r.set = Some(DescriptorSet::new(
            ctx,
            &r.request,
            "inverse residency set",
            &[
                Bound::StorageImage(&pool.page),
                Bound::StorageBuffer(&pool.bricks),
                Bound::StorageBuffer(&fpool.bricks),
                Bound::StorageBuffer(check_result),
            ],
        )?);
        Ok(())
    }

    /// Bricked, once per frame: the inverse bricks that no resident forward brick reaches any
    /// more are released (u = 0 there, as for a brick that is not resident), then those the
    /// forward grid's resident bricks can map to are made resident (after the constraint check
    /// measured the largest displacement). Refusals are counted once per brick per frame.
    pub fn update_residency(&self, ctx: &Context, forward: &ForwardGrid, check_result: &Buffer) -> Result<()> {
        let (Some(pool), Some(Residency { release, request, set: Some(set) }), Some(fpool)) =
            (&self.pool, &self.residency, &forward.pool)
        else {
            return Ok(());
        };
        let f = forward.geometry.dims;
        let i = self.geometry.dims;
        let b = self.geometry.model_box.extent;
        let push = |mode: i32| RequestPush {
            fwd_dims: [f.x as i32, f.y as i32, f.z as i32, 0],
            inv_dims: [i.x as i32, i.y as i32, i.z as i32, mode],
            model_box: [b.x, b.y, b.z, 0.0],
        };
        ctx.submit("inverse grid residency", |rec| {
            rec.begin_label("inverse grid residency");
            pool.record_begin_frame(rec);
            rec.barrier(&[Barrier::Buffer {
                buffer: check_result,
                from: &[Access::ComputeWrite],
                to: &[Access::ComputeRead],
            }]);
            pool.record_settle(rec);
            // Release: mark per resident inverse brick, then compact.
            rec.bind_compute(release, set);
            rec.push(release, &push(0));
            rec.dispatch_indirect(&pool.bricks, RESIDENT_ARGS);
            pool.record_settle(rec);
            rec.push(release, &push(1));
            rec.dispatch([1, 1, 1]);
            pool.record_settle(rec);
            // Request around every resident forward brick, then allocate.
            rec.bind_compute(request, set);
            rec.push(request, &push(0));
            rec.dispatch_indirect(&fpool.bricks, RESIDENT_ARGS);
            pool.record_settle(rec);
            rec.barrier(&[Barrier::Buffer {
                buffer: check_result,
                from: &[Access::ComputeRead],
                to: &[Access::ComputeWrite],
            }]);
            pool.record_alloc(rec);
            rec.end_label();
            Ok(())
        })
    }

    /// Every texel to zero (the identity map): the whole image, or the whole atlas.
    pub fn clear(&self, ctx: &Context) -> Result<()> {
        clear(ctx, &self.image, Access::ComputeWrite)
    }

    pub fn is_bricked(&self) -> bool {
        self.pool.is_some()
    }

    /// Half precision (RGBA16F).
    pub fn is_half(&self) -> bool {
        self.image.format() == FORMAT_F16
    }

    pub fn precision(&self) -> Precision {
        if self.is_half() {
            Precision::F16
        } else {
            Precision::F32
        }
    }

    pub fn read(&self, ctx: &Context) -> Result<DisplacementField> {
        let texels: Vec<[f32; 4]> = if self.is_half() {
            let h: Vec<[half::f16; 4]> = ctx.read_image(&self.image, Access::ComputeWrite)?;
            h.iter().map(|t| t.map(half::f16::to_f32)).collect()
        } else {
            ctx.read_image(&self.image, Access::ComputeWrite)?
        };
        let Some(pool) = &self.pool else { return Ok(DisplacementField::from_texels(self.geometry, texels)) };
        Ok(super::forward::scatter(&pool.layout, self.geometry, &texels, &pool.resident(ctx)?))
    }

    pub fn bytes(&self) -> u64 {
        self.image.byte_size()
    }

    /// Bytes the dense inverse grid of the same dims and format takes.
    pub fn dense_bytes(&self) -> u64 {
        self.geometry.len() as u64 * self.precision().inverse_texel_bytes()
    }

    /// Bricked: allocations the pool has refused so far (0 when dense).
    pub fn refused(&mut self, ctx: &Context) -> Result<u32> {
        BrickPool::refused_of(self.pool.as_mut(), ctx)
    }

    pub fn brick_stats(&mut self, ctx: &Context) -> Result<Option<BrickStats>> {
        BrickPool::stats_of(self.pool.as_mut(), ctx)
    }
}

pub const FORMAT_F16: vk::Format = vk::Format::R16G16B16A16_SFLOAT;

fn format_of(p: Precision) -> vk::Format {
    match p {
        Precision::F32 => super::forward::FORMAT,
        Precision::F16 => FORMAT_F16,
    }
}

fn clear(ctx: &Context, image: &Image, from: Access) -> Result<()> {
    ctx.submit("clear inverse grid", |rec| {
        rec.image_barrier(image, &[from], &[Access::TransferWrite]);
        rec.clear_image(image, [0.0; 4]);
        rec.image_barrier(image, &[Access::TransferWrite], &[Access::ComputeWrite]);
        Ok(())
    })
}
