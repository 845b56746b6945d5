//! The most restricted mode (`ContextOptions::restricted`, `VKDEFORM_RESTRICTED=1`): what an
//! embedded GPU that offers only what Vulkan requires gets. On lavapipe it forces the paths such
//! a device takes: the Vulkan 1.1 path (a 1.1 instance, vkCmdPipelineBarrier, render-pass
//! objects, no optional feature), a 2x4x8 workgroup, the renderer's manual trilinear for RGBA32F (treated as not
//! linearly filterable), f16 inverse grids by default, 8³ bricks and a small budget. The results
//! must match the default mode's: the deformation within the twins' bound (bit for bit on
//! lavapipe: the parallel rule does not depend on the workgroup's shape), the inverse within
//! f16's rounding, renders within 1/255.

mod common;

use glam::{DVec3, UVec3, Vec2};
use vkdeform::device_settings::DeviceSettings;
use vkdeform::engine::{max_diff_h, Engine};
use vkdeform::grid::ModelBox;
use vkdeform::render::Camera;
use vkdeform::scene::{Precision, Scene, Storage, TransferFunctionSpec};
use vkdeform::stages::render::InverseFilter;
use vkdeform::vk::{ApiPath, Context, ContextOptions, RESTRICTED_WORKGROUP};
use vkdeform::volume::phantom;

fn restricted_gpu() -> Context {
    common::one_gpu_test_at_a_time();
    let opts = ContextOptions { validation: true, restricted: true, ..Default::default() };
    let ctx = Context::new(&opts).unwrap_or_else(|e| {
        panic!("GPU tests need a Vulkan device with the validation layer: {e}\napt-get install mesa-vulkan-drivers libvulkan1 vulkan-validationlayers")
    });
    assert!(ctx.validation_enabled() && ctx.restricted());
    ctx
}

/// The default mode, even when the suite runs restricted (VKDEFORM_RESTRICTED=1).
fn normal_gpu() -> Context {
    common::one_gpu_test_at_a_time();
    let ctx = Context::new(&ContextOptions { validation: true, restricted: false, ..Default::default() })
        .unwrap_or_else(|e| panic!("GPU tests need a Vulkan device with the validation layer: {e}"));
    assert!(ctx.validation_enabled() && !ctx.restricted());
    ctx
}

fn head_scene(storage: Storage, precision: Option<Precision>) -> Scene {
    let mut s = common::scene([16, 16, 16], vec![], 1000);
    s.materials = vec![];
    s.transfer_function = TransferFunctionSpec { preset: Some("ct-head".into()), points: None };
    s.render.width = 64;
    s.render.height = 64;
    s.render.slab = 1.0 / 96.0;
    s.render.inverse_filter = InverseFilter::Hardware;
    s.pipeline.relax_steps = 5;
    s.grid.storage = storage;
    s.grid.precision = precision;
    s
}

#[test]
fn restricted_mode_chooses_the_embedded_settings() {
    let ctx = restricted_gpu();
    assert_eq!(ctx.workgroup(), RESTRICTED_WORKGROUP);
    assert_eq!(ctx.block_workgroup(), vkdeform::vk::RESTRICTED_BLOCK_WORKGROUP);
    assert_eq!(ctx.z_run(), 1, "restricted mode: one element per invocation, as on a GPU");
    assert!(!ctx.info().rgba32f_linear_filter, "restricted: RGBA32F is not linearly filterable");
    // The Vulkan 1.1 path on a 1.1 instance: validation checks every call against 1.1.
    assert_eq!(ctx.api_path(), ApiPath::Vulkan11);
    assert_eq!(normal_gpu().api_path(), ApiPath::Vulkan13, "lavapipe offers 1.3 outside restricted mode");
    let s = DeviceSettings::for_context(&ctx);
    assert_eq!(s.api_path, ApiPath::Vulkan11);
    assert_eq!(s.class, "restricted (forced)");
    assert_eq!(s.inverse_precision, Precision::F16);
    assert_eq!(s.brick, 8);
    assert!(s.memory_budget_mib <= 64.0);
    // A scene that leaves them open gets them; one that sets them keeps its own.
    let mut open = head_scene(Storage::Auto, None);
    s.apply(&mut open);
    assert_eq!(open.grid.precision, Some(Precision::F16));
    assert_eq!(open.grid.memory_budget, Some(s.memory_budget_mib));
    let mut set = head_scene(Storage::Auto, Some(Precision::F32));
    set.grid.memory_budget = Some(200.0);
    s.apply(&mut set);
    assert_eq!((set.grid.precision, set.grid.memory_budget), (Some(Precision::F32), Some(200.0)));
    common::assert_clean(&ctx);
}

