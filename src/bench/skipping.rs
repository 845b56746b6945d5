//! `bench --skipping`: the renderer with and without empty-space skipping, on the demo's volume
//! at rest and after the demo's drags (tissue pushed into air and air into tissue), per mode
//! and viewport: GPU ms (median), samples taken and skipped, rays stopped early, and the PSNR of
//! the skipped image against the unskipped one.

use std::path::PathBuf;

use serde::Serialize;

use super::Provenance;
use crate::demo::{self, DemoOptions};
use crate::engine::Engine;
use crate::error::{Error, Result};
use crate::scene::Storage;
use crate::stages::render::{RenderMode, RenderStats};
use crate::vk::Context;

#[derive(Clone, Debug)]
pub struct SkippingBench {
    pub volume: Option<PathBuf>,
    pub grid: u32,
    pub sizes: Vec<u32>,
    pub iterations: u32,
    pub illumination: bool,
    pub storage: Option<Storage>,
    pub memory_budget: Option<f64>,
}

#[derive(Clone, Debug, Serialize)]
pub struct SkippingRow {
    /// `rest` or `deformed` (after the demo's drags and its idle relaxation).
    pub state: &'static str,
    pub mode: &'static str,
    pub size: u32,
    pub off_ms: f64,
    pub on_ms: f64,
    pub speedup: f64,
    pub off: RenderStats,
    pub on: RenderStats,
    /// Samples without skipping over samples with it.
    pub sample_ratio: f64,
    /// The skipped image against the unskipped one (infinite: identical).
    pub psnr_db: f64,
    pub max_channel_diff: f32,
}

#[derive(Clone, Debug, Serialize)]
pub struct SkippingReport {
    pub provenance: Provenance,
    pub volume: String,
    pub grid: u32,
    pub illumination: bool,
    pub iterations: u32,
    pub rows: Vec<SkippingRow>,
}

impl SkippingBench {
    pub fn validate(&self) -> Result<()> {
        if self.sizes.is_empty() || self.sizes.iter().any(|s| !(16..=4096).contains(s)) {
            return Err(Error::input(
                "--viewports",
                format!("viewport sizes must lie in 16..=4096, got {:?}", self.sizes),
            ));
        }
        if !(1..=100).contains(&self.iterations) {
            return Err(Error::input("--iterations", format!("must lie in 1..=100, got {}", self.iterations)));
        }
        Ok(())
    }

    pub fn run(&self, ctx: &Context, mut progress: impl FnMut(&str)) -> Result<SkippingReport> {
        self.validate()?;
        let o = DemoOptions {
            volume: self.volume.clone(),
            grid: self.grid,
            illumination: self.illumination,
            storage: self.storage,
            memory_budget: self.memory_budget,
            progress: false,
            ..DemoOptions::default()
        };
        let scene = demo::scene_for(&o);
        scene.validate()?;
        scene.validate_for_device(ctx.info())?;
        let volume = match &o.volume {
            Some(p) if !scene.volume.source.starts_with("phantom:") => crate::volume::load_file(p)?,
            _ => scene.load_volume()?,
        };
        let source = volume.source.clone();
        let mut engine = Engine::with_volume(ctx.clone(), scene, volume, false)?;
        let mut rows = Vec::new();
        for state in ["rest", "deformed"] {
            if state == "deformed" {
                progress("the demo's drags");
                for it in engine.scene.interactions.clone() {
                    engine.interact(&it)?;
                }
                engine.idle_relaxation()?;
            }
            for mode in [RenderMode::Slices, RenderMode::Raycast] {
                for &size in &self.sizes {
                    progress(&format!("{state}, {mode:?}, {size}²"));
                    rows.push(self.row(&mut engine, state, mode, size)?);
                }
            }
        }
        Ok(SkippingReport {
            provenance: Provenance::of(ctx),
            volume: source,
            grid: self.grid,
            illumination: self.illumination,
            iterations: self.iterations,
            rows,
        })
    }

    fn row(&self, engine: &mut Engine, state: &'static str, mode: RenderMode, size: u32) -> Result<SkippingRow> {
        let camera = engine.scene.camera;
        let mut s = engine.scene.render.settings();
        s.mode = mode;
        s.width = size;
        s.height = size;
        s.illumination = self.illumination;
        let mut measure = |skip: bool| -> Result<(crate::render::png::RgbaImage, f64, RenderStats)> {
            s.skip = skip;
            let (image, _) = engine.render(&camera, &s)?; // warm-up
            let mut ms = Vec::new();
            for _ in 0..self.iterations {
                ms.push(engine.render(&camera, &s)?.1);
            }
            ms.sort_by(f64::total_cmp);
            Ok((image, ms[ms.len() / 2], engine.renderer().last_stats))
        };
        let (a, off_ms, off) = measure(false)?;
        let (b, on_ms, on) = measure(true)?;
        Ok(SkippingRow {
            state,
            mode: if mode == RenderMode::Slices { "slices" } else { "raycast" },
            size,
            off_ms,
            on_ms,
            speedup: off_ms / on_ms.max(1e-9),
            off,
            on,
            sample_ratio: off.samples as f64 / (on.samples as f64).max(1.0),
            psnr_db: b.psnr(&a),
            max_channel_diff: b.max_channel_diff(&a),
        })
    }
}

pub fn markdown(r: &SkippingReport) -> String {
    let p = &r.provenance;
    let mut s = format!(
        "Empty-space skipping on {} (grid {}³, illumination {}), {} ({}), {} build; \
         medians of {} renders; `{}`\n\n",
        r.volume, r.grid, r.illumination, p.device, p.driver, p.profile, r.iterations, p.command
    );
    s.push_str(
        "| state | mode | size | off ms | on ms | speed-up | samples off | samples on | fewer | skipped | \
         stopped early | empty cells | PSNR dB |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for w in &r.rows {
        let psnr = if w.psnr_db.is_infinite() { "identical".to_string() } else { format!("{:.1}", w.psnr_db) };
        let empty = if w.on.cells > 0 {
            format!("{:.0} %", 100.0 * w.on.empty_cells as f64 / w.on.cells as f64)
        } else {
            "-".into()
        };
        let stopped =
            if w.mode == "raycast" { format!("{:.0} %", 100.0 * w.on.terminated_fraction()) } else { "-".into() };
        s.push_str(&format!(
            "| {} | {} | {}² | {:.1} | {:.1} | {:.2}× | {} | {} | {:.2}× | {} | {} | {} | {} |\n",
            w.state,
            w.mode,
            w.size,
            w.off_ms,
            w.on_ms,
            w.speedup,
            w.off.samples,
            w.on.samples,
            w.sample_ratio,
            w.on.skipped,
            stopped,
            empty,
            psnr
        ));
    }
    s
}
