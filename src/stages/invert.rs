//! Stage 4, inversion on the GPU (`invert.comp`, then `invert_reduce.comp` for the mean): one
//! dispatch over the inverse grid with the iteration inside the shader, reductions on the GPU.
//!
//! CPU reference: `reference::invert`.

use bytemuck::{Pod, Zeroable};

use super::groups_for;
use crate::error::Error;
use crate::error::Result;
use crate::grid::bricks::RESIDENT_ARGS;
use crate::grid::{ForwardGrid, InverseGrid};
use crate::reference::invert::{hist_quantile, InverseStats, InvertMethod, InvertSettings, HIST_BINS};
use crate::shaders;
use crate::vk::{Access, Bound, Buffer, ComputePipeline, Context, DescriptorSet, TimestampPool};

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Push {
    fwd_dims: [i32; 4],
    inv_dims: [i32; 4],
    inv_h: [f32; 4],
    params: [f32; 4],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct ReducePush {
    counts: [u32; 4],
}

const STATS_HEADER: usize = 12;
const STATS_WORDS: usize = STATS_HEADER + HIST_BINS;

pub struct InvertStage {
    pipeline: ComputePipeline,
    reduce: ComputePipeline,
    sets: [DescriptorSet; 2],
    reduce_set: DescriptorSet,
    stats: Buffer,
    partials: Buffer,
    readback: Buffer,
    timestamps: TimestampPool,
    groups: [u32; 3],
    group_count: u32,
    /// Tests of the 64-bit sum: the iteration total starts here (and is taken off again).
    iterations_bias: u64,
}

/// One inversion's statistics and timing.
#[derive(Clone, Debug, Default)]
pub struct GpuInverseReport {
    pub stats: InverseStats,
    pub gpu_ms: f64,
}

impl InvertStage {
    pub fn new(ctx: &Context, forward: &ForwardGrid, inverse: &InverseGrid) -> Result<Self> {
        if forward.is_bricked() != inverse.is_bricked() {
            return Err(Error::Check("the forward and inverse grids must both be dense or both bricked".into()));
        }
        let (code, spec) = match (forward.pool(), inverse.pool()) {
            (Some(f), Some(i)) => {
                let mut spec = f.layout.spec(ctx.workgroup()).to_vec();
                spec.extend([i.layout.atlas[0], i.layout.atlas[1]]);
                let code =
                    if inverse.is_half() { &shaders::INVERT_BRICKED_F16_COMP } else { &shaders::INVERT_BRICKED_COMP };
                (code, spec)
            }
            _ => (
                if inverse.is_half() { &shaders::INVERT_F16_COMP } else { &shaders::INVERT_COMP },
                ctx.workgroup().to_vec(),
            ),
        };
        let pipeline = ComputePipeline::new(ctx, "invert", code, std::mem::size_of::<Push>() as u32, &spec)?;
        let reduce = ComputePipeline::new(
            ctx,
            "invert reduce",
            &shaders::INVERT_REDUCE_COMP,
            std::mem::size_of::<ReducePush>() as u32,
            &[],
        )?;
        let groups = groups_for(inverse.geometry.dims, ctx.workgroup());
        let group_count = match inverse.pool() {
            None => groups.iter().map(|&g| g as u64).product::<u64>(),
            // The most inverse bricks ever resident: its pool may grow to its budget.
            Some(p) => p.layout.max_capacity as u64,
        };
        let stats = Buffer::storage(ctx, "inverse stats", (STATS_WORDS * 4) as u64)?;
        let partials = Buffer::storage(ctx, "inverse partial sums", group_count * 4)?;
        let readback = Buffer::readback(ctx, "inverse stats readback", (STATS_WORDS * 4) as u64)?;
        let sets = Self::sets(ctx, &pipeline, (&stats, &partials), forward, inverse)?;
        let reduce_set = DescriptorSet::new(
            ctx,
            &reduce,
            "invert reduce set",
            &[("stats", Bound::StorageBuffer(&stats)), ("Partials", Bound::StorageBuffer(&partials))],
        )?;
        let timestamps = TimestampPool::new(ctx, "invert timestamps", 2)?;
        Ok(Self {
            pipeline,
            reduce,
            sets,
            reduce_set,
            stats,
            partials,
            readback,
            timestamps,
            groups,
            group_count: group_count as u32,
            iterations_bias: 0,
        })
    }

    /// Makes the sets again over the grids' current images (after a pool grew).
    pub fn rebind(&mut self, ctx: &Context, forward: &ForwardGrid, inverse: &InverseGrid) -> Result<()> {
        self.sets = Self::sets(ctx, &self.pipeline, (&self.stats, &self.partials), forward, inverse)?;
        Ok(())
    }

    fn sets(
        ctx: &Context,
        pipeline: &ComputePipeline,
        (stats, partials): (&Buffer, &Buffer),
        forward: &ForwardGrid,
        inverse: &InverseGrid,
    ) -> Result<[DescriptorSet; 2]> {
        let (a, b) = forward.images();
        let set = |name: &str, img| {
            let mut bound = vec![
                ("grid_image", Bound::StorageImage(img)),
                ("inverse_grid", Bound::StorageImage(&inverse.image)),
                ("stats", Bound::StorageBuffer(stats)),
                ("Partials", Bound::StorageBuffer(partials)),
            ];
            if let (Some(f), Some(i)) = (forward.pool(), inverse.pool()) {
                bound.extend([
                    ("page_table", Bound::StorageImage(&f.page)),
                    ("inverse_page", Bound::StorageImage(&i.page)),
                    ("InverseBricks", Bound::StorageBuffer(&i.bricks)),
                ]);
            }
            DescriptorSet::new(ctx, pipeline, name, &bound)
        };
        Ok([set("invert from A", a)?, set("invert from B", b)?])
    }

    /// Tests only: start the iteration total of every run at `bias`.
    #[doc(hidden)]
    pub fn set_iterations_bias(&mut self, bias: u64) {
        self.iterations_bias = bias;
    }

    pub fn run(
        &mut self,
        ctx: &Context,
        forward: &ForwardGrid,
        inverse: &InverseGrid,
        s: &InvertSettings,
    ) -> Result<GpuInverseReport> {
        let fd = forward.geometry.dims;
        let id = inverse.geometry.dims;
        let h = forward.geometry.spacing();
        let method = match s.method {
            InvertMethod::FixedPoint => 0,
            InvertMethod::Newton => 1,
        };
        let push = Push {
            fwd_dims: [fd.x as i32, fd.y as i32, fd.z as i32, method],
            inv_dims: [id.x as i32, id.y as i32, id.z as i32, s.iterations as i32],
            inv_h: [1.0 / h.x, 1.0 / h.y, 1.0 / h.z, s.tol_h],
            params: [s.damping, if s.warm_start { 1.0 } else { 0.0 }, 1.0 / h.min_element(), 0.0],
        };
        let reduce_push = ReducePush { counts: [self.group_count, inverse.geometry.len() as u32, 0, 0] };
        ctx.submit("stage 4: inversion", |rec| {
            rec.reset_queries(&self.timestamps, 0, 2);
            rec.write_timestamp(&self.timestamps, 0);
            rec.begin_label("stage 4: inversion");
            rec.fill_buffer(&self.stats, 0);
            if self.iterations_bias != 0 {
                let b = self.iterations_bias;
                rec.update_buffer(&self.stats, 16, bytemuck::bytes_of(&(b as u32)));
                rec.update_buffer(&self.stats, 36, bytemuck::bytes_of(&((b >> 32) as u32)));
            }
            // Bricked dispatches cover only the resident bricks: the other sums must read zero.
            rec.fill_buffer(&self.partials, 0);
            rec.bind_compute(&self.pipeline, &self.sets[forward.current_index()]);
            rec.push(&self.pipeline, &push);
            match inverse.pool() {
                None => rec.dispatch(self.groups),
                Some(p) => rec.dispatch_indirect(&p.bricks, RESIDENT_ARGS),
            }
            rec.begin_label("inverse residual mean");
            rec.bind_compute(&self.reduce, &self.reduce_set);
            rec.push(&self.reduce, &reduce_push);
            rec.dispatch([1, 1, 1]);
            rec.end_label();
            rec.copy_buffer(&self.stats, &self.readback, 0, 0, (STATS_WORDS * 4) as u64);
            rec.use_buffer(&self.readback, &[Access::HostRead]);
            rec.end_label();
            rec.write_timestamp(&self.timestamps, 1);
            Ok(())
        })?;
        let t = self.timestamps.ticks(2)?;
        let gpu_ms = TimestampPool::ms_between(&t, 0, 1, ctx.info().timestamp_period_ns);
        let w: Vec<u32> = self.readback.read()?;
        // Percentiles, mean and counts are over the evaluated elements (w[8]) only: those of
        // inverse bricks that are not resident were not inverted and are not counted as exact.
        let hist = w[STATS_HEADER..STATS_HEADER + HIST_BINS].to_vec();
        let stats = InverseStats {
            elements: w[5],
            evaluated: w[8],
            max_residual_h: f32::from_bits(w[0]),
            mean_residual_h: f32::from_bits(w[7]) as f64,
            p50_residual_h: hist_quantile(&hist, 0.5),
            p99_residual_h: hist_quantile(&hist, 0.99),
            not_converged: w[1],
            non_finite: w[2],
            iterations_max: w[3],
            iterations_total: ((w[9] as u64) << 32 | w[4] as u64).wrapping_sub(self.iterations_bias),
            histogram: hist,
        };
        Ok(GpuInverseReport { stats, gpu_ms })
    }
}
