//! The CPU references against each other and against the closed form (no GPU needed).

mod common;

use glam::{UVec3, Vec3};
use proptest::prelude::*;
use vkdeform::engine::max_diff_h;
use vkdeform::grid::{Coefficients, DisplacementField, GridGeometry, ModelBox, Region};
use vkdeform::reference::gibson::gibson_chainmail;
use vkdeform::reference::ldf::ldf_chainmail;
use vkdeform::reference::{closed_form, parallel_chainmail, violations, ChainMailSchedule, ChainMailSettings};

struct Case {
    geometry: GridGeometry,
    start: DisplacementField,
    grabbed: DisplacementField,
    pinned: Region,
    mv: Vec3,
}

fn case(dims: [u32; 3], extent: Vec3, at: Vec3, mv_h: Vec3) -> Case {
    let geometry = GridGeometry::new(UVec3::from_array(dims), ModelBox { extent }).unwrap();
    let elems = geometry.nearest_eight(at);
    let mut pinned = Region::EMPTY;
    elems.iter().for_each(|&e| pinned.include(e));
    let mut start = DisplacementField::at_rest(geometry);
    start.grab(&elems, Vec3::ZERO, false);
    let mv = mv_h * geometry.spacing();
    let mut grabbed = start.clone();
    grabbed.grab(&elems, mv, true);
    Case { geometry, start, grabbed, pinned, mv }
}

fn diff_to(field: &DisplacementField, expected: &[Vec3]) -> f64 {
    let h = field.geometry.spacing().min_element() as f64;
    (0..expected.len()).map(|i| (field.displacement(i) - expected[i]).abs().max_element() as f64).fold(0.0, f64::max)
        / h
}

fn global() -> ChainMailSettings {
    ChainMailSettings { schedule: ChainMailSchedule::Global, ..ChainMailSettings::default() }
}

fn block(local_cap: u32) -> ChainMailSettings {
    ChainMailSettings { schedule: ChainMailSchedule::Block, local_cap, ..ChainMailSettings::default() }
}

const SOFT: Coefficients = Coefficients { amin: 0.7, amax: 1.4, shear: 0.3 };

#[test]
fn gibson_and_ldf_match_the_closed_form_in_homogeneous_material() {
    for (at, mv) in
        [(Vec3::splat(0.5), Vec3::new(3.0, 0.0, 0.0)), (Vec3::new(0.3, 0.6, 0.5), Vec3::new(2.0, -1.5, 1.0))]
    {
        let c = case([18, 16, 14], Vec3::new(1.0, 0.9, 0.8), at, mv);
        let coeff = vec![SOFT; c.geometry.len()];
        let expected = closed_form::homogeneous_grab(&c.geometry, &SOFT, &c.pinned, c.mv);
        let mut g = c.grabbed.clone();
        gibson_chainmail(&mut g, &coeff, 1e-6);
        assert!(diff_to(&g, &expected) < 1e-3, "Gibson: {}", diff_to(&g, &expected));
        let mut l = c.grabbed.clone();
        ldf_chainmail(&mut l, &coeff, &c.start, 1e-6);
        assert!(diff_to(&l, &expected) < 1e-3, "LDF: {}", diff_to(&l, &expected));
        let mut p = c.grabbed.clone();
        let r = parallel_chainmail(&mut p, &coeff, &ChainMailSettings::default(), &mut 1);
        assert!(r.converged);
        assert!(diff_to(&p, &expected) < 1e-3, "parallel: {}", diff_to(&p, &expected));
    }
}

#[test]
fn gibson_leaves_violations_in_inhomogeneous_material_where_ldf_does_not() {
    let dims = [16, 16, 16];
    let c = case(dims, Vec3::ONE, Vec3::new(0.5, 0.5, 0.5), Vec3::new(4.0, 3.0, -2.0));
    let coeff = common::random_coefficients(dims, 99).coeff;
    let mut g = c.grabbed.clone();
    gibson_chainmail(&mut g, &coeff, 1e-6);
    let mut l = c.grabbed.clone();
    ldf_chainmail(&mut l, &coeff, &c.start, 1e-6);
    let vg = violations(&g, &coeff, 1e-4);
    let vl = violations(&l, &coeff, 1e-4);
    assert_eq!(vl.violated_links, 0, "{vl:?}");
    assert!(vg.violated_links > 0, "first-moved-first-processed is not exact here: {vg:?}");
}

