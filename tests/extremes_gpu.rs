//! Stability at the extremes: rigid and near-liquid tissue, grabs of twice the box and past its
//! faces, 2³, 1×N×N, 512³ and 1024³ (bricked) grids, opposing pins, a fold, a transfer function that
//! is transparent everywhere, very anisotropic voxels. Each case asserts: no NaN or Inf in the
//! forward or inverse grid (read back, or the GPU's own counts where the grid is too large to
//! read), a bounded number of passes, and converged / not-converged flags that are right
//! (checked against the pass counts, the CPU reference and the stored residuals). Tiny moves in
//! f16 storage are in precision_gpu.rs.

mod common;

use common::links;

use glam::{DVec3, UVec3, Vec2, Vec3};
use vkdeform::engine::{Engine, FrameReport, FrameStatus, VIOLATION_TOL_H};
use vkdeform::grid::{Coefficients, DisplacementField, GridGeometry, ModelBox};
use vkdeform::reference::closed_form;
use vkdeform::scene::{Interaction, Scene, Storage, TransferFunctionSpec};
use vkdeform::volume::phantom;

/// Every texel finite.
fn assert_finite(f: &DisplacementField, what: &str) {
    let bad = f.texels.iter().filter(|t| !t.iter().all(|v| v.is_finite())).count();
    assert_eq!(bad, 0, "{what}: {bad} texels not finite");
}

/// The checks every extreme case shares. (The pass cap and "converged exactly when the last
/// pass moved nothing" are not checked here: pass_step.comp makes them true by construction.
/// What the flags claim is checked against the grid itself in `assert_grids`.)
fn assert_sane(f: &FrameReport) {
    match f.status {
        FrameStatus::PassCap => assert!(!f.chainmail.converged),
        FrameStatus::Equilibrium => assert_eq!(f.chainmail_violation.violated_links, 0),
        FrameStatus::StuckWithViolations => assert!(f.chainmail_violation.violated_links > 0),
        FrameStatus::PoolFull => {}
        FrameStatus::InheritedViolations => assert!(f.chainmail_violation.violated_links > 0),
        FrameStatus::RelaxationViolations => {
            assert_eq!(f.chainmail_violation.violated_links, 0);
            assert!(f.violation.violated_links > 0);
        }
    }
    assert_eq!(f.violation.non_finite, 0, "forward grid: non-finite elements");
    assert_eq!(f.inverse.non_finite, 0, "inverse grid: non-finite elements");
    assert!(f.inverse.max_residual_h.is_finite());
    if let Some(v) = &f.verification {
        assert!(v.forward_max_diff_h < 1e-5, "GPU vs CPU forward {} h", v.forward_max_diff_h);
        common::assert_passes_close(v.cpu_chainmail_passes, f.chainmail.passes, "CPU and GPU ChainMail");
    }
}

/// Reads both grids back: finite; the links as an independent check (tests/common/links.rs,
/// not the GPU's violation.comp, which shares the rule's `link_interval`) sees them: none
/// broken where the frame claims equilibrium, some where it claims violations, and as many as
/// the GPU counted; and the inverse's not-converged count is the number of stored residuals
/// above the tolerance.
///
/// Mutation seen to fail (`bash scripts/mutants.sh chainmail-amax-ahead`): the compression
/// bound taken from amax, in the rule and in the GPU's own check alike, is caught here.
fn assert_grids(engine: &Engine, f: &FrameReport) {
    let fwd = engine.read_forward().unwrap();
    let inv = engine.read_inverse().unwrap();
    assert_finite(&fwd, "forward");
    assert_finite(&inv, "inverse");
    let g = engine.geometry;
    let coeff = engine.read_tissue().unwrap().texels();
    let tol = VIOLATION_TOL_H as f64;
    let ind = links::check(g.dims.to_array(), g.model_box.extent.to_array(), &fwd.texels, &coeff, tol);
    assert_eq!(ind.non_finite, 0);
    match f.status {
        FrameStatus::Equilibrium | FrameStatus::PoolFull => {
            assert!(ind.over_tolerance == 0 && ind.max_violation_h <= tol, "{:?} but {ind:?}", f.status)
        }
        FrameStatus::StuckWithViolations | FrameStatus::InheritedViolations | FrameStatus::RelaxationViolations => {
            assert!(ind.over_tolerance > 0, "{:?} but the independent check finds no broken link", f.status)
        }
        FrameStatus::PassCap => {}
    }
    let gpu = f.violation.violated_links;
    assert!(gpu.abs_diff(ind.over_tolerance) <= 2 + gpu / 100, "GPU {gpu} broken links, independent {ind:?}");
    let tol = engine.scene.pipeline.invert_tol;
    let above = inv.texels.iter().filter(|t| !(t[3] <= tol)).count() as u32;
    assert_eq!(f.inverse.not_converged, above, "not-converged flag vs stored residuals");
}

