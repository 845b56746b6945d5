//! Empty-space skipping through a deformation, on the CPU: the twin of `occupancy_ranges.comp`,
//! `occupancy_cells.comp` and of the leaps in `raycast.comp`.
//!
//! 1. **Zero runs of the TF.** A pre-integrated segment whose two end scalars lie in one run of
//!    TF-table entries with zero opacity is exactly zero (no colour, no opacity). [`zero_runs`]
//!    turns the table into scalar intervals with that property, shrunk by the lookup's reach.
//! 2. **Rest blocks.** The volume in blocks of `side`³ voxels ([`block_side`]), each with its
//!    intensity range ([`rest_ranges`]): built once per volume.
//! 3. **Deformed cells.** Model space in cells of the same size. The renderer samples the volume
//!    at `x = y + u(y)`, `u` the trilinear inverse grid; over a cell, `u` lies (per axis) between
//!    the least and the largest of the inverse-grid texels its lookups touch. So the cell's
//!    source points lie in the cell grown by those bounds, and the trilinear volume lookups
//!    there touch a known box of voxels. If every rest block of that box lies in one zero run,
//!    every sample in the cell does: the cell gets that run's class (1-based); otherwise class
//!    0 (may be visible). Rebuilt after every deformation ([`cell_classes`]).
//! 4. **Leaps.** A ray in a cell of class `c` walks the run of cells of class `c` ahead of it and
//!    skips the segments whose both ends lie in that run: each adds exactly zero. It samples at
//!    the same points `t0 + k slab` as without skipping, so the image is the same ([`march`]).

use glam::{IVec3, UVec3, Vec3};

use super::preintegrate;
use super::raymarch::{box_hit, Scene, OPAQUE};
use crate::grid::DisplacementField;

/// At most this many cells per axis: the cells' side grows with the volume beyond it.
pub const MAX_CELLS_PER_AXIS: u32 = 64;

/// Voxels per block side (rest blocks and deformed cells) for a volume: 2, or more where the
/// volume has over 128 voxels on an axis, so that there are at most 64 cells per axis (the
/// classification and the slices' clipping cost grows with the cells; a smaller side hugs the
/// tissue closer: bench --skipping measured 2, 4 and 8 on the 128³ head).
pub fn block_side(dims: UVec3) -> u32 {
    dims.max_element().div_ceil(MAX_CELLS_PER_AXIS).max(2)
}
/// Zero runs kept (the longest ones): the shaders' array size.
pub const MAX_RUNS: usize = 8;
/// A cell whose source box covers more rest blocks than this is class 0 (may be visible).
pub const MAX_BLOCKS: u32 = 4096;
/// Margin of the source box, in voxels, against rounding in the GPU's lookups.
pub const VOXEL_MARGIN: f32 = 0.01;
/// Margin of a run's ends, in normalised scalar units.
pub const SCALAR_MARGIN: f32 = 1e-4;

/// A normalised-scalar interval in which every pre-integrated segment is exactly zero.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ZeroRun {
    pub lo: f32,
    pub hi: f32,
}

/// The zero runs of a TF table (`n` entries, entry `i` at scalar `i / (n - 1)`), which must have
/// the pre-integration table's size. The pre-integration entry `(i, j)` integrates the TF
/// strictly between the scalars of entries `i` and `j`, reading TF entries `min(i, j) ..=
/// max(i, j)`; a bilinear lookup at scalar `s` reads entries `floor(s (n - 1))` and the next. So
/// a run of zero-opacity entries `a ..= b` gives the scalars `[a, b) / (n - 1)`, by a margin
/// (to 0 or 1 where the run reaches an end of the table, since the scalar is clamped). The
/// `MAX_RUNS` longest, in increasing order.
pub fn zero_runs(tf_table: &[[f32; 4]]) -> Vec<ZeroRun> {
    let n = tf_table.len();
    let step = 1.0 / (n - 1) as f32;
    let mut runs: Vec<(usize, usize)> = Vec::new();
    let mut i = 0;
    while i < n {
        if tf_table[i][3] == 0.0 {
            let a = i;
            while i + 1 < n && tf_table[i + 1][3] == 0.0 {
                i += 1;
            }
            if i > a {
                runs.push((a, i));
            }
        }
        i += 1;
    }
    runs.sort_by_key(|&(a, b)| std::cmp::Reverse(b - a));
    runs.truncate(MAX_RUNS);
    runs.sort();
    runs.into_iter()
        .map(|(a, b)| ZeroRun {
            lo: if a == 0 { f32::NEG_INFINITY } else { a as f32 * step + SCALAR_MARGIN },
            hi: if b == n - 1 { f32::INFINITY } else { b as f32 * step - SCALAR_MARGIN },
        })
        .filter(|r| r.hi > r.lo)
        .collect()
}

