//! Bricked sparse storage: only the bricks (B³ elements) that the deformation reaches have
//! memory. A page table (one R32_UINT texel per brick) maps a brick to a slot of a pool or to
//! NOT_RESIDENT; a slot is a B³ block of 3D atlas images (one atlas per layer: the forward grid
//! has A, B and the deformation start). The bookkeeping (free stack, resident list, requests)
//! lives in one storage buffer whose header is `BrickState` (`shaders_glsl/bricks.glsl`).
//! Residency is driven by the GPU: passes request bricks across the faces their moves touch,
//! and `brick_alloc.comp` between passes makes them resident from the free stack.

use bytemuck::{Pod, Zeroable};
use glam::UVec3;
use serde::Serialize;

use crate::error::{Error, Result};
use crate::shaders;
use crate::vk::{vk, Access, Bound, Buffer, ComputePipeline, Context, DescriptorSet, Dim, Image, Recorder};

pub const NOT_RESIDENT: u32 = u32::MAX;

/// Pool budget when neither the scene nor the device suggests a smaller one, MiB.
pub const DEFAULT_MEMORY_BUDGET_MIB: f64 = 512.0;

/// Mirror of `BrickState` in `shaders_glsl/bricks.glsl`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Pod, Zeroable)]
pub struct BrickState {
    pub capacity: u32,
    pub free_count: u32,
    pub resident: u32,
    pub one_r: [u32; 2],
    pub peak: u32,
    pub requested: u32,
    pub fresh: u32,
    pub one_f: [u32; 2],
    pub full: u32,
    pub refused: u32,
    pub released: u32,
    pub allocated: u32,
    pub brick_count: u32,
    pub off_resident: u32,
    pub off_fresh: u32,
    pub off_slot_brick: u32,
    pub off_request_flag: u32,
    pub off_request_list: u32,
    /// Inverse pool: where in the resident list this frame's allocations begin.
    pub first_fresh: u32,
}

pub const STATE_WORDS: u32 = (std::mem::size_of::<BrickState>() / 4) as u32;
// Kernels that read another pool's header as raw words use these (bricks_page.glsl:
// BRICK_STATE_WORDS = 21, BRICK_FIRST_FRESH_WORD = 20; `resident` word 2, `off_resident` 15).
const _: () = assert!(STATE_WORDS == 21);
const _: () = assert!(std::mem::offset_of!(BrickState, first_fresh) == 20 * 4);
const _: () = assert!(std::mem::offset_of!(BrickState, resident) == 2 * 4);
const _: () = assert!(std::mem::offset_of!(BrickState, off_resident) == 15 * 4);
/// Byte offsets of the indirect arguments in the bookkeeping buffer.
pub const RESIDENT_ARGS: u64 = 8;
pub const FRESH_ARGS: u64 = 28;

/// The shape of a pool: brick size, brick grid, capacity and atlas arrangement.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct BrickLayout {
    /// Elements per brick side (8 or 16).
    pub brick: u32,
    pub grid_dims: [u32; 3],
    pub brick_dims: [u32; 3],
    /// Slots with memory now: whole growth steps, at most `max_capacity`.
    pub capacity: u32,
    /// Slots the budget allows; the bookkeeping is laid out for them.
    pub max_capacity: u32,
    /// Slots per growth step: one z-layer of the atlas.
    pub chunk: u32,
    /// Slots per atlas axis now: one wide, `chunk` high, a layer per step.
    pub atlas: [u32; 3],
}

/// Slots per growth step when the scene does not say (`grid.pool_chunk`).
pub const DEFAULT_CHUNK: u32 = 512;

/// The device limits a pool must respect.
#[derive(Clone, Copy, Debug)]
pub struct PoolLimits {
    /// maxImageDimension3D: the atlases and the page table.
    pub max_image_dim: u32,
    /// maxComputeWorkGroupCount[0]: passes over the resident bricks dispatch one workgroup per
    /// brick, so a pool never has more slots.
    pub max_groups: u32,
    /// maxStorageBufferRange: the bookkeeping is one storage buffer.
    pub max_buffer_range: u64,
}

