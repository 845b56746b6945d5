//! `vkdeform tradeoff`: what each bit of accuracy costs. A sweep over grid resolution,
//! relaxation steps, inversion iterations, inverse-grid precision (RGBA32F / RGBA16F) and the
//! inverse lookup's filtering (the sampler's trilinear / eight fetches in the shader). Every
//! configuration runs the demo's first drag from rest and renders the result; it reports the
//! frame's GPU time and its accuracy: the largest link-constraint violation, the inverse
//! residual (p99, max) and the render's RMSE and PSNR against the most accurate configuration's
//! render (finest grid, most relaxation and iterations, f32, manual filtering). The Pareto front
//! of time against image error is marked and plotted.

use plotters::prelude::*;
use serde::Serialize;

use super::copy::median;
use super::profile::ProfileBench;
use super::Provenance;
use crate::error::{Error, Result};
use crate::render::png::RgbaImage;
use crate::scene::Precision;
use crate::stages::render::InverseFilter;
use crate::vk::Context;

#[derive(Clone, Debug)]
pub struct Tradeoff {
    /// Volume, viewport, render mode and illumination (its `grid` and `iterations` are unused).
    pub base: ProfileBench,
    pub grids: Vec<u32>,
    pub relax_steps: Vec<u32>,
    pub invert_iterations: Vec<u32>,
    pub precisions: Vec<Precision>,
    pub filters: Vec<InverseFilter>,
    /// Timed frames per configuration (after one warm-up per grid), medians reported.
    pub frames: u32,
}

/// One configuration and what it gave.
#[derive(Clone, Debug, Serialize)]
pub struct TradeoffRow {
    pub grid: u32,
    pub relax_steps: u32,
    pub invert_iterations: u32,
    pub precision: Precision,
    pub filter: InverseFilter,
    /// Median GPU ms: stages 1 to 4, rendering, and their sum.
    pub deform_ms: f64,
    pub render_ms: f64,
    pub frame_ms: f64,
    /// Largest link-constraint violation after relaxation, units of h.
    pub max_violation_h: f32,
    pub inverse_p99_h: f64,
    pub inverse_max_h: f32,
    pub inverse_not_converged: u32,
    /// Against the reference render, 8-bit RGB scaled to [0, 1].
    pub rmse: f64,
    /// Infinite for the reference itself (written as `inf`).
    pub psnr_db: f64,
    /// No other configuration is at least as fast and at least as accurate (image RMSE), and
    /// better in one.
    pub pareto: bool,
    pub reference: bool,
}

#[derive(Clone, Debug, Serialize)]
pub struct TradeoffReport {
    pub provenance: Provenance,
    pub scene: String,
    pub viewport: [u32; 2],
    pub frames: u32,
    pub rows: Vec<TradeoffRow>,
}

impl Tradeoff {
    pub fn validate(&self) -> Result<()> {
        self.base.validate()?;
        let lists: [(&str, &[u32], u32, u32); 3] = [
            ("--grids", &self.grids, 2, 256),
            ("--relax", &self.relax_steps, 0, 100),
            ("--iterations", &self.invert_iterations, 1, 256),
        ];
        for (k, v, lo, hi) in lists {
            if v.is_empty() {
                return Err(Error::input(k, "needs at least one value"));
            }
            if let Some(x) = v.iter().find(|x| !(lo..=hi).contains(*x)) {
                return Err(Error::input(k, format!("values must lie in {lo}..={hi}, got {x}")));
            }
        }
        if self.precisions.is_empty() || self.filters.is_empty() {
            return Err(Error::input("--precision/--filter", "needs at least one value"));
        }
        if !(1..=100).contains(&self.frames) {
            return Err(Error::input("--frames", format!("must lie in 1..=100, got {}", self.frames)));
        }
        Ok(())
    }

    pub fn configurations(&self) -> usize {
        self.grids.len()
            * self.relax_steps.len()
            * self.invert_iterations.len()
            * self.precisions.len()
            * self.filters.len()
    }