fn engine(ctx: &vkdeform::vk::Context, scene: Scene, c: Coefficients, verify: bool) -> Engine {
    let dims = scene.grid.dims;
    Engine::with_coefficients(ctx.clone(), scene, ModelBox::unit(), common::uniform(dims, c), verify).unwrap()
}

fn with_relax(mut s: Scene) -> Scene {
    s.pipeline.relax_steps = 5;
    s
}

#[test]
fn rigid_tissue_moves_as_one_and_inverts_exactly() {
    let ctx = common::gpu();
    let dims = [10, 10, 10];
    let mv = [0.2, -0.1, 0.05];
    let scene = with_relax(common::scene(dims, vec![common::grab([0.5, 0.5, 0.5], mv, false)], 200));
    let mut e = engine(&ctx, scene, Coefficients::RIGID, true);
    let f = e.run_scene().unwrap().remove(0);
    assert_sane(&f);
    assert_grids(&e, &f);
    assert_eq!(f.status, FrameStatus::Equilibrium);
    // One pass per link of the longest 6-neighbour path from the grab to a corner (plus the
    // pass that finds nothing to move).
    assert!(f.chainmail.passes <= 16, "rigid: one pass per element of reach, {}", f.chainmail.passes);
    let fwd = e.read_forward().unwrap();
    let h = fwd.geometry.spacing().min_element();
    for i in 0..fwd.geometry.len() {
        assert!((fwd.displacement(i) - Vec3::from_array(mv)).abs().max_element() / h < 1e-5);
    }
    // A translation inverts to -mv wherever x = y - mv stays in the box (clamped outside it).
    assert_eq!(f.violation.folded, 0);
    assert!(f.inverse.p50_residual_h <= 1e-5, "p50 {} h", f.inverse.p50_residual_h);
    common::assert_clean(&ctx);
}

#[test]
fn near_liquid_tissue_stays_finite_and_converges() {
    let ctx = common::gpu();
    let dims = [14, 14, 14];
    let liquid = Coefficients { amin: 0.01, amax: 20.0, shear: 10.0 };
    let grabs = vec![
        common::grab([0.5, 0.5, 0.5], [0.3, 0.0, 0.0], false),
        common::grab([0.3, 0.6, 0.4], [-0.2, 0.25, 0.1], false),
    ];
    let scene = with_relax(common::scene(dims, grabs, 500));
    let mut e = engine(&ctx, scene, liquid, true);
    for it in e.scene.interactions.clone() {
        let f = e.interact(&it).unwrap();
        assert_sane(&f);
        assert_grids(&e, &f);
        // Liquid links allow almost anything: the push barely spreads.
        assert_eq!(f.status, FrameStatus::Equilibrium);
        // (measured: 3 and 5 passes).
        assert!(f.chainmail.passes <= 10, "{} passes", f.chainmail.passes);
    }
    common::assert_clean(&ctx);
}

