//! The block schedule of the parallel ChainMail rule on the CPU, pass for pass as
//! `chainmail_block.comp` runs it.
//!
//! A pass covers every 8³ block (aligned to the grid's origin) that meets the active region.
//! A block reads its elements and a one-element halo of face neighbours from the pass's source
//! grid, then applies the rule of [`super::parallel::rule`] to its own elements in local
//! iterations, red-black: iteration t rules on the elements whose x + y + z has the parity of
//! t, in place (their neighbours are all of the other colour: the block's latest values and
//! the frozen halo), until an iteration after both colours' first moves nothing or
//! `local_cap` (at least 2) iterations ran. Then it writes its elements to the destination.
//!
//! Waking follows the global rule: in the first local iteration of its colour an element is
//! awake when a neighbour moved in the previous pass (its flags carry that pass number) or is
//! pinned; in a later one, when a neighbour in the block moved in the iteration before or is
//! pinned. An element that moved in a pass carries that pass's number. A pass's moved count is
//! the sum of its local moves; its local iterations count those that ruled on an element.
//!
//! After the run's first pass a block runs only when it moved in the previous pass, or a face
//! neighbour did on the face they share (else it could only re-rule elements beside a pin, with
//! the inputs it was clamped to); a block that does not run is neither read nor written (both
//! images agree).
//! A block whose first two local iterations find no awake element rules on nothing (it is copied);
//! so a block of a brick that is not resident, where nothing can be awake, does the same work
//! dense and bricked.

use glam::{UVec3, Vec3};

use super::parallel::{rule, ChainMailSettings, PassReport, CHAINMAIL_BLOCK};
use crate::grid::field::{HELD_BITS, PASS_MASK, PINNED_BIT};
use crate::grid::{Coefficients, DisplacementField, Region};

/// The blocks (block coordinates, min inclusive, max exclusive) that meet `region`.
pub fn blocks_of(region: &Region) -> (UVec3, UVec3) {
    let b = CHAINMAIL_BLOCK;
    (region.min / b, (region.max + b - 1) / b)
}

/// What one pass over the blocks did.
struct PassCounts {
    moved: u32,
    max_move: f32,
    bbox: Region,
    local_iterations: u32,
    evaluated: u64,
}

/// [`super::parallel_chainmail_over`] with the block schedule.
pub fn block_chainmail_over(
    field: &mut DisplacementField,
    coeff: &[Coefficients],
    settings: &ChainMailSettings,
    pass_counter: &mut u32,
    initial: Region,
) -> PassReport {
    let g = field.geometry;
    let mut report = PassReport::default();
    if initial.is_empty() {
        report.converged = true;
        return report;
    }
    let start = field.clone();
    let first = *pass_counter;
    let mut region = initial;
    let mut dst = field.clone();
    // After the run's first pass, the blocks listed by the previous one: each block that moved
    // in it, and each across a face on which one of its elements moved (see
    // chainmail_block.comp). The first pass runs every block that meets the region.
    let nb = (g.dims + CHAINMAIL_BLOCK - 1) / CHAINMAIL_BLOCK;
    let block_index = |b: UVec3| (b.x + nb.x * (b.y + nb.y * b.z)) as usize;
    let mut listed: Vec<UVec3> = Vec::new();
    while report.passes < settings.max_passes {
        let pass = *pass_counter;
        let repair = settings.repair && pass == first;
        let mut counts = PassCounts { moved: 0, max_move: 0.0, bbox: Region::EMPTY, local_iterations: 0, evaluated: 0 };
        let blocks: Vec<UVec3> = if pass == first {
            let (bmin, bmax) = blocks_of(&region);
            let mut v = Vec::new();
            for bz in bmin.z..bmax.z {
                for by in bmin.y..bmax.y {
                    for bx in bmin.x..bmax.x {
                        v.push(UVec3::new(bx, by, bz));
                    }
                }
            }
            v
        } else {
            std::mem::take(&mut listed)
        };
        let mut on_list = vec![false; block_index(nb - 1) + 1];
        for b in blocks {
            let before = counts.moved;
            let ctx = BlockPass { src: field, start: &start, coeff, pass, repair, region: &region };
            let faces = ctx.run_block(b * CHAINMAIL_BLOCK, settings, &mut dst, &mut counts);
            if counts.moved == before {
                continue;
            }
            let mut list = |c: glam::IVec3| {
                if c.cmpge(glam::IVec3::ZERO).all() && c.cmplt(nb.as_ivec3()).all() {
                    let c = c.as_uvec3();
                    if !std::mem::replace(&mut on_list[block_index(c)], true) {
                        listed.push(c);
                    }
                }
            };
            list(b.as_ivec3());
            for f in 0..6 {
                if faces & (1 << f) != 0 {
                    let mut step = glam::IVec3::ZERO;
                    step[f / 2] = if f % 2 == 0 { -1 } else { 1 };
                    list(b.as_ivec3() + step);
                }
            }
        }
        std::mem::swap(field, &mut dst);
        report.record_pass(counts.moved, counts.max_move);
        report.local_iterations_per_pass.push(counts.local_iterations);
        report.evaluated_total += counts.evaluated;
        *pass_counter = pass.wrapping_add(1);
        if counts.moved == 0 {
            report.converged = true;
            break;
        }
        region = region.union(&counts.bbox.grown(g.dims));
    }
    report.region = [region.min.to_array(), region.max.to_array()];
    report
}

