//! Relaxation on the CPU, pass for pass as `relax.comp` runs it.
//!
//! - Median rule (the paper's): each element moves to the per-axis median of the positions its
//!   neighbours imply; a neighbour `n` implies `r_e + d_n` (its position minus its rest offset),
//!   so per axis this is the median of the neighbours' displacements (the mean of the middle two
//!   for an even count).
//! - Gibson's rule: each element moves by the mean of its neighbours' violations of an
//!   equilibrium box (on-axis `[1 - band, 1 + band] h`, lateral `band h`).
//!
//! When constrained (the default) the result is clamped into the ChainMail box that the links to
//! all neighbours allow, so relaxation smooths within the tissue's limits. Pinned and fixed
//! elements stay; corrections of at most `epsilon * h` are dropped.
//!
//! Schedule. Red-black (the default): a pass relaxes only the elements of one colour,
//! `(x + y + z) & 1 == (pass - first_pass) & 1`, and keeps the others. All six neighbours of an
//! element have the other colour, so the box it is clamped into is the one its neighbours keep
//! during the pass: a constrained pass cannot break a link that held when it began, and a
//! component whose box is empty (a link already broken on entry) stays where it is. The run has
//! converged after two consecutive passes that move nothing. Jacobi (the old schedule, kept to
//! measure against): every element every pass, clamped against neighbours that move in the
//! same pass, so together they can leave a link violated. Blocks ([`super::relax_block`]): a
//! pass relaxes the 8³ blocks of one colour of a checkerboard over blocks, each in
//! `local_sweeps` red-black sweeps of its own, in place.

use glam::{UVec3, Vec3};
use serde::{Deserialize, Serialize};

use super::parallel::{move_in_h, run_passes, PassReport};
use crate::grid::{Coefficients, DisplacementField, Region};

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RelaxRule {
    #[default]
    Median,
    Gibson,
}

/// Which elements a relaxation pass updates.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RelaxSchedule {
    /// One colour of the checkerboard per pass: no two neighbours move in the same pass.
    #[default]
    RedBlack,
    /// Every element every pass (the old schedule): can break links; kept for measurement.
    Jacobi,
    /// One colour of a checkerboard over 8³ blocks per pass; each such block runs
    /// `local_sweeps` red-black sweeps over its elements in shared memory (`relax_block.comp`).
    Block,
}

impl RelaxSchedule {
    /// Consecutive passes that move nothing before the run has converged.
    pub fn quiet_to_converge(self) -> u32 {
        match self {
            RelaxSchedule::RedBlack | RelaxSchedule::Block => 2,
            RelaxSchedule::Jacobi => 1,
        }
    }

    /// Whether an element moves only while its neighbours stay (so a constrained relaxation
    /// keeps every link that held): all but Jacobi.
    pub fn keeps_links(self) -> bool {
        self != RelaxSchedule::Jacobi
    }

