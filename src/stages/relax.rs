//! Stage 3, relaxation on the GPU (`relax.comp`), driven by the shared pass loop: `steps`
//! passes per frame over the active region (growing by one element per pass where elements
//! moved), with the same GPU-side counters as ChainMail (moved elements, largest move).
//!
//! CPU reference: `reference::relax`.

use bytemuck::{Pod, Zeroable};

use super::passes::{GpuPassReport, PassLoop};
use super::LOCAL_SIZE;
use crate::error::Result;
use crate::grid::{ForwardGrid, Region};
use crate::reference::relax::{RelaxRule, RelaxSettings};
use crate::shaders;
use crate::stages::tissue::TissueImage;
use crate::vk::{BindingKind, Bound, ComputePipeline, Context, DescriptorSet};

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
    pub fn new(ctx: &Context, grid: &ForwardGrid, tissue: &TissueImage, log_capacity: u32) -> Result<Self> {
        let pass = ComputePipeline::new(
            ctx,
            "relax pass",
            shaders::RELAX_COMP,
            &[
                BindingKind::StorageImage,
                BindingKind::StorageImage,
                BindingKind::StorageBuffer,
                BindingKind::StorageImage,
                BindingKind::StorageBuffer,
            ],
            std::mem::size_of::<Push>() as u32,
            &LOCAL_SIZE,
        )?;
        let passes = PassLoop::new(ctx, "stage 3: relaxation", log_capacity)?;
        let (a, b) = grid.images();
        let state = passes.state();
        let sets = [
            DescriptorSet::new(
                ctx,
                &pass,
                "relax A->B",
                &[
                    Bound::StorageImage(a),
                    Bound::StorageImage(b),
                    Bound::StorageBuffer(state),
                    Bound::StorageImage(&tissue.index),
                    Bound::StorageBuffer(&tissue.table),
                ],
            )?,
            DescriptorSet::new(
                ctx,
                &pass,
                "relax B->A",
                &[
                    Bound::StorageImage(b),
                    Bound::StorageImage(a),
                    Bound::StorageBuffer(state),
                    Bound::StorageImage(&tissue.index),
                    Bound::StorageBuffer(&tissue.table),
                ],
            )?,
        ];
        Ok(Self { pass, sets, passes })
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
        } | if settings.constrained { 2 } else { 0 };
        let push = Push {
            dims: [dims.x as i32, dims.y as i32, dims.z as i32, rule],
            h: [h.x, h.y, h.z, settings.epsilon],
            band: [settings.band, 0.0, 0.0, 0.0],
        };
        let (pipeline, sets) = (&self.pass, &self.sets);
        self.passes.run(ctx, grid, initial, max_passes, batch, false, |rec, src| {
            rec.bind_compute(pipeline, &sets[src]);
            rec.push(pipeline, &push);
        })
    }
}
