//! `bench --soak N`: N consecutive grabs on the head phantom's face (or a CT's), back and forth
//! so the tissue neither runs away nor rests, each with ChainMail, relaxation and inversion, and
//! an idle relaxation every `idle_every` grabs. It checks every frame: no link over the
//! tolerance after ChainMail or after relaxation, no fold, no NaN or infinite element, never the
//! pass cap; and that nothing grows: the host's resident memory after the warm-up and the device
//! memory the allocator holds. Any failure names its frame and makes the command fail.

use std::path::PathBuf;

use serde::Serialize;

use super::Provenance;
use crate::demo::{self, DemoOptions};
use crate::engine::{Engine, FrameKind, FrameReport, FrameStatus, VIOLATION_TOL_H};
use crate::error::{Error, Result};
use crate::reference::relax::RelaxSchedule;
use crate::scene::{Interaction, Storage};
use crate::stages::render::RenderMode;
use crate::vk::Context;

#[derive(Clone, Debug)]
pub struct Soak {
    pub drags: u32,
    pub grid: u32,
    pub phantom_size: u32,
    /// An idle relaxation after every this many grabs.
    pub idle_every: u32,
    /// A sample (memory, passes) every this many grabs.
    pub sample_every: u32,
    /// Host memory may grow by at most this much after the warm-up (allocator noise).
    pub rss_slack_mib: f64,
    /// A CT instead of the head phantom.
    pub volume: Option<PathBuf>,
    /// Grid storage and pool budget (MiB); None: the scene defaults.
    pub storage: Option<Storage>,
    pub memory_budget: Option<f64>,
    /// The relaxation schedule (red-black; the Jacobi one breaks links: the soak's own test).
    pub relax_schedule: RelaxSchedule,
}

impl Default for Soak {
    fn default() -> Self {
        Self {
            drags: 10_000,
            grid: 16,
            phantom_size: 64,
            idle_every: 50,
            sample_every: 50,
            rss_slack_mib: 16.0,
            volume: None,
            storage: None,
            memory_budget: None,
            relax_schedule: RelaxSchedule::RedBlack,
        }
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct SoakSample {
    pub drag: u32,
    pub host_rss_mib: f64,
    pub device_mib: f64,
    pub chainmail_passes_max: u32,
    pub relax_passes_max: u32,
    pub max_violation_h: f32,
    pub max_displacement: f32,
    /// Bricks resident at the sample (0 when dense).
    pub forward_bricks_resident: u32,
    pub inverse_bricks_resident: u32,
    pub wall_s: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct SoakReport {
    pub provenance: Provenance,
    pub drags: u32,
    pub grid: u32,
    pub samples: Vec<SoakSample>,
    pub chainmail_passes_total: u64,
    pub chainmail_passes_max: u32,
    pub pass_cap: u32,
    pub storage: &'static str,
    pub non_finite_frames: u32,
    pub pass_cap_frames: u32,
    /// Frames that ended with a link over the tolerance (after ChainMail or after relaxation).
    pub violated_frames: u32,
    pub folded_frames: u32,
    /// Bricked: grabs the full pool refused (undone; the links held).
    pub pool_full_frames: u32,
    pub host_rss_growth_mib: f64,
    pub device_growth_bytes: i64,
    pub wall_s: f64,
    /// Empty when every check held.
    pub failures: Vec<String>,
}

/// Resident set of this process, MiB (Linux `/proc/self/status`; 0 where unavailable).
pub fn host_rss_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|kb| kb.parse::<f64>().ok())
        })
        .map(|kb| kb / 1024.0)
        .unwrap_or(0.0)
}

impl Soak {
    pub fn validate(&self) -> Result<()> {
        if !(1..=10_000_000).contains(&self.drags) {
            return Err(Error::input("--soak", format!("{} grabs must lie in 1..=10000000", self.drags)));
        }
        if !(2..=256).contains(&self.grid) {
            return Err(Error::input("--grid", format!("the soak's grid {} must lie in 2..=256", self.grid)));
        }
        Ok(())
    }

