//! What a frame reports: its kind and status, the CPU comparison, the pick, the grids' memory.

use serde::Serialize;

use crate::reference::invert::InverseStats;
use crate::reference::{PassReport, ViolationReport};

/// Links violated by more than this (in units of h) mean the constraints do not all hold.
pub const VIOLATION_TOL_H: f32 = 1e-4;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FrameStatus {
    /// ChainMail stopped because no element moved, and every link held.
    Equilibrium,
    /// No element moved but links were still violated: pins that pull against each other.
    StuckWithViolations,
    /// The pass cap was reached while elements still moved.
    PassCap,
    /// Bricked: the pool ran out of slots, so the deformation could not reach where it had to,
    /// and the grab was undone: the grid keeps the state from before it.
    PoolFull,
    /// ChainMail left every link held but links were violated after relaxation: only the
    /// Jacobi schedule or unconstrained relaxation can do this.
    RelaxationViolations,
    /// One pinned set only, but the frame started from links an earlier frame left violated
    /// (conflicting pins whose un-held set has been released since, a Jacobi or unconstrained
    /// relaxation, a loaded field) and ChainMail's repair pass could not restore them all.
    InheritedViolations,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FrameKind {
    Grab,
    /// A mouse drag: collision pick, then a grab at the hit (or "no collision").
    Drag,
    /// Relaxation after the last interaction, until the largest move is at most epsilon.
    IdleRelaxation,
}

/// GPU against CPU references for one frame.
#[derive(Clone, Debug, Serialize)]
pub struct Verification {
    /// Largest forward-displacement difference after ChainMail and relaxation, in units of h.
    pub forward_max_diff_h: f64,
    /// Largest inverse-displacement difference over the elements both sides inverted to within
    /// the tolerance, in units of h. (Where the iteration diverges, its iterates are chaotic and
    /// are not compared; `inverse_converged_mismatch` counts disagreement on convergence.)
    pub inverse_max_diff_h: f64,
    /// Largest difference of the per-element inverse residual over the same elements, in h.
    pub residual_max_diff_h: f64,
    /// Elements that converged on one side only.
    pub inverse_converged_mismatch: u32,
    pub cpu_chainmail_passes: u32,
    pub cpu_relax_passes: u32,
    /// The CPU reference's whole relaxation report (per-pass moves, local iterations, rule
    /// applications), for tests that compare the counters; not written to reports.
    #[serde(skip)]
    pub cpu_relax: PassReport,
    /// The CPU references' statistics of the same inversion.
    pub cpu_inverse: InverseStats,
    pub cpu_chainmail_ms: f64,
    pub cpu_relax_ms: f64,
    pub cpu_invert_ms: f64,
    /// Benchmarks (`Engine::time_global_rule`): the paper's global rule on the CPU from the
    /// same input as a block-scheduled ChainMail.
    pub cpu_global_rule: Option<GlobalRuleTiming>,
}

/// The global ChainMail rule on the CPU beside the block schedule's twin.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct GlobalRuleTiming {
    pub passes: u32,
    pub ms: f64,
    /// Largest difference of its equilibrium from the block schedule's, in units of h.
    pub max_diff_h: f64,
}

