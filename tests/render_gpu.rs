//! Rendering, pre-integration and the drag's collision pick, against CPU references, with
//! numbers: the identity inverse against the undeformed path, PSNR against a CPU ray march, pick
//! depths.

mod common;

use glam::{DVec3, UVec3, Vec2, Vec3};
use vkdeform::engine::{Engine, FrameKind};
use vkdeform::reference::{preintegrate, raymarch};
use vkdeform::render::png::RgbaImage;
use vkdeform::render::Camera;
use vkdeform::scene::{Interaction, Scene, TransferFunctionSpec};
use vkdeform::stages::render::{InverseFilter, RenderMode, RenderSettings, PREINT_TABLE, TF_TABLE};
use vkdeform::volume::{phantom, Volume};

const SIZE: u32 = 96;

fn head() -> Volume {
    phantom::generate("head", UVec3::splat(48), DVec3::ONE).unwrap()
}

fn scene(interactions: Vec<Interaction>) -> Scene {
    let mut s = common::scene([12, 12, 12], interactions, 1000);
    s.materials = vec![];
    s.transfer_function = TransferFunctionSpec { preset: Some("ct-head".into()), points: None };
    s.render.width = SIZE;
    s.render.height = SIZE;
    s.render.slab = 1.0 / 128.0;
    s
}

fn settings(mode: RenderMode, deform: bool, illumination: bool) -> RenderSettings {
    RenderSettings {
        width: SIZE,
        height: SIZE,
        slab: 1.0 / 128.0,
        illumination,
        mode,
        inverse_filter: InverseFilter::Hardware,
        deform,
        skip: true,
    }
}

fn cpu_render(engine: &Engine, volume: &Volume, deformed: bool, illumination: bool) -> RgbaImage {
    let tf_table = engine.tf.table(TF_TABLE);
    let preint = preintegrate::table(&tf_table, PREINT_TABLE, 1.0 / 128.0);
    let inverse = engine.read_inverse().unwrap();
    let s = raymarch::Scene {
        volume: &volume.data,
        volume_dims: volume.dims,
        box_extent: engine.geometry.model_box.extent,
        inverse: deformed.then_some(&inverse),
        tf_domain: engine.tf.domain(),
        tf_table: &tf_table,
        preint: &preint,
        preint_n: PREINT_TABLE,
        slab: 1.0 / 128.0,
        illumination,
    };
    raymarch::render(&s, &Camera::default().view(engine.geometry.model_box.extent, SIZE, SIZE))
}

#[test]
fn an_identity_inverse_grid_renders_as_the_undeformed_path() {
    let ctx = common::gpu();
    let mut engine = Engine::with_volume(ctx.clone(), scene(vec![]), head(), false).unwrap();
    let cam = Camera::default();
    for mode in [RenderMode::Slices, RenderMode::Raycast] {
        for illumination in [false, true] {
            for filter in [InverseFilter::Hardware, InverseFilter::Manual] {
                let mut deformed = settings(mode, true, illumination);
                deformed.inverse_filter = filter;
                let (a, _) = engine.render(&cam, &deformed).unwrap();
                let (b, _) = engine.render(&cam, &settings(mode, false, illumination)).unwrap();
                // Bit-identical on lavapipe (y + 0 is exact); the deformed variant is another
                // shader, which a compiler may fuse or reorder otherwise: one 8-bit level.
                let worst = a.max_channel_diff(&b);
                assert!(worst <= 1.0 / 255.0, "{mode:?} illumination={illumination} {filter:?}: {worst}");
                assert!(a.coverage() > 0.2, "the head fills the view: {}", a.coverage());
            }
        }
    }
    common::assert_clean(&ctx);
}

#[test]
fn the_pre_integration_table_matches_the_cpu() {
    let ctx = common::gpu();
    let mut engine = Engine::with_volume(ctx.clone(), scene(vec![]), head(), false).unwrap();
    engine.prepare_render(1.0 / 128.0).unwrap();
    let gpu = engine.renderer().read_table(&ctx).unwrap();
    let cpu = preintegrate::table(&engine.tf.table(TF_TABLE), PREINT_TABLE, 1.0 / 128.0);
    let worst = gpu.iter().zip(&cpu).flat_map(|(a, b)| (0..4).map(move |c| (a[c] - b[c]).abs())).fold(0.0f32, f32::max);
    assert!(worst < 1e-4, "largest difference {worst}");
    assert!(cpu.iter().any(|e| e[3] > 0.5), "dense entries exist");
    common::assert_clean(&ctx);
}

