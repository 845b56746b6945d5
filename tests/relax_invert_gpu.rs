//! Relaxation and inversion on the GPU against their CPU references, with numbers: residuals,
//! rotations, folds, translations, extreme materials.

mod common;

use glam::{Mat3, UVec3, Vec3};
use vkdeform::engine::{max_diff_h, Engine, FrameReport};
use vkdeform::grid::{Coefficients, DisplacementField, GridGeometry, ModelBox};
use vkdeform::reference::invert::{hist_quantile, InverseStats, InvertMethod};
use vkdeform::reference::relax::{RelaxRule, RelaxSchedule};
use vkdeform::scene::Scene;

fn with_relax(mut s: Scene, steps: u32, rule: RelaxRule) -> Scene {
    s.pipeline.relax_steps = steps;
    s.pipeline.relax_rule = rule;
    s
}

/// GPU and CPU agree on a frame: forward after relaxation, inverse, residuals and statistics.
fn assert_agrees(f: &FrameReport) {
    assert_agrees_with(f, true)
}

/// `compare_inverse = false` where the forward map is so ill-conditioned (amin = 0.01) that two
/// solutions within the residual tolerance may lie 1 / amin times as far apart.
fn assert_agrees_with(f: &FrameReport, compare_inverse: bool) {
    let v = f.verification.as_ref().expect("verified");
    assert!(v.forward_max_diff_h < 1e-5, "forward {} h", v.forward_max_diff_h);
    if compare_inverse {
        assert!(v.inverse_max_diff_h < 1e-5, "inverse {} h", v.inverse_max_diff_h);
    }
    assert!(v.residual_max_diff_h < 1e-5, "residual {} h", v.residual_max_diff_h);
    common::assert_passes_close(v.cpu_relax_passes, f.relax.passes, "CPU and GPU relaxation");
    let (g, c) = (&f.inverse, &v.cpu_inverse);
    assert_eq!(g.elements, c.elements);
    // Where an element's iteration diverges its iterates are chaotic; GPU and CPU may disagree
    // on whether a few of those converged (at most 5 %), and nowhere else.
    let chaotic = c.not_converged.max(g.not_converged);
    assert!(
        v.inverse_converged_mismatch <= chaotic / 20 + 2,
        "{} mismatches, {} / {} not converged",
        v.inverse_converged_mismatch,
        g.not_converged,
        c.not_converged
    );
    assert!(g.not_converged.abs_diff(c.not_converged) <= chaotic / 20 + 2);
    if chaotic == 0 {
        assert_eq!(v.inverse_converged_mismatch, 0);
        assert!((g.max_residual_h - c.max_residual_h).abs() <= 1e-6, "{} vs {}", g.max_residual_h, c.max_residual_h);
        assert!((g.mean_residual_h - c.mean_residual_h).abs() <= 1e-6 + 1e-3 * c.mean_residual_h);
        // Newton's 3x3 solve rounds differently in GLSL and glam: allow a step here and there.
        assert!(g.iterations_max.abs_diff(c.iterations_max) <= 1, "{} vs {}", g.iterations_max, c.iterations_max);
        let dt = g.iterations_total.abs_diff(c.iterations_total);
        assert!(dt <= c.iterations_total / 200, "iterations {} vs {}", g.iterations_total, c.iterations_total);
    }
}

/// The GPU's reductions (histogram, max, mean, count) equal the host's over the GPU's own
/// per-element residuals; per-element agreement with the CPU is `assert_agrees`. Exact on any
/// device: max, counts and the histogram's bins (from the float's bits) involve no rounding;
/// the mean is a float sum in another order, so it gets a bound.
fn assert_gpu_reduction(engine: &Engine, f: &FrameReport) {
    let inv = engine.read_inverse().unwrap();
    let residuals: Vec<f32> = inv.texels.iter().map(|t| t[3]).collect();
    let host = InverseStats::from_residuals(&residuals, &vec![0; residuals.len()], engine.scene.pipeline.invert_tol);
    assert_eq!(f.inverse.histogram, host.histogram);
    assert_eq!(f.inverse.max_residual_h, host.max_residual_h);
    assert_eq!(f.inverse.not_converged, host.not_converged);
    assert!((f.inverse.mean_residual_h - host.mean_residual_h).abs() <= 1e-4 * host.mean_residual_h + 1e-12);
    assert_eq!(f.inverse.p99_residual_h, host.p99_residual_h);
}

