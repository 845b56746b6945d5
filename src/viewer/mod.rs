//! `vkdeform view`: a window where a left drag deforms the volume and the deformed volume is
//! shown as it gives, the paper's interactive system.
//!
//! Each frame: the inputs of the frame (live, or from a `--replay` file), the drag's stages
//! (pick, ChainMail, relaxation, inversion) while the left button is down, the render into the
//! renderer's target, and the presenter's copy of it into the window's swapchain. No frame
//! reads anything back except the stages' own batch logs; a screenshot (S) renders once more
//! with a read-back.

mod events;
pub mod replay;
pub mod resolution;

use std::path::PathBuf;
use std::time::Instant;

use raw_window_handle::{HasDisplayHandle, HasWindowHandle};
use winit::dpi::PhysicalSize;
use winit::event_loop::{ActiveEventLoop, EventLoop};
use winit::window::Window;

use crate::engine::{Engine, FrameReport};
use crate::error::{Error, Result};
use crate::scene::Scene;
use crate::stages::render::RenderMode;
use crate::vk::swapchain::{surface_extensions, PresentOutcome, Presenter, SWAPCHAIN_EXTENSION};
use crate::vk::{Context, ContextOptions};
use crate::volume::Volume;
use replay::{Button, Event, Input, Replay};
use resolution::InteractiveResolution;

