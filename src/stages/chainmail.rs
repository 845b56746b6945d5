//! Stage 2, ChainMail deformation on the GPU (`chainmail.comp`, `chainmail_step.comp`).
//!
//! Each pass reads one forward-grid image and writes the other; the images swap after every
//! pass, with the barrier written at the swap. After each pass a one-thread step logs the moved
//! count, grows the active region and writes the next pass's indirect dispatch arguments (zero
//! groups once nothing moved or the pass cap is reached). Passes are recorded in batches of
//! `batch` per submission; the host reads the control block once per batch.
//!
//! CPU reference: `reference::parallel::parallel_chainmail`, pass for pass.

use bytemuck::{Pod, Zeroable};

use super::LOCAL_SIZE;
use crate::error::{Error, Result};
use crate::grid::{ForwardGrid, Region};
use crate::reference::{ChainMailReport, ChainMailSettings};
use crate::shaders;
use crate::stages::tissue::TissueImage;
use crate::vk::{
    vk, Access, Barrier, BindingKind, Bound, Buffer, ComputePipeline, Context, DescriptorSet, MemoryLocation,
    TimestampPool,
};

/// Mirror of `ChainMailState` in `shaders_glsl/chainmail_state.glsl`, field for field.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Pod, Zeroable)]
pub struct ChainMailState {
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
    pub _pad: u32,
}