    /// Whether element `e` is relaxed in the pass `pass_in_run` passes after the run's first.
    #[inline]
    pub fn updates(self, e: UVec3, pass_in_run: u32) -> bool {
        match self {
            RelaxSchedule::RedBlack => (e.x + e.y + e.z) & 1 == pass_in_run & 1,
            RelaxSchedule::Jacobi => true,
            // The elements of the blocks that run in this pass; those blocks are swept by
            // `relax_block::relax_blocks` (which `relax` calls), not updated once each by
            // `relax_element`.
            RelaxSchedule::Block => {
                let b = e / super::relax_block::RELAX_BLOCK;
                (b.x + b.y + b.z) & 1 == pass_in_run & 1
            }
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct RelaxSettings {
    pub rule: RelaxRule,
    /// Gibson's equilibrium band, in units of h.
    pub band: f32,
    /// Clamp the result into the ChainMail box of the neighbours' links.
    pub constrained: bool,
    pub epsilon: f32,
    pub schedule: RelaxSchedule,
    /// Block schedule: red-black sweeps of a block per pass (at least 2: one of each colour).
    pub local_sweeps: u32,
}

/// Median of the first `n` values (1..=6), as `relax.comp` computes it.
pub fn median(values: &mut [f32]) -> f32 {
    let n = values.len();
    values.sort_by(|a, b| a.total_cmp(b));
    if n % 2 == 1 {
        values[n / 2]
    } else {
        (values[n / 2 - 1] + values[n / 2]) * 0.5
    }
}

/// The new texel of element `e` in the pass `pass_in_run` passes after the run's first, and its
/// move in units of h, or `None` when it stays.
pub fn relax_element(
    src: &DisplacementField,
    coeff: &[Coefficients],
    e: UVec3,
    pass_in_run: u32,
    s: &RelaxSettings,
) -> Option<([f32; 4], f32)> {
    if src.is_held(src.geometry.index(e)) || !s.schedule.updates(e, pass_in_run) {
        return None;
    }
    relaxed_texel(src, coeff, e, s)
}

/// The rule itself for element `e` (not held), reading its neighbours in `src`: the new texel
/// and its move in units of h, or `None` when the move is at most `epsilon * h`. The same float
/// operations as `relax_rule.glsl` (`relax.comp`, `relax_block.comp`).
pub fn relaxed_texel(
    src: &DisplacementField,
    coeff: &[Coefficients],
    e: UVec3,
    s: &RelaxSettings,
) -> Option<([f32; 4], f32)> {
    let g = src.geometry;
    let idx = g.index(e);
    let h = g.spacing();
    let d = src.displacement(idx);
    let band = Coefficients { amin: 1.0 - s.band, amax: 1.0 + s.band, shear: s.band };
    let mut per_axis: [Vec<f32>; 3] = [Vec::with_capacity(6), Vec::with_capacity(6), Vec::with_capacity(6)];
    let mut sum = Vec3::ZERO;
    let mut n = 0u32;
    let mut lo = Vec3::splat(f32::NEG_INFINITY);
    let mut hi = Vec3::splat(f32::INFINITY);
    for (axis, dir, q) in g.neighbours(e) {
        let qi = g.index(q);
        let dn = src.displacement(qi);
        if s.constrained {
            let link = Coefficients::link(&coeff[idx], &coeff[qi]);
            for c in 0..3 {
                let (bl, bh) = link.allowed_offset(axis, dir, c, h[axis]);
                lo[c] = lo[c].max(dn[c] + bl);
                hi[c] = hi[c].min(dn[c] + bh);
            }
        }
        for c in 0..3 {
            per_axis[c].push(dn[c]);
        }
        n += 1;
        if s.rule == RelaxRule::Gibson {
            for c in 0..3 {
                let (lo, hi) = band.allowed_offset(axis, dir, c, h[axis]);
                let off = d[c] - dn[c];
                let fix = off.max(lo).min(hi) - off;
                sum[c] += fix;
            }
        }
    }
    if n == 0 {
        return None;
    }
    let mut nd = match s.rule {
        RelaxRule::Gibson => d + sum / n as f32,
        RelaxRule::Median => Vec3::new(median(&mut per_axis[0]), median(&mut per_axis[1]), median(&mut per_axis[2])),
    };
    if s.constrained {
        for c in 0..3 {
            nd[c] = if lo[c] <= hi[c] {
                nd[c].max(lo[c]).min(hi[c])
            } else if s.schedule.keeps_links() {
                d[c]
            } else if lo[c].abs() >= hi[c].abs() {
                lo[c]
            } else {
                hi[c]
            };
        }
    }
    let delta = (nd - d).abs();
    if delta.cmpgt(h * s.epsilon).any() {
        let t = src.texels[idx];
        Some(([nd.x, nd.y, nd.z, t[3]], move_in_h(delta, h)))
    } else {
        None
    }
}

/// Runs up to `max_passes` relaxation passes over `initial` (growing by one per pass where
/// elements moved), stopping early once the schedule's quiet passes moved nothing.
pub fn relax(
    field: &mut DisplacementField,
    coeff: &[Coefficients],
    initial: Region,
    settings: &RelaxSettings,
    max_passes: u32,
) -> PassReport {
    if settings.schedule == RelaxSchedule::Block {
        return super::relax_block::relax_blocks(field, coeff, initial, settings, max_passes);
    }
    let first = 1;
    let mut counter = first;
    run_passes(field, initial, max_passes, &mut counter, settings.schedule.quiet_to_converge(), |src, e, pass| {
        relax_element(src, coeff, e, pass.wrapping_sub(first), settings)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_of_odd_and_even_counts() {
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&mut [4.0, 1.0, 3.0, 2.0]), 2.5);
        assert_eq!(median(&mut [5.0]), 5.0);
        assert_eq!(median(&mut [6.0, 1.0, 5.0, 2.0, 4.0, 3.0]), 3.5);
    }
}
