//! `vkdeform bench bricks`: what bricking buys. The same local grab on the head phantom, with
//! the same move in units of h (so the same element count in reach), on grids of several sizes,
//! bricked and (where it fits) dense. Per frame: GPU milliseconds of every stage (timestamps),
//! wall milliseconds, the elements ChainMail moved, and the memory resident against dense.
//! Timings on lavapipe are CPU timings: compare them as ratios within one run.

use std::time::Instant;

use glam::Vec3;
use serde::Serialize;

use crate::engine::{Engine, FrameReport, MemoryReport};
use crate::error::{Error, Result};
use crate::scene::{GridSpec, Interaction, PipelineSpec, Scene, Storage, TransferFunctionSpec, VolumeSpec};
use crate::vk::Context;

#[derive(Clone, Debug)]
pub struct BricksBench {
    /// Grid elements per axis, one run each.
    pub sizes: Vec<u32>,
    /// Also run dense grids up to this size (a dense grid beyond the device's limits is
    /// reported as refused, not run).
    pub dense_up_to: u32,
    /// Frames (grabs) per run, alternately down and back up; the table reports the first
    /// (a push from rest) and the mean of the others.
    pub frames: u32,
    /// The grab's move, in units of h (the same reach in elements at every size).
    pub move_h: f32,
    /// Where the grab takes hold (rest model coordinates).
    pub at: [f32; 3],
    pub brick: Option<u32>,
    pub memory_budget: Option<f64>,
    pub phantom_size: u32,
    /// One soft material everywhere instead of the head's deformation transfer function: the
    /// reach in elements is then the same at every size, by construction.
    pub uniform: bool,
}

impl Default for BricksBench {
    fn default() -> Self {
        Self {
            sizes: vec![64, 256, 512],
            dense_up_to: 256,
            frames: 1,
            move_h: 2.0,
            // The left cheek's soft tissue, below the skin.
            at: [0.36, 0.84, 0.42],
            brick: None,
            memory_budget: None,
            phantom_size: 128,
            uniform: false,
        }
    }
}

/// One run: a grid size and a storage.
#[derive(Clone, Debug, Serialize)]
pub struct BricksRun {
    pub size: u32,
    pub storage: &'static str,
    /// None when the run could not be made (the reason is in `refused`).
    pub frames: Vec<FrameCost>,
    pub memory: Option<MemoryReport>,
    pub refused: Option<String>,
    /// Seconds to build the engine (tissue classification over the whole grid included).
    pub setup_s: f64,
    /// Peak resident set size of the process over this run (setup and frames), bytes; on
    /// lavapipe device memory is host memory and counts. None where /proc cannot say.
    pub peak_rss_bytes: Option<u64>,
    /// Device memory the grids reserved (pools at capacity, page tables, bookkeeping), bytes.
    pub reserved_bytes: u64,
}

#[derive(Clone, Debug, Serialize)]
pub struct FrameCost {
    pub gpu_ms: f64,
    pub manipulation_ms: f64,
    pub chainmail_ms: f64,
    pub relax_ms: f64,
    pub invert_ms: f64,
    pub wall_ms: f64,
    pub chainmail_passes: u32,
    pub chainmail_moves: u64,
    /// Elements the whole deformation so far displaced (non-zero displacement).
    pub reach: Option<u64>,
    pub status: String,
}

impl BricksRun {
    /// The first frame: the push from rest that the ratios compare.
    pub fn first(&self) -> Option<&FrameCost> {
        self.frames.first()
    }

    /// Mean GPU ms of the frames after the first.
    pub fn later_mean_ms(&self) -> Option<f64> {
        let later = &self.frames.get(1..)?;
        (!later.is_empty()).then(|| later.iter().map(|f| f.gpu_ms).sum::<f64>() / later.len() as f64)
    }
}

