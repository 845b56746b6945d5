//! `vkdeform demo`: the head phantom (or a CT), a few scripted drags through the whole pipeline,
//! before and after images, and a per-stage table of GPU times and accuracy figures.

use std::path::{Path, PathBuf};
use std::time::Duration;

use glam::Vec2;
use indicatif::{ProgressBar, ProgressStyle};

use crate::engine::{Engine, FrameKind, FrameReport, MemoryReport};
use crate::error::{Error, Result};
use crate::render::png::RgbaImage;
use crate::scene::{GridSpec, Interaction, PipelineSpec, RenderSpec, Scene, Storage, TransferFunctionSpec, VolumeSpec};
use crate::stages::render::RenderMode;
use crate::vk::Context;

#[derive(Clone, Debug)]
pub struct DemoOptions {
    /// A volume file (NIfTI, MetaImage, NRRD); `None`: the head phantom.
    pub volume: Option<PathBuf>,
    pub phantom_size: u32,
    pub grid: u32,
    pub width: u32,
    pub height: u32,
    pub illumination: bool,
    pub mode: RenderMode,
    pub out: PathBuf,
    pub verify: bool,
    /// Show progress on stderr.
    pub progress: bool,
    /// Grid storage and pool budget (MiB); None: the scene defaults (auto, 512 MiB).
    pub storage: Option<Storage>,
    pub memory_budget: Option<f64>,
    /// Transfer-function preset; None: `auto` (chosen from the volume's intensities).
    pub preset: Option<String>,
}

impl Default for DemoOptions {
    fn default() -> Self {
        Self {
            volume: None,
            phantom_size: 128,
            grid: 32,
            width: 512,
            height: 512,
            illumination: false,
            mode: RenderMode::Slices,
            out: PathBuf::from("out/demo"),
            verify: false,
            progress: true,
            storage: None,
            memory_budget: None,
            preset: None,
        }
    }
}

/// The scripted drags, as fractions of the viewport: the nose to the right, a cheek down, the
/// forehead up.
pub const DRAGS: [([f32; 2], [f32; 2]); 3] =
    [([0.5, 0.53], [0.56, 0.53]), ([0.36, 0.58], [0.36, 0.64]), ([0.5, 0.30], [0.5, 0.25])];

pub struct DemoReport {
    pub frames: Vec<FrameReport>,
    pub before: RgbaImage,
    pub after: RgbaImage,
    pub render_ms: Vec<f64>,
    /// What each render did (samples, skips, rays stopped early).
    pub render_stats: Vec<crate::stages::render::RenderStats>,
    pub preintegration_ms: f64,
    pub written: Vec<PathBuf>,
    pub engine: Engine,
    /// Both grids' memory after the last frame.
    pub memory: MemoryReport,
    /// The displacement's magnitude on the visible surface after the drags.
    pub surface: SurfaceDisplacement,
}

/// The displacement's magnitude (mm) where each pixel's ray first meets visible tissue in the
/// deformed volume (`None`: the ray misses), found by the CPU reference picker.
pub struct SurfaceDisplacement {
    pub width: u32,
    pub height: u32,
    pub mm: Vec<Option<f32>>,
    pub max_mm: f32,
    /// Per drag, the largest magnitude within 3 pixels of its end pixel.
    pub at_drag_end_mm: Vec<f32>,
    /// Per drag, how far on screen (pixels) the tissue now seen at its end pixel has come: the
    /// distance between the projections of its deformed and rest positions (0 on a miss).
    pub at_drag_end_px: Vec<f32>,
    /// Wall time of the measurement (CPU), ms.
    pub ms: f64,
}