impl PoolLimits {
    pub fn of(info: &crate::vk::DeviceInfo) -> Self {
        Self {
            max_image_dim: info.max_image_dimension_3d,
            max_groups: info.max_compute_work_group_count[0],
            max_buffer_range: u64::from(info.max_storage_buffer_range),
        }
    }

    /// Vulkan's required minimums are below these; tests use them.
    pub const LAVAPIPE: Self = Self { max_image_dim: 4096, max_groups: 65535, max_buffer_range: 1 << 27 };
}

impl BrickLayout {
    /// A pool of at most `capacity` slots that starts with one growth step of `chunk` slots
    /// (default [`DEFAULT_CHUNK`]; raised so that the budget's slots fit the atlas's depth).
    pub fn new(grid_dims: UVec3, brick: u32, capacity: u32, chunk: Option<u32>, limits: PoolLimits) -> Result<Self> {
        if brick != 8 && brick != 16 {
            return Err(Error::input("grid.brick", format!("must be 8 or 16, got {brick}")));
        }
        let max_image_dim = limits.max_image_dim;
        let brick_dims = (grid_dims + brick - 1) / brick;
        if brick_dims.max_element() > max_image_dim {
            return Err(Error::input(
                "grid.dims",
                format!("{brick_dims} bricks of {brick}^3 exceed the device's maxImageDimension3D of {max_image_dim} for the page table"),
            ));
        }
        let brick_count = brick_dims.as_u64vec3().element_product();
        if brick_count >= u64::from(u32::MAX) {
            return Err(Error::input("grid.dims", format!("{brick_count} bricks do not fit 32-bit brick indices")));
        }
        let capacity = (capacity as u64).min(brick_count).min(u64::from(limits.max_groups)).max(1) as u32;
        let words = u64::from(STATE_WORDS) + 4 * u64::from(capacity) + 2 * brick_count;
        if words * 4 > limits.max_buffer_range {
            return Err(Error::input(
                "grid.dims",
                format!(
                    "the bookkeeping of {brick_count} bricks of {brick}^3 takes {} MiB, over the device's \
                     maxStorageBufferRange of {} MiB: use 16^3 bricks or a smaller grid",
                    (words * 4) >> 20,
                    limits.max_buffer_range >> 20
                ),
            ));
        }
        let per_axis = (max_image_dim / brick).max(1);
        // Slots stacked along y, then z, one slot wide: a slot's rows are contiguous in memory
        // on a linear layout (lavapipe's), so a slot touches B runs of B rows, not B² rows
        // spread over the atlas's width (the memory a used slot pulls in, and its cache lines).
        // A growth step adds a z-layer of `chunk` slots, so slots keep their texels.
        // A layer wider than one slot only where one slot wide cannot hold the budget's slots in
        // maxImageDimension3D layers (devices with small 3D images).
        let slots_per_layer = per_axis * per_axis;
        let want = chunk.unwrap_or(DEFAULT_CHUNK).max(capacity.div_ceil(per_axis)).min(capacity).max(1);
        if want > slots_per_layer || capacity.div_ceil(want.min(slots_per_layer)) > per_axis {
            return Err(Error::input(
                "memory_budget",
                format!("{capacity} bricks of {brick}^3 do not fit one 3D atlas of {max_image_dim}^3 texels"),
            ));
        }
        let ax = want.div_ceil(per_axis);
        let ay = want.div_ceil(ax);
        let chunk = ax * ay;
        Ok(Self {
            brick,
            grid_dims: grid_dims.to_array(),
            brick_dims: brick_dims.to_array(),
            capacity: chunk.min(capacity),
            max_capacity: capacity,
            chunk,
            atlas: [ax, ay, 1],
        })
    }

    /// The same pool grown to at least `want` slots (whole steps, at most `max_capacity`).
    pub fn with_capacity(&self, want: u32) -> Self {
        let layers = want.min(self.max_capacity).div_ceil(self.chunk).max(1);
        let [ax, ay, _] = self.atlas;
        Self { capacity: (layers * self.chunk).min(self.max_capacity), atlas: [ax, ay, layers], ..*self }
    }

