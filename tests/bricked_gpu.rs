//! Bricked grids against dense ones, with numbers: the scenes of the ChainMail, relaxation,
//! inversion and rendering tests run twice (dense, bricked) and agree within 1e-6 h frame by
//! frame; the full pool keeps the earlier state; release returns slots.

mod common;

use glam::{DVec3, UVec3, Vec3};
use vkdeform::engine::{max_diff_h, Engine, FrameReport, FrameStatus};
use vkdeform::grid::{Coefficients, DisplacementField, GridGeometry, ModelBox, TissueCoefficients};
use vkdeform::reference::invert::InvertMethod;
use vkdeform::reference::relax::{RelaxRule, RelaxSchedule};
use vkdeform::scene::{Interaction, Scene, Storage, TransferFunctionSpec};
use vkdeform::stages::render::{InverseFilter, RenderMode, RenderSettings};
use vkdeform::vk::Context;
use vkdeform::volume::phantom;

const TOL_H: f64 = 1e-6;

fn bricked(mut s: Scene, brick: u32) -> Scene {
    s.grid.storage = Storage::Bricked;
    s.grid.brick = Some(brick);
    s
}

/// The same scene on a dense and on a bricked grid.
struct Twin {
    dense: Engine,
    bricked: Engine,
    label: String,
}

impl Twin {
    fn synthetic(
        ctx: &Context,
        label: &str,
        scene: Scene,
        model_box: ModelBox,
        coeff: TissueCoefficients,
        brick: u32,
    ) -> Self {
        let dense = Engine::with_coefficients(ctx.clone(), scene.clone(), model_box, coeff.clone(), false).unwrap();
        let bricked = Engine::with_coefficients(ctx.clone(), bricked(scene, brick), model_box, coeff, false).unwrap();
        assert!(!dense.forward.is_bricked() && bricked.forward.is_bricked() && bricked.inverse.is_bricked());
        Self { dense, bricked, label: label.to_string() }
    }

    /// Every interaction, then idle relaxation if the scene has it; each frame compared.
    fn run(&mut self) -> Vec<(FrameReport, FrameReport)> {
        let mut out = Vec::new();
        for it in self.dense.scene.interactions.clone() {
            let (d, b) = (self.dense.interact(&it).unwrap(), self.bricked.interact(&it).unwrap());
            self.compare(&d, &b);
            out.push((d, b));
        }
        if self.dense.scene.pipeline.relax_idle_max_passes > 0 {
            let (d, b) = (self.dense.idle_relaxation().unwrap(), self.bricked.idle_relaxation().unwrap());
            self.compare(&d, &b);
            out.push((d, b));
        }
        out
    }

    fn compare(&mut self, d: &FrameReport, b: &FrameReport) {
        let l = format!("{} frame {}", self.label, d.index);
        assert_eq!(d.status, b.status, "{l}");
        assert_eq!(b.bricks_refused, 0, "{l}: the default budget holds these scenes");
        // Equal on lavapipe; portable bounds in tests/common.
        common::assert_passes_close(d.chainmail.passes, b.chainmail.passes, &format!("{l}: ChainMail"));
        common::assert_moves_close(d.chainmail.moved_total, b.chainmail.moved_total, &format!("{l}: ChainMail"));
        common::assert_passes_close(d.relax.passes, b.relax.passes, &format!("{l}: relaxation"));
        common::assert_moves_close(d.relax.moved_total, b.relax.moved_total, &format!("{l}: relaxation"));
        let (fd, fb) = (self.dense.read_forward().unwrap(), self.bricked.read_forward().unwrap());
        let diff = max_diff_h(&fd, &fb);
        assert!(diff <= TOL_H, "{l}: forward grids differ by {diff} h");
        let (vd, vb) = (&d.violation, &b.violation);
        common::assert_counts_close(vd.violated_links, vb.violated_links, &format!("{l}: links over"));
        common::assert_counts_close(vd.folded, vb.folded, &format!("{l}: folded"));
        assert_eq!(vd.non_finite, vb.non_finite, "{l}");
        assert!((vd.max_violation_h - vb.max_violation_h).abs() <= 1e-6, "{l}: {vd:?} vs {vb:?}");
        let (id, ib) = (self.dense.read_inverse().unwrap(), self.bricked.read_inverse().unwrap());
        let h = id.geometry.spacing().min_element() as f64;
        let tol = self.dense.scene.pipeline.invert_tol;
        let mut worst = 0.0f64;
        for (x, y) in id.texels.iter().zip(&ib.texels) {
            if x[3] <= tol {
                let e = (0..3).map(|c| (x[c] as f64 - y[c] as f64).abs()).fold(0.0, f64::max) / h;
                worst = worst.max(e);
            }
        }
        assert!(worst <= TOL_H, "{l}: inverse grids differ by {worst} h where the dense one converged");
        common::assert_counts_close(d.inverse.not_converged, b.inverse.not_converged, &format!("{l}: not converged"));
        let m = self.bricked.memory().unwrap();
        assert!(m.forward.bricks_resident <= m.forward.bricks_capacity, "{l}: {m:?}");
        common::assert_pools_sound(&self.bricked, &l);
    }
}

fn soft() -> Coefficients {
    Coefficients { amin: 0.7, amax: 1.4, shear: 0.3 }
}

