//! Compute pipelines, descriptor set layouts and descriptor sets (graphics pipelines: graphics.rs).
//!
//! A pipeline is made from an embedded `Shader`: its SPIR-V and the descriptor bindings build.rs
//! reflected from it (number, GLSL name, kind), which give the set layout. A descriptor set is
//! made by giving resources in binding order, and is checked against the shader's bindings
//! (a mismatch names the GLSL binding).

use std::sync::{Arc, Mutex};

use ash::vk;

use super::barriers::Target;
use super::buffer::Buffer;
use super::context::{Context, Shared};
use super::image::{Image, Sampler};
use super::sync::{Access, Track};
use crate::error::{Error, Result, VkResultExt};

pub use crate::shaders::{Binding, BindingAccess, BindingKind, Shader};

impl BindingKind {
    fn descriptor_type(self) -> vk::DescriptorType {
        match self {
            BindingKind::StorageImage => vk::DescriptorType::STORAGE_IMAGE,
            BindingKind::SampledImage => vk::DescriptorType::COMBINED_IMAGE_SAMPLER,
            BindingKind::StorageBuffer => vk::DescriptorType::STORAGE_BUFFER,
            BindingKind::UniformBuffer => vk::DescriptorType::UNIFORM_BUFFER,
        }
    }
}

/// A resource bound to the binding of this name in the shader (the GLSL variable's name, or for
/// a block without an instance name the block's), as build.rs reflected it.
pub type Named<'a> = (&'a str, Bound<'a>);

