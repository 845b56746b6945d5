//! GPU ChainMail against the CPU references, with numbers: closed form, largest-displacement-
//! first, the parallel rule pass for pass, rigid translation, opposing pins and the pass cap.

mod common;

use glam::{UVec3, Vec3};
use vkdeform::engine::{max_diff_h, Engine, FrameStatus};
use vkdeform::grid::{Coefficients, DisplacementField, GridGeometry, ModelBox, Region};
use vkdeform::reference::{self, closed_form, ldf, ChainMailSchedule};

fn pinned_region(geometry: &GridGeometry, at: [f32; 3]) -> Region {
    let mut r = Region::EMPTY;
    for e in geometry.nearest_eight(Vec3::from_array(at)) {
        r.include(e);
    }
    r
}

/// Largest difference between a field and expected displacements, in units of the smallest h.
fn diff_to(field: &DisplacementField, expected: &[Vec3]) -> f64 {
    let h = field.geometry.spacing().min_element() as f64;
    (0..expected.len()).map(|i| (field.displacement(i) - expected[i]).abs().max_element() as f64).fold(0.0, f64::max)
        / h
}

fn homogeneous_case(dims: [u32; 3], at: [f32; 3], mv_h: [f32; 3]) {
    let ctx = common::gpu();
    let c = Coefficients { amin: 0.7, amax: 1.4, shear: 0.3 };
    let geometry = GridGeometry::new(UVec3::from_array(dims), ModelBox::unit()).unwrap();
    let mv = Vec3::from_array(mv_h) * geometry.spacing();
    let scene = common::scene(dims, vec![common::grab(at, mv.to_array(), false)], 1000);
    let mut engine =
        Engine::with_coefficients(ctx.clone(), scene, ModelBox::unit(), common::uniform(dims, c), true).unwrap();
    let frames = engine.run_scene().unwrap();
    let f = &frames[0];
    assert_eq!(f.status, FrameStatus::Equilibrium);
    let gpu = engine.read_forward().unwrap();
    let expected = closed_form::homogeneous_grab(&geometry, &c, &pinned_region(&geometry, at), mv);
    let d = diff_to(&gpu, &expected);
    assert!(d < 1e-3, "GPU vs closed form: {d} h");
    // The same parallel rule on the CPU agrees to 1e-5 h and takes the same passes.
    let v = f.verification.as_ref().unwrap();
    assert!(v.forward_max_diff_h < 1e-5, "GPU vs CPU parallel rule: {} h", v.forward_max_diff_h);
    common::assert_passes_close(v.cpu_chainmail_passes, f.chainmail.passes, "CPU and GPU ChainMail");
    // Every link satisfies its box at equilibrium, on the GPU check and on the CPU check.
    assert!(f.violation.max_violation_h < 1e-4, "{:?}", f.violation);
    let cpu_check = reference::violations(&gpu, &common::uniform(dims, c).coeff, 1e-4);
    assert_eq!(cpu_check.violated_links, 0);
    assert!((cpu_check.max_violation_h - f.violation.max_violation_h).abs() < 1e-6);
    // The deformation reached somewhere but not everywhere: the test is not trivially satisfied.
    let moved = (0..gpu.texels.len()).filter(|&i| gpu.displacement(i).abs().max_element() > 0.0).count();
    assert!(moved > 8 && moved < gpu.texels.len(), "moved {moved}");
    common::assert_clean(&ctx);
}

#[test]
fn homogeneous_axial_grab_matches_the_closed_form() {
    homogeneous_case([20, 20, 20], [0.5, 0.5, 0.5], [3.0, 0.0, 0.0]);
}

#[test]
fn homogeneous_diagonal_grab_matches_the_closed_form() {
    homogeneous_case([18, 16, 20], [0.4, 0.55, 0.6], [2.0, -1.5, 1.0]);
}

/// A grab into random per-element coefficients (nearly every link joins two materials) against
/// the largest-displacement-first reference, with both schedules (the block kernel and the
/// paper's global pass, `chainmail.comp`) on dense and bricked grids, of 64 random materials
/// and of 16 (the dense global pass then reads them packed, `MaterialNeighbours`). Mutants
/// `block-own-material-shifted` and `global-mixed-links-own-coefficients` fail it.
#[test]
fn random_inhomogeneous_material_matches_largest_displacement_first() {
    for count in [64, 16] {
        inhomogeneous_case(count);
    }
}

