//! Sessions, not single grabs: each frame starts from the last one's relaxed grid. Every frame of
//! every session is checked three ways: the GPU's own constraint check (after ChainMail and after
//! relaxation), the CPU references run beside it (`verify`), and an independent link check on
//! the read-back field (tests/common/links.rs, f64 from the definition, no code shared). At the
//! end the exported files are checked again. The Jacobi schedule, a deliberate regression to the
//! old relaxation, must fail the same checks.

mod common;

use common::links::{self, LinkCheck};
use vkdeform::bench::soak::Soak;
use vkdeform::demo::{self, DemoOptions};
use vkdeform::engine::{Engine, FrameKind, FrameReport, FrameStatus, VIOLATION_TOL_H};
use vkdeform::reference::relax::RelaxSchedule;
use vkdeform::scene::{Interaction, Storage};
use vkdeform::vk::Context;

const TOL: f64 = VIOLATION_TOL_H as f64;
/// GPU against the CPU twin, per frame, units of h. Lavapipe agrees bit for bit; other drivers
/// may round division and sqrt differently, and a session carries each frame's rounding on.
const TWIN_TOL_H: f64 = 1e-3;

/// The head phantom with the `ct-head` preset (skin, soft tissue, bone) at `grid`³.
fn head_engine(ctx: &Context, grid: u32, storage: Storage, schedule: RelaxSchedule, verify: bool) -> Engine {
    let o = DemoOptions {
        phantom_size: 64,
        grid,
        width: 128,
        height: 128,
        storage: Some(storage),
        memory_budget: None,
        verify,
        progress: false,
        ..Default::default()
    };
    let mut scene = demo::scene_for(&o);
    scene.interactions.clear();
    // f32 inverse grids, so that the suite run restricted keeps the single-precision bound on
    // the inverse residual (precision_gpu.rs tests f16).
    scene.grid.precision = Some(vkdeform::scene::Precision::F32);
    scene.pipeline.relax_schedule = schedule;
    scene.pipeline.relax_idle_max_passes = 4000;
    let volume = scene.load_volume().unwrap();
    let e = Engine::with_volume(ctx.clone(), scene, volume, verify).unwrap();
    assert_eq!(e.forward.is_bricked(), storage == Storage::Bricked);
    e
}

/// The independent check of the engine's current forward grid.
fn independent(e: &Engine) -> LinkCheck {
    let f = e.read_forward().unwrap();
    let c = e.read_tissue().unwrap().texels();
    links::check(e.geometry.dims.to_array(), e.geometry.model_box.extent.to_array(), &f.texels, &c, TOL)
}

/// What a session saw, over all its frames.
#[derive(Default, Debug)]
struct Seen {
    frames: u32,
    worst_after_chainmail_h: f32,
    worst_after_relax_h: f32,
    worst_independent_h: f64,
    worst_twin_h: f64,
    worst_p99_h: f64,
    relax_passes: u64,
    /// Drags whose pick hit tissue.
    hits: u32,
    /// Frames stuck because their pins pull against each other (allowed only where the
    /// independent feasibility check proves it), and the smallest conflict among them.
    conflicts: u32,
    least_conflict_h: f64,
    /// Frames with several pinned sets that the feasibility check found compatible.
    compatible_sets: u32,
    /// Frames that could not restore links broken by an earlier frame's conflicting pins.
    inherited: u32,
    /// The last frame ended with links violated.
    entering_violated: bool,
    idle_passes: u32,
    /// Largest displacement component any frame ended with, model units.
    max_displacement: f32,
}

