//! The `vkdeform` command line.

#![forbid(unsafe_code)]

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

use vkdeform::engine::{Engine, FrameKind, FrameReport, FrameStatus, MemoryReport};
use vkdeform::scene::{Scene, Storage};
use vkdeform::stages::render::RenderMode;
use vkdeform::vk::{self, Context, ContextOptions};

#[derive(Parser)]
#[command(name = "vkdeform", version, about = "Direct GPU volume deformation (3D ChainMail) in Vulkan")]
struct Cli {
    /// Device to use: its index in `vkdeform info` or part of its name.
    #[arg(long, global = true)]
    device: Option<String>,
    /// Enable the Khronos validation layer with synchronization validation (also VKDEFORM_VALIDATION=1).
    #[arg(long, global = true)]
    validation: bool,
    /// MiB for the bricked grids' pools (overrides the scenes' grid.memory_budget).
    #[arg(long, global = true)]
    memory_budget: Option<f64>,
    /// Grid storage: dense, bricked or auto (overrides the scenes' grid.storage).
    #[arg(long, global = true)]
    storage: Option<String>,
    /// Act as the most restricted device Vulkan allows (only required format features, an
    /// unusual workgroup shape, f16 inverse grids, 8³ bricks, a small budget); also
    /// VKDEFORM_RESTRICTED=1.
    #[arg(long, global = true)]
    restricted: bool,
    /// Workgroup shape of the grid kernels, e.g. 8x4x2 (64 invocations, sides of at most 8;
    /// default: chosen from the device).
    #[arg(long, global = true)]
    workgroup: Option<String>,
    /// Longest wait for one GPU submission, in seconds (default 120). A timeout ends the run
    /// with an error: the device may still be busy, so nothing more is submitted.
    #[arg(long, global = true, value_name = "SECONDS")]
    fence_timeout: Option<f64>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// The main job: scripted drags on the head phantom (or a CT) through the whole pipeline;
    /// writes before.png, after.png and side_by_side.png and prints GPU times and accuracy.
    Demo {
        /// A CT volume (NIfTI .nii/.nii.gz, MetaImage .mha/.mhd, NRRD .nrrd/.nhdr) instead of the phantom.
        #[arg(long)]
        volume: Option<PathBuf>,
        /// Output folder.
        #[arg(long, default_value = "out/demo")]
        out: PathBuf,
        /// Deformation-grid elements per axis.
        #[arg(long, default_value_t = 32)]
        grid: u32,
        /// Phantom voxels per axis.
        #[arg(long, default_value_t = 128)]
        phantom_size: u32,
        /// Viewport width and height in pixels.
        #[arg(long, default_value_t = 512)]
        size: u32,
        /// Switch off gradient illumination (computed on the fly on the deformed volume).
        #[arg(long)]
        no_illumination: bool,
        /// slices (pre-integrated, the paper's) or raycast.
        #[arg(long, default_value = "slices")]
        mode: String,
        /// Also run the CPU references beside the GPU.
        #[arg(long)]
        verify: bool,
    },
    /// Where the time goes: one demo frame repeated (warm-up verified against the CPU
    /// references, then timed iterations), per-stage GPU ms, elements, bytes, bandwidth against a
    /// copy kernel; `--table1` the paper's Table 1; `--bricks` bricked against dense grids.
    /// Writes JSON and CSV (and Markdown) into --out.
    Bench(BenchArgs),
    /// What each bit of accuracy costs: a sweep over grid resolution, relaxation steps,
    /// inversion iterations, inverse-grid precision and filtering; per configuration the frame
    /// time, constraint violation, inverse residual and image RMSE/PSNR against the most accurate
    /// configuration. Writes tradeoff.csv, .json, .md and the plot tradeoff.png into --out.
    Tradeoff(TradeoffArgs),
    /// List devices, the features and limits vkdeform relies on, and what is missing.
    Info {
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
        /// Also build this scene's grids on the first device and report their memory (bytes
        /// reserved, resident against dense, bricks).
        #[arg(long)]
        scene: Option<PathBuf>,
    },
    /// Run a scene's interactions: manipulation and ChainMail, frame by frame.
    Run {
        /// Scene files (TOML). All are checked before any runs.
        #[arg(required = true)]
        scenes: Vec<PathBuf>,
        /// Write grid.json, forward.f32 and coeff.f32 into this directory (into DIR/<scene name>/
        /// when several scenes are given).
        #[arg(long)]
        export: Option<PathBuf>,
        /// Also run the CPU reference and report the largest GPU/CPU difference per frame.
        #[arg(long)]
        verify: bool,
        /// Print the frame reports as JSON.
        #[arg(long)]
        json: bool,
        /// Render the final state with the scene's [camera] and [render] settings into this PNG
        /// (several scenes: one PNG each, named after the scene).
        #[arg(long)]
        png: Option<PathBuf>,
    },
    /// The interactive viewer: left drag deforms, right drag orbits, the wheel zooms (H lists
    /// the keys). Needs a display (run it under `xvfb-run` on a headless machine).
    View {
        /// A scene file (TOML) for the volume, grid, materials, transfer function, camera and
        /// render settings (its interactions are not run). Default: the head phantom.
        scene: Option<PathBuf>,
        /// A CT volume instead of the phantom (NIfTI, MetaImage, NRRD).
        #[arg(long, conflicts_with = "scene")]
        volume: Option<PathBuf>,
        /// Deformation-grid elements per axis (G cycles 16, 32, 64).
        #[arg(long, default_value_t = 32)]
        grid: u32,
        /// Render resolution (the frame is scaled to the window).
        #[arg(long, default_value_t = 256)]
        size: u32,
        /// Window inner size, WxH (a replay's own size wins).
        #[arg(long, default_value = "512x512")]
        window: String,
        /// Play back a recorded input sequence (JSON, docs/FORMATS.md), then quit.
        #[arg(long)]
        replay: Option<PathBuf>,
        /// Record this session's input to a replay file.
        #[arg(long)]
        record: Option<PathBuf>,
        /// Folder for screenshots (S).
        #[arg(long, default_value = "out/view")]
        out: PathBuf,
    },
}

