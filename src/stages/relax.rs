//! Stage 3, relaxation on the GPU (`relax.comp`), driven by the shared pass loop: passes over
//! the active region (growing by one element per pass where elements moved), one colour of the
//! checkerboard each (red-black, the default) or every element (Jacobi), with the same
//! GPU-side counters as ChainMail (moved elements, largest move). On a dense grid the red-black
//! passes run `relax.comp`'s RED_BLACK variant: an invocation per pair of elements along x, which
//! relaxes the pair's element of the pass's colour and writes it to both images where it moved
//! (the images agree after every pass). The block schedule
//! (`relax_block.comp`) relaxes one colour of a checkerboard over 8³ blocks per pass, each
//! block sweeping red-black in shared memory. On a bricked grid the red-black passes run in
//! `relax_block.comp` too, as one sweep of the pass's element colour in every 8³ tile of the
//! region: the same pass as `relax.comp`'s, with each neighbour brick's page-table entry read
//! once per tile.
//!
//! CPU reference: `reference::relax` and `reference::relax_block`.

use bytemuck::{Pod, Zeroable};

use super::grid_kernel;
use super::passes::{run_along_z, GpuPassReport, PassLoop, EVERY_PASS_BLOCKS, TWO_ALONG_X};
use crate::error::Result;
use crate::grid::{ForwardGrid, Region};
use crate::reference::relax::{RelaxRule, RelaxSchedule, RelaxSettings};
use crate::reference::relax_block::{sweeps, RELAX_BLOCK};
use crate::shaders;
use crate::stages::tissue::{with_neighbours, MaterialNeighbours};
use crate::vk::{ComputePipeline, Context, DescriptorSet, Named};

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Push {
    dims: [i32; 4],
    h: [f32; 4],
    band: [f32; 4],
}

pub struct RelaxStage {
    /// Jacobi passes (`relax.comp`, dense or bricked).
    pass: ComputePipeline,
    sets: [DescriptorSet; 2],
    /// The red-black passes' kernel for the grid's storage.
    red_black: RedBlackPass,
    /// The block schedule's pass and sets.
    block: ComputePipeline,
    block_sets: [DescriptorSet; 2],
    passes: PassLoop,
}

/// The red-black passes' kernel, its sets and how the pass loop dispatches it. Dense grids:
/// `relax.comp`'s RED_BLACK variant, an invocation per pair of elements along x
/// ([`TWO_ALONG_X`]) in each of a run of layers along z ([`run_along_z`], `Context::z_run`). Bricked grids: `relax_block.comp`'s RED_BLACK variant, one sweep of the
/// pass's colour in every 8³ tile of the region, which finds each neighbour's brick once per
/// tile instead of once per element and neighbour. The same passes and results; each is the
/// faster of the two on its storage on lavapipe (docs/PERFORMANCE.md, "Relaxation in tiles").
struct RedBlackPass {
    pipeline: ComputePipeline,
    sets: [DescriptorSet; 2],
    label: &'static str,
    block: u32,
}

impl RelaxStage {
    /// Tests only: see [`PassLoop::set_total_bias`].
    #[doc(hidden)]
    pub fn set_total_bias(&mut self, bias: u64) {
        self.passes.set_total_bias(bias);
    }

