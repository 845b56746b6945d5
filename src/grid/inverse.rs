//! The inverse deformation grid on the GPU: per element the inverse displacement `u(y) = x - y`
//! (model units) and, in `w`, the final residual of its inversion in units of the forward grid's
//! smallest spacing, in RGBA32F or (`grid.precision = "f16"`) RGBA16F. Dense: one 3D image. Bricked: an atlas of a brick pool, resident
//! where deformed tissue can map to (`inverse_request.comp`); elsewhere `u = 0`. The image rests
//! in `Access::ComputeWrite`, the pool's page table and bookkeeping in `POOL_REST`.

use bytemuck::{Pod, Zeroable};

use ash::vk;

use crate::error::Result;
use crate::grid::bricks::{BrickLayout, BrickPool, BrickStats, RESIDENT_ARGS};
use crate::grid::{DisplacementField, ForwardGrid, GridGeometry};
use crate::scene::Precision;
use crate::shaders;
use crate::vk::{Access, Barrier, BindingKind, Bound, Buffer, ComputePipeline, Context, DescriptorSet, Image};

pub struct InverseGrid {
    pub geometry: GridGeometry,
    pub image: Image,
    pub pool: Option<BrickPool>,
    request: Option<(ComputePipeline, Option<DescriptorSet>)>,
}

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
        Ok(Self { geometry, image, pool: None, request: None })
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
        let request = ComputePipeline::new(
            ctx,
            "inverse residency",
            shaders::INVERSE_REQUEST_COMP,
            &[
                BindingKind::StorageImage,
                BindingKind::StorageBuffer,
                BindingKind::StorageBuffer,
                BindingKind::StorageBuffer,
            ],
            std::mem::size_of::<RequestPush>() as u32,
            &layout.spec([1, 1, 1]),
        )?;
        Ok(Self { geometry, image, pool: Some(pool), request: Some((request, None)) })
    }

    /// Binds the residency step to the forward pool and the constraint check's result.
    pub fn attach(&mut self, ctx: &Context, forward: &ForwardGrid, check_result: &Buffer) -> Result<()> {
        let (Some(pool), Some((pipeline, set)), Some(fpool)) = (&self.pool, &mut self.request, &forward.pool) else {
            return Ok(());
        };
        *set = Some(DescriptorSet::new(
            ctx,
            pipeline,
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

    /// Bricked: makes resident the inverse bricks that the forward grid's resident bricks can
    /// map to (after the constraint check measured the largest displacement). Inverse bricks are
    /// never released, so warm starts keep their state.
    pub fn update_residency(&self, ctx: &Context, forward: &ForwardGrid, check_result: &Buffer) -> Result<()> {
        let (Some(pool), Some((pipeline, Some(set))), Some(fpool)) = (&self.pool, &self.request, &forward.pool) else {
            return Ok(());
        };
        let f = forward.geometry.dims;
        let i = self.geometry.dims;
        let b = self.geometry.model_box.extent;
        let push = RequestPush {
            fwd_dims: [f.x as i32, f.y as i32, f.z as i32, 0],
            inv_dims: [i.x as i32, i.y as i32, i.z as i32, 0],
            model_box: [b.x, b.y, b.z, 0.0],
        };
        ctx.submit("inverse grid residency", |rec| {
            rec.begin_label("inverse grid residency");
            rec.barrier(&[
                Barrier::Buffer { buffer: check_result, from: &[Access::ComputeWrite], to: &[Access::ComputeRead] },
                Barrier::Buffer {
                    buffer: &pool.bricks,
                    from: &super::bricks::POOL_REST,
                    to: &[Access::ComputeReadWrite],
                },
            ]);
            rec.bind_compute(pipeline, set);
            rec.push(pipeline, &push);
            rec.dispatch_indirect(&fpool.bricks, RESIDENT_ARGS);
            rec.barrier(&[
                Barrier::Buffer {
                    buffer: &pool.bricks,
                    from: &[Access::ComputeReadWrite],
                    to: &super::bricks::POOL_REST,
                },
                Barrier::Buffer { buffer: check_result, from: &[Access::ComputeRead], to: &[Access::ComputeWrite] },
            ]);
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