impl SurfaceDisplacement {
    /// Marches every pixel's ray through the deformed volume (the inverse grid) to the first
    /// tissue the optical TF shows, as the picker does, and takes `|u|` there.
    pub fn measure(engine: &Engine, volume: &crate::volume::Volume, drags: &[(Vec2, Vec2)]) -> Result<Self> {
        use crate::reference::raymarch;
        let start = std::time::Instant::now();
        let inverse = engine.read_inverse()?;
        let tf_table = engine.tf.table(crate::stages::render::TF_TABLE);
        let settings = engine.scene.render.settings();
        let extent = engine.geometry.model_box.extent;
        let scene = raymarch::Scene {
            volume: &volume.data,
            volume_dims: volume.dims,
            box_extent: extent,
            inverse: Some(&inverse),
            tf_domain: engine.tf.domain(),
            tf_table: &tf_table,
            preint: &[],
            preint_n: 0,
            slab: settings.slab,
            illumination: false,
        };
        let (width, height) = (settings.width, settings.height);
        let view = engine.scene.camera.view(extent, width, height);
        let mm_per_unit = engine.mm_per_model_unit() as f32;
        // Rows split over the machine's threads.
        let mut mm = vec![None; (width * height) as usize];
        let threads = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
        let rows_per = (height as usize).div_ceil(threads).max(1);
        std::thread::scope(|s| {
            for (k, chunk) in mm.chunks_mut(rows_per * width as usize).enumerate() {
                let (scene, view) = (&scene, &view);
                s.spawn(move || {
                    for (i, out) in chunk.iter_mut().enumerate() {
                        let (x, y) = (i % width as usize, k * rows_per + i / width as usize);
                        let p = Vec2::new(x as f32 + 0.5, y as f32 + 0.5);
                        let hit = raymarch::pick(scene, view, p, settings.slab * 0.5);
                        *out = hit.map(|h| (h.rest - h.deformed).length() * mm_per_unit);
                    }
                });
            }
        });
        let max_mm = mm.iter().flatten().fold(0.0f32, |a, &b| a.max(b));
        let at_drag_end_mm = drags
            .iter()
            .map(|&(_, to)| {
                let mut best = 0.0f32;
                for dy in -3..=3 {
                    for dx in -3..=3 {
                        let (x, y) = (to.x as i32 + dx, to.y as i32 + dy);
                        if x >= 0 && y >= 0 && (x as u32) < width && (y as u32) < height {
                            best = best.max(mm[(y as u32 * width + x as u32) as usize].unwrap_or(0.0));
                        }
                    }
                }
                best
            })
            .collect();
        let at_drag_end_px = drags
            .iter()
            .map(|&(_, to)| {
                raymarch::pick(&scene, &view, to, settings.slab * 0.5)
                    .map(|h| (view.project(h.deformed) - view.project(h.rest)).length())
                    .unwrap_or(0.0)
            })
            .collect();
        Ok(Self { width, height, mm, max_mm, at_drag_end_mm, at_drag_end_px, ms: start.elapsed().as_secs_f64() * 1e3 })
    }
}

pub fn scene_for(o: &DemoOptions) -> Scene {
    let phantom = match &o.volume {
        None => Some("phantom:head".to_string()),
        Some(p) => p.to_str().filter(|s| s.starts_with("phantom:")).map(str::to_string),
    };
    let volume = match phantom {
        Some(source) => VolumeSpec {
            source,
            size: Some([o.phantom_size; 3]),
            spacing: Some([1.0; 3]),
            dims: None,
            voxel_type: None,
            endian: None,
        },
        None => VolumeSpec {
            source: o.volume.as_deref().unwrap_or(std::path::Path::new("")).display().to_string(),
            size: None,
            spacing: None,
            dims: None,
            voxel_type: None,
            endian: None,
        },
    };
    let drags = DRAGS
        .iter()
        .map(|&(f, t)| Interaction::Drag {
            from: [f[0] * o.width as f32, f[1] * o.height as f32],
            to: [t[0] * o.width as f32, t[1] * o.height as f32],
            hold: false,
        })
        .collect();
    Scene {
        volume,
        grid: {
            let mut g = GridSpec::new([o.grid; 3]);
            g.storage = o.storage.unwrap_or(g.storage);
            if o.memory_budget.is_some() {
                g.memory_budget = o.memory_budget;
            }
            g
        },
        materials: vec![],
        interactions: drags,
        pipeline: PipelineSpec { relax_idle_max_passes: 200, ..PipelineSpec::default() },
        transfer_function: TransferFunctionSpec {
            preset: Some(o.preset.clone().unwrap_or_else(|| "auto".into())),
            points: None,
        },
        camera: Default::default(),
        render: RenderSpec {
            width: o.width,
            height: o.height,
            illumination: o.illumination,
            mode: o.mode,
            ..RenderSpec::default()
        },
        base_dir: PathBuf::new(),
    }
}