fn inhomogeneous_case(count: usize) {
    use vkdeform::scene::Storage;
    let ctx = common::gpu();
    let dims = [16, 14, 12];
    let model_box = ModelBox { extent: Vec3::new(1.0, 0.8, 0.6) };
    let coeff = common::random_coefficients_of(dims, 0x5eed_1234, count);
    let geometry = GridGeometry::new(UVec3::from_array(dims), model_box).unwrap();
    let h = geometry.spacing();
    let at = [0.45, 0.4, 0.3];
    let mv = (Vec3::new(3.0, 2.0, -2.5) * h).to_array();
    let mut start = DisplacementField::at_rest(geometry);
    start.grab(&geometry.nearest_eight(Vec3::from_array(at)), Vec3::ZERO, false);
    let mut ldf_field = start.clone();
    ldf_field.grab(&geometry.nearest_eight(Vec3::from_array(at)), Vec3::from_array(mv), true);
    ldf::ldf_chainmail(&mut ldf_field, &coeff.coeff, &start, 1e-6);
    for schedule in [ChainMailSchedule::Block, ChainMailSchedule::Global] {
        for storage in [Storage::Dense, Storage::Bricked] {
            let label = format!("{schedule:?} {storage:?}, {count} materials");
            let mut scene = common::scene(dims, vec![common::grab(at, mv, false)], 1000);
            scene.pipeline.chainmail_schedule = schedule;
            scene.grid.storage = storage;
            scene.grid.brick = Some(8);
            let mut engine = Engine::with_coefficients(ctx.clone(), scene, model_box, coeff.clone(), true).unwrap();
            let packed = engine.material_neighbours.as_ref().map(|n| n.packed);
            assert_eq!(packed, (storage == Storage::Dense).then_some(count <= 16), "{label}");
            let f = engine.run_scene().unwrap().remove(0);
            assert_eq!(f.status, FrameStatus::Equilibrium, "{label}");
            let gpu = engine.read_forward().unwrap();
            let d = max_diff_h(&gpu, &ldf_field);
            assert!(d < 1e-5, "{label}: GPU vs largest-displacement-first: {d} h");
            assert!(f.verification.unwrap().forward_max_diff_h < 1e-5, "{label}");
            assert!(f.violation.max_violation_h < 1e-4, "{label}: {:?}", f.violation);
            common::assert_clean(&ctx);
        }
    }
}

/// The dense global pass (`chainmail.comp`) with each invocation taking a run of elements
/// along z (`--z-run`): runs of 1, 5 (which does not divide the grid's 12 layers) and 64 (the
/// most, longer than the grid) reach the largest-displacement-first reference's equilibrium,
/// with as many passes and moves as runs of 1 (within rounding at the epsilon edge).
#[test]
fn the_global_pass_in_runs_along_z_matches_largest_displacement_first() {
    use vkdeform::scene::Storage;
    let dims = [16, 14, 12];
    let model_box = ModelBox { extent: Vec3::new(1.0, 0.8, 0.6) };
    let coeff = common::random_coefficients_of(dims, 0x2_5eed, 16);
    let geometry = GridGeometry::new(UVec3::from_array(dims), model_box).unwrap();
    let h = geometry.spacing();
    let at = [0.55, 0.45, 0.5];
    let mv = (Vec3::new(-2.5, 2.0, 3.0) * h).to_array();
    let mut start = DisplacementField::at_rest(geometry);
    start.grab(&geometry.nearest_eight(Vec3::from_array(at)), Vec3::ZERO, false);
    let mut ldf_field = start.clone();
    ldf_field.grab(&geometry.nearest_eight(Vec3::from_array(at)), Vec3::from_array(mv), true);
    ldf::ldf_chainmail(&mut ldf_field, &coeff.coeff, &start, 1e-6);
    let mut first: Option<(u32, u64)> = None;
    for n in [1, 5, 64] {
        let ctx = common::gpu_with(|o| o.z_run = Some(n));
        let mut scene = common::scene(dims, vec![common::grab(at, mv, false)], 1000);
        scene.pipeline.chainmail_schedule = ChainMailSchedule::Global;
        scene.grid.storage = Storage::Dense;
        let mut engine = Engine::with_coefficients(ctx.clone(), scene, model_box, coeff.clone(), true).unwrap();
        let f = engine.run_scene().unwrap().remove(0);
        assert_eq!(f.status, FrameStatus::Equilibrium, "z-run {n}");
        let d = max_diff_h(&engine.read_forward().unwrap(), &ldf_field);
        assert!(d < 1e-5, "z-run {n}: GPU vs largest-displacement-first: {d} h");
        assert!(f.verification.unwrap().forward_max_diff_h < 1e-5, "z-run {n}");
        assert!(f.chainmail.moved_total > 0);
        match first {
            None => first = Some((f.chainmail.passes, f.chainmail.moved_total)),
            Some((passes, moved)) => {
                common::assert_passes_close(f.chainmail.passes, passes, &format!("z-run {n} against 1"));
                common::assert_moves_close(f.chainmail.moved_total, moved, &format!("z-run {n} against 1"));
            }
        }
        common::assert_clean(&ctx);
    }
}