/// The class of a normalised-scalar range: 1 + the index of the run that holds it, or 0.
pub fn class_of(runs: &[ZeroRun], smin: f32, smax: f32) -> u32 {
    runs.iter().position(|r| smin >= r.lo && smax <= r.hi).map(|k| k as u32 + 1).unwrap_or(0)
}

/// Blocks per axis over `dims` voxels, blocks of `side` voxels.
pub fn block_dims(dims: UVec3, side: u32) -> UVec3 {
    (dims + UVec3::splat(side - 1)) / side
}

/// Intensity range (min, max) of every rest block of `side` voxels, x fastest.
pub fn rest_ranges(volume: &[f32], dims: UVec3, side: u32) -> Vec<[f32; 2]> {
    let nb = block_dims(dims, side);
    let mut out = vec![[f32::INFINITY, f32::NEG_INFINITY]; (nb.x * nb.y * nb.z) as usize];
    for z in 0..dims.z {
        for y in 0..dims.y {
            for x in 0..dims.x {
                let v = volume[(x + dims.x * (y + dims.y * z)) as usize];
                let b = UVec3::new(x, y, z) / side;
                let r = &mut out[(b.x + nb.x * (b.y + nb.y * b.z)) as usize];
                r[0] = r[0].min(v);
                r[1] = r[1].max(v);
            }
        }
    }
    out
}

/// What the cell classification reads besides the rest ranges.
pub struct Cells<'a> {
    pub volume_dims: UVec3,
    /// Voxels per block and cell side.
    pub side: u32,
    pub box_extent: Vec3,
    /// `None`: undeformed (u = 0).
    pub inverse: Option<&'a DisplacementField>,
    /// The TF's domain: intensity `lo` maps to scalar 0, `hi` to 1.
    pub tf_domain: (f32, f32),
    pub runs: &'a [ZeroRun],
}

/// The class of every deformed-space cell, x fastest (the grid of [`block_dims`]).
pub fn cell_classes(ranges: &[[f32; 2]], c: &Cells) -> Vec<u32> {
    let nb = block_dims(c.volume_dims, c.side);
    let mut out = Vec::with_capacity(ranges.len());
    for z in 0..nb.z {
        for y in 0..nb.y {
            for x in 0..nb.x {
                out.push(cell_class(ranges, c, UVec3::new(x, y, z)));
            }
        }
    }
    out
}

/// Per axis, the inverse-grid texels that lookups over normalised coordinates `[lo, hi]` touch.
fn texel_span(lo: f32, hi: f32, n: u32) -> (u32, u32) {
    let last = n as i64 - 1;
    let a = ((lo * n as f32 - 0.5).floor() as i64).clamp(0, last);
    let b = ((hi * n as f32 - 0.5).floor() as i64 + 1).clamp(0, last);
    (a as u32, b as u32)
}