/// Every check of one frame; `label` names it in a failure. A frame may end stuck only where
/// the independent feasibility check shows that its pins cannot all be satisfied.
fn check_frame(e: &Engine, f: &FrameReport, label: &str, seen: &mut Seen) {
    let cm = &f.chainmail_violation;
    let v = &f.violation;
    // Several pinned sets (held pins besides the grab's own eight): the independent feasibility
    // check says whether they pull against each other; stuck exactly when they do.
    if f.pinned.len() > 8 {
        let fwd = e.read_forward().unwrap();
        let c = e.read_tissue().unwrap().texels();
        let dims = e.geometry.dims.to_array();
        let conflict = links::pin_conflict_h(dims, e.geometry.model_box.extent.to_array(), &fwd.texels, &c);
        if f.status == FrameStatus::StuckWithViolations {
            assert!(conflict > 1e-5, "{label}: stuck, but its pins can all be satisfied (excess {conflict:e} h)");
            assert_eq!((v.non_finite, f.inverse.non_finite), (0, 0), "{label}: NaN");
            seen.conflicts += 1;
            seen.least_conflict_h = if seen.conflicts == 1 { conflict } else { seen.least_conflict_h.min(conflict) };
            seen.frames += 1;
            seen.entering_violated = v.violated_links > 0;
            return;
        }
        assert!(conflict <= 1e-5, "{label}: status {:?} though the pins conflict by {conflict:e} h", f.status);
        seen.compatible_sets += 1;
    }
    // Links an earlier frame's conflicting pins broke, not all restored by the repair pass.
    if f.status == FrameStatus::InheritedViolations {
        assert!(seen.entering_violated, "{label}: inherited violations from a sound grid");
        assert_eq!((v.non_finite, f.inverse.non_finite), (0, 0), "{label}: NaN");
        seen.inherited += 1;
        seen.frames += 1;
        seen.entering_violated = v.violated_links > 0;
        return;
    }
    assert_eq!(f.status, FrameStatus::Equilibrium, "{label}: status {:?} ({cm:?}, after relaxation {v:?})", f.status);
    assert!(
        cm.violated_links == 0 && cm.max_violation_h <= VIOLATION_TOL_H,
        "{label}: after ChainMail {} links over tolerance, largest {:e} h",
        cm.violated_links,
        cm.max_violation_h
    );
    assert!(
        v.violated_links == 0 && v.max_violation_h <= VIOLATION_TOL_H,
        "{label}: after relaxation {} links over tolerance, largest {:e} h",
        v.violated_links,
        v.max_violation_h
    );
    assert_eq!(
        (v.folded, v.non_finite, f.inverse.non_finite),
        (0, 0, 0),
        "{label}: folds / NaN (after ChainMail: {cm:?}; after relaxation {v:?})"
    );
    let tol = e.scene.pipeline.invert_tol as f64;
    // p99 is a histogram bin's upper edge, at most 25 % above the true quantile.
    assert!(f.inverse.p99_residual_h <= tol * 1.25, "{label}: inverse p99 {:e} h", f.inverse.p99_residual_h);
    common::assert_pools_sound(e, label);
    let ind = independent(e);
    assert!(ind.over_tolerance == 0 && ind.crossed == 0 && ind.non_finite == 0, "{label}: independent check {ind:?}");
    assert!(ind.max_violation_h <= TOL, "{label}: independent check {ind:?}");
    if let Some(ver) = &f.verification {
        assert!(ver.forward_max_diff_h <= TWIN_TOL_H, "{label}: GPU/CPU forward {:e} h", ver.forward_max_diff_h);
        common::assert_passes_close(ver.cpu_relax_passes, f.relax.passes, &format!("{label}: CPU and GPU relaxation"));
        if f.kind != FrameKind::IdleRelaxation {
            common::assert_passes_close(
                ver.cpu_chainmail_passes,
                f.chainmail.passes,
                &format!("{label}: CPU and GPU ChainMail"),
            );
        }
        seen.worst_twin_h = seen.worst_twin_h.max(ver.forward_max_diff_h);
    }
    seen.frames += 1;
    seen.worst_after_chainmail_h = seen.worst_after_chainmail_h.max(cm.max_violation_h);
    seen.worst_after_relax_h = seen.worst_after_relax_h.max(v.max_violation_h);
    seen.worst_independent_h = seen.worst_independent_h.max(ind.max_violation_h);
    seen.worst_p99_h = seen.worst_p99_h.max(f.inverse.p99_residual_h);
    seen.relax_passes += f.relax.passes as u64;
    seen.max_displacement = seen.max_displacement.max(v.max_displacement);
    seen.hits += f.pick.as_ref().is_some_and(|p| p.hit) as u32;
    seen.entering_violated = false;
}

