//! The parallel, inverted ChainMail rule on the CPU, pass for pass as `chainmail.comp` and
//! `chainmail_step.comp` run it: ping-pong buffers, the same active region, the same pass
//! numbers in the flags, the same epsilon drop and the same float operations.

use glam::{UVec3, Vec3};
use serde::Serialize;

use crate::grid::field::{HELD_BITS, PASS_MASK, PINNED_BIT};
use crate::grid::{Coefficients, DisplacementField, Region};

#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ChainMailSettings {
    /// Pass cap; reaching it is reported as not converged.
    pub max_passes: u32,
    /// Corrections of at most `epsilon * h` are dropped.
    pub epsilon: f32,
    /// Every element of the initial region is awake in the first pass (the engine sets it
    /// when the last frame ended with violated links, so that they are ruled on again).
    pub repair: bool,
    /// How a pass is scheduled: the paper's one rule application per element per pass, or
    /// iteration to a local fixed point inside each 8³ block per pass (`reference::block`).
    pub schedule: ChainMailSchedule,
    /// Block schedule: most local iterations of one block in one pass (then the block runs on
    /// in the next pass); each iteration rules on one colour of a red-black split, so at least
    /// 2 (one of each).
    pub local_cap: u32,
}

/// The schedule of a ChainMail pass (scene key `pipeline.chainmail_schedule`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ChainMailSchedule {
    /// Each pass loads every 8³ block of the active region with a one-element halo into shared
    /// memory and iterates the rule there until the block is still (or `local_cap`).
    #[default]
    Block,
    /// Each pass applies the rule once to every element of the active region (the paper).
    Global,
}

/// Elements per side of a block of the block schedule (the halo makes it 10³ in shared memory).
pub const CHAINMAIL_BLOCK: u32 = 8;

/// Default local iteration cap: enough for a wave to cross a block and come back (3 × 8 per way).
pub const DEFAULT_LOCAL_CAP: u32 = 64;

impl Default for ChainMailSettings {
    fn default() -> Self {
        Self {
            max_passes: 10_000,
            epsilon: 1e-6,
            repair: false,
            schedule: ChainMailSchedule::Block,
            local_cap: DEFAULT_LOCAL_CAP,
        }
    }
}

/// What a run of passes (ChainMail or relaxation) did; the GPU loop reports the same.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct PassReport {
    /// Passes that ran, including the final one that moved nothing.
    pub passes: u32,
    /// A pass moved nothing before the cap.
    pub converged: bool,
    /// Elements moved in each pass that ran.
    pub moved_per_pass: Vec<u32>,
    /// Largest move of each pass that ran, in units of h (per axis, the largest axis).
    pub max_move_per_pass_h: Vec<f32>,
    pub moved_total: u64,
    /// Moved count of the last pass that ran: the remaining work when the cap was hit.
    pub last_moved: u32,
    /// Largest move of the last pass that ran, in units of h.
    pub last_max_move_h: f32,
    /// Largest move of any pass, in units of h.
    pub peak_max_move_h: f32,
    /// The final active region (min inclusive, max exclusive).
    pub region: [[u32; 3]; 2],
    /// Block schedule: local iterations of each pass that ran, summed over its blocks (empty
    /// for the global schedule and relaxation).
    pub local_iterations_per_pass: Vec<u32>,
    /// Rule applications (awake elements ruled on), over all passes and local iterations.
    pub evaluated_total: u64,
}

pub type ChainMailReport = PassReport;

impl PassReport {
    /// Accounts one pass that ran (convergence is the loop's to decide).
    pub fn record_pass(&mut self, moved: u32, max_move_h: f32) {
        self.passes += 1;
        self.moved_per_pass.push(moved);
        self.max_move_per_pass_h.push(max_move_h);
        self.moved_total += moved as u64;
        self.last_moved = moved;
        self.last_max_move_h = max_move_h;
        self.peak_max_move_h = self.peak_max_move_h.max(max_move_h);
    }
}

