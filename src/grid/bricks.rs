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
}

pub const STATE_WORDS: u32 = (std::mem::size_of::<BrickState>() / 4) as u32;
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
    pub capacity: u32,
    /// Slots per atlas axis.
    pub atlas: [u32; 3],
}

impl BrickLayout {
    pub fn new(grid_dims: UVec3, brick: u32, capacity: u32, max_image_dim: u32) -> Result<Self> {
        if brick != 8 && brick != 16 {
            return Err(Error::input("grid.brick", format!("must be 8 or 16, got {brick}")));
        }
        let brick_dims = (grid_dims + brick - 1) / brick;
        let brick_count = brick_dims.as_u64vec3().element_product();
        let capacity = (capacity as u64).min(brick_count).max(1) as u32;
        let per_axis = (max_image_dim / brick).max(1);
        let ax = per_axis.min(capacity);
        let ay = per_axis.min(capacity.div_ceil(ax));
        let az = capacity.div_ceil(ax * ay);
        if az > per_axis {
            return Err(Error::input(
                "memory_budget",
                format!("{capacity} bricks of {brick}^3 do not fit one 3D atlas of {max_image_dim}^3 texels"),
            ));
        }
        Ok(Self {
            brick,
            grid_dims: grid_dims.to_array(),
            brick_dims: brick_dims.to_array(),
            capacity,
            atlas: [ax, ay, az],
        })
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
    pub capacity: u32,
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
    /// Bytes the pool reserves (all layers at capacity, page table, bookkeeping).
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
    layers: u32,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct GridPush {
    grid_dims: [i32; 4],
}

impl BrickPool {
    /// A pool of `layout.capacity` slots, all free. `layers` counts the atlases that use it.
    pub fn new(ctx: &Context, name: &str, layout: BrickLayout, layers: u32) -> Result<Self> {
        let page = Image::new(
            ctx,
            &format!("{name} page table"),
            Dim::D3,
            layout.brick_dims,
            vk::Format::R32_UINT,
            vk::ImageUsageFlags::STORAGE | vk::ImageUsageFlags::TRANSFER_DST | vk::ImageUsageFlags::TRANSFER_SRC,
        )?;
        let cap = layout.capacity;
        let count = layout.brick_count();
        let state = BrickState {
            capacity: cap,
            free_count: cap,
            one_r: [1, 1],
            one_f: [1, 1],
            brick_count: count,
            off_resident: cap,
            off_fresh: 2 * cap,
            off_slot_brick: 3 * cap,
            off_request_flag: 4 * cap,
            off_request_list: 4 * cap + count,
            ..Default::default()
        };
        let words = STATE_WORDS as usize + 4 * cap as usize + 2 * count as usize;
        let mut init = vec![0u32; words];
        init[..STATE_WORDS as usize].copy_from_slice(bytemuck::cast_slice(bytemuck::bytes_of(&state)));
        // The free stack pops from its top: slot 0 first.
        for i in 0..cap {
            init[STATE_WORDS as usize + i as usize] = cap - 1 - i;
        }
        let bricks = ctx.upload_buffer(
            &format!("{name} bricks"),
            &init,
            vk::BufferUsageFlags::STORAGE_BUFFER
                | vk::BufferUsageFlags::INDIRECT_BUFFER
                | vk::BufferUsageFlags::TRANSFER_SRC,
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
        Ok(Self { layout, page, bricks, readback, alloc, alloc_set, layers })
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
        let off = (STATE_WORDS + 4 * self.layout.capacity + self.layout.brick_count()) as u64 * 4;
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
        let flags = (STATE_WORDS + 4 * self.layout.capacity) as u64 * 4;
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
        let slot = self.layout.slot_bytes() * self.layers as u64;
        let dense = self.layout.grid_dims.iter().map(|&d| d as u64).product::<u64>() * 16 * self.layers as u64;
        Ok(BrickStats {
            brick: self.layout.brick,
            capacity: st.capacity,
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
        let l = BrickLayout::new(UVec3::splat(256), 8, 5000, 4096).unwrap();
        assert_eq!(l.brick_dims, [32, 32, 32]);
        assert_eq!(l.atlas, [512, 10, 1]);
        assert!(l.atlas[0] * l.atlas[1] * l.atlas[2] >= 5000);
        assert_eq!(l.brick_of(UVec3::new(9, 0, 0)), 1);
        assert_eq!(l.brick_coord(33), UVec3::new(1, 1, 0));
        assert_eq!(l.slot_origin(513), UVec3::new(8, 8, 0));
        let small = BrickLayout::new(UVec3::new(20, 9, 3), 8, 100, 4096).unwrap();
        assert_eq!(small.brick_dims, [3, 2, 1]);
        assert_eq!(small.capacity, 6, "never more slots than bricks");
        assert!(BrickLayout::new(UVec3::splat(64), 4, 10, 4096).is_err());
    }
}