/// The grabs, then idle relaxation; every frame checked; the export checked at the end.
fn session(e: &mut Engine, grabs: &[Interaction], name: &str) -> Seen {
    let mut seen = Seen::default();
    for (i, g) in grabs.iter().enumerate() {
        let f = e.interact(g).unwrap();
        check_frame(e, &f, &format!("{name} grab {i} {g:?}"), &mut seen);
    }
    let f = e.idle_relaxation().unwrap();
    assert!(f.relax.converged, "{name}: idle relaxation did not settle in {} passes", f.relax.passes);
    seen.idle_passes = f.relax.passes;
    check_frame(e, &f, &format!("{name} idle relaxation"), &mut seen);
    // The exported files, read as a user would.
    let dir = std::env::temp_dir().join(format!("vkdeform-session-{name}-{}", std::process::id()));
    let frames = [f];
    vkdeform::export::export(&dir, e, &frames).unwrap();
    let fwd = links::read_texels(&dir.join(vkdeform::export::FORWARD_FILE));
    let co = links::read_texels(&dir.join(vkdeform::export::COEFF_FILE));
    let ind = links::check(e.geometry.dims.to_array(), e.geometry.model_box.extent.to_array(), &fwd, &co, TOL);
    // The export agrees with the GPU's check of the last frame: sound, or broken where it said.
    let gpu = &frames[0].violation;
    assert_eq!(ind.over_tolerance > 0, gpu.violated_links > 0, "{name}: exported field {ind:?}, GPU {gpu:?}");
    assert_eq!(ind.non_finite, 0, "{name}: exported field {ind:?}");
    if gpu.violated_links == 0 {
        assert_eq!(ind.crossed, 0, "{name}: exported field {ind:?}");
    }
    std::fs::remove_dir_all(&dir).ok();
    common::assert_clean(&e.ctx);
    eprintln!("{name}: {seen:?}");
    seen
}

/// The session: nose, both cheeks, forehead, each pushed 0.02 along -y and pulled back,
/// three rounds (the soak's first 24 grabs).
fn face_grabs() -> Vec<Interaction> {
    (0..24).map(Soak::grab).collect()
}

/// Seeded random grabs inside the box, moves up to `reach_h`/2 per component; with
/// `hold_every = Some(k)` every k-th grab holds its pins (so the next one adds a second pinned
/// set), the rest release them.
fn random_grabs(n: usize, seed: u64, h: f32, reach_h: f32, hold_every: Option<usize>) -> Vec<Interaction> {
    let mut s = seed;
    let mut next = move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f32 / (1u64 << 53) as f32
    };
    (0..n)
        .map(|i| {
            let at = [0.15 + 0.7 * next(), 0.15 + 0.7 * next(), 0.15 + 0.7 * next()];
            let mv = [(next() - 0.5) * reach_h * h, (next() - 0.5) * reach_h * h, (next() - 0.5) * reach_h * h];
            Interaction::grab(at, mv, hold_every.is_some_and(|k| i % k == k - 1))
        })
        .collect()
}

#[test]
fn the_independent_link_check_is_right_on_hand_worked_links() {
    // Two elements along x, h = 0.5, limits [0.8, 1.2] h, shear 0.1 h.
    let c = [0.8f32, 1.2, 0.1, 0.0];
    let r = links::check([2, 1, 1], [1.0, 0.5, 0.5], &[[0.0; 4]; 2], &[c, c], 1e-4);
    assert_eq!((r.links, r.over_tolerance, r.crossed, r.max_violation_h), (1, 0, 0, 0.0));
    // Squeezed to 0.7 h: 0.1 h under amin.
    let r = links::check([2, 1, 1], [1.0, 0.5, 0.5], &[[0.0; 4], [-0.15, 0.0, 0.0, 0.0]], &[c, c], 1e-4);
    assert!((r.max_violation_h - 0.1).abs() < 1e-6 && r.over_tolerance == 1, "{r:?}");
    // Stretched to 1.3 h: 0.1 h over amax.
    let r = links::check([2, 1, 1], [1.0, 0.5, 0.5], &[[0.0; 4], [0.15, 0.0, 0.0, 0.0]], &[c, c], 1e-4);
    assert!((r.max_violation_h - 0.1).abs() < 1e-6, "{r:?}");
    // Sheared by 0.15 h: 0.05 h over.
    let r = links::check([2, 1, 1], [1.0, 0.5, 0.5], &[[0.0; 4], [0.0, 0.075, 0.0, 0.0]], &[c, c], 1e-4);
    assert!((r.max_violation_h - 0.05).abs() < 1e-6, "{r:?}");
    // Crossed: the neighbour moved 1.5 h back.
    let r = links::check([2, 1, 1], [1.0, 0.5, 0.5], &[[0.0; 4], [-0.75, 0.0, 0.0, 0.0]], &[c, c], 1e-4);
    assert_eq!(r.crossed, 1);
    // Anisotropic: h_x = 0.5, h_y = h_z = 0.25. A link along x allows shear * h_x = 0.05 of
    // lateral offset, not shear * h_y = 0.025: 0.06 is 0.02 h_x over (0.14 h_y if h were wrong).
    let r = links::check([2, 1, 1], [1.0, 0.25, 0.25], &[[0.0; 4], [0.0, 0.06, 0.0, 0.0]], &[c, c], 1e-4);
    assert!((r.max_violation_h - 0.02).abs() < 1e-6, "{r:?}");
    // Along y the link's h is h_y: a gap of 0.9 h_y = 0.225 is inside [0.8, 1.2] h_y.
    let r = links::check([1, 2, 1], [0.25, 0.5, 0.25], &[[0.0; 4], [0.0, -0.025, 0.0, 0.0]], &[c, c], 1e-4);
    assert!(r.max_violation_h.abs() < 1e-9, "{r:?}");
    let r = links::check([1, 2, 1], [0.25, 0.5, 0.25], &[[0.0; 4], [0.0, -0.075, 0.0, 0.0]], &[c, c], 1e-4);
    assert!((r.max_violation_h - 0.1).abs() < 1e-6, "0.7 h_y is 0.1 h_y under amin: {r:?}");
}