#[test]
fn renders_match_a_cpu_ray_march_of_the_same_tf() {
    let ctx = common::gpu();
    let volume = head();
    let grab = vec![common::grab([0.5, 0.9, 0.5], [0.08, -0.05, 0.0], false)];
    let mut s = scene(grab);
    s.pipeline.relax_steps = 5;
    let mut engine = Engine::with_volume(ctx.clone(), s, volume.clone(), false).unwrap();
    let cam = Camera::default();
    for illumination in [false, true] {
        let cpu = cpu_render(&engine, &volume, false, illumination);
        let (rc, _) = engine.render(&cam, &settings(RenderMode::Raycast, false, illumination)).unwrap();
        let (sl, _) = engine.render(&cam, &settings(RenderMode::Slices, false, illumination)).unwrap();
        // The GPU ray caster runs the CPU reference's algorithm: only filtering precision differs.
        let p = rc.psnr(&cpu);
        eprintln!("illumination={illumination}: raycast vs CPU {p:.1} dB, slices vs CPU {:.1} dB", sl.psnr(&cpu));
        assert!(p >= 60.0, "raycast vs CPU ray march, illumination={illumination}: PSNR {p:.1} dB");
        // Slices sample on planes, not along rays: a different but close estimate.
        let p = sl.psnr(&cpu);
        assert!(p >= 45.0, "slices vs CPU ray march, illumination={illumination}: PSNR {p:.1} dB");
    }
    // After a grab the deformed renders match the deformed CPU ray march just as well.
    engine.run_scene().unwrap();
    let cpu = cpu_render(&engine, &volume, true, false);
    let (rc, _) = engine.render(&cam, &settings(RenderMode::Raycast, true, false)).unwrap();
    let p = rc.psnr(&cpu);
    eprintln!("deformed: raycast vs CPU {p:.1} dB");
    assert!(p >= 60.0, "deformed raycast vs CPU: PSNR {p:.1} dB");
    let (undeformed, _) = engine.render(&cam, &settings(RenderMode::Raycast, false, false)).unwrap();
    assert!(rc.psnr(&undeformed) < 35.0, "the grab changed the image");
    common::assert_clean(&ctx);
}

#[test]
fn a_drag_hits_the_skin_at_the_expected_depth() {
    let ctx = common::gpu();
    let volume = head();
    let from = Vec2::new(SIZE as f32 * 0.5, SIZE as f32 * 0.53);
    let to = from + Vec2::new(SIZE as f32 * 0.06, 0.0);
    let mut engine = Engine::with_volume(
        ctx.clone(),
        scene(vec![Interaction::Drag { from: from.to_array(), to: to.to_array(), hold: false }]),
        volume.clone(),
        false,
    )
    .unwrap();
    let view = Camera::default().view(engine.geometry.model_box.extent, SIZE, SIZE);
    let step = 1.0 / 256.0;
    // Expected: where the ray first enters tissue the TF can see, i.e. where the smoothed
    // phantom rises above -600 HU: found by bisection on the CPU volume along the same ray.
    let (o, d) = view.ray(from);
    let seen = |t: f32| vkdeform::reference::sample::linear_3d(&volume.data, volume.dims, o + d * t) > -600.0;
    let (t0, t1) = raymarch::box_hit(o, d, Vec3::ONE).unwrap();
    let mut t = t0;
    while !seen(t) && t < t1 {
        t += 1e-3;
    }
    let (mut lo, mut hi) = (t - 1e-3, t);
    for _ in 0..30 {
        let m = 0.5 * (lo + hi);
        if seen(m) {
            hi = m
        } else {
            lo = m
        }
    }
    let f = engine.run_scene().unwrap().remove(0);
    assert_eq!(f.kind, FrameKind::Drag);
    let p = f.pick.unwrap();
    assert!(p.hit, "the centre of the face is tissue");
    assert!((p.t - hi).abs() <= step, "hit at {} but the skin begins at {hi}", p.t);
    let hit = Vec3::from_array(p.deformed);
    assert!(hit.y > 0.9, "the nose is at the front (+y): {hit}");
    // Undeformed: the tissue rests where it is seen; the grab moved the nose by the drag.
    assert!((Vec3::from_array(p.rest) - hit).length() < 1e-6);
    let mv = Vec3::from_array(f.mv);
    let expected = view.at_depth(to, hit) - hit;
    assert!((mv - expected).length() < 1e-5 && mv.length() > 0.03, "move {mv} vs {expected}");
    assert!(f.chainmail.moved_total > 0);
    common::assert_clean(&ctx);
}