    fn engine(&self, ctx: &Context) -> Result<Engine> {
        let o = DemoOptions {
            volume: self.volume.clone(),
            phantom_size: self.phantom_size,
            grid: self.grid,
            width: 64,
            height: 64,
            illumination: false,
            mode: RenderMode::Slices,
            out: Default::default(),
            verify: false,
            progress: false,
            storage: self.storage,
            memory_budget: self.memory_budget,
            preset: None,
        };
        let mut scene = demo::scene_for(&o);
        scene.interactions.clear();
        scene.pipeline.relax_schedule = self.relax_schedule;
        scene.validate()?;
        scene.validate_for_device(ctx.info())?;
        let volume = scene.load_volume()?;
        Engine::with_volume(ctx.clone(), scene, volume, false)
    }

    /// The i-th grab: four points on the face (nose, both cheeks, forehead), pushed and
    /// pulled in turn by 2 % of the box.
    pub fn grab(i: u32) -> Interaction {
        const AT: [[f32; 3]; 4] = [[0.5, 0.9, 0.46], [0.32, 0.82, 0.42], [0.68, 0.82, 0.42], [0.5, 0.8, 0.75]];
        let at = AT[(i as usize / 2) % AT.len()];
        let s = if i % 2 == 0 { -0.02 } else { 0.02 };
        Interaction::grab(at, [0.0, s, 0.0], false)
    }

    pub fn run(&self, ctx: &Context, mut progress: impl FnMut(u32)) -> Result<SoakReport> {
        self.validate()?;
        let mut e = self.engine(ctx)?;
        let cap = e.scene.pipeline.max_passes;
        let t0 = std::time::Instant::now();
        let warmup = (self.drags / 10).clamp(1, 200);
        let mut samples = Vec::new();
        let (mut total, mut max_passes, mut nan_frames, mut cap_frames) = (0u64, 0u32, 0u32, 0u32);
        let (mut violated_frames, mut folded_frames, mut pool_full_frames) = (0u32, 0u32, 0u32);
        let mut frame_index = 0u64;
        let (mut cm_max, mut relax_max, mut viol_max, mut disp_max) = (0u32, 0u32, 0f32, 0f32);
        let mut failures = Vec::new();
        let mut base: Option<(f64, u64)> = None;
        for i in 0..self.drags {
            let f = e.interact(&Self::grab(i))?;
            let mut frames = vec![f];
            if self.idle_every > 0 && (i + 1) % self.idle_every == 0 {
                frames.push(e.idle_relaxation()?);
            }
            for f in &frames {
                frame_index += 1;
                total += u64::from(f.chainmail.passes);
                max_passes = max_passes.max(f.chainmail.passes);
                cm_max = cm_max.max(f.chainmail.passes);
                relax_max = relax_max.max(f.relax.passes);
                viol_max = viol_max.max(f.violation.max_violation_h).max(f.chainmail_violation.max_violation_h);
                disp_max = disp_max.max(f.violation.max_displacement);
                let faults = frame_faults(f);
                for fault in &faults {
                    match fault {
                        Fault::NonFinite => nan_frames += 1,
                        Fault::PassCap => cap_frames += 1,
                        Fault::Violated => violated_frames += 1,
                        Fault::Folded => folded_frames += 1,
                    }
                }
                if !faults.is_empty() && failures.len() < 10 {
                    failures.push(format!(
                        "grab {i} (frame {}, {:?}): {}",
                        frame_index - 1,
                        f.kind,
                        describe(f, &faults)
                    ));
                }
                if f.status == FrameStatus::PoolFull {
                    pool_full_frames += 1;
                }
            }
            let done = i + 1;
            if done == warmup {
                base = Some((host_rss_mib(), ctx.device_bytes()));
            }
            if done % self.sample_every.max(1) == 0 || done == self.drags {
                let m = e.memory()?;
                samples.push(SoakSample {
                    drag: done,
                    host_rss_mib: host_rss_mib(),
                    device_mib: ctx.device_bytes() as f64 / 1048576.0,
                    chainmail_passes_max: cm_max,
                    relax_passes_max: relax_max,
                    max_violation_h: viol_max,
                    max_displacement: disp_max,
                    forward_bricks_resident: m.forward.bricks_resident,
                    inverse_bricks_resident: m.inverse.bricks_resident,
                    wall_s: t0.elapsed().as_secs_f64(),
                });
                (cm_max, relax_max, viol_max, disp_max) = (0, 0, 0.0, 0.0);
                progress(done);
            }
        }
        let (rss0, dev0) = base.unwrap_or((host_rss_mib(), ctx.device_bytes()));
        let rss_growth = host_rss_mib() - rss0;
        let dev_growth = ctx.device_bytes() as i64 - dev0 as i64;
        if rss_growth > self.rss_slack_mib {
            failures.push(format!(
                "host memory grew by {rss_growth:.1} MiB after the warm-up (allowed {:.0})",
                self.rss_slack_mib
            ));
        }
        if dev_growth != 0 {
            failures.push(format!("device memory changed by {dev_growth} bytes after the warm-up"));
        }
        Ok(SoakReport {
            provenance: Provenance::of(ctx),
            drags: self.drags,
            grid: self.grid,
            samples,
            chainmail_passes_total: total,
            chainmail_passes_max: max_passes,
            pass_cap: cap,
            storage: if e.forward.is_bricked() { "bricked" } else { "dense" },
            non_finite_frames: nan_frames,
            pass_cap_frames: cap_frames,
            violated_frames,
            folded_frames,
            pool_full_frames,
            host_rss_growth_mib: rss_growth,
            device_growth_bytes: dev_growth,
            wall_s: t0.elapsed().as_secs_f64(),
            failures,
        })
    }
}