#[test]
fn chainmail_scenes_agree_bricked_and_dense() {
    let ctx = common::gpu();
    let unit = ModelBox::unit();
    // Homogeneous axial and diagonal grabs (the closed-form scenes).
    for (dims, at, mv_h) in
        [([20, 20, 20], [0.5, 0.5, 0.5], [3.0, 0.0, 0.0]), ([18, 16, 20], [0.4, 0.55, 0.6], [2.0, -1.5, 1.0])]
    {
        let geometry = GridGeometry::new(UVec3::from_array(dims), unit).unwrap();
        let mv = (Vec3::from_array(mv_h) * geometry.spacing()).to_array();
        let scene = common::scene(dims, vec![common::grab(at, mv, false)], 1000);
        let mut t = Twin::synthetic(&ctx, "homogeneous", scene, unit, common::uniform(dims, soft()), 8);
        let frames = t.run();
        assert!(frames[0].1.chainmail.moved_total > 8);
    }
    // Random inhomogeneous material in a non-cubic box.
    let dims = [16, 14, 12];
    let model_box = ModelBox { extent: Vec3::new(1.0, 0.8, 0.6) };
    let h = GridGeometry::new(UVec3::from_array(dims), model_box).unwrap().spacing();
    let mv = (Vec3::new(3.0, 2.0, -2.5) * h).to_array();
    let scene = common::scene(dims, vec![common::grab([0.45, 0.4, 0.3], mv, false)], 1000);
    Twin::synthetic(&ctx, "inhomogeneous", scene, model_box, common::random_coefficients(dims, 0x5eed_1234), 8).run();
    // Rigid material: the whole grid translates, every brick becomes resident.
    let dims = [12, 10, 8];
    let scene = common::scene(dims, vec![common::grab([0.02, 0.02, 0.02], [0.1, 0.05, -0.03], false)], 1000);
    let mut t = Twin::synthetic(&ctx, "rigid", scene, unit, common::uniform(dims, Coefficients::RIGID), 8);
    t.run();
    let m = t.bricked.memory().unwrap();
    assert_eq!(m.forward.bricks_resident, 2 * 2 * 1, "all of the 12x10x8 grid's 8^3 bricks");
    // Opposing pins (stuck with violations), the pass cap, consecutive and successive grabs.
    let interactions = vec![
        common::grab([0.2, 0.5, 0.5], [-0.15, 0.0, 0.0], true),
        common::grab([0.8, 0.5, 0.5], [0.15, 0.0, 0.0], false),
    ];
    let scene = common::scene([20, 8, 8], interactions, 400);
    let frames = Twin::synthetic(
        &ctx,
        "opposing pins",
        scene,
        unit,
        common::uniform([20, 8, 8], Coefficients { amin: 0.8, amax: 1.2, shear: 0.2 }),
        8,
    )
    .run();
    assert_ne!(frames[1].1.status, FrameStatus::Equilibrium);
    assert!(frames[1].1.violation.violated_links > 0);
    let mut scene = common::scene(
        [24, 24, 24],
        vec![
            common::grab([0.5, 0.5, 0.5], [0.2, 0.0, 0.0], false),
            common::grab([0.3, 0.3, 0.3], [0.0, 0.02, 0.0], false),
        ],
        2,
    );
    // Four local iterations per block and pass: two passes cannot reach equilibrium.
    scene.pipeline.chainmail_local_cap = 4;
    let c = Coefficients { amin: 0.9, amax: 1.1, shear: 0.05 };
    let frames = Twin::synthetic(&ctx, "pass cap", scene, unit, common::uniform([24, 24, 24], c), 8).run();
    assert!(frames.iter().all(|(_, b)| b.status == FrameStatus::PassCap));
    let interactions = vec![
        common::grab([0.3, 0.5, 0.5], [0.1, 0.0, 0.0], false),
        common::grab([0.7, 0.4, 0.6], [0.0, -0.08, 0.05], false),
        common::grab([0.5, 0.5, 0.2], [0.0, 0.0, 0.1], true),
    ];
    let mut scene = common::scene([16, 16, 16], interactions, 1000);
    scene.pipeline.batch = 4;
    Twin::synthetic(&ctx, "consecutive", scene, unit, common::random_coefficients([16, 16, 16], 77), 8).run();
    let interactions = vec![
        common::grab([0.5, 0.5, 0.55], [0.0, 0.0, -0.15], false),
        common::grab([0.5, 0.5, 0.3], [0.0, 0.02, 0.1], false),
        common::grab([0.55, 0.45, 0.45], [-0.08, 0.05, -0.05], false),
    ];
    let scene = common::scene([24, 24, 24], interactions, 2000);
    // 16^3 bricks as well as 8^3.
    for brick in [8, 16] {
        Twin::synthetic(
            &ctx,
            &format!("successive, {brick}^3"),
            scene.clone(),
            unit,
            common::uniform([24, 24, 24], soft()),
            brick,
        )
        .run();
    }
    common::assert_clean(&ctx);
}

/// Relaxation in blocks, bricked against dense (8³ bricks: a block is a brick; 16³: eight
/// blocks a brick); the dense engine against the CPU twin is `relax_invert_gpu
/// block_relaxation_matches_its_twin_and_keeps_the_links`.
#[test]
fn block_relaxation_agrees_bricked_and_dense() {
    let ctx = common::gpu();
    let unit = ModelBox::unit();
    let dims = [20, 20, 20];
    for (rule, brick) in [(RelaxRule::Median, 8), (RelaxRule::Median, 16), (RelaxRule::Gibson, 16)] {
        let grabs = vec![
            common::grab([0.5, 0.5, 0.5], [0.15, 0.0, 0.0], false),
            common::grab([0.4, 0.55, 0.6], [0.1, -0.075, 0.05], false),
        ];
        let mut scene = common::scene(dims, grabs, 1000);
        scene.pipeline.relax_steps = 5;
        scene.pipeline.relax_rule = rule;
        scene.pipeline.relax_schedule = RelaxSchedule::Block;
        scene.pipeline.relax_idle_max_passes = 40;
        let coeff = common::random_coefficients(dims, 4243);
        Twin::synthetic(&ctx, &format!("block relax {rule:?} brick {brick}"), scene, unit, coeff, brick).run();
    }
    common::assert_clean(&ctx);
}

