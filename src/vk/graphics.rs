//! Graphics pipelines (the slice renderer's): one colour attachment, dynamic rendering on the
//! Vulkan 1.3 path and a render pass on the 1.1 path, with the union of both stages' reflected
//! bindings as the set layout.

use std::sync::Arc;

use ash::vk;

use super::context::{ApiPath, Context, Shared};
use super::pipeline::{create_layout, destroy_layout, shader_module, DescriptorSet, Layout, Named};
use crate::error::{Error, Result};
use crate::shaders::{Binding, Shader};

/// How a graphics pipeline blends into its colour target.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Blend {
    /// Overwrite.
    None,
    /// Premultiplied "over", for back-to-front compositing: `src + (1 - src.a) * dst`.
    PremultipliedOver,
}

/// A graphics pipeline for dynamic rendering into one colour attachment, drawing triangle
/// lists of `vertex_stride`-byte vertices whose first attribute is a vec3 at offset 0.
pub struct GraphicsPipeline {
    shared: Arc<Shared>,
    pub(crate) layout: Layout,
    pub(crate) raw: vk::Pipeline,
    name: String,
}

impl GraphicsPipeline {
    /// The layout holds the union of both shaders' reflected bindings (a binding both declare
    /// must have one kind).
    pub fn new(
        ctx: &Context,
        name: &str,
        (vertex, fragment): (&Shader, &Shader),
        push_size: u32,
        color_format: vk::Format,
        blend: Blend,
        fragment_spec: &[u32],
    ) -> Result<Self> {
        let shared = ctx.shared.clone();
        let stages = vk::ShaderStageFlags::VERTEX | vk::ShaderStageFlags::FRAGMENT;
        let bindings = union_of(name, vertex.bindings, fragment.bindings)?;
        let (vertex_spirv, fragment_spirv) = (vertex.spirv, fragment.spirv);
        let layout = create_layout(&shared, name, &bindings, push_size, stages)?;
        let vs = match shader_module(&shared, &format!("{name} vertex"), vertex_spirv) {
            Ok(m) => m,
            Err(e) => {
                // SAFETY: the pipeline was not created, so nothing uses the layout.
                unsafe { destroy_layout(&shared, &layout) };
                return Err(e);
            }
        };
        let fs = match shader_module(&shared, &format!("{name} fragment"), fragment_spirv) {
            Ok(m) => m,
            Err(e) => {
                // SAFETY: creation stopped before any pipeline used these modules or the layout.
                unsafe {
                    shared.device.destroy_shader_module(vs, None);
                    destroy_layout(&shared, &layout);
                }
                return Err(e);
            }
        };
        let entries: Vec<vk::SpecializationMapEntry> = (0..fragment_spec.len() as u32)
            .map(|i| vk::SpecializationMapEntry { constant_id: i, offset: i * 4, size: 4 })
            .collect();
        let spec_info =
            vk::SpecializationInfo::default().map_entries(&entries).data(bytemuck::cast_slice(fragment_spec));
        let mut fs_stage =
            vk::PipelineShaderStageCreateInfo::default().stage(vk::ShaderStageFlags::FRAGMENT).module(fs).name(c"main");
        if !fragment_spec.is_empty() {
            fs_stage = fs_stage.specialization_info(&spec_info);
        }
        let shader_stages = [
            vk::PipelineShaderStageCreateInfo::default().stage(vk::ShaderStageFlags::VERTEX).module(vs).name(c"main"),
            fs_stage,
        ];
        let vb =
            [vk::VertexInputBindingDescription { binding: 0, stride: 12, input_rate: vk::VertexInputRate::VERTEX }];
        let va = [vk::VertexInputAttributeDescription {
            location: 0,
            binding: 0,
            format: vk::Format::R32G32B32_SFLOAT,
            offset: 0,
        }];
        let vertex_input = vk::PipelineVertexInputStateCreateInfo::default()
            .vertex_binding_descriptions(&vb)
            .vertex_attribute_descriptions(&va);
        let assembly =
            vk::PipelineInputAssemblyStateCreateInfo::default().topology(vk::PrimitiveTopology::TRIANGLE_LIST);
        let viewport = vk::PipelineViewportStateCreateInfo::default().viewport_count(1).scissor_count(1);
        let raster = vk::PipelineRasterizationStateCreateInfo::default()
            .polygon_mode(vk::PolygonMode::FILL)
            .cull_mode(vk::CullModeFlags::NONE)
            .front_face(vk::FrontFace::COUNTER_CLOCKWISE)
            .line_width(1.0);
        let multisample =
            vk::PipelineMultisampleStateCreateInfo::default().rasterization_samples(vk::SampleCountFlags::TYPE_1);
        let attachment = match blend {
            Blend::None => {
                vk::PipelineColorBlendAttachmentState::default().color_write_mask(vk::ColorComponentFlags::RGBA)
            }
            Blend::PremultipliedOver => vk::PipelineColorBlendAttachmentState::default()
                .blend_enable(true)
                .src_color_blend_factor(vk::BlendFactor::ONE)
                .dst_color_blend_factor(vk::BlendFactor::ONE_MINUS_SRC_ALPHA)
                .color_blend_op(vk::BlendOp::ADD)
                .src_alpha_blend_factor(vk::BlendFactor::ONE)
                .dst_alpha_blend_factor(vk::BlendFactor::ONE_MINUS_SRC_ALPHA)
                .alpha_blend_op(vk::BlendOp::ADD)
                .color_write_mask(vk::ColorComponentFlags::RGBA),
        };
        let attachments = [attachment];
        let color_blend = vk::PipelineColorBlendStateCreateInfo::default().attachments(&attachments);
        let dynamic_states = [vk::DynamicState::VIEWPORT, vk::DynamicState::SCISSOR];
        let dynamic = vk::PipelineDynamicStateCreateInfo::default().dynamic_states(&dynamic_states);
        let formats = [color_format];
        let mut rendering = vk::PipelineRenderingCreateInfo::default().color_attachment_formats(&formats);
        let render_pass = match shared.api {
            ApiPath::Vulkan13 => vk::RenderPass::null(),
            ApiPath::Vulkan11 => match shared.render_pass(color_format) {
                Ok(p) => p,
                Err(e) => {
                    // SAFETY: creation stopped before any pipeline used these modules or the layout.
                    unsafe {
                        shared.device.destroy_shader_module(vs, None);
                        shared.device.destroy_shader_module(fs, None);
                        destroy_layout(&shared, &layout);
                    }
                    return Err(e);
                }
            },
        };
        let info = vk::GraphicsPipelineCreateInfo::default()
            .stages(&shader_stages)
            .vertex_input_state(&vertex_input)
            .input_assembly_state(&assembly)
            .viewport_state(&viewport)
            .rasterization_state(&raster)
            .multisample_state(&multisample)
            .color_blend_state(&color_blend)
            .dynamic_state(&dynamic)
            .layout(layout.layout);
        let info = [match shared.api {
            ApiPath::Vulkan13 => info.push_next(&mut rendering),
            ApiPath::Vulkan11 => info.render_pass(render_pass).subpass(0),
        }];
        // SAFETY: every referenced struct lives until the call returns; modules are destroyed after.
        let result = unsafe { shared.device.create_graphics_pipelines(vk::PipelineCache::null(), &info, None) };
        // SAFETY: pipeline creation has returned; the modules are no longer needed.
        unsafe {
            shared.device.destroy_shader_module(vs, None);
            shared.device.destroy_shader_module(fs, None);
        }
        let raw = match result {
            Ok(p) => p[0],
            Err((_, r)) => {
                // SAFETY: the pipeline was not created, so nothing uses the layout.
                unsafe { destroy_layout(&shared, &layout) };
                return Err(Error::vk("vkCreateGraphicsPipelines", r));
            }
        };
        shared.namer.name(raw, name);
        Ok(Self { shared, layout, raw, name: name.to_string() })
    }

