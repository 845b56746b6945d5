//! Relaxation in blocks on the CPU, pass for pass as `relax_block.comp` runs it.
//!
//! The grid is cut into 8³ blocks (aligned to its origin) and the blocks are coloured like a
//! checkerboard, `(bx + by + bz) & 1`. Pass `p` of a run (counted from 0) relaxes the blocks of
//! colour `p & 1` that meet the active region; the others stay as they are. A block relaxes its
//! own elements (all of them, not only those in the region) in red-black sweeps: sweep `t`
//! applies the rule of [`super::relax::relaxed_texel`] to its elements whose `x + y + z` has the
//! parity of `t`, in place, until two sweeps in a row move nothing or `local_sweeps` (at least
//! 2) ran. Its halo (the face neighbours outside it) belongs to blocks of the other colour,
//! which do not move in this pass.
//!
//! So every element moves while all six of its neighbours stay: inside the block they have
//! the other element colour, across a face they lie in a block of the other block colour. A
//! constrained relaxation clamps into the box its neighbours' links allow and keeps every link
//! that held, as the global red-black passes do. It is not the same smoother: a block sees its
//! neighbour blocks' latest positions only one pass later, and it runs `local_sweeps` sweeps
//! per pass where red-black runs one. A grid of one block (at most 8 per side) relaxed from a
//! region covering it is the global red-black passes, sweep for pass.
//!
//! A pass's moved count is the sum of its sweeps' moves, its largest move the largest of any
//! sweep; its local iterations count the sweeps that ruled on an element, summed over blocks.
//! The run has converged after two passes in a row that move nothing (one of each block colour).

use glam::UVec3;

use super::parallel::PassReport;
use super::relax::{relaxed_texel, RelaxSettings};
use crate::grid::{Coefficients, DisplacementField, Region};

/// Elements per side of a relaxation block (the halo makes it 10³ in shared memory).
pub const RELAX_BLOCK: u32 = 8;

/// The sweeps of one block per pass that `relax_block.comp` runs for `settings` (at least 2).
pub fn sweeps(settings: &RelaxSettings) -> u32 {
    settings.local_sweeps.clamp(2, 1 << 16)
}

/// What one pass did.
struct PassCounts {
    moved: u32,
    max_move: f32,
    bbox: Region,
    local_iterations: u32,
    evaluated: u64,
}

/// Runs up to `max_passes` passes over `initial` (the region grows by the moved elements' box,
/// grown by one), stopping after two passes in a row that move nothing.
pub fn relax_blocks(
    field: &mut DisplacementField,
    coeff: &[Coefficients],
    initial: Region,
    settings: &RelaxSettings,
    max_passes: u32,
) -> PassReport {
    let g = field.geometry;
    let mut report = PassReport::default();
    let mut region = initial;
    if region.is_empty() {
        report.converged = true;
        return report;
    }
    let mut quiet = 0u32;
    let mut pass_in_run = 0u32;
    while report.passes < max_passes {
        let mut counts = PassCounts { moved: 0, max_move: 0.0, bbox: Region::EMPTY, local_iterations: 0, evaluated: 0 };
        let bmin = region.min / RELAX_BLOCK;
        let bmax = (region.max + RELAX_BLOCK - 1) / RELAX_BLOCK;
        for bz in bmin.z..bmax.z {
            for by in bmin.y..bmax.y {
                for bx in bmin.x..bmax.x {
                    if (bx + by + bz) & 1 == pass_in_run & 1 {
                        relax_block(field, coeff, UVec3::new(bx, by, bz) * RELAX_BLOCK, settings, &mut counts);
                    }
                }
            }
        }
        report.record_pass(counts.moved, counts.max_move);
        report.local_iterations_per_pass.push(counts.local_iterations);
        report.evaluated_total += counts.evaluated;
        pass_in_run += 1;
        if counts.moved == 0 {
            quiet += 1;
            if quiet >= 2 {
                report.converged = true;
                break;
            }
            continue;
        }
        quiet = 0;
        region = region.union(&counts.bbox.grown(g.dims));
    }
    report.region = [region.min.to_array(), region.max.to_array()];
    report
}

/// The sweeps of the block at `base`, in place: the elements of one colour read only the
/// other colour's (in the block, or in the halo, which no block of this pass writes).
fn relax_block(
    field: &mut DisplacementField,
    coeff: &[Coefficients],
    base: UVec3,
    settings: &RelaxSettings,
    counts: &mut PassCounts,
) {
    let g = field.geometry;
    let end = (base + RELAX_BLOCK).min(g.dims);
    let cap = sweeps(settings);
    let (mut t, mut quiet) = (0u32, 0u32);
    loop {
        let colour = t & 1;
        let (mut evaluated, mut moved) = (0u32, 0u32);
        for z in base.z..end.z {
            for y in base.y..end.y {
                for x in base.x..end.x {
                    let e = UVec3::new(x, y, z);
                    let idx = g.index(e);
                    if (x + y + z) & 1 != colour || field.is_held(idx) {
                        continue;
                    }
                    evaluated += 1;
                    if let Some((texel, m)) = relaxed_texel(field, coeff, e, settings) {
                        field.texels[idx] = texel;
                        moved += 1;
                        counts.max_move = counts.max_move.max(m.max(0.0));
                        counts.bbox.include(e);
                    }
                }
            }
        }
        t += 1;
        if evaluated > 0 {
            counts.local_iterations += 1;
            counts.evaluated += evaluated as u64;
        }
        counts.moved += moved;
        quiet = if moved == 0 { quiet + 1 } else { 0 };
        if quiet >= 2 || t >= cap {
            break;
        }
    }
}
