//! `vkdeform bench --table1`: the layout of the paper's Table 1. Rows: ChainMail; ChainMail +
//! relaxation (5 steps); ChainMail + relaxation + illumination. Columns: rendering only, then the
//! grid sizes. A cell is one frame of the demo's first drag from rest (pick, grab, ChainMail,
//! relaxation, checks, inversion) plus one render at the viewport, GPU time from timestamps; fps
//! is 1000 / that. Scenes: the head phantom and the Cranium CT (when `data/cranium.mha` is there).
//! The paper's GeForce 8800 GTX figures are printed beside.

use std::path::PathBuf;

use serde::Serialize;

use super::copy::median;
use super::profile::ProfileBench;
use super::Provenance;
use crate::engine::Engine;
use crate::error::{Error, Result};
use crate::vk::Context;

pub const ROWS: [&str; 3] = ["ChainMail", "CM + Relaxation", "CM + Re. + Illum."];

/// The paper's Table 1 (fps; CT head 256x256x225, viewport 512x512, GeForce 8800 GTX):
/// rendering only, then grids 16³, 32³, 64³, 128³.
pub const PAPER: [(&str, [f64; 5]); 3] = [
    ("ChainMail", [19.5, 16.5, 15.0, 13.5, 8.9]),
    ("CM + Relaxation", [19.5, 15.5, 14.5, 11.5, 7.0]),
    ("CM + Re. + Illum.", [5.0, 4.5, 4.4, 4.2, 3.3]),
];
pub const PAPER_GRIDS: [u32; 4] = [16, 32, 64, 128];

#[derive(Clone, Debug)]
pub struct Table1 {
    pub grids: Vec<u32>,
    /// Viewport, iterations, warm-up, phantom.
    pub base: ProfileBench,
    pub cranium: PathBuf,
}

#[derive(Clone, Debug, Serialize)]
pub struct Cell {
    pub scene: String,
    pub row: &'static str,
    /// None: rendering only.
    pub grid: Option<u32>,
    pub storage: &'static str,
    /// Medians over the timed iterations.
    pub deform_ms: f64,
    pub render_ms: f64,
    pub frame_ms: f64,
    pub fps: f64,
    pub frame_ms_all: Vec<f64>,
}

#[derive(Clone, Debug, Serialize)]
pub struct Table1Report {
    pub provenance: Provenance,
    pub viewport: [u32; 2],
    pub warmup: u32,
    pub iterations: u32,
    pub grids: Vec<u32>,
    pub cells: Vec<Cell>,
    /// Scenes that were skipped, and why.
    pub notes: Vec<String>,
}

impl Table1 {
    pub fn validate(&self) -> Result<()> {
        self.base.validate()?;
        if self.grids.is_empty() || self.grids.iter().any(|&g| !(2..=512).contains(&g)) {
            return Err(Error::input("--grids", format!("each grid must lie in 2..=512, got {:?}", self.grids)));
        }
        Ok(())
    }

    pub fn run(&self, ctx: &Context, mut progress: impl FnMut(&str)) -> Result<Table1Report> {
        self.validate()?;
        let mut scenes = vec![(None, "head phantom".to_string())];
        let mut notes = Vec::new();
        if self.cranium.is_file() {
            scenes.push((Some(self.cranium.clone()), format!("Cranium CT ({})", self.cranium.display())));
        } else {
            notes.push(format!(
                "Cranium CT skipped: {} is missing (scripts/fetch-ct-head.sh fetches it)",
                self.cranium.display()
            ));
        }
        let mut cells = Vec::new();
        for (volume, name) in scenes {
            // Rendering only: the smallest grid at rest, so the inverse grid is the identity.
            let b = ProfileBench { volume: volume.clone(), grid: self.grids[0], ..self.base.clone() };
            let mut e = b.engine(ctx)?;
            e.set_verify(false);
            for (row, illum) in [(0, false), (2, true)] {
                progress(&format!("{name}: rendering only{}", if illum { ", illuminated" } else { "" }));
                let mut render = Vec::new();
                for i in 0..self.base.warmup + self.base.iterations {
                    let ms = render_ms(&mut e, illum)?;
                    if i >= self.base.warmup {
                        render.push(ms);
                    }
                }
                let ms = median(&mut render.clone());
                let rows: &[usize] = if row == 0 { &[0, 1] } else { &[2] };
                for &r in rows {
                    cells.push(Cell {
                        scene: name.clone(),
                        row: ROWS[r],
                        grid: None,
                        storage: storage_of(&e),
                        deform_ms: 0.0,
                        render_ms: ms,
                        frame_ms: ms,
                        fps: 1000.0 / ms.max(1e-9),
                        frame_ms_all: render.clone(),
                    });
                }
            }
            drop(e);
            for &g in &self.grids {
                let b = ProfileBench { volume: volume.clone(), grid: g, ..self.base.clone() };
                let mut e = b.engine(ctx)?;
                e.set_verify(false);
                let drag = e.scene.interactions[0].clone();
                for (r, row) in ROWS.iter().enumerate() {
                    progress(&format!("{name}: {row}, grid {g}^3"));
                    e.scene.pipeline.relax_steps = if r == 0 { 0 } else { 5 };
                    let illum = r == 2;
                    let (mut deform, mut render, mut frame) = (Vec::new(), Vec::new(), Vec::new());
                    for i in 0..self.base.warmup + self.base.iterations {
                        e.reset()?;
                        let f = e.interact(&drag)?;
                        let d = f.manipulation_gpu_ms
                            + f.chainmail_gpu_ms
                            + f.check_gpu_ms
                            + f.relax_gpu_ms
                            + f.invert_gpu_ms;
                        // Warm-up frames skip the render (its pipelines warmed up above).
                        if i < self.base.warmup {
                            continue;
                        }
                        let rm = render_ms(&mut e, illum)?;
                        deform.push(d);
                        render.push(rm);
                        frame.push(d + rm);
                    }
                    let fm = median(&mut frame.clone());
                    cells.push(Cell {
                        scene: name.clone(),
                        row,
                        grid: Some(g),
                        storage: storage_of(&e),
                        deform_ms: median(&mut deform),
                        render_ms: median(&mut render),
                        frame_ms: fm,
                        fps: 1000.0 / fm.max(1e-9),
                        frame_ms_all: frame,
                    });
                }
            }
        }
        Ok(Table1Report {
            provenance: Provenance::of(ctx),
            viewport: [self.base.width, self.base.height],
            warmup: self.base.warmup,
            iterations: self.base.iterations,
            grids: self.grids.clone(),
            cells,
            notes,
        })
    }
}

