//! Recording and submitting command buffers.
//!
//! [`Context::submit`] records one command buffer through a [`Recorder`], submits it and waits
//! for its fence (with a timeout). Resources borrowed by the recording closure outlive the wait,
//! so nothing the GPU reads can be freed early.

use ash::vk;

use super::buffer::Buffer;
use super::context::ApiPath;
use super::context::Context;
use super::image::{color_range, Image};
use super::pipeline::{ComputePipeline, DescriptorSet, GraphicsPipeline};
use super::query::TimestampPool;
use super::sync::{plan, Access, BarrierPlan, LEGACY_TIMESTAMP_STAGE};
use crate::error::{Error, Result, VkResultExt};

/// One resource's transition in a barrier.
pub enum Barrier<'a> {
    /// All memory of any resource.
    Global {
        from: &'a [Access],
        to: &'a [Access],
    },
    Buffer {
        buffer: &'a Buffer,
        from: &'a [Access],
        to: &'a [Access],
    },
    Image {
        image: &'a Image,
        from: &'a [Access],
        to: &'a [Access],
    },
    /// An image vkdeform does not own (a swapchain image).
    SwapchainImage {
        image: vk::Image,
        from: &'a [Access],
        to: &'a [Access],
    },
}

fn raw_image(b: &Barrier<'_>) -> vk::Image {
    match b {
        Barrier::Image { image, .. } => image.raw,
        Barrier::SwapchainImage { image, .. } => *image,
        _ => vk::Image::null(),
    }
}

pub struct Recorder<'c> {
    ctx: &'c Context,
    pub(crate) cmd: vk::CommandBuffer,
    labels: u32,
    /// Reused by every barrier call of this recording: no allocation per barrier.
    scratch: BarrierScratch,
}

/// The vectors one `barrier` call fills; they keep their capacity across calls.
#[derive(Default)]
struct BarrierScratch {
    /// (index into the call's barriers, its plan) for the barriers that need one.
    planned: Vec<(usize, BarrierPlan)>,
    memory: Vec<vk::MemoryBarrier2<'static>>,
    buffers: Vec<vk::BufferMemoryBarrier2<'static>>,
    images: Vec<vk::ImageMemoryBarrier2<'static>>,
}

impl<'c> Recorder<'c> {
    /// Records into `cmd` (begun by the caller), for submissions `Context::submit` does not make.
    pub(crate) fn wrap(ctx: &'c Context, cmd: vk::CommandBuffer) -> Self {
        Self { ctx, cmd, labels: 0, scratch: BarrierScratch::default() }
    }

    /// Closes any labels left open.
    pub(crate) fn close_labels(&mut self) {
        while self.labels > 0 {
            self.end_label();
        }
    }
}