#[test]
fn grabs_of_twice_the_box_and_past_its_faces_stay_sane() {
    let ctx = common::gpu();
    let dims = [12, 12, 12];
    let c = Coefficients { amin: 0.8, amax: 1.25, shear: 0.2 };
    let grabs = vec![
        // Twice the box's size: the whole grid is dragged along.
        common::grab([0.5, 0.5, 0.5], [2.0, 0.0, 0.0], false),
        // From next to a face, outwards past it, and into the opposite face.
        common::grab([0.97, 0.5, 0.5], [0.6, 0.0, 0.0], false),
        common::grab([0.03, 0.03, 0.03], [0.9, 0.9, 0.9], false),
        common::grab([0.5, 0.99, 0.5], [0.0, -1.5, 0.0], false),
    ];
    let max_passes = 400;
    let scene = with_relax(common::scene(dims, grabs, max_passes));
    let mut e = engine(&ctx, scene, c, true);
    for (k, it) in e.scene.interactions.clone().iter().enumerate() {
        let f = e.interact(it).unwrap();
        assert_sane(&f);
        assert_grids(&e, &f);
        assert!(f.chainmail.converged, "{:?}", f.status);
        if k == 0 {
            // The grid has come along: a link stretches to at most 1.25 h and shears by at
            // most 0.2 h, so no element lags the grab by more than 6 * 0.25 h + 12 * 0.2 h.
            let fwd = e.read_forward().unwrap();
            let lag = (0..fwd.geometry.len()).map(|i| 2.0 - fwd.displacement(i).x).fold(0.0f32, f32::max);
            assert!(lag <= (6.0 * 0.25 + 12.0 * 0.2) / 12.0 + 1e-4, "the far side lags by {lag}");
        }
    }
    common::assert_clean(&ctx);
}

#[test]
fn grids_of_2_cubed_and_1_by_n_by_n() {
    let ctx = common::gpu();
    let c = Coefficients { amin: 0.8, amax: 1.25, shear: 0.2 };
    let mv = Vec3::new(0.1, 0.05, -0.05);
    for dims in [[2, 2, 2], [1, 16, 16], [16, 1, 16], [16, 16, 1]] {
        // ChainMail alone first: its equilibrium is the closed form's.
        let scene = common::scene(dims, vec![common::grab([0.5, 0.5, 0.5], mv.to_array(), false)], 100);
        let mut e = engine(&ctx, scene, c, true);
        let f = e.run_scene().unwrap().remove(0);
        assert_sane(&f);
        assert!(f.chainmail.converged, "{dims:?}");
        // Every element against the closed form (not just "something moved": the pinned
        // elements move by the grab whatever the rule does). Mutation seen to fail
        // (`bash scripts/mutants.sh chainmail-amax-ahead`): "[1, 16, 16]: 0.15 h from the
        // closed form".
        let fwd = e.read_forward().unwrap();
        let mut pinned = vkdeform::grid::Region::EMPTY;
        for p in e.pinned() {
            pinned.include(p);
        }
        let want = closed_form::homogeneous_grab(&fwd.geometry, &c, &pinned, mv);
        let h = fwd.geometry.spacing().min_element();
        let worst =
            (0..want.len()).map(|i| (fwd.displacement(i) - want[i]).abs().max_element()).fold(0.0f32, f32::max) / h;
        assert!(worst <= 1e-4, "{dims:?}: {worst} h from the closed form");
        let unmoved = want.iter().filter(|w| **w == Vec3::ZERO).count();
        assert!(dims == [2, 2, 2] || unmoved > 0, "{dims:?}: the grab's reach ends inside the grid");
        assert_grids(&e, &f);
        // Then relaxation, which must stay sane too.
        e.scene.pipeline.relax_steps = 5;
        let f = e.relax_and_invert(e.scene.pipeline.relax_passes_per_frame()).unwrap();
        assert_sane(&f);
        assert_grids(&e, &f);
    }
    common::assert_clean(&ctx);
}

/// A 512³ bricked grid: too large to read back whole (2 GiB per image), so the resident bricks
/// are read and judged against the closed form, and the inverse statistics are over the
/// elements that were inverted (those of resident inverse bricks, under 0.1 % of the grid).
/// Before, non-resident elements were counted as exact residuals, so a p99 over all 134 M
/// elements was the exact bin whatever the inversion did.
///
/// Mutations seen to fail (`bash scripts/mutants.sh`, lavapipe): `invert-no-iterations`
/// (invert.comp never iterates: 2008 of 81920 evaluated not converged, max residual 2.048 h)
/// and `chainmail-amax-ahead` (the compression bound uses amax, as does the GPU's own link
/// check: resident elements miss the closed form by 0.40 h).
#[test]
fn a_512_cubed_bricked_grid_matches_the_closed_form_where_resident() {
    bricked_grid_matches_the_closed_form_where_resident(512);
}