#[test]
fn rigid_material_settles_within_nx_ny_nz_passes_on_the_cpu() {
    let dims = [9, 7, 5];
    let c = case(dims, Vec3::ONE, Vec3::splat(0.99), Vec3::new(-1.0, 2.0, 0.5));
    let coeff = vec![Coefficients::RIGID; c.geometry.len()];
    let mut p = c.grabbed.clone();
    let r = parallel_chainmail(&mut p, &coeff, &ChainMailSettings::default(), &mut 1);
    assert!(r.converged && r.passes <= 21, "{} passes", r.passes);
    let expected = vec![c.mv; c.geometry.len()];
    assert!(diff_to(&p, &expected) < 1e-5);
}

#[test]
fn passes_grow_with_the_affected_region_not_the_grid() {
    // A soft material stops the deformation early: passes ~ the affected region's L1 radius.
    let dims = [40, 40, 40];
    let soft = Coefficients { amin: 0.5, amax: 2.0, shear: 1.0 };
    let c = case(dims, Vec3::ONE, Vec3::splat(0.5), Vec3::new(2.0, 0.0, 0.0));
    let coeff = vec![soft; c.geometry.len()];
    let mut p = c.grabbed.clone();
    let r = parallel_chainmail(&mut p, &coeff, &ChainMailSettings::default(), &mut 1);
    assert!(r.converged);
    // 2 h of push is absorbed after 4 steps ahead (0.5 h each) and 2 laterally (1 h each).
    assert!(r.passes <= 8, "{} passes", r.passes);
    let ext: Vec<u32> = (0..3).map(|a| r.region[1][a] - r.region[0][a]).collect();
    assert!(ext.iter().all(|&e| e < 20), "region {:?}", r.region);
}

/// Grabs the element nearest `at` in random materials (`seed`) and moves it by `mv` h, runs
/// the parallel rule with `settings`, and checks what every schedule must reach: converged, no
/// NaN, no violated link, and the largest-displacement-first equilibrium within 1e-5 h.
fn reaches_the_ldf_equilibrium(
    dims: [u32; 3],
    at: Vec3,
    mv: Vec3,
    seed: u64,
    settings: &ChainMailSettings,
) -> Result<vkdeform::reference::parallel::PassReport, TestCaseError> {
    let c = case(dims, Vec3::ONE, at, mv);
    let coeff = common::random_coefficients(dims, seed).coeff;
    let mut p = c.grabbed.clone();
    let r = parallel_chainmail(&mut p, &coeff, settings, &mut 1);
    prop_assert!(r.converged);
    prop_assert!(!p.has_non_finite());
    let v = violations(&p, &coeff, 1e-4);
    prop_assert_eq!(v.violated_links, 0, "{:?}", v);
    let mut l = c.grabbed.clone();
    ldf_chainmail(&mut l, &coeff, &c.start, 1e-6);
    prop_assert!(max_diff_h(&p, &l) < 1e-5, "{}", max_diff_h(&p, &l));
    Ok(r)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, .. ProptestConfig::default() })]

    /// For any material and grab: the parallel rule converges, every link holds, no NaN, and it
    /// reaches the largest-displacement-first equilibrium.
    #[test]
    fn parallel_rule_reaches_the_ldf_equilibrium(
        nx in 2u32..12, ny in 1u32..10, nz in 1u32..9,
        ax in 0.0f32..1.0, ay in 0.0f32..1.0, az in 0.0f32..1.0,
        mx in -4.0f32..4.0, my in -4.0f32..4.0, mz in -4.0f32..4.0,
        seed in 1u64..1000,
    ) {
        let r = reaches_the_ldf_equilibrium(
            [nx, ny, nz], Vec3::new(ax, ay, az), Vec3::new(mx, my, mz), seed, &global())?;
        prop_assert!(r.passes <= nx + ny + nz + 50, "{} passes", r.passes);
    }
}