    /// `neighbours`: the packed materials `relax.comp`'s dense variants read (required for a
    /// dense grid, ignored for a bricked one).
    pub fn new(
        ctx: &Context,
        grid: &ForwardGrid,
        tissue: &[Named<'_>],
        neighbours: Option<&MaterialNeighbours>,
        log_capacity: u32,
    ) -> Result<Self> {
        let pool = grid.pool();
        let with = with_neighbours(grid, tissue, neighbours)?;
        let (code, mut spec) = grid_kernel(ctx, pool, &shaders::RELAX_COMP, &shaders::RELAX_BRICKED_COMP);
        if pool.is_none() {
            spec.push(MaterialNeighbours::spec(neighbours));
        }
        let pass = ComputePipeline::new(ctx, "relax pass", code, std::mem::size_of::<Push>() as u32, &spec)?;
        let (code, spec) = grid_kernel(ctx, pool, &shaders::RELAX_BLOCK_COMP, &shaders::RELAX_BLOCK_BRICKED_COMP);
        let block = ComputePipeline::new(ctx, "relax block pass", code, std::mem::size_of::<Push>() as u32, &spec)?;
        let passes = PassLoop::new(ctx, "stage 3: relaxation", log_capacity, grid)?;
        let sets = passes.sets(ctx, &pass, grid, "relax", &with)?;
        let block_sets = passes.sets(ctx, &block, grid, "relax blocks", tissue)?;
        let (name, label, code, spec, side) = match pool {
            None => (
                "relax red-black pass",
                "relax red-black",
                &shaders::RELAX_RED_BLACK_COMP,
                [ctx.workgroup().as_slice(), &[MaterialNeighbours::spec(neighbours), ctx.z_run()]].concat(),
                TWO_ALONG_X | run_along_z(ctx.z_run()),
            ),
            Some(p) => (
                "relax tile pass",
                "relax tiles",
                &shaders::RELAX_BLOCK_BRICKED_RED_BLACK_COMP,
                p.layout.spec(ctx.workgroup()).to_vec(),
                RELAX_BLOCK | EVERY_PASS_BLOCKS,
            ),
        };
        let pipeline = ComputePipeline::new(ctx, name, code, std::mem::size_of::<Push>() as u32, &spec)?;
        let rb_sets = passes.sets(ctx, &pipeline, grid, label, &with)?;
        let red_black = RedBlackPass { pipeline, sets: rb_sets, label, block: side };
        Ok(Self { pass, sets, red_black, block, block_sets, passes })
    }

    /// Makes the sets again over the grid's current images (after its pool grew).
    pub fn rebind(
        &mut self,
        ctx: &Context,
        grid: &ForwardGrid,
        tissue: &[Named<'_>],
        neighbours: Option<&MaterialNeighbours>,
    ) -> Result<()> {
        let with = with_neighbours(grid, tissue, neighbours)?;
        self.sets = self.passes.sets(ctx, &self.pass, grid, "relax", &with)?;
        self.block_sets = self.passes.sets(ctx, &self.block, grid, "relax blocks", tissue)?;
        let rb = &mut self.red_black;
        rb.sets = self.passes.sets(ctx, &rb.pipeline, grid, rb.label, &with)?;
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
        let mode = match settings.rule {
            RelaxRule::Median => 0,
            RelaxRule::Gibson => 1,
        } | if settings.constrained { 2 } else { 0 };
        // relax.comp: w = mode. relax_block.comp: w = mode | sweeps << 2 (its RED_BLACK variant,
        // the tiles, sweeps once).
        let (w, pipeline, sets, side) = match settings.schedule {
            // Tiles (bricked) or pairs (dense): see `RedBlackPass`.
            RelaxSchedule::RedBlack => (mode, &self.red_black.pipeline, &self.red_black.sets, self.red_black.block),
            RelaxSchedule::Jacobi => (mode, &self.pass, &self.sets, 0),
            RelaxSchedule::Block => {
                ((sweeps(settings) << 2) as i32 | mode, &self.block, &self.block_sets, RELAX_BLOCK | EVERY_PASS_BLOCKS)
            }
        };
        let push = Push {
            dims: [dims.x as i32, dims.y as i32, dims.z as i32, w],
            h: [h.x, h.y, h.z, settings.epsilon],
            band: [settings.band, 0.0, 0.0, 0.0],
        };
        let quiet = settings.schedule.quiet_to_converge();
        let mut out = self.passes.run(ctx, grid, initial, max_passes, batch, quiet, side, |rec, src| {
            rec.bind_compute(pipeline, &sets[src]);
            rec.push(pipeline, &push);
        })?;
        if settings.schedule != RelaxSchedule::Block {
            // The tiles' local counts (one sweep each) are not the block schedule's: the report
            // of a red-black run is the same, dense or bricked.
            out.report.local_iterations_per_pass.clear();
            out.report.evaluated_total = 0;
            out.local_iterations_total = 0;
        }
        Ok(out)
    }
}