/// Runs the scene frame by frame, checking each against the CPU and the host's reduction.
fn run_checked(engine: &mut Engine) -> Vec<FrameReport> {
    run_checked_with(engine, true)
}

fn run_checked_with(engine: &mut Engine, compare_inverse: bool) -> Vec<FrameReport> {
    let mut frames = Vec::new();
    for it in engine.scene.interactions.clone() {
        let f = engine.interact(&it).unwrap();
        assert_agrees_with(&f, compare_inverse);
        assert_gpu_reduction(engine, &f);
        frames.push(f);
    }
    if engine.scene.pipeline.relax_idle_max_passes > 0 {
        let f = engine.idle_relaxation().unwrap();
        assert_agrees_with(&f, compare_inverse);
        assert_gpu_reduction(engine, &f);
        frames.push(f);
    }
    frames
}

const CORE_GRABS: [([f32; 3], [f32; 3]); 3] = [
    ([0.5, 0.5, 0.5], [0.15, 0.0, 0.0]),
    ([0.4, 0.55, 0.6], [0.1, -0.075, 0.05]),
    ([0.3, 0.3, 0.7], [0.0, 0.08, 0.08]),
];

#[test]
fn core_grabs_after_relaxation_invert_to_p99_1e_4_h_with_default_iterations() {
    let ctx = common::gpu();
    let dims = [20, 20, 20];
    for method in [InvertMethod::Newton, InvertMethod::FixedPoint] {
        for (rule, coeff) in [
            (RelaxRule::Median, common::uniform(dims, Coefficients { amin: 0.7, amax: 1.4, shear: 0.3 })),
            (RelaxRule::Gibson, common::random_coefficients(dims, 4242)),
        ] {
            let grabs = CORE_GRABS.iter().map(|&(at, mv)| common::grab(at, mv, false)).collect();
            let mut scene = with_relax(common::scene(dims, grabs, 1000), 5, rule);
            scene.pipeline.invert_method = method;
            let mut engine = Engine::with_coefficients(ctx.clone(), scene, ModelBox::unit(), coeff, true).unwrap();
            for f in run_checked(&mut engine) {
                assert_eq!(f.relax.passes, 10, "five red-black relaxation steps (two passes each) per frame");
                assert!(f.relax.moved_total > 0);
                assert!(f.inverse.p99_residual_h <= 1e-4, "{method:?} {rule:?}: p99 {} h", f.inverse.p99_residual_h);
                assert_eq!(f.inverse.non_finite, 0);
                assert_eq!(f.violation.non_finite, 0);
                assert_eq!(f.violation.folded, 0);
            }
        }
    }
    common::assert_clean(&ctx);
}

/// Dense, both ways relax.comp finds the materials: 16 random materials (each element's and its
/// neighbours' packed in one texel, `MaterialNeighbours`; the most that four bits hold) and 64
/// (the index, as bricked grids); the red-black pairs for every rule, and the Jacobi pass (the
/// same kernel without RED_BLACK, which may break links) for the median, unconstrained.
#[test]
fn relaxation_rules_match_the_cpu_with_and_without_constraints() {
    let ctx = common::gpu();
    let dims = [16, 14, 12];
    let red_black = [RelaxRule::Median, RelaxRule::Gibson]
        .into_iter()
        .flat_map(|r| [true, false].map(|c| (r, c)))
        .flat_map(|(r, c)| [16, 64].map(|n| (r, c, n, RelaxSchedule::RedBlack)));
    let jacobi = [16, 64].map(|n| (RelaxRule::Median, false, n, RelaxSchedule::Jacobi));
    for (rule, constrained, count, schedule) in red_black.chain(jacobi) {
        {
            let grabs = vec![common::grab([0.5, 0.5, 0.5], [0.12, 0.05, 0.0], false)];
            let mut scene = with_relax(common::scene(dims, grabs, 1000), 7, rule);
            scene.pipeline.relax_constrained = constrained;
            scene.pipeline.relax_schedule = schedule;
            scene.pipeline.relax_idle_max_passes = 300;
            let coeff = common::random_coefficients_of(dims, 5, count);
            let mut engine = Engine::with_coefficients(ctx.clone(), scene, ModelBox::unit(), coeff, true).unwrap();
            assert_eq!(engine.material_neighbours.as_ref().map(|n| n.packed), Some(count <= 16), "{count} materials");
            let frames = run_checked(&mut engine);
            assert_eq!(frames.len(), 2, "grab + idle relaxation");
            let idle = &frames[1];
            if constrained {
                // Within the ChainMail limits: no link is violated after relaxation.
                assert!(idle.violation.max_violation_h < 1e-4, "{rule:?}: {:?}", idle.violation);
            }
            // Idle relaxation either settled (largest move <= eps) or says it did not.
            assert_eq!(idle.relax.converged, idle.relax.last_moved == 0);
            assert!(idle.relax.passes <= 300);
        }
    }
    common::assert_clean(&ctx);
}