#[test]
fn rigid_material_translates_the_whole_grid() {
    let ctx = common::gpu();
    let dims = [12, 10, 8];
    let geometry = GridGeometry::new(UVec3::from_array(dims), ModelBox::unit()).unwrap();
    let mv = [0.1, 0.05, -0.03];
    let scene = common::scene(dims, vec![common::grab([0.02, 0.02, 0.02], mv, false)], 1000);
    let mut engine = Engine::with_coefficients(
        ctx.clone(),
        scene,
        ModelBox::unit(),
        common::uniform(dims, Coefficients::RIGID),
        false,
    )
    .unwrap();
    let f = engine.run_scene().unwrap().remove(0);
    assert_eq!(f.status, FrameStatus::Equilibrium);
    assert!(f.chainmail.passes <= dims.iter().sum::<u32>(), "{} passes", f.chainmail.passes);
    let gpu = engine.read_forward().unwrap();
    let expected = vec![Vec3::from_array(mv); geometry.len()];
    let d = diff_to(&gpu, &expected);
    assert!(d < 1e-5, "rigid translation off by {d} h");
    common::assert_clean(&ctx);
}

#[test]
fn opposing_pins_report_their_residual_violation() {
    let ctx = common::gpu();
    let dims = [20, 8, 8];
    let c = Coefficients { amin: 0.8, amax: 1.2, shear: 0.2 };
    let interactions = vec![
        common::grab([0.2, 0.5, 0.5], [-0.15, 0.0, 0.0], true),
        common::grab([0.8, 0.5, 0.5], [0.15, 0.0, 0.0], false),
    ];
    let scene = common::scene(dims, interactions, 400);
    let mut engine =
        Engine::with_coefficients(ctx.clone(), scene, ModelBox::unit(), common::uniform(dims, c), true).unwrap();
    let frames = engine.run_scene().unwrap();
    assert_eq!(frames[0].status, FrameStatus::Equilibrium);
    let f = &frames[1];
    assert_eq!(f.pinned.len(), 16, "both pinned sets are active");
    assert_ne!(f.status, FrameStatus::Equilibrium, "pulling 0.3 apart over 11 links of 1.2 cannot hold");
    assert!(f.violation.violated_links > 0);
    // The stretch that cannot be taken up: 0.3 demanded, 11 links * 0.2 h = 2.2 h offered.
    assert!(f.violation.max_violation_h > 0.1, "{:?}", f.violation);
    let gpu = engine.read_forward().unwrap();
    let cpu_check = reference::violations(&gpu, &common::uniform(dims, c).coeff, 1e-4);
    assert_eq!(cpu_check.violated_links, f.violation.violated_links);
    assert!((cpu_check.max_violation_h - f.violation.max_violation_h).abs() < 1e-5);
    assert!(f.verification.as_ref().unwrap().forward_max_diff_h < 1e-5);
    common::assert_clean(&ctx);
}

#[test]
fn the_pass_cap_is_reported_with_the_remaining_count() {
    let ctx = common::gpu();
    let dims = [24, 24, 24];
    let c = Coefficients { amin: 0.9, amax: 1.1, shear: 0.05 };
    // The global schedule capped at 5 passes; the block schedule with one red and one black
    // local iteration per pass capped at 5 passes, and with four capped at 2 passes.
    for (schedule, local_cap, cap) in
        [(ChainMailSchedule::Global, 2, 5), (ChainMailSchedule::Block, 2, 5), (ChainMailSchedule::Block, 4, 2)]
    {
        let mut scene = common::scene(
            dims,
            vec![
                common::grab([0.5, 0.5, 0.5], [0.2, 0.0, 0.0], false),
                common::grab([0.3, 0.3, 0.3], [0.0, 0.02, 0.0], false),
            ],
            cap,
        );
        scene.pipeline.chainmail_schedule = schedule;
        scene.pipeline.chainmail_local_cap = local_cap;
        let mut engine =
            Engine::with_coefficients(ctx.clone(), scene, ModelBox::unit(), common::uniform(dims, c), true).unwrap();
        let frames = engine.run_scene().unwrap();
        for f in &frames {
            let label = format!("{schedule:?} local cap {local_cap}, frame {}", f.index);
            assert_eq!(f.status, FrameStatus::PassCap, "{label}");
            assert!(!f.chainmail.converged);
            assert_eq!(f.chainmail.passes, cap);
            assert!(f.chainmail.last_moved > 0);
            assert_eq!(f.chainmail.last_moved, *f.chainmail.moved_per_pass.last().unwrap());
            // The CPU reference with the same cap stops at the same place, also in the next
            // frame, which only holds if the ping-pong images were made to agree after the cap.
            assert!(f.verification.as_ref().unwrap().forward_max_diff_h < 1e-5, "{label}: {:?}", f.verification);
        }
    }
    common::assert_clean(&ctx);
}