    /// Runs the sweep; `tick` is called once per configuration (a progress bar).
    pub fn run(&self, ctx: &Context, mut tick: impl FnMut(&str)) -> Result<(TradeoffReport, RgbaImage)> {
        self.validate()?;
        let mut rows = Vec::new();
        let mut images = Vec::new();
        let mut scene_name = String::new();
        for &g in &self.grids {
            for &precision in &self.precisions {
                let b = ProfileBench { grid: g, precision, ..self.base.clone() };
                let mut e = b.engine(ctx)?;
                e.set_verify(false);
                scene_name = e.scene.volume.source.clone();
                let drag = e.scene.interactions[0].clone();
                let camera = e.scene.camera;
                let mut settings = e.scene.render.settings();
                e.prepare_render(settings.slab)?;
                // Warm-up: the first dispatch of each pipeline includes its compilation.
                e.reset()?;
                e.interact(&drag)?;
                e.render(&camera, &settings)?;
                for &relax in &self.relax_steps {
                    for &iters in &self.invert_iterations {
                        e.scene.pipeline.relax_steps = relax;
                        e.scene.pipeline.invert_iterations = iters;
                        let mut deform = Vec::new();
                        let mut last = None;
                        for _ in 0..self.frames {
                            e.reset()?;
                            let f = e.interact(&drag)?;
                            deform.push(deform_ms(&f));
                            last = Some(f);
                        }
                        let f = last.expect("one frame at least");
                        let deform_ms = median(&mut deform);
                        for &filter in &self.filters {
                            tick(&format!("grid {g}^3, {precision:?}, relax {relax}, {iters} iterations, {filter:?}"));
                            settings.inverse_filter = filter;
                            let mut render = Vec::new();
                            let mut image = None;
                            for _ in 0..self.frames {
                                let (img, ms) = e.render(&camera, &settings)?;
                                render.push(ms);
                                image = Some(img);
                            }
                            let render_ms = median(&mut render);
                            images.push(image.expect("one frame at least"));
                            rows.push(TradeoffRow {
                                grid: g,
                                relax_steps: relax,
                                invert_iterations: iters,
                                precision,
                                filter,
                                deform_ms,
                                render_ms,
                                frame_ms: deform_ms + render_ms,
                                max_violation_h: f.violation.max_violation_h,
                                inverse_p99_h: f.inverse.p99_residual_h,
                                inverse_max_h: f.inverse.max_residual_h,
                                inverse_not_converged: f.inverse.not_converged,
                                rmse: 0.0,
                                psnr_db: 0.0,
                                pareto: false,
                                reference: false,
                            });
                        }
                    }
                }
            }
        }
        let r = reference_index(&rows);
        rows[r].reference = true;
        let reference = images[r].clone();
        for (row, img) in rows.iter_mut().zip(&images) {
            row.rmse = rmse(img, &reference);
            row.psnr_db = img.psnr(&reference);
        }
        mark_pareto(&mut rows);
        let report = TradeoffReport {
            provenance: Provenance::of(ctx),
            scene: scene_name,
            viewport: [self.base.width, self.base.height],
            frames: self.frames,
            rows,
        };
        Ok((report, reference))
    }
}

fn deform_ms(f: &crate::engine::FrameReport) -> f64 {
    f.manipulation_gpu_ms + f.chainmail_gpu_ms + f.check_gpu_ms + f.relax_gpu_ms + f.invert_gpu_ms
}

/// The most accurate configuration: finest grid, most relaxation, most iterations, f32, manual.
fn reference_index(rows: &[TradeoffRow]) -> usize {
    let key = |r: &TradeoffRow| {
        (r.grid, r.relax_steps, r.invert_iterations, r.precision == Precision::F32, r.filter == InverseFilter::Manual)
    };
    (0..rows.len()).max_by_key(|&i| key(&rows[i])).expect("at least one configuration")
}

/// RMSE of the 8-bit RGB images, scaled to [0, 1].
pub fn rmse(a: &RgbaImage, b: &RgbaImage) -> f64 {
    let (x, y) = (a.to_rgb8(), b.to_rgb8());
    let se: f64 = x.iter().zip(&y).map(|(&p, &q)| ((p as f64 - q as f64) / 255.0).powi(2)).sum();
    (se / x.len().max(1) as f64).sqrt()
}

/// Marks the rows on the Pareto front of (frame_ms, rmse), both to be minimised.
pub fn mark_pareto(rows: &mut [TradeoffRow]) {
    let pts: Vec<(f64, f64)> = rows.iter().map(|r| (r.frame_ms, r.rmse)).collect();
    for (i, row) in rows.iter_mut().enumerate() {
        let (t, e) = pts[i];
        row.pareto = !pts.iter().enumerate().any(|(j, &(tj, ej))| j != i && tj <= t && ej <= e && (tj < t || ej < e));
    }
}