/// A resource bound at one binding.
#[derive(Clone, Copy)]
pub enum Bound<'a> {
    StorageImage(&'a Image),
    SampledImage(&'a Image, &'a Sampler),
    StorageBuffer(&'a Buffer),
    UniformBuffer(&'a Buffer),
}

impl<'a> Bound<'a> {
    /// The same binding again (bindings only borrow).
    pub fn reborrow(&self) -> Bound<'a> {
        match *self {
            Bound::StorageImage(i) => Bound::StorageImage(i),
            Bound::SampledImage(i, s) => Bound::SampledImage(i, s),
            Bound::StorageBuffer(b) => Bound::StorageBuffer(b),
            Bound::UniformBuffer(b) => Bound::UniformBuffer(b),
        }
    }

    fn kind(&self) -> BindingKind {
        match self {
            Bound::StorageImage(_) => BindingKind::StorageImage,
            Bound::SampledImage(..) => BindingKind::SampledImage,
            Bound::StorageBuffer(_) => BindingKind::StorageBuffer,
            Bound::UniformBuffer(_) => BindingKind::UniformBuffer,
        }
    }
}

/// The layout part shared by compute and graphics pipelines.
pub(crate) struct Layout {
    pub set_layout: vk::DescriptorSetLayout,
    pub layout: vk::PipelineLayout,
    pub bindings: Vec<Binding>,
    pub push_size: u32,
    pub stages: vk::ShaderStageFlags,
}

pub(crate) fn create_layout(
    shared: &Shared,
    name: &str,
    bindings: &[Binding],
    push_size: u32,
    stages: vk::ShaderStageFlags,
) -> Result<Layout> {
    let b: Vec<vk::DescriptorSetLayoutBinding> = bindings
        .iter()
        .map(|k| {
            vk::DescriptorSetLayoutBinding::default()
                .binding(k.binding)
                .descriptor_type(k.kind.descriptor_type())
                .descriptor_count(1)
                .stage_flags(stages)
        })
        .collect();
    let info = vk::DescriptorSetLayoutCreateInfo::default().bindings(&b);
    let set_layout =
        // SAFETY: valid create info; `b` outlives the call.
        unsafe { shared.device.create_descriptor_set_layout(&info, None) }.vk("vkCreateDescriptorSetLayout")?;
    shared.namer.name(set_layout, &format!("{name} set layout"));
    let ranges = [vk::PushConstantRange { stage_flags: stages, offset: 0, size: push_size }];
    let set_layouts = [set_layout];
    let mut linfo = vk::PipelineLayoutCreateInfo::default().set_layouts(&set_layouts);
    if push_size > 0 {
        linfo = linfo.push_constant_ranges(&ranges);
    }
    // SAFETY: valid create info.
    let layout = match unsafe { shared.device.create_pipeline_layout(&linfo, None) } {
        Ok(l) => l,
        Err(r) => {
            // SAFETY: the set layout was just created and nothing uses it yet.
            unsafe { shared.device.destroy_descriptor_set_layout(set_layout, None) };
            return Err(Error::vk("vkCreatePipelineLayout", r));
        }
    };
    shared.namer.name(layout, &format!("{name} pipeline layout"));
    Ok(Layout { set_layout, layout, bindings: bindings.to_vec(), push_size, stages })
}

/// # Safety
/// No pipeline or descriptor set made with `l` is in use on the device, and `l` is destroyed once.
pub(crate) unsafe fn destroy_layout(shared: &Shared, l: &Layout) {
    // SAFETY: the caller guarantees the layouts are idle and destroyed once (see # Safety).
    unsafe {
        shared.device.destroy_pipeline_layout(l.layout, None);
        shared.device.destroy_descriptor_set_layout(l.set_layout, None);
    }
}

pub(crate) fn shader_module(shared: &Shared, name: &str, spirv: &[u8]) -> Result<vk::ShaderModule> {
    let words = ash::util::read_spv(&mut std::io::Cursor::new(spirv))
        .map_err(|e| Error::Check(format!("shader `{name}` is not valid SPIR-V: {e}")))?;
    let info = vk::ShaderModuleCreateInfo::default().code(&words);
    // SAFETY: `words` is SPIR-V produced by build.rs.
    let module = unsafe { shared.device.create_shader_module(&info, None) }.vk("vkCreateShaderModule")?;
    shared.namer.name(module, name);
    Ok(module)
}

pub struct ComputePipeline {
    shared: Arc<Shared>,
    pub(crate) layout: Layout,
    pub(crate) raw: vk::Pipeline,
    name: String,
}

impl ComputePipeline {
    /// `spec` gives specialization constants 0, 1, 2, ... (u32 each), e.g. the workgroup size.
    /// The layout holds the shader's reflected bindings.
    pub fn new(ctx: &Context, name: &str, shader: &Shader, push_size: u32, spec: &[u32]) -> Result<Self> {
        let (spirv, bindings) = (shader.spirv, shader.bindings);
        let shared = ctx.shared.clone();
        if push_size > shared.info.max_push_constants_size {
            return Err(Error::Check(format!("{name}: {push_size} bytes of push constants exceed the device's limit")));
        }
        let layout = create_layout(&shared, name, bindings, push_size, vk::ShaderStageFlags::COMPUTE)?;
        let module = match shader_module(&shared, name, spirv) {
            Ok(m) => m,
            Err(e) => {
                // SAFETY: the layout was just made and no pipeline or set uses it.
                unsafe { destroy_layout(&shared, &layout) };
                return Err(e);
            }
        };
        let entries: Vec<vk::SpecializationMapEntry> = (0..spec.len() as u32)
            .map(|i| vk::SpecializationMapEntry { constant_id: i, offset: i * 4, size: 4 })
            .collect();
        let spec_data: &[u8] = bytemuck::cast_slice(spec);
        let spec_info = vk::SpecializationInfo::default().map_entries(&entries).data(spec_data);
        let mut stage = vk::PipelineShaderStageCreateInfo::default()
            .stage(vk::ShaderStageFlags::COMPUTE)
            .module(module)
            .name(c"main");
        if !spec.is_empty() {
            stage = stage.specialization_info(&spec_info);
        }
        let info = [vk::ComputePipelineCreateInfo::default().stage(stage).layout(layout.layout)];
        // SAFETY: module and layout are valid; the module is destroyed after creation.
        let result = unsafe { shared.device.create_compute_pipelines(vk::PipelineCache::null(), &info, None) };
        // SAFETY: pipeline creation has returned; a module may be destroyed once no creation uses it.
        unsafe { shared.device.destroy_shader_module(module, None) };
        let raw = match result {
            Ok(p) => p[0],
            Err((_, r)) => {
                // SAFETY: the pipeline was not created, so nothing uses the layout.
                unsafe { destroy_layout(&shared, &layout) };
                return Err(Error::vk("vkCreateComputePipelines", r));
            }
        };
        shared.namer.name(raw, name);
        Ok(Self { shared, layout, raw, name: name.to_string() })
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    pub fn push_size(&self) -> u32 {
        self.layout.push_size
    }
}

impl Drop for ComputePipeline {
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

/// One descriptor set, in its own small pool so that it frees itself.
pub struct DescriptorSet {
    shared: Arc<Shared>,
    pool: vk::DescriptorPool,
    pub(crate) raw: vk::DescriptorSet,
    /// What a dispatch (or the draws of a render pass) with this set does to each bound
    /// resource, from the shader's declared bindings.
    pub(crate) uses: Vec<SetUse>,
}

/// One bound resource's access by a dispatch, as the shader declares the binding.
#[derive(Clone)]
pub(crate) struct SetUse {
    pub id: u64,
    pub track: Arc<Mutex<Track>>,
    pub target: Target,
    pub access: Access,
}

impl SetUse {
    /// `graphics`: the binding is used by draws (vertex and fragment shaders), which may only
    /// read storage resources.
    fn of(set: &str, binding: &Binding, bound: &Bound<'_>, graphics: bool) -> Result<Self> {
        let storage = match (binding.access, graphics) {
            (BindingAccess::Read, false) => Access::ComputeRead,
            (BindingAccess::Write, false) => Access::ComputeWrite,
            (BindingAccess::ReadWrite, false) => Access::ComputeReadWrite,
            (BindingAccess::Read, true) => Access::FragmentRead,
            (_, true) => {
                return Err(Error::Check(format!(
                    "descriptor set `{set}`: binding {} `{}` is writable in a draw; declare it readonly",
                    binding.binding, binding.name
                )))
            }
        };
        let sampled = if graphics { Access::FragmentSampled } else { Access::ComputeSampled };
        let (id, track, target, access) = match *bound {
            Bound::StorageImage(i) => (i.id(), &i.track, Target::Image(i.raw), storage),
            Bound::SampledImage(i, _) => (i.id(), &i.track, Target::Image(i.raw), sampled),
            Bound::StorageBuffer(b) => (b.id(), &b.track, Target::Buffer(b.raw), storage),
            Bound::UniformBuffer(b) => (b.id(), &b.track, Target::Buffer(b.raw), Access::UniformRead),
        };
        Ok(SetUse { id, track: track.clone(), target, access })
    }
}

impl DescriptorSet {
    /// A set for `pipeline` binding each resource by its GLSL name, in any order; every
    /// binding of the shader must be given once, and no other.
    pub fn new(ctx: &Context, pipeline: &ComputePipeline, name: &str, resources: &[Named<'_>]) -> Result<Self> {
        Self::for_layout(ctx, &pipeline.layout, name, resources)
    }

    pub(crate) fn for_layout(ctx: &Context, layout: &Layout, name: &str, named: &[Named<'_>]) -> Result<Self> {
        let shared = ctx.shared.clone();
        let resources = &by_name(name, &layout.bindings, named)?;
        check_resources(name, &layout.bindings, resources)?;
        let mut sizes: Vec<vk::DescriptorPoolSize> = Vec::new();
        for k in &layout.bindings {
            let ty = k.kind.descriptor_type();
            match sizes.iter_mut().find(|s| s.ty == ty) {
                Some(s) => s.descriptor_count += 1,
                None => sizes.push(vk::DescriptorPoolSize { ty, descriptor_count: 1 }),
            }
        }
        let pinfo = vk::DescriptorPoolCreateInfo::default().max_sets(1).pool_sizes(&sizes);
        // SAFETY: valid create info.
        let pool = unsafe { shared.device.create_descriptor_pool(&pinfo, None) }.vk("vkCreateDescriptorPool")?;
        shared.namer.name(pool, &format!("{name} pool"));
        let layouts = [layout.set_layout];
        let ainfo = vk::DescriptorSetAllocateInfo::default().descriptor_pool(pool).set_layouts(&layouts);
        // SAFETY: the pool has room for exactly this set.
        let raw = match unsafe { shared.device.allocate_descriptor_sets(&ainfo) } {
            Ok(s) => s[0],
            Err(r) => {
                // SAFETY: the pool was just created and holds no set.
                unsafe { shared.device.destroy_descriptor_pool(pool, None) };
                return Err(Error::vk("vkAllocateDescriptorSets", r));
            }
        };
        shared.namer.name(raw, name);
        let mut image_infos = Vec::with_capacity(resources.len());
        let mut buffer_infos = Vec::with_capacity(resources.len());
        for r in resources {
            match r {
                Bound::StorageImage(img) => image_infos.push(vk::DescriptorImageInfo {
                    sampler: vk::Sampler::null(),
                    image_view: img.view,
                    image_layout: vk::ImageLayout::GENERAL,
                }),
                Bound::SampledImage(img, s) => image_infos.push(vk::DescriptorImageInfo {
                    sampler: s.raw,
                    image_view: img.view,
                    image_layout: vk::ImageLayout::SHADER_READ_ONLY_OPTIMAL,
                }),
                Bound::StorageBuffer(b) | Bound::UniformBuffer(b) => {
                    buffer_infos.push(vk::DescriptorBufferInfo { buffer: b.raw, offset: 0, range: vk::WHOLE_SIZE })
                }
            }
        }
        let (mut ii, mut bi) = (0, 0);
        let writes: Vec<vk::WriteDescriptorSet> = resources
            .iter()
            .enumerate()
            .map(|(i, r)| {
                let w = vk::WriteDescriptorSet::default()
                    .dst_set(raw)
                    .dst_binding(i as u32)
                    .descriptor_type(r.kind().descriptor_type());
                match r {
                    Bound::StorageImage(_) | Bound::SampledImage(..) => {
                        ii += 1;
                        w.image_info(std::slice::from_ref(&image_infos[ii - 1]))
                    }
                    _ => {
                        bi += 1;
                        w.buffer_info(std::slice::from_ref(&buffer_infos[bi - 1]))
                    }
                }
            })
            .collect();
        // SAFETY: every write names a live resource of the kind the layout declares.
        unsafe { shared.device.update_descriptor_sets(&writes, &[]) };
        let graphics = layout.stages != vk::ShaderStageFlags::COMPUTE;
        let uses = match resources.iter().zip(&layout.bindings).map(|(r, b)| SetUse::of(name, b, r, graphics)).collect()
        {
            Ok(u) => u,
            Err(e) => {
                // SAFETY: the set was just made and is in no command buffer; its pool goes with it.
                unsafe { shared.device.destroy_descriptor_pool(pool, None) };
                return Err(e);
            }
        };
        Ok(Self { shared, pool, raw, uses })
    }
}

impl Drop for DescriptorSet {
    fn drop(&mut self) {
        if self.shared.abandoned().is_some() {
            return; // a timed-out submission may still use it (Shared::abandon)
        }
        // SAFETY: no submission using it is in flight; destroying the pool frees the set.
        unsafe { self.shared.device.destroy_descriptor_pool(self.pool, None) };
    }
}

/// The named resources in the shader's binding order; a name the shader lacks, one given twice
/// or a binding not given is refused, naming it and listing the shader's bindings.
fn by_name<'a>(set: &str, bindings: &[Binding], named: &[Named<'a>]) -> Result<Vec<Bound<'a>>> {
    let list = || bindings.iter().map(|b| format!("{} `{}`", b.binding, b.name)).collect::<Vec<_>>().join(", ");
    for (i, (n, _)) in named.iter().enumerate() {
        if !bindings.iter().any(|b| b.name == *n) {
            return Err(Error::Check(format!(
                "descriptor set `{set}`: the shader has no binding `{n}` (its bindings: {})",
                list()
            )));
        }
        if named[..i].iter().any(|(m, _)| m == n) {
            return Err(Error::Check(format!("descriptor set `{set}`: binding `{n}` given twice")));
        }
    }
    bindings
        .iter()
        .map(|b| match named.iter().find(|(n, _)| *n == b.name) {
            Some((_, r)) => Ok(r.reborrow()),
            None => Err(Error::Check(format!(
                "descriptor set `{set}`: binding {} `{}` is not given (the shader's bindings: {})",
                b.binding,
                b.name,
                list()
            ))),
        })
        .collect()
}

/// The resources of a descriptor set against the shader's bindings, in binding order.
fn check_resources(set: &str, bindings: &[Binding], resources: &[Bound<'_>]) -> Result<()> {
    let given: Vec<BindingKind> = resources.iter().map(|r| r.kind()).collect();
    let wanted: Vec<BindingKind> = bindings.iter().map(|b| b.kind).collect();
    if given == wanted {
        return Ok(());
    }
    let shader: Vec<String> = bindings.iter().map(|b| format!("{} `{}`: {:?}", b.binding, b.name, b.kind)).collect();
    let first = bindings.iter().zip(&given).find(|(b, k)| b.kind != **k);
    let why = match first {
        Some((b, k)) => format!("binding {} `{}` is a {:?}, given a {k:?}", b.binding, b.name, b.kind),
        None => format!("{} resources given, the shader has {} bindings", given.len(), bindings.len()),
    };
    Err(Error::Check(format!("descriptor set `{set}`: {why} (the shader's bindings: {})", shader.join(", "))))
}