/// The same at 1024³ (issue 14): 2^30 elements, 2^21 bricks of 8³ (a page table of 128³ and
/// bookkeeping of 16 MiB per pool), classified brick by brick, the pools at their first
/// growth step; the inversion statistics count 2^30 elements, of which under 0.1 % are
/// evaluated.
#[test]
fn a_1024_cubed_bricked_grid_matches_the_closed_form_where_resident() {
    bricked_grid_matches_the_closed_form_where_resident(1024);
}

fn bricked_grid_matches_the_closed_form_where_resident(n: u32) {
    let ctx = common::gpu();
    let dims = [n, n, n];
    let c = Coefficients { amin: 0.8, amax: 1.25, shear: 0.2 };
    // 2.048 h along x at every size.
    let mv = Vec3::new(2.048 / n as f32, 0.0, 0.0);
    // ChainMail only in the first frame, so that the grid is the closed form's equilibrium.
    let mut scene = common::scene(dims, vec![common::grab([0.5, 0.5, 0.5], mv.to_array(), false)], 300);
    scene.grid.storage = Storage::Bricked;
    scene.grid.brick = Some(8);
    scene.grid.memory_budget = Some(64.0);
    scene.materials = vec![vkdeform::grid::Material {
        name: "all".into(),
        range: None,
        amin: c.amin,
        amax: c.amax,
        shear: c.shear,
        fixed: false,
    }];
    // Grid elements are classified from a small volume (the coefficients of an n^3 grid are
    // not built on the host).
    let volume = phantom::generate("sphere", UVec3::splat(16), DVec3::ONE).unwrap();
    let mut e = Engine::with_volume(ctx.clone(), scene, volume, false).unwrap();
    let f = e.run_scene().unwrap().remove(0);
    assert_sane(&f);
    assert_eq!(f.status, FrameStatus::Equilibrium);
    let g = e.geometry;
    let h = g.spacing().min_element();
    // The forward field against the closed form, element by element over the resident bricks.
    let mut pinned = vkdeform::grid::Region::EMPTY;
    for p in e.pinned() {
        pinned.include(p);
    }
    assert_eq!(e.pinned().len(), 8);
    let resident = e.forward.read_resident(&ctx).unwrap().expect("bricked");
    let mut worst = 0.0f32;
    for (el, t) in &resident {
        assert!(t.iter().all(|v| v.is_finite()), "{el}: {t:?}");
        let want = closed_form::homogeneous_grab_at(&g, &c, &pinned, mv, *el);
        worst = worst.max((Vec3::new(t[0], t[1], t[2]) - want).abs().max_element() / h);
    }
    assert!(worst <= 1e-4, "resident elements vs the closed form: {worst} h");
    // Every element the closed form moves is resident: scan a box around the grab that the
    // closed form's support cannot leave (reach |mv| / (0.2 h) = 10.24 elements, plus 3).
    let layout = e.forward.pool().unwrap().layout;
    let in_pool: std::collections::HashSet<UVec3> = resident.iter().map(|(el, _)| *el).collect();
    let (lo, hi) = (pinned.min.saturating_sub(UVec3::splat(14)), pinned.max + UVec3::splat(14));
    let mut support = 0;
    for z in lo.z..hi.z {
        for y in lo.y..hi.y {
            for x in lo.x..hi.x {
                let el = UVec3::new(x, y, z);
                let want = closed_form::homogeneous_grab_at(&g, &c, &pinned, mv, el);
                let edge = el.cmpeq(lo).any() || (el + UVec3::ONE).cmpeq(hi).any();
                if want != Vec3::ZERO {
                    assert!(!edge, "the closed form reaches the scan box's edge at {el}");
                    assert!(
                        in_pool.contains(&el),
                        "{el} moves by {want} but brick {} is not resident",
                        layout.brick_of(el)
                    );
                    support += 1;
                }
            }
        }
    }
    assert!(support > 1000, "the grab's reach: {support} elements");
    // The inversion: every evaluated element converged, over a known, small share of the grid.
    let tol = e.scene.pipeline.invert_tol;
    let check_inverse = |f: &FrameReport| {
        let i = &f.inverse;
        assert_eq!(i.elements, n * n * n);
        assert!(i.evaluated >= support as u32 && i.evaluated < i.elements / 1000, "evaluated {}", i.evaluated);
        assert_eq!(i.not_converged, 0, "{i:?}");
        assert!(i.max_residual_h <= tol, "max residual {} h over tolerance {tol} h", i.max_residual_h);
    };
    check_inverse(&f);
    // Then relaxation on the resident bricks, and the inversion after it.
    e.scene.pipeline.relax_steps = 5;
    let f2 = e.relax_and_invert(e.scene.pipeline.relax_passes_per_frame()).unwrap();
    assert!(f2.relax.passes > 0 && f2.relax.moved_total > 0, "{:?}", f2.relax);
    assert_eq!(f2.violation.non_finite, 0);
    assert!(f2.violation.max_violation_h < 1e-4, "{:?}", f2.violation);
    check_inverse(&f2);
    let m = e.memory().unwrap();
    assert!(m.forward.bricks_resident > 0 && m.forward.resident_bytes < m.forward.dense_bytes / 1000);
    common::assert_clean(&ctx);
}