#[test]
fn relaxation_and_inversion_scenes_agree_bricked_and_dense() {
    let ctx = common::gpu();
    let unit = ModelBox::unit();
    let core = [
        ([0.5, 0.5, 0.5], [0.15, 0.0, 0.0]),
        ([0.4, 0.55, 0.6], [0.1, -0.075, 0.05]),
        ([0.3, 0.3, 0.7], [0.0, 0.08, 0.08]),
    ];
    let dims = [20, 20, 20];
    for method in [InvertMethod::Newton, InvertMethod::FixedPoint] {
        for (rule, coeff) in [
            (RelaxRule::Median, common::uniform(dims, soft())),
            (RelaxRule::Gibson, common::random_coefficients(dims, 4242)),
        ] {
            let grabs = core.iter().map(|&(at, mv)| common::grab(at, mv, false)).collect();
            let mut scene = common::scene(dims, grabs, 1000);
            scene.pipeline.relax_steps = 5;
            scene.pipeline.relax_rule = rule;
            scene.pipeline.invert_method = method;
            Twin::synthetic(&ctx, &format!("core {method:?} {rule:?}"), scene, unit, coeff, 8).run();
        }
    }
    for rule in [RelaxRule::Median, RelaxRule::Gibson] {
        for constrained in [true, false] {
            let grabs = vec![common::grab([0.5, 0.5, 0.5], [0.12, 0.05, 0.0], false)];
            let mut scene = common::scene([16, 14, 12], grabs, 1000);
            scene.pipeline.relax_steps = 7;
            scene.pipeline.relax_rule = rule;
            scene.pipeline.relax_constrained = constrained;
            scene.pipeline.relax_idle_max_passes = 300;
            let coeff = common::random_coefficients([16, 14, 12], 5);
            Twin::synthetic(&ctx, &format!("relax {rule:?} constrained={constrained}"), scene, unit, coeff, 8).run();
        }
    }
    // Extreme materials with a fixed slab and a held grab.
    let dims = [16, 16, 16];
    let mut coeff = common::uniform(dims, Coefficients { amin: 0.01, amax: 20.0, shear: 10.0 });
    for (i, f) in coeff.fixed.iter_mut().enumerate() {
        *f = i / 256 < 3;
    }
    let grabs = vec![
        common::grab([0.5, 0.5, 0.6], [0.6, -0.4, 0.5], true),
        common::grab([0.2, 0.8, 0.9], [-0.5, 0.3, -0.7], false),
    ];
    let mut scene = common::scene(dims, grabs, 2000);
    scene.pipeline.relax_steps = 5;
    scene.pipeline.relax_idle_max_passes = 200;
    let mut t = Twin::synthetic(&ctx, "extreme", scene, unit, coeff.clone(), 8);
    t.run();
    let field = t.bricked.read_forward().unwrap();
    for (i, &fixed) in coeff.fixed.iter().enumerate() {
        if fixed {
            assert_eq!(field.displacement(i), Vec3::ZERO, "fixed tissue stays in a bricked grid");
        }
    }
    // Hand-made fields: a uniform translation and a 30 degree rotation, uploaded into both.
    let dims = [12, 10, 8];
    let geometry = GridGeometry::new(UVec3::from_array(dims), unit).unwrap();
    let mut translation = DisplacementField::at_rest(geometry);
    let mut rotation = DisplacementField::at_rest(geometry);
    let r = glam::Mat3::from_rotation_z(30f32.to_radians());
    for i in 0..geometry.len() {
        translation.set_displacement(i, Vec3::new(0.031, -0.017, 0.0123));
        let x = geometry.rest_position(geometry.coord(i));
        let c = Vec3::splat(0.5);
        rotation.set_displacement(i, r * (x - c) + c - x);
    }
    for (name, field) in [("translation", translation), ("rotation", rotation)] {
        let mut scene = common::scene(dims, vec![], 100);
        scene.pipeline.relax_steps = 5;
        let coeff = common::uniform(dims, Coefficients { amin: 0.8, amax: 1.2, shear: 0.2 });
        let mut t = Twin::synthetic(&ctx, name, scene, unit, coeff, 8);
        t.dense.set_forward(&field).unwrap();
        t.bricked.set_forward(&field).unwrap();
        let (d, b) = (t.dense.relax_and_invert(50).unwrap(), t.bricked.relax_and_invert(50).unwrap());
        t.compare(&d, &b);
        // Bit for bit on lavapipe; the portable bound is the twins'.
        let diff = max_diff_h(&t.bricked.read_forward().unwrap(), &t.dense.read_forward().unwrap());
        assert!(diff <= common::TWIN_TOL_H, "{name}: bricked and dense forward grids {diff} h apart");
    }
    // A coarser inverse grid with its own bricks.
    let mut scene = common::scene([16, 16, 16], vec![common::grab([0.5, 0.5, 0.5], [0.1, 0.05, 0.0], false)], 1000);
    scene.grid.inverse_dims = Some([12, 20, 10]);
    scene.pipeline.relax_steps = 3;
    Twin::synthetic(&ctx, "inverse 12x20x10", scene, unit, common::uniform([16, 16, 16], soft()), 8).run();
    common::assert_clean(&ctx);
}

