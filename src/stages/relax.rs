//! Stage 3, relaxation on the GPU (`relax.comp`), driven by the shared pass loop: passes over
//! the active region (growing by one element per pass where elements moved), one colour of the
//! checkerboard each (red-black, the default) or every element (Jacobi), with the same
//! GPU-side counters as ChainMail (moved elements, largest move).
//!
//! CPU reference: `reference::relax`.

use bytemuck::{Pod, Zeroable};

use super::grid_kernel;
use super::passes::{GpuPassReport, PassLoop};
use crate::error::Result;
use crate::grid::{ForwardGrid, Region};
use crate::reference::relax::{RelaxRule, RelaxSchedule, RelaxSettings};
use crate::shaders;
use crate::vk::{ComputePipeline, Context, DescriptorSet, Named};

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Push {
    dims: [i32; 4],
    h: [f32; 4],
    band: [f32; 4],
}

pub struct RelaxStage {
    pass: ComputePipeline,
    sets: [DescriptorSet; 2],
    passes: PassLoop,
}

impl RelaxStage {
    /// Tests only: see [`PassLoop::set_total_bias`].
    #[doc(hidden)]
    pub fn set_total_bias(&mut self, bias: u64) {
        self.passes.set_total_bias(bias);
    }

    pub fn new(ctx: &Context, grid: &ForwardGrid, tissue: &[Named<'_>], log_capacity: u32) -> Result<Self> {
        let pool = grid.pool();
        let (code, spec) = grid_kernel(ctx, pool, &shaders::RELAX_COMP, &shaders::RELAX_BRICKED_COMP);
        let pass = ComputePipeline::new(ctx, "relax pass", code, std::mem::size_of::<Push>() as u32, &spec)?;
        let passes = PassLoop::new(ctx, "stage 3: relaxation", log_capacity, grid)?;
        let sets = passes.sets(ctx, &pass, grid, "relax", tissue)?;
        Ok(Self { pass, sets, passes })
    }

    /// Makes the sets again over the grid's current images (after its pool grew).
    pub fn rebind(&mut self, ctx: &Context, grid: &ForwardGrid, tissue: &[Named<'_>]) -> Result<()> {
        self.sets = self.passes.sets(ctx, &self.pass, grid, "relax", tissue)?;
        Ok(())
    }

    /// Runs up to `max_passes` passes over `initial`, stopping early once a pass moves nothing.
    pub fn run(
        &mut self,
        ctx: &Context,
        grid: &mut ForwardGrid,
        initial: Region,
        settings: &RelaxSettings,
        max_passes: u32,
        batch: u32,
    ) -> Result<GpuPassReport> {
        let dims = grid.geometry.dims;
        let h = grid.geometry.spacing();
        let rule = match settings.rule {
            RelaxRule::Median => 0,
            RelaxRule::Gibson => 1,
        } | if settings.constrained { 2 } else { 0 }
            | if settings.schedule == RelaxSchedule::RedBlack { 4 } else { 0 };
        let push = Push {
            dims: [dims.x as i32, dims.y as i32, dims.z as i32, rule],
            h: [h.x, h.y, h.z, settings.epsilon],
            band: [settings.band, 0.0, 0.0, 0.0],
        };
        let (pipeline, sets) = (&self.pass, &self.sets);
        let quiet = settings.schedule.quiet_to_converge();
        self.passes.run(ctx, grid, initial, max_passes, batch, quiet, 0, |rec, src| {
            rec.bind_compute(pipeline, &sets[src]);
            rec.push(pipeline, &push);
        })
    }
}