/// The dense red-black pass relaxes each invocation's run of elements along z one after another
/// (`relax.comp`, RUN_Z; `--z-run`): any run length gives the CPU twin's result, the same moves
/// pass for pass and the same elements processed. Runs of 1, 3 (which does not divide the
/// region's 13 layers, so the last run is short), 16 (longer than the region) and 64 (the
/// most), with the median rule, whose adds and halvings round alike on any device, and
/// Gibson's (its divisions may round a move at the epsilon edge differently: counts within a
/// bound).
#[test]
fn red_black_relaxation_in_runs_along_z_matches_the_cpu_for_any_run() {
    let dims = [16, 14, 13];
    for rule in [RelaxRule::Median, RelaxRule::Gibson] {
        let mut first: Option<(Vec<u32>, u64, u64)> = None;
        for n in [1, 3, 16, 64] {
            let ctx = common::gpu_with(|o| o.z_run = Some(n));
            assert_eq!(ctx.z_run(), n);
            let grabs = vec![
                common::grab([0.5, 0.5, 0.5], [0.12, 0.05, 0.0], false),
                common::grab([0.4, 0.6, 0.35], [-0.04, 0.0, 0.09], false),
            ];
            let mut scene = with_relax(common::scene(dims, grabs, 1000), 6, rule);
            scene.pipeline.relax_schedule = RelaxSchedule::RedBlack;
            scene.pipeline.relax_idle_max_passes = 100;
            let coeff = common::random_coefficients_of(dims, 11, 16);
            let mut engine = Engine::with_coefficients(ctx.clone(), scene, ModelBox::unit(), coeff, true).unwrap();
            let frames = run_checked(&mut engine);
            assert_eq!(frames.len(), 3, "two grabs + idle relaxation");
            let moved: Vec<u32> = frames.iter().flat_map(|f| f.relax.moved_per_pass.clone()).collect();
            let processed: u64 = frames.iter().map(|f| f.relax_processed).sum();
            let total: u64 = frames.iter().map(|f| f.relax.moved_total).sum();
            assert!(total > 0 && processed > 0, "z-run {n}: relaxation did something");
            for f in &frames {
                assert!(f.violation.max_violation_h < 1e-4, "z-run {n}: {:?}", f.violation);
            }
            match &first {
                None => first = Some((moved, processed, total)),
                Some((m1, p1, t1)) => {
                    if rule == RelaxRule::Median {
                        assert_eq!(&moved, m1, "z-run {n}: moves per pass against runs of 1");
                        assert_eq!(processed, *p1, "z-run {n}: elements processed against runs of 1");
                    } else {
                        let (g, c) = (total as f64, *t1 as f64);
                        assert!((g - c).abs() <= 0.01 * c + 2.0, "z-run {n}: moves {g} against {c}");
                    }
                }
            }
            common::assert_clean(&ctx);
        }
    }
}