#[test]
fn drags_picks_and_renders_agree_bricked_and_dense() {
    let ctx = common::gpu();
    let volume = phantom::generate("head", UVec3::splat(48), DVec3::ONE).unwrap();
    let size = 96u32;
    let mut scene = common::scene([16, 16, 16], vec![], 1000);
    scene.materials = vec![];
    scene.transfer_function = TransferFunctionSpec { preset: Some("ct-head".into()), points: None };
    scene.render.width = size;
    scene.render.height = size;
    scene.render.slab = 1.0 / 128.0;
    scene.pipeline.relax_steps = 3;
    let s = size as f32;
    scene.interactions = vec![
        Interaction::Drag { from: [s * 0.5, s * 0.53], to: [s * 0.56, s * 0.53], hold: false },
        Interaction::Drag { from: [s * 0.36, s * 0.58], to: [s * 0.36, s * 0.64], hold: false },
        // A ray that misses the head.
        Interaction::Drag { from: [1.0, 1.0], to: [3.0, 1.0], hold: false },
    ];
    let dense = Engine::with_volume(ctx.clone(), scene.clone(), volume.clone(), false).unwrap();
    let bricked = Engine::with_volume(ctx.clone(), bricked(scene, 8), volume, false).unwrap();
    let mut t = Twin { dense, bricked, label: "head drags".into() };
    let frames = t.run();
    for (d, b) in &frames {
        let (pd, pb) = (d.pick.as_ref().unwrap(), b.pick.as_ref().unwrap());
        assert_eq!(pd.hit, pb.hit);
        assert!((pd.t - pb.t).abs() <= 1e-6, "pick depth {} vs {}", pd.t, pb.t);
        assert_eq!(d.mv, b.mv);
    }
    assert!(frames[0].0.pick.as_ref().unwrap().hit && !frames[2].0.pick.as_ref().unwrap().hit);
    for mode in [RenderMode::Slices, RenderMode::Raycast] {
        let settings = RenderSettings {
            width: size,
            height: size,
            slab: 1.0 / 128.0,
            illumination: true,
            mode,
            inverse_filter: InverseFilter::Manual,
            deform: true,
            skip: true,
        };
        let camera = t.dense.scene.camera;
        let (a, _) = t.dense.render(&camera, &settings).unwrap();
        let (b, _) = t.bricked.render(&camera, &settings).unwrap();
        let worst = a.max_channel_diff(&b);
        // The inverse grids agree (bit for bit on lavapipe); the bricked shader variants
        // fetch through the page table and compile to other instruction orders, which moves a
        // few samples across a transfer-function bin: under one 8-bit level, in few pixels.
        let differ = a.pixels.iter().zip(&b.pixels).filter(|(x, y)| x != y).count();
        assert!(worst < 1.0 / 255.0, "{mode:?}: pixels differ by up to {worst}");
        assert!(differ * 2 < a.pixels.len(), "{mode:?}: {differ} pixels differ");
        let (id, ib) = (t.dense.read_inverse().unwrap(), t.bricked.read_inverse().unwrap());
        let inv = max_diff_h(&id, &ib);
        assert!(inv <= common::TWIN_TOL_H, "inverse grids {inv} h apart");
        let changed = a
            .pixels
            .iter()
            .zip(t.dense.render(&camera, &RenderSettings { deform: false, ..settings }).unwrap().0.pixels.iter())
            .filter(|(x, y)| x != y)
            .count();
        assert!(changed > 100, "{mode:?}: the drags changed {changed} channels");
    }
    let (rd, rb) = (t.dense.resample_deformed().unwrap(), t.bricked.resample_deformed().unwrap());
    let worst = rd.iter().zip(&rb).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
    assert!(worst <= 1e-3, "resampled volumes differ by {worst} HU");
    common::assert_clean(&ctx);
}

/// Budget (MiB) for `n` 8^3 bricks in the forward pool (three RGBA32F layers of 8 KiB).
/// A budget whose inverse pool (a quarter, 8 KiB per 8³ f32 brick) holds `n` bricks.
fn budget_for(n: u32) -> f64 {
    n as f64 * 3.0 * 8192.0 / 0.75 / 1048576.0
}

/// A budget whose forward pool (three quarters, 26 KiB per 8³ brick: A, B, start and the
/// materials) holds `n` bricks.
fn forward_budget_for(n: u32) -> f64 {
    (n as f64 + 0.5) * 52.0 * 512.0 / 0.75 / 1048576.0
}

#[test]
fn a_full_pool_undoes_the_grab_and_keeps_the_earlier_state() {
    let ctx = common::gpu();
    let dims = [32, 32, 32];
    let unit = ModelBox::unit();
    let h = 1.0 / 32.0;
    let interactions = vec![
        // Small: inside one 8^3 brick and its neighbours.
        common::grab([0.39, 0.39, 0.39], [0.5 * h, 0.0, 0.0], false),
        // Large: would spread over most of the grid.
        common::grab([0.6, 0.6, 0.6], [0.0, 8.0 * h, 0.0], false),
        // Small again, elsewhere: the engine goes on.
        common::grab([0.39, 0.39, 0.39], [0.0, -0.5 * h, 0.0], false),
    ];
    let mut scene = bricked(common::scene(dims, interactions.clone(), 2000), 8);
    scene.pipeline.relax_steps = 2;
    scene.grid.memory_budget = Some(forward_budget_for(24));
    let coeff = common::uniform(dims, Coefficients { amin: 0.9, amax: 1.1, shear: 0.1 });
    let mut e = Engine::with_coefficients(ctx.clone(), scene.clone(), unit, coeff.clone(), true).unwrap();
    assert_eq!(e.memory().unwrap().forward.bricks_capacity, 24);
    let f0 = e.interact(&interactions[0]).unwrap();
    assert_eq!(f0.status, FrameStatus::Equilibrium);
    assert_eq!(f0.bricks_refused, 0);
    common::assert_pools_sound(&e, "first grab");
    let before = e.read_forward().unwrap();
    let pins_before = e.pinned();
    let f1 = e.interact(&interactions[1]).unwrap();
    assert_eq!(f1.status, FrameStatus::PoolFull, "{:?}", f1.chainmail);
    assert!(f1.rolled_back && f1.bricks_refused > 0);
    common::assert_pools_sound(&e, "refused grab");
    // The earlier state, bit for bit in the displacements and the held flags; every link holds.
    let after = e.read_forward().unwrap();
    // Exact on any device: the rollback copies the saved texels back, no arithmetic.
    assert_eq!(max_diff_h(&before, &after), 0.0);
    let held = |f: &DisplacementField| (0..f.texels.len()).map(|i| f.flags(i) & 0xc000_0000).collect::<Vec<_>>();
    assert_eq!(held(&before), held(&after));
    assert_eq!(e.pinned(), pins_before);
    assert_eq!(f1.violation.violated_links, 0, "{:?}", f1.violation);
    assert_eq!(f1.violation.non_finite, 0);
    // The CPU reference never saw the refused grab and agrees.
    let twin = f1.verification.as_ref().unwrap().forward_max_diff_h;
    assert!(twin <= common::TWIN_TOL_H, "GPU vs CPU after the refused grab: {twin} h");
    let m = e.memory().unwrap();
    assert!(m.forward.bricks_peak <= 24 && m.forward.bricks_refused > 0, "{m:?}");
    // Refusals count bricks, each at most once per frame (not once per pass that asked): at most
    // the 64 - 24 bricks that could not be resident.
    assert!(f1.bricks_refused <= 64 - 24, "{} refusals for at most 40 bricks", f1.bricks_refused);
    // The next grab runs normally and matches a dense engine that never saw the refused grab.
    let f2 = e.interact(&interactions[2]).unwrap();
    assert_eq!(f2.status, FrameStatus::Equilibrium);
    // `full` is per frame: the next frame, which needed no refused brick, does not report it.
    assert_eq!(f2.bricks_refused, 0);
    common::assert_pools_sound(&e, "grab after the refused one");
    assert!(!e.forward.pool_mut().unwrap().stats(&ctx).unwrap().full, "full carried over a frame");
    let mut dense_scene = common::scene(dims, vec![interactions[0].clone(), interactions[2].clone()], 2000);
    dense_scene.pipeline.relax_steps = 2;
    let mut d = Engine::with_coefficients(ctx.clone(), dense_scene, unit, coeff, false).unwrap();
    d.run_scene().unwrap();
    let diff = max_diff_h(&d.read_forward().unwrap(), &e.read_forward().unwrap());
    assert!(diff <= TOL_H, "after the refused grab: {diff} h from the dense run without it");
    common::assert_clean(&ctx);
}

