//! A window surface, its swapchain and the frames in flight that copy a rendered image to it.
//!
//! Each frame slot owns a command buffer, a fence and an "acquired" semaphore; each swapchain
//! image owns a "copied" semaphore that its present waits for. A frame: wait for the slot's fence
//! (with the context's fence timeout), acquire an image, record the copy (a scaled blit of the
//! renderer's target, declared as read by transfer, into the swapchain image), submit waiting on
//! "acquired" at the transfer stage and signalling "copied" and the fence, then present. The
//! deformation and render submissions go through `Context::submit` on the same queue before
//! it, so queue order plus the barriers in the table order them against the copy.

use std::sync::Arc;

use ash::vk;
use raw_window_handle::{RawDisplayHandle, RawWindowHandle};

use super::barriers::Barrier;
use super::command::Recorder;
use super::context::{Context, Shared};
use super::image::{color_range, Image};
use super::sync::Access;
use crate::error::{Error, Result, VkResultExt};

/// Frames the host may record ahead of the presentation engine.
pub const FRAMES_IN_FLIGHT: usize = 2;

/// What became of a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PresentOutcome {
    Presented,
    /// The swapchain no longer matches the window (out of date, or suboptimal): it was made
    /// again and the frame should be shown again.
    Recreated,
    /// The window has no area (minimised): nothing was shown.
    Hidden,
}

struct FrameSlot {
    cmd: vk::CommandBuffer,
    fence: vk::Fence,
    acquired: vk::Semaphore,
    submitted: bool,
}

pub struct Presenter {
    shared: Arc<Shared>,
    surface_loader: ash::khr::surface::Instance,
    surface: vk::SurfaceKHR,
    loader: ash::khr::swapchain::Device,
    swapchain: vk::SwapchainKHR,
    images: Vec<vk::Image>,
    /// One per swapchain image: signalled by the copy, waited for by the present.
    copied: Vec<vk::Semaphore>,
    format: vk::Format,
    extent: [u32; 2],
    slots: Vec<FrameSlot>,
    next: usize,
    frames: u64,
}

/// The instance extensions a window surface needs on this display.
pub fn surface_extensions(display: RawDisplayHandle) -> Result<Vec<&'static std::ffi::CStr>> {
    let names = ash_window::enumerate_required_extensions(display).map_err(|r| Error::Unsupported {
        device: "the Vulkan loader".into(),
        what: format!("window surfaces ({r})"),
    })?;
    // SAFETY: ash-window returns pointers to its static extension-name constants.
    Ok(names.iter().map(|&p| unsafe { std::ffi::CStr::from_ptr(p) }).collect())
}

/// The device extension a swapchain needs.
pub const SWAPCHAIN_EXTENSION: &std::ffi::CStr = ash::khr::swapchain::NAME;

impl Presenter {
    /// Creates the surface for a window and its swapchain at `size` (the window's inner size).
    pub fn new(ctx: &Context, display: RawDisplayHandle, window: RawWindowHandle, size: [u32; 2]) -> Result<Self> {
        let shared = ctx.shared.clone();
        let surface_loader = ash::khr::surface::Instance::new(shared.entry(), &shared.instance);
        // SAFETY: the handles come from a live winit window that outlives the presenter (the
        // viewer drops the presenter before the window).
        let surface = unsafe { ash_window::create_surface(shared.entry(), &shared.instance, display, window, None) }
            .vk("vkCreate*SurfaceKHR")?;
        let family = shared.info.queue_family.expect("a device has its queue family");
        // SAFETY: surface and physical device are live.
        let supported = unsafe { surface_loader.get_physical_device_surface_support(shared.physical, family, surface) };
        if !matches!(supported, Ok(true)) {
            // SAFETY: nothing was made from the surface.
            unsafe { surface_loader.destroy_surface(surface, None) };
            return Err(Error::Unsupported {
                device: shared.info.name.clone(),
                what: "presentation to this window from its graphics and compute queue".into(),
            });
        }
        // (The surface is an instance-level object: naming it through the device's
        // vkSetDebugUtilsObjectNameEXT crashes the validation layer 1.3.239, so it goes unnamed.)
        let loader = ash::khr::swapchain::Device::new(&shared.instance, &shared.device);
        let mut p = Self {
            shared,
            surface_loader,
            surface,
            loader,
            swapchain: vk::SwapchainKHR::null(),
            images: Vec::new(),
            copied: Vec::new(),
            format: vk::Format::UNDEFINED,
            extent: [0, 0],
            slots: Vec::new(),
            next: 0,
            frames: 0,
        };
        // On failure `p` drops and frees what was made.
        p.make_slots()?;
        p.recreate(size)?;
        Ok(p)
    }

