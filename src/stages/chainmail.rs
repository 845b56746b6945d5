//! Stage 2, ChainMail deformation on the GPU (`chainmail.comp`), driven by the shared pass loop
//! (`stages::passes`, `pass_step.comp`): each pass reads one forward-grid image and writes the
//! other; a one-thread step counts, grows the region and writes the next indirect dispatch.
//!
//! Two schedules (`ChainMailSchedule`): `chainmail_block.comp` iterates the rule inside each 8³
//! block of the region per pass (default), `chainmail.comp` applies it once per element per pass.
//!
//! CPU reference: `reference::parallel::parallel_chainmail` (global) and
//! `reference::block::block_chainmail_over` (block), pass for pass.

use bytemuck::{Pod, Zeroable};

use super::grid_kernel;
use super::passes::{GpuPassReport, PassLoop};
use crate::error::Result;
use crate::grid::{ForwardGrid, Region};
use crate::reference::parallel::CHAINMAIL_BLOCK;
use crate::reference::{ChainMailSchedule, ChainMailSettings};
use crate::shaders;
use crate::vk::{Bound, Buffer, ComputePipeline, Context, DescriptorSet, Named};

/// Shared memory of `chainmail_block.comp` in bytes (its header adds it up). A device with
/// less (Vulkan promises 16 KiB) runs the global schedule only.
pub const CHAINMAIL_BLOCK_SHARED_BYTES: u32 = 23_372;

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
    /// The block schedule's pass and sets; none where the device has too little shared memory.
    block: Option<ComputePipeline>,
    block_sets: Option<[DescriptorSet; 2]>,
    /// The block schedule's lists of blocks for the next pass (`BlockSchedule` in
    /// `chainmail_block.comp`): three words per 8³ block.
    marks: Buffer,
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
        let (code, mut spec) =
            grid_kernel(ctx, pool, &shaders::CHAINMAIL_BLOCK_COMP, &shaders::CHAINMAIL_BLOCK_BRICKED_COMP);
        // The block kernel's own workgroup: [n, 1, 1] invocations per block.
        spec[..3].copy_from_slice(&[ctx.block_workgroup(), 1, 1]);
        let block = if ctx.info().max_compute_shared_memory_size >= CHAINMAIL_BLOCK_SHARED_BYTES {
            Some(ComputePipeline::new(
                ctx,
                "chainmail block pass",
                code,
                std::mem::size_of::<PassPush>() as u32,
                &spec,
            )?)
        } else {
            None
        };
        let passes = PassLoop::new(ctx, "stage 2: chainmail", log_capacity, grid)?;
        let nb = (grid.geometry.dims + CHAINMAIL_BLOCK - 1) / CHAINMAIL_BLOCK;
        let marks = Buffer::storage(ctx, "chainmail block schedule", 3 * 4 * nb.as_u64vec3().element_product())?;
        ctx.submit("chainmail block schedule: clear", |rec| {
            rec.fill_buffer(&marks, 0);
            Ok(())
        })?;
        let sets = Self::sets(ctx, &pass, &passes, grid, tissue, None)?;
        let block_sets = block.as_ref().map(|b| Self::sets(ctx, b, &passes, grid, tissue, Some(&marks))).transpose()?;
        Ok(Self { pass, sets, block, block_sets, marks, passes })
    }

    /// Makes the sets again over the grid's current images (after its pool grew).
    pub fn rebind(&mut self, ctx: &Context, grid: &ForwardGrid, tissue: &[Named<'_>]) -> Result<()> {
        self.sets = Self::sets(ctx, &self.pass, &self.passes, grid, tissue, None)?;
        self.block_sets = self
            .block
            .as_ref()
            .map(|b| Self::sets(ctx, b, &self.passes, grid, tissue, Some(&self.marks)))
            .transpose()?;
        Ok(())
    }

    fn sets(
        ctx: &Context,
        pass: &ComputePipeline,
        passes: &PassLoop,
        grid: &ForwardGrid,
        tissue: &[Named<'_>],
        marks: Option<&Buffer>,
    ) -> Result<[DescriptorSet; 2]> {
        let mut extra = vec![("start", Bound::StorageImage(grid.start()))];
        extra.extend(tissue.iter().copied());
        if let Some(m) = marks {
            extra.push(("BlockSchedule", Bound::StorageBuffer(m)));
        }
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
        let block = settings.schedule == ChainMailSchedule::Block;
        // Global: w = repair. Block: w = repair | local iteration cap << 1.
        let w = if block {
            settings.repair as i32 | (settings.local_cap.clamp(2, 1 << 20) as i32) << 1
        } else {
            settings.repair as i32
        };
        let push =
            PassPush { dims: [dims.x as i32, dims.y as i32, dims.z as i32, w], h: [h.x, h.y, h.z, settings.epsilon] };
        let (pipeline, sets) = match (&self.block, &self.block_sets, block) {
            (Some(b), Some(s), true) => (b, s),
            (_, _, true) => {
                return Err(crate::error::Error::Unsupported {
                    device: ctx.info().name.clone(),
                    what: format!(
                        "the {CHAINMAIL_BLOCK_SHARED_BYTES} bytes of compute shared memory the block ChainMail schedule needs \
                         (it has {}); use the global schedule (a scene's pipeline.chainmail_schedule = \"global\", \
                         bench --schedule global)",
                        ctx.info().max_compute_shared_memory_size
                    ),
                })
            }
            (_, _, false) => (&self.pass, &self.sets),
        };
        let side = if block { CHAINMAIL_BLOCK } else { 0 };
        self.passes.run(ctx, grid, initial, settings.max_passes, batch, 1, side, |rec, src| {
            rec.bind_compute(pipeline, &sets[src]);
            rec.push(pipeline, &push);
        })
    }
}