#[test]
fn release_after_relaxation_returns_slots_to_the_pool() {
    let ctx = common::gpu();
    let dims = [32, 32, 32];
    let unit = ModelBox::unit();
    let h = 1.0 / 32.0;
    // Push in, hold, pull back to rest: relaxation brings the tissue back and the bricks it
    // left go free. Then a grab elsewhere reuses the slots.
    let interactions = vec![
        common::grab([0.5, 0.5, 0.5], [3.0 * h, 0.0, 0.0], true),
        common::grab([0.5, 0.5, 0.5], [-3.0 * h, 0.0, 0.0], true),
    ];
    let mut scene = bricked(common::scene(dims, interactions, 2000), 8);
    scene.pipeline.relax_steps = 5;
    scene.pipeline.relax_idle_max_passes = 400;
    // Relaxation stops within its epsilon of rest (1e-3 h by default); release what is within
    // 1e-3 h. Released elements jump to exact rest, by at most that much.
    let release = 1e-3;
    scene.grid.release_epsilon = release;
    let coeff = common::uniform(dims, soft());
    let mut e = Engine::with_coefficients(ctx.clone(), scene.clone(), unit, coeff.clone(), true).unwrap();
    // The allocator's invariants after every frame (mutation seen to fail: `bash
    // scripts/mutants.sh release-frees-wrong-slot`, which still keeps free + resident ==
    // capacity, e.g. "grab 1: forward pool: slot 10 held twice: by free stack entry 32 and by brick
    // 53"; the check it replaces, free + resident == capacity, passed on it).
    let mut frames = Vec::new();
    for (k, it) in scene.interactions.iter().enumerate() {
        frames.push(e.interact(it).unwrap());
        common::assert_pools_sound(&e, &format!("grab {k}"));
    }
    frames.push(e.idle_relaxation().unwrap());
    common::assert_pools_sound(&e, "idle relaxation");
    let idle = frames.last().unwrap();
    assert!(idle.relax.converged, "idle relaxation settled: {:?}", idle.relax);
    let m = e.memory().unwrap();
    assert!(m.forward.bricks_released > 0, "{m:?}");
    assert!(m.forward.bricks_resident < m.forward.bricks_peak, "{m:?}");
    // The free stack and the resident bricks partition the pool, page entries and slots agree.
    common::assert_pools_sound(&e, "after release");
    // What is left is what the CPU reference (no bricks) has.
    let v = idle.verification.as_ref().unwrap();
    assert!(v.forward_max_diff_h <= release as f64 * 1.0001, "{v:?}");
    // A grab elsewhere takes slots from the free stack again.
    let allocated = m.forward.bricks_resident;
    let f = e.interact(&common::grab([0.2, 0.8, 0.2], [0.0, 0.0, 2.0 * h], false)).unwrap();
    assert_eq!(f.status, FrameStatus::Equilibrium);
    common::assert_pools_sound(&e, "grab elsewhere");
    assert!(f.verification.as_ref().unwrap().forward_max_diff_h <= release as f64 * 1.0001);
    let m2 = e.memory().unwrap();
    assert!(m2.forward.bricks_resident > allocated, "{m2:?}");
    common::assert_clean(&ctx);
}

