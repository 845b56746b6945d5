//! Relaxation in blocks (`reference::relax_block`, the twin of `relax_block.comp`) against
//! oracles that do not share its schedule: a chain worked by hand, the global red-black passes
//! on a grid of one block, and the link invariant (no GPU needed).

use glam::{UVec3, Vec3};
use proptest::prelude::*;
use vkdeform::grid::{Coefficients, DisplacementField, GridGeometry, ModelBox, Region};
use vkdeform::reference::relax::{relax, RelaxRule, RelaxSchedule, RelaxSettings};
use vkdeform::reference::relax_block::relax_blocks;
use vkdeform::reference::{parallel_chainmail, violations, ChainMailSettings};

fn settings(rule: RelaxRule, constrained: bool, schedule: RelaxSchedule, local_sweeps: u32) -> RelaxSettings {
    RelaxSettings { rule, band: 0.05, constrained, epsilon: 1e-6, schedule, local_sweeps }
}

fn whole(g: GridGeometry) -> Region {
    Region { min: UVec3::ZERO, max: g.dims }
}

/// 16 elements along x (blocks 0 and 1), h = 1/16, all at rest but element 8, displaced by h
/// along x (not pinned).
fn bumped_chain() -> (DisplacementField, Vec<Coefficients>, f32) {
    let geometry =
        GridGeometry::new(UVec3::new(16, 1, 1), ModelBox { extent: Vec3::new(1.0, 0.0625, 0.0625) }).unwrap();
    let h = geometry.spacing().x;
    let mut field = DisplacementField::at_rest(geometry);
    field.texels[8][0] = h;
    (field, vec![Coefficients { amin: 0.5, amax: 1.5, shear: 0.3 }; 16], h)
}

#[test]
fn a_bumped_chain_relaxes_in_the_hand_worked_block_sweeps() {
    // Unconstrained median on a chain: an inner element takes the mean of its two neighbours,
    // an end one its only neighbour's value. Four sweeps per pass (even x, odd, even, odd).
    // Pass 0 relaxes block 0 (x 0..8) against the frozen halo x = 8 (at 1 h):
    //   sweep 0 (even) moves nothing; sweep 1: x7 = (0 + 1) / 2 = 1/2; sweep 2: x6 = 1/4;
    //   sweep 3: x5 = 1/8, x7 = (1/4 + 1) / 2 = 5/8. Moves 0 + 1 + 1 + 2 = 4, the largest 1/2 h.
    // Pass 1 relaxes block 1 (x 8..16) against the frozen halo x = 7 (at 5/8 h):
    //   sweep 0: x8 = (5/8 + 0) / 2 = 5/16 (a move of 11/16 h); sweep 1: x9 = 5/32 (x15 has
    //   only x14, at rest); sweep 2: x8 = (5/8 + 5/32) / 2 = 25/64, x10 = 5/64; sweep 3:
    //   x9 = (25/64 + 5/64) / 2 = 15/64, x11 = 5/128. Moves 1 + 1 + 2 + 2 = 6.
    // Every value is a short binary fraction: exact in f32 on any device.
    let (mut f, coeff, h) = bumped_chain();
    let s = settings(RelaxRule::Median, false, RelaxSchedule::Block, 4);
    let all = whole(f.geometry);
    let r = relax_blocks(&mut f, &coeff, all, &s, 2);
    let u: Vec<f32> = (0..16).map(|i| f.displacement(i).x / h).collect();
    let expected = [
        0.0,
        0.0,
        0.0,
        0.0,
        0.0,
        1.0 / 8.0,
        1.0 / 4.0,
        5.0 / 8.0,
        25.0 / 64.0,
        15.0 / 64.0,
        5.0 / 64.0,
        5.0 / 128.0,
        0.0,
        0.0,
        0.0,
        0.0,
    ];
    assert_eq!(u, expected);
    assert_eq!(r.moved_per_pass, [4, 6]);
    assert_eq!(r.max_move_per_pass_h, [0.5, 11.0 / 16.0]);
    assert_eq!(r.local_iterations_per_pass, [4, 4]);
    assert_eq!(r.evaluated_total, 2 * 4 * 4);
    assert!(!r.converged);

    // Not the global red-black smoother: there x8 moves in the first pass (x = 8 is even).
    let (mut g, _, _) = bumped_chain();
    let all = whole(g.geometry);
    relax(&mut g, &coeff, all, &settings(RelaxRule::Median, false, RelaxSchedule::RedBlack, 2), 8);
    assert_ne!(g.texels, f.texels);
}

