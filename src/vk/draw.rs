//! Recording draws: rendering into a colour target on either API path, graphics pipelines.

use ash::vk;

use super::barriers::Use;
use super::buffer::Buffer;
use super::command::Recorder;
use super::context::ApiPath;
use super::graphics::GraphicsPipeline;
use super::image::Image;
use super::pipeline::DescriptorSet;
use super::sync::Access;

impl Recorder<'_> {
    /// Starts rendering into `target`, cleared to `clear`, with a full-target viewport and
    /// scissor: dynamic rendering on the Vulkan 1.3 path, the format's render pass and the
    /// image's framebuffer on the 1.1 path. `sets` are what the draws inside will bind: their
    /// uses and the target's are declared here, and the barriers recorded before the pass
    /// begins (none may be recorded inside it).
    pub fn begin_rendering(&mut self, target: &Image, clear: [f32; 4], sets: &[&DescriptorSet]) {
        for set in sets {
            self.uses_of(set);
        }
        self.before(&[Use::Image(target, &[Access::ColorAttachmentWrite])]);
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
                // SAFETY: the target is a colour attachment image in COLOR_ATTACHMENT_OPTIMAL (declared above).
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
                // SAFETY: the framebuffer's image is in COLOR_ATTACHMENT_OPTIMAL (declared above),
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