/// Relaxation in blocks (`relax_block.comp`) against its twin (`reference::relax_block`)
/// frame by frame, on a grid of 3 x 3 x 3 blocks with random materials, every rule with and
/// without constraints, then idle relaxation; constrained, no link is violated after it.
#[test]
fn block_relaxation_matches_its_twin_and_keeps_the_links() {
    let ctx = common::gpu();
    let dims = [20, 18, 17];
    for rule in [RelaxRule::Median, RelaxRule::Gibson] {
        for constrained in [true, false] {
            let grabs = vec![
                common::grab([0.5, 0.5, 0.5], [0.12, 0.05, 0.0], false),
                common::grab([0.35, 0.6, 0.45], [-0.05, 0.0, 0.08], false),
            ];
            let mut scene = with_relax(common::scene(dims, grabs, 1000), 5, rule);
            scene.pipeline.relax_schedule = RelaxSchedule::Block;
            scene.pipeline.relax_constrained = constrained;
            scene.pipeline.relax_idle_max_passes = 60;
            let coeff = common::random_coefficients(dims, 7);
            let mut engine = Engine::with_coefficients(ctx.clone(), scene, ModelBox::unit(), coeff, true).unwrap();
            let frames = run_checked(&mut engine);
            assert_eq!(frames.len(), 3, "two grabs + idle relaxation");
            for f in &frames[..2] {
                assert_eq!(f.relax.passes, 2, "{rule:?}: one pass per block colour");
                assert!(f.relax.moved_total > 0);
                assert_eq!(f.relax.local_iterations_per_pass.len(), 2);
                assert!(f.relax.local_iterations_per_pass.iter().all(|&n| n >= 2), "{:?}", f.relax);
            }
            if constrained {
                for f in &frames {
                    assert!(f.violation.max_violation_h < 1e-4, "{rule:?}: {:?}", f.violation);
                }
            }
            // The counters against the twin's, pass for pass. The median rule only adds and
            // halves, so a move at the epsilon edge rounds alike on any device; Gibson's divides
            // (2.5 ulp in Vulkan), where a block could stop a sweep earlier or later.
            for f in &frames {
                let cpu = &f.verification.as_ref().unwrap().cpu_relax;
                if rule == RelaxRule::Median {
                    assert_eq!(f.relax.moved_per_pass, cpu.moved_per_pass, "{rule:?} {constrained}");
                    assert_eq!(f.relax.local_iterations_per_pass, cpu.local_iterations_per_pass);
                    assert_eq!(f.relax.evaluated_total, cpu.evaluated_total);
                    assert_eq!(f.relax.region, cpu.region);
                } else {
                    let (g, c) = (f.relax.moved_total as f64, cpu.moved_total as f64);
                    assert!((g - c).abs() <= 0.01 * c + 2.0, "{rule:?}: moves {g} against {c}");
                }
            }
            let idle = &frames[2];
            // Idle relaxation sweeps each block twice a pass (`PipelineSpec::relax_idle`): two
            // local iterations per block that relaxed an element, so at most 2 x 14 a pass over
            // the 14 blocks of a colour; a frame's passes sweep up to 10 times.
            assert!(idle.relax.local_iterations_per_pass.iter().all(|&n| n <= 28), "{:?}", idle.relax);
            assert!(frames[0].relax.local_iterations_per_pass.iter().any(|&n| n > 28), "{:?}", frames[0].relax);
            if idle.relax.converged {
                assert_eq!(idle.relax.last_moved, 0, "{:?}", idle.relax);
            } else {
                assert_eq!(idle.relax.passes, 60, "{:?}", idle.relax);
            }
        }
    }
    common::assert_clean(&ctx);
}

/// The chain worked by hand in tests/relax_block_cpu.rs, on the GPU: element 8 of 16 bumped by
/// h, unconstrained median, four sweeps per pass, two passes. Every value is a short binary
/// fraction and the rule adds and halves, which Vulkan rounds exactly: equal on any device.
#[test]
fn the_hand_worked_chain_relaxes_in_blocks_on_the_gpu() {
    let ctx = common::gpu();
    let dims = [16, 1, 1];
    let model = ModelBox { extent: Vec3::new(1.0, 0.0625, 0.0625) };
    let geometry = GridGeometry::new(UVec3::from_array(dims), model).unwrap();
    let h = geometry.spacing().x;
    let mut scene = with_relax(common::scene(dims, vec![], 100), 2, RelaxRule::Median);
    scene.pipeline.relax_schedule = RelaxSchedule::Block;
    scene.pipeline.relax_constrained = false;
    scene.pipeline.relax_epsilon = 1e-6;
    let coeff = common::uniform(dims, Coefficients { amin: 0.5, amax: 1.5, shear: 0.3 });
    let mut engine = Engine::with_coefficients(ctx.clone(), scene, model, coeff, true).unwrap();
    let mut field = DisplacementField::at_rest(geometry);
    field.texels[8][0] = h;
    engine.set_forward(&field).unwrap();
    let f = engine.relax_and_invert(2).unwrap();
    let got = engine.read_forward().unwrap();
    let u: Vec<f32> = (0..16).map(|i| got.displacement(i).x / h).collect();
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
    assert_eq!(f.relax.moved_per_pass, [4, 6]);
    assert_eq!(f.relax.local_iterations_per_pass, [4, 4]);
    assert_eq!(f.relax.evaluated_total, 32);
    // The largest moves are quotients (delta / h): bounds, not equality.
    let m = &f.relax.max_move_per_pass_h;
    assert!((m[0] - 0.5).abs() < 1e-6 && (m[1] - 11.0 / 16.0).abs() < 1e-6, "{m:?}");
    common::assert_clean(&ctx);
}

