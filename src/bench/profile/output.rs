//! The profile's outputs: the CSV (one row per stage) and the Markdown table `bench` prints.

use super::super::copy::median;
use super::ProfileReport;
use crate::error::{Error, Result};

/// The report as CSV: one row per stage, with the provenance in every row.
pub fn csv(r: &ProfileReport) -> Result<Vec<u8>> {
    let mut w = csv::Writer::from_writer(Vec::new());
    let e = |e: csv::Error| Error::Check(format!("CSV: {e}"));
    w.write_record([
        "device",
        "driver",
        "profile",
        "command",
        "scene",
        "grid",
        "storage",
        "viewport",
        "stage",
        "iterations",
        "median_ms",
        "min_ms",
        "max_ms",
        "passes",
        "elements",
        "bytes_read",
        "bytes_written",
        "gbps",
        "copy_fraction",
        "copy_gbps",
    ])
    .map_err(e)?;
    let p = &r.provenance;
    for s in &r.stages {
        let opt = |x: Option<f64>| x.map(|v| format!("{v:.4}")).unwrap_or_default();
        w.write_record([
            p.device.clone(),
            p.driver.clone(),
            p.profile.to_string(),
            p.command.clone(),
            r.scene.clone(),
            r.grid.to_string(),
            r.storage.to_string(),
            format!("{}x{}", r.viewport[0], r.viewport[1]),
            s.stage.to_string(),
            r.iterations.to_string(),
            format!("{:.4}", s.median_ms),
            format!("{:.4}", s.min_ms),
            format!("{:.4}", s.max_ms),
            s.passes.to_string(),
            s.elements.to_string(),
            s.bytes_read.to_string(),
            s.bytes_written.to_string(),
            opt(s.gbps),
            opt(s.copy_fraction),
            format!("{:.4}", r.copy.gbps),
        ])
        .map_err(e)?;
    }
    w.into_inner().map_err(|e| Error::Check(format!("CSV: {e}")))
}

/// The report as a Markdown table for the console and docs/PERFORMANCE.md.
pub fn table(r: &ProfileReport) -> String {
    let p = &r.provenance;
    let mut s = format!(
        "device: {} ({}), {} build\nscene {}, grid {}^3 ({}, inverse {:?}), viewport {}x{}, {}{}, {} warm-up + {} timed iterations\n\n",
        p.device,
        p.driver,
        p.profile,
        r.scene,
        r.grid,
        r.storage,
        r.precision,
        r.viewport[0],
        r.viewport[1],
        r.mode,
        if r.illumination { " with illumination" } else { "" },
        r.warmup,
        r.iterations
    );
    s += "| stage | median ms | min–max ms | passes | elements | MB read | MB written | GB/s | of copy |\n";
    s += "| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: |\n";
    for st in &r.stages {
        s += &format!(
            "| {} | {:.2} | {:.2}–{:.2} | {} | {} | {:.1} | {:.1} | {} | {} |\n",
            st.stage,
            st.median_ms,
            st.min_ms,
            st.max_ms,
            st.passes,
            st.elements,
            st.bytes_read as f64 / 1e6,
            st.bytes_written as f64 / 1e6,
            st.gbps.map(|g| format!("{g:.2}")).unwrap_or_else(|| "-".into()),
            st.copy_fraction.map(|g| format!("{:.0}%", 100.0 * g)).unwrap_or_else(|| "-".into()),
        );
    }
    let mut fm = r.frame_ms.clone();
    let med = median(&mut fm);
    s += &format!("\nframe (all stages): median {:.2} ms = {:.2} fps\n", med, 1000.0 / med.max(1e-9));
    s += &format!("rendering: {}\n", r.render_stats.describe());
    s += &format!(
        "copy kernel: {}^3 RGBA32F, {:.2} ms, {:.2} GB/s (median of {} copies, five before the frames and two after each, {:.2}–{:.2} ms)\n",
        r.copy.size, r.copy.ms, r.copy.gbps, r.copy.runs, r.copy.min_ms, r.copy.max_ms
    );
    s += &format!(
        "host recording per frame: stages 1-4 {:.3} ms, rendering {:.3} ms\n",
        r.host_recording_ms.deform, r.host_recording_ms.render
    );
    let c = &r.cpu;
    s += &format!(
        "CPU references (the verified warm-up frame, results equal: forward {:.1e} h, inverse {:.1e} h): \
         ChainMail GPU {:.2} ms / CPU {:.2} ms = {:.2}; relaxation GPU {:.2} ms / CPU {:.2} ms = {:.2}; \
         inversion CPU {:.2} ms\n",
        c.forward_max_diff_h,
        c.inverse_max_diff_h,
        c.chainmail_gpu_ms,
        c.chainmail_cpu_ms,
        c.chainmail_gpu_over_cpu,
        c.relax_gpu_ms,
        c.relax_cpu_ms,
        c.relax_gpu_ms / c.relax_cpu_ms.max(1e-9),
        c.invert_cpu_ms
    );
    let d = &r.chainmail;
    s += &format!(
        "ChainMail ({:?} schedule, local cap {}, {} invocations per block): {} dispatches, {} local iterations, {} rule applications, \
         {} elements read and written, {:.2} MB read / {:.2} MB written (modelled)\n",
        d.schedule,
        d.local_cap,
        d.block_workgroup,
        d.dispatches,
        d.local_iterations,
        d.evaluated,
        d.processed,
        d.bytes_read as f64 / 1e6,
        d.bytes_written as f64 / 1e6
    );
    let x = &r.relax;
    let blocks = if x.schedule == crate::reference::relax::RelaxSchedule::Block {
        format!(
            ", {} sweeps a block: {} local iterations, {} rule applications",
            x.local_sweeps, x.local_iterations, x.evaluated
        )
    } else {
        String::new()
    };
    s += &format!(
        "relaxation ({:?} schedule{blocks}): {} dispatches, {} moves, {} elements processed, {:.2} MB read / {:.2} MB \
         written (modelled)\n",
        x.schedule,
        x.dispatches,
        x.moved,
        x.processed,
        x.bytes_read as f64 / 1e6,
        x.bytes_written as f64 / 1e6
    );
    if let (Some(p), Some(ms), Some(ratio), Some(diff)) =
        (c.global_cpu_passes, c.global_cpu_ms, c.chainmail_gpu_over_global_cpu, c.global_max_diff_h)
    {
        s += &format!(
            "the paper's global rule on the CPU, same input: {p} passes, {ms:.2} ms; ChainMail GPU over it {ratio:.2}; \
             its equilibrium against the block schedule's {diff:.1e} h\n"
        );
    }
    s
}
