//! The GPU-driven pass loop shared by ChainMail and relaxation.
//!
//! A stage supplies one pass (a dispatch that reads one forward-grid image, writes the other and
//! counts its moves in the control block). The loop records `batch` passes per submission, each
//! followed by the one-thread step (`pass_step.comp`) that logs the pass, grows the region and
//! writes the next pass's indirect arguments. The ping-pong images swap after every pass; the
//! barrier at the swap is derived from the sets' declared accesses (`vk::Recorder`), not
//! written here. The host reads the control block once per batch.

use bytemuck::{Pod, Zeroable};

use crate::error::{Error, Result};
use crate::grid::{ForwardGrid, Region};
use crate::reference::PassReport;
use crate::shaders;
use crate::vk::{
    vk, Access, Bound, Buffer, ComputePipeline, Context, DescriptorSet, MemoryLocation, Named, Recorder, TimestampPool,
};

/// Mirror of `PassState` in `shaders_glsl/pass_state.glsl`, field for field.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Pod, Zeroable)]
pub struct PassState {
    pub pass: u32,
    pub dispatch: [u32; 3],
    pub moved: u32,
    pub bbox_min: [u32; 3],
    pub bbox_max: [u32; 3],
    pub region_min: [u32; 3],
    pub region_max: [u32; 3],
    pub passes_run: u32,
    pub moved_total: u32,
    pub converged: u32,
    pub last_moved: u32,
    pub max_passes: u32,
    pub log_capacity: u32,
    pub max_move_bits: u32,
    pub last_max_move_bits: u32,
    pub peak_max_move_bits: u32,
    pub first_pass: u32,
    pub processed: u32,
    /// High word of `moved_total` (the sum is 64-bit).
    pub moved_total_hi: u32,
    pub local_iterations: u32,
    pub evaluated: u32,
    pub local_iterations_total: u32,
    pub evaluated_total: u32,
    pub evaluated_total_hi: u32,
    pub block_list: [u32; 2],
    /// Non-zero once a pass kernel found its loops cut short by the driver's loop cap
    /// (`LOOP_CAP_CANARY` in pass_state.glsl).
    pub loop_cap: u32,
}

pub const STATE_WORDS: usize = std::mem::size_of::<PassState>() / 4;
const STATE_BYTES: u64 = std::mem::size_of::<PassState>() as u64;
/// One pass-log entry: moved, largest move bits, processed, local iterations.
const LOG_ENTRY_BYTES: u64 = 16;
const _: () = assert!(STATE_WORDS == 37);

/// Or'ed into a pass loop's `block` side: every pass runs one workgroup per block that meets
/// the region (relaxation in blocks), not the blocks the previous pass listed (ChainMail's
/// block schedule). `EVERY_PASS_BLOCKS` in `pass_step.comp`.
pub const EVERY_PASS_BLOCKS: u32 = 1 << 16;

/// Or'ed into a per-element pass loop's `block` (0): each invocation covers two consecutive
/// elements along x (the dense red-black relaxation pass relaxes the one of its colour), so the
/// pass runs half the workgroups along x.
pub const TWO_ALONG_X: u32 = 1 << 17;

/// Or'ed into a per-element pass loop's `block` (alone, for the dense global ChainMail pass, or
/// with [`TWO_ALONG_X`], for dense red-black relaxation): each invocation also takes a run of
/// `k` elements along z (1 to 255), so the pass runs 1/k of the workgroups along z.
pub const fn run_along_z(k: u32) -> u32 {
    (k & 0xff) << 18
}
const RUN_ALONG_Z_MASK: u32 = 0xff << 18;

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct StepPush {
    dims: [u32; 4],
    local_size: [u32; 4],
}

/// What one GPU loop did, plus its timing.
#[derive(Clone, Debug, Default)]
pub struct GpuPassReport {
    pub report: PassReport,
    /// Submissions used; the host read the control block once per batch.
    pub batches: u32,
    /// GPU time of all batches, from timestamps.
    pub gpu_ms: f64,
    /// Elements each logged pass processed (read, ruled on and written), and their sum.
    pub processed_per_pass: Vec<u32>,
    pub processed_total: u64,
    /// Block schedule: local iterations of the run, over its passes and blocks (also complete
    /// when the pass log was too short to hold every pass).
    pub local_iterations_total: u64,
}