struct BlockPass<'a> {
    src: &'a DisplacementField,
    start: &'a DisplacementField,
    coeff: &'a [Coefficients],
    pass: u32,
    repair: bool,
    region: &'a Region,
}

impl BlockPass<'_> {
    /// Runs the block at `base` and writes its elements into `dst`; returns the faces (bit f:
    /// -x, +x, -y, +y, -z, +z) on which an element moved.
    fn run_block(
        &self,
        base: UVec3,
        settings: &ChainMailSettings,
        dst: &mut DisplacementField,
        counts: &mut PassCounts,
    ) -> u32 {
        let g = self.src.geometry;
        let h = g.spacing();
        let b = CHAINMAIL_BLOCK;
        let end = (base + b).min(g.dims);
        let ext = end - base;
        let local = |e: UVec3| -> usize {
            let l = e - base;
            (l.x + ext.x * (l.y + ext.y * l.z)) as usize
        };
        let inside = |e: UVec3| e.cmpge(base).all() && e.cmplt(end).all();
        let n = (ext.x * ext.y * ext.z) as usize;
        let mut elems = Vec::with_capacity(n);
        for z in base.z..end.z {
            for y in base.y..end.y {
                for x in base.x..end.x {
                    elems.push(UVec3::new(x, y, z));
                }
            }
        }
        // Local state: displacement, woken for the colour's next iteration (by a neighbour's
        // move in the iteration before), moved in this pass.
        let mut disp: Vec<Vec3> = elems.iter().map(|&e| self.src.displacement(g.index(e))).collect();
        let mut woke = vec![false; n];
        let mut moved_now = vec![false; n];
        let pinned = |i: usize| self.src.flags(i) & PINNED_BIT != 0;
        let moved_last_pass = |i: usize| {
            let np = self.src.flags(i) & PASS_MASK;
            np != 0 && np.wrapping_add(1) == self.pass
        };
        let colour_of = |e: UVec3| (e.x + e.y + e.z) & 1;
        // The cap as stages/chainmail.rs passes it to the kernel.
        let cap = settings.local_cap.clamp(2, 1 << 20);
        // `t` counts the iterations run (the first of each colour runs even when nothing of it
        // is awake), `it` those that ruled on an element.
        let (mut t, mut it) = (0u32, 0u32);
        loop {
            let colour = t & 1;
            let (mut evaluated, mut moved) = (0u32, 0u32);
            // The elements of one colour read only the other's: in place, in any order.
            for (li, &e) in elems.iter().enumerate() {
                let idx = g.index(e);
                if colour_of(e) != colour || self.src.flags(idx) & HELD_BITS != 0 {
                    continue;
                }
                let first = t < 2;
                let awake = std::mem::take(&mut woke[li])
                    || (first && self.repair && self.region.contains(e))
                    || g.neighbours(e).any(|(_, _, nb)| {
                        let ni = g.index(nb);
                        pinned(ni) || (first && moved_last_pass(ni))
                    });
                if !awake {
                    continue;
                }
                evaluated += 1;
                let neighbours = g.neighbours(e).map(|(axis, dir, nb)| {
                    let ni = g.index(nb);
                    let dn = if inside(nb) { disp[local(nb)] } else { self.src.displacement(ni) };
                    (axis, dir, dn, &self.coeff[ni])
                });
                let d0 = self.start.displacement(idx);
                if let Some((nd, m)) = rule(disp[li], d0, &self.coeff[idx], neighbours, h, settings.epsilon) {
                    disp[li] = nd;
                    moved_now[li] = true;
                    moved += 1;
                    counts.max_move = counts.max_move.max(m.max(0.0));
                    counts.bbox.include(e);
                    for (_, _, nb) in g.neighbours(e) {
                        if inside(nb) {
                            woke[local(nb)] = true;
                        }
                    }
                }
            }
            t += 1;
            if evaluated > 0 {
                it += 1;
                counts.evaluated += evaluated as u64;
                counts.moved += moved;
            }
            // After both colours' first iteration, one that moves nothing leaves the other
            // colour nothing to do (beside a pin it rules again on unchanged inputs).
            if (moved == 0 && t >= 2) || t >= cap {
                break;
            }
        }
        counts.local_iterations += it;
        let mut faces = 0u32;
        for (li, &e) in elems.iter().enumerate() {
            let idx = g.index(e);
            dst.texels[idx] = if moved_now[li] {
                let l = e - base;
                for a in 0..3 {
                    if l[a] == 0 {
                        faces |= 1 << (2 * a);
                    }
                    if l[a] == b - 1 {
                        faces |= 1 << (2 * a + 1);
                    }
                }
                let held = self.src.flags(idx) & HELD_BITS;
                let d = disp[li];
                [d.x, d.y, d.z, f32::from_bits(held | (self.pass & PASS_MASK))]
            } else {
                self.src.texels[idx]
            };
        }
        faces
    }
}
