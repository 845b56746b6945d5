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
use super::passes::{run_along_z, GpuPassReport, PassLoop};
use crate::error::Result;
use crate::grid::{ForwardGrid, Region};
use crate::reference::parallel::CHAINMAIL_BLOCK;
use crate::reference::{ChainMailSchedule, ChainMailSettings};
use crate::shaders;
use crate::stages::tissue::{with_neighbours, MaterialNeighbours};
use crate::vk::{Bound, Buffer, ComputePipeline, Context, DescriptorSet, Named};

/// Shared memory of `chainmail_block.comp` in bytes (its header adds it up). A device with
/// less (Vulkan promises 16 KiB) runs the global schedule only.
pub const CHAINMAIL_BLOCK_SHARED_BYTES: u32 = 23_376;

/// Lavapipe's cap on the loop iterations of one subgroup's run of a shader (gallivm's
/// `LP_MAX_TGSI_LOOP_ITERATIONS`): past it every loop of the run ends early, silently.
pub const LOOP_CAP_ITERATIONS: u64 = 65_535;

/// What [`block_loop_iterations`] may take for a scene: seven eighths of the cap, a margin for
/// the loops a driver's compiler might keep that the bound counts as unrolled.
pub const BLOCK_LOOP_BUDGET: u64 = LOOP_CAP_ITERATIONS * 7 / 8;

/// What the loops of a block pass depend on besides its workgroup.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BlockLoad {
    /// The local iteration cap (`pipeline.chainmail_local_cap`).
    pub local_cap: u32,
    /// Materials in the table (at most 256).
    pub materials: u32,
    /// A lazily classified bricked grid (`TissueImage::lazy`): the largest cell's extent in
    /// voxels, which a halo element of a brick that is not resident sums where it is read;
    /// `None` where materials come from an index (dense grids, bricked ones classified whole).
    pub lazy_cell: Option<glam::UVec3>,
}

/// An upper bound on the loop iterations one subgroup's run of `chainmail_block.comp` takes
/// with `wg` invocations per block. A loop `for (q = lid; q < n; q += wg)` takes `ceil(n / wg)`
/// trips in the subgroup holding invocation 0, and a trip costs the most any of its lanes
/// does: the material table (`materials` entries), the wake and pin bits (16 words), the list
/// counts (4); the block (512 elements, from its own brick's atlas) and its face halo
/// (6 x 64 = 384 elements), each trip of the halo with a lazy cell's classification
/// (`classify.glsl`: one iteration per row of the cell, one per voxel, at most one per
/// material in the search); the wake setup (512 elements); at most `local_cap` local
/// iterations, each over a list of at most 256 elements; the write-back (512, each counted with
/// the three trips `request_across_faces` took there before the bricked kernels came to ask
/// once per workgroup, 2026-12-22: an upper bound kept so that the worked figures and the
/// choices they make stay as measured); the next pass's schedule (6 faces) and the canary
/// (2). Loops of a constant trip count (the six neighbours, the three components of the rule)
/// are unrolled by the compiler and not counted.
///
/// Worked (the unit tests check it), the worst case of a lazily classified grid: 16
/// invocations, local cap 64, 64 materials (a scene's most, `grid::MAX_MATERIALS`), cells of
/// 1 x 16 x 16 voxels (256 rows of one voxel, the most rows a cell of the lazy path's 256 voxels
/// has): 4 + 1 + 1 + 32 + 24 x (1 + 256 + 256 + 64) + 32 + 64 x (1 + 16) + 32 x 4 + 8 = 15 142;
/// with 8 invocations 30 211, both under [`BLOCK_LOOP_BUDGET`]; with 4, 96 trips over the halo
/// alone are 55 392 (60 349 in all, over the budget), with 2, 120 626, past the cap. (Until
/// the block and its halo were loaded apart, 2026-12-22, one loop over all 1 000 slots of the
/// block, the halo and its edges classified in every trip: 37 613 with 16 and 74 576 with 8.)
pub fn block_loop_iterations(wg: u32, load: &BlockLoad) -> u64 {
    let wg = u64::from(wg.max(1));
    let trips = |n: u64| n.div_ceil(wg);
    let materials = u64::from(load.materials.min(256));
    let classify = load.lazy_cell.map_or(0, |c| {
        let rows = u64::from(c.y) * u64::from(c.z);
        rows + rows * u64::from(c.x) + materials
    });
    let local_cap = u64::from(load.local_cap.max(2));
    trips(materials)
        + trips(16)
        + trips(4)
        + trips(512)
        + trips(384) * (1 + classify)
        + trips(512)
        + local_cap * (1 + trips(256))
        + trips(512) * (1 + 3)
        + 6
        + 2
}

