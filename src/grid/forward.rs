//! The forward deformation grid on the GPU: two RGBA32F 3D storage images for ping-pong, and the
//! deformation-start image. Dense: the images are the grid. Bricked: they are the atlases of a
//! brick pool (`grid::bricks`), and only resident bricks have memory.
//!
//! Between deformations the two ping-pong images agree texel for texel; a deformation keeps that
//! true (stages::passes). Each image and buffer carries its own last access, from which every
//! barrier is derived (`vk::Recorder`): nothing here says where a resource "rests".

use bytemuck::{Pod, Zeroable};

use crate::error::{Error, Result};
use crate::grid::bricks::{BrickLayout, BrickPool, BrickStats, PoolLimits, FRESH_ARGS, RESIDENT_ARGS};
use crate::grid::{DisplacementField, GridGeometry};
use crate::shaders;
use crate::vk::{vk, Bound, ComputePipeline, Context, DescriptorSet, Image, Named, Recorder};

pub const FORMAT: vk::Format = vk::Format::R32G32B32A32_SFLOAT;
/// The material atlas of a bricked grid: R32_UINT, a storage format every device has.
pub const MATERIAL_FORMAT: vk::Format = vk::Format::R32_UINT;

pub struct ForwardGrid {
    pub geometry: GridGeometry,
    images: [Image; 2],
    /// Each element's displacement when the current ChainMail deformation began, written the
    /// first time it moves in that deformation (ChainMail's conflict rule measures from it).
    start: Image,
    current: usize,
    storage: Storage,
}

/// Dense, or bricked with everything bricks need: one value, so that a bricked grid without
/// its pool or upkeep cannot be built.
enum Storage {
    Dense,
    Bricked(Box<Bricked>),
}

struct Bricked {
    /// The page table and the bookkeeping.
    pool: BrickPool,
    /// Each resident element's material (R32_UINT, the atlases' layout), written when its
    /// brick becomes resident (`brick_init.comp`): the tissue of a bricked grid is classified
    /// brick by brick, never for the whole grid (`tissue.glsl`).
    materials: Image,
    /// Undoing a deformation (`brick_restore.comp`) and releasing bricks at rest
    /// (`brick_release.comp`).
    upkeep: Upkeep,
    /// The initialiser of fresh bricks, which reads the tissue: made by `attach_tissue`, right
    /// after the grid (the tissue needs the grid's geometry first).
    init: Option<(ComputePipeline, DescriptorSet)>,
}

impl Bricked {
    fn init(&self) -> Result<&(ComputePipeline, DescriptorSet)> {
        self.init.as_ref().ok_or_else(|| Error::Check("bricked grid without tissue (attach_tissue)".into()))
    }
}

struct Upkeep {
    restore: ComputePipeline,
    restore_set: DescriptorSet,
    release: ComputePipeline,
    release_set: DescriptorSet,
}