    /// The next growth step: double, at most `max_capacity`; None when at it.
    pub fn grown(&self) -> Option<Self> {
        (self.capacity < self.max_capacity).then(|| self.with_capacity(self.capacity.saturating_mul(2)))
    }

    pub fn brick_count(&self) -> u32 {
        self.brick_dims.iter().product()
    }

    /// Texels of one atlas.
    pub fn atlas_extent(&self) -> [u32; 3] {
        self.atlas.map(|a| a * self.brick)
    }

    /// Bytes of one slot of one RGBA32F layer.
    pub fn slot_bytes(&self) -> u64 {
        16 * (self.brick as u64).pow(3)
    }

    /// The specialization constants 3..=5 of `bricks.glsl`, after the workgroup size 0..=2.
    pub fn spec(&self, local: [u32; 3]) -> [u32; 6] {
        [local[0], local[1], local[2], self.brick, self.atlas[0], self.atlas[1]]
    }

    pub fn brick_of(&self, e: UVec3) -> u32 {
        let b = e / self.brick;
        b.x + self.brick_dims[0] * (b.y + self.brick_dims[1] * b.z)
    }

    pub fn brick_coord(&self, b: u32) -> UVec3 {
        let [nx, ny, _] = self.brick_dims;
        UVec3::new(b % nx, (b / nx) % ny, b / (nx * ny))
    }

    /// Calls `f(element, atlas texel index)` for every element of the grid (dims `g`) inside
    /// the resident (brick, slot) pairs.
    pub fn for_each_element(&self, g: UVec3, resident: &[(u32, u32)], mut f: impl FnMut(UVec3, usize)) {
        let ext = self.atlas_extent();
        for &(b, slot) in resident {
            let base = self.brick_coord(b) * self.brick;
            let origin = self.slot_origin(slot);
            for z in 0..self.brick {
                for y in 0..self.brick {
                    for x in 0..self.brick {
                        let local = UVec3::new(x, y, z);
                        let e = base + local;
                        if e.cmpge(g).any() {
                            continue;
                        }
                        let t = origin + local;
                        f(e, (t.x + ext[0] * (t.y + ext[1] * t.z)) as usize);
                    }
                }
            }
        }
    }

    /// The atlas box (origin, extent in texels) holding slots `0..n`. The free stack hands out
    /// the lowest slot never used only when every slot below it is in use, so every slot ever
    /// used lies below the pool's `peak`: `used_box(peak)` covers them all.
    pub fn used_box(&self, n: u32) -> ([u32; 3], [u32; 3]) {
        let n = n.min(self.capacity);
        if n == 0 {
            return ([0; 3], [0; 3]);
        }
        let [ax, ay, _] = self.atlas;
        let per_layer = ax * ay;
        let layers = n.div_ceil(per_layer);
        let rows = if layers == 1 { n.div_ceil(ax) } else { ay };
        let cols = if rows == 1 { n } else { ax };
        ([0; 3], [cols * self.brick, rows * self.brick, layers * self.brick])
    }

    /// Atlas origin (texels) of slot `s`.
    pub fn slot_origin(&self, s: u32) -> UVec3 {
        let [ax, ay, _] = self.atlas;
        UVec3::new(s % ax, (s / ax) % ay, s / (ax * ay)) * self.brick
    }
}

/// Residency figures of one pool.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct BrickStats {
    pub brick: u32,
    /// Slots with memory now, and the most the budget allows.
    pub capacity: u32,
    pub max_capacity: u32,
    pub resident: u32,
    pub peak: u32,
    pub allocated: u32,
    pub released: u32,
    /// Allocations refused because the pool was full.
    pub refused: u32,
    pub full: bool,
    /// Bytes of the resident bricks (all layers) and what the dense grid would take.
    pub resident_bytes: u64,
    pub peak_bytes: u64,
    pub dense_bytes: u64,
    /// Bytes the pool reserves now (all layers at its capacity, page table, bookkeeping).
    pub reserved_bytes: u64,
}