/// The block kernel's invocations per block for a scene: `preferred` (the context's) when the
/// caller set it (`set`: `--block-workgroup`, kept as asked), else doubled, up to `most`, until
/// [`block_loop_iterations`] fits [`BLOCK_LOOP_BUDGET`]; `most` when nothing smaller fits.
pub fn fit_block_workgroup(preferred: u32, set: bool, most: u32, load: &BlockLoad) -> u32 {
    let mut wg = preferred.max(1);
    if set {
        return wg;
    }
    while wg < most && block_loop_iterations(wg, load) > BLOCK_LOOP_BUDGET {
        wg = (wg * 2).min(most);
    }
    wg
}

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
    /// Invocations per block of the block pass ([`fit_block_workgroup`]).
    block_workgroup: u32,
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

    /// `neighbours`: the packed materials the dense global pass reads (required for a dense
    /// grid, ignored for a bricked one).
    pub fn new(
        ctx: &Context,
        grid: &ForwardGrid,
        tissue: &[Named<'_>],
        neighbours: Option<&MaterialNeighbours>,
        log_capacity: u32,
        load: &BlockLoad,
    ) -> Result<Self> {
        let pool = grid.pool();
        let (code, mut spec) = grid_kernel(ctx, pool, &shaders::CHAINMAIL_COMP, &shaders::CHAINMAIL_BRICKED_COMP);
        if pool.is_none() {
            spec.extend([MaterialNeighbours::spec(neighbours), ctx.z_run()]);
        }
        let pass = ComputePipeline::new(ctx, "chainmail pass", code, std::mem::size_of::<PassPush>() as u32, &spec)?;
        let (code, mut spec) =
            grid_kernel(ctx, pool, &shaders::CHAINMAIL_BLOCK_COMP, &shaders::CHAINMAIL_BLOCK_BRICKED_COMP);
        // The block kernel's own workgroup: [n, 1, 1] invocations per block, as many as the
        // device prefers unless the scene's loops need more under lavapipe's loop cap.
        let most = crate::vk::max_block_workgroup(ctx.info());
        let block_workgroup = fit_block_workgroup(ctx.block_workgroup(), ctx.block_workgroup_set(), most, load);
        spec[..3].copy_from_slice(&[block_workgroup, 1, 1]);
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
        let with = with_neighbours(grid, tissue, neighbours)?;
        let sets = Self::sets(ctx, &pass, &passes, grid, &with, None)?;
        let block_sets = block.as_ref().map(|b| Self::sets(ctx, b, &passes, grid, tissue, Some(&marks))).transpose()?;
        Ok(Self { pass, sets, block, block_sets, block_workgroup, marks, passes })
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
        self.sets = Self::sets(ctx, &self.pass, &self.passes, grid, &with, None)?;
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

    /// Invocations per 8³ block of the block pass (the context's, or more where the scene's
    /// loops need them: [`fit_block_workgroup`]).
    pub fn block_workgroup(&self) -> u32 {
        self.block_workgroup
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
        // The dense global pass takes runs along z (chainmail.comp, RUN_Z); a bricked one
        // dispatches its resident bricks.
        let side = match (block, grid.is_bricked()) {
            (true, _) => CHAINMAIL_BLOCK,
            (false, false) => run_along_z(ctx.z_run()),
            (false, true) => 0,
        };
        self.passes.run(ctx, grid, initial, settings.max_passes, batch, 1, side, |rec, src| {
            rec.bind_compute(pipeline, &sets[src]);
            rec.push(pipeline, &push);
        })
    }
}

#[cfg(test)]
mod loop_bound_tests {
    use super::*;
    use glam::UVec3;

    /// A lazily classified grid's worst case: 64 materials (a scene's most), 256-voxel cells of
    /// 256 rows.
    const WORST: BlockLoad = BlockLoad { local_cap: 64, materials: 64, lazy_cell: Some(UVec3::new(1, 16, 16)) };

    #[test]
    fn the_bound_adds_up_as_worked_by_hand() {
        // Dense (no lazy cells), 3 materials, 64 invocations: 1 + 1 + 1 + 8 + 6 + 8 + 64 x 5 + 8 x 4 + 8.
        let dense = BlockLoad { local_cap: 64, materials: 3, lazy_cell: None };
        assert_eq!(block_loop_iterations(64, &dense), 1 + 1 + 1 + 8 + 6 + 8 + 320 + 32 + 8);
        // The doc's worked cases.
        assert_eq!(crate::grid::MAX_MATERIALS, 64);
        assert_eq!(block_loop_iterations(16, &WORST), 15_142);
        assert_eq!(block_loop_iterations(8, &WORST), 8 + 2 + 1 + 64 + 48 * 577 + 64 + 64 * 33 + 64 * 4 + 8);
        assert_eq!(block_loop_iterations(8, &WORST), 30_211);
        assert_eq!(block_loop_iterations(4, &WORST), 60_349);
        assert_eq!(block_loop_iterations(2, &WORST), 120_626);
        // A 256-entry table (given coefficients, never lazy) is counted whole.
        let table = BlockLoad { local_cap: 64, materials: 256, lazy_cell: None };
        assert_eq!(block_loop_iterations(16, &table), 16 + 1 + 1 + 32 + 24 + 32 + 64 * 17 + 32 * 4 + 8);
        // A 6³-voxel cell (216 voxels, 36 rows), 3 materials, one invocation per block: the
        // case tests/chainmail_gpu.rs sees cut short by the cap on lavapipe.
        let cells = BlockLoad { local_cap: 64, materials: 3, lazy_cell: Some(UVec3::splat(6)) };
        assert_eq!(block_loop_iterations(1, &cells), 3 + 16 + 4 + 512 + 384 * 256 + 512 + 64 * 257 + 512 * 4 + 8);
        assert!(block_loop_iterations(1, &cells) > LOOP_CAP_ITERATIONS);
    }

    #[test]
    fn eight_invocations_fit_the_cap_in_the_worst_case_and_two_do_not() {
        assert!(block_loop_iterations(16, &WORST) <= BLOCK_LOOP_BUDGET);
        assert!(block_loop_iterations(8, &WORST) <= BLOCK_LOOP_BUDGET);
        assert!(block_loop_iterations(4, &WORST) > BLOCK_LOOP_BUDGET);
        assert!(block_loop_iterations(2, &WORST) > LOOP_CAP_ITERATIONS);
        // The most rows any 256-voxel cell has is the worst: a 16 x 16 x 1 cell (16 rows) costs less.
        let flat = BlockLoad { lazy_cell: Some(UVec3::new(16, 16, 1)), ..WORST };
        assert!(block_loop_iterations(16, &flat) < block_loop_iterations(16, &WORST));
    }

    #[test]
    fn the_workgroup_widens_only_as_far_as_the_scene_needs() {
        // The CPU default keeps 16 for every lazy cell and table at the default local cap.
        assert_eq!(fit_block_workgroup(16, false, 512, &WORST), 16);
        assert_eq!(fit_block_workgroup(8, false, 512, &WORST), 8);
        // Four per block would pass the budget there: widened to 8.
        assert_eq!(fit_block_workgroup(4, false, 512, &WORST), 8);
        // ...but not when the caller asked for 4 (`--block-workgroup 4`): kept, the canary guards it.
        assert_eq!(fit_block_workgroup(4, true, 512, &WORST), 4);
        // A local cap of 4096 (the most a scene may set): 4096 x 17 iterations at 16 do not fit,
        // 4096 x 9 at 32 do (43 896).
        let long = BlockLoad { local_cap: 4096, ..WORST };
        assert!(block_loop_iterations(16, &long) > BLOCK_LOOP_BUDGET);
        let w = fit_block_workgroup(16, false, 512, &long);
        assert_eq!((w, block_loop_iterations(32, &long)), (32, 43_896));
        assert!(block_loop_iterations(w, &long) <= BLOCK_LOOP_BUDGET);
        // A device that allows fewer stops at its limit.
        assert_eq!(fit_block_workgroup(16, false, 16, &long), 16);
        // 64 (every GPU's default) fits every scene the scene checks allow.
        assert!(block_loop_iterations(64, &long) <= BLOCK_LOOP_BUDGET);
    }
}