#[test]
fn consecutive_grabs_continue_from_the_previous_state_and_read_back_once_per_batch() {
    let ctx = common::gpu();
    let dims = [16, 16, 16];
    let coeff = common::random_coefficients(dims, 77);
    let interactions = vec![
        common::grab([0.3, 0.5, 0.5], [0.1, 0.0, 0.0], false),
        common::grab([0.7, 0.4, 0.6], [0.0, -0.08, 0.05], false),
        common::grab([0.5, 0.5, 0.2], [0.0, 0.0, 0.1], true),
    ];
    let mut scene = common::scene(dims, interactions, 1000);
    scene.pipeline.batch = 4;
    let mut engine = Engine::with_coefficients(ctx.clone(), scene, ModelBox::unit(), coeff.clone(), true).unwrap();
    let frames = engine.run_scene().unwrap();
    for f in &frames {
        assert_eq!(f.status, FrameStatus::Equilibrium);
        assert_eq!(f.batches, f.chainmail.passes.div_ceil(4), "one readback per batch of 4 passes");
        assert_eq!(f.chainmail.moved_per_pass.len() as u32, f.chainmail.passes);
        assert_eq!(*f.chainmail.moved_per_pass.last().unwrap(), 0, "the last pass moved nothing");
        assert_eq!(f.chainmail.moved_total, f.chainmail.moved_per_pass.iter().map(|&m| m as u64).sum::<u64>());
        assert!(f.verification.as_ref().unwrap().forward_max_diff_h < 1e-5);
    }
    let gpu = engine.read_forward().unwrap();
    let cpu = engine.cpu_field().unwrap();
    // 0 h on lavapipe (bit-identical); the portable bound is the twins' (tests/common).
    let d = max_diff_h(&gpu, cpu);
    assert!(d <= common::TWIN_TOL_H, "GPU vs the CPU parallel rule: {d} h");
    assert_eq!(gpu.pinned().len(), 8);
    common::assert_clean(&ctx);
}

#[test]
fn a_grab_into_tissue_displaced_by_an_earlier_grab_still_reaches_equilibrium() {
    // The conflict rule must measure "the larger displacement" from where each element was when
    // this deformation began, not from rest: otherwise the second grab, pushing up into tissue
    // the first one pulled down, loses against the earlier displacement and stalls.
    let ctx = common::gpu();
    let dims = [24, 24, 24];
    let c = Coefficients { amin: 0.7, amax: 1.4, shear: 0.3 };
    let interactions = vec![
        common::grab([0.5, 0.5, 0.55], [0.0, 0.0, -0.15], false),
        common::grab([0.5, 0.5, 0.3], [0.0, 0.02, 0.1], false),
        common::grab([0.55, 0.45, 0.45], [-0.08, 0.05, -0.05], false),
    ];
    let scene = common::scene(dims, interactions, 2000);
    let mut engine =
        Engine::with_coefficients(ctx.clone(), scene, ModelBox::unit(), common::uniform(dims, c), true).unwrap();
    for f in engine.run_scene().unwrap() {
        assert_eq!(f.status, FrameStatus::Equilibrium, "frame {}: {:?}", f.index, f.chainmail_violation);
        assert_eq!(f.chainmail_violation.violated_links, 0);
        assert!(f.verification.as_ref().unwrap().forward_max_diff_h < 1e-5);
    }
    common::assert_clean(&ctx);
}