fn cell_class(ranges: &[[f32; 2]], c: &Cells, cell: UVec3) -> u32 {
    let dims = c.volume_dims;
    let side = c.side;
    let nb = block_dims(dims, side);
    let voxel = c.box_extent / dims.as_vec3();
    // The cell in model units; a cell on the grid's boundary reaches beyond the box (points
    // there clamp to it), so its outer side is unbounded.
    let lo = (cell * side).as_vec3() * voxel;
    let hi = ((cell + UVec3::ONE) * side).min(dims).as_vec3() * voxel;
    let (mut umin, mut umax) = (Vec3::ZERO, Vec3::ZERO);
    if let Some(inv) = c.inverse {
        let g = inv.geometry;
        let (ca, cb) = (lo / c.box_extent, hi / c.box_extent);
        let sx = texel_span(ca.x, cb.x, g.dims.x);
        let sy = texel_span(ca.y, cb.y, g.dims.y);
        let sz = texel_span(ca.z, cb.z, g.dims.z);
        umin = Vec3::splat(f32::INFINITY);
        umax = Vec3::splat(f32::NEG_INFINITY);
        for k in sz.0..=sz.1 {
            for j in sy.0..=sy.1 {
                for i in sx.0..=sx.1 {
                    let d = inv.displacement(g.index(UVec3::new(i, j, k)));
                    umin = umin.min(d);
                    umax = umax.max(d);
                }
            }
        }
    }
    // Voxel coordinates of the source box (voxel i at i), then the voxels trilinear lookups
    // there read, then their blocks.
    let vlo = (lo + umin) / voxel - 0.5 - VOXEL_MARGIN;
    let vhi = (hi + umax) / voxel - 0.5 + VOXEL_MARGIN;
    let mut b0 = IVec3::ZERO;
    let mut b1 = IVec3::ZERO;
    for a in 0..3 {
        let last = dims[a] as i64 - 1;
        let j0 = if cell[a] == 0 { 0 } else { (vlo[a].floor() as i64).clamp(0, last) };
        let j1 = if cell[a] == nb[a] - 1 { last } else { (vhi[a].floor() as i64 + 1).clamp(0, last) };
        b0[a] = (j0 / side as i64) as i32;
        b1[a] = (j1 / side as i64) as i32;
    }
    let count = (b1 - b0 + IVec3::ONE).as_uvec3();
    if count.x * count.y * count.z > MAX_BLOCKS {
        return 0;
    }
    let (lo_i, hi_i) = c.tf_domain;
    let inv_w = 1.0 / (hi_i - lo_i);
    let scalar = |v: f32| ((v - lo_i) * inv_w).clamp(0.0, 1.0);
    let mut class = u32::MAX;
    for z in b0.z..=b1.z {
        for y in b0.y..=b1.y {
            for x in b0.x..=b1.x {
                let r = ranges[(x as u32 + nb.x * (y as u32 + nb.y * z as u32)) as usize];
                let (s0, s1) = (scalar(r[0]), scalar(r[1]));
                let k = class_of(c.runs, s0.min(s1), s0.max(s1));
                if k == 0 || (class != u32::MAX && k != class) {
                    return 0;
                }
                class = k;
            }
        }
    }
    class
}

/// The cell grid a ray walks: classes and cell size.
pub struct CellGrid<'a> {
    pub classes: &'a [u32],
    pub dims: UVec3,
    /// Cell size in model units.
    pub size: Vec3,
}

impl CellGrid<'_> {
    /// The cell holding `p`, clamped to the grid.
    pub fn cell_of(&self, p: Vec3) -> IVec3 {
        (p / self.size).floor().as_ivec3().clamp(IVec3::ZERO, self.dims.as_ivec3() - 1)
    }

    pub fn class(&self, c: IVec3) -> u32 {
        let d = self.dims.as_ivec3();
        self.classes[(c.x + d.x * (c.y + d.y * c.z)) as usize]
    }

    /// Where the ray `o + t d` leaves cell `c`.
    fn exit(&self, o: Vec3, d: Vec3, c: IVec3) -> (f32, usize) {
        let mut best = (f32::INFINITY, 0);
        for a in 0..3 {
            if d[a] != 0.0 {
                let face = (c[a] + i32::from(d[a] > 0.0)) as f32 * self.size[a];
                let t = (face - o[a]) / d[a];
                if t < best.0 {
                    best = (t, a);
                }
            }
        }
        best
    }

    /// From the cell `c` (of class `class`), where the ray leaves the run of cells of that class
    /// (at most `t1`).
    pub fn run_end(&self, o: Vec3, d: Vec3, mut c: IVec3, class: u32, t1: f32) -> f32 {
        let n = self.dims.as_ivec3();
        for _ in 0..(n.x + n.y + n.z) {
            let (t, a) = self.exit(o, d, c);
            if t >= t1 {
                return t1;
            }
            c[a] += if d[a] > 0.0 { 1 } else { -1 };
            if c[a] < 0 || c[a] >= n[a] || self.class(c) != class {
                return t;
            }
        }
        t1.min(self.exit(o, d, c).0)
    }
}