/// A grabbed, inhomogeneous field at its ChainMail equilibrium, with the pins released.
fn settled(dims: [u32; 3], seed: u64) -> (DisplacementField, Vec<Coefficients>) {
    let geometry = GridGeometry::new(UVec3::from_array(dims), ModelBox { extent: Vec3::new(1.0, 0.9, 0.8) }).unwrap();
    let n = geometry.len();
    let mut x = seed | 1;
    let mut next = move || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        (x >> 11) as f32 / (1u64 << 53) as f32
    };
    let coeff: Vec<Coefficients> = (0..n)
        .map(|_| {
            let soft = next() < 0.5;
            if soft {
                Coefficients { amin: 0.6, amax: 1.5, shear: 0.35 }
            } else {
                Coefficients { amin: 0.9, amax: 1.1, shear: 0.1 }
            }
        })
        .collect();
    let at = Vec3::new(0.3 + 0.4 * next(), 0.3 + 0.3 * next(), 0.3 + 0.3 * next());
    let elems = geometry.nearest_eight(at);
    let mut field = DisplacementField::at_rest(geometry);
    field.grab(&elems, Vec3::ZERO, false);
    let mv = Vec3::new(next() - 0.5, next() - 0.5, next() - 0.5) * 3.0 * geometry.spacing();
    field.grab(&elems, mv, true);
    let r = parallel_chainmail(&mut field, &coeff, &ChainMailSettings::default(), &mut 1);
    assert!(r.converged);
    // Release the pins (the next frame's view): every element may relax.
    for t in field.texels.iter_mut() {
        t[3] = 0.0;
    }
    (field, coeff)
}

#[test]
fn a_grid_of_one_block_is_the_global_red_black_passes_sweep_for_pass() {
    for rule in [RelaxRule::Median, RelaxRule::Gibson] {
        for (dims, sweeps) in [([8, 7, 6], 6), ([5, 8, 3], 10)] {
            let (start, coeff) = settled(dims, 0x0b10c + dims[1] as u64);
            let all = whole(start.geometry);
            // One pass of `sweeps` sweeps, and three passes (the second runs no block: a
            // single block has colour 0) against 2 * sweeps red-black passes.
            for (passes, rb_passes) in [(1, sweeps), (3, 2 * sweeps)] {
                let mut b = start.clone();
                let rb_s = settings(rule, true, RelaxSchedule::RedBlack, 2);
                let rb = {
                    let mut f = start.clone();
                    let r = relax(&mut f, &coeff, all, &rb_s, rb_passes);
                    (f, r)
                };
                let r = relax_blocks(&mut b, &coeff, all, &settings(rule, true, RelaxSchedule::Block, sweeps), passes);
                assert!(rb.1.moved_total > 0, "{rule:?} {dims:?}: the red-black passes moved nothing");
                assert_eq!(b.texels, rb.0.texels, "{rule:?} {dims:?} {passes} passes");
                assert_eq!(r.moved_total, rb.1.moved_total, "{rule:?} {dims:?}");
                let peak = rb.1.max_move_per_pass_h.iter().copied().fold(0.0, f32::max);
                assert_eq!(r.peak_max_move_h, peak);
            }
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 12, ..ProptestConfig::default() })]

    /// Constrained relaxation in blocks keeps every link that held (each element moves while
    /// its six neighbours stay), on grids of several blocks, bricks' edges included; the Jacobi
    /// schedule on the same input breaks links, so the check can fail.
    #[test]
    fn block_relaxation_keeps_every_link(seed in 1u64..1_000_000, nx in 9u32..20, ny in 5u32..18, nz in 5u32..12) {
        let (start, coeff) = settled([nx, ny, nz], seed);
        let before = violations(&start, &coeff, 1e-4);
        prop_assert_eq!(before.violated_links, 0);
        for rule in [RelaxRule::Median, RelaxRule::Gibson] {
            let mut f = start.clone();
            let all = whole(f.geometry);
            let r = relax_blocks(&mut f, &coeff, all, &settings(rule, true, RelaxSchedule::Block, 10), 6);
            let after = violations(&f, &coeff, 1e-4);
            prop_assert!(after.violated_links == 0 && after.max_violation_h <= 1e-4,
                "{:?}: {} links violated, {} h", rule, after.violated_links, after.max_violation_h);
            prop_assert!(r.moved_total > 0);
        }
    }
}

#[test]
fn jacobi_relaxation_of_the_same_fields_breaks_links() {
    // The contrast of the property above: the same check sees links broken by the schedule
    // whose neighbours move together.
    let mut broken = 0;
    for seed in 1..=12u64 {
        let (mut f, coeff) = settled([14, 11, 8], seed * 7919);
        let all = whole(f.geometry);
        relax(&mut f, &coeff, all, &settings(RelaxRule::Median, true, RelaxSchedule::Jacobi, 2), 10);
        if violations(&f, &coeff, 1e-4).violated_links > 0 {
            broken += 1;
        }
    }
    assert!(broken >= 3, "Jacobi broke links on {broken} of 12 fields");
}