fn spinner(enabled: bool, total: u64) -> ProgressBar {
    if !enabled {
        return ProgressBar::hidden();
    }
    let pb = ProgressBar::new(total);
    pb.set_style(
        ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:20} {pos}/{len} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    pb.enable_steady_tick(Duration::from_millis(200));
    pb
}

pub fn run(ctx: Context, o: &DemoOptions) -> Result<DemoReport> {
    let scene = scene_for(o);
    scene.validate()?;
    scene.validate_for_device(ctx.info())?;
    let volume = match &o.volume {
        Some(p) if !scene.volume.source.starts_with("phantom:") => crate::volume::load_file(p)?,
        _ => scene.load_volume()?,
    };

    let pb = spinner(o.progress, 5 + DRAGS.len() as u64);
    pb.set_message(format!("uploading {} and building the grids", volume.source));
    let drags = drag_pixels(o.width, o.height);
    let mut engine = Engine::with_volume(ctx, scene, volume.clone(), o.verify)?;
    pb.inc(1);
    let settings = engine.scene.render.settings();
    let camera = engine.scene.camera;
    pb.set_message("pre-integration table");
    let preintegration_ms = engine.prepare_render(settings.slab)?;
    pb.set_message("rendering the undeformed volume");
    let (before, ms0) = engine.render(&camera, &settings)?;
    pb.inc(1);
    let mut render_ms = vec![ms0];
    let mut render_stats = vec![engine.renderer().last_stats];
    let mut frames = Vec::new();
    for (i, it) in engine.scene.interactions.clone().iter().enumerate() {
        pb.set_message(format!("drag {} of {}: pick, ChainMail, relaxation, inversion", i + 1, DRAGS.len()));
        frames.push(engine.interact(it)?);
        pb.inc(1);
    }
    pb.set_message("idle relaxation");
    frames.push(engine.idle_relaxation()?);
    pb.inc(1);
    pb.set_message("rendering the deformed volume");
    let (after, ms1) = engine.render(&camera, &settings)?;
    render_ms.push(ms1);
    render_stats.push(engine.renderer().last_stats);
    pb.inc(1);
    pb.set_message("the displacement on the visible surface (CPU picker)");
    let surface = SurfaceDisplacement::measure(&engine, &volume, &drags)?;
    pb.inc(1);
    pb.finish_and_clear();
    use crate::render::annotate;
    std::fs::create_dir_all(&o.out).map_err(|e| Error::io(&o.out, e))?;
    let mut written = Vec::new();
    // The renders first: an annotation that fails leaves them written.
    for (name, img) in [("before.png", &before), ("after.png", &after)] {
        let p = o.out.join(name);
        img.write_png(&p)?;
        written.push(p);
    }
    let arrows = annotate::with_arrows(&before, &drags)?;
    let panel = annotate::displacement_panel(surface.width, surface.height, &surface.mm, surface.max_mm)?;
    let side = arrows.beside(&after).beside(&panel);
    for (name, img) in [("displacement.png", &panel), ("side_by_side.png", &side)] {
        let p = o.out.join(name);
        img.write_png(&p)?;
        written.push(p);
    }
    // The pull-back transform, for ITK and 3D Slicer (docs/FORMATS.md).
    written.extend(crate::export::write_transform(&o.out, &mut engine)?);
    let memory = engine.memory()?;
    Ok(DemoReport {
        frames,
        before,
        after,
        render_ms,
        render_stats,
        preintegration_ms,
        written,
        engine,
        memory,
        surface,
    })
}