#[test]
fn chainmail_relaxation_and_inversion_do_not_depend_on_the_workgroup_shape() {
    let normal = normal_gpu();
    let restricted = restricted_gpu();
    assert_ne!(normal.workgroup(), restricted.workgroup());
    let dims = [18, 14, 11];
    let grabs = vec![
        common::grab([0.5, 0.5, 0.5], [0.12, 0.03, 0.0], false),
        common::grab([0.3, 0.6, 0.4], [-0.05, 0.08, 0.06], false),
    ];
    for storage in [Storage::Dense, Storage::Bricked] {
        let run = |ctx: &Context| {
            let mut s = common::scene(dims, grabs.clone(), 1000);
            s.pipeline.relax_steps = 5;
            s.grid.storage = storage;
            s.grid.brick = Some(8);
            s.grid.precision = Some(Precision::F32);
            s.grid.memory_budget = Some(64.0);
            let coeff = common::random_coefficients(dims, 77);
            let mut e = Engine::with_coefficients(ctx.clone(), s, ModelBox::unit(), coeff, true).unwrap();
            let frames = e.run_scene().unwrap();
            for f in &frames {
                let v = f.verification.as_ref().unwrap();
                assert!(v.forward_max_diff_h < 1e-5 && v.inverse_max_diff_h < 1e-5, "{storage:?}: GPU vs CPU");
            }
            (frames, e.read_forward().unwrap(), e.read_inverse().unwrap())
        };
        let (fa, fwd_a, inv_a) = run(&normal);
        let (fb, fwd_b, inv_b) = run(&restricted);
        for (a, b) in fa.iter().zip(&fb) {
            // Equal on lavapipe; other shader variants may round otherwise (tests/common).
            let l = format!("{storage:?}");
            common::assert_passes_close(a.chainmail.passes, b.chainmail.passes, &l);
            common::assert_moves_close(a.chainmail.moved_total, b.chainmail.moved_total, &l);
            common::assert_moves_close(a.relax.moved_total, b.relax.moved_total, &l);
            common::assert_counts_close(a.violation.violated_links, b.violation.violated_links, &l);
            common::assert_counts_close(a.inverse.not_converged, b.inverse.not_converged, &l);
            assert!((a.inverse.max_residual_h - b.inverse.max_residual_h).abs() as f64 <= common::TWIN_TOL_H, "{l}");
        }
        // Bit for bit on lavapipe.
        let (df, di) = (max_diff_h(&fwd_a, &fwd_b), max_diff_h(&inv_a, &inv_b));
        assert!(df <= common::TWIN_TOL_H, "{storage:?}: forward grids {df} h apart");
        assert!(di <= common::TWIN_TOL_H, "{storage:?}: inverse grids {di} h apart");
    }
    common::assert_clean(&normal);
    common::assert_clean(&restricted);
}

#[test]
fn restricted_renders_match_the_default_mode() {
    let normal = normal_gpu();
    let restricted = restricted_gpu();
    let volume = phantom::generate("head", UVec3::splat(40), DVec3::ONE).unwrap();
    let cam = Camera::default();
    let mut renders = Vec::new();
    // Default mode f32 with the sampler; restricted f32 (manual trilinear, RGBA32F "not
    // filterable") and restricted's own default f16 (the sampler, RGBA16F filters).
    for (ctx, precision) in [(&normal, Some(Precision::F32)), (&restricted, Some(Precision::F32)), (&restricted, None)]
    {
        let mut e =
            Engine::with_volume(ctx.clone(), head_scene(Storage::Auto, precision), volume.clone(), false).unwrap();
        let f = e.drag(Vec2::new(32.0, 30.0), Vec2::new(40.0, 26.0), false).unwrap();
        assert!(f.pick.as_ref().unwrap().hit && f.chainmail.moved_total > 0);
        let settings = e.scene.render.settings();
        let (img, _) = e.render(&cam, &settings).unwrap();
        renders.push((img, e.inverse.is_half(), e.renderer().uses_manual_filter(&settings, &e.inverse)));
    }
    assert!(!renders[0].1 && !renders[1].1 && renders[2].1, "f32, f32, f16 inverse grids");
    assert!(!renders[0].2 && renders[1].2 && !renders[2].2, "sampler, manual, sampler");
    let worst = |a: &vkdeform::render::png::RgbaImage, b: &vkdeform::render::png::RgbaImage| {
        a.pixels
            .iter()
            .zip(&b.pixels)
            .flat_map(|(p, q)| (0..3).map(move |c| (p[c] - q[c]).abs()))
            .fold(0.0f32, f32::max)
    };
    let (m, h) = (worst(&renders[0].0, &renders[1].0), worst(&renders[0].0, &renders[2].0));
    eprintln!("manual vs sampler: {m:.2e}; f16 vs f32: {h:.2e} (largest channel difference)");
    assert!(m <= 1.0 / 255.0, "manual trilinear vs the sampler: {m}");
    assert!(renders[0].0.psnr(&renders[2].0) >= 45.0, "f16 inverse vs f32: {:.1} dB", renders[0].0.psnr(&renders[2].0));
    assert!(renders[0].0.coverage() > 0.2);
    common::assert_clean(&normal);
    common::assert_clean(&restricted);
}

#[test]
fn a_bad_workgroup_is_refused_naming_the_setting() {
    common::one_gpu_test_at_a_time();
    let opts = ContextOptions { validation: true, workgroup: Some([16, 2, 2]), ..Default::default() };
    let err = Context::new(&opts).err().expect("a 16-wide workgroup is refused");
    assert!(format!("{err}").contains("--workgroup"), "{err}");
}
