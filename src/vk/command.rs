//! Recording command buffers: the [`Recorder`] with compute and transfer commands, each
//! declaring what it does to the resources it names, so that its barriers are derived
//! (barriers.rs). Submitting is `submit.rs`, drawing `draw.rs`.

use std::sync::{Arc, Mutex};

use ash::vk;

use super::barriers::{lock, BarrierScratch, Pending, Use};
use super::buffer::Buffer;
use super::context::ApiPath;
use super::context::Context;
use super::image::{color_range, Image};
use super::pipeline::{ComputePipeline, DescriptorSet, SetUse};
use super::query::TimestampPool;
use super::sync::{Access, AccessSet, Track, LEGACY_TIMESTAMP_STAGE};

pub struct Recorder<'c> {
    pub(super) ctx: &'c Context,
    pub(crate) cmd: vk::CommandBuffer,
    pub(super) labels: u32,
    /// Declared, not yet planned: flushed into one barrier before the next command.
    pub(super) pending: Vec<Pending>,
    /// Every track this recording changed, with its value before the recording, to undo if
    /// the command buffer is never submitted.
    pub(super) journal: Vec<(Arc<Mutex<Track>>, Track)>,
    /// The bound compute set's uses, declared again by every dispatch.
    pub(super) compute_uses: Vec<SetUse>,
    /// Reused by every barrier: no allocation per barrier.
    pub(super) scratch: BarrierScratch,
}

impl<'c> Recorder<'c> {
    /// Records into `cmd` (begun by the caller), for submissions `Context::submit` does not make.
    pub(crate) fn wrap(ctx: &'c Context, cmd: vk::CommandBuffer) -> Self {
        Self {
            ctx,
            cmd,
            labels: 0,
            pending: Vec::with_capacity(16),
            journal: Vec::with_capacity(32),
            compute_uses: Vec::with_capacity(16),
            scratch: BarrierScratch::default(),
        }
    }

    /// Records the barriers still declared and closes any labels left open: the end of a
    /// recording.
    pub(crate) fn finish(&mut self) {
        self.flush_ahead();
        while self.labels > 0 {
            self.end_label();
        }
    }

