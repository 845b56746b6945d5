//! Storage images against storage buffers (`vkdeform bench --layouts`, `layout_probe.comp`):
//! the same grid of RGBA32F texels copied, and read as the grid kernels' seven-point stencil,
//! from a 3D storage image and from a storage buffer in brick-linear order. The answer decides
//! what the grid kernels' ping-pong state lives in (`device_settings.rs`, `grid_in_images`).

use bytemuck::{Pod, Zeroable};
use serde::Serialize;

use super::copy::median;
use crate::error::{Error, Result};
use crate::shaders;
use crate::stages::groups_for;
use crate::vk::{vk, Access, Bound, Buffer, ComputePipeline, Context, DescriptorSet, Image, TimestampPool};

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Push {
    dims: [i32; 4],
}

/// One layout and access pattern.
#[derive(Clone, Debug, Serialize)]
pub struct LayoutRun {
    /// `image` (3D storage image) or `buffer` (storage buffer, 8³ bricks, brick-linear).
    pub layout: &'static str,
    /// `copy` (16 bytes read and 16 written per texel) or `stencil` (seven texels read, one
    /// written).
    pub pattern: &'static str,
    pub size: u32,
    /// Median over the timed runs.
    pub ms: f64,
    pub min_ms: f64,
    pub max_ms: f64,
    /// Modelled bytes (read + written) per second.
    pub gbps: f64,
}

/// Both layouts and both patterns over a `size`³ grid (a multiple of 8, at most 128: a storage
/// buffer of it stays under lavapipe's 128 MiB maxStorageBufferRange), `runs` timed runs each
/// after a warm-up, interleaved so that a slow moment of a shared machine hits all four alike.
pub fn measure(ctx: &Context, size: u32, runs: u32) -> Result<Vec<LayoutRun>> {
    if size == 0 || size % 8 != 0 || size > 128 {
        return Err(Error::input("--layouts size", format!("must be a multiple of 8 up to 128, got {size}")));
    }
    let e = [size; 3];
    let fmt = vk::Format::R32G32B32A32_SFLOAT;
    let bytes = 16 * (size as u64).pow(3);
    let (ia, ib) = (
        Image::storage_3d(ctx, "layout probe image A", e, fmt)?,
        Image::storage_3d(ctx, "layout probe image B", e, fmt)?,
    );
    let (ba, bb) =
        (Buffer::storage(ctx, "layout probe buffer A", bytes)?, Buffer::storage(ctx, "layout probe buffer B", bytes)?);
    let wg = ctx.workgroup();
    let push_size = std::mem::size_of::<Push>() as u32;
    let image = ComputePipeline::new(ctx, "layout probe (image)", &shaders::LAYOUT_PROBE_COMP, push_size, &wg)?;
    let buffer =
        ComputePipeline::new(ctx, "layout probe (buffer)", &shaders::LAYOUT_PROBE_BUFFER_COMP, push_size, &wg)?;
    let image_set = DescriptorSet::new(
        ctx,
        &image,
        "layout probe image set",
        &[("src", Bound::StorageImage(&ia)), ("dst", Bound::StorageImage(&ib))],
    )?;
    let buffer_set = DescriptorSet::new(
        ctx,
        &buffer,
        "layout probe buffer set",
        &[("Src", Bound::StorageBuffer(&ba)), ("Dst", Bound::StorageBuffer(&bb))],
    )?;
    ctx.submit("layout probe: clear", |rec| {
        rec.clear_image(&ia, [1.0, 2.0, 3.0, 4.0]);
        rec.clear_image(&ib, [1.0, 2.0, 3.0, 4.0]);
        rec.fill_buffer(&ba, 1.0f32.to_bits());
        rec.fill_buffer(&bb, 1.0f32.to_bits());
        Ok(())
    })?;
    let ts = TimestampPool::new(ctx, "layout probe timestamps", 2)?;
    let configs: [(&'static str, &'static str, &ComputePipeline, &DescriptorSet, i32); 4] = [
        ("image", "copy", &image, &image_set, 0),
        ("buffer", "copy", &buffer, &buffer_set, 0),
        ("image", "stencil", &image, &image_set, 1),
        ("buffer", "stencil", &buffer, &buffer_set, 1),
    ];
    let mut times = vec![Vec::new(); configs.len()];
    for run in 0..=runs.max(1) {
        for (k, &(_, _, pipeline, set, mode)) in configs.iter().enumerate() {
            let push = Push { dims: [size as i32, size as i32, size as i32, mode] };
            ctx.submit("layout probe", |rec| {
                rec.reset_queries(&ts, 0, 2);
                // Declared ahead, so that the barriers come before the first stamp.
                rec.uses_of(set);
                rec.write_timestamp(&ts, 0);
                rec.bind_compute(pipeline, set);
                rec.push(pipeline, &push);
                rec.dispatch(groups_for(glam::UVec3::splat(size), wg));
                // Declared before the second stamp, so that it waits for the dispatch.
                match k % 2 {
                    0 => rec.use_image(&ib, &[Access::TransferRead]),
                    _ => rec.use_buffer(&bb, &[Access::TransferRead]),
                }
                rec.write_timestamp(&ts, 1);
                Ok(())
            })?;
            let t = ts.ticks(2)?;
            if run > 0 {
                times[k].push(TimestampPool::ms_between(&t, 0, 1, ctx.info().timestamp_period_ns));
            }
        }
    }
    let texels = (size as u64).pow(3);
    Ok(configs
        .iter()
        .zip(times.iter_mut())
        .map(|(&(layout, pattern, _, _, mode), t)| {
            let (lo, hi) = t.iter().fold((f64::INFINITY, 0.0f64), |(a, b), &x| (a.min(x), b.max(x)));
            let ms = median(t);
            let moved = texels * if mode == 1 { 8 * 16 } else { 2 * 16 };
            LayoutRun { layout, pattern, size, ms, min_ms: lo, max_ms: hi, gbps: moved as f64 / (ms * 1e-3) / 1e9 }
        })
        .collect())
}

/// The runs as a Markdown table, with the buffer-over-image ratios.
pub fn markdown(runs: &[LayoutRun]) -> String {
    let mut s = String::from(
        "| layout | pattern | median ms | min–max ms | GB/s (modelled) |\n| --- | --- | ---: | --- | ---: |\n",
    );
    for r in runs {
        s += &format!(
            "| {} | {} | {:.2} | {:.2}–{:.2} | {:.2} |\n",
            r.layout, r.pattern, r.ms, r.min_ms, r.max_ms, r.gbps
        );
    }
    for pattern in ["copy", "stencil"] {
        let find = |l: &str| runs.iter().find(|r| r.layout == l && r.pattern == pattern).map(|r| r.ms);
        if let (Some(i), Some(b)) = (find("image"), find("buffer")) {
            s += &format!("\n{pattern}: buffer time over image time {:.2}", b / i);
        }
    }
    s + "\n"
}