/// What is wrong with one frame of a session.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Fault {
    NonFinite,
    PassCap,
    /// A link over the tolerance after ChainMail or after relaxation.
    Violated,
    Folded,
}

/// The faults of frame `f` (empty: the frame is sound). A grab the full pool undid is not a
/// fault by itself: the state before it stands, and it is checked like any other.
pub fn frame_faults(f: &FrameReport) -> Vec<Fault> {
    let mut out = Vec::new();
    let v = &f.violation;
    if v.non_finite > 0 || f.chainmail_violation.non_finite > 0 || !v.max_displacement.is_finite() {
        out.push(Fault::NonFinite);
    }
    if f.status == FrameStatus::PassCap {
        out.push(Fault::PassCap);
    }
    // An idle frame's `chainmail_violation` is the state it started from (the last frame's
    // final check), already judged with that frame.
    let after_chainmail = if f.kind == FrameKind::IdleRelaxation { 0 } else { f.chainmail_violation.violated_links };
    if v.violated_links > 0 || after_chainmail > 0 {
        out.push(Fault::Violated);
    }
    if v.folded > 0 {
        out.push(Fault::Folded);
    }
    out
}

fn describe(f: &FrameReport, faults: &[Fault]) -> String {
    faults
        .iter()
        .map(|fault| match fault {
            Fault::NonFinite => format!("{} non-finite elements", f.violation.non_finite.max(f.chainmail_violation.non_finite)),
            Fault::PassCap => format!("ChainMail hit the pass cap ({} passes)", f.chainmail.passes),
            Fault::Violated => format!(
                "links over {VIOLATION_TOL_H:e} h: {} after ChainMail (largest {:.3e} h), {} after relaxation (largest {:.3e} h), status {:?}",
                f.chainmail_violation.violated_links,
                f.chainmail_violation.max_violation_h,
                f.violation.violated_links,
                f.violation.max_violation_h,
                f.status
            ),
            Fault::Folded => format!("{} folded elements", f.violation.folded),
        })
        .collect::<Vec<_>>()
        .join("; ")
}

pub fn csv(r: &SoakReport) -> Result<Vec<u8>> {
    let mut w = csv::Writer::from_writer(Vec::new());
    let p = &r.provenance;
    let io = |e: csv::Error| Error::Check(format!("soak CSV: {e}"));
    w.write_record([
        "device",
        "driver",
        "profile",
        "command",
        "drag",
        "host_rss_mib",
        "device_mib",
        "chainmail_passes_max",
        "relax_passes_max",
        "max_violation_h",
        "max_displacement",
        "forward_bricks_resident",
        "inverse_bricks_resident",
        "wall_s",
    ])
    .map_err(io)?;
    for s in &r.samples {
        w.write_record([
            p.device.clone(),
            p.driver.clone(),
            p.profile.to_string(),
            p.command.clone(),
            s.drag.to_string(),
            format!("{:.2}", s.host_rss_mib),
            format!("{:.3}", s.device_mib),
            s.chainmail_passes_max.to_string(),
            s.relax_passes_max.to_string(),
            format!("{:.3e}", s.max_violation_h),
            format!("{:.4}", s.max_displacement),
            s.forward_bricks_resident.to_string(),
            s.inverse_bricks_resident.to_string(),
            format!("{:.1}", s.wall_s),
        ])
        .map_err(io)?;
    }
    w.into_inner().map_err(|e| Error::Check(format!("soak CSV: {e}")))
}