#[test]
fn twenty_four_face_grabs_keep_every_link_dense() {
    let ctx = common::gpu();
    let mut e = head_engine(&ctx, 32, Storage::Dense, RelaxSchedule::RedBlack, true);
    let seen = session(&mut e, &face_grabs(), "face-dense");
    assert_eq!((seen.conflicts, seen.inherited, seen.compatible_sets), (0, 0, 0), "{seen:?}");
    assert!(seen.relax_passes >= 24 * 10, "every frame relaxed its 5 steps: {seen:?}");
}

#[test]
fn twenty_four_face_grabs_keep_every_link_bricked() {
    let ctx = common::gpu();
    let mut e = head_engine(&ctx, 32, Storage::Bricked, RelaxSchedule::RedBlack, true);
    let seen = session(&mut e, &face_grabs(), "face-bricked");
    assert_eq!((seen.conflicts, seen.inherited, seen.compatible_sets), (0, 0, 0), "{seen:?}");
    assert!(seen.relax_passes >= 24 * 10, "every frame relaxed its 5 steps: {seen:?}");
}

/// Relaxation in blocks (two passes a frame, 10 sweeps a block) keeps every link too.
#[test]
fn twenty_four_face_grabs_keep_every_link_with_block_relaxation_dense() {
    let ctx = common::gpu();
    let mut e = head_engine(&ctx, 32, Storage::Dense, RelaxSchedule::Block, true);
    let seen = session(&mut e, &face_grabs(), "face-block-dense");
    assert_eq!((seen.conflicts, seen.inherited, seen.compatible_sets), (0, 0, 0), "{seen:?}");
    assert!(seen.relax_passes >= 24 * 2, "every frame relaxed both block colours: {seen:?}");
}

#[test]
fn twenty_four_face_grabs_keep_every_link_with_block_relaxation_bricked() {
    let ctx = common::gpu();
    let mut e = head_engine(&ctx, 32, Storage::Bricked, RelaxSchedule::Block, true);
    let seen = session(&mut e, &face_grabs(), "face-block-bricked");
    assert_eq!((seen.conflicts, seen.inherited, seen.compatible_sets), (0, 0, 0), "{seen:?}");
    assert!(seen.relax_passes >= 24 * 2, "every frame relaxed both block colours: {seen:?}");
}

#[test]
fn a_hundred_random_grabs_stay_sound_with_block_relaxation() {
    let ctx = common::gpu();
    let mut e = head_engine(&ctx, 24, Storage::Dense, RelaxSchedule::Block, true);
    let h = e.geometry.spacing().min_element();
    let seen = session(&mut e, &random_grabs(100, 0x5eed_0002, h, 1.0, None), "random-block-dense");
    assert_eq!((seen.conflicts, seen.inherited, seen.compatible_sets), (0, 0, 0), "{seen:?}");
    assert!(seen.max_displacement > 0.5 * h, "the grabs deformed the grid by over h/2: {seen:?}");
}

