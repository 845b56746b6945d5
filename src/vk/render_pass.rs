//! Render-pass objects for the Vulkan 1.1 path, where dynamic rendering is absent.
//!
//! The renderer draws into one colour attachment, cleared at the start and stored at the end,
//! in COLOR_ATTACHMENT_OPTIMAL throughout: the layout changes stay in the barrier table
//! (`Access::ColorAttachmentWrite`), exactly as with dynamic rendering. One render pass per
//! colour format lives in the context; each colour-attachment image owns its framebuffer.

use ash::vk;

use super::context::Shared;
use crate::error::{Result, VkResultExt};

/// Creates the single-subpass, single-attachment render pass for `format`.
pub(crate) fn create(shared: &Shared, format: vk::Format) -> Result<vk::RenderPass> {
    let layout = vk::ImageLayout::COLOR_ATTACHMENT_OPTIMAL;
    let attachments = [vk::AttachmentDescription::default()
        .format(format)
        .samples(vk::SampleCountFlags::TYPE_1)
        .load_op(vk::AttachmentLoadOp::CLEAR)
        .store_op(vk::AttachmentStoreOp::STORE)
        .stencil_load_op(vk::AttachmentLoadOp::DONT_CARE)
        .stencil_store_op(vk::AttachmentStoreOp::DONT_CARE)
        .initial_layout(layout)
        .final_layout(layout)];
    let color = [vk::AttachmentReference { attachment: 0, layout }];
    let subpasses = [vk::SubpassDescription::default()
        .pipeline_bind_point(vk::PipelineBindPoint::GRAPHICS)
        .color_attachments(&color)];
    // The barriers around the pass (recorded outside it) order it against earlier and later
    // work; these dependencies say the same for the attachment's load and store.
    let stage = vk::PipelineStageFlags::COLOR_ATTACHMENT_OUTPUT;
    let access = vk::AccessFlags::COLOR_ATTACHMENT_READ | vk::AccessFlags::COLOR_ATTACHMENT_WRITE;
    let dependencies = [
        vk::SubpassDependency::default()
            .src_subpass(vk::SUBPASS_EXTERNAL)
            .dst_subpass(0)
            .src_stage_mask(stage)
            .dst_stage_mask(stage)
            .src_access_mask(vk::AccessFlags::COLOR_ATTACHMENT_WRITE)
            .dst_access_mask(access),
        vk::SubpassDependency::default()
            .src_subpass(0)
            .dst_subpass(vk::SUBPASS_EXTERNAL)
            .src_stage_mask(stage)
            .dst_stage_mask(stage)
            .src_access_mask(vk::AccessFlags::COLOR_ATTACHMENT_WRITE)
            .dst_access_mask(access),
    ];
    let info =
        vk::RenderPassCreateInfo::default().attachments(&attachments).subpasses(&subpasses).dependencies(&dependencies);
    // SAFETY: every array lives for the call.
    let raw = unsafe { shared.device.create_render_pass(&info, None) }.vk("vkCreateRenderPass")?;
    shared.namer.name(raw, &format!("render pass ({format:?})"));
    Ok(raw)
}

/// A framebuffer of one 2D colour view for `pass`.
pub(crate) fn framebuffer(
    shared: &Shared,
    pass: vk::RenderPass,
    view: vk::ImageView,
    extent: [u32; 3],
    name: &str,
) -> Result<vk::Framebuffer> {
    let views = [view];
    let info = vk::FramebufferCreateInfo::default()
        .render_pass(pass)
        .attachments(&views)
        .width(extent[0])
        .height(extent[1])
        .layers(1);
    // SAFETY: the view belongs to a live colour-attachment image of this extent.
    let raw = unsafe { shared.device.create_framebuffer(&info, None) }.vk("vkCreateFramebuffer")?;
    shared.namer.name(raw, &format!("{name} framebuffer"));
    Ok(raw)
}
