//! Link-constraint residuals on the GPU (`violation.comp`): the largest violation in units of h,
//! the links violated beyond a tolerance, and non-finite texels. CPU reference:
//! `reference::constraints::violations`.

use bytemuck::{Pod, Zeroable};

use super::{grid_kernel, groups_for, with_pool};
use crate::grid::bricks::RESIDENT_ARGS;

const RESULT_BYTES: u64 = 32;
use crate::error::Result;
use crate::grid::ForwardGrid;
use crate::reference::ViolationReport;
use crate::shaders;
use crate::vk::{Access, Bound, Buffer, ComputePipeline, Context, DescriptorSet, Named, TimestampPool};

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Push {
    dims: [i32; 4],
    h: [f32; 4],
}

pub struct ConstraintCheck {
    pipeline: ComputePipeline,
    sets: [DescriptorSet; 2],
    result: Buffer,
    readback: Buffer,
    timestamps: TimestampPool,
    /// GPU milliseconds of the last check (timestamps around its dispatch).
    pub last_ms: f64,
}

impl ConstraintCheck {
    pub fn new(ctx: &Context, grid: &ForwardGrid, tissue: &[Named<'_>]) -> Result<Self> {
        let pool = grid.pool();
        let (code, spec) = grid_kernel(ctx, pool, &shaders::VIOLATION_COMP, &shaders::VIOLATION_BRICKED_COMP);
        let pipeline = ComputePipeline::new(ctx, "constraint check", code, std::mem::size_of::<Push>() as u32, &spec)?;
        let result = Buffer::storage(ctx, "constraint check result", RESULT_BYTES)?;
        let readback = Buffer::readback(ctx, "constraint check readback", RESULT_BYTES)?;
        let (a, b) = grid.images();
        let set = |name: &str, img| {
            let mut bound =
                with_pool(pool, vec![("grid", Bound::StorageImage(img)), ("r", Bound::StorageBuffer(&result))]);
            bound.extend(tissue.iter().copied());
            DescriptorSet::new(ctx, &pipeline, name, &bound)
        };
        let sets = [set("check A", a)?, set("check B", b)?];
        Ok(Self {
            pipeline,
            sets,
            result,
            readback,
            timestamps: TimestampPool::new(ctx, "constraint check timestamps", 2)?,
            last_ms: 0.0,
        })
    }

    /// Makes the sets again over the grid's current images (after its pool grew).
    pub fn rebind(&mut self, ctx: &Context, grid: &ForwardGrid, tissue: &[Named<'_>]) -> Result<()> {
        self.sets = Self::sets(ctx, &self.pipeline, &self.result, grid, tissue)?;
        Ok(())
    }

    fn sets(
        ctx: &Context,
        pipeline: &ComputePipeline,
        result: &Buffer,
        grid: &ForwardGrid,
        tissue: &[Named<'_>],
    ) -> Result<[DescriptorSet; 2]> {
        let (a, b) = grid.images();
        let set = |name: &str, img| {
            let mut bound =
                with_pool(grid.pool(), vec![("grid", Bound::StorageImage(img)), ("r", Bound::StorageBuffer(result))]);
            bound.extend(tissue.iter().copied());
            DescriptorSet::new(ctx, pipeline, name, &bound)
        };
        Ok([set("check A", a)?, set("check B", b)?])
    }

    /// The result buffer: its word 4 holds the largest displacement component's float bits
    /// after `run` (read on the GPU by the inverse grid's residency step).
    pub fn result(&self) -> &Buffer {
        &self.result
    }

    /// Checks the grid's current image; `tol_h` is the tolerance in units of h.
    pub fn run(&mut self, ctx: &Context, grid: &ForwardGrid, tol_h: f32) -> Result<ViolationReport> {
        let dims = grid.geometry.dims;
        let h = grid.geometry.spacing();
        let push = Push { dims: [dims.x as i32, dims.y as i32, dims.z as i32, 0], h: [h.x, h.y, h.z, tol_h] };
        ctx.submit("constraint check", |rec| {
            rec.begin_label("constraint check");
            rec.reset_queries(&self.timestamps, 0, 2);
            rec.fill_buffer(&self.result, 0);
            // Declared ahead, so that the barriers come before the first stamp, not in the timed
            // region (the dispatch declares the same, and needs none then).
            rec.uses_of(&self.sets[grid.current_index()]);
            rec.write_timestamp(&self.timestamps, 0);
            rec.bind_compute(&self.pipeline, &self.sets[grid.current_index()]);
            rec.push(&self.pipeline, &push);
            match grid.pool() {
                None => rec.dispatch(groups_for(dims, ctx.workgroup())),
                Some(p) => rec.dispatch_indirect(&p.bricks, RESIDENT_ARGS),
            }
            // Declared before the stamp, so that its barrier comes first: lavapipe may otherwise
            // stamp before the dispatch has run.
            rec.use_buffer(&self.result, &[Access::TransferRead]);
            rec.write_timestamp(&self.timestamps, 1);
            rec.copy_buffer(&self.result, &self.readback, 0, 0, RESULT_BYTES);
            rec.use_buffer(&self.readback, &[Access::HostRead]);
            rec.end_label();
            Ok(())
        })?;
        let t = self.timestamps.ticks(2)?;
        self.last_ms = TimestampPool::ms_between(&t, 0, 1, ctx.info().timestamp_period_ns);
        let r: Vec<u32> = self.readback.read()?;
        Ok(ViolationReport {
            max_violation_h: f32::from_bits(r[0]),
            violated_links: r[1],
            non_finite: r[2],
            folded: r[3],
            max_displacement: f32::from_bits(r[4]),
        })
    }
}