/// A long bricked session under a small budget, on the head phantom rendered with the `ct-head`
/// transfer function but deformed as one soft material (so that a grab stays local on a 32³
/// grid: the phantom's bone carries a push into every brick): a push and its pull-back at each
/// of eight places spread over the head, each followed by idle relaxation, so each
/// place's tissue comes back to rest and its forward bricks are released. Their inverse bricks
/// must be released too: otherwise the inverse pool fills and later places render undeformed.
/// Every frame is checked for refusals; the last state (one grab left deformed) is compared with
/// a dense engine's: inverse grid and image.
#[test]
fn a_long_session_under_a_small_budget_releases_inverse_bricks_and_renders_the_last_grab() {
    use vkdeform::demo::{self, DemoOptions};
    let ctx = common::gpu();
    let engine = |storage: Storage, budget: Option<f64>| {
        let o = DemoOptions {
            phantom_size: 64,
            grid: 32,
            width: 96,
            height: 96,
            storage: Some(storage),
            memory_budget: budget,
            progress: false,
            ..Default::default()
        };
        let mut scene = demo::scene_for(&o);
        scene.interactions.clear();
        scene.grid.brick = Some(8);
        scene.grid.release_epsilon = 1e-3;
        scene.grid.precision = Some(vkdeform::scene::Precision::F32);
        scene.pipeline.relax_idle_max_passes = 600;
        let c = soft();
        scene.materials = vec![vkdeform::grid::Material {
            name: "soft".into(),
            range: None,
            amin: c.amin,
            amax: c.amax,
            shear: c.shear,
            fixed: false,
        }];
        let volume = scene.load_volume().unwrap();
        Engine::with_volume(ctx.clone(), scene, volume, false).unwrap()
    };
    let h = 1.0 / 32.0;
    let mut grabs = Vec::new();
    for &x in &[0.3f32, 0.7] {
        for &y in &[0.3f32, 0.7] {
            for &z in &[0.3f32, 0.7] {
                grabs.push(common::grab([x, y, z], [0.0, 0.0, 1.5 * h], false));
                grabs.push(common::grab([x, y, z], [0.0, 0.0, -1.5 * h], false));
            }
        }
    }
    // The last place stays deformed: that is what the last render must show.
    grabs.push(common::grab([0.3, 0.7, 0.3], [1.5 * h, 0.0, 0.0], false));
    let mut d = engine(Storage::Dense, None);
    // One place needs 8 forward and 27 inverse bricks (measured): the inverse pool holds one
    // place at a time, not two.
    let cap = 30;
    let mut b = engine(Storage::Bricked, Some(budget_for(cap)));
    assert_eq!(b.memory().unwrap().inverse.bricks_capacity, cap);
    let mut resident = Vec::new();
    for (i, g) in grabs.iter().enumerate() {
        for e in [&mut d, &mut b] {
            let f = e.interact(g).unwrap();
            assert_eq!(f.status, FrameStatus::Equilibrium, "grab {i}");
            assert_eq!((f.bricks_refused, f.inverse_bricks_refused), (0, 0), "grab {i}: refusals");
            common::assert_pools_sound(e, &format!("grab {i}"));
            if i % 2 == 1 && i + 1 < grabs.len() {
                let idle = e.idle_relaxation().unwrap();
                assert_eq!((idle.bricks_refused, idle.inverse_bricks_refused), (0, 0), "idle after {i}");
                common::assert_pools_sound(e, &format!("idle after {i}"));
            }
        }
        let m = b.memory().unwrap();
        resident.push((m.forward.bricks_resident, m.inverse.bricks_resident));
    }
    let stats = b.inverse.brick_stats(&ctx).unwrap().unwrap();
    eprintln!("resident (forward, inverse) after each grab: {resident:?}; inverse pool {stats:?}");
    assert!(stats.released > 0, "{stats:?}");
    assert!(stats.allocated > stats.capacity, "slots were reused: {stats:?}");
    // The last grab shows: the inverse grids agree (released elements jumped to rest by at
    // most the release epsilon, 1e-3 h), and so do the renders.
    let (di, bi) = (d.read_inverse().unwrap(), b.read_inverse().unwrap());
    let moved = (0..di.texels.len()).map(|i| di.displacement(i).length()).fold(0.0f32, f32::max);
    assert!(moved > 1.0 * h, "the last grab deformed the dense inverse grid ({moved})");
    let diff = max_diff_h(&di, &bi);
    assert!(diff <= 2e-3, "bricked inverse {diff} h from the dense one");
    let (cam, rs) = (d.scene.camera, d.scene.render.settings());
    let (dimg, _) = d.render(&cam, &rs).unwrap();
    let (bimg, _) = b.render(&cam, &rs).unwrap();
    let (undeformed, _) = {
        b.reset().unwrap();
        b.render(&cam, &rs).unwrap()
    };
    assert!(dimg.psnr(&bimg) > 40.0, "bricked and dense renders differ: PSNR {:.1} dB", dimg.psnr(&bimg));
    assert!(dimg.psnr(&undeformed) < dimg.psnr(&bimg), "the render shows the deformation");
    common::assert_clean(&ctx);
}

/// Two held grabs in opposite corners: each pinned set asks for its own bricks, not for the
/// box between them (which is the whole grid).
#[test]
fn held_grabs_far_apart_make_only_their_own_bricks_resident() {
    let ctx = common::gpu();
    let dims = [32, 32, 32];
    let h = 1.0 / 32.0;
    let grabs = vec![
        common::grab([0.1, 0.1, 0.1], [0.3 * h, 0.0, 0.0], true),
        common::grab([0.9, 0.9, 0.9], [0.0, 0.3 * h, 0.0], true),
    ];
    let scene = bricked(common::scene(dims, grabs.clone(), 2000), 8);
    let coeff = common::uniform(dims, soft());
    let mut e = Engine::with_coefficients(ctx.clone(), scene, ModelBox::unit(), coeff, true).unwrap();
    for g in &grabs {
        let f = e.interact(g).unwrap();
        assert_eq!(f.status, FrameStatus::Equilibrium);
        assert!(f.verification.as_ref().unwrap().forward_max_diff_h <= TOL_H);
    }
    assert_eq!(e.pinned().len(), 16);
    let m = e.memory().unwrap();
    // Each corner's push stays inside its corner brick and its face neighbours: at most 2 x 4.
    assert!(m.forward.bricks_peak <= 8, "{} bricks resident at peak of 64", m.forward.bricks_peak);
    common::assert_clean(&ctx);
}

