//! Host-side cost of recording command buffers (criterion, `iter_custom`): per frame of the
//! demo's first drag (stages 1 to 4: every batch of the pass loops, the checks, inversion) and
//! per render. The time measured is the host's between vkBeginCommandBuffer and
//! vkEndCommandBuffer (`Context::recording_time`), not the GPU's work or the waits. Needs a
//! Vulkan device (lavapipe will do); validation is off so that its cost is not counted.

use std::time::Duration;

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use vkdeform::bench::profile::ProfileBench;
use vkdeform::vk::{Context, ContextOptions};

fn bench(c: &mut Criterion) {
    let ctx = Context::new(&ContextOptions { validation: false, ..Default::default() })
        .expect("a Vulkan device: apt-get install mesa-vulkan-drivers libvulkan1");
    let mut group = c.benchmark_group("host_recording");
    group.sample_size(10);
    for grid in [16u32, 32] {
        let b = ProfileBench { grid, width: 64, height: 64, ..Default::default() };
        let mut engine = b.engine(&ctx).unwrap();
        engine.set_verify(false);
        let drag = engine.scene.interactions[0].clone();
        let camera = engine.scene.camera;
        let settings = engine.scene.render.settings();
        engine.prepare_render(settings.slab).unwrap();
        group.bench_with_input(BenchmarkId::new("deformation_frame", grid), &grid, |bch, _| {
            bch.iter_custom(|iters| {
                let mut spent = Duration::ZERO;
                for _ in 0..iters {
                    engine.reset().unwrap();
                    let t0 = ctx.recording_time();
                    engine.interact(&drag).unwrap();
                    spent += ctx.recording_time() - t0;
                }
                spent
            })
        });
        group.bench_with_input(BenchmarkId::new("render", grid), &grid, |bch, _| {
            bch.iter_custom(|iters| {
                let t0 = ctx.recording_time();
                for _ in 0..iters {
                    engine.render(&camera, &settings).unwrap();
                }
                ctx.recording_time() - t0
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