    fn make_slots(&mut self) -> Result<()> {
        let d = &self.shared.device;
        for i in 0..FRAMES_IN_FLIGHT {
            let cmd = {
                let pool = self.shared.command_pool.lock().unwrap_or_else(|p| p.into_inner());
                let ainfo = vk::CommandBufferAllocateInfo::default()
                    .command_pool(*pool)
                    .level(vk::CommandBufferLevel::PRIMARY)
                    .command_buffer_count(1);
                // SAFETY: the pool belongs to this device; its lock serialises access to it.
                unsafe { d.allocate_command_buffers(&ainfo) }.vk("vkAllocateCommandBuffers")?[0]
            };
            // Signalled, so the first wait on a slot returns at once.
            let finfo = vk::FenceCreateInfo::default().flags(vk::FenceCreateFlags::SIGNALED);
            // SAFETY: valid create infos.
            let fence = unsafe { d.create_fence(&finfo, None) }.vk("vkCreateFence")?;
            // SAFETY: valid create info.
            let acquired = unsafe { d.create_semaphore(&vk::SemaphoreCreateInfo::default(), None) };
            let acquired = match acquired {
                Ok(s) => s,
                Err(r) => {
                    // SAFETY: the fence was just created and never submitted.
                    unsafe { d.destroy_fence(fence, None) };
                    return Err(Error::vk("vkCreateSemaphore", r));
                }
            };
            self.shared.namer.name(cmd, &format!("present frame {i}"));
            self.shared.namer.name(fence, &format!("present frame {i} fence"));
            self.shared.namer.name(acquired, &format!("present frame {i} acquired"));
            self.slots.push(FrameSlot { cmd, fence, acquired, submitted: false });
        }
        Ok(())
    }

    /// Waits for every frame in flight (with the fence timeout), then for the queue, so that
    /// presents still waiting on a "copied" semaphore are done with it too.
    fn wait_all(&self) -> Result<()> {
        let fences: Vec<vk::Fence> = self.slots.iter().map(|s| s.fence).collect();
        if !fences.is_empty() {
            self.wait(&fences, "the frames in flight")?;
        }
        let _q = self.shared.queue.lock().unwrap_or_else(|p| p.into_inner());
        // SAFETY: queue access is serialised by the lock; the fences above bound the wait.
        unsafe { self.shared.device.queue_wait_idle(*_q) }.vk("vkQueueWaitIdle")
    }

    fn wait(&self, fences: &[vk::Fence], what: &str) -> Result<()> {
        let timeout = self.shared.fence_timeout;
        // SAFETY: the fences belong to this device.
        match unsafe { self.shared.device.wait_for_fences(fences, true, timeout.as_nanos() as u64) } {
            Ok(()) => Ok(()),
            Err(vk::Result::TIMEOUT) => {
                self.shared.abandon(what);
                Err(Error::Timeout { what: what.to_string(), seconds: timeout.as_secs_f64() })
            }
            Err(vk::Result::ERROR_DEVICE_LOST) => Err(Error::DeviceLost { call: "vkWaitForFences" }),
            Err(r) => Err(Error::vk("vkWaitForFences", r)),
        }
    }