/// A pool's page table and bookkeeping; its atlases are owned by the grid that uses it.
pub struct BrickPool {
    pub layout: BrickLayout,
    pub page: Image,
    pub bricks: Buffer,
    readback: Buffer,
    alloc: ComputePipeline,
    alloc_set: DescriptorSet,
    /// Bytes of one slot over every atlas that uses the pool.
    slot_bytes: u64,
    /// Bytes per element of the dense grid the pool stands for.
    dense_element_bytes: u64,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct GridPush {
    grid_dims: [i32; 4],
}

impl BrickPool {
    /// A pool of `layout.capacity` slots, all free. `slot_bytes`: one slot over every atlas
    /// that uses the pool; `dense_element_bytes`: an element of the dense grid it stands for.
    pub fn new(
        ctx: &Context,
        name: &str,
        layout: BrickLayout,
        slot_bytes: u64,
        dense_element_bytes: u64,
    ) -> Result<Self> {
        let page = Image::new(
            ctx,
            &format!("{name} page table"),
            Dim::D3,
            layout.brick_dims,
            vk::Format::R32_UINT,
            vk::ImageUsageFlags::STORAGE | vk::ImageUsageFlags::TRANSFER_DST | vk::ImageUsageFlags::TRANSFER_SRC,
        )?;
        let bricks = ctx.upload_buffer(
            &format!("{name} bricks"),
            &Self::initial_words(&layout),
            vk::BufferUsageFlags::STORAGE_BUFFER
                | vk::BufferUsageFlags::INDIRECT_BUFFER
                | vk::BufferUsageFlags::TRANSFER_SRC
                | vk::BufferUsageFlags::TRANSFER_DST,
        )?;
        ctx.submit(&format!("{name} page table"), |rec| {
            rec.clear_image_u32(&page, NOT_RESIDENT);
            Ok(())
        })?;
        let alloc = ComputePipeline::new(
            ctx,
            &format!("{name} allocation"),
            &shaders::BRICK_ALLOC_COMP,
            std::mem::size_of::<GridPush>() as u32,
            &layout.spec([1, 1, 1]),
        )?;
        let alloc_set = DescriptorSet::new(
            ctx,
            &alloc,
            &format!("{name} allocation set"),
            &[("page_table", Bound::StorageImage(&page)), ("Bricks", Bound::StorageBuffer(&bricks))],
        )?;
        let readback = Buffer::readback(ctx, &format!("{name} state readback"), (STATE_WORDS * 4) as u64)?;
        Ok(Self { layout, page, bricks, readback, alloc, alloc_set, slot_bytes, dense_element_bytes })
    }

    /// Every brick back to not resident and every slot free, as [`Self::new`] left the pool:
    /// the page table cleared and the bookkeeping rewritten (its counters too). One submission.
    pub fn reset(&self, ctx: &Context) -> Result<()> {
        let words = Self::initial_words(&self.layout);
        let staging = Buffer::staging_with(ctx, "brick pool reset staging", &words)?;
        ctx.submit("brick pool reset", |rec| {
            rec.clear_image_u32(&self.page, NOT_RESIDENT);
            rec.copy_buffer(&staging, &self.bricks, 0, 0, (words.len() * 4) as u64);
            Ok(())
        })
    }

