//! Stage 2, ChainMail deformation on the GPU (`chainmail.comp`), driven by the shared pass loop
//! (`stages::passes`, `pass_step.comp`): each pass reads one forward-grid image and writes the
//! other; a one-thread step counts, grows the region and writes the next indirect dispatch.
//!
//! CPU reference: `reference::parallel::parallel_chainmail`, pass for pass.

use bytemuck::{Pod, Zeroable};

use super::grid_kernel;
use super::passes::{GpuPassReport, PassLoop};
use crate::error::Result;
use crate::grid::{ForwardGrid, Region};
use crate::reference::ChainMailSettings;
use crate::shaders;
use crate::vk::{Bound, ComputePipeline, Context, DescriptorSet, Named};

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct PassPush {
    dims: [i32; 4],
    h: [f32; 4],
}

pub struct ChainMailStage {
    pass: ComputePipeline,
    /// sets[i] reads image i and writes image 1 - i.
    sets: [DescriptorSet; 2],
    passes: PassLoop,
}

impl ChainMailStage {
    /// Tests only: see [`PassLoop::set_total_bias`].
    #[doc(hidden)]
    pub fn set_total_bias(&mut self, bias: u64) {
        self.passes.set_total_bias(bias);
    }

    pub fn new(ctx: &Context, grid: &ForwardGrid, tissue: &[Named<'_>], log_capacity: u32) -> Result<Self> {
        let pool = grid.pool();
        let (code, spec) = grid_kernel(ctx, pool, &shaders::CHAINMAIL_COMP, &shaders::CHAINMAIL_BRICKED_COMP);
        let pass = ComputePipeline::new(ctx, "chainmail pass", code, std::mem::size_of::<PassPush>() as u32, &spec)?;
        let passes = PassLoop::new(ctx, "stage 2: chainmail", log_capacity, grid)?;
        let sets = Self::sets(ctx, &pass, &passes, grid, tissue)?;
        Ok(Self { pass, sets, passes })
    }

    /// Makes the sets again over the grid's current images (after its pool grew).
    pub fn rebind(&mut self, ctx: &Context, grid: &ForwardGrid, tissue: &[Named<'_>]) -> Result<()> {
        self.sets = Self::sets(ctx, &self.pass, &self.passes, grid, tissue)?;
        Ok(())
    }

    fn sets(
        ctx: &Context,
        pass: &ComputePipeline,
        passes: &PassLoop,
        grid: &ForwardGrid,
        tissue: &[Named<'_>],
    ) -> Result<[DescriptorSet; 2]> {
        let mut extra = vec![("start", Bound::StorageImage(grid.start()))];
        extra.extend(tissue.iter().copied());
        passes.sets(ctx, pass, grid, "chainmail", &extra)
    }

    /// The global pass number the next pass will carry (shared with the CPU reference).
    pub fn next_pass(&self) -> u32 {
        self.passes.next_pass()
    }

    /// Runs one deformation from `initial` (the pinned elements' box grown by one) to
    /// equilibrium or the cap.
    pub fn run(
        &mut self,
        ctx: &Context,
        grid: &mut ForwardGrid,
        initial: Region,
        settings: &ChainMailSettings,
        batch: u32,
    ) -> Result<GpuPassReport> {
        let dims = grid.geometry.dims;
        let h = grid.geometry.spacing();
        let push = PassPush {
            dims: [dims.x as i32, dims.y as i32, dims.z as i32, settings.repair as i32],
            h: [h.x, h.y, h.z, settings.epsilon],
        };
        let (pipeline, sets) = (&self.pass, &self.sets);
        self.passes.run(ctx, grid, initial, settings.max_passes, batch, 1, |rec, src| {
            rec.bind_compute(pipeline, &sets[src]);
            rec.push(pipeline, &push);
        })
    }
}