#[derive(clap::Args)]
struct BenchArgs {
    /// The paper's Table 1: ChainMail, + relaxation, + illumination, against grid sizes, on the
    /// head phantom and the Cranium CT (if fetched), fps and ms.
    #[arg(long)]
    table1: bool,
    /// Bricked against dense grids: the same local grab at several sizes.
    #[arg(long)]
    bricks: bool,
    /// Soak: this many consecutive grabs (and an idle relaxation every 50) on the head phantom
    /// (or `--volume`) at `--grid` (16 suits lavapipe), honouring --storage and
    /// --memory-budget; fails, naming the frame, on a link over tolerance, a fold, a NaN or the
    /// pass cap, and if memory grows.
    #[arg(long, value_name = "GRABS")]
    soak: Option<u32>,
    /// Output folder for the JSON, CSV and Markdown files.
    #[arg(long, default_value = "out/bench")]
    out: PathBuf,
    /// A CT volume instead of the head phantom (profile).
    #[arg(long)]
    volume: Option<PathBuf>,
    /// Deformation-grid elements per axis (profile).
    #[arg(long, default_value_t = 32)]
    grid: u32,
    /// Viewport width and height in pixels.
    #[arg(long, default_value_t = 512)]
    size: u32,
    /// Timed iterations (after the warm-up).
    #[arg(long, default_value_t = 5)]
    iterations: u32,
    /// Warm-up iterations; the first is verified against the CPU references.
    #[arg(long, default_value_t = 1)]
    warmup: u32,
    /// Gradient illumination on (profile).
    #[arg(long)]
    illumination: bool,
    /// slices or raycast.
    #[arg(long, default_value = "slices")]
    mode: String,
    /// Table 1: grid sizes, comma-separated. The paper's last column, 256, is opt-in: on
    /// lavapipe one 256³ frame of the demo drag takes over 10 minutes (docs/PERFORMANCE.md).
    #[arg(long, value_delimiter = ',', default_value = "16,32,64,128")]
    grids: Vec<u32>,
    /// Table 1: the CT (default data/cranium.mha; skipped with a note when missing).
    #[arg(long, default_value = "data/cranium.mha")]
    cranium: PathBuf,
    /// Bricks: grid sizes, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "64,256,512")]
    sizes: Vec<u32>,
    /// Bricks: run dense grids too, up to this size.
    #[arg(long, default_value_t = 256)]
    dense_up_to: u32,
    /// Bricks: grabs per run, alternately down and back up (the ratios compare the first).
    #[arg(long, default_value_t = 1)]
    frames: u32,
    /// Bricks: the grab's move in units of h (the same reach in elements at every size).
    #[arg(long, default_value_t = 2.0)]
    move_h: f32,
    /// Bricks: brick side, 8 or 16 (default: per device).
    #[arg(long)]
    brick: Option<u32>,
    /// Bricks: one soft material everywhere (the same reach in elements at every size).
    #[arg(long)]
    uniform: bool,
    /// Inverse-grid storage: f32 (RGBA32F) or f16 (RGBA16F) (profile, Table 1).
    #[arg(long, default_value = "f32")]
    precision: String,
}

