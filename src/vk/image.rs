//! 2D and 3D images that free themselves, and samplers.

use std::sync::{Arc, Mutex};

use ash::vk;

use super::sync::Track;
use gpu_allocator::vulkan::Allocation;
use gpu_allocator::MemoryLocation;

use super::context::{ApiPath, Context, Shared};
use super::memory;
use super::render_pass;
use crate::error::{Error, Result, VkResultExt};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Dim {
    D2,
    D3,
}

pub struct Image {
    shared: Arc<Shared>,
    pub(crate) raw: vk::Image,
    pub(crate) view: vk::ImageView,
    /// The Vulkan 1.1 path's framebuffer of a 2D colour attachment (null otherwise).
    pub(crate) framebuffer: vk::Framebuffer,
    allocation: Option<Allocation>,
    extent: [u32; 3],
    format: vk::Format,
    dim: Dim,
    name: String,
    id: u64,
    /// Its accesses so far, from which the recorder derives its barriers (`sync::plan_use`).
    pub(crate) track: Arc<Mutex<Track>>,
}

/// Bytes per texel of the formats vkdeform uses.
pub fn texel_bytes(format: vk::Format) -> u64 {
    match format {
        vk::Format::R32G32B32A32_SFLOAT => 16,
        vk::Format::R16G16B16A16_SFLOAT => 8,
        vk::Format::R32_SFLOAT | vk::Format::R32_UINT | vk::Format::R8G8B8A8_UNORM | vk::Format::B8G8R8A8_UNORM => 4,
        vk::Format::R16_UNORM | vk::Format::R16_SFLOAT | vk::Format::R16_UINT => 2,
        vk::Format::R8_UINT | vk::Format::R8_UNORM => 1,
        _ => 16,
    }
}

impl Image {
    pub fn new(
        ctx: &Context,
        name: &str,
        dim: Dim,
        extent: [u32; 3],
        format: vk::Format,
        usage: vk::ImageUsageFlags,
    ) -> Result<Self> {
        let shared = ctx.shared.clone();
        let limit = match dim {
            Dim::D3 => shared.info.max_image_dimension_3d,
            Dim::D2 => 16384,
        };
        if extent.iter().any(|&e| e == 0 || e > limit) {
            return Err(Error::input(
                name,
                format!("image extent {extent:?} must be between 1 and the device's limit {limit}"),
            ));
        }
        let (ty, view_ty) = match dim {
            Dim::D2 => (vk::ImageType::TYPE_2D, vk::ImageViewType::TYPE_2D),
            Dim::D3 => (vk::ImageType::TYPE_3D, vk::ImageViewType::TYPE_3D),
        };
        let info = vk::ImageCreateInfo::default()
            .image_type(ty)
            .format(format)
            .extent(vk::Extent3D { width: extent[0], height: extent[1], depth: extent[2] })
            .mip_levels(1)
            .array_layers(1)
            .samples(vk::SampleCountFlags::TYPE_1)
            .tiling(vk::ImageTiling::OPTIMAL)
            .usage(usage)
            .sharing_mode(vk::SharingMode::EXCLUSIVE)
            .initial_layout(vk::ImageLayout::UNDEFINED);
        // SAFETY: valid create info.
        let raw = unsafe { shared.device.create_image(&info, None) }.map_err(|r| match r {
            vk::Result::ERROR_OUT_OF_DEVICE_MEMORY | vk::Result::ERROR_OUT_OF_HOST_MEMORY => Error::OutOfDeviceMemory {
                what: name.to_string(),
                bytes: extent.iter().map(|&e| e as u64).product::<u64>() * texel_bytes(format),
            },
            r => Error::vk("vkCreateImage", r),
        })?;
        // SAFETY: raw was just created on this device.
        let req = unsafe { shared.device.get_image_memory_requirements(raw) };
        let allocation = match memory::allocate(&shared, name, req, MemoryLocation::GpuOnly, false) {
            Ok(a) => a,
            Err(e) => {
                // SAFETY: unbound, unused image.
                unsafe { shared.device.destroy_image(raw, None) };
                return Err(e);
            }
        };
        // SAFETY: the allocation satisfies `req`; bound once.
        let bound = unsafe { shared.device.bind_image_memory(raw, allocation.memory(), allocation.offset()) };
        if let Err(r) = bound {
            // SAFETY: the image was just created, its binding failed; nothing else holds it.
            unsafe { shared.device.destroy_image(raw, None) };
            memory::free(&shared, allocation);
            return Err(Error::vk("vkBindImageMemory", r));
        }
        let view_info = vk::ImageViewCreateInfo::default()
            .image(raw)
            .view_type(view_ty)
            .format(format)
            .subresource_range(color_range());
        // SAFETY: the image is bound and the view matches its type and format.
        let view = match unsafe { shared.device.create_image_view(&view_info, None) } {
            Ok(v) => v,
            Err(r) => {
                // SAFETY: the view failed, so the image has no view and was never used; nothing else holds it.
                unsafe { shared.device.destroy_image(raw, None) };
                memory::free(&shared, allocation);
                return Err(Error::vk("vkCreateImageView", r));
            }
        };
        shared.namer.name(raw, name);
        shared.namer.name(view, &format!("{name} view"));
        let mut image = Self {
            shared,
            raw,
            view,
            framebuffer: vk::Framebuffer::null(),
            allocation: Some(allocation),
            extent,
            format,
            dim,
            name: name.to_string(),
            id: super::next_resource_id(),
            track: Arc::default(),
        };
        let needs_framebuffer = usage.contains(vk::ImageUsageFlags::COLOR_ATTACHMENT)
            && dim == Dim::D2
            && image.shared.api == ApiPath::Vulkan11;
        if needs_framebuffer {
            // On failure `image` drops and frees what was made so far.
            let pass = image.shared.render_pass(format)?;
            image.framebuffer = render_pass::framebuffer(&image.shared, pass, view, extent, name)?;
        }
        Ok(image)
    }