#[test]
fn the_gpu_pick_matches_the_cpu_on_a_deformed_volume_and_misses_are_reported() {
    let ctx = common::gpu();
    let volume = head();
    let grab = vec![common::grab([0.5, 0.9, 0.5], [0.1, -0.06, 0.02], false)];
    let mut engine = Engine::with_volume(ctx.clone(), scene(grab), volume.clone(), false).unwrap();
    engine.run_scene().unwrap();
    let inverse = engine.read_inverse().unwrap();
    let tf_table = engine.tf.table(TF_TABLE);
    let s = raymarch::Scene {
        volume: &volume.data,
        volume_dims: volume.dims,
        box_extent: Vec3::ONE,
        inverse: Some(&inverse),
        tf_domain: engine.tf.domain(),
        tf_table: &tf_table,
        preint: &[],
        preint_n: 0,
        slab: 1.0 / 128.0,
        illumination: false,
    };
    let settings = settings(RenderMode::Slices, true, false);
    let view = Camera::default().view(Vec3::ONE, SIZE, SIZE);
    let mut hits = 0;
    for &(x, y) in &[(0.5, 0.5), (0.45, 0.55), (0.6, 0.4), (0.3, 0.6), (0.5, 0.3)] {
        let px = Vec2::new(x * SIZE as f32, y * SIZE as f32);
        let (gpu, _) = engine.pick(&view, &settings, px).unwrap();
        let cpu = raymarch::pick(&s, &view, px, settings.slab * 0.5);
        match (gpu, cpu) {
            (Some(g), Some(c)) => {
                hits += 1;
                assert!((g.t - c.t).abs() <= settings.slab * 0.5 + 1e-5, "{px}: {} vs {}", g.t, c.t);
                assert!((g.rest - c.rest).length() < 2e-3, "{px}: {} vs {}", g.rest, c.rest);
            }
            (None, None) => {}
            (g, c) => panic!("{px}: GPU {g:?} vs CPU {c:?}"),
        }
    }
    assert!(hits >= 4);
    // A corner of the viewport sees only air: "no collision", and nothing moves.
    let f = engine.drag(Vec2::new(1.0, 1.0), Vec2::new(20.0, 1.0), false).unwrap();
    let p = f.pick.unwrap();
    assert!(!p.hit);
    assert_eq!(f.chainmail.passes, 0);
    assert_eq!(f.chainmail.moved_total, 0);
    common::assert_clean(&ctx);
}

#[test]
fn the_cranium_ct_renders_and_a_drag_changes_it() {
    let Some(volume) = common::cranium() else { return };
    let ctx = common::gpu();
    assert_eq!(volume.dims, UVec3::new(256, 256, 108));
    let drag = Interaction::Drag { from: [48.0, 51.0], to: [56.0, 51.0], hold: false };
    let mut s = scene(vec![drag]);
    s.grid.dims = [24, 24, 24];
    let mut engine = Engine::with_volume(ctx.clone(), s, volume, false).unwrap();
    let cam = Camera::default();
    let st = settings(RenderMode::Raycast, true, true);
    let (before, _) = engine.render(&cam, &st).unwrap();
    assert!(before.coverage() > 0.3, "not blank: {}", before.coverage());
    let f = engine.run_scene().unwrap().remove(0);
    assert!(f.pick.as_ref().unwrap().hit, "the drag hit the face");
    assert!(f.chainmail.moved_total > 0);
    let (after, _) = engine.render(&cam, &st).unwrap();
    let p = after.psnr(&before);
    eprintln!("Cranium: coverage {:.2}, before vs after {p:.1} dB", before.coverage());
    assert!(p < 40.0, "the drag changed the render: PSNR {p:.1} dB");
    common::assert_clean(&ctx);
}