#[test]
fn the_block_schedule_matches_its_twin_and_the_closed_form_dense_and_bricked() {
    use vkdeform::scene::Storage;
    let ctx = common::gpu();
    let dims = [40, 36, 34];
    let c = Coefficients { amin: 0.7, amax: 1.4, shear: 0.3 };
    let geometry = GridGeometry::new(UVec3::from_array(dims), ModelBox::unit()).unwrap();
    let at = [0.45, 0.5, 0.55];
    let mv = Vec3::new(7.0, -4.0, 3.0) * geometry.spacing();
    let coeff = common::uniform(dims, c);
    // The CPU twin of the block schedule, and the global rule, from the same grabbed field.
    let mut grabbed = DisplacementField::at_rest(geometry);
    grabbed.grab(&geometry.nearest_eight(Vec3::from_array(at)), mv, false);
    let mut twin = grabbed.clone();
    let settings = reference::ChainMailSettings::default();
    assert_eq!(settings.schedule, ChainMailSchedule::Block);
    let rt = reference::parallel_chainmail(&mut twin, &coeff.coeff, &settings, &mut 1);
    let mut global = grabbed.clone();
    let global_settings = reference::ChainMailSettings { schedule: ChainMailSchedule::Global, ..settings };
    let rg = reference::parallel_chainmail(&mut global, &coeff.coeff, &global_settings, &mut 1);
    assert!(rt.converged && rg.converged);
    assert!(rt.passes * 4 <= rg.passes, "{} block passes against {} global", rt.passes, rg.passes);
    assert!(max_diff_h(&twin, &global) < 1e-5, "block vs global on the CPU");
    let expected = closed_form::homogeneous_grab(&geometry, &c, &pinned_region(&geometry, at), mv);
    let local_total: u64 = rt.local_iterations_per_pass.iter().map(|&n| n as u64).sum();
    // 16³ bricks (eight blocks each) in restricted mode too, whose own choice is 8³ (with 16³
    // the specialization there once made the validation layer see invalid SPIR-V:
    // docs/TESTING.md, "Specialization and the validation layer").
    let storages = [(Storage::Dense, None), (Storage::Bricked, Some(8)), (Storage::Bricked, Some(16))];
    for (storage, brick) in storages {
        let label = format!("{storage:?} {brick:?}");
        let mut scene = common::scene(dims, vec![common::grab(at, mv.to_array(), false)], 1000);
        scene.grid.storage = storage;
        scene.grid.brick = brick;
        let mut engine = Engine::with_coefficients(ctx.clone(), scene, ModelBox::unit(), coeff.clone(), false).unwrap();
        let f = &engine.run_scene().unwrap()[0];
        assert_eq!(f.status, FrameStatus::Equilibrium, "{label}");
        let gpu = engine.read_forward().unwrap();
        // Seen on lavapipe: equal counts and 0 h. Portable bounds: tests/common.
        assert_like_the_twin(&gpu, &f.chainmail, &twin, &rt, &label);
        assert!(diff_to(&gpu, &expected) < 1e-3, "{label}: GPU vs closed form {} h", diff_to(&gpu, &expected));
        assert!(local_total > rt.passes as u64 * 8, "the blocks iterated: {local_total} local iterations");
        common::assert_clean(&ctx);
    }
}

/// A context like `common::gpu()` with the block kernel's workgroup set.
fn gpu_with_block_workgroup(n: u32) -> vkdeform::vk::Context {
    common::gpu_with(|o| o.block_workgroup = Some(n))
}