    /// A 3D storage image that can also be sampled and copied.
    pub fn storage_3d(ctx: &Context, name: &str, extent: [u32; 3], format: vk::Format) -> Result<Self> {
        Self::new(
            ctx,
            name,
            Dim::D3,
            extent,
            format,
            vk::ImageUsageFlags::STORAGE
                | vk::ImageUsageFlags::SAMPLED
                | vk::ImageUsageFlags::TRANSFER_SRC
                | vk::ImageUsageFlags::TRANSFER_DST,
        )
    }

    pub fn extent(&self) -> [u32; 3] {
        self.extent
    }

    pub fn format(&self) -> vk::Format {
        self.format
    }

    pub fn dim(&self) -> Dim {
        self.dim
    }

    /// Unique in the process, never reused (unlike a Vulkan handle): what caches key on.
    pub fn id(&self) -> u64 {
        self.id
    }

    /// Whether any recorded command has written it (a copy, a dispatch, a render).
    pub fn written(&self) -> bool {
        !self.track.lock().unwrap_or_else(|p| p.into_inner()).last_write.is_empty()
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    pub fn texel_count(&self) -> u64 {
        self.extent.iter().map(|&e| e as u64).product()
    }

    /// Bytes of a tightly packed copy of the whole image.
    pub fn byte_size(&self) -> u64 {
        self.texel_count() * texel_bytes(self.format)
    }
}

pub(crate) fn color_range() -> vk::ImageSubresourceRange {
    vk::ImageSubresourceRange {
        aspect_mask: vk::ImageAspectFlags::COLOR,
        base_mip_level: 0,
        level_count: 1,
        base_array_layer: 0,
        layer_count: 1,
    }
}

impl Drop for Image {
    fn drop(&mut self) {
        if self.shared.abandoned().is_some() {
            return; // a timed-out submission may still use it (Shared::abandon)
        }
        // SAFETY: every submission is waited for before it returns, so the GPU no longer uses it.
        unsafe {
            if self.framebuffer != vk::Framebuffer::null() {
                self.shared.device.destroy_framebuffer(self.framebuffer, None);
            }
            self.shared.device.destroy_image_view(self.view, None);
            self.shared.device.destroy_image(self.raw, None);
        }
        if let Some(a) = self.allocation.take() {
            memory::free(&self.shared, a);
        }
    }
}

/// A sampler: linear or nearest, clamped to the edge (texel centres at cell centres).
pub struct Sampler {
    shared: Arc<Shared>,
    pub(crate) raw: vk::Sampler,
    id: u64,
}

impl Sampler {
    /// Unique in the process, never reused (unlike a Vulkan handle): what caches key on.
    pub fn id(&self) -> u64 {
        self.id
    }

    pub fn new(ctx: &Context, name: &str, linear: bool) -> Result<Self> {
        let filter = if linear { vk::Filter::LINEAR } else { vk::Filter::NEAREST };
        let info = vk::SamplerCreateInfo::default()
            .mag_filter(filter)
            .min_filter(filter)
            .mipmap_mode(vk::SamplerMipmapMode::NEAREST)
            .address_mode_u(vk::SamplerAddressMode::CLAMP_TO_EDGE)
            .address_mode_v(vk::SamplerAddressMode::CLAMP_TO_EDGE)
            .address_mode_w(vk::SamplerAddressMode::CLAMP_TO_EDGE)
            .max_lod(0.0);
        // SAFETY: valid create info.
        let raw = unsafe { ctx.shared.device.create_sampler(&info, None) }.vk("vkCreateSampler")?;
        ctx.shared.namer.name(raw, name);
        Ok(Self { shared: ctx.shared.clone(), raw, id: super::next_resource_id() })
    }
}

impl Drop for Sampler {
    fn drop(&mut self) {
        if self.shared.abandoned().is_some() {
            return; // a timed-out submission may still use it (Shared::abandon)
        }
        // SAFETY: no submission using it is in flight (all are waited for).
        unsafe { self.shared.device.destroy_sampler(self.raw, None) };
    }
}