    /// The command buffer will not be submitted: every track goes back to what it was.
    pub(crate) fn rollback(&mut self) {
        self.pending.clear();
        for (track, before) in self.journal.drain(..) {
            *lock(&track) = before;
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

    /// Binds a compute pipeline and its set; every dispatch until the next bind declares the
    /// set's uses (each binding's access as the shader declares it: `readonly`, `writeonly`).
    pub fn bind_compute(&mut self, pipeline: &ComputePipeline, set: &DescriptorSet) {
        self.compute_uses.clear();
        self.compute_uses.extend(set.uses.iter().cloned());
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

    fn declare_set_uses(&mut self) {
        let uses = std::mem::take(&mut self.compute_uses);
        for u in &uses {
            self.declare(u.id, &u.track, u.target, AccessSet::of(&[u.access]));
        }
        self.compute_uses = uses;
    }

    pub fn dispatch(&mut self, groups: [u32; 3]) {
        self.declare_set_uses();
        self.flush();
        // SAFETY: a compute pipeline is bound by the caller.
        unsafe { self.dev().cmd_dispatch(self.cmd, groups[0], groups[1], groups[2]) };
    }

    pub fn dispatch_indirect(&mut self, args: &Buffer, offset: u64) {
        assert!(offset % 4 == 0 && offset + 12 <= args.size());
        self.declare_set_uses();
        self.before(&[Use::Buffer(args, &[Access::IndirectRead])]);
        // SAFETY: the buffer has INDIRECT usage (checked by validation) and room for the args.
        unsafe { self.dev().cmd_dispatch_indirect(self.cmd, args.raw, offset) };
    }

    /// `vkCmdUpdateBuffer`: at most 65536 bytes, a multiple of 4.
    pub fn update_buffer(&mut self, buffer: &Buffer, offset: u64, bytes: &[u8]) {
        assert!(bytes.len() % 4 == 0 && bytes.len() <= 65536 && offset + bytes.len() as u64 <= buffer.size());
        self.before(&[Use::Buffer(buffer, &[Access::TransferWrite])]);
        // SAFETY: range checked above.
        unsafe { self.dev().cmd_update_buffer(self.cmd, buffer.raw, offset, bytes) };
    }

    pub fn fill_buffer(&mut self, buffer: &Buffer, value: u32) {
        self.before(&[Use::Buffer(buffer, &[Access::TransferWrite])]);
        // SAFETY: whole-buffer fill.
        unsafe { self.dev().cmd_fill_buffer(self.cmd, buffer.raw, 0, vk::WHOLE_SIZE, value) };
    }

    /// Tests only (the validation canary): `vkCmdFillBuffer` that declares nothing, so that no
    /// barrier is derived before it.
    #[doc(hidden)]
    pub fn fill_buffer_undeclared(&mut self, buffer: &Buffer, value: u32) {
        self.flush();
        // SAFETY: whole-buffer fill; the missing barrier is the canary's point.
        unsafe { self.dev().cmd_fill_buffer(self.cmd, buffer.raw, 0, vk::WHOLE_SIZE, value) };
    }

    /// `vkCmdFillBuffer` over `size` bytes from `offset` (both multiples of 4).
    pub fn fill_buffer_range(&mut self, buffer: &Buffer, offset: u64, size: u64, value: u32) {
        assert!(offset % 4 == 0 && size % 4 == 0 && size > 0 && offset + size <= buffer.size());
        self.before(&[Use::Buffer(buffer, &[Access::TransferWrite])]);
        // SAFETY: range checked above.
        unsafe { self.dev().cmd_fill_buffer(self.cmd, buffer.raw, offset, size, value) };
    }

    pub fn copy_buffer(&mut self, src: &Buffer, dst: &Buffer, src_offset: u64, dst_offset: u64, size: u64) {
        assert!(src_offset + size <= src.size() && dst_offset + size <= dst.size());
        self.before(&[Use::Buffer(src, &[Access::TransferRead]), Use::Buffer(dst, &[Access::TransferWrite])]);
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

    /// Copies a tightly packed buffer into the whole image .
    pub fn copy_buffer_to_image(&mut self, src: &Buffer, dst: &Image) {
        assert!(src.size() >= dst.byte_size());
        self.before(&[Use::Buffer(src, &[Access::TransferRead]), Use::Image(dst, &[Access::TransferWrite])]);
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

    /// Copies the z-slab `[z0, z0 + depth)` of `dst` from the start of `src`,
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
        self.before(&[Use::Buffer(src, &[Access::TransferRead]), Use::Image(dst, &[Access::TransferWrite])]);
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

    /// Copies the whole image into a tightly packed buffer.
    pub fn copy_image_to_buffer(&mut self, src: &Image, dst: &Buffer) {
        assert!(dst.size() >= src.byte_size());
        self.before(&[Use::Image(src, &[Access::TransferRead]), Use::Buffer(dst, &[Access::TransferWrite])]);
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

    /// Copies the box at `offset` of `extent` texels between images of the same format (the box
    /// inside both; a grown pool's atlas is larger than the one it replaces).
    pub fn copy_image_region(&mut self, src: &Image, dst: &Image, offset: [u32; 3], extent: [u32; 3]) {
        assert_eq!(src.format(), dst.format());
        assert!((0..3).all(|a| offset[a] + extent[a] <= src.extent()[a].min(dst.extent()[a])));
        if extent.contains(&0) {
            return;
        }
        self.before(&[Use::Image(src, &[Access::TransferRead]), Use::Image(dst, &[Access::TransferWrite])]);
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
        // SAFETY: same format, the box inside both; layouts set by the barrier `before` recorded.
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

    /// Clears a whole colour image to `value`.
    pub fn clear_image(&mut self, image: &Image, value: [f32; 4]) {
        let color = vk::ClearColorValue { float32: value };
        self.before(&[Use::Image(image, &[Access::TransferWrite])]);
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

    /// Writes a timestamp after the barriers of every use declared so far.
    pub fn write_timestamp(&mut self, pool: &TimestampPool, index: u32) {
        assert!(index < pool.count());
        self.flush_ahead();
        // SAFETY: the query was reset earlier in this or a previous, completed submission.
        unsafe {
            match self.ctx.api_path() {
                ApiPath::Vulkan13 => {
                    self.dev().cmd_write_timestamp2(self.cmd, vk::PipelineStageFlags2::ALL_COMMANDS, pool.raw, index)
                }
                ApiPath::Vulkan11 => self.dev().cmd_write_timestamp(self.cmd, LEGACY_TIMESTAMP_STAGE, pool.raw, index),
            }
        };
        // An execution dependency after the stamp (no memory access, so nothing else changes):
        // lavapipe (Mesa 22.3) writes a stamp recorded after a draw only at its next flush, so
        // a compute region without a barrier of its own was timed as ~0 ms after a slice render
        // (both stamps written after the dispatch). A barrier flushes there; on other devices it
        // only orders the stamp before the work it starts timing.
        // SAFETY: a plain execution barrier in a recording command buffer.
        unsafe {
            match self.ctx.api_path() {
                ApiPath::Vulkan13 => {
                    let m = [vk::MemoryBarrier2::default()
                        .src_stage_mask(vk::PipelineStageFlags2::ALL_COMMANDS)
                        .dst_stage_mask(vk::PipelineStageFlags2::ALL_COMMANDS)];
                    self.dev().cmd_pipeline_barrier2(self.cmd, &vk::DependencyInfo::default().memory_barriers(&m))
                }
                ApiPath::Vulkan11 => self.dev().cmd_pipeline_barrier(
                    self.cmd,
                    vk::PipelineStageFlags::ALL_COMMANDS,
                    vk::PipelineStageFlags::ALL_COMMANDS,
                    vk::DependencyFlags::empty(),
                    &[],
                    &[],
                    &[],
                ),
            }
        };
    }
}

impl Recorder<'_> {
    /// Clears a whole integer colour image to `value` in every channel.
    pub fn clear_image_u32(&mut self, image: &Image, value: u32) {
        let color = vk::ClearColorValue { uint32: [value; 4] };
        self.before(&[Use::Image(image, &[Access::TransferWrite])]);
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