/// The deliberate mutation: the old (Jacobi) relaxation schedule breaks links in the same
/// session, and both the GPU check and the independent one see it.
#[test]
fn the_jacobi_schedule_breaks_links_and_the_checks_see_it() {
    let ctx = common::gpu();
    let mut e = head_engine(&ctx, 32, Storage::Dense, RelaxSchedule::Jacobi, false);
    let (mut broken, mut seen_independently) = (0, 0);
    for g in face_grabs() {
        let f = e.interact(&g).unwrap();
        if f.violation.violated_links > 0 {
            broken += 1;
            assert_ne!(f.status, FrameStatus::Equilibrium, "a frame with broken links is not called equilibrium");
        }
        let ind = independent(&e);
        if ind.over_tolerance > 0 {
            seen_independently += 1;
        }
    }
    assert!(broken >= 5, "Jacobi relaxation broke links on only {broken} of 24 frames");
    assert!(seen_independently >= 5, "the independent check saw broken links on {seen_independently} frames");
    common::assert_clean(&ctx);
}

#[test]
fn two_hundred_random_grabs_stay_sound_dense() {
    let ctx = common::gpu();
    let mut e = head_engine(&ctx, 24, Storage::Dense, RelaxSchedule::RedBlack, true);
    let h = e.geometry.spacing().min_element();
    let seen = session(&mut e, &random_grabs(200, 0x5eed_0001, h, 1.0, None), "random-dense");
    assert_eq!((seen.conflicts, seen.inherited, seen.compatible_sets), (0, 0, 0), "{seen:?}");
    assert!(seen.max_displacement > 0.5 * h, "the grabs deformed the grid by over h/2: {seen:?}");
}

#[test]
fn two_hundred_random_grabs_stay_sound_bricked() {
    let ctx = common::gpu();
    let mut e = head_engine(&ctx, 24, Storage::Bricked, RelaxSchedule::RedBlack, true);
    let h = e.geometry.spacing().min_element();
    let seen = session(&mut e, &random_grabs(200, 0x5eed_0001, h, 1.0, None), "random-bricked");
    assert_eq!((seen.conflicts, seen.inherited, seen.compatible_sets), (0, 0, 0), "{seen:?}");
    assert!(seen.max_displacement > 0.5 * h, "the grabs deformed the grid by over h/2: {seen:?}");
}

/// Held and released pins mixed, inside the head (held pins stay until the grid is reset): a
/// held grab, a second set elsewhere that is compatible with it, a third pushed against the held
/// set from three elements away (those pins conflict), then grabs that release it. Wherever
/// several pinned sets meet, the independent feasibility check decides: stuck exactly where they
/// conflict, equilibrium where they do not; a frame after a conflict may keep links it could not
/// restore (inherited; not produced here: held pins stay, so these frames keep several sets).
/// Then the same from a reset grid.
#[test]
fn held_and_released_pins_are_stuck_only_where_they_conflict() {
    let ctx = common::gpu();
    let mut e = head_engine(&ctx, 24, Storage::Dense, RelaxSchedule::RedBlack, true);
    let h = e.geometry.spacing().min_element();
    let mut total = Seen::default();
    for (r, c) in [[0.45f32, 0.5, 0.5], [0.55, 0.45, 0.55]].iter().enumerate() {
        let s = if r % 2 == 0 { 1.0 } else { -1.0 };
        let beside = [c[0] + 3.0 * h, c[1], c[2]];
        let away = [c[0], c[1] - 5.0 * h, c[2] + 2.0 * h];
        let grabs = [
            Interaction::grab(*c, [0.5 * s * h, 0.0, 0.0], true),
            Interaction::grab(away, [0.0, 0.3 * h, 0.0], false),
            Interaction::grab(beside, [-2.5 * s * h, 0.0, 0.0], false),
            Interaction::grab(away, [0.0, -0.3 * h, 0.0], false),
            Interaction::grab(away, [0.2 * h, 0.0, 0.0], false),
        ];
        let seen = session(&mut e, &grabs, &format!("held-released-{r}"));
        total.conflicts += seen.conflicts;
        total.compatible_sets += seen.compatible_sets;
        e.reset().unwrap();
    }
    assert!(total.conflicts >= 2 && total.compatible_sets >= 2, "both cases seen: {total:?}");
}