    /// Makes the swapchain again for a window of `size` (after a resize, or when out of date).
    /// A zero-area window keeps no swapchain until it has an area again.
    pub fn recreate(&mut self, size: [u32; 2]) -> Result<()> {
        self.wait_all()?;
        let pd = self.shared.physical;
        // SAFETY: surface and physical device are live.
        let caps = unsafe { self.surface_loader.get_physical_device_surface_capabilities(pd, self.surface) }
            .vk("vkGetPhysicalDeviceSurfaceCapabilitiesKHR")?;
        let extent = if caps.current_extent.width != u32::MAX {
            caps.current_extent
        } else {
            vk::Extent2D {
                width: size[0].clamp(caps.min_image_extent.width, caps.max_image_extent.width),
                height: size[1].clamp(caps.min_image_extent.height, caps.max_image_extent.height),
            }
        };
        self.destroy_swapchain();
        self.extent = [extent.width, extent.height];
        if extent.width == 0 || extent.height == 0 {
            return Ok(());
        }
        if !caps.supported_usage_flags.contains(vk::ImageUsageFlags::TRANSFER_DST) {
            return Err(Error::Unsupported {
                device: self.shared.info.name.clone(),
                what: "swapchain images that can be copied to (TRANSFER_DST)".into(),
            });
        }
        // SAFETY: as above.
        let formats = unsafe { self.surface_loader.get_physical_device_surface_formats(pd, self.surface) }
            .vk("vkGetPhysicalDeviceSurfaceFormatsKHR")?;
        let chosen = formats
            .iter()
            .find(|f| f.format == vk::Format::B8G8R8A8_UNORM || f.format == vk::Format::R8G8B8A8_UNORM)
            .or(formats.first())
            .copied()
            .ok_or_else(|| Error::Unsupported {
                device: self.shared.info.name.clone(),
                what: "surface formats".into(),
            })?;
        let count =
            (caps.min_image_count + 1).min(if caps.max_image_count == 0 { u32::MAX } else { caps.max_image_count });
        let alpha = [
            vk::CompositeAlphaFlagsKHR::OPAQUE,
            vk::CompositeAlphaFlagsKHR::INHERIT,
            vk::CompositeAlphaFlagsKHR::PRE_MULTIPLIED,
            vk::CompositeAlphaFlagsKHR::POST_MULTIPLIED,
        ]
        .into_iter()
        .find(|a| caps.supported_composite_alpha.contains(*a))
        .unwrap_or(vk::CompositeAlphaFlagsKHR::OPAQUE);
        let info = vk::SwapchainCreateInfoKHR::default()
            .surface(self.surface)
            .min_image_count(count)
            .image_format(chosen.format)
            .image_color_space(chosen.color_space)
            .image_extent(extent)
            .image_array_layers(1)
            .image_usage(vk::ImageUsageFlags::TRANSFER_DST)
            .image_sharing_mode(vk::SharingMode::EXCLUSIVE)
            .pre_transform(caps.current_transform)
            .composite_alpha(alpha)
            // FIFO: the one present mode every device has; the viewer is bound by its render.
            .present_mode(vk::PresentModeKHR::FIFO)
            .clipped(true);
        // SAFETY: valid create info for this device and surface.
        self.swapchain = unsafe { self.loader.create_swapchain(&info, None) }.vk("vkCreateSwapchainKHR")?;
        self.shared.namer.name(self.swapchain, "swapchain");
        self.format = chosen.format;
        // SAFETY: the swapchain is live.
        self.images = unsafe { self.loader.get_swapchain_images(self.swapchain) }.vk("vkGetSwapchainImagesKHR")?;
        for (i, &img) in self.images.iter().enumerate() {
            self.shared.namer.name(img, &format!("swapchain image {i}"));
            // SAFETY: valid create info.
            let s = unsafe { self.shared.device.create_semaphore(&vk::SemaphoreCreateInfo::default(), None) }
                .vk("vkCreateSemaphore")?;
            self.shared.namer.name(s, &format!("swapchain image {i} copied"));
            self.copied.push(s);
        }
        Ok(())
    }

    fn destroy_swapchain(&mut self) {
        // SAFETY: called after waiting for every frame in flight; the images belong to the swapchain.
        unsafe {
            for s in self.copied.drain(..) {
                self.shared.device.destroy_semaphore(s, None);
            }
            if self.swapchain != vk::SwapchainKHR::null() {
                self.loader.destroy_swapchain(self.swapchain, None);
                self.swapchain = vk::SwapchainKHR::null();
            }
        }
        self.images.clear();
    }

    /// The swapchain's extent (zero while the window has no area).
    pub fn extent(&self) -> [u32; 2] {
        self.extent
    }