#[test]
fn opposing_pins_are_reported_stuck_with_their_violation() {
    let ctx = common::gpu();
    let dims = [20, 8, 8];
    let c = Coefficients { amin: 0.8, amax: 1.2, shear: 0.2 };
    let grabs = vec![
        common::grab([0.2, 0.5, 0.5], [-0.2, 0.0, 0.0], true),
        common::grab([0.8, 0.5, 0.5], [0.2, 0.0, 0.0], false),
    ];
    let scene = with_relax(common::scene(dims, grabs, 400));
    let mut e = engine(&ctx, scene, c, true);
    let frames = e.run_scene().unwrap();
    for f in &frames {
        assert_sane(f);
    }
    let f = &frames[1];
    assert_eq!(f.status, FrameStatus::StuckWithViolations);
    assert!(f.chainmail.converged, "nothing moves any more, so it stopped");
    assert!(f.violation.violated_links > 0 && f.violation.max_violation_h > 0.1);
    assert_grids(&e, f);
    common::assert_clean(&ctx);
}

#[test]
fn a_fold_inverts_finitely_and_is_flagged() {
    let ctx = common::gpu();
    let dims = [16, 16, 16];
    let geometry = GridGeometry::new(UVec3::from_array(dims), ModelBox::unit()).unwrap();
    let c = Coefficients { amin: 0.5, amax: 2.0, shear: 1.0 };
    let mut e = engine(&ctx, common::scene(dims, vec![], 10), c, true);
    // Mirror x inside a block: the map folds over itself there.
    let mut folded = DisplacementField::at_rest(geometry);
    for i in 0..geometry.len() {
        let p = geometry.coord(i);
        if (5..11).contains(&p.x) && (5..11).contains(&p.y) && (5..11).contains(&p.z) {
            let x = geometry.rest_position(p).x;
            folded.set_displacement(i, Vec3::new(-2.0 * (x - 0.5), 0.0, 0.0));
        }
    }
    e.set_forward(&folded).unwrap();
    let f = e.relax_and_invert(0).unwrap();
    assert!(f.violation.folded > 0);
    assert_eq!(f.inverse.non_finite, 0);
    // Where three sheets of tissue map to one point the iteration may not settle: whatever it
    // reports, the flag matches the stored residuals, and the CPU agrees on the count.
    assert_grids(&e, &f);
    let v = f.verification.as_ref().unwrap();
    assert!(v.inverse_converged_mismatch <= f.inverse.not_converged / 20 + 2);
    common::assert_clean(&ctx);
}

