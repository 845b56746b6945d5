//! Stage 2, ChainMail deformation on the GPU (`chainmail.comp`), driven by the shared pass loop
//! (`stages::passes`, `pass_step.comp`): each pass reads one forward-grid image and writes the
//! other; a one-thread step counts, grows the region and writes the next indirect dispatch.
//!
//! CPU reference: `reference::parallel::parallel_chainmail`, pass for pass.

use bytemuck::{Pod, Zeroable};

use super::passes::{GpuPassReport, PassLoop};
use super::LOCAL_SIZE;
use crate::error::Result;
use crate::grid::{ForwardGrid, Region};
use crate::reference::ChainMailSettings;
use crate::shaders;
use crate::stages::tissue::TissueImage;
use crate::vk::{BindingKind, Bound, ComputePipeline, Context, DescriptorSet};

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
    pub fn new(ctx: &Context, grid: &ForwardGrid, tissue: &TissueImage, log_capacity: u32) -> Result<Self> {
        let pass = ComputePipeline::new(
            ctx,
            "chainmail pass",
            shaders::CHAINMAIL_COMP,
            &[
                BindingKind::StorageImage,
                BindingKind::StorageImage,
                BindingKind::StorageImage,
                BindingKind::StorageBuffer,
                BindingKind::StorageImage,
                BindingKind::StorageBuffer,
            ],
            std::mem::size_of::<PassPush>() as u32,
            &LOCAL_SIZE,
        )?;
        let passes = PassLoop::new(ctx, "stage 2: chainmail", log_capacity)?;
        let (a, b) = grid.images();
        let start = grid.start();
        let state = passes.state();
        let sets = [
            DescriptorSet::new(
                ctx,
                &pass,
                "chainmail A->B",
                &[
                    Bound::StorageImage(a),
                    Bound::StorageImage(b),
                    Bound::StorageImage(&tissue.index),
                    Bound::StorageBuffer(state),
                    Bound::StorageImage(start),
                    Bound::StorageBuffer(&tissue.table),
                ],
            )?,
            DescriptorSet::new(
                ctx,
                &pass,
                "chainmail B->A",
                &[
                    Bound::StorageImage(b),
                    Bound::StorageImage(a),
                    Bound::StorageImage(&tissue.index),
                    Bound::StorageBuffer(state),
                    Bound::StorageImage(start),
                    Bound::StorageBuffer(&tissue.table),
                ],
            )?,
        ];
        Ok(Self { pass, sets, passes })
    }

    /// The global pass number the next pass will carry (shared with the CPU reference).
    pub fn next_pass(&self) -> u32 {
        self.passes.next_pass()
    }

    /// Runs one deformation from `initial` (the pinned elements' box grown by one) to
    /// equilibrium or the cap. The tissue image must rest in ComputeWrite.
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
        let push =
            PassPush { dims: [dims.x as i32, dims.y as i32, dims.z as i32, 0], h: [h.x, h.y, h.z, settings.epsilon] };
        let (pipeline, sets) = (&self.pass, &self.sets);
        self.passes.run(ctx, grid, initial, settings.max_passes, batch, true, |rec, src| {
            rec.bind_compute(pipeline, &sets[src]);
            rec.push(pipeline, &push);
        })
    }
}