#[test]
fn the_deformed_volume_resampled_for_export_matches_the_cpu() {
    let ctx = common::gpu();
    let volume = head();
    let grab = vec![common::grab([0.5, 0.9, 0.5], [0.1, -0.06, 0.02], false)];
    let mut engine = Engine::with_volume(ctx.clone(), scene(grab), volume.clone(), false).unwrap();
    engine.run_scene().unwrap();
    let gpu = engine.resample_deformed().unwrap();
    let inverse = engine.read_inverse().unwrap();
    let s = raymarch::Scene {
        volume: &volume.data,
        volume_dims: volume.dims,
        box_extent: Vec3::ONE,
        inverse: Some(&inverse),
        tf_domain: engine.tf.domain(),
        tf_table: &[],
        preint: &[],
        preint_n: 0,
        slab: 1.0 / 128.0,
        illumination: false,
    };
    let n = volume.dims;
    let mut worst = 0.0f32;
    let mut changed = 0;
    for (i, &g) in gpu.iter().enumerate() {
        let v = UVec3::new(i as u32 % n.x, (i as u32 / n.x) % n.y, i as u32 / (n.x * n.y));
        let y = (v.as_vec3() + 0.5) / n.as_vec3();
        worst = worst.max((g - s.intensity(y)).abs());
        changed += usize::from((g - volume.data[i]).abs() > 1.0);
    }
    // Intensities span -1000..1000 HU; the GPU filters a 16-bit texture.
    assert!(worst < 0.5, "largest difference {worst} HU");
    assert!(changed > 100, "the grab moved tissue: {changed} voxels changed");
    common::assert_clean(&ctx);
}

/// The renders and the pick keep their descriptor sets while what they bind stays the same
/// (issue 19: no pool and set per frame), and make new ones when it changes: a renderer driven
/// with a second engine's volume and inverse grid renders that engine's image, not a stale one.
/// (Mutation seen, scripts/mutants/set-cache-never-invalidated.patch: a cache that always reuses
/// its set renders the engine at rest through the dragged engine's grid, a channel 0.9995 off
/// its own render, 19.2 dB.)
#[test]
fn renders_and_picks_reuse_their_descriptor_sets_until_what_they_bind_changes() {
    let ctx = common::gpu();
    let drag = Interaction::Drag { from: [48.0, 51.0], to: [60.0, 51.0], hold: false };
    let mut moved = Engine::with_volume(ctx.clone(), scene(vec![drag.clone()]), head(), false).unwrap();
    let cam = Camera::default();
    let slices = settings(RenderMode::Slices, true, true);
    let (first, _) = moved.render(&cam, &slices).unwrap();
    for it in moved.scene.interactions.clone() {
        moved.interact(&it).unwrap();
    }
    let (a, _) = moved.render(&cam, &slices).unwrap();
    let (b, _) = moved.render(&cam, &slices).unwrap();
    assert!(first.max_channel_diff(&a) > 0.05, "the drag changed nothing on screen");
    assert!(a.max_channel_diff(&b) <= 1.0 / 255.0, "the same frame twice differs by {}", a.max_channel_diff(&b));
    let raycast = settings(RenderMode::Raycast, true, true);
    moved.render(&cam, &raycast).unwrap();
    moved.render(&cam, &raycast).unwrap();
    // Three slice renders, two ray-cast ones, one pick (the drag's): one set each.
    assert_eq!(moved.renderer().descriptor_sets_made(), [1, 1, 1]);

    // One renderer, two engines' resources in turn: a new set at each change, and each image is
    // that engine's own.
    let mut rest = Engine::with_volume(ctx.clone(), scene(vec![]), head(), false).unwrap();
    let (rest_own, _) = rest.render(&cam, &slices).unwrap();
    let mut r = vkdeform::stages::render::Renderer::new(&ctx, &moved.tf, &moved.inverse).unwrap();
    let view = cam.view(moved.geometry.model_box.extent, SIZE, SIZE);
    let (m1, _) = r.render(&ctx, &moved.volume_image, &moved.inverse, &view, &slices).unwrap();
    let (r1, _) = r.render(&ctx, &rest.volume_image, &rest.inverse, &view, &slices).unwrap();
    let (m2, _) = r.render(&ctx, &moved.volume_image, &moved.inverse, &view, &slices).unwrap();
    for (got, want, what) in
        [(&m1, &a, "the dragged engine"), (&r1, &rest_own, "the engine at rest"), (&m2, &a, "the dragged engine again")]
    {
        let d = got.max_channel_diff(want);
        assert!(d <= 1.0 / 255.0, "{what}: {d} from its own render ({:.1} dB)", got.psnr(want));
    }
    assert_eq!(r.descriptor_sets_made(), [3, 0, 0]);
    drop(r);
    drop(rest);
    common::assert_clean(&ctx);
}
