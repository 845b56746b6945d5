//! Recording command buffers: the [`Recorder`] with barriers, compute and transfer commands.
//! Submitting them is `submit.rs`, drawing `draw.rs`.

use ash::vk;

use super::buffer::Buffer;
use super::context::ApiPath;
use super::context::Context;
use super::image::{color_range, Image};
use super::pipeline::{ComputePipeline, DescriptorSet};
use super::query::TimestampPool;
use super::sync::{plan, Access, BarrierPlan, LEGACY_TIMESTAMP_STAGE};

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
    pub(super) ctx: &'c Context,
    pub(crate) cmd: vk::CommandBuffer,
    pub(super) labels: u32,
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
    pub(super) fn dev(&self) -> &ash::Device {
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
