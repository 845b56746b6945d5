//! Red-black against Jacobi and block relaxation over a session: the 24 grabs on the head phantom's
//! face (nose, both cheeks, forehead, each pushed 0.02 along -y and pulled back; 32³ grid,
//! `ct-head` preset), then idle relaxation until it settles. Per schedule and relax_epsilon:
//! frames that ended with a link over 1e-4 h, the largest violation, relaxation passes over the
//! 24 frames, idle passes to settle, and the final image against the Jacobi (old) schedule's
//! and the red-black (default) one's.
//! Runs on the GPU (the CPU references agree pass for pass; tests/session_gpu.rs).
//!
//! cargo run --release --example relax_schedules

use vkdeform::bench::soak::Soak;
use vkdeform::demo::{self, DemoOptions};
use vkdeform::engine::{Engine, VIOLATION_TOL_H};
use vkdeform::reference::relax::RelaxSchedule;
use vkdeform::render::png::RgbaImage;
use vkdeform::vk::{Context, ContextOptions};

struct Row {
    name: String,
    frames_over: u32,
    links_over_max: u32,
    worst_h: f32,
    relax_passes: u64,
    relax_processed: u64,
    relax_ms: f64,
    idle_passes: u32,
    idle_settled: bool,
    idle_worst_h: f32,
    image: RgbaImage,
}

fn run(ctx: &Context, schedule: RelaxSchedule, epsilon: f32) -> Row {
    let o = DemoOptions { grid: 32, width: 256, height: 256, progress: false, ..Default::default() };
    let mut scene = demo::scene_for(&o);
    scene.interactions.clear();
    scene.pipeline.relax_schedule = schedule;
    scene.pipeline.relax_epsilon = epsilon;
    scene.pipeline.relax_idle_max_passes = 20_000;
    let volume = scene.load_volume().expect("phantom");
    let mut e = Engine::with_volume(ctx.clone(), scene, volume, false).expect("engine");
    let (mut frames_over, mut links_over_max, mut worst, mut passes) = (0, 0, 0.0f32, 0u64);
    let (mut processed, mut ms) = (0u64, 0.0f64);
    for i in 0..24 {
        let f = e.interact(&Soak::grab(i)).expect("frame");
        let v = f.violation.violated_links.max(f.chainmail_violation.violated_links);
        if v > 0 {
            frames_over += 1;
        }
        links_over_max = links_over_max.max(v);
        worst = worst.max(f.violation.max_violation_h).max(f.chainmail_violation.max_violation_h);
        passes += f.relax.passes as u64;
        processed += f.relax_processed;
        ms += f.relax_gpu_ms;
    }
    let idle = e.idle_relaxation().expect("idle");
    let settings = e.scene.render.settings();
    let camera = e.scene.camera;
    let (image, _) = e.render(&camera, &settings).expect("render");
    Row {
        name: format!("{schedule:?}, relax_epsilon {epsilon:e}"),
        frames_over,
        links_over_max,
        worst_h: worst,
        relax_passes: passes,
        relax_processed: processed,
        relax_ms: ms,
        idle_passes: idle.relax.passes,
        idle_settled: idle.relax.converged,
        idle_worst_h: idle.violation.max_violation_h,
        image,
    }
}

/// Mean and largest absolute difference of the 8-bit RGB images, and the pixels that differ by
/// more than 2/255 in any channel.
fn image_diff(a: &RgbaImage, b: &RgbaImage) -> (f64, u8, usize) {
    let (x, y) = (a.to_rgb8(), b.to_rgb8());
    let d: Vec<u8> = x.iter().zip(&y).map(|(&p, &q)| p.abs_diff(q)).collect();
    let mean = d.iter().map(|&v| v as f64).sum::<f64>() / d.len() as f64;
    let over = d.chunks(3).filter(|p| p.iter().any(|&c| c > 2)).count();
    (mean, d.iter().copied().max().unwrap_or(0), over)
}

fn main() {
    let ctx = Context::new(&ContextOptions::default()).expect("a Vulkan device");
    println!("device: {}", ctx.info().name);
    let rows = [
        run(&ctx, RelaxSchedule::Jacobi, 1e-4),
        run(&ctx, RelaxSchedule::RedBlack, 1e-4),
        run(&ctx, RelaxSchedule::RedBlack, 1e-5),
        run(&ctx, RelaxSchedule::Block, 1e-5),
    ];
    println!(
        "| schedule | frames with a link over {VIOLATION_TOL_H:e} h (of 24) | most links over, one frame | largest violation (h) | relaxation passes, 24 frames | elements processed | relaxation GPU ms | idle passes (settled) | after idle (h) | image vs Jacobi: mean / max / pixels > 2 | vs red-black 1e-5 |"
    );
    println!("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- | --- |");
    for r in &rows {
        let (mean, max, over) = image_diff(&r.image, &rows[0].image);
        let (rmean, rmax, rover) = image_diff(&r.image, &rows[2].image);
        println!(
            "| {} | {} | {} | {:.3e} | {} | {} | {:.0} | {} ({}) | {:.3e} | {mean:.3} / {max} / {over} | {rmean:.3} / {rmax} / {rover} |",
            r.name,
            r.frames_over,
            r.links_over_max,
            r.worst_h,
            r.relax_passes,
            r.relax_processed,
            r.relax_ms,
            r.idle_passes,
            if r.idle_settled { "yes" } else { "no" },
            r.idle_worst_h,
        );
    }
}