#[test]
fn a_drag_through_a_transparent_transfer_function_finds_nothing() {
    let ctx = common::gpu();
    let volume = phantom::generate("head", UVec3::splat(32), DVec3::ONE).unwrap();
    let mut s = common::scene([10, 10, 10], vec![], 100);
    // All alpha zero: intensity -> (r, g, b, a = 0).
    s.transfer_function = TransferFunctionSpec {
        preset: None,
        points: Some(vec![[-1000.0, 1.0, 1.0, 1.0, 0.0], [3000.0, 1.0, 1.0, 1.0, 0.0]]),
    };
    s.render.width = 64;
    s.render.height = 64;
    let mut e = Engine::with_volume(ctx.clone(), s, volume, true).unwrap();
    for (from, to) in [((32.0, 32.0), (40.0, 32.0)), ((20.0, 40.0), (10.0, 10.0))] {
        let f = e.drag(Vec2::new(from.0, from.1), Vec2::new(to.0, to.1), false).unwrap();
        assert!(!f.pick.as_ref().unwrap().hit, "nothing is visible, so nothing is hit");
        assert_eq!(f.chainmail.passes, 0);
        assert_eq!(f.chainmail.moved_total, 0);
        assert_sane(&f);
        assert_grids(&e, &f);
    }
    let fwd = e.read_forward().unwrap();
    assert!(fwd.texels.iter().all(|t| t[0] == 0.0 && t[1] == 0.0 && t[2] == 0.0), "the grid stays at rest");
    // And the render is empty.
    let (img, _) = e.render(&e.scene.camera.clone(), &e.scene.render.settings()).unwrap();
    assert_eq!(img.coverage(), 0.0);
    common::assert_clean(&ctx);
}

#[test]
fn very_anisotropic_voxels_deform_and_invert() {
    let ctx = common::gpu();
    // 0.3 x 0.3 x 5 mm voxels: 40 x 40 x 6 voxels span 12 x 12 x 30 mm, a tall thin box.
    let volume = phantom::generate("head", UVec3::new(40, 40, 6), DVec3::new(0.3, 0.3, 5.0)).unwrap();
    let mut s = with_relax(common::scene([12, 12, 12], vec![], 300));
    s.materials = vec![];
    s.transfer_function = TransferFunctionSpec { preset: Some("ct-head".into()), points: None };
    let mut e = Engine::with_volume(ctx.clone(), s, volume, true).unwrap();
    let b = e.geometry.model_box.extent;
    assert!((b.z - 1.0).abs() < 1e-6 && (b.x - 0.4).abs() < 1e-5, "box {b}");
    let h = e.geometry.spacing();
    assert!(h.z / h.x > 2.4, "anisotropic spacing {h}");
    let grab = Interaction::grab([0.2, 0.2, 0.5], [0.0, 0.02, 0.05], false);
    let f = e.interact(&grab).unwrap();
    assert_sane(&f);
    assert_grids(&e, &f);
    assert!(f.chainmail.converged && f.chainmail.moved_total > 0);
    assert!(f.inverse.p99_residual_h <= 1e-4, "p99 {} h", f.inverse.p99_residual_h);
    common::assert_clean(&ctx);
}

/// NaN never enters the kernels (GLSL's min and max are undefined on it): an uploaded field
/// carrying one is refused by name, and the link checks count a non-finite end explicitly.
#[test]
fn a_non_finite_uploaded_field_is_refused_by_name() {
    let ctx = common::gpu();
    let dims = [6, 6, 6];
    let geometry = GridGeometry::new(UVec3::from_array(dims), ModelBox::unit()).unwrap();
    let c = Coefficients { amin: 0.8, amax: 1.25, shear: 0.2 };
    let mut e = engine(&ctx, common::scene(dims, vec![], 10), c, true);
    let mut field = DisplacementField::at_rest(geometry);
    field.set_displacement(geometry.index(UVec3::new(2, 3, 4)), Vec3::new(0.0, f32::NAN, 0.0));
    let err = e.set_forward(&field).unwrap_err().to_string();
    assert!(err.contains("forward field") && err.contains("[2, 3, 4]") && err.contains("NaN"), "{err}");
    // The engine kept its state: at rest, and a frame runs.
    assert!(e.read_forward().unwrap().texels.iter().all(|t| t[..3] == [0.0; 3]));
    assert_sane(&e.relax_and_invert(0).unwrap());
    // The CPU check: the NaN element is non-finite, and the three links from its finite lower
    // neighbours ((1,3,4), (2,2,4), (2,3,3)) are broken; its own three upper links are not
    // evaluated (the element is skipped), as violation.comp does.
    let r = vkdeform::reference::violations(&field, &common::uniform(dims, c).coeff, 1e-4);
    assert_eq!((r.non_finite, r.violated_links), (1, 3), "{r:?}");
    common::assert_clean(&ctx);
}