    /// Grows the pool to `to` (a [`BrickLayout::grown`] of its layout): the header's capacity
    /// and the free stack take the new slots, below the free slots already there, so that the
    /// stack still hands out the lowest slot never used only when every slot below it is in
    /// use (`BrickLayout::used_box`). The atlases are the grid's to grow. One read-back and
    /// one submission.
    pub fn grow(&mut self, ctx: &Context, to: BrickLayout) -> Result<()> {
        let old = self.layout;
        if to.max_capacity != old.max_capacity || to.chunk != old.chunk || to.capacity <= old.capacity {
            return Err(Error::Check(format!("pool growth from {old:?} to {to:?}")));
        }
        let mut words: Vec<u32> = ctx.read_buffer(&self.bricks)?;
        let s = STATE_WORDS as usize;
        let mut st = *bytemuck::from_bytes::<BrickState>(bytemuck::cast_slice(&words[..s]));
        let added = to.capacity - old.capacity;
        let free: Vec<u32> = words[s..s + st.free_count as usize].to_vec();
        for i in 0..added {
            words[s + i as usize] = to.capacity - 1 - i;
        }
        words[s + added as usize..s + (added + st.free_count) as usize].copy_from_slice(&free);
        st.capacity = to.capacity;
        st.free_count += added;
        words[..s].copy_from_slice(bytemuck::cast_slice(bytemuck::bytes_of(&st)));
        let staging = Buffer::staging_with(ctx, "brick pool growth staging", &words[..s + st.free_count as usize])?;
        ctx.submit("brick pool growth", |rec| {
            rec.copy_buffer(&staging, &self.bricks, 0, 0, ((s + st.free_count as usize) * 4) as u64);
            Ok(())
        })?;
        self.layout = to;
        Ok(())
    }

    /// The bookkeeping of an empty pool: the header, then the free stack (slot 0 on top).
    fn initial_words(layout: &BrickLayout) -> Vec<u32> {
        let (cap, max) = (layout.capacity, layout.max_capacity);
        let count = layout.brick_count();
        let state = BrickState {
            capacity: cap,
            free_count: cap,
            one_r: [1, 1],
            one_f: [1, 1],
            brick_count: count,
            off_resident: max,
            off_fresh: 2 * max,
            off_slot_brick: 3 * max,
            off_request_flag: 4 * max,
            off_request_list: 4 * max + count,
            ..Default::default()
        };
        let words = STATE_WORDS as usize + 4 * max as usize + 2 * count as usize;
        let mut init = vec![0u32; words];
        init[..STATE_WORDS as usize].copy_from_slice(bytemuck::cast_slice(bytemuck::bytes_of(&state)));
        // The free stack pops from its top: slot 0 first.
        for i in 0..cap {
            init[STATE_WORDS as usize + i as usize] = cap - 1 - i;
        }
        init
    }

    fn push(&self) -> GridPush {
        let d = self.layout.grid_dims;
        GridPush { grid_dims: [d[0] as i32, d[1] as i32, d[2] as i32, 0] }
    }

    /// Records the allocation step (its barriers follow from its set, like every dispatch's).
    pub fn record_alloc(&self, rec: &mut Recorder<'_>) {
        rec.bind_compute(&self.alloc, &self.alloc_set);
        rec.push(&self.alloc, &self.push());
        rec.dispatch([1, 1, 1]);
    }

    /// Records host-chosen requests (brick indices, each at most once) and the allocation step.
    pub fn record_host_requests(&self, rec: &mut Recorder<'_>, bricks: &[u32]) -> Result<()> {
        if bricks.is_empty() {
            return Ok(());
        }
        if bricks.len() > 16384 {
            return Err(Error::Check(format!("{} host requests in one step", bricks.len())));
        }
        let off = (STATE_WORDS + 4 * self.layout.max_capacity + self.layout.brick_count()) as u64 * 4;
        rec.update_buffer(&self.bricks, off, bytemuck::cast_slice(bricks));
        let n = bricks.len() as u32;
        rec.update_buffer(&self.bricks, 6 * 4, bytemuck::bytes_of(&n));
        self.record_alloc(rec);
        Ok(())
    }

    /// Records the start of a frame: every brick may be asked for again (the request flags of
    /// bricks refused in the last frame go back to 0) and `full` is cleared. No allocation step
    /// is pending at a frame's start, so every flag is 0 or 2 here.
    pub fn record_begin_frame(&self, rec: &mut Recorder<'_>) {
        let flags = (STATE_WORDS + 4 * self.layout.max_capacity) as u64 * 4;
        let full = std::mem::offset_of!(BrickState, full) as u64;
        rec.fill_buffer_range(&self.bricks, flags, self.layout.brick_count() as u64 * 4, 0);
        rec.fill_buffer_range(&self.bricks, full, 4, 0);
    }