#[derive(clap::Args)]
struct TradeoffArgs {
    /// A CT volume instead of the head phantom.
    #[arg(long)]
    volume: Option<PathBuf>,
    /// Grid sizes, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "16,32,64")]
    grids: Vec<u32>,
    /// Relaxation steps per frame, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "0,2,5")]
    relax: Vec<u32>,
    /// Inversion iterations, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "1,3,16")]
    iterations: Vec<u32>,
    /// Inverse-grid precisions, comma-separated: f32, f16.
    #[arg(long, value_delimiter = ',', default_value = "f32,f16")]
    precision: Vec<String>,
    /// Inverse lookup filtering, comma-separated: hardware, manual.
    #[arg(long, value_delimiter = ',', default_value = "hardware,manual")]
    filter: Vec<String>,
    /// Viewport width and height in pixels.
    #[arg(long, default_value_t = 256)]
    size: u32,
    /// Timed frames per configuration (medians).
    #[arg(long, default_value_t = 2)]
    frames: u32,
    /// Gradient illumination on.
    #[arg(long)]
    illumination: bool,
    /// Output folder.
    #[arg(long, default_value = "out/tradeoff")]
    out: PathBuf,
}

fn parse_precision(s: &str) -> anyhow::Result<vkdeform::scene::Precision> {
    match s {
        "f32" => Ok(vkdeform::scene::Precision::F32),
        "f16" => Ok(vkdeform::scene::Precision::F16),
        _ => Err(vkdeform::Error::input("--precision", format!("`{s}` is not f32 or f16")).into()),
    }
}

fn parse_filter(s: &str) -> anyhow::Result<vkdeform::stages::render::InverseFilter> {
    use vkdeform::stages::render::InverseFilter;
    match s {
        "hardware" => Ok(InverseFilter::Hardware),
        "manual" => Ok(InverseFilter::Manual),
        _ => Err(vkdeform::Error::input("--filter", format!("`{s}` is not hardware or manual")).into()),
    }
}

