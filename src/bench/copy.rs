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
    /// How many copies were timed, and the fastest and slowest of them, ms.
    pub runs: u32,
    pub min_ms: f64,
    pub max_ms: f64,
}

/// The copy kernel over two RGBA32F images of `size`³ texels, kept so that it can be timed
/// between the frames of a bench run: the VM's speed drifts over minutes (lavapipe on a shared
/// machine read 2.4 to 4.7 GB/s within one afternoon), so a yardstick timed only before the
/// frames can make a stage's share of it swing by half.
pub struct CopyKernel {
    size: u32,
    pipeline: ComputePipeline,
    set: DescriptorSet,
    ts: TimestampPool,
    b: Image,
    _a: Image,
    /// Every timed copy so far, ms.
    times: Vec<f64>,
}

impl CopyKernel {
    /// Makes the images and runs one untimed copy (the warm-up).
    pub fn new(ctx: &Context, size: u32) -> Result<Self> {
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
        ctx.submit("bandwidth copy: clear", |rec| {
            for img in [&a, &b] {
                rec.clear_image(img, [1.0, 2.0, 3.0, 4.0]);
            }
            Ok(())
        })?;
        let k = Self { size, pipeline, set, ts, b, _a: a, times: Vec::new() };
        k.copy_once(ctx)?;
        Ok(k)
    }

    fn copy_once(&self, ctx: &Context) -> Result<f64> {
        let push = Push { dims: [self.size as i32; 4] };
        ctx.submit("bandwidth copy", |rec| {
            rec.reset_queries(&self.ts, 0, 2);
            // Declared ahead, so that the barriers come before the first stamp, not in the timed
            // region (the dispatch declares the same, and needs none then).
            rec.uses_of(&self.set);
            rec.write_timestamp(&self.ts, 0);
            rec.bind_compute(&self.pipeline, &self.set);
            rec.push(&self.pipeline, &push);
            rec.dispatch(groups_for(glam::UVec3::splat(self.size), ctx.workgroup()));
            // A use declared before the second stamp, so that its barrier waits for the dispatch:
            // lavapipe may otherwise stamp before the dispatch has run.
            rec.use_image(&self.b, &[Access::TransferRead]);
            rec.write_timestamp(&self.ts, 1);
            Ok(())
        })?;
        let t = self.ts.ticks(2)?;
        Ok(TimestampPool::ms_between(&t, 0, 1, ctx.info().timestamp_period_ns))
    }

    /// Times `runs` copies and keeps their times.
    pub fn time(&mut self, ctx: &Context, runs: u32) -> Result<()> {
        for _ in 0..runs {
            let ms = self.copy_once(ctx)?;
            self.times.push(ms);
        }
        Ok(())
    }

    /// The median over every timed copy so far, and its bandwidth (bytes read plus written per
    /// second).
    pub fn bandwidth(&self) -> CopyBandwidth {
        let mut t = self.times.clone();
        let ms = median(&mut t);
        let bytes_moved = 2 * 16 * (self.size as u64).pow(3);
        // `median` sorted them.
        let (lo, hi) = (t.first().copied().unwrap_or(0.0), t.last().copied().unwrap_or(0.0));
        CopyBandwidth {
            size: self.size,
            bytes_moved,
            ms,
            gbps: bytes_moved as f64 / (ms * 1e-3) / 1e9,
            runs: t.len() as u32,
            min_ms: lo,
            max_ms: hi,
        }
    }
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