/// The chain worked by hand in tests/reference_cpu.rs
/// (`a_pushed_chain_settles_in_the_hand_worked_block_passes`), on the GPU, with block workgroups
/// of 1, 8 (one lavapipe subgroup), 16 (lavapipe's default), 64 (a GPU's) and 200 invocations (not a power of two, more
/// than a colour's awake elements): the same displacements, moves, local iterations and rule
/// applications as worked by hand. Every value is a short binary fraction and the rule adds,
/// subtracts and halves, which Vulkan rounds exactly: equal on any device.
#[test]
fn the_hand_worked_chain_deforms_in_blocks_for_any_block_workgroup() {
    let dims = [16, 1, 1];
    let model = ModelBox { extent: Vec3::new(1.0, 0.0625, 0.0625) };
    let geometry = GridGeometry::new(UVec3::from_array(dims), model).unwrap();
    let h = geometry.spacing().x;
    let coeff = common::uniform(dims, Coefficients { amin: 0.5, amax: 1.5, shear: 0.3 });
    // (push in h, local cap, moves per pass, local iterations per pass, rule applications)
    type Case = (f32, u32, &'static [u32], &'static [u32], u64);
    let cases: [Case; 3] = [
        (3.0, 64, &[5, 0], &[6, 2], 17),
        (6.0, 64, &[7, 4, 0], &[8, 7, 3], 15 + 7 + 8 + 2 + 5),
        (6.0, 4, &[3, 4, 4, 0], &[], 0),
    ];
    for n in [1, 8, 16, 64, 200] {
        let ctx = gpu_with_block_workgroup(n);
        assert_eq!(ctx.block_workgroup(), n);
        for &(push, cap, moved, local, evaluated) in &cases {
            let label = format!("block workgroup {n}, push {push} h, cap {cap}");
            // A grab at x = 0.01 pins element 0 only (the nearest eight collapse on this chain).
            let mut scene =
                common::scene(dims, vec![common::grab([0.01, 0.03, 0.03], [push * h, 0.0, 0.0], false)], 100);
            scene.pipeline.relax_steps = 0;
            scene.pipeline.relax_idle_max_passes = 0;
            scene.pipeline.chainmail_local_cap = cap;
            let mut engine = Engine::with_coefficients(ctx.clone(), scene, model, coeff.clone(), false).unwrap();
            assert_eq!(engine.chainmail_block_workgroup(), n, "{label}: set by the caller, kept as given");
            let f = &engine.run_scene().unwrap()[0];
            assert_eq!(f.status, FrameStatus::Equilibrium, "{label}");
            let got = engine.read_forward().unwrap();
            let u: Vec<f32> = (0..16).map(|i| got.displacement(i).x / h).collect();
            let expected: Vec<f32> = (0..16).map(|k| (push - 0.5 * k as f32).max(0.0)).collect();
            assert_eq!(u, expected, "{label}");
            assert_eq!(f.chainmail.moved_per_pass, moved, "{label}");
            if !local.is_empty() {
                assert_eq!(f.chainmail.local_iterations_per_pass, local, "{label}");
                assert_eq!(f.chainmail.evaluated_total, evaluated, "{label}");
            }
        }
        common::assert_clean(&ctx);
    }
}

/// The block schedule on a 3D grab over random materials (64 of them, all in the kernel's
/// shared table), dense and bricked: every block workgroup gives the twin's result and counts.
/// Seen on lavapipe: 0 h and equal counts for each.
#[test]
fn the_block_schedule_does_not_depend_on_its_workgroup() {
    use vkdeform::scene::Storage;
    let dims = [28, 26, 30];
    let geometry = GridGeometry::new(UVec3::from_array(dims), ModelBox::unit()).unwrap();
    let at = [0.4, 0.55, 0.5];
    let mv = Vec3::new(-5.0, 4.0, 3.0) * geometry.spacing();
    let coeff = common::random_coefficients(dims, 7);
    let mut twin = DisplacementField::at_rest(geometry);
    twin.grab(&geometry.nearest_eight(Vec3::from_array(at)), mv, false);
    let rt = reference::parallel_chainmail(&mut twin, &coeff.coeff, &reference::ChainMailSettings::default(), &mut 1);
    assert!(rt.converged);
    for n in [1, 8, 64, 200] {
        let ctx = gpu_with_block_workgroup(n);
        for (storage, brick) in [(Storage::Dense, None), (Storage::Bricked, Some(8))] {
            let label = format!("block workgroup {n}, {storage:?}");
            let mut scene = common::scene(dims, vec![common::grab(at, mv.to_array(), false)], 1000);
            scene.pipeline.relax_steps = 0;
            scene.pipeline.relax_idle_max_passes = 0;
            scene.grid.storage = storage;
            scene.grid.brick = brick;
            let mut engine =
                Engine::with_coefficients(ctx.clone(), scene, ModelBox::unit(), coeff.clone(), false).unwrap();
            let f = &engine.run_scene().unwrap()[0];
            assert_eq!(f.status, FrameStatus::Equilibrium, "{label}");
            let gpu = engine.read_forward().unwrap();
            assert_like_the_twin(&gpu, &f.chainmail, &twin, &rt, &label);
        }
        common::assert_clean(&ctx);
    }
}