/// What a drag's collision pick found.
#[derive(Clone, Debug, Serialize)]
pub struct PickReport {
    pub from: [f32; 2],
    pub to: [f32; 2],
    /// False: the ray met no tissue (TF opacity above zero); nothing was grabbed.
    pub hit: bool,
    /// Distance from the eye to the hit, model units.
    pub t: f32,
    /// The hit in deformed (displayed) model space, and where that tissue rests.
    pub deformed: [f32; 3],
    pub rest: [f32; 3],
    pub gpu_ms: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct FrameReport {
    pub index: usize,
    pub kind: FrameKind,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pick: Option<PickReport>,
    /// GPU time of stage 1: the collision pick (drags) and the grab.
    pub manipulation_gpu_ms: f64,
    pub at: [f32; 3],
    #[serde(rename = "move")]
    pub mv: [f32; 3],
    pub pinned: Vec<[u32; 3]>,
    #[serde(flatten)]
    pub chainmail: PassReport,
    pub status: FrameStatus,
    /// Link violations right after ChainMail (they decide `status`).
    pub chainmail_violation: ViolationReport,
    pub batches: u32,
    pub chainmail_gpu_ms: f64,
    pub relax: PassReport,
    pub relax_gpu_ms: f64,
    /// Link violations and folds after relaxation.
    pub violation: ViolationReport,
    pub inverse: InverseStats,
    pub invert_gpu_ms: f64,
    /// GPU time of the constraint and fold checks (after ChainMail and after relaxation).
    pub check_gpu_ms: f64,
    /// Elements the ChainMail and relaxation passes processed (read, ruled on, written).
    pub chainmail_processed: u64,
    pub relax_processed: u64,
    /// Bricked: allocations the full pool refused during this frame (0 when dense). With
    /// refusals but no violated link the result stands; otherwise the grab was undone.
    pub bricks_refused: u32,
    /// The grab was undone for want of pool slots (status `pool_full`).
    pub rolled_back: bool,
    /// Bricked: inverse-grid brick requests the full inverse pool refused in this frame. Where
    /// they were refused the inverse reads as zero, so the rendering shows that tissue undeformed.
    pub inverse_bricks_refused: u32,
    /// Bricked: growth steps the pools took in this frame (forward, inverse). A grab the
    /// forward pool refused is undone, the pool grown and the grab run again; the frames that
    /// were undone are not reported.
    pub pool_growths: [u32; 2],
    /// Wall time of those growth steps (new atlases, copies, sets made again), ms.
    pub pool_growth_ms: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub verification: Option<Verification>,
}

/// One grid's memory: what is resident now and at peak against the dense grid of the same
/// dims. Dense grids are always fully resident.
#[derive(Clone, Debug, Serialize)]
pub struct GridMemory {
    pub storage: &'static str,
    /// Brick side (0 when dense).
    pub brick: u32,
    pub bricks_total: u32,
    /// Slots with memory now (the pool grows in steps up to `bricks_max_capacity`, the budget's).
    pub bricks_capacity: u32,
    pub bricks_max_capacity: u32,
    pub bricks_resident: u32,
    pub bricks_peak: u32,
    pub bricks_released: u32,
    pub bricks_refused: u32,
    /// Bytes of the resident elements' layers (all of them when dense).
    pub resident_bytes: u64,
    pub peak_bytes: u64,
    /// Bytes the dense grid of the same dims takes.
    pub dense_bytes: u64,
    /// Bytes allocated on the device (the pool at capacity, page table, bookkeeping).
    pub reserved_bytes: u64,
}

impl GridMemory {
    pub(super) fn of(stats: Option<crate::grid::bricks::BrickStats>, dense_bytes: u64, bricks_total: u32) -> Self {
        match stats {
            None => Self {
                storage: "dense",
                brick: 0,
                bricks_total: 0,
                bricks_capacity: 0,
                bricks_max_capacity: 0,
                bricks_resident: 0,
                bricks_peak: 0,
                bricks_released: 0,
                bricks_refused: 0,
                resident_bytes: dense_bytes,
                peak_bytes: dense_bytes,
                dense_bytes,
                reserved_bytes: dense_bytes,
            },
            Some(s) => Self {
                storage: "bricked",
                brick: s.brick,
                bricks_total,
                bricks_capacity: s.capacity,
                bricks_max_capacity: s.max_capacity,
                bricks_resident: s.resident,
                bricks_peak: s.peak,
                bricks_released: s.released,
                bricks_refused: s.refused,
                resident_bytes: s.resident_bytes,
                peak_bytes: s.peak_bytes,
                dense_bytes: s.dense_bytes,
                reserved_bytes: s.reserved_bytes,
            },
        }
    }

    /// Resident bytes as a fraction of dense.
    pub fn resident_fraction(&self) -> f64 {
        self.resident_bytes as f64 / self.dense_bytes.max(1) as f64
    }

    /// One line for the console.
    pub fn describe(&self, name: &str) -> String {
        let mib = |b: u64| b as f64 / 1048576.0;
        if self.storage == "dense" {
            return format!("{name}: dense, {:.2} MiB", mib(self.dense_bytes));
        }
        format!(
            "{name}: bricked {b}^3, {r} of {t} bricks resident (peak {p}, capacity {c} of at most {mc}, released {rel}, \
             refused {ref_}); {rb:.2} MiB resident ({pct:.2}% of dense {db:.2} MiB), peak {pb:.2} MiB, {res:.2} MiB reserved",
            b = self.brick,
            r = self.bricks_resident,
            t = self.bricks_total,
            p = self.bricks_peak,
            c = self.bricks_capacity,
            mc = self.bricks_max_capacity,
            rel = self.bricks_released,
            ref_ = self.bricks_refused,
            rb = mib(self.resident_bytes),
            pct = 100.0 * self.resident_fraction(),
            db = mib(self.dense_bytes),
            pb = mib(self.peak_bytes),
            res = mib(self.reserved_bytes),
        )
    }
}

/// Memory of both grids.
#[derive(Clone, Debug, Serialize)]
pub struct MemoryReport {
    pub forward: GridMemory,
    pub inverse: GridMemory,
}