fn tradeoff(cli: &Cli, a: &TradeoffArgs) -> anyhow::Result<()> {
    use vkdeform::bench::{self, tradeoff::Tradeoff};
    let t = Tradeoff {
        base: bench::profile::ProfileBench {
            volume: a.volume.clone(),
            storage: cli.storage.as_deref().map(parse_storage).transpose()?,
            memory_budget: cli.memory_budget,
            width: a.size,
            height: a.size,
            illumination: a.illumination,
            ..Default::default()
        },
        grids: a.grids.clone(),
        relax_steps: a.relax.clone(),
        invert_iterations: a.iterations.clone(),
        precisions: a.precision.iter().map(|s| parse_precision(s)).collect::<anyhow::Result<_>>()?,
        filters: a.filter.iter().map(|s| parse_filter(s)).collect::<anyhow::Result<_>>()?,
        frames: a.frames,
    };
    t.validate()?;
    let ctx = Context::new(&options(cli))?;
    let bar = indicatif::ProgressBar::new(t.configurations() as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} {elapsed_precise} {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let (report, reference) = t.run(&ctx, |s| {
        bar.set_message(s.to_string());
        bar.inc(1);
    })?;
    bar.finish_and_clear();
    let md = bench::tradeoff::markdown(&report);
    let plot = bench::tradeoff::plot(&report)?;
    print!("{md}");
    std::fs::create_dir_all(&a.out).map_err(|e| vkdeform::Error::io(&a.out, e))?;
    for (name, bytes) in [
        ("tradeoff.csv", bench::tradeoff::csv(&report)?),
        ("tradeoff.json", serde_json::to_string_pretty(&report)?.into_bytes()),
        ("tradeoff.md", md.into_bytes()),
        ("tradeoff.png", plot),
        ("reference.png", reference.png_bytes()?),
    ] {
        let p = vkdeform::export::write_atomic(&a.out, name, &bytes)?;
        println!("wrote {}", p.display());
    }
    validation_verdict(&ctx)
}

fn options(cli: &Cli) -> ContextOptions {
    ContextOptions {
        validation: cli.validation || vk::validation_from_env(),
        device: cli.device.clone(),
        restricted: cli.restricted || vk::restricted_from_env(),
        workgroup: cli.workgroup.as_deref().and_then(|w| parse_workgroup(w).ok()),
        fence_timeout: cli
            .fence_timeout
            .and_then(|s| parse_fence_timeout(s).ok())
            .unwrap_or(ContextOptions::default().fence_timeout),
        ..ContextOptions::default()
    }
}

/// Longest sane fence wait: one day.
const MAX_FENCE_TIMEOUT_S: f64 = 86_400.0;

/// `--fence-timeout`: positive, finite, at most a day.
fn parse_fence_timeout(s: f64) -> anyhow::Result<std::time::Duration> {
    if s.is_finite() && s > 0.0 && s <= MAX_FENCE_TIMEOUT_S {
        Ok(std::time::Duration::from_secs_f64(s))
    } else {
        Err(vkdeform::Error::input(
            "--fence-timeout",
            format!("{s} s must be a positive number of seconds, at most {MAX_FENCE_TIMEOUT_S}"),
        )
        .into())
    }
}

/// `XxYxZ`, checked (64 invocations, sides 1, 2, 4 or 8).
fn parse_workgroup(s: &str) -> anyhow::Result<[u32; 3]> {
    let parts: Vec<Option<u32>> = s.split('x').map(|p| p.trim().parse().ok()).collect();
    let w = match parts.as_slice() {
        [Some(x), Some(y), Some(z)] => [*x, *y, *z],
        _ => return Err(vkdeform::Error::input("--workgroup", format!("`{s}` is not XxYxZ, e.g. 8x4x2")).into()),
    };
    vk::check_workgroup(w)?;
    Ok(w)
}

/// The CLI's storage overrides applied to a scene's grid.
fn apply_overrides(cli: &Cli, scene: &mut Scene) -> anyhow::Result<()> {
    if let Some(s) = &cli.storage {
        scene.grid.storage = parse_storage(s)?;
    }
    if let Some(b) = cli.memory_budget {
        scene.grid.memory_budget = Some(b);
    }
    Ok(())
}

fn parse_storage(s: &str) -> anyhow::Result<Storage> {
    Ok(match s {
        "dense" => Storage::Dense,
        "bricked" => Storage::Bricked,
        "auto" => Storage::Auto,
        _ => return Err(vkdeform::Error::input("--storage", format!("`{s}` is not dense, bricked or auto")).into()),
    })
}

fn print_memory(m: &MemoryReport) {
    println!("  memory:");
    println!("    {}", m.forward.describe("forward grid"));
    println!("    {}", m.inverse.describe("inverse grid"));
}

fn info(cli: &Cli, json: bool, scene: Option<&PathBuf>) -> anyhow::Result<()> {
    if let Some(path) = scene {
        let mut s = Scene::load(path)?;
        apply_overrides(cli, &mut s)?;
        s.validate()?;
        let ctx = Context::new(&options(cli))?;
        let mut engine = Engine::new(ctx.clone(), s, false)?;
        let m = engine.memory()?;
        if json {
            println!("{}", serde_json::to_string_pretty(&m)?);
        } else {
            println!("device: {} ({})", ctx.info().name, ctx.info().driver_info);
            println!("scene {}", path.display());
            print_memory(&m);
        }
        drop(engine);
        return validation_verdict(&ctx);
    }
    let devices = vk::list_devices(options(cli).validation)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&devices)?);
        return Ok(());
    }
    for d in &devices {
        println!(
            "device {}: {} ({}, {} {}, Vulkan {})",
            d.index, d.name, d.device_type, d.driver_name, d.driver_info, d.api_version
        );
        println!("  maxImageDimension3D      {}", d.max_image_dimension_3d);
        println!("  maxStorageBufferRange    {} MiB", d.max_storage_buffer_range >> 20);
        println!("  maxMemoryAllocationSize  {} MiB", d.max_memory_allocation_size >> 20);
        println!("  device-local heap        {} MiB", d.device_local_bytes >> 20);
        println!("  maxComputeWorkGroupCount {:?}", d.max_compute_work_group_count);
        println!("  subgroup size            {}", d.subgroup_size);
        println!(
            "  timestamps               {} valid bits, {} ns per tick",
            d.timestamp_valid_bits, d.timestamp_period_ns
        );
        println!("  synchronization2         {}", yes(d.synchronization2));
        println!("  dynamic rendering        {}", yes(d.dynamic_rendering));
        println!("  RGBA32F storage images   {}", yes(d.rgba32f_storage));
        println!("  RGBA32F linear filtering {}", yes(d.rgba32f_linear_filter));
        println!("  RGBA16F storage images   {}", yes(d.rgba16f_storage));
        println!("  sparseResidencyImage3D   {}", yes(d.sparse_residency_image_3d));
        let missing = d.missing();
        if missing.is_empty() {
            println!("  required: all present");
        } else {
            println!("  required but MISSING: {}", missing.join("; "));
        }
        for m in d.optional_missing() {
            println!("  optional, missing: {m}");
        }
        let o = options(cli);
        let mut seen = d.clone();
        if o.restricted {
            seen.rgba32f_linear_filter = false;
            seen.sparse_residency_image_3d = false;
        }
        let w = o.workgroup.unwrap_or_else(|| vk::workgroup_for(&seen, o.restricted));
        print!("{}", vkdeform::device_settings::DeviceSettings::choose(&seen, o.restricted, w).describe());
    }
    Ok(())
}