/// What a march did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct MarchCounts {
    /// Scalar lookups at segment ends (one at entry, one per segment, one per leap's landing).
    pub samples: u64,
    /// Segments leapt over, and the leaps.
    pub skipped: u64,
    pub leaps: u64,
    /// The ray hit the box.
    pub hit: bool,
    /// It stopped at the opacity threshold before the box's far side.
    pub terminated: bool,
}

/// First sample index a leap from sample `k` may land on, for a run that ends at `t_end`: the
/// last one strictly inside the run, by a margin (a thousandth of a slab).
pub fn landing(t0: f32, slab: f32, t_end: f32) -> i32 {
    ((t_end - t0) / slab - 1e-3).floor() as i32
}

/// One pixel, as `raycast.comp` marches it: `reference::raymarch::march` with samples at
/// `t0 + k slab` and, when `cells` is given, leaps over runs of empty cells.
pub fn march(scene: &Scene, cells: Option<&CellGrid>, o: Vec3, d: Vec3) -> ([f32; 4], MarchCounts) {
    let mut n = MarchCounts::default();
    let Some((t0, t1)) = box_hit(o, d, scene.box_extent) else { return ([0.0; 4], n) };
    n.hit = true;
    let mut acc = [0.0f32; 4];
    let mut k: i32 = 0;
    let mut t = t0;
    let mut sf = scene.scalar(o + d * t);
    n.samples += 1;
    let mut next_check = f32::NEG_INFINITY;
    while t < t1 && acc[3] < OPAQUE {
        if let Some(g) = cells {
            if t >= next_check {
                let c = g.cell_of(o + d * t);
                let class = g.class(c);
                if class == 0 {
                    next_check = g.exit(o, d, c).0;
                } else {
                    let t_end = g.run_end(o, d, c, class, t1);
                    let kj = landing(t0, scene.slab, t_end);
                    next_check = t_end;
                    if kj > k {
                        n.skipped += (kj - k) as u64;
                        n.leaps += 1;
                        k = kj;
                        t = t0 + k as f32 * scene.slab;
                        sf = scene.scalar(o + d * t);
                        n.samples += 1;
                    }
                }
            }
        }
        let tn = t0 + (k + 1) as f32 * scene.slab;
        let sb = scene.scalar(o + d * tn);
        n.samples += 1;
        let mut c = preintegrate::lookup(scene.preint, scene.preint_n, sf, sb);
        if scene.illumination && c[3] > 0.0 {
            c = scene.shade(c, o + d * t, d);
        }
        let w = 1.0 - acc[3];
        for i in 0..4 {
            acc[i] += w * c[i];
        }
        sf = sb;
        k += 1;
        t = tn;
    }
    n.terminated = acc[3] >= OPAQUE && t < t1;
    (acc, n)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table(alpha: impl Fn(usize) -> f32) -> Vec<[f32; 4]> {
        (0..256).map(|i| [1.0, 1.0, 1.0, alpha(i)]).collect()
    }

    #[test]
    fn zero_runs_are_the_zero_entries_shrunk_by_the_lookups_reach() {
        // Entries 0..=99 and 200..=209 transparent; 210.. opaque; 100..=199 opaque.
        let t = table(|i| if i < 100 || (200..210).contains(&i) { 0.0 } else { 0.5 });
        let r = zero_runs(&t);
        assert_eq!(r.len(), 2);
        assert_eq!(r[0].lo, f32::NEG_INFINITY);
        assert!((r[0].hi - (99.0 / 255.0 - SCALAR_MARGIN)).abs() < 1e-7);
        assert!((r[1].lo - (200.0 / 255.0 + SCALAR_MARGIN)).abs() < 1e-7);
        assert!((r[1].hi - (209.0 / 255.0 - SCALAR_MARGIN)).abs() < 1e-7);
        // A lone zero entry is no run; a run reaching the top is unbounded there.
        let t = table(|i| if i == 50 || i >= 250 { 0.0 } else { 0.2 });
        let r = zero_runs(&t);
        assert_eq!(r.len(), 1);
        assert_eq!(r[0].hi, f32::INFINITY);
        assert_eq!(class_of(&r, 0.99, 1.0), 1);
        assert_eq!(class_of(&r, 0.9, 1.0), 0);
    }

    /// The property the runs promise, by brute force over the pre-integration table built by
    /// the reference: any two scalars in a run give an exactly zero segment.
    #[test]
    fn every_segment_inside_a_zero_run_is_exactly_zero() {
        let t = table(|i| match i {
            0..=40 => 0.0,
            41..=120 => 0.3,
            121..=180 => 0.0,
            _ => 0.9,
        });
        let pre = preintegrate::table(&t, 256, 1.0 / 128.0);
        let runs = zero_runs(&t);
        assert_eq!(runs.len(), 2);
        for r in &runs {
            let (a, b) = (r.lo.max(0.0), r.hi.min(1.0));
            for i in 0..=64 {
                for j in 0..=64 {
                    let sf = a + (b - a) * i as f32 / 64.0;
                    let sb = a + (b - a) * j as f32 / 64.0;
                    assert_eq!(preintegrate::lookup(&pre, 256, sf, sb), [0.0; 4], "{sf} {sb}");
                }
            }
            // Just past the run's ends the segment is not zero: the runs are as wide as they
            // can be, to the margin.
            if b < 1.0 {
                let past = b + 2.0 * SCALAR_MARGIN;
                assert!(preintegrate::lookup(&pre, 256, past, past)[3] > 0.0, "past {b}");
            }
            if a > 0.0 {
                let before = a - 2.0 * SCALAR_MARGIN;
                assert!(preintegrate::lookup(&pre, 256, before, before)[3] > 0.0, "before {a}");
            }
        }
    }

    #[test]
    fn a_cell_next_to_visible_voxels_is_class_zero_through_the_lookups_halo() {
        // 32^3 voxels, 4^3 blocks: a visible value only at voxel (8, 0, 0), the first voxel of
        // block (1, 0, 0). Undeformed, cell 0 reads it through the trilinear lookups at its
        // face, cell 2 through those at its near face (voxel 15 of block 1): so the cells with
        // x <= 2 and y, z <= 1 are class 0, the other 52 class 1.
        let dims = UVec3::splat(32);
        let mut v = vec![0.0f32; 32 * 32 * 32];
        v[8] = 1.0;
        let runs = [ZeroRun { lo: f32::NEG_INFINITY, hi: 0.5 }];
        let ranges = rest_ranges(&v, dims, 8);
        assert_eq!(ranges[1], [0.0, 1.0]);
        assert_eq!(
            (block_side(dims), block_side(UVec3::new(256, 256, 108)), block_side(UVec3::splat(1024))),
            (2, 4, 16)
        );
        let mut c = Cells {
            volume_dims: dims,
            side: 8,
            box_extent: Vec3::ONE,
            inverse: None,
            tf_domain: (0.0, 1.0),
            runs: &runs,
        };
        let classes = cell_classes(&ranges, &c);
        for (i, &k) in classes.iter().enumerate() {
            let (x, y, z) = (i % 4, (i / 4) % 4, i / 16);
            let near = x <= 2 && y <= 1 && z <= 1;
            assert_eq!(k, if near { 0 } else { 1 }, "cell {x} {y} {z}");
        }
        // Displaced by an inverse grid of u = +0.25 (8 voxels) in x everywhere: each cell shows
        // the voxels 8 further along, so the class-0 cells move 1 back (x <= 1).
        let g = crate::grid::GridGeometry::new(UVec3::splat(4), crate::grid::ModelBox::unit()).unwrap();
        let inv = DisplacementField::from_texels(g, vec![[0.25, 0.0, 0.0, 0.0]; 64]);
        c.inverse = Some(&inv);
        let classes = cell_classes(&ranges, &c);
        for (i, &k) in classes.iter().enumerate() {
            let (x, y, z) = (i % 4, (i / 4) % 4, i / 16);
            let near = x <= 1 && y <= 1 && z <= 1;
            assert_eq!(k, if near { 0 } else { 1 }, "displaced cell {x} {y} {z}");
        }
    }
}