    /// Frames presented so far.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Shows `source` (rendered), scaled to the window. `size` is the
    /// window's inner size, for making the swapchain again when it no longer fits.
    pub fn present(&mut self, ctx: &Context, source: &Image, size: [u32; 2]) -> Result<PresentOutcome> {
        if let Some(earlier) = self.shared.abandoned() {
            return Err(Error::Unusable { earlier });
        }
        if self.swapchain == vk::SwapchainKHR::null() {
            if size[0] == 0 || size[1] == 0 {
                return Ok(PresentOutcome::Hidden);
            }
            self.recreate(size)?;
            if self.swapchain == vk::SwapchainKHR::null() {
                return Ok(PresentOutcome::Hidden);
            }
        }
        let slot = self.next;
        self.wait(&[self.slots[slot].fence], &format!("present frame {slot}"))?;
        let d = self.shared.device.clone();
        // SAFETY: swapchain and semaphore are live; the semaphore is unsignalled (its last
        // wait, by this slot's previous submission, has completed: the fence above).
        let acquired = unsafe {
            self.loader.acquire_next_image(
                self.swapchain,
                self.shared.fence_timeout.as_nanos() as u64,
                self.slots[slot].acquired,
                vk::Fence::null(),
            )
        };
        let index = match acquired {
            Ok((i, _suboptimal)) => i,
            Err(vk::Result::ERROR_OUT_OF_DATE_KHR) => {
                self.recreate(size)?;
                return Ok(PresentOutcome::Recreated);
            }
            Err(vk::Result::TIMEOUT) | Err(vk::Result::NOT_READY) => {
                self.shared.abandon("vkAcquireNextImageKHR");
                return Err(Error::Timeout {
                    what: "a swapchain image".into(),
                    seconds: self.shared.fence_timeout.as_secs_f64(),
                });
            }
            Err(vk::Result::ERROR_DEVICE_LOST) => return Err(Error::DeviceLost { call: "vkAcquireNextImageKHR" }),
            Err(r) => return Err(Error::vk("vkAcquireNextImageKHR", r)),
        };
        let image = self.images[index as usize];
        let cmd = self.slots[slot].cmd;
        // SAFETY: the slot's fence has signalled, so its command buffer is not pending.
        unsafe {
            d.reset_fences(&[self.slots[slot].fence]).vk("vkResetFences")?;
            d.reset_command_buffer(cmd, vk::CommandBufferResetFlags::empty()).vk("vkResetCommandBuffer")?;
            let begin = vk::CommandBufferBeginInfo::default().flags(vk::CommandBufferUsageFlags::ONE_TIME_SUBMIT);
            d.begin_command_buffer(cmd, &begin).vk("vkBeginCommandBuffer")?;
        }
        let [sw, sh, _] = source.extent();
        let [dw, dh] = self.extent;
        // Kept until the submission: if it fails, the tracks it changed (the source's) go back.
        let mut rec = Recorder::wrap(ctx, cmd);
        {
            rec.begin_label("present: copy the frame to the window");
            rec.use_image(source, &[Access::TransferRead]);
            rec.barrier(&[Barrier::SwapchainImage { image, from: &[Access::Acquired], to: &[Access::TransferWrite] }]);
            let layers = vk::ImageSubresourceLayers {
                aspect_mask: vk::ImageAspectFlags::COLOR,
                mip_level: 0,
                base_array_layer: 0,
                layer_count: 1,
            };
            // Keep the aspect: the frame fills the window's shorter side, centred.
            let scale = (dw as f32 / sw as f32).min(dh as f32 / sh as f32);
            let (w, h) = (((sw as f32 * scale) as i32).max(1), ((sh as f32 * scale) as i32).max(1));
            let (x0, y0) = ((dw as i32 - w) / 2, (dh as i32 - h) / 2);
            let blit = vk::ImageBlit {
                src_subresource: layers,
                src_offsets: [vk::Offset3D { x: 0, y: 0, z: 0 }, vk::Offset3D { x: sw as i32, y: sh as i32, z: 1 }],
                dst_subresource: layers,
                dst_offsets: [vk::Offset3D { x: x0, y: y0, z: 0 }, vk::Offset3D { x: x0 + w, y: y0 + h, z: 1 }],
            };
            let black = vk::ClearColorValue { float32: [0.0, 0.0, 0.0, 1.0] };
            // SAFETY: the swapchain image is in TRANSFER_DST_OPTIMAL (barrier above) and the
            // source in TRANSFER_SRC_OPTIMAL (declared above); both formats support blits
            // (mandatory for RGBA16F/RGBA32F sources and B8G8R8A8/R8G8B8A8 UNORM destinations).
            unsafe {
                d.cmd_clear_color_image(cmd, image, vk::ImageLayout::TRANSFER_DST_OPTIMAL, &black, &[color_range()]);
            }
            rec.barrier(&[Barrier::SwapchainImage {
                image,
                from: &[Access::TransferWrite],
                to: &[Access::TransferWrite],
            }]);
            // SAFETY: as above.
            unsafe {
                d.cmd_blit_image(
                    cmd,
                    source.raw,
                    vk::ImageLayout::TRANSFER_SRC_OPTIMAL,
                    image,
                    vk::ImageLayout::TRANSFER_DST_OPTIMAL,
                    &[blit],
                    vk::Filter::LINEAR,
                )
            };
            rec.barrier(&[Barrier::SwapchainImage { image, from: &[Access::TransferWrite], to: &[Access::Present] }]);
            rec.finish();
        }
        // SAFETY: recording state.
        if let Err(r) = unsafe { d.end_command_buffer(cmd) } {
            rec.rollback();
            return Err(Error::vk("vkEndCommandBuffer", r));
        }
        let waits = [self.slots[slot].acquired];
        let stages = [vk::PipelineStageFlags::TRANSFER];
        let cmds = [cmd];
        let signals = [self.copied[index as usize]];
        let submit = [vk::SubmitInfo::default()
            .wait_semaphores(&waits)
            .wait_dst_stage_mask(&stages)
            .command_buffers(&cmds)
            .signal_semaphores(&signals)];
        let swapchains = [self.swapchain];
        let indices = [index];
        let present =
            vk::PresentInfoKHR::default().wait_semaphores(&signals).swapchains(&swapchains).image_indices(&indices);
        let presented = {
            let queue = self.shared.queue.lock().unwrap_or_else(|p| p.into_inner());
            // SAFETY: queue access is serialised by the lock; everything submitted is live until
            // the slot's fence signals (waited for before reuse and before destruction).
            if let Err(r) = unsafe { d.queue_submit(*queue, &submit, self.slots[slot].fence) } {
                rec.rollback();
                return Err(match r {
                    vk::Result::ERROR_DEVICE_LOST => Error::DeviceLost { call: "vkQueueSubmit" },
                    r => Error::vk("vkQueueSubmit", r),
                });
            }
            self.slots[slot].submitted = true;
            // SAFETY: the queue lock is held; the image was acquired and its "copied" semaphore
            // is signalled by the submission just made.
            unsafe { self.loader.queue_present(*queue, &present) }
        };
        self.next = (slot + 1) % FRAMES_IN_FLIGHT;
        self.frames += 1;
        match presented {
            Ok(false) => Ok(PresentOutcome::Presented),
            Ok(true) | Err(vk::Result::ERROR_OUT_OF_DATE_KHR) => {
                self.recreate(size)?;
                Ok(PresentOutcome::Recreated)
            }
            Err(vk::Result::ERROR_DEVICE_LOST) => Err(Error::DeviceLost { call: "vkQueuePresentKHR" }),
            Err(r) => Err(Error::vk("vkQueuePresentKHR", r)),
        }
    }
}

impl Drop for Presenter {
    fn drop(&mut self) {
        if self.shared.abandoned().is_some() {
            return; // a timed-out submission may still use it (Shared::abandon)
        }
        let _ = self.wait_all();
        self.destroy_swapchain();
        let pool = self.shared.command_pool.lock().unwrap_or_else(|p| p.into_inner());
        // SAFETY: every frame's fence has signalled, so nothing here is in use.
        unsafe {
            for s in self.slots.drain(..) {
                self.shared.device.free_command_buffers(*pool, &[s.cmd]);
                self.shared.device.destroy_fence(s.fence, None);
                self.shared.device.destroy_semaphore(s.acquired, None);
            }
            self.surface_loader.destroy_surface(self.surface, None);
        }
    }
}