fn yes(b: bool) -> &'static str {
    if b {
        "yes"
    } else {
        "no"
    }
}

fn print_frame(f: &FrameReport) {
    let status = match f.status {
        FrameStatus::Equilibrium => "equilibrium".to_string(),
        FrameStatus::StuckWithViolations => {
            format!("stuck: {} links still violated", f.chainmail_violation.violated_links)
        }
        FrameStatus::PassCap => {
            format!("NOT converged: pass cap reached, {} elements still moving", f.chainmail.last_moved)
        }
        FrameStatus::PoolFull => format!(
            "POOL FULL: {} brick allocations refused, the deformation could not spread; the grab was undone and the state before it kept",
            f.bricks_refused
        ),
        FrameStatus::InheritedViolations => format!(
            "INHERITED: {} links an earlier frame left violated could not all be restored",
            f.chainmail_violation.violated_links
        ),
        FrameStatus::RelaxationViolations => format!(
            "LINKS BROKEN by relaxation: {} links over tolerance after it (Jacobi schedule or unconstrained relaxation)",
            f.violation.violated_links
        ),
    };
    match f.kind {
        FrameKind::Grab => println!(
            "  frame {}: grab at {:?} move {:?}\n    chainmail: {} passes ({} batches), {} moves, {status}, {:.2} ms GPU",
            f.index, f.at, f.mv, f.chainmail.passes, f.batches, f.chainmail.moved_total, f.chainmail_gpu_ms
        ),
        FrameKind::IdleRelaxation => println!("  frame {}: idle relaxation", f.index),
        FrameKind::Drag => {
            let p = f.pick.as_ref().expect("a drag has a pick");
            if p.hit {
                println!(
                    "  frame {}: drag {:?} -> {:?}: hit tissue at depth {:.4} (rest {:.3?}), grab move {:.4?}\n    chainmail: {} passes ({} batches), {} moves, {status}, {:.2} ms GPU",
                    f.index, p.from, p.to, p.t, p.rest, f.mv, f.chainmail.passes, f.batches, f.chainmail.moved_total, f.chainmail_gpu_ms
                );
            } else {
                println!("  frame {}: drag {:?} -> {:?}: no collision (the ray met no tissue); nothing moved", f.index, p.from, p.to);
            }
        }
    }
    if f.bricks_refused > 0 && !f.rolled_back {
        println!(
            "    pool full: {} brick allocations refused; every link still holds, so the result stands",
            f.bricks_refused
        );
    }
    if f.inverse_bricks_refused > 0 {
        println!(
            "    INVERSE POOL FULL: {} inverse brick requests refused; where deformed tissue maps there the rendering shows it undeformed (raise --memory-budget)",
            f.inverse_bricks_refused
        );
    }
    let r = &f.relax;
    println!(
        "    relaxation: {} passes, {} moves, largest move {:.3e} h (last pass {:.3e} h){}, {:.2} ms GPU",
        r.passes,
        r.moved_total,
        r.peak_max_move_h,
        r.last_max_move_h,
        if r.converged { ", settled" } else { "" },
        f.relax_gpu_ms
    );
    let v = &f.violation;
    println!(
        "    constraints: largest link violation {:.3e} h, {} links over {:.0e} h, {} folded elements, {} non-finite",
        v.max_violation_h,
        v.violated_links,
        vkdeform::engine::VIOLATION_TOL_H,
        v.folded,
        v.non_finite
    );
    let i = &f.inverse;
    println!(
        "    inverse: residual p50 <= {:.2e} h, p99 <= {:.2e} h, max {:.3e} h, mean {:.3e} h; {} of {} not converged; {} iterations at most; {:.2} ms GPU",
        i.p50_residual_h, i.p99_residual_h, i.max_residual_h, i.mean_residual_h, i.not_converged, i.elements, i.iterations_max, f.invert_gpu_ms
    );
    if let Some(v) = &f.verification {
        println!(
            "    verify: CPU reference (chainmail {} passes in {:.1} ms, relaxation {} passes in {:.1} ms, inversion {:.1} ms); \
             largest GPU-CPU difference: forward {:.2e} h, inverse {:.2e} h, residual {:.2e} h",
            v.cpu_chainmail_passes,
            v.cpu_chainmail_ms,
            v.cpu_relax_passes,
            v.cpu_relax_ms,
            v.cpu_invert_ms,
            v.forward_max_diff_h,
            v.inverse_max_diff_h,
            v.residual_max_diff_h
        );
    }
}