fn storage_of(e: &Engine) -> &'static str {
    if e.forward.is_bricked() {
        "bricked"
    } else {
        "dense"
    }
}

fn render_ms(e: &mut Engine, illumination: bool) -> Result<f64> {
    let mut settings = e.scene.render.settings();
    settings.illumination = illumination;
    let camera = e.scene.camera;
    Ok(e.render(&camera, &settings)?.1)
}

/// The tables as Markdown: per scene, fps and (ms) per cell, then the paper's figures.
pub fn markdown(r: &Table1Report) -> String {
    let p = &r.provenance;
    let mut s = format!(
        "device: {} ({}), {} build; viewport {}x{}; {} warm-up + {} timed iterations per cell (medians)\n",
        p.device, p.driver, p.profile, r.viewport[0], r.viewport[1], r.warmup, r.iterations
    );
    s += &format!("command: `{}`\n", p.command);
    for n in &r.notes {
        s += &format!("note: {n}\n");
    }
    let mut scenes: Vec<&str> = Vec::new();
    for c in &r.cells {
        if !scenes.contains(&c.scene.as_str()) {
            scenes.push(&c.scene);
        }
    }
    for scene in scenes {
        s += &format!("\n{scene}: fps (frame ms)\n\n| | rendering only |");
        for g in &r.grids {
            s += &format!(" {g}³ |");
        }
        s += "\n| --- | ---: |";
        for _ in &r.grids {
            s += " ---: |";
        }
        s += "\n";
        for row in ROWS {
            s += &format!("| {row} |");
            let cell = |g: Option<u32>| r.cells.iter().find(|c| c.scene == scene && c.row == row && c.grid == g);
            for g in std::iter::once(None).chain(r.grids.iter().map(|&g| Some(g))) {
                match cell(g) {
                    Some(c) => s += &format!(" {:.3} ({:.0}) |", c.fps, c.frame_ms),
                    None => s += " |",
                }
            }
            s += "\n";
        }
    }
    s += "\nThe paper (GeForce 8800 GTX, CT head 256x256x225, 512x512): fps\n\n| | rendering only |";
    for g in PAPER_GRIDS {
        s += &format!(" {g}³ |");
    }
    s += "\n| --- | ---: | ---: | ---: | ---: | ---: |\n";
    for (row, v) in PAPER {
        s += &format!("| {row} | {} |\n", v.map(|x| format!("{x}")).join(" | "));
    }
    s
}

pub fn csv(r: &Table1Report) -> Result<Vec<u8>> {
    let e = |e: csv::Error| Error::Check(format!("CSV: {e}"));
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record([
        "device",
        "driver",
        "profile",
        "command",
        "scene",
        "row",
        "grid",
        "storage",
        "viewport",
        "iterations",
        "deform_ms",
        "render_ms",
        "frame_ms",
        "fps",
        "paper_fps",
    ])
    .map_err(e)?;
    let p = &r.provenance;
    for c in &r.cells {
        let paper = PAPER.iter().find(|(row, _)| *row == c.row).and_then(|(_, v)| match c.grid {
            None => Some(v[0]),
            Some(g) => PAPER_GRIDS.iter().position(|&x| x == g).map(|i| v[i + 1]),
        });
        w.write_record([
            p.device.clone(),
            p.driver.clone(),
            p.profile.into(),
            p.command.clone(),
            c.scene.clone(),
            c.row.into(),
            c.grid.map(|g| g.to_string()).unwrap_or_else(|| "render only".into()),
            c.storage.into(),
            format!("{}x{}", r.viewport[0], r.viewport[1]),
            r.iterations.to_string(),
            format!("{:.3}", c.deform_ms),
            format!("{:.3}", c.render_ms),
            format!("{:.3}", c.frame_ms),
            format!("{:.4}", c.fps),
            paper.map(|x| x.to_string()).unwrap_or_default(),
        ])
        .map_err(e)?;
    }
    w.into_inner().map_err(|e| Error::Check(format!("CSV: {e}")))
}
