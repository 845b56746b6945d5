//! The inverse deformation grid on the GPU: per element the inverse displacement `u(y) = x - y`
//! (model units) and, in `w`, the final residual of its inversion in units of the forward grid's
//! smallest spacing, in RGBA32F or (`grid.precision = "f16"`) RGBA16F. Dense: one 3D image. Bricked: an atlas of a brick pool, resident
//! where deformed tissue can map to (`inverse_request.comp`); elsewhere `u = 0`.

use bytemuck::{Pod, Zeroable};

use ash::vk;

use super::Precision;
use crate::error::Result;
use crate::grid::bricks::{BrickLayout, BrickPool, BrickStats, PoolLimits, RESIDENT_ARGS};
use crate::grid::{DisplacementField, ForwardGrid, GridGeometry};
use crate::shaders;
use crate::vk::{Bound, Buffer, ComputePipeline, Context, DescriptorSet, Image};

pub struct InverseGrid {
    pub geometry: GridGeometry,
    pub image: Image,
    storage: Storage,
}

/// Dense, or bricked with its pool and residency step: one value, so that a bricked grid
/// without either cannot be built.
enum Storage {
    Dense,
    Bricked(Box<Bricked>),
}

struct Bricked {
    pool: BrickPool,
    /// The residency step (release, then request); its set is bound by [`InverseGrid::attach`].
    residency: Residency,
}