impl BricksBench {
    pub fn validate(&self) -> Result<()> {
        if self.sizes.is_empty() || self.sizes.iter().any(|&s| !(8..=1024).contains(&s)) {
            return Err(Error::input("--sizes", format!("each size must lie in 8..=1024, got {:?}", self.sizes)));
        }
        if !(1..=100).contains(&self.frames) {
            return Err(Error::input("--frames", format!("must lie in 1..=100, got {}", self.frames)));
        }
        if !self.move_h.is_finite() || self.move_h <= 0.0 || self.move_h > 64.0 {
            return Err(Error::input("--move-h", format!("must lie in (0, 64], got {}", self.move_h)));
        }
        Ok(())
    }

    /// The scene of one run: `frames` grabs at `at`, alternating up and down by `move_h` h.
    pub fn scene(&self, size: u32, storage: Storage) -> Scene {
        let h = 1.0 / size as f32;
        let interactions = (0..self.frames)
            .map(|i| {
                let sign = if i % 2 == 0 { -1.0 } else { 1.0 };
                Interaction::grab(self.at, (Vec3::new(0.0, 0.0, sign * self.move_h * h)).to_array(), false)
            })
            .collect();
        let mut grid = GridSpec::new([size; 3]);
        grid.storage = storage;
        grid.brick = self.brick;
        if let Some(b) = self.memory_budget {
            grid.memory_budget = Some(b);
        }
        Scene {
            volume: VolumeSpec {
                source: "phantom:head".into(),
                size: Some([self.phantom_size; 3]),
                spacing: Some([1.0; 3]),
                dims: None,
                voxel_type: None,
                endian: None,
            },
            grid,
            materials: if self.uniform {
                vec![crate::grid::Material {
                    name: "soft".into(),
                    range: None,
                    amin: 0.8,
                    amax: 1.25,
                    shear: 0.15,
                    fixed: false,
                }]
            } else {
                vec![]
            },
            interactions,
            pipeline: PipelineSpec { relax_idle_max_passes: 0, ..PipelineSpec::default() },
            transfer_function: TransferFunctionSpec { preset: Some("ct-head".into()), points: None },
            camera: Default::default(),
            render: Default::default(),
            base_dir: Default::default(),
        }
    }

    /// Runs every size, bricked and (up to `dense_up_to`) dense; `progress` gets a line per run.
    pub fn run(&self, ctx: &Context, mut progress: impl FnMut(&str)) -> Result<Vec<BricksRun>> {
        self.validate()?;
        let mut out = Vec::new();
        for &size in &self.sizes {
            let mut storages = vec![Storage::Bricked];
            if size <= self.dense_up_to {
                storages.push(Storage::Dense);
            }
            for storage in storages {
                let name = if storage == Storage::Dense { "dense" } else { "bricked" };
                progress(&format!("{size}^3 {name}"));
                out.push(self.run_one(ctx, size, storage, name)?);
            }
        }
        Ok(out)
    }