fn run(
    cli: &Cli,
    paths: &[PathBuf],
    export: Option<&PathBuf>,
    verify: bool,
    json: bool,
    png: Option<&PathBuf>,
) -> anyhow::Result<()> {
    // Every scene is parsed and checked before anything runs or is written.
    let mut scenes = Vec::new();
    for p in paths {
        let mut scene = Scene::load(p)?;
        apply_overrides(cli, &mut scene)?;
        scene.validate()?;
        scenes.push(scene);
    }
    let ctx = Context::new(&options(cli))?;
    println!("device: {} ({})", ctx.info().name, ctx.info().driver_info);
    for s in &scenes {
        s.validate_for_device(ctx.info())?;
    }
    let mut results = Vec::new();
    for (path, scene) in paths.iter().zip(scenes) {
        println!("scene {}", path.display());
        let mut engine = Engine::new(ctx.clone(), scene, verify)?;
        let g = engine.geometry;
        println!(
            "  grid {}x{}x{} over box {:?}, h = {:?}; tissue: {} elements matched no material",
            g.dims.x,
            g.dims.y,
            g.dims.z,
            g.model_box.extent.to_array(),
            g.spacing().to_array(),
            engine.tissue.unmatched
        );
        let frames = engine.run_scene()?;
        for f in &frames {
            print_frame(f);
        }
        let memory = engine.memory()?;
        print_memory(&memory);
        if let Some(png) = png {
            let target = if paths.len() > 1 {
                let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
                png.with_file_name(format!("{stem}.png"))
            } else {
                png.clone()
            };
            let settings = engine.scene.render.settings();
            let camera = engine.scene.camera;
            let (img, ms) = engine.render(&camera, &settings)?;
            img.write_png(&target)?;
            println!("  rendered {}x{} in {ms:.2} ms GPU: wrote {}", img.width, img.height, target.display());
        }
        if json {
            let doc = serde_json::json!({ "frames": &frames, "memory": &memory });
            println!("{}", serde_json::to_string_pretty(&doc)?);
        }
        results.push((path, engine, frames));
    }
    if let Some(dir) = export {
        let several = results.len() > 1;
        for (path, engine, frames) in &mut results {
            let target = if several {
                dir.join(path.file_stem().map(|s| s.to_os_string()).unwrap_or_else(|| "scene".into()))
            } else {
                dir.clone()
            };
            for p in vkdeform::export::export(&target, engine, frames)? {
                println!("wrote {}", p.display());
            }
        }
    }
    drop(results);
    validation_verdict(&ctx)
}

#[allow(clippy::too_many_arguments)]
fn demo(
    cli: &Cli,
    volume: Option<&PathBuf>,
    out: &PathBuf,
    grid: u32,
    phantom_size: u32,
    size: u32,
    illumination: bool,
    mode: &str,
    verify: bool,
) -> anyhow::Result<()> {
    let mode = match mode {
        "slices" => RenderMode::Slices,
        "raycast" => RenderMode::Raycast,
        m => return Err(vkdeform::Error::input("--mode", format!("`{m}` is not slices or raycast")).into()),
    };
    for (k, v, lo, hi) in
        [("--grid", grid, 2, 512), ("--phantom-size", phantom_size, 8, 1024), ("--size", size, 16, 4096)]
    {
        if !(lo..=hi).contains(&v) {
            return Err(vkdeform::Error::input(k, format!("must lie in {lo}..={hi}, got {v}")).into());
        }
    }
    let ctx = Context::new(&options(cli))?;
    let o = vkdeform::demo::DemoOptions {
        volume: volume.cloned(),
        phantom_size,
        grid,
        width: size,
        height: size,
        illumination,
        mode,
        out: out.clone(),
        verify,
        progress: true,
        storage: cli.storage.as_deref().map(parse_storage).transpose()?,
        memory_budget: cli.memory_budget,
    };
    let report = vkdeform::demo::run(ctx.clone(), &o)?;
    for f in &report.frames {
        print_frame(f);
    }
    println!();
    print!("{}", vkdeform::demo::table(&report));
    for p in &report.written {
        println!("wrote {}", p.display());
    }
    drop(report);
    validation_verdict(&ctx)
}

