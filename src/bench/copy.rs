//! The copy kernel (`copy.comp`): the bandwidth a plain image-to-image copy reaches on this
//! device, the yardstick for the stages' effective bandwidth.

use bytemuck::{Pod, Zeroable};
use serde::Serialize;

use crate::error::Result;
use crate::shaders;
use crate::stages::groups_for;
use crate::vk::{vk, Access, Bound, ComputePipeline, Context, DescriptorSet, Image, TimestampPool};

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Push {
    dims: [i32; 4],
}

#[derive(Clone, Debug, Serialize)]
pub struct CopyBandwidth {
    /// Elements per axis of the copied RGBA32F image.
    pub size: u32,
    pub bytes_moved: u64,
    /// Median over the timed copies.
    pub ms: f64,
    pub gbps: f64,
}

/// Copies an RGBA32F image of `size`³ texels `runs` times (after one warm-up) and returns the
/// median time and bandwidth (bytes read plus written per second).
pub fn measure(ctx: &Context, size: u32, runs: u32) -> Result<CopyBandwidth> {
    let e = [size; 3];
    let fmt = vk::Format::R32G32B32A32_SFLOAT;
    let (a, b) = (Image::storage_3d(ctx, "copy source", e, fmt)?, Image::storage_3d(ctx, "copy target", e, fmt)?);
    let pipeline = ComputePipeline::new(
        ctx,
        "bandwidth copy",
        &shaders::COPY_COMP,
        std::mem::size_of::<Push>() as u32,
        &ctx.workgroup(),
    )?;
    let set = DescriptorSet::new(
        ctx,
        &pipeline,
        "bandwidth copy set",
        &[("src", Bound::StorageImage(&a)), ("dst", Bound::StorageImage(&b))],
    )?;
    let ts = TimestampPool::new(ctx, "bandwidth copy timestamps", 2)?;
    let push = Push { dims: [size as i32; 4] };
    ctx.submit("bandwidth copy: clear", |rec| {
        for img in [&a, &b] {
            rec.clear_image(img, [1.0, 2.0, 3.0, 4.0]);
        }
        Ok(())
    })?;
    let mut times = Vec::new();
    for i in 0..=runs.max(1) {
        ctx.submit("bandwidth copy", |rec| {
            rec.reset_queries(&ts, 0, 2);
            // Declared ahead, so that the barriers come before the first stamp, not in the timed
            // region (the dispatch declares the same, and needs none then).
            rec.uses_of(&set);
            rec.write_timestamp(&ts, 0);
            rec.bind_compute(&pipeline, &set);
            rec.push(&pipeline, &push);
            rec.dispatch(groups_for(glam::UVec3::splat(size), ctx.workgroup()));
            // A use declared before the second stamp, so that its barrier waits for the dispatch:
            // lavapipe may otherwise stamp before the dispatch has run.
            rec.use_image(&b, &[Access::TransferRead]);
            rec.write_timestamp(&ts, 1);
            Ok(())
        })?;
        let t = ts.ticks(2)?;
        if i > 0 {
            times.push(TimestampPool::ms_between(&t, 0, 1, ctx.info().timestamp_period_ns));
        }
    }
    let ms = median(&mut times);
    let bytes_moved = 2 * 16 * (size as u64).pow(3);
    Ok(CopyBandwidth { size, bytes_moved, ms, gbps: bytes_moved as f64 / (ms * 1e-3) / 1e9 })
}

/// Median of a non-empty sample (sorted in place).
pub fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n == 0 {
        return 0.0;
    }
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}