    pub fn name(&self) -> &str {
        &self.name
    }
}

impl Drop for GraphicsPipeline {
    fn drop(&mut self) {
        if self.shared.abandoned().is_some() {
            return; // a timed-out submission may still use it (Shared::abandon)
        }
        // SAFETY: no submission using it is in flight.
        unsafe {
            self.shared.device.destroy_pipeline(self.raw, None);
            destroy_layout(&self.shared, &self.layout);
        }
    }
}

impl DescriptorSet {
    pub fn for_graphics(
        ctx: &Context,
        pipeline: &GraphicsPipeline,
        name: &str,
        resources: &[Named<'_>],
    ) -> Result<Self> {
        Self::for_layout(ctx, &pipeline.layout, name, resources)
    }
}

/// Both stages' bindings, merged by number.
fn union_of(name: &str, a: &[Binding], b: &[Binding]) -> Result<Vec<Binding>> {
    let mut all: Vec<Binding> = a.to_vec();
    for x in b {
        match all.iter().find(|y| y.binding == x.binding) {
            Some(y) if y.kind != x.kind => {
                return Err(Error::Check(format!(
                    "{name}: binding {} is `{}` ({:?}) in one stage and `{}` ({:?}) in the other",
                    x.binding, y.name, y.kind, x.name, x.kind
                )))
            }
            Some(_) => {}
            None => all.push(*x),
        }
    }
    all.sort_by_key(|b| b.binding);
    Ok(all)
}