    /// [`Self::record_begin_frame`] in a submission of its own.
    pub fn begin_frame(&self, ctx: &Context) -> Result<()> {
        ctx.submit("brick pool: begin frame", |rec| {
            self.record_begin_frame(rec);
            Ok(())
        })
    }

    /// Reads the bookkeeping header (after the submissions that changed it).
    pub fn state(&mut self, ctx: &Context) -> Result<BrickState> {
        let (bricks, readback) = (&self.bricks, &self.readback);
        ctx.submit("read brick state", |rec| {
            rec.copy_buffer(bricks, readback, 0, 0, (STATE_WORDS * 4) as u64);
            rec.use_buffer(readback, &[Access::HostRead]);
            Ok(())
        })?;
        let w: Vec<u32> = self.readback.read()?;
        Ok(*bytemuck::from_bytes::<BrickState>(bytemuck::cast_slice(&w[..STATE_WORDS as usize])))
    }

    /// The resident bricks (indices into the brick grid) and their slots.
    pub fn resident(&self, ctx: &Context) -> Result<Vec<(u32, u32)>> {
        let words: Vec<u32> = ctx.read_buffer(&self.bricks)?;
        let st = *bytemuck::from_bytes::<BrickState>(bytemuck::cast_slice(&words[..STATE_WORDS as usize]));
        let page: Vec<u32> = ctx.read_image(&self.page)?;
        let base = STATE_WORDS as usize + st.off_resident as usize;
        Ok((0..st.resident as usize)
            .map(|i| {
                let b = words[base + i];
                (b, page[b as usize])
            })
            .collect())
    }

    /// Checks the allocator's invariants on a read-back of the bookkeeping and the page table,
    /// independently of the kernels that keep them, and returns each one broken (empty when
    /// all hold): the free stack and the resident bricks' slots partition the pool (distinct,
    /// in range, `free + resident == capacity`); for every resident brick `page[b]` is its slot
    /// and the slot maps back to it; no other page entry names a slot; the counters agree
    /// (`allocated - released == resident <= peak <= capacity`).
    pub fn audit(&self, ctx: &Context) -> Result<Vec<String>> {
        let words: Vec<u32> = ctx.read_buffer(&self.bricks)?;
        let page: Vec<u32> = ctx.read_image(&self.page)?;
        Ok(super::brick_audit::audit_words(&self.layout, &words, &page))
    }

    /// Refusals so far of an optional pool (0 without one).
    pub fn refused_of(pool: Option<&mut Self>, ctx: &Context) -> Result<u32> {
        pool.map(|p| p.state(ctx).map(|s| s.refused)).unwrap_or(Ok(0))
    }

    /// Statistics of an optional pool.
    pub fn stats_of(pool: Option<&mut Self>, ctx: &Context) -> Result<Option<BrickStats>> {
        pool.map(|p| p.stats(ctx)).transpose()
    }