/// A chain of 16 elements along x (two 8-element blocks), amin = 0.5: each link may shorten by
/// h / 2. Element 0 is pinned and pushed by `push_h` h.
fn chain(push_h: f32) -> (DisplacementField, Vec<Coefficients>, f32) {
    let geometry =
        GridGeometry::new(UVec3::new(16, 1, 1), ModelBox { extent: Vec3::new(1.0, 0.0625, 0.0625) }).unwrap();
    let h = geometry.spacing().x;
    assert_eq!(h, 0.0625);
    let mut field = DisplacementField::at_rest(geometry);
    field.grab(&[UVec3::ZERO], Vec3::new(push_h * h, 0.0, 0.0), false);
    (field, vec![Coefficients { amin: 0.5, amax: 1.5, shear: 0.3 }; 16], h)
}

#[test]
fn a_pushed_chain_settles_in_the_hand_worked_block_passes() {
    // Equilibrium: u_k = max(0, push - k / 2) h, exact in binary for these pushes. Local
    // iterations are red-black: iteration t rules on the elements of parity t (here x), in
    // place. Element 1 is beside the pin (awake in every iteration of its colour).
    // Push 3 h (inside block 0). Pass 1, block 0: iteration 0 (even) has nothing awake;
    // iteration t >= 1 moves element t (the wave runs down the chain, one element per
    // iteration); iteration 6 rules on {4, 6} and moves nothing. Awake per iteration: {}, {1},
    // {2}, {1,3}, {2,4}, {1,3,5}, {4,6}: 6 iterations that rule, 11 applications, 5 moves.
    // Pass 2: the even {2,4,6}, then the odd {1,3,5} wake (a neighbour moved in pass 1), none
    // moves: 2 iterations, 6 applications; converged. The global rule takes 6 passes.
    let (mut f, coeff, h) = chain(3.0);
    let r = parallel_chainmail(&mut f, &coeff, &block(64), &mut 1);
    let u: Vec<f32> = (0..16).map(|i| f.displacement(i).x / h).collect();
    assert_eq!(u, [3.0, 2.5, 2.0, 1.5, 1.0, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
    assert!(r.converged);
    assert_eq!(r.moved_per_pass, [5, 0]);
    assert_eq!(r.local_iterations_per_pass, [6, 2]);
    assert_eq!(r.evaluated_total, 17);
    let g = parallel_chainmail(&mut chain(3.0).0, &coeff, &global(), &mut 1);
    assert_eq!(g.moved_per_pass, [1, 1, 1, 1, 1, 0]);

    // Push 6 h: the wave crosses into block 1. Pass 1: block 0 moves 1..=7 in iterations 1..=7
    // (element 7 takes the conflict's far bound against the frozen halo 8 at rest), iteration 8
    // rules on {6}: 8 iterations, 15 applications (block 1 does not meet the region yet).
    // Pass 2: block 0 rules on {2,4,6} and {1,3,5,7}, nothing moves (2 iterations); block 1
    // moves 8 (woken by the halo's 7), 9, 10, 11 in iterations 0..=3, iteration 4 rules on
    // {10, 12}: 5 iterations. Pass 3: block 0 rules on {1, 7} (odd; the even iteration has
    // nothing), block 1 on {8,10,12} and {9,11}: 1 + 2 iterations, nothing moves.
    let (mut f, coeff, h) = chain(6.0);
    let r = parallel_chainmail(&mut f, &coeff, &block(64), &mut 1);
    let u: Vec<f32> = (0..16).map(|i| f.displacement(i).x / h).collect();
    let expected: Vec<f32> = (0..16).map(|k| (6.0 - 0.5 * k as f32).max(0.0)).collect();
    assert_eq!(u, expected);
    assert!(r.converged);
    assert_eq!(r.moved_per_pass, [7, 4, 0]);
    assert_eq!(r.local_iterations_per_pass, [8, 7, 3]);
    assert_eq!(r.evaluated_total, 15 + 7 + 8 + 2 + 5);
    // The flags carry the pass of each element's last move.
    let passes: Vec<u32> = (0..16).map(|i| f.flags(i) & vkdeform::grid::field::PASS_MASK).collect();
    assert_eq!(passes, [0, 1, 1, 1, 1, 1, 1, 1, 2, 2, 2, 2, 0, 0, 0, 0]);
    // A cap of 4 iterations splits the wave over passes: pass 1 moves 1..=3 (iteration 0 is
    // empty); pass 2 moves 4..=7; pass 3, block 1 moves 8..=11 (block 0 is still); pass 4
    // moves nothing.
    let (mut f, coeff, _) = chain(6.0);
    let r = parallel_chainmail(&mut f, &coeff, &block(4), &mut 1);
    assert!(r.converged);
    assert_eq!(r.moved_per_pass, [3, 4, 4, 0]);
    assert!(max_diff_h(&f, &chain_at(6.0)) == 0.0);
}

fn chain_at(push_h: f32) -> DisplacementField {
    let (mut f, _, h) = chain(push_h);
    for k in 0..16 {
        f.texels[k][0] = (push_h - 0.5 * k as f32).max(0.0) * h;
    }
    f
}

#[test]
fn block_schedule_reaches_the_closed_form_in_a_quarter_of_the_passes() {
    for (at, mv) in
        [(Vec3::splat(0.5), Vec3::new(8.0, 0.0, 0.0)), (Vec3::new(0.3, 0.6, 0.5), Vec3::new(6.0, -4.5, 3.0))]
    {
        let c = case([40, 36, 32], Vec3::new(1.0, 0.9, 0.8), at, mv);
        let coeff = vec![SOFT; c.geometry.len()];
        let expected = closed_form::homogeneous_grab(&c.geometry, &SOFT, &c.pinned, c.mv);
        let mut g = c.grabbed.clone();
        let rg = parallel_chainmail(&mut g, &coeff, &global(), &mut 1);
        let mut b = c.grabbed.clone();
        let rb = parallel_chainmail(&mut b, &coeff, &block(64), &mut 1);
        assert!(rg.converged && rb.converged);
        assert!(diff_to(&b, &expected) < 1e-3, "block vs closed form: {}", diff_to(&b, &expected));
        assert!(max_diff_h(&b, &g) < 1e-5, "block vs global: {}", max_diff_h(&b, &g));
        assert_eq!(violations(&b, &coeff, 1e-4).violated_links, 0);
        assert!(rb.passes * 4 <= rg.passes, "{} block passes against {} global", rb.passes, rg.passes);
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, .. ProptestConfig::default() })]

    /// For any material, grab and local cap, the block schedule converges, keeps every link,
    /// and reaches the largest-displacement-first equilibrium, over grids of several blocks.
    #[test]
    fn block_schedule_reaches_the_ldf_equilibrium(
        nx in 2u32..26, ny in 1u32..20, nz in 1u32..18,
        ax in 0.0f32..1.0, ay in 0.0f32..1.0, az in 0.0f32..1.0,
        mx in -8.0f32..8.0, my in -8.0f32..8.0, mz in -8.0f32..8.0,
        seed in 1u64..1000, local_cap in 2u32..80,
    ) {
        let at = Vec3::new(ax, ay, az);
        let mv = Vec3::new(mx, my, mz);
        let r = reaches_the_ldf_equilibrium([nx, ny, nz], at, mv, seed, &block(local_cap))?;
        let c = case([nx, ny, nz], Vec3::ONE, at, mv);
        let mut g = c.grabbed.clone();
        let rg = parallel_chainmail(&mut g, &common::random_coefficients([nx, ny, nz], seed).coeff, &global(), &mut 1);
        prop_assert!(r.passes <= rg.passes, "{} block passes against {} global", r.passes, rg.passes);
    }
}