/// A GPU block-schedule run against the CPU twin's: the grid within `TWIN_TOL_H`, passes,
/// moves, local iterations and rule applications within the count bounds of tests/common.
fn assert_like_the_twin(
    gpu: &DisplacementField,
    g: &reference::PassReport,
    twin: &DisplacementField,
    rt: &reference::PassReport,
    label: &str,
) {
    assert!(max_diff_h(gpu, twin) <= common::TWIN_TOL_H, "{label}: GPU vs twin {} h", max_diff_h(gpu, twin));
    common::assert_passes_close(g.passes, rt.passes, label);
    common::assert_moves_close(g.moved_total, rt.moved_total, label);
    let total = |r: &reference::PassReport| r.local_iterations_per_pass.iter().map(|&n| n as u64).sum::<u64>();
    common::assert_moves_close(total(g), total(rt), &format!("{label}: local iterations"));
    common::assert_moves_close(g.evaluated_total, rt.evaluated_total, &format!("{label}: rule applications"));
}

/// Lavapipe's loop cap, made visible: one invocation per block (a block workgroup of 1) loads a
/// whole 8³ block and its face halo alone, and a lazily classified bricked grid whose cells are
/// 6³ = 216 voxels sums 216 voxels for every halo element in a brick that is not resident: far
/// past the 65 535 loop iterations gallivm allows one subgroup's run of a shader, after which
/// it ends every loop silently. The pass kernel's canary (`LOOP_CAP_CANARY`, pass_state.glsl)
/// sees it and the frame fails with an error naming the cap, instead of returning a
/// deformation that stopped early. With 64 invocations per block (a GPU's default) the same grab
/// runs and moves elements, and so it does with the device's default (16 on lavapipe: the
/// bound of `stages::chainmail::block_loop_iterations` fits). On a driver without the cap (any
/// GPU) all run.
#[test]
fn a_pass_cut_short_by_the_loop_cap_is_an_error_not_a_result() {
    use vkdeform::scene::Storage;
    let grid = [24, 24, 24];
    let volume =
        vkdeform::volume::phantom::generate("head", UVec3::splat(144), glam::DVec3::ONE).expect("the head phantom");
    // (lavapipe, the stage's invocations per block, the table's materials, the frames)
    let run = |ctx: vkdeform::vk::Context| {
        let lavapipe = ctx.info().name.contains("llvmpipe");
        let mut scene = common::scene(grid, vec![common::grab([0.5, 0.5, 0.5], [0.08, 0.0, 0.0], false)], 200);
        scene.grid.storage = Storage::Bricked;
        scene.grid.brick = Some(8);
        scene.pipeline.relax_steps = 0;
        scene.pipeline.relax_idle_max_passes = 0;
        let mut engine = Engine::with_volume(ctx.clone(), scene, volume.clone(), false).unwrap();
        assert!(engine.tissue.lazy, "cells of 216 voxels are classified lazily");
        let (w, materials) = (engine.chainmail_block_workgroup(), engine.tissue.materials.len() as u32);
        let result = engine.run_scene();
        drop(engine);
        common::assert_clean(&ctx);
        (lavapipe, w, materials, result)
    };
    let (lavapipe, _, _, one) = run(gpu_with_block_workgroup(1));
    if lavapipe {
        let e = one.err().expect("one invocation per block passes lavapipe's loop cap: the frame must fail");
        let msg = e.to_string();
        assert!(msg.contains("loop cap") && msg.contains("--block-workgroup"), "the error names the cap: {msg}");
    } else {
        let frames = one.expect("no loop cap on this driver");
        assert!(frames[0].chainmail.moved_total > 0);
    }
    let (_, _, _, wide) = run(gpu_with_block_workgroup(64));
    let frames = wide.expect("64 invocations per block stay under the cap");
    assert!(frames[0].chainmail.moved_total > 0, "the grab moved elements");
    // The device's default (16 on lavapipe, whose bound for this scene is 384 / 16 = 24 halo
    // trips of 256 iterations and the rest: under the cap) runs the same grab to the same
    // moves as 64.
    let ctx = common::gpu();
    let (preferred, cpu_default) =
        (ctx.block_workgroup(), ctx.info().device_type == vkdeform::vk::DeviceType::Cpu && !ctx.restricted());
    let (_, w, materials, default) = run(ctx);
    let load = vkdeform::stages::chainmail::BlockLoad { local_cap: 64, materials, lazy_cell: Some(UVec3::splat(6)) };
    assert_eq!(
        vkdeform::stages::chainmail::fit_block_workgroup(preferred, false, 512, &load),
        w,
        "the stage fits the workgroup to this scene's bound"
    );
    if cpu_default {
        assert_eq!(w, vkdeform::vk::CPU_BLOCK_WORKGROUP, "a CPU device's default fits this scene");
    }
    let default = default.expect("the default workgroup stays under the cap");
    assert_eq!(default[0].chainmail.moved_total, frames[0].chainmail.moved_total, "the same moves as with 64");
    assert_eq!(default[0].chainmail.passes, frames[0].chainmail.passes);
}

