//! Empty-space skipping through the deformation: the rest blocks' intensity ranges
//! (`occupancy_ranges.comp`, once per volume) and the deformed-space cells' classes
//! (`occupancy_cells.comp`, every frame, so that they follow the inverse grid). The ray caster
//! leaps over runs of empty cells; the slice renderer clips its slices to the box of the cells
//! that may show something ([`clip_box`]). CPU reference: `reference::occupancy`.

use glam::{UVec3, Vec3};

use super::*;
use crate::reference::occupancy::{block_dims, block_side, ZeroRun, MAX_RUNS};

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct RangesPush {
    dims: [i32; 4],
    blocks: [i32; 4],
    value_map: [f32; 4],
}

/// What the last frame's render did: measured by the ray caster, counted on the host for the
/// slices.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct RenderStats {
    /// Ray casting: scalar lookups at segment ends. Slices: two per fragment (front and back),
    /// fragments counted as the drawn slices' projected area in pixels (host geometry).
    pub samples: u64,
    /// Ray casting: segments leapt over. Slices: the samples of the fragments clipping removed.
    pub skipped: u64,
    /// Rays (pixels) that hit the box, and those stopped by the opacity threshold.
    pub rays: u64,
    pub terminated: u64,
    /// Leaps over runs of empty cells (ray casting).
    pub leaps: u64,
    /// Deformed-space cells, and those of nonzero class (empty).
    pub cells: u64,
    pub empty_cells: u64,
    /// Slices: drawn, and of the unclipped box.
    pub slices: u32,
    pub slices_unclipped: u32,
    /// GPU ms of the cell classification (included in the render's ms).
    pub occupancy_ms: f64,
}

impl RenderStats {
    /// One line: samples taken and skipped, rays stopped early, empty cells, slices.
    pub fn describe(&self) -> String {
        let mut s = format!("{} samples taken, {} skipped", self.samples, self.skipped);
        if self.rays > 0 {
            s += &format!(
                ", {} leaps, {:.0} % of {} rays stopped early",
                self.leaps,
                100.0 * self.terminated_fraction(),
                self.rays
            );
        }
        if self.slices_unclipped > 0 {
            s += &format!(
                " (fragments x 2, from the slices' area), {} of {} slices",
                self.slices, self.slices_unclipped
            );
        }
        if self.cells > 0 {
            s += &format!(", {} of {} cells empty ({:.2} ms)", self.empty_cells, self.cells, self.occupancy_ms);
        }
        s
    }

    /// Rays stopped by the opacity threshold, as a fraction of those that hit the box.
    pub fn terminated_fraction(&self) -> f64 {
        if self.rays == 0 {
            0.0
        } else {
            self.terminated as f64 / self.rays as f64
        }
    }
}

/// The skipping structure's GPU side.
pub(super) struct Occupancy {
    ranges_pipeline: ComputePipeline,
    pub(super) cells_pipeline: ComputePipeline,
    ranges_sets: SetCache,
    pub(super) cells_sets: SetCache,
    /// Per volume (its image's id): the block ranges, the cell classes and their readback.
    pub(super) grid: Option<CellBuffers>,
}

pub(super) struct CellBuffers {
    volume_id: u64,
    pub(super) ranges: Buffer,
    pub(super) classes: Buffer,
    pub(super) readback: Buffer,
    pub(super) dims: UVec3,
}

impl Occupancy {
    pub(super) fn new(ctx: &Context, bricked: bool, spec: &[u32]) -> Result<Self> {
        let ranges_pipeline = ComputePipeline::new(
            ctx,
            "occupancy ranges",
            &shaders::OCCUPANCY_RANGES_COMP,
            std::mem::size_of::<RangesPush>() as u32,
            &[],
        )?;
        let cells_pipeline = ComputePipeline::new(
            ctx,
            "occupancy cells",
            if bricked { &shaders::OCCUPANCY_CELLS_BRICKED_COMP } else { &shaders::OCCUPANCY_CELLS_COMP },
            0,
            spec,
        )?;
        Ok(Self {
            ranges_pipeline,
            cells_pipeline,
            ranges_sets: SetCache::new(),
            cells_sets: SetCache::new(),
            grid: None,
        })
    }