/// Largest per-axis move in units of h, as the shaders compute it.
#[inline]
pub fn move_in_h(delta: Vec3, h: Vec3) -> f32 {
    let rel = delta / h;
    rel.x.max(rel.y.max(rel.z))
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

/// The new texel of element `e` for pass `pass`, reading `src`, with its move in units of h;
/// `None` when it does not move. `awake` wakes the element whatever its neighbours did (the
/// first pass of a repair).
#[inline]
#[allow(clippy::too_many_arguments)]
pub fn update_element(
    src: &DisplacementField,
    start: &DisplacementField,
    coeff: &[Coefficients],
    e: UVec3,
    pass: u32,
    epsilon: f32,
    awake: bool,
) -> Option<([f32; 4], f32)> {
    let g = src.geometry;
    let idx = g.index(e);
    let flags = src.flags(idx);
    if flags & HELD_BITS != 0 {
        return None;
    }
    let active = awake
        || g.neighbours(e).any(|(_, _, n)| {
            let nf = src.flags(g.index(n));
            let np = nf & PASS_MASK;
            nf & PINNED_BIT != 0 || (np != 0 && np.wrapping_add(1) == pass)
        });
    if !active {
        return None;
    }
    let h = g.spacing();
    let neighbours = g.neighbours(e).map(|(axis, dir, n)| {
        let ni = g.index(n);
        (axis, dir, src.displacement(ni), &coeff[ni])
    });
    // The conflict rule measures from where the element was when this deformation began.
    let (nd, m) = rule(src.displacement(idx), start.displacement(idx), &coeff[idx], neighbours, h, epsilon)?;
    Some(([nd.x, nd.y, nd.z, f32::from_bits((flags & HELD_BITS) | (pass & PASS_MASK))], m))
}

/// The rule itself, for an awake element at `d` that stood at `d0` when this deformation began:
/// clamp into the intersection of the boxes its neighbours (`(axis, dir, displacement,
/// coefficients)`) allow; on an empty axis take the bound farther from `d0`. `None` when the
/// correction is at most `epsilon * h` on every axis; else the new displacement and the move in
/// units of h. The same float operations as `chainmail_rule.glsl` (both kernels).
#[inline]
pub fn rule<'c>(
    d: Vec3,
    d0: Vec3,
    ce: &Coefficients,
    neighbours: impl Iterator<Item = (usize, i32, Vec3, &'c Coefficients)>,
    h: Vec3,
    epsilon: f32,
) -> Option<(Vec3, f32)> {
    let mut lo = Vec3::splat(f32::NEG_INFINITY);
    let mut hi = Vec3::splat(f32::INFINITY);
    for (axis, dir, dn, cn) in neighbours {
        let link = Coefficients::link(ce, cn);
        for c in 0..3 {
            let (bl, bh) = link.allowed_offset(axis, dir, c, h[axis]);
            lo[c] = lo[c].max(dn[c] + bl);
            hi[c] = hi[c].min(dn[c] + bh);
        }
    }
    let mut nd = d;
    for c in 0..3 {
        nd[c] = if lo[c] <= hi[c] {
            d[c].max(lo[c]).min(hi[c])
        } else if (lo[c] - d0[c]).abs() >= (hi[c] - d0[c]).abs() {
            lo[c]
        } else {
            hi[c]
        };
    }
    let tol = h * epsilon;
    let delta = (nd - d).abs();
    if delta.cmpgt(tol).any() {
        Some((nd, move_in_h(delta, h)))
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
    let initial = initial_region(field);
    parallel_chainmail_over(field, coeff, settings, pass_counter, initial)
}

/// [`parallel_chainmail`] from a given initial region (the engine's: the pins grown by one,
/// and for a repair the whole deformed region too).
pub fn parallel_chainmail_over(
    field: &mut DisplacementField,
    coeff: &[Coefficients],
    settings: &ChainMailSettings,
    pass_counter: &mut u32,
    initial: Region,
) -> ChainMailReport {
    if settings.schedule == ChainMailSchedule::Block {
        return super::block::block_chainmail_over(field, coeff, settings, pass_counter, initial);
    }
    let eps = settings.epsilon;
    let start = field.clone();
    let first = *pass_counter;
    let repair = settings.repair;
    run_passes(field, initial, settings.max_passes, pass_counter, 1, |src, e, pass| {
        update_element(src, &start, coeff, e, pass, eps, repair && pass == first)
    })
}

/// The CPU twin of the GPU pass loop: ping-pong over a growing region until
/// `quiet_to_converge` consecutive passes move nothing or `max_passes` ran.
/// `update(src, e, pass)` gives an element's new texel and move.
pub fn run_passes(
    field: &mut DisplacementField,
    initial: Region,
    max_passes: u32,
    pass_counter: &mut u32,
    quiet_to_converge: u32,
    update: impl Fn(&DisplacementField, UVec3, u32) -> Option<([f32; 4], f32)>,
) -> PassReport {
    let g = field.geometry;
    let mut region = initial;
    let mut report = PassReport::default();
    if region.is_empty() {
        report.converged = true;
        return report;
    }
    let mut dst = field.clone();
    let mut quiet = 0u32;
    while report.passes < max_passes {
        let pass = *pass_counter;
        let mut moved = 0u32;
        let mut max_move = 0.0f32;
        let mut bbox = Region::EMPTY;
        for z in region.min.z..region.max.z {
            for y in region.min.y..region.max.y {
                for x in region.min.x..region.max.x {
                    let e = UVec3::new(x, y, z);
                    let idx = g.index(e);
                    match update(field, e, pass) {
                        Some((t, m)) => {
                            dst.texels[idx] = t;
                            moved += 1;
                            max_move = max_move.max(m.max(0.0));
                            bbox.include(e);
                        }
                        None => dst.texels[idx] = field.texels[idx],
                    }
                }
            }
        }
        std::mem::swap(field, &mut dst);
        report.record_pass(moved, max_move);
        *pass_counter = pass.wrapping_add(1);
        if moved == 0 {
            quiet += 1;
            if quiet >= quiet_to_converge.max(1) {
                report.converged = true;
                break;
            }
            continue;
        }
        quiet = 0;
        region = region.union(&bbox.grown(g.dims));
    }
    report.region = [region.min.to_array(), region.max.to_array()];
    report
}