/// Successive drags through the collision pick: each one picks the tissue the last frames moved.
#[test]
fn successive_drags_through_the_pick_keep_every_link() {
    let ctx = common::gpu();
    let mut e = head_engine(&ctx, 32, Storage::Dense, RelaxSchedule::RedBlack, true);
    let w = e.scene.render.width as f32;
    let drags: Vec<Interaction> = (0..12)
        .map(|i| {
            let (f, t) = demo::DRAGS[i % demo::DRAGS.len()];
            let back = if (i / 3) % 2 == 1 { -1.0 } else { 1.0 };
            let to = [f[0] + back * (t[0] - f[0]), f[1] + back * (t[1] - f[1])];
            Interaction::Drag { from: [f[0] * w, f[1] * w], to: [to[0] * w, to[1] * w], hold: false }
        })
        .collect();
    let seen = session(&mut e, &drags, "drags");
    assert_eq!(seen.hits, 12, "every drag starts on the head");
}

/// The 64-bit totals cross 2^32 (as a 512³ grid's do): the runs start just below the boundary,
/// and the totals still equal the sums of the per-pass logs and the CPU reference's count.
#[test]
fn move_and_iteration_totals_cross_two_to_the_32() {
    let ctx = common::gpu();
    let mut e = head_engine(&ctx, 16, Storage::Dense, RelaxSchedule::RedBlack, true);
    e.set_total_bias((1u64 << 32) - 7);
    let f = e.interact(&Interaction::grab([0.5, 0.9, 0.46], [0.0, -0.04, 0.0], false)).unwrap();
    let logged: u64 = f.chainmail.moved_per_pass.iter().map(|&m| m as u64).sum();
    assert!(logged > 7, "the grab moved {logged} elements: too few to cross the boundary");
    assert_eq!(f.chainmail.moved_total, logged, "ChainMail total across 2^32");
    let relaxed: u64 = f.relax.moved_per_pass.iter().map(|&m| m as u64).sum();
    assert!(relaxed > 7);
    assert_eq!(f.relax.moved_total, relaxed, "relaxation total across 2^32");
    let cpu = &f.verification.as_ref().unwrap().cpu_inverse;
    assert!(cpu.iterations_total > 7);
    // Equal on lavapipe; other drivers may round an element into one more or fewer iterations,
    // never by the 2^32 a lost carry costs.
    let (gpu, cpu) = (f.inverse.iterations_total as i64, cpu.iterations_total as i64);
    assert!((gpu - cpu).abs() <= cpu / 100, "inversion iterations across 2^32: GPU {gpu}, CPU {cpu}");
    common::assert_clean(&ctx);
}

/// The soak tells the truth: with the old (Jacobi) relaxation it fails, naming the frames whose
/// links broke; with the default schedule the same 24 grabs pass, dense and bricked.
#[test]
fn the_soak_fails_on_a_broken_link_and_names_the_frame() {
    let ctx = common::gpu();
    let soak = |schedule, storage| Soak {
        drags: 24,
        grid: 32,
        idle_every: 12,
        relax_schedule: schedule,
        storage: Some(storage),
        ..Default::default()
    };
    let bad = soak(RelaxSchedule::Jacobi, Storage::Dense).run(&ctx, |_| {}).unwrap();
    assert!(bad.violated_frames >= 5, "{:?}", bad.failures);
    assert!(bad.failures.iter().any(|f| f.contains("(frame ") && f.contains("links over")), "{:?}", bad.failures);
    for storage in [Storage::Dense, Storage::Bricked] {
        let good = soak(RelaxSchedule::RedBlack, storage).run(&ctx, |_| {}).unwrap();
        assert!(good.failures.is_empty(), "{storage:?}: {:?}", good.failures);
        assert_eq!((good.violated_frames, good.folded_frames, good.non_finite_frames), (0, 0, 0));
        assert_eq!(good.storage, if storage == Storage::Bricked { "bricked" } else { "dense" });
        let last = good.samples.last().unwrap();
        if storage == Storage::Bricked {
            assert!(last.forward_bricks_resident > 0 && last.inverse_bricks_resident > 0, "{last:?}");
        }
    }
    common::assert_clean(&ctx);
}