    /// Builds the rest blocks' ranges when the volume is new.
    pub(super) fn ensure_ranges(&mut self, ctx: &Context, volume: &VolumeImage) -> Result<()> {
        if self.grid.as_ref().map(|g| g.volume_id == volume.image.id()).unwrap_or(false) {
            return Ok(());
        }
        let side = block_side(volume.dims);
        let dims = block_dims(volume.dims, side);
        let n = (dims.x * dims.y * dims.z) as u64;
        let ranges = Buffer::storage(ctx, "occupancy block ranges", n * 8)?;
        let classes = Buffer::storage(ctx, "occupancy cell classes", n * 4)?;
        let readback = Buffer::readback(ctx, "occupancy cell classes readback", n * 4)?;
        let push = RangesPush {
            dims: [volume.dims.x as i32, volume.dims.y as i32, volume.dims.z as i32, side as i32],
            blocks: [dims.x as i32, dims.y as i32, dims.z as i32, 0],
            value_map: [volume.scale, volume.offset, 0.0, 0.0],
        };
        let set = self.ranges_sets.compute(
            ctx,
            &self.ranges_pipeline,
            "occupancy ranges set",
            &[
                ("volume_tex", Bound::SampledImage(&volume.image, &volume.sampler)),
                ("Ranges", Bound::StorageBuffer(&ranges)),
            ],
        )?;
        let pipeline = &self.ranges_pipeline;
        ctx.submit("occupancy: block ranges", |rec| {
            rec.begin_label("occupancy: block ranges");
            rec.bind_compute(pipeline, set);
            rec.push(pipeline, &push);
            rec.dispatch([dims.x.div_ceil(4), dims.y.div_ceil(4), dims.z.div_ceil(4)]);
            rec.end_label();
            Ok(())
        })?;
        self.grid = Some(CellBuffers { volume_id: volume.image.id(), ranges, classes, readback, dims });
        Ok(())
    }

    /// The block ranges as the GPU built them (for tests).
    pub(super) fn read_ranges(&self, ctx: &Context) -> Result<Vec<[f32; 2]>> {
        let g = self.grid.as_ref().ok_or_else(|| Error::Check("no occupancy grid yet: render first".into()))?;
        ctx.read_buffer(&g.ranges)
    }
}

/// The zero runs in the render parameters' form: (lo, hi) pairs, the infinite ends as ±1e30.
pub(super) fn packed_runs(runs: &[ZeroRun]) -> ([[f32; 4]; 4], i32) {
    let mut out = [[0.0f32; 4]; 4];
    for (k, r) in runs.iter().take(MAX_RUNS).enumerate() {
        let fin = |v: f32| v.clamp(-1e30, 1e30);
        out[k / 2][(k % 2) * 2] = fin(r.lo);
        out[k / 2][(k % 2) * 2 + 1] = fin(r.hi);
    }
    (out, runs.len().min(MAX_RUNS) as i32)
}

/// The cells a slice must draw near: every cell that may show something (class 0), and every
/// cell with a neighbour within `reach` of another nonzero class (a segment from one to the
/// other may cross a visible scalar).
pub fn cells_to_draw(classes: &[u32], dims: UVec3, cell: Vec3, reach: f32) -> Vec<glam::IVec3> {
    let r = (reach / cell.min_element()).ceil() as i64 + 1;
    let d = [dims.x as i64, dims.y as i64, dims.z as i64];
    // The least and the largest nonzero class within r cells (each axis), by separable filters.
    let mut lo: Vec<u32> = classes.iter().map(|&k| if k == 0 { u32::MAX } else { k }).collect();
    let mut hi: Vec<u32> = classes.to_vec();
    let stride = [1i64, d[0], d[0] * d[1]];
    for axis in 0..3 {
        let (n, st) = (d[axis], stride[axis]);
        let (src_lo, src_hi) = (lo.clone(), hi.clone());
        for i in 0..classes.len() as i64 {
            let c = (i / st) % n;
            let (mut a, mut b) = (u32::MAX, 0u32);
            for j in (c - r).max(0)..=(c + r).min(n - 1) {
                let at = (i + (j - c) * st) as usize;
                a = a.min(src_lo[at]);
                b = b.max(src_hi[at]);
            }
            lo[i as usize] = a;
            hi[i as usize] = b;
        }
    }
    let mut out = Vec::new();
    for (i, &k) in classes.iter().enumerate() {
        let i = i as i64;
        if k == 0 || lo[i as usize] != k || hi[i as usize] != k {
            out.push(glam::IVec3::new((i % d[0]) as i32, ((i / d[0]) % d[1]) as i32, (i / (d[0] * d[1])) as i32));
        }
    }
    out
}