#[test]
fn relaxation_of_a_uniform_translation_moves_nothing() {
    let ctx = common::gpu();
    let dims = [12, 10, 8];
    let geometry = GridGeometry::new(UVec3::from_array(dims), ModelBox::unit()).unwrap();
    for rule in [RelaxRule::Median, RelaxRule::Gibson] {
        let scene = with_relax(common::scene(dims, vec![], 100), 5, rule);
        let coeff = common::uniform(dims, Coefficients { amin: 0.8, amax: 1.2, shear: 0.2 });
        let mut engine = Engine::with_coefficients(ctx.clone(), scene, ModelBox::unit(), coeff, true).unwrap();
        let mut field = DisplacementField::at_rest(geometry);
        for i in 0..field.texels.len() {
            field.set_displacement(i, Vec3::new(0.031, -0.017, 0.0123));
        }
        engine.set_forward(&field).unwrap();
        let f = engine.relax_and_invert(50).unwrap();
        assert_eq!(f.relax.moved_total, 0, "{rule:?}");
        assert!(f.relax.converged);
        // Kept bit for bit on any device: a correction of rounding size is below eps * h and
        // dropped, so the texel is not rewritten.
        assert_eq!(engine.read_forward().unwrap(), field, "bit for bit");
        // The inverse of a translation by t is -t everywhere, all three components (mutation
        // seen to fail: `bash scripts/mutants.sh inverse-z-negated`, which the x and y checks
        // and the CPU twin pass).
        let inv = engine.read_inverse().unwrap();
        assert_eq!(f.inverse.not_converged, 0);
        let t = Vec3::new(0.031, -0.017, 0.0123);
        let worst = (0..inv.texels.len()).map(|i| (inv.displacement(i) + t).abs().max_element()).fold(0.0f32, f32::max);
        assert!(worst < 1e-6, "{rule:?}: inverse of the translation off by {worst}");
    }
    common::assert_clean(&ctx);
}

#[test]
fn relaxation_stays_finite_with_extreme_materials_and_keeps_pins_and_fixed_tissue() {
    let ctx = common::gpu();
    let dims = [16, 16, 16];
    let n = 16 * 16 * 16;
    let mut coeff = common::uniform(dims, Coefficients { amin: 0.01, amax: 20.0, shear: 10.0 });
    // A fixed slab (z < 3): anchored tissue that never moves.
    for i in 0..n {
        if i / 256 < 3 {
            coeff.fixed[i] = true;
        }
    }
    for rule in [RelaxRule::Median, RelaxRule::Gibson] {
        for constrained in [true, false] {
            let grabs = vec![
                common::grab([0.5, 0.5, 0.6], [0.6, -0.4, 0.5], true),
                common::grab([0.2, 0.8, 0.9], [-0.5, 0.3, -0.7], false),
            ];
            let mut scene = with_relax(common::scene(dims, grabs, 2000), 5, rule);
            scene.pipeline.relax_constrained = constrained;
            scene.pipeline.relax_idle_max_passes = 200;
            let mut engine =
                Engine::with_coefficients(ctx.clone(), scene, ModelBox::unit(), coeff.clone(), true).unwrap();
            let frames = run_checked_with(&mut engine, false);
            let field = engine.read_forward().unwrap();
            assert!(!field.has_non_finite(), "{rule:?} constrained={constrained}");
            for f in &frames {
                assert_eq!(f.violation.non_finite, 0);
                assert_eq!(f.inverse.non_finite, 0);
                assert!(f.relax.peak_max_move_h.is_finite());
            }
            // Fixed tissue never moved; the held grab's pins kept their displacement.
            for i in 0..n {
                if coeff.fixed[i] {
                    assert_eq!(field.displacement(i), Vec3::ZERO);
                }
            }
            let held = engine.pinned();
            assert!(!held.is_empty());
            for e in held {
                let d = field.displacement(field.geometry.index(e));
                assert!(d.length() > 0.3, "pinned element {e} lost its grab: {d}");
            }
        }
    }
    common::assert_clean(&ctx);
}