const STATE_BYTES: u64 = std::mem::size_of::<ChainMailState>() as u64;
const _: () = assert!(STATE_BYTES == 24 * 4);

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct PassPush {
    dims: [i32; 4],
    h: [f32; 4],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct StepPush {
    dims: [u32; 4],
    local_size: [u32; 4],
}

/// What one GPU deformation did, plus its timing.
#[derive(Clone, Debug, Default)]
pub struct GpuChainMailReport {
    pub report: ChainMailReport,
    /// Submissions (batches) used; the host read the control block once per batch.
    pub batches: u32,
    /// GPU time of all batches, from timestamps.
    pub gpu_ms: f64,
}

pub struct ChainMailStage {
    pass: ComputePipeline,
    step: ComputePipeline,
    /// sets[i] reads image i and writes image 1 - i.
    pass_sets: [DescriptorSet; 2],
    step_set: DescriptorSet,
    state: Buffer,
    log: Buffer,
    readback: Buffer,
    timestamps: TimestampPool,
    log_capacity: u32,
    /// The GPU's global pass counter, as last read back.
    next_pass: u32,
    initialised: bool,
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
            ],
            std::mem::size_of::<PassPush>() as u32,
            &LOCAL_SIZE,
        )?;
        let step = ComputePipeline::new(
            ctx,
            "chainmail step",
            shaders::CHAINMAIL_STEP_COMP,
            &[BindingKind::StorageBuffer, BindingKind::StorageBuffer],
            std::mem::size_of::<StepPush>() as u32,
            &[],
        )?;
        let state = Buffer::new(
            ctx,
            "chainmail state",
            STATE_BYTES,
            vk::BufferUsageFlags::STORAGE_BUFFER
                | vk::BufferUsageFlags::INDIRECT_BUFFER
                | vk::BufferUsageFlags::TRANSFER_DST
                | vk::BufferUsageFlags::TRANSFER_SRC,
            MemoryLocation::GpuOnly,
        )?;
        let log_capacity = log_capacity.max(1);
        let log = Buffer::storage(ctx, "chainmail moved log", log_capacity as u64 * 4)?;
        let readback = Buffer::readback(ctx, "chainmail readback", STATE_BYTES + log_capacity as u64 * 4)?;
        let (a, b) = grid.images();
        let pass_sets = [
            DescriptorSet::new(
                ctx,
                &pass,
                "chainmail A->B",
                &[
                    Bound::StorageImage(a),
                    Bound::StorageImage(b),
                    Bound::StorageImage(&tissue.image),
                    Bound::StorageBuffer(&state),
                ],
            )?,
            DescriptorSet::new(
                ctx,
                &pass,
                "chainmail B->A",
                &[
                    Bound::StorageImage(b),
                    Bound::StorageImage(a),
                    Bound::StorageImage(&tissue.image),
                    Bound::StorageBuffer(&state),
                ],
            )?,
        ];
        let step_set = DescriptorSet::new(
            ctx,
            &step,
            "chainmail step set",
            &[Bound::StorageBuffer(&state), Bound::StorageBuffer(&log)],
        )?;
        let timestamps = TimestampPool::new(ctx, "chainmail timestamps", 2)?;
        Ok(Self {
            pass,
            step,
            pass_sets,
            step_set,
            state,
            log,
            readback,
            timestamps,
            log_capacity,
            next_pass: 1,
            initialised: false,
        })
    }

    /// The global pass number the next pass will carry (shared with the CPU reference).
    pub fn next_pass(&self) -> u32 {
        self.next_pass
    }

    /// Runs one deformation from `initial` (the pinned elements' box grown by one) to
    /// equilibrium or the cap. The grid's images must agree on entry; they agree on return.
    pub fn run(
        &mut self,
        ctx: &Context,
        grid: &mut ForwardGrid,
        initial: Region,
        settings: &ChainMailSettings,
        batch: u32,
    ) -> Result<GpuChainMailReport> {
        let mut out = GpuChainMailReport::default();
        if initial.is_empty() {
            out.report.converged = true;
            return Ok(out);
        }
        let dims = grid.geometry.dims;
        let h = grid.geometry.spacing();
        let init = ChainMailState {
            pass: self.next_pass,
            dispatch: super::groups_for(initial.extent()),
            moved: 0,
            bbox_min: [u32::MAX; 3],
            bbox_max: [0; 3],
            region_min: initial.min.to_array(),
            region_max: initial.max.to_array(),
            passes_run: 0,
            moved_total: 0,
            converged: 0,
            last_moved: 0,
            max_passes: settings.max_passes,
            log_capacity: self.log_capacity,
            _pad: 0,
        };
        let pass_push =
            PassPush { dims: [dims.x as i32, dims.y as i32, dims.z as i32, 0], h: [h.x, h.y, h.z, settings.epsilon] };
        let step_push = StepPush {
            dims: [dims.x, dims.y, dims.z, 0],
            local_size: [LOCAL_SIZE[0], LOCAL_SIZE[1], LOCAL_SIZE[2], 0],
        };
        let period = ctx.info().timestamp_period_ns;
        let mut recorded = 0u32;
        let mut state;
        loop {
            let n = batch.min(settings.max_passes - recorded);
            let first = recorded == 0;
            let start_index = grid.current_index();
            let end_state = ctx.submit(&format!("chainmail batch {}", out.batches), |rec| {
                rec.reset_queries(&self.timestamps, 0, 2);
                rec.write_timestamp(&self.timestamps, 0);
                rec.begin_label("stage 2: chainmail");
                let state_home: &[Access] = if self.initialised { &[Access::ComputeWrite] } else { &[Access::Nothing] };
                let log_home = state_home;
                if first {
                    rec.buffer_barrier(&self.state, state_home, &[Access::TransferWrite]);
                    rec.update_buffer(&self.state, 0, bytemuck::bytes_of(&init));
                    rec.buffer_barrier(
                        &self.state,
                        &[Access::TransferWrite],
                        &[Access::IndirectRead, Access::ComputeReadWrite],
                    );
                } else {
                    rec.buffer_barrier(
                        &self.state,
                        &[Access::ComputeWrite],
                        &[Access::IndirectRead, Access::ComputeReadWrite],
                    );
                }
                let mut src = start_index;
                rec.barrier(&[
                    Barrier::Image {
                        image: grid.image(src),
                        from: &[Access::ComputeWrite],
                        to: &[Access::ComputeRead],
                    },
                    Barrier::Image {
                        image: grid.image(1 - src),
                        from: &[Access::ComputeWrite],
                        to: &[Access::ComputeWrite],
                    },
                    Barrier::Buffer { buffer: &self.log, from: log_home, to: &[Access::ComputeWrite] },
                ]);
                for i in 0..n {
                    let (read, write) = (grid.image(src), grid.image(1 - src));
                    rec.begin_label(&format!("chainmail pass {}", recorded + i));
                    rec.bind_compute(&self.pass, &self.pass_sets[src]);
                    rec.push(&self.pass, &pass_push);
                    rec.dispatch_indirect(&self.state, 4);
                    rec.buffer_barrier(&self.state, &[Access::ComputeReadWrite], &[Access::ComputeReadWrite]);
                    rec.bind_compute(&self.step, &self.step_set);
                    rec.push(&self.step, &step_push);
                    rec.dispatch([1, 1, 1]);
                    // Ping-pong swap: what was written is read next, what was read is written next.
                    rec.barrier(&[
                        Barrier::Image { image: write, from: &[Access::ComputeWrite], to: &[Access::ComputeRead] },
                        Barrier::Image { image: read, from: &[Access::ComputeRead], to: &[Access::ComputeWrite] },
                        Barrier::Buffer {
                            buffer: &self.state,
                            from: &[Access::ComputeReadWrite],
                            to: &[Access::IndirectRead, Access::ComputeReadWrite],
                        },
                        Barrier::Buffer {
                            buffer: &self.log,
                            from: &[Access::ComputeWrite],
                            to: &[Access::ComputeWrite],
                        },
                    ]);
                    src = 1 - src;
                    rec.end_label();
                }
                // Both images back to their resting access; control block and log to the host.
                rec.barrier(&[
                    Barrier::Image {
                        image: grid.image(src),
                        from: &[Access::ComputeRead],
                        to: &[Access::ComputeWrite],
                    },
                    Barrier::Buffer {
                        buffer: &self.state,
                        from: &[Access::ComputeReadWrite],
                        to: &[Access::TransferRead],
                    },
                    Barrier::Buffer { buffer: &self.log, from: &[Access::ComputeWrite], to: &[Access::TransferRead] },
                ]);
                rec.copy_buffer(&self.state, &self.readback, 0, 0, STATE_BYTES);
                rec.copy_buffer(&self.log, &self.readback, 0, STATE_BYTES, self.log_capacity as u64 * 4);
                rec.barrier(&[
                    Barrier::Buffer { buffer: &self.readback, from: &[Access::TransferWrite], to: &[Access::HostRead] },
                    Barrier::Buffer { buffer: &self.state, from: &[Access::TransferRead], to: &[Access::ComputeWrite] },
                    Barrier::Buffer { buffer: &self.log, from: &[Access::TransferRead], to: &[Access::ComputeWrite] },
                ]);
                rec.end_label();
                rec.write_timestamp(&self.timestamps, 1);
                Ok(src)
            })?;
            self.initialised = true;
            grid.set_current(end_state);
            recorded += n;
            out.batches += 1;
            let t = self.timestamps.ticks(2)?;
            out.gpu_ms += TimestampPool::ms_between(&t, 0, 1, period);
            let words: Vec<u32> = self.readback.read()?;
            state = *bytemuck::from_bytes::<ChainMailState>(bytemuck::cast_slice(&words[..24]));
            if state.converged != 0 || state.passes_run >= settings.max_passes || recorded >= settings.max_passes {
                let logged = state.passes_run.min(self.log_capacity) as usize;
                out.report.moved_per_pass = words[24..24 + logged].to_vec();
                break;
            }
        }
        if state.passes_run > recorded {
            return Err(Error::Check(format!("GPU ran {} passes but only {recorded} were recorded", state.passes_run)));
        }
        self.next_pass = state.pass;
        out.report.passes = state.passes_run;
        out.report.converged = state.converged != 0;
        out.report.moved_total = state.moved_total as u64;
        out.report.last_moved = state.last_moved;
        out.report.region = [state.region_min, state.region_max];
        if !out.report.converged {
            // Stopped by the cap: the images differ inside the region; make them agree again.
            let (cur, other) = (grid.current(), grid.other());
            ctx.submit("chainmail sync ping-pong images", |rec| {
                rec.barrier(&[
                    Barrier::Image { image: cur, from: &[Access::ComputeWrite], to: &[Access::TransferRead] },
                    Barrier::Image { image: other, from: &[Access::ComputeWrite], to: &[Access::TransferWrite] },
                ]);
                rec.copy_image(cur, other);
                rec.barrier(&[
                    Barrier::Image { image: cur, from: &[Access::TransferRead], to: &[Access::ComputeWrite] },
                    Barrier::Image { image: other, from: &[Access::TransferWrite], to: &[Access::ComputeWrite] },
                ]);
                Ok(())
            })?;
        }
        Ok(out)
    }
}
