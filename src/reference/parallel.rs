//! The parallel, inverted ChainMail rule on the CPU, pass for pass as `chainmail.comp` and
//! `chainmail_step.comp` run it: ping-pong buffers, the same active region, the same pass
//! numbers in the flags, the same epsilon drop and the same float operations.

use glam::{UVec3, Vec3};
use serde::Serialize;

use crate::grid::field::{PASS_MASK, PINNED_BIT};
use crate::grid::{Coefficients, DisplacementField, Region};

#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ChainMailSettings {
    /// Pass cap; reaching it is reported as not converged.
    pub max_passes: u32,
    /// Corrections of at most `epsilon * h` are dropped.
    pub epsilon: f32,
}

impl Default for ChainMailSettings {
    fn default() -> Self {
        Self { max_passes: 10_000, epsilon: 1e-6 }
    }
}

#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct ChainMailReport {
    /// Passes that ran, including the final one that moved nothing.
    pub passes: u32,
    /// A pass moved nothing before the cap.
    pub converged: bool,
    /// Elements moved in each pass that ran.
    pub moved_per_pass: Vec<u32>,
    pub moved_total: u64,
    /// Moved count of the last pass that ran: the remaining work when the cap was hit.
    pub last_moved: u32,
    /// The final active region (min inclusive, max exclusive).
    pub region: [[u32; 3]; 2],
}

/// The initial active region: the pinned elements' bounding box grown by one.
pub fn initial_region(field: &DisplacementField) -> Region {
    let mut r = Region::EMPTY;
    for i in 0..field.texels.len() {
        if field.is_pinned(i) {
            r.include(field.geometry.coord(i));
        }
    }
    r.grown(field.geometry.dims)
}

/// The new texel of element `e` for pass `pass`, reading `src`; `None` when it does not move.
#[inline]
pub fn update_element(
    src: &DisplacementField,
    coeff: &[Coefficients],
    e: UVec3,
    pass: u32,
    epsilon: f32,
) -> Option<[f32; 4]> {
    let g = src.geometry;
    let idx = g.index(e);
    let flags = src.flags(idx);
    if flags & PINNED_BIT != 0 {
        return None;
    }
    let active = g.neighbours(e).any(|(_, _, n)| {
        let nf = src.flags(g.index(n));
        let np = nf & PASS_MASK;
        nf & PINNED_BIT != 0 || (np != 0 && np.wrapping_add(1) == pass)
    });
    if !active {
        return None;
    }
    let h = g.spacing();
    let mut lo = Vec3::splat(f32::NEG_INFINITY);
    let mut hi = Vec3::splat(f32::INFINITY);
    for (axis, dir, n) in g.neighbours(e) {
        let ni = g.index(n);
        let dn = src.displacement(ni);
        let link = Coefficients::link(&coeff[idx], &coeff[ni]);
        for c in 0..3 {
            let (bl, bh) = link.allowed_offset(axis, dir, c, h[axis]);
            lo[c] = lo[c].max(dn[c] + bl);
            hi[c] = hi[c].min(dn[c] + bh);
        }
    }
    let d = src.displacement(idx);
    let mut nd = d;
    for c in 0..3 {
        nd[c] = if lo[c] <= hi[c] {
            d[c].max(lo[c]).min(hi[c])
        } else if lo[c].abs() >= hi[c].abs() {
            lo[c]
        } else {
            hi[c]
        };
    }
    let tol = h * epsilon;
    let delta = (nd - d).abs();
    if delta.cmpgt(tol).any() {
        Some([nd.x, nd.y, nd.z, f32::from_bits((flags & PINNED_BIT) | (pass & PASS_MASK))])
    } else {
        None
    }
}

/// Runs the parallel rule to equilibrium or the pass cap. `pass_counter` is the global pass
/// number (the GPU keeps the same counter); it starts at 1 and is advanced per pass that runs.
pub fn parallel_chainmail(
    field: &mut DisplacementField,
    coeff: &[Coefficients],
    settings: &ChainMailSettings,
    pass_counter: &mut u32,
) -> ChainMailReport {
    let g = field.geometry;
    let mut region = initial_region(field);
    let mut report = ChainMailReport::default();
    if region.is_empty() {
        report.converged = true;
        return report;
    }
    let mut dst = field.clone();
    while report.passes < settings.max_passes {
        let pass = *pass_counter;
        let mut moved = 0u32;
        let mut bbox = Region::EMPTY;
        for z in region.min.z..region.max.z {
            for y in region.min.y..region.max.y {
                for x in region.min.x..region.max.x {
                    let e = UVec3::new(x, y, z);
                    let idx = g.index(e);
                    match update_element(field, coeff, e, pass, settings.epsilon) {
                        Some(t) => {
                            dst.texels[idx] = t;
                            moved += 1;
                            bbox.include(e);
                        }
                        None => dst.texels[idx] = field.texels[idx],
                    }
                }
            }
        }
        std::mem::swap(field, &mut dst);
        report.passes += 1;
        report.moved_per_pass.push(moved);
        report.moved_total += moved as u64;
        report.last_moved = moved;
        *pass_counter = pass.wrapping_add(1);
        if moved == 0 {
            report.converged = true;
            break;
        }
        region = region.union(&bbox.grown(g.dims));
    }
    report.region = [region.min.to_array(), region.max.to_array()];
    report
}