/// The bound of `stages::chainmail::block_loop_iterations` against lavapipe's loop cap, in its
/// worst case: a lazily classified bricked grid whose cells are 1 x 16 x 16 voxels (256 voxels
/// in 256 rows, the most rows a cell the lazy path allows can have) and 64 materials (a scene's
/// most) of which only the last matches (every classification searches the whole table),
/// grabbed inside the one brick that is resident at first, so that the first pass's halo lies
/// in bricks that are not: 576 loop iterations per halo element. The bound puts 2 invocations
/// per block at 120 626 (past the cap of 65 535), 8 at 30 211 and 16 at 15 142 (since the
/// block kernel loads its block and its face halo apart, 2026-12-22; one loop over the 1 000
/// slots of both put 8 at 74 576, past the cap, and 16 at 37 613). On lavapipe the pass with 2
/// must fail naming the cap; with the device's default (16 there) it must run, with the moves
/// and passes of 64. On a driver without the cap all three run alike.
#[test]
fn the_default_block_workgroup_holds_the_worst_lazy_halo_under_the_loop_cap() {
    use vkdeform::scene::Storage;
    use vkdeform::stages::chainmail::{block_loop_iterations, BlockLoad, LOOP_CAP_ITERATIONS};
    let grid = [24u32, 24, 24];
    let mut materials: Vec<vkdeform::grid::Material> = (0..vkdeform::grid::MAX_MATERIALS - 1)
        .map(|k| vkdeform::grid::Material {
            name: format!("never {k}"),
            range: Some([1e6 + k as f32, 1e6 + k as f32 + 0.5]),
            amin: 0.8,
            amax: 1.2,
            shear: 0.2,
            fixed: false,
        })
        .collect();
    materials.push(vkdeform::grid::Material {
        name: "all".into(),
        range: None,
        amin: 0.8,
        amax: 1.2,
        shear: 0.2,
        fixed: false,
    });
    let load = BlockLoad { local_cap: 64, materials: 64, lazy_cell: Some(UVec3::new(1, 16, 16)) };
    assert!(block_loop_iterations(2, &load) > LOOP_CAP_ITERATIONS);
    let run = |ctx: vkdeform::vk::Context| {
        let mut scene = common::scene(grid, vec![common::grab([0.03125, 0.5, 0.5], [0.0, 0.08, 0.0], false)], 200);
        scene.volume.size = Some([24, 384, 384]);
        scene.materials = materials.clone();
        scene.grid.storage = Storage::Bricked;
        scene.grid.brick = Some(8);
        let volume = scene.load_volume().unwrap();
        assert_eq!(volume.dims, UVec3::new(24, 384, 384));
        let mut engine = Engine::with_volume(ctx.clone(), scene, volume, false).unwrap();
        assert!(engine.tissue.lazy, "cells of 256 voxels are classified lazily");
        let w = engine.chainmail_block_workgroup();
        let result = engine.run_scene();
        drop(engine);
        common::assert_clean(&ctx);
        (w, result)
    };
    let ctx = gpu_with_block_workgroup(2);
    let lavapipe = ctx.info().name.contains("llvmpipe");
    let (w, two) = run(ctx);
    assert_eq!(w, 2, "set by the caller: kept");
    if lavapipe {
        let msg =
            two.err().expect("2 invocations per block pass lavapipe's loop cap here: the frame must fail").to_string();
        assert!(msg.contains("loop cap"), "the error names the cap: {msg}");
    } else {
        assert!(two.expect("no loop cap on this driver")[0].chainmail.moved_total > 0);
    }
    let (_, wide) = run(gpu_with_block_workgroup(64));
    let wide = wide.expect("64 invocations per block stay under the cap");
    assert!(wide[0].chainmail.moved_total > 0, "the grab moved elements");
    let (w, default) = run(common::gpu());
    let default = default.expect("the device's default stays under the cap");
    assert!(block_loop_iterations(w, &load) <= vkdeform::stages::chainmail::BLOCK_LOOP_BUDGET, "{w}");
    assert_eq!(default[0].chainmail.moved_total, wide[0].chainmail.moved_total, "the same moves as with 64");
    assert_eq!(default[0].chainmail.passes, wide[0].chainmail.passes);
}