/// The key list, as `H` prints it and the README shows it.
pub const KEY_HELP: &str = "\
left drag        deform: pick the tissue under the cursor and pull it (ChainMail, relaxation, inversion)
right drag       orbit the camera (or Alt + left drag)
wheel            zoom
R                relaxation on/off (idle relaxation runs after each drag while on)
L                illumination on/off
M                ray casting / slices (the paper's)
G                next grid resolution (16, 32, 64 elements per axis)
Backspace        reset the deformation
S                save a screenshot PNG
H                show this help
Esc              quit";

/// Grid resolutions `G` cycles through.
pub const GRIDS: [u32; 3] = [16, 32, 64];

pub struct ViewerOptions {
    pub scene: Scene,
    /// Window inner size (a replay's own size wins).
    pub window: [u32; 2],
    pub replay: Option<PathBuf>,
    pub record: Option<PathBuf>,
    /// Folder for screenshots.
    pub out: PathBuf,
    /// Frames per second to hold while a drag or an orbit is in progress (the render
    /// resolution drops to fit; full resolution once the input rests).
    pub fps: f32,
}

/// What a viewer session did.
#[derive(Debug, Default)]
pub struct ViewerReport {
    pub frames: u64,
    pub presented: u64,
    pub drags: u64,
    pub chainmail_passes: u64,
    pub screenshots: Vec<PathBuf>,
    /// Swapchains made again (resize, out of date, suboptimal).
    pub swapchains: u64,
    /// The window title of the last frame (the live figures).
    pub last_title: String,
    pub recorded: Option<PathBuf>,
    pub validation_messages: Vec<String>,
    /// Frames (drag steps and idle relaxations) that ended with a link over 1e-4 h, and the
    /// largest violation any frame ended with, in h.
    pub frames_over_tolerance: u64,
    pub max_violation_h: f32,
    /// Wall ms of each frame rendered while a drag or an orbit was in progress, and the
    /// render sizes those frames used.
    pub interactive_frame_ms: Vec<f64>,
    pub interactive_sizes: Vec<[u32; 2]>,
}

/// Figures for the title.
#[derive(Default, Clone)]
struct Figures {
    frame_ms: f64,
    pick_ms: f64,
    chainmail_ms: f64,
    relax_ms: f64,
    invert_ms: f64,
    render_ms: f64,
    /// ChainMail passes of the last drag (press to release).
    drag_passes: u64,
    bricks: Option<(u32, u32)>,
    /// The render size of the last frame, and whether it was an interactive one.
    resolution: [u32; 2],
    interactive: bool,
}

struct Live {
    // Drop order: the presenter (swapchain, surface) before the window, the engine before
    // the context.
    presenter: Presenter,
    engine: Engine,
    ctx: Context,
    window: Window,
}

struct App {
    options: ContextOptions,
    scene: Scene,
    volume: Volume,
    window_size: [u32; 2],
    replay: Option<Replay>,
    record: Option<(PathBuf, Replay)>,
    out: PathBuf,
    live: Option<Live>,
    error: Option<Error>,
    report: ViewerReport,
    // Input state.
    pending: Vec<Input>,
    cursor: [f32; 2],
    left: bool,
    right: bool,
    alt: bool,
    drag_last: Option<[f32; 2]>,
    orbit_last: Option<[f32; 2]>,
    relax_steps: u32,
    relax_on: bool,
    grid: usize,
    frame: u64,
    dirty: bool,
    figures: Figures,
    started: Instant,
    resolution: InteractiveResolution,
}

/// Runs the viewer until Esc, the window closes or the replay ends.
pub fn run(options: ContextOptions, o: ViewerOptions) -> Result<ViewerReport> {
    let replay = o.replay.as_deref().map(Replay::load).transpose()?;
    let window = replay.as_ref().map(|r| r.window).unwrap_or(o.window);
    if let Some(p) = &o.record {
        let dir = p.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(std::path::Path::new("."));
        if !dir.is_dir() {
            return Err(Error::input("--record", format!("folder {} does not exist", dir.display())));
        }
    }
    o.scene.validate()?;
    let volume = o.scene.load_volume()?;
    let grid = GRIDS.iter().position(|&g| g == o.scene.grid.dims[0]).unwrap_or(1);
    let event_loop = EventLoop::new().map_err(|e| {
        Error::NoDevice(format!(
            "cannot open a window ({e}); the viewer needs a display: set DISPLAY, or run it under `xvfb-run` (package xvfb)"
        ))
    })?;
    let relax_steps = o.scene.pipeline.relax_steps.max(1);
    let mut app = App {
        options,
        scene: o.scene,
        volume,
        window_size: window,
        record: o.record.map(|p| (p, Replay::new(window))),
        replay,
        out: o.out,
        live: None,
        error: None,
        report: ViewerReport::default(),
        pending: Vec::new(),
        cursor: [0.0; 2],
        left: false,
        right: false,
        alt: false,
        drag_last: None,
        orbit_last: None,
        relax_steps,
        relax_on: true,
        grid,
        frame: 0,
        dirty: true,
        figures: Figures::default(),
        started: Instant::now(),
        resolution: InteractiveResolution::new(o.fps),
    };
    event_loop.run_app(&mut app).map_err(|e| Error::Check(format!("the window's event loop failed: {e}")))?;
    if let Some(e) = app.error.take() {
        return Err(e);
    }
    if let Some(live) = &app.live {
        live.ctx.wait_idle()?;
        app.report.validation_messages = live.ctx.validation_messages();
    }
    if let Some((path, rec)) = &app.record {
        let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(std::path::Path::new("."));
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("replay.json");
        crate::export::write_atomic(dir, name, &rec.to_json()?)?;
        app.report.recorded = Some(path.clone());
    }
    app.report.frames = app.frame;
    Ok(std::mem::take(&mut app.report))
}

impl App {
    fn open(&mut self, event_loop: &ActiveEventLoop) -> Result<()> {
        let attrs = Window::default_attributes()
            .with_title("vkdeform")
            .with_inner_size(PhysicalSize::new(self.window_size[0], self.window_size[1]));
        let window =
            event_loop.create_window(attrs).map_err(|e| Error::NoDevice(format!("cannot create a window: {e}")))?;
        let display = window.display_handle().map_err(|e| Error::NoDevice(format!("no display handle: {e}")))?.as_raw();
        let handle = window.window_handle().map_err(|e| Error::NoDevice(format!("no window handle: {e}")))?.as_raw();
        let ctx = Context::with_extensions(&self.options, &surface_extensions(display)?, &[SWAPCHAIN_EXTENSION])?;
        let engine = Engine::with_volume(ctx.clone(), self.scene.clone(), self.volume.clone(), false)?;
        let size = window.inner_size();
        let presenter = Presenter::new(&ctx, display, handle, [size.width, size.height])?;
        println!("vkdeform view: {} (H: help)", ctx.info().name);
        self.live = Some(Live { presenter, engine, ctx, window });
        Ok(())
    }

    fn engine(&mut self) -> &mut Engine {
        &mut self.live.as_mut().expect("open").engine
    }

    /// Window pixel to render-target pixel (the frame is shown aspect-fit, centred).
    fn to_render(&self, p: [f32; 2]) -> glam::Vec2 {
        let live = self.live.as_ref().expect("open");
        let [dw, dh] = live.presenter.extent();
        let r = &live.engine.scene.render;
        let (sw, sh) = (r.width as f32, r.height as f32);
        let scale = (dw as f32 / sw).min(dh as f32 / sh).max(1e-6);
        let (x0, y0) = ((dw as f32 - sw * scale) / 2.0, (dh as f32 - sh * scale) / 2.0);
        glam::Vec2::new((p[0] - x0) / scale, (p[1] - y0) / scale)
    }

    fn apply(&mut self, input: Input, event_loop: &ActiveEventLoop) -> Result<()> {
        if let Some((_, rec)) = &mut self.record {
            rec.events.push(Event { frame: self.frame, input: input.clone() });
        }
        match input {
            Input::Cursor { x, y } => self.cursor = [x, y],
            Input::Button { button: Button::Left, pressed } => {
                self.left = pressed;
                if pressed && !self.alt {
                    self.drag_last = Some(self.cursor);
                    self.figures.drag_passes = 0;
                } else if pressed {
                    self.orbit_last = Some(self.cursor);
                } else {
                    let was_drag = self.drag_last.take().is_some();
                    self.orbit_last = None;
                    if was_drag {
                        self.after_drag()?;
                    }
                }
            }
            Input::Button { button: Button::Right, pressed } => {
                self.right = pressed;
                self.orbit_last = if pressed { Some(self.cursor) } else { None };
            }
            Input::Wheel { lines } => {
                let cam = &mut self.engine().scene.camera;
                cam.distance = (cam.distance * 0.9f32.powf(lines)).clamp(0.3, 10.0);
            }
            Input::Key { key } => match key.as_str() {
                "R" => {
                    self.relax_on = !self.relax_on;
                    let steps = if self.relax_on { self.relax_steps } else { 0 };
                    self.engine().scene.pipeline.relax_steps = steps;
                    println!("relaxation {}", if self.relax_on { "on" } else { "off" });
                }
                "L" => {
                    let r = &mut self.engine().scene.render;
                    r.illumination = !r.illumination;
                    println!("illumination {}", if r.illumination { "on" } else { "off" });
                }
                "M" => {
                    let r = &mut self.engine().scene.render;
                    r.mode = match r.mode {
                        RenderMode::Slices => RenderMode::Raycast,
                        RenderMode::Raycast => RenderMode::Slices,
                    };
                    println!("render mode {:?}", r.mode);
                }
                "G" => self.next_grid()?,
                "Backspace" => {
                    self.engine().reset()?;
                    self.figures.bricks = None;
                    println!("deformation reset");
                }
                "S" => self.screenshot()?,
                "H" => println!("{KEY_HELP}"),
                "Escape" => event_loop.exit(),
                "Alt" => self.alt = true,
                "AltUp" => self.alt = false,
                _ => {}
            },
            Input::Resize { width, height } => {
                if self.replay.is_some() {
                    let live = self.live.as_ref().expect("open");
                    let _ = live.window.request_inner_size(PhysicalSize::new(width, height));
                }
            }
        }
        self.dirty = true;
        Ok(())
    }

    /// After a drag: idle relaxation (when on) and the brick count.
    fn after_drag(&mut self) -> Result<()> {
        if self.relax_on && self.engine().scene.pipeline.relax_idle_max_passes > 0 {
            let f = self.engine().idle_relaxation()?;
            self.note_links(&f);
            self.figures.relax_ms = f.relax_gpu_ms;
            self.figures.invert_ms = f.invert_gpu_ms;
        }
        let e = self.engine();
        if e.forward.is_bricked() {
            let m = e.memory()?;
            self.figures.bricks = Some((m.forward.bricks_resident, m.forward.bricks_total));
        }
        Ok(())
    }

    fn next_grid(&mut self) -> Result<()> {
        self.grid = (self.grid + 1) % GRIDS.len();
        let g = GRIDS[self.grid];
        let live = self.live.as_mut().expect("open");
        let mut scene = live.engine.scene.clone();
        scene.grid.dims = [g; 3];
        live.ctx.wait_idle()?;
        live.engine = Engine::with_volume(live.ctx.clone(), scene, self.volume.clone(), false)?;
        self.figures.bricks = None;
        println!("grid {g}^3");
        Ok(())
    }

    fn screenshot(&mut self) -> Result<()> {
        std::fs::create_dir_all(&self.out).map_err(|e| Error::io(&self.out, e))?;
        let e = self.engine();
        let (camera, settings) = (e.scene.camera, e.scene.render.settings());
        let (image, _) = e.render(&camera, &settings)?;
        let path = self.out.join(format!("screenshot-{:03}.png", self.report.screenshots.len()));
        image.write_png(&path)?;
        println!("wrote {}", path.display());
        self.report.screenshots.push(path);
        Ok(())
    }

    /// The session's link figures: a frame counts when it ended with a link over tolerance.
    fn note_links(&mut self, f: &FrameReport) {
        let v = &f.violation;
        self.report.frames_over_tolerance += u64::from(v.violated_links > 0);
        self.report.max_violation_h = self.report.max_violation_h.max(v.max_violation_h);
    }

    fn note_drag(&mut self, f: &FrameReport) {
        self.note_links(f);
        self.report.drags += 1;
        self.report.chainmail_passes += u64::from(f.chainmail.passes);
        self.figures.drag_passes += u64::from(f.chainmail.passes);
        self.figures.pick_ms = f.manipulation_gpu_ms;
        self.figures.chainmail_ms = f.chainmail_gpu_ms;
        self.figures.relax_ms = f.relax_gpu_ms;
        self.figures.invert_ms = f.invert_gpu_ms;
    }

    /// One frame: inputs, the drag's stages, the render and the present.
    fn frame(&mut self, event_loop: &ActiveEventLoop) -> Result<()> {
        let t0 = Instant::now();
        self.frame += 1;
        let inputs: Vec<Input> = match &self.replay {
            Some(r) => r.events.iter().filter(|e| e.frame == self.frame).map(|e| e.input.clone()).collect(),
            None => std::mem::take(&mut self.pending),
        };
        for i in inputs {
            self.apply(i, event_loop)?;
        }
        // Orbit: right drag, or Alt + left drag.
        if let Some(last) = self.orbit_last {
            let (dx, dy) = (self.cursor[0] - last[0], self.cursor[1] - last[1]);
            if dx != 0.0 || dy != 0.0 {
                let cam = &mut self.engine().scene.camera;
                cam.azimuth = (cam.azimuth + dx * 0.4).rem_euclid(360.0);
                cam.elevation = (cam.elevation - dy * 0.4).clamp(-89.0, 89.0);
                self.orbit_last = Some(self.cursor);
            }
        }
        // The drag: from where the cursor was to where it is, every frame it moved.
        if let Some(last) = self.drag_last {
            if last != self.cursor {
                let (from, to) = (self.to_render(last), self.to_render(self.cursor));
                let f = self.engine().drag(from, to, false)?;
                self.note_drag(&f);
                self.drag_last = Some(self.cursor);
            }
        }
        // While a drag or an orbit is in progress: the resolution that holds the frame budget.
        let interacting = self.drag_last.is_some() || self.orbit_last.is_some();
        let (camera, mut settings) = {
            let e = self.engine();
            (e.scene.camera, e.scene.render.settings())
        };
        if interacting && self.resolution.fps > 0.0 {
            [settings.width, settings.height] = self.resolution.size([settings.width, settings.height]);
        }
        self.figures.resolution = [settings.width, settings.height];
        self.figures.interactive = interacting;
        self.figures.render_ms = self.engine().render_for_display(&camera, &settings)?;
        let live = self.live.as_mut().expect("open");
        let size = live.window.inner_size();
        if size.width > 0 && size.height > 0 && [size.width, size.height] != live.presenter.extent() {
            // Resized: some window systems report it through the swapchain (out of date,
            // suboptimal), X11 on lavapipe only through the window; either way, make it again.
            live.presenter.recreate([size.width, size.height])?;
            self.report.swapchains += 1;
            println!("window {}x{}", size.width, size.height);
        }
        let source = live.engine.displayed(settings.mode).ok_or_else(|| Error::Check("nothing rendered".into()))?;
        match live.presenter.present(&live.ctx, source, [size.width, size.height])? {
            PresentOutcome::Presented => self.report.presented += 1,
            PresentOutcome::Recreated => {
                self.report.swapchains += 1;
                self.dirty = true;
            }
            PresentOutcome::Hidden => {}
        }
        self.figures.frame_ms = t0.elapsed().as_secs_f64() * 1e3;
        if interacting {
            if self.resolution.fps > 0.0 {
                self.resolution.update(self.figures.frame_ms, self.figures.render_ms);
            }
            self.report.interactive_frame_ms.push(self.figures.frame_ms);
            self.report.interactive_sizes.push(self.figures.resolution);
        }
        let title = self.title();
        self.live.as_ref().expect("open").window.set_title(&title);
        self.report.last_title = title;
        if let Some(r) = &self.replay {
            if self.frame > r.last_frame() {
                event_loop.exit();
            }
        }
        Ok(())
    }

    fn title(&self) -> String {
        let f = &self.figures;
        let e = &self.live.as_ref().expect("open").engine;
        let bricks = match f.bricks {
            Some((r, t)) => format!(" | bricks {r} of {t}"),
            None if e.forward.is_bricked() => " | bricked".to_string(),
            None => String::new(),
        };
        format!(
            "vkdeform | {:.2} fps | pick {:.1} ms, ChainMail {:.1} ms ({} passes this drag), relax {:.1} ms, \
             invert {:.1} ms, render {:.1} ms at {}x{}{} | grid {}^3{bricks} | relax {} | H: help",
            1000.0 / f.frame_ms.max(1e-3),
            f.pick_ms,
            f.chainmail_ms,
            f.drag_passes,
            f.relax_ms,
            f.invert_ms,
            f.render_ms,
            f.resolution[0],
            f.resolution[1],
            if f.interactive && self.resolution.fps > 0.0 {
                format!(" (interactive, {:.0} fps target)", self.resolution.fps)
            } else {
                String::new()
            },
            e.geometry.dims.x,
            if self.relax_on { "on" } else { "off" },
        )
    }

    fn fail(&mut self, e: Error, event_loop: &ActiveEventLoop) {
        if self.error.is_none() {
            self.error = Some(e);
        }
        event_loop.exit();
    }
}