/// The per-stage table: GPU milliseconds (timestamps) and the work done, then accuracy.
pub fn table(r: &DemoReport) -> String {
    let f = &r.frames;
    let drags: Vec<&FrameReport> = f.iter().filter(|x| x.kind == FrameKind::Drag).collect();
    let sum = |g: &dyn Fn(&FrameReport) -> f64| f.iter().map(g).sum::<f64>();
    let mut s = String::new();
    let dev = r.engine.ctx.info();
    s += &format!("device: {} ({})\n", dev.name, dev.driver_info);
    s += &format!(
        "volume {} ({}x{}x{}), grid {}^3, viewport {}x{}, {} drags ({} hit tissue)\n",
        r.engine.scene.volume.source,
        r.engine.volume_dims.x,
        r.engine.volume_dims.y,
        r.engine.volume_dims.z,
        r.engine.geometry.dims.x,
        r.before.width,
        r.before.height,
        drags.len(),
        drags.iter().filter(|d| d.pick.as_ref().map(|p| p.hit).unwrap_or(false)).count()
    );
    s += &match &r.engine.preset {
        Some(c) => format!("transfer function: {} ({})\n\n", c.name, c.reason),
        None => format!(
            "transfer function: {} (requested)\n\n",
            r.engine.scene.transfer_function.preset.as_deref().unwrap_or("the scene's points")
        ),
    };
    s += "| stage | GPU ms (all frames) | work |\n| --- | ---: | --- |\n";
    s +=
        &format!("| 1 manipulation (pick + grab) | {:.2} | {} drags |\n", sum(&|x| x.manipulation_gpu_ms), drags.len());
    s += &format!(
        "| 2 ChainMail | {:.2} | {} passes, {} moves |\n",
        sum(&|x| x.chainmail_gpu_ms),
        f.iter().map(|x| x.chainmail.passes).sum::<u32>(),
        f.iter().map(|x| x.chainmail.moved_total).sum::<u64>()
    );
    s += &format!(
        "| 3 relaxation | {:.2} | {} passes ({} idle), largest move {:.2e} h |\n",
        sum(&|x| x.relax_gpu_ms),
        f.iter().map(|x| x.relax.passes).sum::<u32>(),
        f.last().map(|x| x.relax.passes).unwrap_or(0),
        f.iter().map(|x| x.relax.peak_max_move_h).fold(0.0, f32::max)
    );
    s += &format!(
        "| 4 inversion | {:.2} | {} frames, at most {} iterations |\n",
        sum(&|x| x.invert_gpu_ms),
        f.len(),
        f.iter().map(|x| x.inverse.iterations_max).max().unwrap_or(0)
    );
    s += &format!(
        "| 5 rendering | {:.2} | 2 frames ({:.2} + {:.2}); pre-integration table {:.2} |\n",
        r.render_ms.iter().sum::<f64>(),
        r.render_ms[0],
        r.render_ms[1],
        r.preintegration_ms
    );
    for (name, st) in ["before", "after"].iter().zip(&r.render_stats) {
        s += &format!("  render {name}: {}\n", st.describe());
    }
    s += &format!(
        "\nmemory:\n  {}\n  {}\n",
        r.memory.forward.describe("forward grid"),
        r.memory.inverse.describe("inverse grid")
    );
    if let Some(last) = f.last() {
        let (v, i) = (&last.violation, &last.inverse);
        s += "\naccuracy after the last frame:\n";
        s += &format!(
            "  links: largest violation {:.3e} h, {} over 1e-4 h; folded elements {}; non-finite {}\n",
            v.max_violation_h, v.violated_links, v.folded, v.non_finite
        );
        s += &format!(
            "  inverse residual over {} evaluated of {} elements: p50 <= {:.2e} h, p99 <= {:.2e} h, max {:.3e} h; {} not converged\n",
            i.evaluated, i.elements, i.p50_residual_h, i.p99_residual_h, i.max_residual_h, i.not_converged
        );
    }
    let sd = &r.surface;
    let ends: Vec<String> = sd.at_drag_end_mm.iter().map(|m| format!("{m:.1}")).collect();
    let px: Vec<String> = sd.at_drag_end_px.iter().map(|p| format!("{p:.0}")).collect();
    s += &format!(
        "  surface displacement (displacement.png): largest {:.1} mm; at each drag's end pixel {} mm, \
         the tissue seen there came {} px on screen ({:.0} ms CPU)\n",
        sd.max_mm,
        ends.join(", "),
        px.join(", "),
        sd.ms
    );
    s
}

/// Where the demo writes by default.
pub fn default_out() -> &'static Path {
    Path::new("out/demo")
}

/// Pixel positions of the scripted drags in a viewport.
pub fn drag_pixels(width: u32, height: u32) -> Vec<(Vec2, Vec2)> {
    DRAGS
        .iter()
        .map(|&(f, t)| {
            let s = Vec2::new(width as f32, height as f32);
            (Vec2::from_array(f) * s, Vec2::from_array(t) * s)
        })
        .collect()
}
