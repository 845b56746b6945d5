//! The `vkdeform` command line.

#![forbid(unsafe_code)]

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

#[path = "cli/commands.rs"]
mod commands;
#[path = "cli/report.rs"]
mod report;

use vkdeform::scene::{Scene, Storage};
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
    /// Invocations per 8³ block of the block ChainMail kernel, 1 to 512 (default 16 on a CPU
    /// device, 64 on a GPU; kept as given for every scene).
    #[arg(long, global = true, value_name = "N")]
    block_workgroup: Option<u32>,
    /// Elements along z each invocation of the dense per-element passes (red-black relaxation,
    /// the global ChainMail pass) takes, 1 to 64 (default 16 on a CPU device, 1 on a GPU).
    #[arg(long, global = true, value_name = "N")]
    z_run: Option<u32>,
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
        /// A head volume, CT or MRI (NIfTI .nii/.nii.gz, MetaImage .mha/.mhd, NRRD .nrrd/.nhdr), or
        /// a phantom (phantom:head, phantom:mri-head), instead of the CT head phantom.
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
        /// Transfer functions (optical and materials): auto (ct-head for Hounsfield units, else
        /// mri-head), ct-head, or mri-head (fitted to the volume's histogram).
        #[arg(long, default_value = "auto")]
        preset: String,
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
        /// Frames per second to hold during a drag or an orbit: the render resolution drops to
        /// fit, and comes back to --size when the input rests. 0: always --size.
        #[arg(long, default_value_t = 15.0)]
        fps: f32,
        /// raycast (the default: with empty-space skipping it was the faster mode, and the
        /// closer to the CPU reference, docs/PERFORMANCE.md) or slices (the paper's). M toggles.
        #[arg(long)]
        mode: Option<String>,
        /// Switch empty-space skipping off (the image is the same; for comparisons).
        #[arg(long)]
        no_skip: bool,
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
    /// The renderer with and without empty-space skipping, both modes, at rest and after the
    /// demo's drags, at each of --viewports: ms, samples, skips, PSNR (skipping.md/json).
    #[arg(long)]
    skipping: bool,
    /// Storage images against storage buffers (brick-linear): a 128³ RGBA32F grid copied and
    /// read as the seven-point stencil, each layout, --iterations runs (at least 3).
    #[arg(long)]
    layouts: bool,
    /// Skipping: viewport sizes, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "256,512")]
    viewports: Vec<u32>,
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
    /// ChainMail schedule: block (local iterations in 8³ blocks per pass) or global (one rule
    /// application per element per pass) (profile, Table 1).
    #[arg(long, default_value = "block")]
    schedule: String,
    /// ChainMail block schedule: most local iterations of a block per pass (2 ..= 4096; default:
    /// the scene's, 64) (profile, Table 1).
    #[arg(long)]
    local_cap: Option<u32>,
    /// Relaxation schedule: red_black, block or jacobi (default: the scene's) (profile, Table 1,
    /// soak).
    #[arg(long)]
    relax_schedule: Option<String>,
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

fn parse_schedule(s: &str) -> anyhow::Result<vkdeform::reference::ChainMailSchedule> {
    match s {
        "block" => Ok(vkdeform::reference::ChainMailSchedule::Block),
        "global" => Ok(vkdeform::reference::ChainMailSchedule::Global),
        _ => Err(vkdeform::Error::input("--schedule", format!("`{s}` is not block or global")).into()),
    }
}

fn parse_relax_schedule(s: &str) -> anyhow::Result<vkdeform::reference::relax::RelaxSchedule> {
    use vkdeform::reference::relax::RelaxSchedule;
    match s {
        "red_black" => Ok(RelaxSchedule::RedBlack),
        "block" => Ok(RelaxSchedule::Block),
        "jacobi" => Ok(RelaxSchedule::Jacobi),
        _ => Err(vkdeform::Error::input("--relax-schedule", format!("`{s}` is not red_black, block or jacobi")).into()),
    }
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

fn options(cli: &Cli) -> ContextOptions {
    ContextOptions {
        validation: cli.validation || vk::validation_from_env(),
        device: cli.device.clone(),
        restricted: cli.restricted || vk::restricted_from_env(),
        workgroup: cli.workgroup.as_deref().and_then(|w| parse_workgroup(w).ok()),
        block_workgroup: cli.block_workgroup,
        z_run: cli.z_run,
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
        .and_then(|_| cli.fence_timeout.map(parse_fence_timeout).transpose())
        .and_then(|_| Ok(cli.block_workgroup.map(vk::check_block_workgroup).transpose()?))
        .and_then(|_| Ok(cli.z_run.map(vk::check_z_run).transpose()?));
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
    use commands::{bench, demo, info, run, tradeoff, view};
    match &cli.command {
        Command::Demo { volume, out, grid, phantom_size, size, no_illumination, mode, verify, preset } => {
            demo(&cli, volume.as_ref(), out, *grid, *phantom_size, *size, !*no_illumination, mode, *verify, preset)
        }
        Command::Info { json, scene } => info(&cli, *json, scene.as_ref()),
        Command::Bench(a) => bench(&cli, a),
        Command::Tradeoff(a) => tradeoff(&cli, a),
        Command::View { scene, volume, grid, size, window, replay, record, out, fps, mode, no_skip } => view(
            cli,
            scene.as_ref(),
            volume.as_ref(),
            *grid,
            *size,
            window,
            replay,
            record,
            out,
            *fps,
            mode.as_deref(),
            *no_skip,
        ),
        Command::Run { scenes, export, verify, json, png } => {
            run(cli, scenes, export.as_ref(), *verify, *json, png.as_ref())
        }
    }
}