pub struct PassLoop {
    name: String,
    step: ComputePipeline,
    step_set: DescriptorSet,
    state: Buffer,
    log: Buffer,
    readback: Buffer,
    timestamps: TimestampPool,
    log_capacity: u32,
    next_pass: u32,
    /// Tests of the 64-bit sums: the run's moved total starts here instead of 0 (and is taken
    /// off again in the report), so a run can cross 2^32 on a small grid.
    total_bias: u64,
}

impl PassLoop {
    /// A loop over `grid`: its step grows the region (dense) or dispatches every resident brick
    /// after the allocation step (bricked).
    pub fn new(ctx: &Context, name: &str, log_capacity: u32, grid: &ForwardGrid) -> Result<Self> {
        let bricked = grid.pool();
        let (code, spec): (&crate::vk::Shader, Vec<u32>) = match bricked {
            None => (&shaders::PASS_STEP_COMP, vec![]),
            Some(p) => (&shaders::PASS_STEP_BRICKED_COMP, p.layout.spec([1, 1, 1]).to_vec()),
        };
        let step =
            ComputePipeline::new(ctx, &format!("{name} step"), code, std::mem::size_of::<StepPush>() as u32, &spec)?;
        let state = Buffer::new(
            ctx,
            &format!("{name} state"),
            STATE_BYTES,
            vk::BufferUsageFlags::STORAGE_BUFFER
                | vk::BufferUsageFlags::INDIRECT_BUFFER
                | vk::BufferUsageFlags::TRANSFER_DST
                | vk::BufferUsageFlags::TRANSFER_SRC,
            MemoryLocation::GpuOnly,
        )?;
        let log_capacity = log_capacity.max(1);
        let log = Buffer::storage(ctx, &format!("{name} pass log"), log_capacity as u64 * LOG_ENTRY_BYTES)?;
        let readback =
            Buffer::readback(ctx, &format!("{name} readback"), STATE_BYTES + log_capacity as u64 * LOG_ENTRY_BYTES)?;
        let bound = super::with_pool(
            bricked,
            vec![("State", Bound::StorageBuffer(&state)), ("PassLog", Bound::StorageBuffer(&log))],
        );
        let step_set = DescriptorSet::new(ctx, &step, &format!("{name} step set"), &bound)?;
        let timestamps = TimestampPool::new(ctx, &format!("{name} timestamps"), 2)?;
        Ok(Self {
            name: name.to_string(),
            step,
            step_set,
            state,
            log,
            readback,
            timestamps,
            log_capacity,
            next_pass: 1,
            total_bias: 0,
        })
    }

    /// The one-thread step after a pass (or before the first, bricked).
    fn record_step(&self, rec: &mut Recorder<'_>, push: &StepPush) {
        rec.bind_compute(&self.step, &self.step_set);
        rec.push(&self.step, push);
        rec.dispatch([1, 1, 1]);
    }

    /// Tests only: start the moved total of every run at `bias` (see `total_bias`).
    #[doc(hidden)]
    pub fn set_total_bias(&mut self, bias: u64) {
        self.total_bias = bias;
    }