struct Residency {
    release: ComputePipeline,
    request: ComputePipeline,
    /// The same bindings serve both pipelines (same layout).
    set: Option<DescriptorSet>,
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
        clear(ctx, &image)?;
        Ok(Self { geometry, image, storage: Storage::Dense })
    }

    /// A bricked inverse grid with room for up to `capacity` resident bricks, starting with one
    /// growth step (`chunk`, see [`BrickLayout::new`]).
    pub fn new_bricked(
        ctx: &Context,
        geometry: GridGeometry,
        brick: u32,
        (capacity, chunk): (u32, Option<u32>),
        precision: Precision,
    ) -> Result<Self> {
        let layout = BrickLayout::new(geometry.dims, brick, capacity, chunk, PoolLimits::of(ctx.info()))?;
        let image = Image::storage_3d(ctx, "inverse pool", layout.atlas_extent(), format_of(precision))?;
        // No clear: the inversion writes every element of a resident brick, starting a fresh
        // slot from u = 0 (`invert.comp`), and nothing reads a slot that is not resident.
        let texel = precision.inverse_texel_bytes();
        let pool = BrickPool::new(ctx, "inverse", layout, texel * u64::from(brick).pow(3), texel)?;
        let pipeline = |name: &str, shader: &crate::shaders::Shader| {
            ComputePipeline::new(ctx, name, shader, std::mem::size_of::<RequestPush>() as u32, &layout.spec([1, 1, 1]))
        };
        let residency = Residency {
            release: pipeline("inverse release", &shaders::INVERSE_RELEASE_COMP)?,
            request: pipeline("inverse residency", &shaders::INVERSE_REQUEST_COMP)?,
            set: None,
        };
        Ok(Self { geometry, image, storage: Storage::Bricked(Box::new(Bricked { pool, residency })) })
    }

    /// Bricked: the pool (page table, bookkeeping); None when dense.
    pub fn pool(&self) -> Option<&BrickPool> {
        match &self.storage {
            Storage::Dense => None,
            Storage::Bricked(b) => Some(&b.pool),
        }
    }

    pub fn pool_mut(&mut self) -> Option<&mut BrickPool> {
        match &mut self.storage {
            Storage::Dense => None,
            Storage::Bricked(b) => Some(&mut b.pool),
        }
    }

    /// Binds the residency step to the forward pool and the constraint check's result.
    pub fn attach(&mut self, ctx: &Context, forward: &ForwardGrid, check_result: &Buffer) -> Result<()> {
        let (Storage::Bricked(b), Some(fpool)) = (&mut self.storage, forward.pool()) else {
            return Ok(());
        };
        let (pool, r) = (&b.pool, &mut b.residency);
        r.set = Some(DescriptorSet::new(
            ctx,
            &r.request,
            "inverse residency set",
            &[
                ("page_table", Bound::StorageImage(&pool.page)),
                ("Bricks", Bound::StorageBuffer(&pool.bricks)),
                ("ForwardBricks", Bound::StorageBuffer(&fpool.bricks)),
                ("Check", Bound::StorageBuffer(check_result)),
            ],
        )?);
        Ok(())
    }

    /// Bricked: grows the pool by one step ([`BrickLayout::grown`]): a new atlas with the old
    /// one copied in, the free stack extended. False when dense or at the budget. The sets
    /// that bind the atlas must be made again (the inversion's; the renderer's follow by id).
    pub fn grow(&mut self, ctx: &Context) -> Result<bool> {
        let Storage::Bricked(b) = &mut self.storage else { return Ok(false) };
        let Some(to) = b.pool.layout.grown() else { return Ok(false) };
        let image = Image::storage_3d(ctx, "inverse pool", to.atlas_extent(), self.image.format())?;
        let extent = b.pool.layout.atlas_extent();
        let old = &self.image;
        ctx.submit("inverse pool growth", |rec| {
            rec.copy_image_region(old, &image, [0; 3], extent);
            Ok(())
        })?;
        b.pool.grow(ctx, to)?;
        self.image = image;
        Ok(true)
    }

    /// Bricked, once per frame: the inverse bricks that no resident forward brick reaches any
    /// more are released (u = 0 there, as for a brick that is not resident), then those the
    /// forward grid's resident bricks can map to are made resident (after the constraint check
    /// measured the largest displacement). Refusals are counted once per brick per frame.
    /// `first_of_frame`: this frame's first residency step (again after a growth: false), which
    /// notes where the frame's allocations begin in the resident list (`first_fresh`: those
    /// bricks start a warm-started inversion cold).
    pub fn update_residency(&self, ctx: &Context, forward: &ForwardGrid, first_of_frame: bool) -> Result<()> {
        let (Storage::Bricked(b), Some(fpool)) = (&self.storage, forward.pool()) else {
            return Ok(());
        };
        let Bricked { pool, residency: Residency { release, request, set } } = &**b;
        let set = set.as_ref().ok_or_else(|| crate::error::Error::Check("bricked inverse grid not attached".into()))?;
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
            // Release: mark per resident inverse brick, then compact.
            rec.bind_compute(release, set);
            rec.push(release, &push(0));
            rec.dispatch_indirect(&pool.bricks, RESIDENT_ARGS);
            rec.push(release, &push(if first_of_frame { 2 } else { 1 }));
            rec.dispatch([1, 1, 1]);
            // Request around every resident forward brick, then allocate.
            rec.bind_compute(request, set);
            rec.push(request, &push(0));
            rec.dispatch_indirect(&fpool.bricks, RESIDENT_ARGS);
            pool.record_alloc(rec);
            rec.end_label();
            Ok(())
        })
    }

    /// Back to the identity map: every texel zero when dense; bricked, every brick released
    /// (the pool as new; a fresh slot starts from u = 0).
    pub fn clear(&self, ctx: &Context) -> Result<()> {
        match self.pool() {
            Some(p) => p.reset(ctx),
            None => clear(ctx, &self.image),
        }
    }

    pub fn is_bricked(&self) -> bool {
        matches!(self.storage, Storage::Bricked(_))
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
            let h: Vec<[half::f16; 4]> = ctx.read_image(&self.image)?;
            h.iter().map(|t| t.map(half::f16::to_f32)).collect()
        } else {
            ctx.read_image(&self.image)?
        };
        let Some(pool) = self.pool() else { return Ok(DisplacementField::from_texels(self.geometry, texels)) };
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
        BrickPool::refused_of(self.pool_mut(), ctx)
    }

    pub fn brick_stats(&mut self, ctx: &Context) -> Result<Option<BrickStats>> {
        BrickPool::stats_of(self.pool_mut(), ctx)
    }
}

pub const FORMAT_F16: vk::Format = vk::Format::R16G16B16A16_SFLOAT;

fn format_of(p: Precision) -> vk::Format {
    match p {
        Precision::F32 => super::forward::FORMAT,
        Precision::F16 => FORMAT_F16,
    }
}

fn clear(ctx: &Context, image: &Image) -> Result<()> {
    ctx.submit("clear inverse grid", |rec| {
        rec.clear_image(image, [0.0; 4]);
        Ok(())
    })
}