fn precision_name(p: Precision) -> &'static str {
    match p {
        Precision::F32 => "f32",
        Precision::F16 => "f16",
    }
}

fn filter_name(f: InverseFilter) -> &'static str {
    match f {
        InverseFilter::Hardware => "hardware",
        InverseFilter::Manual => "manual",
    }
}

pub fn csv(r: &TradeoffReport) -> Result<Vec<u8>> {
    let mut w = csv::Writer::from_writer(Vec::new());
    let p = &r.provenance;
    let err = |e: csv::Error| Error::Check(format!("csv: {e}"));
    w.write_record([
        "grid",
        "relax_steps",
        "invert_iterations",
        "precision",
        "filter",
        "deform_ms",
        "render_ms",
        "frame_ms",
        "max_violation_h",
        "inverse_p99_h",
        "inverse_max_h",
        "inverse_not_converged",
        "rmse",
        "psnr_db",
        "pareto",
        "reference",
        "device",
        "driver",
        "profile",
        "command",
    ])
    .map_err(err)?;
    for row in &r.rows {
        w.write_record([
            row.grid.to_string(),
            row.relax_steps.to_string(),
            row.invert_iterations.to_string(),
            precision_name(row.precision).into(),
            filter_name(row.filter).into(),
            format!("{:.3}", row.deform_ms),
            format!("{:.3}", row.render_ms),
            format!("{:.3}", row.frame_ms),
            format!("{:.4e}", row.max_violation_h),
            format!("{:.4e}", row.inverse_p99_h),
            format!("{:.4e}", row.inverse_max_h),
            row.inverse_not_converged.to_string(),
            format!("{:.6}", row.rmse),
            if row.psnr_db.is_finite() { format!("{:.2}", row.psnr_db) } else { "inf".into() },
            row.pareto.to_string(),
            row.reference.to_string(),
            p.device.clone(),
            p.driver.clone(),
            p.profile.into(),
            p.command.clone(),
        ])
        .map_err(err)?;
    }
    w.into_inner().map_err(|e| Error::Check(format!("csv: {e}")))
}

/// The Pareto front as Markdown, fastest first.
pub fn markdown(r: &TradeoffReport) -> String {
    let p = &r.provenance;
    let mut s = format!(
        "device: {} ({}), {} build; {} at {}x{}; {} configurations, median of {} frames each\n",
        p.device,
        p.driver,
        p.profile,
        r.scene,
        r.viewport[0],
        r.viewport[1],
        r.rows.len(),
        r.frames
    );
    s += &format!("command: `{}`\n\nPareto front (frame time against image RMSE), fastest first:\n\n", p.command);
    s += "| grid | relax | inv. iter. | precision | filter | frame ms | deform ms | render ms | violation h | inverse p99 h | inverse max h | RMSE | PSNR dB |\n";
    s += "| ---: | ---: | ---: | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |\n";
    let mut front: Vec<&TradeoffRow> = r.rows.iter().filter(|x| x.pareto).collect();
    front.sort_by(|a, b| a.frame_ms.total_cmp(&b.frame_ms));
    for x in front {
        s += &format!(
            "| {}³ | {} | {} | {} | {} | {:.1} | {:.1} | {:.1} | {:.2e} | {:.2e} | {:.2e} | {:.5} | {} |\n",
            x.grid,
            x.relax_steps,
            x.invert_iterations,
            precision_name(x.precision),
            filter_name(x.filter),
            x.frame_ms,
            x.deform_ms,
            x.render_ms,
            x.max_violation_h,
            x.inverse_p99_h,
            x.inverse_max_h,
            x.rmse,
            if x.psnr_db.is_finite() { format!("{:.1}", x.psnr_db) } else { "ref.".into() },
        );
    }
    s
}

use crate::render::annotate::register_font;