    fn run_one(&self, ctx: &Context, size: u32, storage: Storage, name: &'static str) -> Result<BricksRun> {
        let scene = self.scene(size, storage);
        let mut run = BricksRun {
            size,
            storage: name,
            frames: vec![],
            memory: None,
            refused: None,
            setup_s: 0.0,
            peak_rss_bytes: None,
            reserved_bytes: 0,
        };
        // The peak of this run alone: the previous run's engine is dropped by now.
        let reset = super::process::reset_peak_rss();
        let mut peak = 0u64;
        let t0 = Instant::now();
        let mut engine = match Engine::new(ctx.clone(), scene, false) {
            Ok(e) => e,
            Err(e) if e.is_user_input() => {
                run.refused = Some(e.to_string());
                return Ok(run);
            }
            Err(e) => return Err(e),
        };
        run.setup_s = t0.elapsed().as_secs_f64();
        for it in engine.scene.interactions.clone() {
            let t = Instant::now();
            let f = engine.interact(&it)?;
            let wall_ms = t.elapsed().as_secs_f64() * 1e3;
            run.frames.push(cost(&f, wall_ms));
            if run.frames.len() == 1 && size <= 256 {
                // The first frame's reach: a read-back of the whole grid, outside the timing
                // (beyond 256^3 the dense copy on the host would be too large) and outside the
                // peak RSS (the dense copy is the bench's, not what a user pays).
                peak = peak.max(super::process::peak_rss_bytes().unwrap_or(0));
                let field = engine.read_forward()?;
                let reach = field.texels.iter().filter(|t| t[0] != 0.0 || t[1] != 0.0 || t[2] != 0.0).count() as u64;
                run.frames[0].reach = Some(reach);
                drop(field);
                super::process::reset_peak_rss();
            }
        }
        let m = engine.memory()?;
        run.reserved_bytes = m.forward.reserved_bytes + m.inverse.reserved_bytes;
        run.memory = Some(m);
        peak = peak.max(super::process::peak_rss_bytes().unwrap_or(0));
        run.peak_rss_bytes = (reset && peak > 0).then_some(peak);
        Ok(run)
    }
}

fn cost(f: &FrameReport, wall_ms: f64) -> FrameCost {
    FrameCost {
        gpu_ms: f.manipulation_gpu_ms + f.chainmail_gpu_ms + f.relax_gpu_ms + f.invert_gpu_ms,
        manipulation_ms: f.manipulation_gpu_ms,
        chainmail_ms: f.chainmail_gpu_ms,
        relax_ms: f.relax_gpu_ms,
        invert_ms: f.invert_gpu_ms,
        wall_ms,
        chainmail_passes: f.chainmail.passes,
        chainmail_moves: f.chainmail.moved_total,
        reach: None,
        status: format!("{:?}", f.status),
    }
}

/// The markdown table of a bench, with the ratios against the smallest bricked size.
pub fn table(runs: &[BricksRun], device: &str) -> String {
    let mib = |b: u64| b as f64 / 1048576.0;
    let mut s = format!("device: {device}\n\n");
    s += "| grid | storage | frame 1 GPU ms | ChainMail / relax / invert ms | wall ms | passes | moves | reach (elements) | later frames GPU ms | forward resident MiB | of dense | peak bricks | inverse resident MiB | setup s | peak RSS MiB | device reserved MiB |\n";
    s += "| --- | --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |\n";
    for r in runs {
        let Some(f) = r.first() else {
            s += &format!(
                "| {0}^3 | {1} | refused: {2} | | | | | | | | | | | | | |\n",
                r.size,
                r.storage,
                r.refused.as_deref().unwrap_or("no frames")
            );
            continue;
        };
        let reach = f.reach.map(|x| x.to_string()).unwrap_or_else(|| "-".into());
        let later = r.later_mean_ms().map(|x| format!("{x:.2}")).unwrap_or_else(|| "-".into());
        let m = r.memory.as_ref().expect("a run with frames has memory");
        s += &format!(
            "| {}^3 | {} | {:.2} | {:.2} / {:.2} / {:.2} | {:.1} | {} | {} | {} | {} | {:.2} | {:.2}% | {} | {:.2} | {:.1} | {} | {:.1} |\n",
            r.size,
            r.storage,
            f.gpu_ms,
            f.chainmail_ms,
            f.relax_ms,
            f.invert_ms,
            f.wall_ms,
            f.chainmail_passes,
            f.chainmail_moves,
            reach,
            later,
            mib(m.forward.resident_bytes),
            100.0 * m.forward.resident_fraction(),
            if m.forward.storage == "dense" { "-".to_string() } else { m.forward.bricks_peak.to_string() },
            mib(m.inverse.resident_bytes),
            r.setup_s,
            r.peak_rss_bytes.map(|b| format!("{:.0}", mib(b))).unwrap_or_else(|| "-".into()),
            mib(r.reserved_bytes)
        );
    }
    let bricked: Vec<&BricksRun> = runs.iter().filter(|r| r.storage == "bricked" && r.first().is_some()).collect();
    if let Some(base) = bricked.first() {
        let b = base.first().expect("filtered");
        s += &format!("\nframe 1 against the bricked {}^3 grid (the same move in h):\n", base.size);
        let line = |name: &str, r: &BricksRun| {
            let f = r.first().expect("filtered");
            let per = match (f.reach, b.reach) {
                (Some(x), Some(y)) if x > 0 && y > 0 => {
                    format!(", {:.2}x GPU per element in reach", (f.gpu_ms / x as f64) / (b.gpu_ms / y as f64))
                }
                _ => String::new(),
            };
            format!("  {name} {}^3: {:.2}x GPU, {:.2}x wall{per}\n", r.size, f.gpu_ms / b.gpu_ms, f.wall_ms / b.wall_ms)
        };
        for r in &bricked[1..] {
            s += &line("bricked", r);
        }
        for r in runs.iter().filter(|r| r.storage == "dense" && r.first().is_some()) {
            s += &line("dense", r);
        }
    }
    s
}