    /// The control block, for binding into the stage's pass shader.
    /// The two sets of a pass kernel over the grid's current images: `sets[i]` reads image i
    /// (`src`) and writes image 1 - i (`dst`), with the loop's `State`, the pool's page table
    /// and bookkeeping when bricked, and `extra` (the stage's own bindings and the tissue's).
    pub fn sets(
        &self,
        ctx: &Context,
        pass: &ComputePipeline,
        grid: &ForwardGrid,
        stage: &str,
        extra: &[Named<'_>],
    ) -> Result<[DescriptorSet; 2]> {
        let (a, b) = grid.images();
        let set = |name: String, src, dst| {
            let mut bound = super::with_pool(
                grid.pool(),
                vec![
                    ("src", Bound::StorageImage(src)),
                    ("dst", Bound::StorageImage(dst)),
                    ("State", Bound::StorageBuffer(&self.state)),
                ],
            );
            bound.extend(extra.iter().copied());
            DescriptorSet::new(ctx, pass, &name, &bound)
        };
        Ok([set(format!("{stage} A->B"), a, b)?, set(format!("{stage} B->A"), b, a)?])
    }

    pub fn state(&self) -> &Buffer {
        &self.state
    }

    /// The global pass number the next pass will carry.
    pub fn next_pass(&self) -> u32 {
        self.next_pass
    }

    /// Runs passes from `initial` to convergence or `max_passes`. `bind_pass(rec, src)` binds the
    /// pipeline, descriptor set (reading image `src`, writing image `1 - src`, with the state) and
    /// push constants of one pass; the loop dispatches it indirectly. The images agree on entry,
    /// and agree again on return. Whatever else the pass's set binds (ChainMail's
    /// deformation-start image, the tissue) it declares itself. The loop has converged after
    /// `quiet_to_converge` consecutive passes that moved nothing (1, or 2 for red-black
    /// relaxation: one pass of each colour). `block` > 0: the pass runs one workgroup per
    /// `block`³ block that meets the region (ChainMail's block schedule: after the first pass
    /// the blocks the previous pass listed; with [`EVERY_PASS_BLOCKS`] or'ed in, the region's
    /// blocks in every pass), else one invocation per element of the region, or per two along
    /// x with [`TWO_ALONG_X`], and per run of layers along z with [`run_along_z`].
    #[allow(clippy::too_many_arguments)]
    pub fn run(
        &mut self,
        ctx: &Context,
        grid: &mut ForwardGrid,
        initial: Region,
        max_passes: u32,
        batch: u32,
        quiet_to_converge: u32,
        block: u32,
        mut bind_pass: impl FnMut(&mut Recorder<'_>, usize),
    ) -> Result<GpuPassReport> {
        let mut out = GpuPassReport::default();
        let bricked = grid.is_bricked();
        if (initial.is_empty() && !bricked) || max_passes == 0 {
            out.report.converged = initial.is_empty();
            return Ok(out);
        }
        let dims = grid.geometry.dims;
        let side = block & 0xffff;
        let two_along_x = block & TWO_ALONG_X != 0;
        let run_z = ((block & RUN_ALONG_Z_MASK) >> 18).max(1);
        let block = block & !(TWO_ALONG_X | RUN_ALONG_Z_MASK);
        // The workgroup's extent in elements: twice as wide when an invocation takes two, as
        // deep as its runs along z.
        let local = {
            let w = ctx.workgroup();
            [if two_along_x { 2 * w[0] } else { w[0] }, w[1], w[2] * run_z]
        };
        let init = PassState {
            pass: self.next_pass,
            first_pass: self.next_pass,
            // Bricked: a first step (that does not count as a pass) dispatches the resident bricks.
            dispatch: if bricked {
                [0; 3]
            } else if side > 0 {
                ((initial.max + side - 1) / side - initial.min / side).to_array()
            } else {
                super::groups_for(initial.extent(), local)
            },
            bbox_min: [u32::MAX; 3],
            region_min: initial.min.to_array(),
            region_max: initial.max.to_array(),
            max_passes,
            log_capacity: self.log_capacity,
            moved_total: self.total_bias as u32,
            moved_total_hi: (self.total_bias >> 32) as u32,
            ..Default::default()
        };
        let step_push = StepPush {
            dims: [dims.x, dims.y, dims.z, quiet_to_converge.max(1)],
            local_size: [local[0], local[1], local[2], block],
        };
        let period = ctx.info().timestamp_period_ns;
        let batch = batch.max(1);
        let mut recorded = 0u32;
        let mut state;
        let log_bytes = self.log_capacity as u64 * LOG_ENTRY_BYTES;
        loop {
            let n = batch.min(max_passes - recorded);
            let first = recorded == 0;
            let start = grid.current_index();
            let label = format!("{} batch {}", self.name, out.batches);
            let end = ctx.submit(&label, |rec| {
                rec.reset_queries(&self.timestamps, 0, 2);
                rec.write_timestamp(&self.timestamps, 0);
                rec.begin_label(&self.name);
                if first {
                    rec.update_buffer(&self.state, 0, bytemuck::bytes_of(&init));
                }
                let mut src = start;
                if first && bricked {
                    // The first dispatch covers every resident brick: a step that counts no pass.
                    self.record_step(rec, &step_push);
                }
                // No barrier below is written by hand: each dispatch declares what its set
                // binds (the pass reads image `src`, writes `1 - src`, updates the control
                // block; the step updates the block and the log), the indirect dispatch its
                // arguments, each copy its buffers, and the recorder derives the barriers.
                for i in 0..n {
                    rec.begin_label(&format!("{} pass {}", self.name, recorded + i));
                    bind_pass(rec, src);
                    rec.dispatch_indirect(&self.state, 4);
                    // Bricked: make the requested bricks resident before the next pass.
                    grid.record_grow(rec)?;
                    self.record_step(rec, &step_push);
                    src = 1 - src;
                    rec.end_label();
                }
                rec.copy_buffer(&self.state, &self.readback, 0, 0, STATE_BYTES);
                rec.copy_buffer(&self.log, &self.readback, 0, STATE_BYTES, log_bytes);
                rec.use_buffer(&self.readback, &[Access::HostRead]);
                rec.end_label();
                rec.write_timestamp(&self.timestamps, 1);
                Ok(src)
            })?;
            grid.set_current(end);
            recorded += n;
            out.batches += 1;
            let t = self.timestamps.ticks(2)?;
            out.gpu_ms += TimestampPool::ms_between(&t, 0, 1, period);
            let words: Vec<u32> = self.readback.read()?;
            state = *bytemuck::from_bytes::<PassState>(bytemuck::cast_slice(&words[..STATE_WORDS]));
            if state.loop_cap != 0 {
                let advice = if side > 0 {
                    "give the block kernel more invocations per block (--block-workgroup 64, the default) \
                     or run the scene's global schedule (pipeline.chainmail_schedule, pipeline.relax_schedule)"
                } else {
                    "a global pass loops only over an element's neighbours and at most 256 voxels of a \
                     cell, so this is a defect: please report it with the scene"
                };
                return Err(Error::Unsupported {
                    device: ctx.info().name.clone(),
                    what: format!(
                        "{}: a pass kernel's loops were cut short by the driver's loop cap (lavapipe ends every \
                         loop of a subgroup's shader run after 65 535 iterations), so its result is wrong; the \
                         run stops here: {advice}",
                        self.name
                    ),
                });
            }
            if state.converged != 0 || state.passes_run >= max_passes || recorded >= max_passes {
                let logged = state.passes_run.min(self.log_capacity) as usize;
                let log = &words[STATE_WORDS..STATE_WORDS + 4 * logged];
                out.report.moved_per_pass = log.chunks(4).map(|p| p[0]).collect();
                out.report.max_move_per_pass_h = log.chunks(4).map(|p| f32::from_bits(p[1])).collect();
                out.processed_per_pass = log.chunks(4).map(|p| p[2]).collect();
                if block > 0 {
                    out.report.local_iterations_per_pass = log.chunks(4).map(|p| p[3]).collect();
                }
                out.processed_total = out.processed_per_pass.iter().map(|&p| p as u64).sum();
                break;
            }
        }
        if state.passes_run > recorded {
            return Err(Error::Check(format!(
                "{}: GPU ran {} passes but {recorded} were recorded",
                self.name, state.passes_run
            )));
        }
        self.next_pass = state.pass;
        let r = &mut out.report;
        r.passes = state.passes_run;
        r.converged = state.converged != 0;
        r.moved_total = ((state.moved_total_hi as u64) << 32 | state.moved_total as u64).wrapping_sub(self.total_bias);
        r.last_moved = state.last_moved;
        r.last_max_move_h = f32::from_bits(state.last_max_move_bits);
        r.peak_max_move_h = f32::from_bits(state.peak_max_move_bits);
        r.region = [state.region_min, state.region_max];
        if block > 0 {
            r.evaluated_total = (state.evaluated_total_hi as u64) << 32 | state.evaluated_total as u64;
            out.local_iterations_total = state.local_iterations_total as u64;
        }
        if !r.converged {
            // Stopped by the cap: the images differ inside the region; make them agree again.
            // Bricked: the slots ever handed out, which are the first `peak` (see
            // `BrickLayout::used_box`), not the whole atlas (on lavapipe a copy of the whole
            // atlas also pulls the pool's untouched memory in).
            let (min, extent) = match grid.pool_mut() {
                Some(pool) => {
                    let peak = pool.state(ctx)?.peak;
                    pool.layout.used_box(peak)
                }
                None => {
                    let region = Region { min: state.region_min.into(), max: state.region_max.into() };
                    (region.min.to_array(), region.extent().to_array())
                }
            };
            let (cur, other) = (grid.current(), grid.other());
            ctx.submit(&format!("{} sync ping-pong images", self.name), |rec| {
                if extent.iter().all(|&e| e > 0) {
                    rec.copy_image_region(cur, other, min, extent);
                }
                Ok(())
            })?;
        }
        Ok(out)
    }
}