/// Pools that grow with use: each pool starts with one growth step of slots (4 bricks here,
/// the scene's `grid.pool_chunk`) and doubles when a frame needs more, up to the budget. A grab
/// the forward pool refuses is undone, the pool grown and the grab run again, so every frame
/// equals the dense grid's (the twin comparison, which also audits the allocator and asserts
/// no refusal in the reported frame). The capacity is the first step doubled once per growth
/// step reported, for both pools; the reserved memory follows it, and stays below what the
/// budget allows. A field set whole grows the pool to the bricks it needs.
///
/// Mutation seen to fail (`bash scripts/mutants.sh pool-growth-loses-free-slots`): growth
/// raises the capacity without adding the new slots to the free stack.
#[test]
fn pools_grow_in_steps_as_the_deformation_needs_and_match_the_dense_grid() {
    let ctx = common::gpu();
    let dims = [32, 32, 32];
    let unit = ModelBox::unit();
    let h = 1.0 / 32.0;
    let interactions = vec![
        common::grab([0.39, 0.39, 0.39], [0.5 * h, 0.0, 0.0], false),
        common::grab([0.6, 0.6, 0.6], [0.0, 2.5 * h, 0.0], false),
        common::grab([0.3, 0.7, 0.5], [0.0, 0.0, 2.0 * h], true),
        common::grab([0.7, 0.3, 0.4], [1.5 * h, 0.0, 0.0], false),
    ];
    let mut scene = common::scene(dims, interactions, 2000);
    scene.pipeline.relax_steps = 2;
    scene.grid.pool_chunk = Some(4);
    let mut t = Twin::synthetic(&ctx, "growing pools", scene, unit, common::uniform(dims, soft()), 8);
    let m0 = t.bricked.memory().unwrap();
    assert_eq!((m0.forward.bricks_capacity, m0.inverse.bricks_capacity), (4, 4), "{m0:?}");
    assert_eq!((m0.forward.bricks_max_capacity, m0.inverse.bricks_max_capacity), (64, 64));
    let frames = t.run();
    let m = t.bricked.memory().unwrap();
    let steps = |k: usize| frames.iter().map(|(_, b)| b.pool_growths[k]).sum::<u32>();
    let (fs, is) = (steps(0), steps(1));
    assert!(fs >= 2 && is >= 2, "growth steps: forward {fs}, inverse {is}");
    assert_eq!(m.forward.bricks_capacity, (4u32 << fs).min(64), "{m:?}");
    assert_eq!(m.inverse.bricks_capacity, (4u32 << is).min(64), "{m:?}");
    for g in [&m.forward, &m.inverse] {
        assert!(g.bricks_peak <= g.bricks_capacity && g.bricks_capacity <= g.bricks_max_capacity, "{g:?}");
    }
    let slot = 52 * 512u64;
    assert!(m.forward.reserved_bytes >= m.forward.bricks_capacity as u64 * slot);
    assert!(
        m.forward.reserved_bytes > m0.forward.reserved_bytes && m.inverse.reserved_bytes > m0.inverse.reserved_bytes
    );
    assert!(m.forward.bricks_capacity < 64, "the session needs less than the whole grid: {m:?}");
    // A field that displaces every element needs every brick: `set_forward` grows the pool
    // to them (and releases the session's bricks first: the field replaces the state).
    let mut field = DisplacementField::at_rest(t.bricked.geometry);
    for (i, tex) in field.texels.iter_mut().enumerate() {
        tex[0] = 0.01 * h * (i % 7) as f32;
    }
    t.bricked.set_forward(&field).unwrap();
    let m = t.bricked.memory().unwrap();
    assert_eq!((m.forward.bricks_capacity, m.forward.bricks_resident), (64, 64), "{m:?}");
    assert_eq!(max_diff_h(&t.bricked.read_forward().unwrap(), &field), 0.0, "the field as given");
    common::assert_pools_sound(&t.bricked, "after set_forward");
    common::assert_clean(&ctx);
}

/// A link across a brick face to a brick that is not resident, worked by hand: a 16³ grid of
/// stiff material (amin 0.98, amax 1.02, shear 0.01; element 0 soft, amin 0.2, amax 3, so the
/// table has a second material) whose x = 7 face of brick (0, 0, 0) is pushed +0.1 h along x.
/// Only that brick is resident. Each of the 64 face elements then has its link to x = 6
/// stretched to 1.1 h and its link to x = 8, in a brick that is not resident, compressed to
/// 0.9 h (violated by 0.08 h); the face moves as one, so its links within the face keep their
/// shape, but the 8 + 8 on its y = 7 and z = 7 edges link to rest elements in bricks that are
/// not resident, sheared by 0.1 h (violated by 0.09 h): 144 links, 80 of them into bricks that
/// are not resident. The check reads the far side's material there (`source_material` in
/// tissue.glsl, in violation.comp's loop over the brick's faces): it must find all 144, as the
/// independent link check does. The same mirrored: the lower face of brick (1, 0, 0) pushed
/// back, only that brick resident.
///
/// Mutation seen to fail (`bash scripts/mutants.sh lazy-tissue-fallback-material-0`): an
/// element of a brick that is not resident takes material 0 (soft), and the 80 are missed.
#[test]
fn a_link_into_a_brick_that_is_not_resident_is_judged_by_the_far_sides_material() {
    let ctx = common::gpu();
    let dims = [16, 16, 16];
    let unit = ModelBox::unit();
    let stiff = Coefficients { amin: 0.98, amax: 1.02, shear: 0.01 };
    let mut coeff = common::uniform(dims, stiff);
    coeff.coeff[0] = Coefficients { amin: 0.2, amax: 3.0, shear: 1.0 };
    // (the pushed face's x, its push in h): the upper face of brick (0, 0, 0), whose links into
    // brick (1, 0, 0) are checked from this side's upper face; and, mirrored, the lower face of
    // brick (1, 0, 0) pushed back, whose 64 links to x = 7 in brick (0, 0, 0), not resident,
    // are checked from the lower face (its 8 + 8 edge links at y = 7 and z = 7 from upper faces
    // as before).
    for (x, push) in [(7u32, 0.1f32), (8, -0.1)] {
        let scene = bricked(common::scene(dims, vec![], 100), 8);
        let mut e = Engine::with_coefficients(ctx.clone(), scene, unit, coeff.clone(), false).unwrap();
        let g = e.geometry;
        let h = g.spacing().x;
        let mut field = DisplacementField::at_rest(g);
        for z in 0..8 {
            for y in 0..8 {
                field.texels[g.index(UVec3::new(x, y, z))][0] = push * h;
            }
        }
        e.set_forward(&field).unwrap();
        assert_eq!(e.memory().unwrap().forward.bricks_resident, 1, "face x = {x}: only its brick");
        let f = e.relax_and_invert(0).unwrap();
        let v = &f.violation;
        let ind = common::links::check(dims, unit.extent.to_array(), &field.texels, &coeff.texels(), 1e-4);
        assert_eq!(ind.over_tolerance, 144, "face x = {x}, the independent check: {ind:?}");
        assert_eq!(v.violated_links, 144, "face x = {x}, the GPU check: {v:?}");
        assert!(
            (v.max_violation_h - 0.09).abs() < 1e-4 && (ind.max_violation_h - 0.09).abs() < 1e-4,
            "face x = {x}: {v:?}"
        );
        drop(e);
    }
    common::assert_clean(&ctx);
}

