//! The subcommands of the `vkdeform` binary: each parses nothing (clap did), builds what it
//! needs from the library and prints its results.

use std::path::PathBuf;

use vkdeform::engine::Engine;
use vkdeform::scene::Scene;
use vkdeform::stages::render::RenderMode;
use vkdeform::vk::{self, Context};

use crate::report::{print_frame, print_memory, yes};
use crate::{
    apply_overrides, options, parse_filter, parse_precision, parse_relax_schedule, parse_schedule, parse_storage,
    validation_verdict, BenchArgs, Cli, TradeoffArgs,
};

pub(crate) fn tradeoff(cli: &Cli, a: &TradeoffArgs) -> anyhow::Result<()> {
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

pub(crate) fn info(cli: &Cli, json: bool, scene: Option<&PathBuf>) -> anyhow::Result<()> {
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
        let bw = o.block_workgroup.unwrap_or_else(|| vk::block_workgroup_for(&seen, o.restricted));
        let zr = o.z_run.unwrap_or_else(|| vk::z_run_for(&seen, o.restricted));
        print!("{}", vkdeform::device_settings::DeviceSettings::choose(&seen, o.restricted, w, bw, zr).describe());
    }
    Ok(())
}

pub(crate) fn run(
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
        let tissue = match engine.tissue.unmatched {
            Some(n) => format!("{n} elements matched no material"),
            None => "classified brick by brick as bricks become resident".to_string(),
        };
        println!(
            "  grid {}x{}x{} over box {:?}, h = {:?}; tissue: {tissue}",
            g.dims.x,
            g.dims.y,
            g.dims.z,
            g.model_box.extent.to_array(),
            g.spacing().to_array(),
        );
        if let Some(c) = &engine.preset {
            println!("  transfer function: {} ({})", c.name, c.reason);
        }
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
pub(crate) fn demo(
    cli: &Cli,
    volume: Option<&PathBuf>,
    out: &PathBuf,
    grid: u32,
    phantom_size: u32,
    size: u32,
    illumination: bool,
    mode: &str,
    verify: bool,
    preset: &str,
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
        preset: Some(preset.to_string()),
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

pub(crate) fn bench(cli: &Cli, a: &BenchArgs) -> anyhow::Result<()> {
    use vkdeform::bench;
    let write = |name: &str, bytes: &[u8]| -> anyhow::Result<()> {
        std::fs::create_dir_all(&a.out).map_err(|e| vkdeform::Error::io(&a.out, e))?;
        let p = vkdeform::export::write_atomic(&a.out, name, bytes)?;
        println!("wrote {}", p.display());
        Ok(())
    };
    if [a.table1, a.bricks, a.soak.is_some(), a.skipping, a.layouts].iter().filter(|&&b| b).count() > 1 {
        return Err(vkdeform::Error::input(
            "--table1",
            "choose one of --table1, --bricks, --soak, --skipping and --layouts",
        )
        .into());
    }
    if a.layouts {
        let ctx = Context::new(&options(cli))?;
        let runs = bench::layouts::measure(&ctx, 128, a.iterations.max(3))?;
        let prov = bench::Provenance::of(&ctx);
        let md = format!(
            "device: {} ({}), {} build, restricted {}\n\n{}",
            prov.device,
            prov.driver,
            prov.profile,
            prov.restricted,
            bench::layouts::markdown(&runs)
        );
        print!("{md}");
        let doc = serde_json::json!({ "provenance": prov, "runs": runs });
        write("layouts.json", serde_json::to_string_pretty(&doc)?.as_bytes())?;
        write("layouts.md", md.as_bytes())?;
        return validation_verdict(&ctx);
    }
    if let Some(n) = a.soak {
        let s = bench::soak::Soak {
            drags: n,
            grid: a.grid,
            volume: a.volume.clone(),
            storage: cli.storage.as_deref().map(parse_storage).transpose()?,
            memory_budget: cli.memory_budget,
            relax_schedule: match a.relax_schedule.as_deref() {
                Some(r) => parse_relax_schedule(r)?,
                None => bench::soak::Soak::default().relax_schedule,
            },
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
    if a.skipping {
        let b = bench::skipping::SkippingBench {
            volume: a.volume.clone(),
            grid: a.grid,
            sizes: a.viewports.clone(),
            iterations: a.iterations,
            illumination: a.illumination,
            storage: cli.storage.as_deref().map(parse_storage).transpose()?,
            memory_budget: cli.memory_budget,
        };
        b.validate()?;
        let ctx = Context::new(&options(cli))?;
        let report = b.run(&ctx, |s| eprintln!("bench --skipping: {s}"))?;
        let md = bench::skipping::markdown(&report);
        print!("{md}");
        write("skipping.json", serde_json::to_string_pretty(&report)?.as_bytes())?;
        write("skipping.md", md.as_bytes())?;
        return validation_verdict(&ctx);
    }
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
        schedule: parse_schedule(&a.schedule)?,
        local_cap: a.local_cap,
        relax_schedule: a.relax_schedule.as_deref().map(parse_relax_schedule).transpose()?,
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
pub(crate) fn view(
    cli: &Cli,
    scene: Option<&PathBuf>,
    volume: Option<&PathBuf>,
    grid: u32,
    size: u32,
    window: &str,
    replay: &Option<PathBuf>,
    record: &Option<PathBuf>,
    out: &std::path::Path,
    fps: f32,
    mode: Option<&str>,
    no_skip: bool,
) -> anyhow::Result<()> {
    if !(fps.is_finite() && (fps == 0.0 || (0.5..=240.0).contains(&fps))) {
        return Err(vkdeform::Error::input("--fps", format!("must be 0 (off) or lie in 0.5..=240, got {fps}")).into());
    }
    let mode = match mode {
        None => None,
        Some("slices") => Some(RenderMode::Slices),
        Some("raycast") => Some(RenderMode::Raycast),
        Some(m) => return Err(vkdeform::Error::input("--mode", format!("`{m}` is not slices or raycast")).into()),
    };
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
                mode: RenderMode::Raycast,
                out: out.to_path_buf(),
                verify: false,
                progress: false,
                storage: None,
                memory_budget: None,
                preset: None,
            };
            vkdeform::demo::scene_for(&o)
        }
    };
    scene.interactions.clear();
    if let Some(m) = mode {
        scene.render.mode = m;
    }
    if no_skip {
        scene.render.skip = false;
    }
    apply_overrides(cli, &mut scene)?;
    let o = vkdeform::viewer::ViewerOptions {
        scene,
        window,
        replay: replay.clone(),
        record: record.clone(),
        out: out.to_path_buf(),
        fps,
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
    if !r.interactive_frame_ms.is_empty() {
        let mut ms = r.interactive_frame_ms.clone();
        ms.sort_by(f64::total_cmp);
        let med = ms[ms.len() / 2];
        let sides: Vec<u32> = r.interactive_sizes.iter().map(|s| s[0]).collect();
        println!(
            "interactive: {} frames during drags and orbits, median {:.0} ms ({:.2} fps), render sides {} to {} (last {})",
            ms.len(),
            med,
            1000.0 / med.max(1e-3),
            sides.iter().min().unwrap_or(&0),
            sides.iter().max().unwrap_or(&0),
            sides.last().unwrap_or(&0)
        );
    }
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