/// A forward field rotating the grid by `deg` degrees about its centre (z axis).
fn rotation(geometry: GridGeometry, deg: f32) -> (DisplacementField, Mat3, Vec3) {
    let r = Mat3::from_rotation_z(deg.to_radians());
    let c = geometry.model_box.extent * 0.5;
    let mut f = DisplacementField::at_rest(geometry);
    for i in 0..geometry.len() {
        let x = geometry.rest_position(geometry.coord(i));
        f.set_displacement(i, r * (x - c) + c - x);
    }
    (f, r, c)
}

/// Largest error against the exact inverse over elements whose preimage lies inside the
/// texel-centre hull (where trilinear interpolation reproduces the rotation exactly), in h, the
/// number of such elements, and how many of them did not converge.
fn rotation_error(engine: &Engine, r: Mat3, c: Vec3) -> (f64, usize, usize) {
    let inv = engine.read_inverse().unwrap();
    let g = inv.geometry;
    let h = engine.geometry.spacing();
    let (lo, hi) = (h * 0.5, g.model_box.extent - h * 0.5);
    let mut worst = 0.0f64;
    let mut n = 0;
    let mut not_converged = 0;
    let tol = engine.scene.pipeline.invert_tol;
    for i in 0..g.len() {
        let y = g.rest_position(g.coord(i));
        let x = r.transpose() * (y - c) + c;
        if x.cmplt(lo).any() || x.cmpgt(hi).any() {
            continue;
        }
        n += 1;
        not_converged += usize::from(!(inv.texels[i][3] <= tol));
        let u = inv.displacement(i);
        worst = worst.max(((y + u) - x).length() as f64 / h.min_element() as f64);
    }
    (worst, n, not_converged)
}

#[test]
fn a_50_degree_rotation_inverts_to_1e_3_h_and_70_degrees_is_reported_not_converged() {
    let ctx = common::gpu();
    let dims = [24, 24, 6];
    let geometry = GridGeometry::new(UVec3::from_array(dims), ModelBox::unit()).unwrap();
    let run = |deg: f32, method: InvertMethod, iterations: u32| {
        let mut scene = common::scene(dims, vec![], 10);
        scene.pipeline.invert_method = method;
        scene.pipeline.invert_iterations = iterations;
        let coeff = common::uniform(dims, Coefficients { amin: 0.5, amax: 2.0, shear: 1.0 });
        let mut engine = Engine::with_coefficients(ctx.clone(), scene, ModelBox::unit(), coeff, true).unwrap();
        let (field, r, c) = rotation(geometry, deg);
        engine.set_forward(&field).unwrap();
        let f = engine.relax_and_invert(0).unwrap();
        assert_agrees(&f);
        assert_gpu_reduction(&engine, &f);
        let (err, n, nc) = rotation_error(&engine, r, c);
        assert!(n > 150, "interior elements: {n}");
        (f, err, nc, n)
    };
    // The paper's fixed point contracts by 2 sin(25 deg) = 0.85 per step at 50 degrees.
    let (f, err, _, _) = run(50.0, InvertMethod::FixedPoint, 200);
    assert!(err <= 1e-3, "fixed point, 50 degrees: {err} h");
    assert!(f.inverse.iterations_max > 40, "{}", f.inverse.iterations_max);
    let (f, err, _, _) = run(50.0, InvertMethod::Newton, 64);
    assert!(err <= 1e-3, "Newton, 50 degrees: {err} h");
    assert!(f.inverse.iterations_max <= 12, "Newton took {}", f.inverse.iterations_max);
    // Beyond 60 degrees the fixed point diverges (2 sin 35 deg = 1.15): it must say so.
    let (f, err, nc, n) = run(70.0, InvertMethod::FixedPoint, 64);
    // Every element whose preimage lies inside the grid, but the few next to the centre, fails.
    assert!(nc as f64 >= 0.95 * n as f64, "{nc} of {n} interior elements not converged");
    assert!(f.inverse.not_converged as usize >= nc);
    assert!(f.inverse.max_residual_h > 1e-2);
    assert!(err > 1e-2, "a wrong answer must not look right: {err}");
    // Newton converges there.
    let (f, err, _, _) = run(70.0, InvertMethod::Newton, 64);
    assert!(err <= 1e-3, "Newton, 70 degrees: {err} h");
    assert!(f.inverse.p99_residual_h <= 1e-4, "{:?}", f.inverse);
    common::assert_clean(&ctx);
}