/// Per slice plane `k` (at depth `near + (k + 0.5) spacing` along `forward` from `eye`), the
/// box its slice is clipped to: the union of the [`cells_to_draw`], each grown by `reach`,
/// whose grown box the plane crosses, cut to the model box; `None` where it crosses none.
///
/// Why the image does not change: a fragment at `y` outside its plane's box is farther than
/// `reach` from every cell to draw (such a cell within `reach` of `y` has a grown box that holds
/// `y`, so the plane crosses it). Its segment runs from `y` to at most `reach` away, so both ends
/// lie in cells not to draw, within `reach` of each other: cells of one nonzero class, whose
/// scalars lie in one zero run. The segment is exactly zero.
#[allow(clippy::too_many_arguments)]
pub fn slice_boxes(
    classes: &[u32],
    dims: UVec3,
    cell: Vec3,
    extent: Vec3,
    reach: f32,
    eye: Vec3,
    forward: Vec3,
    near: f32,
    spacing: f32,
    planes: u32,
) -> Vec<Option<(Vec3, Vec3)>> {
    let mut boxes: Vec<Option<(Vec3, Vec3)>> = vec![None; planes as usize];
    let grow = Vec3::splat(reach * 1.01);
    for c in cells_to_draw(classes, dims, cell, reach) {
        let lo = (c.as_vec3() * cell - grow).max(Vec3::ZERO);
        let hi = ((c + glam::IVec3::ONE).as_vec3() * cell + grow).min(extent);
        let (mut dmin, mut dmax) = (f32::INFINITY, f32::NEG_INFINITY);
        for i in 0..8 {
            let p = Vec3::new(
                if i & 1 == 0 { lo.x } else { hi.x },
                if i & 2 == 0 { lo.y } else { hi.y },
                if i & 4 == 0 { lo.z } else { hi.z },
            );
            let d = (p - eye).dot(forward);
            dmin = dmin.min(d);
            dmax = dmax.max(d);
        }
        // Planes with dmin <= depth <= dmax, and one more on each side against rounding.
        let k0 = (((dmin - near) / spacing - 0.5).ceil() as i64 - 1).max(0);
        let k1 = (((dmax - near) / spacing - 0.5).floor() as i64 + 1).min(planes as i64 - 1);
        for k in k0..=k1 {
            let b = &mut boxes[k as usize];
            *b = Some(match *b {
                None => (lo, hi),
                Some((a, z)) => (a.min(lo), z.max(hi)),
            });
        }
    }
    boxes
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slices_are_clipped_to_the_cells_they_cross_grown_by_the_reach() {
        // 8^3 cells of size 1 in a box of 8, class 1 everywhere but (2, 3, 4). Looking along
        // +z from z = -10: planes at depths 10.25, 10.75, ... (spacing 0.5, near 10).
        let dims = UVec3::splat(8);
        let mut k = vec![1u32; 512];
        k[2 + 8 * (3 + 8 * 4)] = 0;
        let (eye, fwd) = (Vec3::new(4.0, 4.0, -10.0), Vec3::Z);
        let boxes = slice_boxes(&k, dims, Vec3::ONE, Vec3::splat(8.0), 0.1, eye, fwd, 10.0, 0.5, 16);
        let drawn: Vec<usize> = (0..16).filter(|&i| boxes[i].is_some()).collect();
        // The cell spans z 4..5, grown 3.899..5.101: planes at z 4.25, 4.75 (k = 8, 9), and one
        // more each side.
        assert_eq!(drawn, vec![7, 8, 9, 10]);
        let (a, b) = boxes[8].unwrap();
        assert!((a - Vec3::new(1.899, 2.899, 3.899)).abs().max_element() < 1e-4, "{a}");
        assert!((b - Vec3::new(3.101, 4.101, 5.101)).abs().max_element() < 1e-4, "{b}");
        // Two classes meeting at x = 4, nothing visible: the cells at the border (2 to 5: the
        // reach, rounded up, plus one) are drawn on every plane.
        let k: Vec<u32> = (0..512).map(|i| if i % 8 < 4 { 1 } else { 2 }).collect();
        let boxes = slice_boxes(&k, dims, Vec3::ONE, Vec3::splat(8.0), 0.1, eye, fwd, 10.0, 0.5, 16);
        let (a, b) = boxes[0].unwrap();
        assert!((a.x - 1.899).abs() < 1e-4 && (b.x - 6.101).abs() < 1e-4, "{a} {b}");
        assert_eq!((a.y, b.y), (0.0, 8.0));
        // One class everywhere: nothing can show.
        let boxes = slice_boxes(&[1; 512], dims, Vec3::ONE, Vec3::splat(8.0), 0.1, eye, fwd, 10.0, 0.5, 16);
        assert!(boxes.iter().all(|b| b.is_none()));
    }
}
