//! The CPU references against each other and against the closed form (no GPU needed).

mod common;

use glam::{UVec3, Vec3};
use proptest::prelude::*;
use vkdeform::engine::max_diff_h;
use vkdeform::grid::{Coefficients, DisplacementField, GridGeometry, ModelBox, Region};
use vkdeform::reference::gibson::gibson_chainmail;
use vkdeform::reference::ldf::ldf_chainmail;
use vkdeform::reference::{closed_form, parallel_chainmail, violations, ChainMailSettings};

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
        let dims = [nx, ny, nz];
        let c = case(dims, Vec3::ONE, Vec3::new(ax, ay, az), Vec3::new(mx, my, mz));
        let coeff = common::random_coefficients(dims, seed).coeff;
        let mut p = c.grabbed.clone();
        let r = parallel_chainmail(&mut p, &coeff, &ChainMailSettings::default(), &mut 1);
        prop_assert!(r.converged);
        prop_assert!(r.passes <= nx + ny + nz + 50, "{} passes", r.passes);
        prop_assert!(!p.has_non_finite());
        let v = violations(&p, &coeff, 1e-4);
        prop_assert_eq!(v.violated_links, 0, "{:?}", v);
        let mut l = c.grabbed.clone();
        ldf_chainmail(&mut l, &coeff, &c.start, 1e-6);
        prop_assert!(max_diff_h(&p, &l) < 1e-5, "{}", max_diff_h(&p, &l));
    }
}
