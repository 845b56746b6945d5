//! Device faults, injected (`vk::fault`, `VKDEFORM_INJECT`): out of device memory while making a
//! grid names the grid, its size and a setting that fits; a lost device ends the work with a
//! message, refuses further submissions and still shuts down without a hang or a validation
//! message. (Fence timeouts: tests/cli.rs `a_fence_timeout_ends_the_run_cleanly...`.)

mod common;

use std::process::Command;

use glam::{DVec3, UVec3};
use vkdeform::engine::Engine;
use vkdeform::scene::{Scene, Storage};
use vkdeform::vk::fault::FaultPlan;
use vkdeform::vk::{Context, ContextOptions};
use vkdeform::volume::phantom;
use vkdeform::Error;

fn gpu_with(faults: &str) -> Context {
    common::one_gpu_test_at_a_time();
    let opts = ContextOptions { validation: true, inject: FaultPlan::parse(faults).unwrap(), ..Default::default() };
    Context::new(&opts).unwrap_or_else(|e| {
        panic!("GPU tests need a Vulkan device with the validation layer: {e}\napt-get install mesa-vulkan-drivers libvulkan1 vulkan-validationlayers")
    })
}

fn head_scene(dims: u32, storage: Storage) -> Scene {
    let mut s = common::scene([dims; 3], vec![common::grab([0.5, 0.5, 0.9], [0.0, 0.0, 0.05], false)], 1000);
    s.grid.storage = storage;
    s
}

fn engine(ctx: &Context, scene: Scene) -> vkdeform::error::Result<Engine> {
    let volume = phantom::generate("head", UVec3::splat(32), DVec3::ONE).unwrap();
    Engine::with_volume(ctx.clone(), scene, volume, false)
}

#[test]
fn out_of_memory_for_a_dense_grid_names_it_and_what_would_fit() {
    let ctx = gpu_with("oom:forward grid B");
    let e = engine(&ctx, head_scene(40, Storage::Dense)).err().expect("the injected failure");
    assert!(matches!(e, Error::GridOutOfMemory { .. }), "{e:?}");
    let m = e.to_string();
    for part in [
        "out of device memory for the forward grid (40x40x40 elements, 2.9 MiB dense",
        "the allocation that failed: forward grid B (injected)",
        "a 20x20x20 grid needs 0.4 MiB",
        "--storage bricked",
    ] {
        assert!(m.contains(part), "`{part}` missing from: {m}");
    }
    let ctx2 = gpu_with("oom:inverse grid");
    let m = engine(&ctx2, head_scene(24, Storage::Dense)).err().expect("injected").to_string();
    assert!(m.contains("out of device memory for the inverse grid (24x24x24 elements, 0.2 MiB dense"), "{m}");
    assert!(m.contains("a 12x12x12 grid needs"), "{m}");
    common::assert_clean(&ctx);
    common::assert_clean(&ctx2);
}

#[test]
fn out_of_memory_for_a_brick_pool_suggests_a_smaller_budget() {
    let ctx = gpu_with("oom:forward pool A");
    let mut scene = head_scene(64, Storage::Bricked);
    scene.grid.memory_budget = Some(48.0);
    let m = engine(&ctx, scene).err().expect("injected").to_string();
    for part in ["forward grid (64x64x64 elements", "bricked, pool budget 48 MiB", "--memory-budget) below 48 MiB"] {
        assert!(m.contains(part), "`{part}` missing from: {m}");
    }
    common::assert_clean(&ctx);
}

#[test]
fn a_lost_device_stops_the_work_and_shuts_down_cleanly() {
    let ctx = gpu_with("device-lost:stage 2: chainmail");
    let mut e = engine(&ctx, head_scene(16, Storage::Dense)).unwrap();
    let it = e.scene.interactions[0].clone();
    let t0 = std::time::Instant::now();
    let err = e.interact(&it).err().expect("the injected loss");
    assert!(matches!(err, Error::DeviceLost { .. }), "{err:?}");
    assert!(err.to_string().contains("device was lost during vkQueueSubmit (injected)"), "{err}");
    // Nothing more is submitted: every later call names the earlier loss.
    let again = e.reset().err().expect("refused after the loss").to_string();
    assert!(again.contains("device was lost during an earlier call"), "{again}");
    drop(e);
    assert!(t0.elapsed().as_secs() < 30, "no hang");
    common::assert_clean(&ctx);
}

#[test]
fn the_cli_reports_faults_with_exit_code_1_and_writes_nothing() {
    let bin = env!("CARGO_BIN_EXE_vkdeform");
    let out = std::env::temp_dir().join(format!("vkdeform-faults-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    for (inject, want, code) in [
        ("oom:forward grid A", "out of device memory for the forward grid (32x32x32 elements", 1),
        ("device-lost:stage 2: chainmail", "the Vulkan device was lost during vkQueueSubmit (injected)", 1),
        ("explode:now", "VKDEFORM_INJECT: `explode:now` is not oom:TEXT or device-lost:TEXT", 2),
    ] {
        let o = Command::new(bin)
            .args(["demo", "--grid", "32", "--size", "64", "--out"])
            .arg(&out)
            .env("VKDEFORM_VALIDATION", "1")
            .env("VKDEFORM_INJECT", inject)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(code), "{inject}: {stderr}");
        assert!(stderr.contains(want), "{inject}: {stderr}");
        assert!(!out.join("after.png").exists() && !out.join("before.png").exists(), "{inject}: nothing written");
    }
}