/// One CSV row per frame of every run, with the provenance.
pub fn csv(runs: &[BricksRun], p: &super::Provenance) -> Result<Vec<u8>> {
    let e = |e: csv::Error| Error::Check(format!("CSV: {e}"));
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record([
        "device",
        "driver",
        "profile",
        "command",
        "grid",
        "storage",
        "frame",
        "gpu_ms",
        "chainmail_ms",
        "relax_ms",
        "invert_ms",
        "wall_ms",
        "passes",
        "moves",
        "reach",
        "forward_resident_bytes",
        "forward_dense_bytes",
        "bricks_peak",
        "inverse_resident_bytes",
        "setup_s",
        "peak_rss_bytes",
        "reserved_bytes",
        "refused",
    ])
    .map_err(e)?;
    for r in runs {
        let m = r.memory.as_ref();
        let mem = |f: &dyn Fn(&MemoryReport) -> String| m.map(f).unwrap_or_default();
        if r.frames.is_empty() {
            w.write_record([
                p.device.clone(),
                p.driver.clone(),
                p.profile.into(),
                p.command.clone(),
                r.size.to_string(),
                r.storage.into(),
                String::new(),
                String::new(),
                String::new(),
                String::new(),
                String::new(),
                String::new(),
                String::new(),
                String::new(),
                String::new(),
                String::new(),
                String::new(),
                String::new(),
                String::new(),
                String::new(),
                String::new(),
                String::new(),
                r.refused.clone().unwrap_or_default(),
            ])
            .map_err(e)?;
        }
        for (i, f) in r.frames.iter().enumerate() {
            w.write_record([
                p.device.clone(),
                p.driver.clone(),
                p.profile.into(),
                p.command.clone(),
                r.size.to_string(),
                r.storage.into(),
                (i + 1).to_string(),
                format!("{:.3}", f.gpu_ms),
                format!("{:.3}", f.chainmail_ms),
                format!("{:.3}", f.relax_ms),
                format!("{:.3}", f.invert_ms),
                format!("{:.3}", f.wall_ms),
                f.chainmail_passes.to_string(),
                f.chainmail_moves.to_string(),
                f.reach.map(|x| x.to_string()).unwrap_or_default(),
                mem(&|m| m.forward.resident_bytes.to_string()),
                mem(&|m| m.forward.dense_bytes.to_string()),
                mem(&|m| m.forward.bricks_peak.to_string()),
                mem(&|m| m.inverse.resident_bytes.to_string()),
                format!("{:.3}", r.setup_s),
                r.peak_rss_bytes.map(|b| b.to_string()).unwrap_or_default(),
                r.reserved_bytes.to_string(),
                String::new(),
            ])
            .map_err(e)?;
        }
    }
    w.into_inner().map_err(|e| Error::Check(format!("CSV: {e}")))
}