fn bench(cli: &Cli, a: &BenchArgs) -> anyhow::Result<()> {
    use vkdeform::bench;
    let write = |name: &str, bytes: &[u8]| -> anyhow::Result<()> {
        std::fs::create_dir_all(&a.out).map_err(|e| vkdeform::Error::io(&a.out, e))?;
        let p = vkdeform::export::write_atomic(&a.out, name, bytes)?;
        println!("wrote {}", p.display());
        Ok(())
    };
    if [a.table1, a.bricks, a.soak.is_some()].iter().filter(|&&b| b).count() > 1 {
        return Err(vkdeform::Error::input("--table1", "choose one of --table1, --bricks and --soak").into());
    }
    if let Some(n) = a.soak {
        let s = bench::soak::Soak {
            drags: n,
            grid: a.grid,
            volume: a.volume.clone(),
            storage: cli.storage.as_deref().map(parse_storage).transpose()?,
            memory_budget: cli.memory_budget,
            ..Default::default()
        };
        s.validate()?;
        let ctx = Context::new(&options(cli))?;
        let report = s.run(&ctx, |done| eprintln!("soak: {done} of {n} grabs"))?;
        write("soak.json", serde_json::to_string_pretty(&report)?.as_bytes())?;
        write("soak.csv", &bench::soak::csv(&report)?)?;
        println!(
            "soak: {} grabs in {:.0} s, ChainMail passes {} in all (at most {} per frame, cap {}), \
             {} frames with NaN/Inf, {} at the pass cap, {} with a link over tolerance, {} with a fold, \
             {} grabs refused by the full pool ({} grid), host memory {:+.1} MiB and device memory {:+} bytes after the warm-up",
            report.drags,
            report.wall_s,
            report.chainmail_passes_total,
            report.chainmail_passes_max,
            report.pass_cap,
            report.non_finite_frames,
            report.pass_cap_frames,
            report.violated_frames,
            report.folded_frames,
            report.pool_full_frames,
            report.storage,
            report.host_rss_growth_mib,
            report.device_growth_bytes
        );
        if !report.failures.is_empty() {
            anyhow::bail!("soak failed: {}", report.failures.join("; "));
        }
        return validation_verdict(&ctx);
    }
    let mode = match a.mode.as_str() {
        "slices" => RenderMode::Slices,
        "raycast" => RenderMode::Raycast,
        m => return Err(vkdeform::Error::input("--mode", format!("`{m}` is not slices or raycast")).into()),
    };
    if a.bricks {
        let b = bench::BricksBench {
            sizes: a.sizes.clone(),
            dense_up_to: a.dense_up_to,
            frames: a.frames,
            move_h: a.move_h,
            brick: a.brick,
            memory_budget: cli.memory_budget,
            uniform: a.uniform,
            ..Default::default()
        };
        b.validate()?;
        let ctx = Context::new(&options(cli))?;
        let runs = b.run(&ctx, |s| eprintln!("bench: {s}"))?;
        let prov = bench::Provenance::of(&ctx);
        let device = format!("{} ({})", prov.device, prov.driver);
        let md = bench::bricks::table(&runs, &device);
        print!("{md}");
        let doc = serde_json::json!({ "provenance": prov, "runs": runs });
        write("bricks.json", serde_json::to_string_pretty(&doc)?.as_bytes())?;
        write("bricks.csv", &bench::bricks::csv(&runs, &prov)?)?;
        write("bricks.md", md.as_bytes())?;
        return validation_verdict(&ctx);
    }
    let p = bench::profile::ProfileBench {
        volume: a.volume.clone(),
        grid: a.grid,
        storage: cli.storage.as_deref().map(parse_storage).transpose()?,
        memory_budget: cli.memory_budget,
        width: a.size,
        height: a.size,
        illumination: a.illumination,
        mode,
        warmup: a.warmup,
        iterations: a.iterations,
        precision: parse_precision(&a.precision)?,
        ..Default::default()
    };
    p.validate()?;
    if a.table1 {
        let t = bench::table1::Table1 { grids: a.grids.clone(), base: p, cranium: a.cranium.clone() };
        t.validate()?;
        let ctx = Context::new(&options(cli))?;
        let report = t.run(&ctx, |s| eprintln!("bench --table1: {s}"))?;
        let md = bench::table1::markdown(&report);
        print!("{md}");
        write("table1.json", serde_json::to_string_pretty(&report)?.as_bytes())?;
        write("table1.csv", &bench::table1::csv(&report)?)?;
        write("table1.md", md.as_bytes())?;
        return validation_verdict(&ctx);
    }
    let ctx = Context::new(&options(cli))?;
    let report = p.run(&ctx, |s| eprintln!("bench: {s}"))?;
    let md = bench::profile::table(&report);
    print!("{md}");
    write("bench.json", serde_json::to_string_pretty(&report)?.as_bytes())?;
    write("bench.csv", &bench::profile::csv(&report)?)?;
    drop(report);
    validation_verdict(&ctx)
}