/// Warm-started inversion never starts from what a slot held before its brick: a bricked grid
/// with warm starts and one Newton iteration per frame (so that the result shows where each
/// element started) grabs at one place, is reset (every brick released; the slots keep their
/// texels), and grabs at another, whose inverse bricks are handed the same slots. The bricks
/// made resident in a frame start cold (u = 0: `warm_slot` in invert.comp, the resident list
/// from `first_fresh` on), as the dense grid's elements start from its cleared image, so both
/// grids agree after every frame. In the second case the inverse pool starts at 8 slots and the
/// second place needs more than the first left, so the pool grows within that frame and a
/// second allocation step follows the first: the bricks of both start cold. The first case
/// grabs the same place with the same move twice, so that whichever slot a brick is handed
/// (the GPU's allocation order decides) holds another brick's inverse, or its own after one
/// iteration, and a warm start from it lands away from the dense grid's cold start.
/// Mutation seen to fail: every slot warm (`invert-stale-warm-start`: the first case's second
/// place 12.5 h off, in 20 of 20 runs with a busy loop beside them; the second case, which
/// grabs elsewhere the second time, caught it in 7 of 10 such runs: 0.0147 h off). Not seen:
/// only the last allocation step's bricks cold (what invert.comp did before 2026-12-21) passes
/// the growth case, where the first step's reused slots fall where one Newton step from any
/// start lands on the answer (an affine piece of the map); that part is argued (invert.comp),
/// not caught.
#[test]
fn a_reused_inverse_slot_starts_cold_not_from_its_last_brick() {
    let ctx = common::gpu();
    // (grid side, inverse pool chunk, the two places and moves in h)
    type Case = (u32, Option<u32>, [([f32; 3], [f32; 3]); 2]);
    let cases: [Case; 3] = [
        (24, None, [([0.32, 0.32, 0.32], [2.0, 1.0, 0.5]), ([0.32, 0.32, 0.32], [2.0, 1.0, 0.5])]),
        (24, None, [([0.3, 0.3, 0.3], [0.0, 0.0, 2.0]), ([0.7, 0.7, 0.7], [2.0, 0.0, 0.0])]),
        (48, Some(8), [([0.5, 0.5, 0.5], [1.0, 0.0, 0.0]), ([0.5, 0.5, 0.5], [4.0, 0.0, 0.0])]),
    ];
    for (side, chunk, places) in cases {
        let h = 1.0 / side as f32;
        let engine = |storage: Storage| {
            let mut scene = common::scene([side; 3], vec![], 400);
            scene.grid.storage = storage;
            scene.grid.brick = Some(8);
            scene.grid.pool_chunk = chunk;
            scene.grid.precision = Some(vkdeform::scene::Precision::F32);
            scene.pipeline.relax_steps = 0;
            scene.pipeline.relax_idle_max_passes = 0;
            scene.pipeline.invert_warm_start = true;
            scene.pipeline.invert_iterations = 1;
            let coeff = common::uniform([side; 3], soft());
            Engine::with_coefficients(ctx.clone(), scene, ModelBox::unit(), coeff, false).unwrap()
        };
        let (mut d, mut b) = (engine(Storage::Dense), engine(Storage::Bricked));
        let mut growths = Vec::new();
        for (k, &(at, mv)) in places.iter().enumerate() {
            let label = format!("{side}³, chunk {chunk:?}, place {k}");
            if k > 0 {
                d.reset().unwrap();
                b.reset().unwrap();
            }
            let mv = [mv[0] * h, mv[1] * h, mv[2] * h];
            for e in [&mut d, &mut b] {
                let f = e.interact(&common::grab(at, mv, false)).unwrap();
                assert_eq!(f.status, FrameStatus::Equilibrium, "{label}");
                assert_eq!(f.inverse_bricks_refused, 0, "{label}");
                growths.push(f.pool_growths[1]);
            }
            if k == 0 {
                // Every slot of the inverse pool holds a brick, so the second place's bricks are
                // all handed slots that held one.
                let m = b.memory().unwrap().inverse;
                assert_eq!(m.bricks_resident, m.bricks_capacity, "{label}: every inverse slot in use");
            }
            let (di, bi) = (d.read_inverse().unwrap(), b.read_inverse().unwrap());
            let moved = (0..di.texels.len()).map(|i| di.displacement(i).length()).fold(0.0f32, f32::max);
            assert!(moved > 0.5 * h, "{label}: the grab deformed the inverse grid ({moved})");
            let diff = max_diff_h(&di, &bi);
            assert!(diff <= 1e-4, "{label}: bricked inverse {diff} h from the dense one");
        }
        if chunk.is_some() {
            // growths: [dense A, bricked A, dense B, bricked B]
            assert!(growths[3] > 0, "{side}³: the inverse pool grew in the second place's frame: {growths:?}");
        }
    }
    common::assert_clean(&ctx);
}