impl Recorder<'_> {
    fn dev(&self) -> &ash::Device {
        &self.ctx.shared.device
    }

    pub fn begin_label(&mut self, name: &str) {
        self.ctx.namer().begin_label(self.cmd, name);
        self.labels += 1;
    }

    pub fn end_label(&mut self) {
        if self.labels > 0 {
            self.ctx.namer().end_label(self.cmd);
            self.labels -= 1;
        }
    }

    /// Records one `vkCmdPipelineBarrier2` holding every transition that needs a barrier.
    pub fn barrier(&mut self, barriers: &[Barrier<'_>]) {
        let mut s = std::mem::take(&mut self.scratch);
        s.planned.clear();
        for (i, b) in barriers.iter().enumerate() {
            let p = match b {
                Barrier::Global { from, to } | Barrier::Buffer { from, to, .. } => plan(from, to, false),
                Barrier::Image { from, to, .. } | Barrier::SwapchainImage { from, to, .. } => plan(from, to, true),
            };
            if let Some(p) = p {
                s.planned.push((i, p));
            }
        }
        if !s.planned.is_empty() {
            match self.ctx.api_path() {
                ApiPath::Vulkan13 => self.barrier2(barriers, &mut s),
                ApiPath::Vulkan11 => self.barrier1(barriers, &s.planned),
            }
        }
        self.scratch = s;
    }

    /// synchronization2: one `vkCmdPipelineBarrier2` with per-barrier stages.
    fn barrier2(&mut self, barriers: &[Barrier<'_>], s: &mut BarrierScratch) {
        let BarrierScratch { planned, memory, buffers, images } = s;
        memory.clear();
        buffers.clear();
        images.clear();
        for &(i, ref p) in planned.iter() {
            let b = &barriers[i];
            match b {
                Barrier::Global { .. } => memory.push(
                    vk::MemoryBarrier2::default()
                        .src_stage_mask(p.src_stage)
                        .src_access_mask(p.src_access)
                        .dst_stage_mask(p.dst_stage)
                        .dst_access_mask(p.dst_access),
                ),
                Barrier::Buffer { buffer, .. } => buffers.push(
                    vk::BufferMemoryBarrier2::default()
                        .src_stage_mask(p.src_stage)
                        .src_access_mask(p.src_access)
                        .dst_stage_mask(p.dst_stage)
                        .dst_access_mask(p.dst_access)
                        .src_queue_family_index(vk::QUEUE_FAMILY_IGNORED)
                        .dst_queue_family_index(vk::QUEUE_FAMILY_IGNORED)
                        .buffer(buffer.raw)
                        .offset(0)
                        .size(vk::WHOLE_SIZE),
                ),
                Barrier::Image { .. } | Barrier::SwapchainImage { .. } => images.push(
                    vk::ImageMemoryBarrier2::default()
                        .src_stage_mask(p.src_stage)
                        .src_access_mask(p.src_access)
                        .dst_stage_mask(p.dst_stage)
                        .dst_access_mask(p.dst_access)
                        .old_layout(p.old_layout)
                        .new_layout(p.new_layout)
                        .src_queue_family_index(vk::QUEUE_FAMILY_IGNORED)
                        .dst_queue_family_index(vk::QUEUE_FAMILY_IGNORED)
                        .image(raw_image(b))
                        .subresource_range(color_range()),
                ),
            }
        }
        let dep = vk::DependencyInfo::default()
            .memory_barriers(memory)
            .buffer_memory_barriers(buffers)
            .image_memory_barriers(images);
        // SAFETY: every handle is live for the submission (borrowed by the recording closure).
        unsafe { self.dev().cmd_pipeline_barrier2(self.cmd, &dep) };
    }

    /// Vulkan 1.0 barriers: `vkCmdPipelineBarrier` takes one pair of stage masks for all its
    /// barriers, so each planned barrier is its own call (exactly the stages it names, no
    /// wider than the synchronization2 form).
    fn barrier1(&mut self, barriers: &[Barrier<'_>], planned: &[(usize, BarrierPlan)]) {
        for &(i, ref p) in planned {
            let b = &barriers[i];
            let l = p.legacy();
            // One barrier per call, so no vectors: at most one of the three slices is non-empty.
            let (mut memory, mut buffers, mut images) = (None, None, None);
            match b {
                Barrier::Global { .. } => {
                    memory =
                        Some(vk::MemoryBarrier::default().src_access_mask(l.src_access).dst_access_mask(l.dst_access))
                }
                Barrier::Buffer { buffer, .. } => {
                    buffers = Some(
                        vk::BufferMemoryBarrier::default()
                            .src_access_mask(l.src_access)
                            .dst_access_mask(l.dst_access)
                            .src_queue_family_index(vk::QUEUE_FAMILY_IGNORED)
                            .dst_queue_family_index(vk::QUEUE_FAMILY_IGNORED)
                            .buffer(buffer.raw)
                            .offset(0)
                            .size(vk::WHOLE_SIZE),
                    )
                }
                Barrier::Image { .. } | Barrier::SwapchainImage { .. } => {
                    images = Some(
                        vk::ImageMemoryBarrier::default()
                            .src_access_mask(l.src_access)
                            .dst_access_mask(l.dst_access)
                            .old_layout(p.old_layout)
                            .new_layout(p.new_layout)
                            .src_queue_family_index(vk::QUEUE_FAMILY_IGNORED)
                            .dst_queue_family_index(vk::QUEUE_FAMILY_IGNORED)
                            .image(raw_image(b))
                            .subresource_range(color_range()),
                    )
                }
            }
            // SAFETY: every handle is live for the submission (borrowed by the recording closure).
            unsafe {
                self.dev().cmd_pipeline_barrier(
                    self.cmd,
                    l.src_stage,
                    l.dst_stage,
                    vk::DependencyFlags::empty(),
                    memory.as_slice(),
                    buffers.as_slice(),
                    images.as_slice(),
                )
            };
        }
    }

    /// Shorthand for a single image transition.
    pub fn image_barrier(&mut self, image: &Image, from: &[Access], to: &[Access]) {
        self.barrier(&[Barrier::Image { image, from, to }]);
    }

    /// Shorthand for a single buffer transition.
    pub fn buffer_barrier(&mut self, buffer: &Buffer, from: &[Access], to: &[Access]) {
        self.barrier(&[Barrier::Buffer { buffer, from, to }]);
    }

    pub fn bind_compute(&mut self, pipeline: &ComputePipeline, set: &DescriptorSet) {
        // SAFETY: pipeline and set are live and were made for each other (checked at creation).
        unsafe {
            self.dev().cmd_bind_pipeline(self.cmd, vk::PipelineBindPoint::COMPUTE, pipeline.raw);
            self.dev().cmd_bind_descriptor_sets(
                self.cmd,
                vk::PipelineBindPoint::COMPUTE,
                pipeline.layout.layout,
                0,
                &[set.raw],
                &[],
            );
        }
    }

    pub fn push<T: bytemuck::Pod>(&mut self, pipeline: &ComputePipeline, data: &T) {
        let bytes = bytemuck::bytes_of(data);
        assert_eq!(bytes.len() as u32, pipeline.layout.push_size, "push constant size of {}", pipeline.name());
        // SAFETY: the range matches the layout's push-constant range.
        unsafe { self.dev().cmd_push_constants(self.cmd, pipeline.layout.layout, pipeline.layout.stages, 0, bytes) };
    }

    pub fn dispatch(&mut self, groups: [u32; 3]) {
        // SAFETY: a compute pipeline is bound by the caller.
        unsafe { self.dev().cmd_dispatch(self.cmd, groups[0], groups[1], groups[2]) };
    }

    pub fn dispatch_indirect(&mut self, args: &Buffer, offset: u64) {
        assert!(offset % 4 == 0 && offset + 12 <= args.size());
        // SAFETY: the buffer has INDIRECT usage (checked by validation) and room for the args.
        unsafe { self.dev().cmd_dispatch_indirect(self.cmd, args.raw, offset) };
    }

    /// `vkCmdUpdateBuffer`: at most 65536 bytes, a multiple of 4.
    pub fn update_buffer(&mut self, buffer: &Buffer, offset: u64, bytes: &[u8]) {
        assert!(bytes.len() % 4 == 0 && bytes.len() <= 65536 && offset + bytes.len() as u64 <= buffer.size());
        // SAFETY: range checked above.
        unsafe { self.dev().cmd_update_buffer(self.cmd, buffer.raw, offset, bytes) };
    }

    pub fn fill_buffer(&mut self, buffer: &Buffer, value: u32) {
        // SAFETY: whole-buffer fill.
        unsafe { self.dev().cmd_fill_buffer(self.cmd, buffer.raw, 0, vk::WHOLE_SIZE, value) };
    }

    /// `vkCmdFillBuffer` over `size` bytes from `offset` (both multiples of 4).
    pub fn fill_buffer_range(&mut self, buffer: &Buffer, offset: u64, size: u64, value: u32) {
        assert!(offset % 4 == 0 && size % 4 == 0 && size > 0 && offset + size <= buffer.size());
        // SAFETY: range checked above.
        unsafe { self.dev().cmd_fill_buffer(self.cmd, buffer.raw, offset, size, value) };
    }

    pub fn copy_buffer(&mut self, src: &Buffer, dst: &Buffer, src_offset: u64, dst_offset: u64, size: u64) {
        assert!(src_offset + size <= src.size() && dst_offset + size <= dst.size());
        let region = vk::BufferCopy { src_offset, dst_offset, size };
        // SAFETY: ranges checked above.
        unsafe { self.dev().cmd_copy_buffer(self.cmd, src.raw, dst.raw, &[region]) };
    }

    fn whole_image_copy(image: &Image) -> vk::BufferImageCopy {
        let e = image.extent();
        vk::BufferImageCopy {
            buffer_offset: 0,
            buffer_row_length: 0,
            buffer_image_height: 0,
            image_subresource: vk::ImageSubresourceLayers {
                aspect_mask: vk::ImageAspectFlags::COLOR,
                mip_level: 0,
                base_array_layer: 0,
                layer_count: 1,
            },
            image_offset: vk::Offset3D::default(),
            image_extent: vk::Extent3D { width: e[0], height: e[1], depth: e[2] },
        }
    }

    /// Copies a tightly packed buffer into the whole image (image in TransferWrite).
    pub fn copy_buffer_to_image(&mut self, src: &Buffer, dst: &Image) {
        assert!(src.size() >= dst.byte_size());
        // SAFETY: the buffer holds the whole image; the image is in TRANSFER_DST_OPTIMAL.
        unsafe {
            self.dev().cmd_copy_buffer_to_image(
                self.cmd,
                src.raw,
                dst.raw,
                vk::ImageLayout::TRANSFER_DST_OPTIMAL,
                &[Self::whole_image_copy(dst)],
            )
        };
    }

    /// Copies the z-slab `[z0, z0 + depth)` of `dst` (in TransferWrite) from the start of `src`,
    /// whose rows are `row_texels` texels apart (at least the image's width).
    pub fn copy_buffer_to_image_slab(&mut self, src: &Buffer, dst: &Image, z0: u32, depth: u32, row_texels: u32) {
        let [w, h, d] = dst.extent();
        assert!(row_texels >= w && z0 + depth <= d);
        assert!(
            src.size()
                >= u64::from(row_texels) * u64::from(h) * u64::from(depth) * super::image::texel_bytes(dst.format())
        );
        let mut region = Self::whole_image_copy(dst);
        region.buffer_row_length = row_texels;
        region.image_offset = vk::Offset3D { x: 0, y: 0, z: z0 as i32 };
        region.image_extent.depth = depth;
        // SAFETY: the buffer holds the slab (asserted); the image is in TRANSFER_DST_OPTIMAL.
        unsafe {
            self.dev().cmd_copy_buffer_to_image(
                self.cmd,
                src.raw,
                dst.raw,
                vk::ImageLayout::TRANSFER_DST_OPTIMAL,
                &[region],
            )
        };
    }

    /// Copies the whole image (in TransferRead) into a tightly packed buffer.
    pub fn copy_image_to_buffer(&mut self, src: &Image, dst: &Buffer) {
        assert!(dst.size() >= src.byte_size());
        // SAFETY: the buffer has room for the whole image; the image is in TRANSFER_SRC_OPTIMAL.
        unsafe {
            self.dev().cmd_copy_image_to_buffer(
                self.cmd,
                src.raw,
                vk::ImageLayout::TRANSFER_SRC_OPTIMAL,
                dst.raw,
                &[Self::whole_image_copy(src)],
            )
        };
    }

    /// Copies a whole image into another of the same extent and format.
    pub fn copy_image(&mut self, src: &Image, dst: &Image) {
        self.copy_image_region(src, dst, [0; 3], src.extent());
    }

    /// Copies the box at `offset` of `extent` texels between images of the same extent and format.
    pub fn copy_image_region(&mut self, src: &Image, dst: &Image, offset: [u32; 3], extent: [u32; 3]) {
        assert_eq!(src.extent(), dst.extent());
        assert_eq!(src.format(), dst.format());
        assert!((0..3).all(|a| offset[a] + extent[a] <= src.extent()[a]));
        if extent.contains(&0) {
            return;
        }
        let e = extent;
        let o = vk::Offset3D { x: offset[0] as i32, y: offset[1] as i32, z: offset[2] as i32 };
        let layers = vk::ImageSubresourceLayers {
            aspect_mask: vk::ImageAspectFlags::COLOR,
            mip_level: 0,
            base_array_layer: 0,
            layer_count: 1,
        };
        let region = vk::ImageCopy {
            src_subresource: layers,
            src_offset: o,
            dst_subresource: layers,
            dst_offset: o,
            extent: vk::Extent3D { width: e[0], height: e[1], depth: e[2] },
        };
        // SAFETY: same extent and format; layouts set by the caller's barriers.
        unsafe {
            self.dev().cmd_copy_image(
                self.cmd,
                src.raw,
                vk::ImageLayout::TRANSFER_SRC_OPTIMAL,
                dst.raw,
                vk::ImageLayout::TRANSFER_DST_OPTIMAL,
                &[region],
            )
        };
    }

    /// Clears a whole colour image (in TransferWrite) to `value`.
    pub fn clear_image(&mut self, image: &Image, value: [f32; 4]) {
        let color = vk::ClearColorValue { float32: value };
        // SAFETY: the image is in TRANSFER_DST_OPTIMAL.
        unsafe {
            self.dev().cmd_clear_color_image(
                self.cmd,
                image.raw,
                vk::ImageLayout::TRANSFER_DST_OPTIMAL,
                &color,
                &[color_range()],
            )
        };
    }

    pub fn reset_queries(&mut self, pool: &TimestampPool, first: u32, count: u32) {
        assert!(first + count <= pool.count());
        // SAFETY: the range lies within the pool (asserted above); the command buffer is recording.
        unsafe { self.dev().cmd_reset_query_pool(self.cmd, pool.raw, first, count) };
    }

    pub fn write_timestamp(&mut self, pool: &TimestampPool, index: u32) {
        assert!(index < pool.count());
        // SAFETY: the query was reset earlier in this or a previous, completed submission.
        unsafe {
            match self.ctx.api_path() {
                ApiPath::Vulkan13 => {
                    self.dev().cmd_write_timestamp2(self.cmd, vk::PipelineStageFlags2::ALL_COMMANDS, pool.raw, index)
                }
                ApiPath::Vulkan11 => self.dev().cmd_write_timestamp(self.cmd, LEGACY_TIMESTAMP_STAGE, pool.raw, index),
            }
        };
    }
}

impl Context {
    /// Records with `record`, submits, and waits for completion (at most the fence timeout).
    pub fn submit<R>(&self, label: &str, record: impl FnOnce(&mut Recorder<'_>) -> Result<R>) -> Result<R> {
        let shared = &self.shared;
        if let Some(earlier) = shared.abandoned() {
            return Err(Error::Unusable { earlier });
        }
        if shared.is_lost() {
            return Err(Error::DeviceLost { call: "an earlier call" });
        }
        if shared.faults.loses_device(label) {
            return Err(shared.note(Error::DeviceLost { call: "vkQueueSubmit (injected)" }));
        }
        let pool = *shared.command_pool.lock().unwrap_or_else(|p| p.into_inner());
        let ainfo = vk::CommandBufferAllocateInfo::default()
            .command_pool(pool)
            .level(vk::CommandBufferLevel::PRIMARY)
            .command_buffer_count(1);
        let cmd = {
            let _guard = shared.command_pool.lock().unwrap_or_else(|p| p.into_inner());
            // SAFETY: the pool is externally synchronised by the lock.
            unsafe { shared.device.allocate_command_buffers(&ainfo) }.vk("vkAllocateCommandBuffers")?[0]
        };
        shared.namer.name(cmd, label);
        let free_cmd = || {
            let _guard = shared.command_pool.lock().unwrap_or_else(|p| p.into_inner());
            // SAFETY: the command buffer is not pending (never submitted or its fence signalled).
            unsafe { shared.device.free_command_buffers(pool, &[cmd]) };
        };
        let begin = vk::CommandBufferBeginInfo::default().flags(vk::CommandBufferUsageFlags::ONE_TIME_SUBMIT);
        // SAFETY: a fresh command buffer.
        if let Err(r) = unsafe { shared.device.begin_command_buffer(cmd, &begin) } {
            free_cmd();
            return Err(Error::vk("vkBeginCommandBuffer", r));
        }
        let t0 = std::time::Instant::now();
        let mut rec = Recorder::wrap(self, cmd);
        rec.begin_label(label);
        let out = record(&mut rec);
        while rec.labels > 0 {
            rec.end_label();
        }
        // SAFETY: recording state; ending it even on error so it can be freed.
        let ended = unsafe { shared.device.end_command_buffer(cmd) };
        let spent = t0.elapsed().as_nanos() as u64;
        shared.recording_ns.fetch_add(spent, std::sync::atomic::Ordering::Relaxed);
        let out = match (out, ended) {
            (Ok(v), Ok(())) => v,
            (Err(e), _) => {
                free_cmd();
                return Err(e);
            }
            (_, Err(r)) => {
                free_cmd();
                return Err(Error::vk("vkEndCommandBuffer", r));
            }
        };
        let finfo = vk::FenceCreateInfo::default();
        // SAFETY: valid create info.
        let fence = match unsafe { shared.device.create_fence(&finfo, None) } {
            Ok(f) => f,
            Err(r) => {
                free_cmd();
                return Err(Error::vk("vkCreateFence", r));
            }
        };
        shared.namer.name(fence, &format!("{label} fence"));
        let submitted = {
            let queue = shared.queue.lock().unwrap_or_else(|p| p.into_inner());
            // SAFETY: queue access is serialised by the lock; the command buffer is executable.
            unsafe {
                match self.api_path() {
                    ApiPath::Vulkan13 => {
                        let cmds = [vk::CommandBufferSubmitInfo::default().command_buffer(cmd)];
                        let submit = [vk::SubmitInfo2::default().command_buffer_infos(&cmds)];
                        shared.device.queue_submit2(*queue, &submit, fence).map_err(|r| ("vkQueueSubmit2", r))
                    }
                    ApiPath::Vulkan11 => {
                        let cmds = [cmd];
                        let submit = [vk::SubmitInfo::default().command_buffers(&cmds)];
                        shared.device.queue_submit(*queue, &submit, fence).map_err(|r| ("vkQueueSubmit", r))
                    }
                }
            }
        };
        if let Err((call, r)) = submitted {
            // SAFETY: the submission failed, so no queue operation will signal or wait on this fence.
            unsafe { shared.device.destroy_fence(fence, None) };
            free_cmd();
            return Err(shared.note(Error::vk(call, r)));
        }
        let timeout = shared.fence_timeout;
        // SAFETY: the fence belongs to this device.
        match unsafe { shared.device.wait_for_fences(&[fence], true, timeout.as_nanos() as u64) } {
            Ok(()) => {}
            Err(vk::Result::TIMEOUT) => {
                // The work may still run: leak the command buffer and fence, and every resource
                // from now on (their Drops check `abandoned`), rather than free what it uses.
                let what = format!("submission `{label}`");
                shared.abandon(&what);
                return Err(Error::Timeout { what, seconds: timeout.as_secs_f64() });
            }
            Err(r) => return Err(shared.note(Error::vk("vkWaitForFences", r))),
        }
        // SAFETY: the fence signalled, so the command buffer is no longer pending.
        unsafe { shared.device.destroy_fence(fence, None) };
        free_cmd();
        Ok(out)
    }

    /// Uploads `data` into a new device-local storage buffer.
    pub fn upload_buffer<T: bytemuck::Pod>(
        &self,
        name: &str,
        data: &[T],
        usage: vk::BufferUsageFlags,
    ) -> Result<Buffer> {
        let bytes = std::mem::size_of_val(data).max(4) as u64;
        let buf = Buffer::new(
            self,
            name,
            bytes,
            usage | vk::BufferUsageFlags::TRANSFER_DST,
            gpu_allocator::MemoryLocation::GpuOnly,
        )?;
        let staging = Buffer::staging_with(self, &format!("{name} staging"), data)?;
        self.submit(&format!("upload {name}"), |rec| {
            rec.copy_buffer(&staging, &buf, 0, 0, bytes.min(staging.size()));
            Ok(())
        })?;
        Ok(buf)
    }

    /// Uploads tightly packed texels into a whole image, leaving it in `then`.
    pub fn upload_image<T: bytemuck::Pod>(&self, image: &Image, data: &[T], then: Access) -> Result<()> {
        self.upload_image_for(image, data, &[then])
    }

    /// Uploads tightly packed texels into a whole image, visible to every access in `then`.
    pub fn upload_image_for<T: bytemuck::Pod>(&self, image: &Image, data: &[T], then: &[Access]) -> Result<()> {
        let staging = Buffer::staging_with(self, &format!("{} staging", image.name()), data)?;
        if staging.size() < image.byte_size() {
            return Err(Error::Check(format!("{} bytes do not fill image `{}`", staging.size(), image.name())));
        }
        self.submit(&format!("upload {}", image.name()), |rec| {
            rec.image_barrier(image, &[Access::Nothing], &[Access::TransferWrite]);
            rec.copy_buffer_to_image(&staging, image);
            rec.image_barrier(image, &[Access::TransferWrite], then);
            Ok(())
        })
    }

    /// Reads a whole image back as tightly packed texels. `current` is its last access.
    pub fn read_image<T: bytemuck::Pod>(&self, image: &Image, current: Access) -> Result<Vec<T>> {
        let readback = Buffer::readback(self, &format!("{} readback", image.name()), image.byte_size())?;
        self.submit(&format!("read back {}", image.name()), |rec| {
            rec.image_barrier(image, &[current], &[Access::TransferRead]);
            rec.copy_image_to_buffer(image, &readback);
            rec.image_barrier(image, &[Access::TransferRead], &[current]);
            rec.buffer_barrier(&readback, &[Access::TransferWrite], &[Access::HostRead]);
            Ok(())
        })?;
        readback.read()
    }

    /// Reads a whole buffer back. `current` is its last access.
    pub fn read_buffer<T: bytemuck::Pod>(&self, buffer: &Buffer, current: Access) -> Result<Vec<T>> {
        let readback = Buffer::readback(self, &format!("{} readback", buffer.name()), buffer.size())?;
        self.submit(&format!("read back {}", buffer.name()), |rec| {
            rec.buffer_barrier(buffer, &[current], &[Access::TransferRead]);
            rec.copy_buffer(buffer, &readback, 0, 0, buffer.size());
            rec.buffer_barrier(&readback, &[Access::TransferWrite], &[Access::HostRead]);
            Ok(())
        })?;
        readback.read()
    }
}

impl Recorder<'_> {
    /// Starts rendering into `target` (in ColorAttachmentWrite), cleared to `clear`, with a
    /// full-target viewport and scissor: dynamic rendering on the Vulkan 1.3 path, the
    /// format's render pass and the image's framebuffer on the 1.1 path.
    pub fn begin_rendering(&mut self, target: &Image, clear: [f32; 4]) {
        let [w, h, _] = target.extent();
        let area = vk::Rect2D { offset: vk::Offset2D::default(), extent: vk::Extent2D { width: w, height: h } };
        let clear_value = vk::ClearValue { color: vk::ClearColorValue { float32: clear } };
        let viewport =
            vk::Viewport { x: 0.0, y: 0.0, width: w as f32, height: h as f32, min_depth: 0.0, max_depth: 1.0 };
        match self.ctx.api_path() {
            ApiPath::Vulkan13 => {
                let attachment = [vk::RenderingAttachmentInfo::default()
                    .image_view(target.view)
                    .image_layout(vk::ImageLayout::COLOR_ATTACHMENT_OPTIMAL)
                    .load_op(vk::AttachmentLoadOp::CLEAR)
                    .store_op(vk::AttachmentStoreOp::STORE)
                    .clear_value(clear_value)];
                let info = vk::RenderingInfo::default().render_area(area).layer_count(1).color_attachments(&attachment);
                // SAFETY: the target is a colour attachment image in COLOR_ATTACHMENT_OPTIMAL (caller's barrier).
                unsafe { self.dev().cmd_begin_rendering(self.cmd, &info) };
            }
            ApiPath::Vulkan11 => {
                assert!(
                    target.framebuffer != vk::Framebuffer::null(),
                    "`{}` was not made as a 2D colour attachment",
                    target.name()
                );
                // The pass exists: the target's framebuffer was made from it.
                let pass = self.ctx.shared.render_pass(target.format()).expect("render pass made with the framebuffer");
                let clears = [clear_value];
                let info = vk::RenderPassBeginInfo::default()
                    .render_pass(pass)
                    .framebuffer(target.framebuffer)
                    .render_area(area)
                    .clear_values(&clears);
                // SAFETY: the framebuffer's image is in COLOR_ATTACHMENT_OPTIMAL (caller's barrier),
                // the pass's initial layout.
                unsafe { self.dev().cmd_begin_render_pass(self.cmd, &info, vk::SubpassContents::INLINE) };
            }
        }
        // SAFETY: inside the rendering scope just begun.
        unsafe {
            self.dev().cmd_set_viewport(self.cmd, 0, &[viewport]);
            self.dev().cmd_set_scissor(self.cmd, 0, &[area]);
        }
    }

    pub fn end_rendering(&mut self) {
        // SAFETY: paired with begin_rendering on the same path.
        unsafe {
            match self.ctx.api_path() {
                ApiPath::Vulkan13 => self.dev().cmd_end_rendering(self.cmd),
                ApiPath::Vulkan11 => self.dev().cmd_end_render_pass(self.cmd),
            }
        }
    }

    pub fn bind_graphics(&mut self, pipeline: &GraphicsPipeline, set: &DescriptorSet) {
        // SAFETY: pipeline and set are live and made for each other.
        unsafe {
            self.dev().cmd_bind_pipeline(self.cmd, vk::PipelineBindPoint::GRAPHICS, pipeline.raw);
            self.dev().cmd_bind_descriptor_sets(
                self.cmd,
                vk::PipelineBindPoint::GRAPHICS,
                pipeline.layout.layout,
                0,
                &[set.raw],
                &[],
            );
        }
    }

    pub fn push_graphics<T: bytemuck::Pod>(&mut self, pipeline: &GraphicsPipeline, data: &T) {
        let bytes = bytemuck::bytes_of(data);
        assert_eq!(bytes.len() as u32, pipeline.layout.push_size, "push constant size of {}", pipeline.name());
        // SAFETY: the range matches the layout's push-constant range.
        unsafe { self.dev().cmd_push_constants(self.cmd, pipeline.layout.layout, pipeline.layout.stages, 0, bytes) };
    }

    pub fn bind_vertex_buffer(&mut self, buffer: &Buffer) {
        // SAFETY: the buffer has VERTEX_BUFFER usage (checked by validation).
        unsafe { self.dev().cmd_bind_vertex_buffers(self.cmd, 0, &[buffer.raw], &[0]) };
    }

    pub fn draw(&mut self, vertices: u32, first: u32) {
        // SAFETY: a graphics pipeline and vertex buffer are bound, inside begin/end rendering.
        unsafe { self.dev().cmd_draw(self.cmd, vertices, 1, first, 0) };
    }
}

impl Recorder<'_> {
    /// Clears a whole integer colour image (in TransferWrite) to `value` in every channel.
    pub fn clear_image_u32(&mut self, image: &Image, value: u32) {
        let color = vk::ClearColorValue { uint32: [value; 4] };
        // SAFETY: the image is in TRANSFER_DST_OPTIMAL.
        unsafe {
            self.dev().cmd_clear_color_image(
                self.cmd,
                image.raw,
                vk::ImageLayout::TRANSFER_DST_OPTIMAL,
                &color,
                &[color_range()],
            )
        };
    }

    /// `vkCmdDispatchIndirect` with the arguments at `offset` bytes into `args`.
    pub fn dispatch_indirect_at(&mut self, args: &Buffer, offset: u64) {
        self.dispatch_indirect(args, offset);
    }
}