/// With validation on: prints the message count and fails on any message.
#[allow(clippy::too_many_arguments)]
fn view(
    cli: &Cli,
    scene: Option<&PathBuf>,
    volume: Option<&PathBuf>,
    grid: u32,
    size: u32,
    window: &str,
    replay: &Option<PathBuf>,
    record: &Option<PathBuf>,
    out: &std::path::Path,
) -> anyhow::Result<()> {
    for (k, v, lo, hi) in [("--grid", grid, 2, 512), ("--size", size, 16, 4096)] {
        if !(lo..=hi).contains(&v) {
            return Err(vkdeform::Error::input(k, format!("must lie in {lo}..={hi}, got {v}")).into());
        }
    }
    let dims: Vec<Option<u32>> = window.split('x').map(|p| p.trim().parse().ok()).collect();
    let window = match dims.as_slice() {
        [Some(w), Some(h)] if (16..=8192).contains(w) && (16..=8192).contains(h) => [*w, *h],
        _ => return Err(vkdeform::Error::input("--window", format!("`{window}` is not WxH of 16 to 8192")).into()),
    };
    let mut scene = match scene {
        Some(p) => Scene::load(p)?,
        None => {
            let o = vkdeform::demo::DemoOptions {
                volume: volume.cloned(),
                phantom_size: 128,
                grid,
                width: size,
                height: size,
                illumination: true,
                mode: RenderMode::Slices,
                out: out.to_path_buf(),
                verify: false,
                progress: false,
                storage: None,
                memory_budget: None,
            };
            vkdeform::demo::scene_for(&o)
        }
    };
    scene.interactions.clear();
    apply_overrides(cli, &mut scene)?;
    let o = vkdeform::viewer::ViewerOptions {
        scene,
        window,
        replay: replay.clone(),
        record: record.clone(),
        out: out.to_path_buf(),
    };
    let mut ctx_options = options(cli);
    // The viewer's session is judged as a whole: validation on when asked for, as elsewhere.
    ctx_options.validation = ctx_options.validation || vk::validation_from_env();
    let r = vkdeform::viewer::run(ctx_options, o)?;
    println!(
        "viewer: {} frames ({} presented), {} drag steps, {} ChainMail passes, {} swapchains made again",
        r.frames, r.presented, r.drags, r.chainmail_passes, r.swapchains
    );
    println!(
        "links: {} frames ended with a link over 1e-4 h; largest violation {:.3e} h",
        r.frames_over_tolerance, r.max_violation_h
    );
    println!("last title: {}", r.last_title);
    for p in &r.screenshots {
        println!("screenshot {}", p.display());
    }
    if let Some(p) = &r.recorded {
        println!("recorded {}", p.display());
    }
    if options(cli).validation {
        println!("validation messages: {}", r.validation_messages.len());
        if !r.validation_messages.is_empty() {
            anyhow::bail!("{} validation messages (see stderr)", r.validation_messages.len());
        }
    }
    Ok(())
}

fn validation_verdict(ctx: &Context) -> anyhow::Result<()> {
    if ctx.validation_enabled() {
        let n = ctx.validation_messages().len();
        println!("validation messages: {n}");
        if n > 0 {
            anyhow::bail!("{n} validation messages (see stderr)");
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let checked = cli
        .workgroup
        .as_deref()
        .map(parse_workgroup)
        .transpose()
        .and_then(|_| cli.fence_timeout.map(parse_fence_timeout).transpose());
    let result = if let Err(e) = checked { Err(e) } else { dispatch(&cli) };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            let user = e.downcast_ref::<vkdeform::Error>().map(|e| e.is_user_input()).unwrap_or(false);
            ExitCode::from(if user { 2 } else { 1 })
        }
    }
}

fn dispatch(cli: &Cli) -> anyhow::Result<()> {
    match &cli.command {
        Command::Demo { volume, out, grid, phantom_size, size, no_illumination, mode, verify } => {
            demo(&cli, volume.as_ref(), out, *grid, *phantom_size, *size, !*no_illumination, mode, *verify)
        }
        Command::Info { json, scene } => info(&cli, *json, scene.as_ref()),
        Command::Bench(a) => bench(&cli, a),
        Command::Tradeoff(a) => tradeoff(&cli, a),
        Command::View { scene, volume, grid, size, window, replay, record, out } => {
            view(cli, scene.as_ref(), volume.as_ref(), *grid, *size, window, replay, record, out)
        }
        Command::Run { scenes, export, verify, json, png } => {
            run(cli, scenes, export.as_ref(), *verify, *json, png.as_ref())
        }
    }
}