impl Upkeep {
    /// The restore and release sets over the pool's atlases.
    fn sets(
        ctx: &Context,
        (restore, release): (&ComputePipeline, &ComputePipeline),
        pool: &BrickPool,
        images: &[Image; 2],
        start: &Image,
    ) -> Result<(DescriptorSet, DescriptorSet)> {
        let restore_set = DescriptorSet::new(
            ctx,
            restore,
            "forward brick restore set",
            &[
                ("page_table", Bound::StorageImage(&pool.page)),
                ("Bricks", Bound::StorageBuffer(&pool.bricks)),
                ("pool_a", Bound::StorageImage(&images[0])),
                ("pool_b", Bound::StorageImage(&images[1])),
                ("pool_start", Bound::StorageImage(start)),
            ],
        )?;
        // Between submissions both ping-pong atlases agree: release reads A.
        let release_set = DescriptorSet::new(
            ctx,
            release,
            "forward brick release set",
            &[
                ("page_table", Bound::StorageImage(&pool.page)),
                ("Bricks", Bound::StorageBuffer(&pool.bricks)),
                ("pool", Bound::StorageImage(&images[0])),
            ],
        )?;
        Ok((restore_set, release_set))
    }
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct ReleasePush {
    grid_dims: [i32; 4],
    tol: [f32; 4],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct GridPush {
    grid_dims: [i32; 4],
}

impl ForwardGrid {
    /// Both images at rest: zero displacement, no flags.
    pub fn new(ctx: &Context, geometry: GridGeometry) -> Result<Self> {
        let e = geometry.dims.to_array();
        let images = [
            Image::storage_3d(ctx, "forward grid A", e, FORMAT)?,
            Image::storage_3d(ctx, "forward grid B", e, FORMAT)?,
        ];
        let start = Image::storage_3d(ctx, "forward grid deformation start", e, FORMAT)?;
        ctx.submit("clear forward grid", |rec| {
            for img in images.iter().chain([&start]) {
                rec.clear_image(img, [0.0; 4]);
            }
            Ok(())
        })?;
        Ok(Self { geometry, images, start, current: 0, storage: Storage::Dense })
    }

    /// A bricked grid with room for up to `capacity` resident bricks of `brick`³ elements,
    /// starting with one growth step (`chunk` slots, see [`BrickLayout::new`]); nothing is
    /// resident yet. `attach_tissue` must follow before any pass runs.
    pub fn new_bricked(
        ctx: &Context,
        geometry: GridGeometry,
        brick: u32,
        capacity: u32,
        chunk: Option<u32>,
    ) -> Result<Self> {
        let layout = BrickLayout::new(geometry.dims, brick, capacity, chunk, PoolLimits::of(ctx.info()))?;
        let [a, b, start, materials] = Self::atlases(ctx, &layout)?;
        let slot_bytes = 3 * layout.slot_bytes() + 4 * u64::from(layout.brick).pow(3);
        let pool = BrickPool::new(ctx, "forward", layout, slot_bytes, 48)?;
        let spec = pool.layout.spec([1, 1, 1]);
        let pipeline = |name: &str, shader, push: usize| ComputePipeline::new(ctx, name, shader, push as u32, &spec);
        let restore = pipeline("forward brick restore", &shaders::BRICK_RESTORE_COMP, std::mem::size_of::<GridPush>())?;
        let release =
            pipeline("forward brick release", &shaders::BRICK_RELEASE_COMP, std::mem::size_of::<ReleasePush>())?;
        let images = [a, b];
        let (restore_set, release_set) = Upkeep::sets(ctx, (&restore, &release), &pool, &images, &start)?;
        let upkeep = Upkeep { restore, restore_set, release, release_set };
        let storage = Storage::Bricked(Box::new(Bricked { pool, materials, upkeep, init: None }));
        Ok(Self { geometry, images, start, current: 0, storage })
    }

    /// A pool's atlases at its capacity: A, B, start (RGBA32F) and the materials (R32_UINT).
    /// No clear: brick_init.comp writes every texel of a slot when it becomes resident, and
    /// nothing reads a slot that is not. Memory the deformation never reaches is never written
    /// (on lavapipe, where device memory is host memory, never touched either).
    fn atlases(ctx: &Context, layout: &BrickLayout) -> Result<[Image; 4]> {
        let e = layout.atlas_extent();
        Ok([
            Image::storage_3d(ctx, "forward pool A", e, FORMAT)?,
            Image::storage_3d(ctx, "forward pool B", e, FORMAT)?,
            Image::storage_3d(ctx, "forward pool deformation start", e, FORMAT)?,
            Image::storage_3d(ctx, "forward pool materials", e, MATERIAL_FORMAT)?,
        ])
    }

    /// Bricked: whether [`Self::grow`] would grow the pool (it is under its budget).
    pub fn can_grow(&self) -> bool {
        match &self.storage {
            Storage::Bricked(b) => b.pool.layout.grown().is_some(),
            _ => false,
        }
    }

    /// Bricked: grows the pool by one step ([`BrickLayout::grown`]: double, up to the budget):
    /// new atlases, the old ones copied into them (every slot keeps its texels), the free stack
    /// extended, and this grid's own sets made again (`sources` as for `attach_tissue`). False
    /// when dense or at the budget. Every other set that binds the atlases must be made again
    /// (`Engine` does it): the old images are dropped here.
    pub fn grow(&mut self, ctx: &Context, sources: &[Named<'_>]) -> Result<bool> {
        let Storage::Bricked(b) = &mut self.storage else { return Ok(false) };
        let Some(to) = b.pool.layout.grown() else { return Ok(false) };
        let [a, bb, start, materials] = Self::atlases(ctx, &to)?;
        let extent = b.pool.layout.atlas_extent();
        let (old_images, old_start, old_materials) = (&self.images, &self.start, &b.materials);
        ctx.submit("forward pool growth", |rec| {
            for (from, to) in
                [(&old_images[0], &a), (&old_images[1], &bb), (old_start, &start), (old_materials, &materials)]
            {
                rec.copy_image_region(from, to, [0; 3], extent);
            }
            Ok(())
        })?;
        b.pool.grow(ctx, to)?;
        self.images = [a, bb];
        self.start = start;
        b.materials = materials;
        let u = &mut b.upkeep;
        (u.restore_set, u.release_set) =
            Upkeep::sets(ctx, (&u.restore, &u.release), &b.pool, &self.images, &self.start)?;
        if b.init.is_some() {
            self.attach_tissue(ctx, sources)?;
        }
        Ok(true)
    }

    pub fn is_bricked(&self) -> bool {
        matches!(self.storage, Storage::Bricked(_))
    }

    /// Bricked: the pool (page table, bookkeeping); None when dense.
    pub fn pool(&self) -> Option<&BrickPool> {
        self.bricked().map(|b| &b.pool)
    }

    fn bricked(&self) -> Option<&Bricked> {
        match &self.storage {
            Storage::Dense => None,
            Storage::Bricked(b) => Some(b),
        }
    }

    /// Bricked: the material atlas (see `Bricked::materials`); None when dense.
    pub fn material_atlas(&self) -> Option<&Image> {
        self.bricked().map(|b| &b.materials)
    }

    /// Creates the initialiser of fresh bricks, which classifies their elements (materials and
    /// fixed flags) from the tissue's source.
    /// `sources`: the tissue's bindings but the material atlas (`TissueImage::sources`).
    pub fn attach_tissue(&mut self, ctx: &Context, sources: &[Named<'_>]) -> Result<()> {
        let Storage::Bricked(bricked) = &self.storage else { return Ok(()) };
        let pool = &bricked.pool;
        let pipeline = ComputePipeline::new(
            ctx,
            "forward brick init",
            &shaders::BRICK_INIT_COMP,
            std::mem::size_of::<GridPush>() as u32,
            &pool.layout.spec([1, 1, 1]),
        )?;
        let mut bound = vec![
            ("page_table", Bound::StorageImage(&pool.page)),
            ("Bricks", Bound::StorageBuffer(&pool.bricks)),
            ("pool_a", Bound::StorageImage(&self.images[0])),
            ("pool_b", Bound::StorageImage(&self.images[1])),
            ("pool_start", Bound::StorageImage(&self.start)),
        ];
        bound.push(("material_atlas", Bound::StorageImage(&bricked.materials)));
        bound.extend(sources.iter().copied());
        let set = DescriptorSet::new(ctx, &pipeline, "forward brick init set", &bound)?;
        if let Storage::Bricked(b) = &mut self.storage {
            b.init = Some((pipeline, set));
        }
        Ok(())
    }

    /// Bricked: records the allocation step and the initialisation of the bricks it made
    /// resident (both ping-pong atlases, rest texels with the fixed flags). No-op when dense.
    pub fn record_grow(&self, rec: &mut Recorder<'_>) -> Result<()> {
        let Some(b) = self.bricked() else { return Ok(()) };
        let (pool, (pipeline, set)) = (&b.pool, b.init()?);
        pool.record_alloc(rec);
        rec.bind_compute(pipeline, set);
        let d = self.geometry.dims;
        rec.push(pipeline, &GridPush { grid_dims: [d.x as i32, d.y as i32, d.z as i32, 0] });
        rec.dispatch_indirect(&pool.bricks, FRESH_ARGS);
        Ok(())
    }

    /// Bricked: makes resident the bricks that each element of `elements` and its six
    /// neighbours lie in (a grab's pins), and no others: two pinned sets far apart request their
    /// own bricks, not the box between them. One submission.
    pub fn make_resident_around(&self, ctx: &Context, elements: &[glam::UVec3]) -> Result<()> {
        let Some(pool) = self.pool() else { return Ok(()) };
        let l = &pool.layout;
        let d = self.geometry.dims;
        let mut bricks = std::collections::BTreeSet::new();
        for &e in elements {
            bricks.insert(l.brick_of(e));
            let lo = e.saturating_sub(glam::UVec3::ONE);
            let hi = (e + 1).min(d - 1);
            for c in [lo, hi] {
                for a in 0..3 {
                    let mut q = e;
                    q[a] = c[a];
                    bricks.insert(l.brick_of(q));
                }
            }
        }
        let bricks: Vec<u32> = bricks.into_iter().collect();
        for chunk in bricks.chunks(16384) {
            self.make_resident_bricks(ctx, chunk)?;
        }
        Ok(())
    }

    /// Bricked: the start of a frame for the pool (bricks refused last frame may be asked for
    /// again; `full` is cleared).
    pub fn begin_frame(&self, ctx: &Context) -> Result<()> {
        match self.pool() {
            Some(p) => p.begin_frame(ctx),
            None => Ok(()),
        }
    }

    /// Bricked: makes the given bricks (indices, each once, at most 16384) resident.
    fn make_resident_bricks(&self, ctx: &Context, bricks: &[u32]) -> Result<()> {
        let Some(b) = self.bricked() else { return Ok(()) };
        let pool = &b.pool;
        ctx.submit("make bricks resident", |rec| {
            pool.record_host_requests(rec, bricks)?;
            // record_grow without the second allocation: run the initialiser.
            let (pipeline, set) = b.init()?;
            rec.bind_compute(pipeline, set);
            let d = self.geometry.dims;
            rec.push(pipeline, &GridPush { grid_dims: [d.x as i32, d.y as i32, d.z as i32, 0] });
            rec.dispatch_indirect(&pool.bricks, FRESH_ARGS);
            Ok(())
        })
    }

    /// Bricked: undoes the deformation whose first pass is `first_pass` (and the grab before it)
    /// in every resident brick, both ping-pong atlases (see `brick_restore.comp`).
    pub fn restore(&self, ctx: &Context, first_pass: u32) -> Result<()> {
        let Some(Bricked { pool, upkeep: u, .. }) = self.bricked() else { return Ok(()) };
        let d = self.geometry.dims;
        ctx.submit("restore the state before the deformation", |rec| {
            rec.bind_compute(&u.restore, &u.restore_set);
            rec.push(&u.restore, &GridPush { grid_dims: [d.x as i32, d.y as i32, d.z as i32, first_pass as i32] });
            rec.dispatch_indirect(&pool.bricks, RESIDENT_ARGS);
            Ok(())
        })
    }

    /// Bricked: releases every resident brick whose elements, and those just across its faces,
    /// are unpinned and within `tol_h` * h of rest; their slots return to the free stack.
    pub fn release_at_rest(&self, ctx: &Context, tol_h: f32) -> Result<()> {
        let Some(Bricked { pool, upkeep: u, .. }) = self.bricked() else { return Ok(()) };
        let d = self.geometry.dims;
        let h = self.geometry.spacing() * tol_h;
        let push =
            |mode| ReleasePush { grid_dims: [d.x as i32, d.y as i32, d.z as i32, mode], tol: [h.x, h.y, h.z, 0.0] };
        ctx.submit("release bricks at rest", |rec| {
            rec.bind_compute(&u.release, &u.release_set);
            rec.push(&u.release, &push(0));
            rec.dispatch_indirect(&pool.bricks, RESIDENT_ARGS);
            rec.push(&u.release, &push(1));
            rec.dispatch([1, 1, 1]);
            Ok(())
        })
    }

    /// Bricked: allocations the pool has refused so far (0 when dense).
    pub fn refused(&mut self, ctx: &Context) -> Result<u32> {
        BrickPool::refused_of(self.pool_mut(), ctx)
    }

    pub fn brick_stats(&mut self, ctx: &Context) -> Result<Option<BrickStats>> {
        BrickPool::stats_of(self.pool_mut(), ctx)
    }

    pub fn pool_mut(&mut self) -> Option<&mut BrickPool> {
        match &mut self.storage {
            Storage::Dense => None,
            Storage::Bricked(b) => Some(&mut b.pool),
        }
    }

    /// The image holding the latest state.
    pub fn current(&self) -> &Image {
        &self.images[self.current]
    }

    /// The other ping-pong image.
    pub fn other(&self) -> &Image {
        &self.images[1 - self.current]
    }

    pub fn images(&self) -> (&Image, &Image) {
        (&self.images[0], &self.images[1])
    }

    /// Index (0 = A, 1 = B) of the image holding the latest state.
    pub fn current_index(&self) -> usize {
        self.current
    }

    pub fn image(&self, index: usize) -> &Image {
        &self.images[index]
    }

    /// The deformation-start image (see the field).
    pub fn start(&self) -> &Image {
        &self.start
    }

    /// Records that the image `index` now holds the latest state.
    pub fn set_current(&mut self, index: usize) {
        self.current = index;
    }

    /// Replaces both images' contents (e.g. a saved state). Bricked: every brick holding a
    /// displaced or pinned element is made resident first (the pool must have room), then the
    /// atlases are written whole.
    pub fn upload(&self, ctx: &Context, field: &DisplacementField) -> Result<()> {
        let Some(pool) = self.pool() else {
            for img in &self.images {
                ctx.upload_image(img, &field.texels)?;
            }
            return Ok(());
        };
        let l = &pool.layout;
        let bricks = self.bricks_needed(field);
        for chunk in bricks.chunks(16384) {
            self.make_resident_bricks(ctx, chunk)?;
        }
        let resident = pool.resident(ctx)?;
        if resident.len() < bricks.len() {
            return Err(Error::input(
                "memory_budget",
                format!("the field needs {} bricks but the pool holds {}", bricks.len(), l.capacity),
            ));
        }
        let ext = l.atlas_extent();
        let mut atlas = vec![[0.0f32; 4]; ext.iter().map(|&e| e as usize).product()];
        gather(l, self.geometry, field, &resident, &mut atlas);
        for img in &self.images {
            ctx.upload_image(img, &atlas)?;
        }
        Ok(())
    }

    /// Bricked: the bricks holding a displaced or pinned element of `field` (what
    /// [`Self::upload`] makes resident); empty when dense.
    pub fn bricks_needed(&self, field: &DisplacementField) -> Vec<u32> {
        let Some(pool) = self.pool() else { return Vec::new() };
        let l = &pool.layout;
        let mut needed = vec![false; l.brick_count() as usize];
        for (i, t) in field.texels.iter().enumerate() {
            let pinned = field.flags(i) & crate::grid::field::PINNED_BIT != 0;
            if pinned || t[0] != 0.0 || t[1] != 0.0 || t[2] != 0.0 {
                needed[l.brick_of(self.geometry.coord(i)) as usize] = true;
            }
        }
        (0..l.brick_count()).filter(|&b| needed[b as usize]).collect()
    }

    pub fn read(&self, ctx: &Context) -> Result<DisplacementField> {
        let texels: Vec<[f32; 4]> = ctx.read_image(self.current())?;
        let Some(pool) = self.pool() else { return Ok(DisplacementField::from_texels(self.geometry, texels)) };
        Ok(scatter(&pool.layout, self.geometry, &texels, &pool.resident(ctx)?))
    }

    /// The elements of the resident bricks and their texels (a bricked grid too large to read
    /// back whole); `None` for a dense grid.
    pub fn read_resident(&self, ctx: &Context) -> Result<Option<ResidentTexels>> {
        let Some(pool) = self.pool() else { return Ok(None) };
        let texels: Vec<[f32; 4]> = ctx.read_image(self.current())?;
        let mut out = Vec::new();
        pool.layout.for_each_element(self.geometry.dims, &pool.resident(ctx)?, |e, t| out.push((e, texels[t])));
        Ok(Some(out))
    }

    /// Bricked: each resident element and its material from the material atlas; None when
    /// dense.
    pub fn read_resident_materials(&self, ctx: &Context) -> Result<Option<Vec<(glam::UVec3, u32)>>> {
        let (Some(pool), Some(atlas)) = (self.pool(), self.material_atlas()) else { return Ok(None) };
        let texels: Vec<u32> = ctx.read_image(atlas)?;
        let mut out = Vec::new();
        pool.layout.for_each_element(self.geometry.dims, &pool.resident(ctx)?, |e, t| out.push((e, texels[t])));
        Ok(Some(out))
    }

    /// Bytes of GPU memory the images take (the pools' full capacity when bricked, the
    /// material atlas included).
    pub fn bytes(&self) -> u64 {
        let materials = self.material_atlas().map_or(0, |m| m.byte_size());
        self.images.iter().map(|i| i.byte_size()).sum::<u64>() + self.start.byte_size() + materials
    }

    /// Bytes the dense grid of the same dims takes (three RGBA32F images).
    pub fn dense_bytes(&self) -> u64 {
        self.geometry.len() as u64 * 16 * 3
    }
}

/// Each resident element and its texel.
pub type ResidentTexels = Vec<(glam::UVec3, [f32; 4])>;

/// The inverse of `scatter`: each resident brick's elements of `field` into its atlas slot.
fn gather(
    l: &BrickLayout,
    geometry: GridGeometry,
    field: &DisplacementField,
    resident: &[(u32, u32)],
    atlas: &mut [[f32; 4]],
) {
    l.for_each_element(geometry.dims, resident, |e, t| atlas[t] = field.texels[geometry.index(e)]);
}

/// A dense field from an atlas's texels: each resident (brick, slot) copied to its place, the
/// rest at rest.
pub(crate) fn scatter(
    l: &BrickLayout,
    geometry: GridGeometry,
    atlas: &[[f32; 4]],
    resident: &[(u32, u32)],
) -> DisplacementField {
    let mut field = DisplacementField::at_rest(geometry);
    l.for_each_element(geometry.dims, resident, |e, t| field.texels[geometry.index(e)] = atlas[t]);
    field
}