    pub fn stats(&mut self, ctx: &Context) -> Result<BrickStats> {
        let st = self.state(ctx)?;
        let slot = self.slot_bytes;
        let dense = self.layout.grid_dims.iter().map(|&d| d as u64).product::<u64>() * self.dense_element_bytes;
        Ok(BrickStats {
            brick: self.layout.brick,
            capacity: st.capacity,
            max_capacity: self.layout.max_capacity,
            resident: st.resident,
            peak: st.peak,
            allocated: st.allocated,
            released: st.released,
            refused: st.refused,
            full: st.full != 0,
            resident_bytes: st.resident as u64 * slot,
            peak_bytes: st.peak as u64 * slot,
            dense_bytes: dense,
            reserved_bytes: st.capacity as u64 * slot + self.page.byte_size() + self.bricks.size(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_fits_the_atlas_and_maps_bricks() {
        let first = BrickLayout::new(UVec3::splat(256), 8, 5000, None, PoolLimits::LAVAPIPE).unwrap();
        assert_eq!((first.capacity, first.max_capacity, first.chunk, first.atlas), (512, 5000, 512, [1, 512, 1]));
        // Growth doubles in whole layers of 512 slots, up to the budget's 5000.
        let steps: Vec<u32> = std::iter::successors(Some(first), |l| l.grown()).map(|l| l.capacity).collect();
        assert_eq!(steps, [512, 1024, 2048, 4096, 5000]);
        let l = first.with_capacity(5000);
        assert_eq!(l.brick_dims, [32, 32, 32]);
        assert_eq!(l.atlas, [1, 512, 10]);
        assert!(l.atlas[0] * l.atlas[1] * l.atlas[2] >= 5000);
        assert_eq!(l.brick_of(UVec3::new(9, 0, 0)), 1);
        assert_eq!(l.brick_coord(33), UVec3::new(1, 1, 0));
        assert_eq!(l.slot_origin(513), UVec3::new(0, 8, 8));
        // The box of the first n slots holds each of them.
        for n in [1, 7, 512, 513, 5000] {
            let (o, e) = l.used_box(n);
            for s in 0..n {
                let t = l.slot_origin(s);
                assert!(t.cmpge(UVec3::from_array(o)).all() && (t + 8).cmple(UVec3::from_array(e)).all(), "{n}: {s}");
            }
        }
        assert_eq!(l.used_box(7).1, [8, 56, 8]);
        assert_eq!(l.used_box(0).1, [0; 3]);
        let small = BrickLayout::new(UVec3::new(20, 9, 3), 8, 100, None, PoolLimits::LAVAPIPE).unwrap();
        assert_eq!(small.brick_dims, [3, 2, 1]);
        assert_eq!(small.capacity, 6, "never more slots than bricks");
        assert!(BrickLayout::new(UVec3::splat(64), 4, 10, None, PoolLimits::LAVAPIPE).is_err());
        // 1024^3: 2^21 bricks of 8^3; the capacity never exceeds one dispatch's workgroups.
        let big = BrickLayout::new(UVec3::splat(1024), 8, 1 << 20, None, PoolLimits::LAVAPIPE).unwrap();
        assert_eq!(big.brick_count(), 1 << 21);
        assert_eq!((big.capacity, big.max_capacity), (512, 65535));
        assert_eq!(std::iter::successors(Some(big), |l| l.grown()).last().unwrap().atlas, [1, 512, 128]);
        let e = UVec3::splat(1023);
        assert_eq!(big.brick_of(e), (1 << 21) - 1);
        assert_eq!(big.brick_coord(big.brick_of(e)) * 8, UVec3::splat(1016));
        // 2048^3 of 8^3 bricks: 2^24 bricks, whose bookkeeping (128 MiB) exceeds one binding.
        let err = BrickLayout::new(UVec3::splat(2048), 8, 1000, None, PoolLimits::LAVAPIPE).unwrap_err().to_string();
        assert!(err.contains("maxStorageBufferRange"), "{err}");
        assert!(BrickLayout::new(UVec3::splat(2048), 16, 1000, None, PoolLimits::LAVAPIPE).is_ok());
        // Vulkan's smallest maxImageDimension3D (256): 32 slots of 8^3 per axis. The budget's
        // 5000 slots need layers two slots wide (64 per step), at most 32 layers deep.
        let tiny = PoolLimits { max_image_dim: 256, ..PoolLimits::LAVAPIPE };
        let t = BrickLayout::new(UVec3::splat(256), 8, 5000, None, tiny).unwrap();
        assert_eq!((t.chunk, t.atlas, t.capacity), (512, [16, 32, 1], 512));
        let full = t.with_capacity(5000);
        assert!(full.atlas_extent().iter().all(|&e| e <= 256) && full.capacity == 5000, "{full:?}");
        for s in [0, 31, 32, 511, 512, 4999] {
            assert!((full.slot_origin(s) + 8).cmple(UVec3::from_array(full.atlas_extent())).all(), "slot {s}");
        }
        assert!(BrickLayout::new(UVec3::splat(512), 8, 40000, None, tiny).is_err(), "over 32^3 slots");
    }
}