/// Two panels, frame time against image RMSE and against the inverse residual (p99), every
/// configuration a point, the Pareto front (of time against RMSE) in red and joined. PNG bytes.
pub fn plot(r: &TradeoffReport) -> Result<Vec<u8>> {
    register_font()?;
    let (w, h) = (1400u32, 620u32);
    let mut buf = vec![0u8; (w * h * 3) as usize];
    draw(r, &mut buf, (w, h)).map_err(|e| Error::Check(format!("plot: {e}")))?;
    let img = RgbaImage {
        width: w,
        height: h,
        pixels: buf.chunks(3).map(|p| [p[0] as f32 / 255.0, p[1] as f32 / 255.0, p[2] as f32 / 255.0, 1.0]).collect(),
    };
    img.png_bytes()
}

fn draw(r: &TradeoffReport, buf: &mut [u8], size: (u32, u32)) -> std::result::Result<(), Box<dyn std::error::Error>> {
    let root = BitMapBackend::with_buffer(buf, size).into_drawing_area();
    root.fill(&WHITE)?;
    let p = &r.provenance;
    let root = root.titled(
        &format!(
            "vkdeform tradeoff: {} at {}x{}, {} configurations; {} ({})",
            r.scene,
            r.viewport[0],
            r.viewport[1],
            r.rows.len(),
            p.device,
            p.profile
        ),
        ("sans-serif", 20),
    )?;
    let panels = root.split_evenly((1, 2));
    let (t_lo, t_hi) = r.rows.iter().fold((f64::INFINITY, 0.0f64), |(a, b), x| (a.min(x.frame_ms), b.max(x.frame_ms)));
    let pad = ((t_hi - t_lo) * 0.05).max(t_hi * 0.01).max(1e-3);
    let t_range = (t_lo - pad).max(0.0)..(t_hi + pad);
    let mut front: Vec<&TradeoffRow> = r.rows.iter().filter(|x| x.pareto).collect();
    front.sort_by(|a, b| a.frame_ms.total_cmp(&b.frame_ms));
    // Left: image RMSE (linear; the reference is 0).
    {
        let e_hi = r.rows.iter().map(|x| x.rmse).fold(0.0, f64::max).max(1e-4) * 1.1;
        let mut c = ChartBuilder::on(&panels[0])
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(70)
            .caption("frame time against image error", ("sans-serif", 18))
            .build_cartesian_2d(t_range.clone(), 0.0..e_hi)?;
        c.configure_mesh()
            .x_desc("frame GPU ms")
            .y_desc("image RMSE against the reference")
            .label_style(("sans-serif", 13))
            .draw()?;
        c.draw_series(r.rows.iter().map(|x| Circle::new((x.frame_ms, x.rmse), 4, BLUE.mix(0.5).filled())))?
            .label("configuration")
            .legend(|(x, y)| Circle::new((x, y), 4, BLUE.mix(0.5).filled()));
        c.draw_series(LineSeries::new(front.iter().map(|x| (x.frame_ms, x.rmse)), RED.stroke_width(2)))?
            .label("Pareto front")
            .legend(|(x, y)| PathElement::new(vec![(x - 8, y), (x + 8, y)], RED.stroke_width(2)));
        c.draw_series(front.iter().map(|x| Circle::new((x.frame_ms, x.rmse), 5, RED.filled())))?;
        c.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw()?;
    }
    // Right: inverse residual p99 (log), with a floor so exact inverses show.
    {
        let floor = 1e-9;
        let ys: Vec<f64> = r.rows.iter().map(|x| x.inverse_p99_h.max(floor)).collect();
        let (y_lo, y_hi) = ys.iter().fold((f64::INFINITY, 0.0f64), |(a, b), &y| (a.min(y), b.max(y)));
        let mut c = ChartBuilder::on(&panels[1])
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(70)
            .caption("frame time against inverse residual", ("sans-serif", 18))
            .build_cartesian_2d(t_range, ((y_lo * 0.5)..(y_hi * 2.0).max(y_lo * 10.0)).log_scale())?;
        c.configure_mesh()
            .x_desc("frame GPU ms")
            .y_desc("inverse residual p99, units of h (log)")
            .y_label_formatter(&|v| format!("{v:.0e}"))
            .label_style(("sans-serif", 13))
            .draw()?;
        c.draw_series(r.rows.iter().zip(&ys).map(|(x, &y)| {
            Circle::new((x.frame_ms, y), 4, if x.pareto { RED.filled() } else { BLUE.mix(0.5).filled() })
        }))?;
    }
    root.present()?;
    Ok(())
}