#[test]
fn a_hand_made_fold_raises_the_fold_count() {
    let ctx = common::gpu();
    let dims = [16, 16, 16];
    let geometry = GridGeometry::new(UVec3::from_array(dims), ModelBox::unit()).unwrap();
    let coeff = common::uniform(dims, Coefficients { amin: 0.5, amax: 2.0, shear: 1.0 });
    let mut engine =
        Engine::with_coefficients(ctx.clone(), common::scene(dims, vec![], 10), ModelBox::unit(), coeff, true).unwrap();
    // A smooth field first: no folds.
    let (smooth, _, _) = rotation(geometry, 20.0);
    engine.set_forward(&smooth).unwrap();
    assert_eq!(engine.relax_and_invert(0).unwrap().violation.folded, 0);
    // Then mirror x inside the block 5..11: d_x = -2 (x - c), so d(x + d)/dx = -1 there.
    let mut folded = DisplacementField::at_rest(geometry);
    let c = 0.5;
    let mut expected = 0;
    for i in 0..geometry.len() {
        let e = geometry.coord(i);
        if (5..11).contains(&e.x) && (5..11).contains(&e.y) && (5..11).contains(&e.z) {
            let x = geometry.rest_position(e).x;
            folded.set_displacement(i, Vec3::new(-2.0 * (x - c), 0.0, 0.0));
        }
    }
    for i in 0..geometry.len() {
        if vkdeform::reference::constraints::jacobian_det(&folded, geometry.coord(i)) <= 0.0 {
            expected += 1;
        }
    }
    engine.set_forward(&folded).unwrap();
    let f = engine.relax_and_invert(0).unwrap();
    assert!(expected >= 6 * 6 * 4, "the CPU sees the fold: {expected}");
    assert_eq!(f.violation.folded, expected);
    common::assert_clean(&ctx);
}

#[test]
fn warm_start_and_a_different_inverse_resolution() {
    let ctx = common::gpu();
    let dims = [16, 16, 16];
    let mut scene = with_relax(
        common::scene(
            dims,
            vec![
                common::grab([0.5, 0.5, 0.5], [0.1, 0.0, 0.0], false),
                common::grab([0.52, 0.5, 0.5], [0.01, 0.0, 0.0], false),
            ],
            1000,
        ),
        5,
        RelaxRule::Median,
    );
    scene.grid.inverse_dims = Some([24, 20, 12]);
    scene.pipeline.invert_method = InvertMethod::FixedPoint;
    let coeff = common::uniform(dims, Coefficients { amin: 0.7, amax: 1.4, shear: 0.3 });
    let mut cold_scene = scene.clone();
    cold_scene.pipeline.invert_warm_start = false;
    scene.pipeline.invert_warm_start = true;
    let mut warm = Engine::with_coefficients(ctx.clone(), scene, ModelBox::unit(), coeff.clone(), true).unwrap();
    let mut cold = Engine::with_coefficients(ctx.clone(), cold_scene, ModelBox::unit(), coeff, true).unwrap();
    let (fw, fc) = (run_checked(&mut warm), run_checked(&mut cold));
    for f in fw.iter().chain(&fc) {
        assert_eq!(f.inverse.elements, 24 * 20 * 12);
    }
    // The second frame starts from the first frame's inverse: fewer iterations, same answer.
    assert!(
        fw[1].inverse.iterations_total < fc[1].inverse.iterations_total,
        "{} vs {}",
        fw[1].inverse.iterations_total,
        fc[1].inverse.iterations_total
    );
    let (iw, ic) = (warm.read_inverse().unwrap(), cold.read_inverse().unwrap());
    assert!(max_diff_h(&iw, &ic) < 1e-4 * 24.0 / 16.0);
    assert!(hist_quantile(&fw[1].inverse.histogram, 0.99) <= 1e-4);
    common::assert_clean(&ctx);
}
