//! The context: physical-device choice, the logical device with its one queue, and the allocator
//! (the instance is made in instance.rs).

use std::ffi::CStr;
use std::mem::ManuallyDrop;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use ash::vk;
use gpu_allocator::vulkan::{Allocator, AllocatorCreateDesc};
use gpu_allocator::{AllocationSizes, AllocatorDebugSettings};

use super::debug::{cstr_list, MessageLog, Messenger, Namer};
use crate::error::{Error, Result, VkResultExt};

use super::device::{describe, rank};
pub use super::device::{DeviceInfo, DeviceType};
pub use super::instance::list_devices;
use super::instance::{create_instance, lifecycle, load_entry, no_device_message};
pub use super::options::*;

pub(crate) struct Shared {
    entry: ash::Entry,
    pub physical: vk::PhysicalDevice,
    pub instance: ash::Instance,
    messenger: Option<Messenger>,
    pub device: ash::Device,
    pub queue: Mutex<vk::Queue>,
    pub allocator: ManuallyDrop<Mutex<Allocator>>,
    pub command_pool: Mutex<vk::CommandPool>,
    pub namer: Namer,
    pub info: DeviceInfo,
    pub log: Arc<MessageLog>,
    pub validation: bool,
    pub fence_timeout: Duration,
    pub restricted: bool,
    pub workgroup: [u32; 3],
    pub block_workgroup: u32,
    /// Whether `block_workgroup` was set by the caller (`--block-workgroup`) rather than chosen.
    pub block_workgroup_set: bool,
    /// Elements along z per invocation of the dense per-element passes (red-black relaxation,
    /// the global ChainMail pass).
    pub z_run: u32,
    /// The feature level commands are recorded for.
    pub api: ApiPath,
    /// Set when a submission timed out while the device may still run it: from then on no
    /// resource is freed (its memory may still be in use) and no work is submitted.
    pub abandoned: Mutex<Option<String>>,
    /// Set once a call reported VK_ERROR_DEVICE_LOST (or one was injected): nothing more is
    /// submitted. Unlike a timeout, destroying objects of a lost device is allowed.
    pub lost: std::sync::atomic::AtomicBool,
    pub faults: super::fault::FaultPlan,
    /// Vulkan 1.1 path: one render pass per colour format, made on first use.
    pub render_passes: Mutex<Vec<(vk::Format, vk::RenderPass)>>,
    /// Host time spent recording command buffers (from begin to end), summed.
    pub recording_ns: std::sync::atomic::AtomicU64,
}

impl Drop for Shared {
    fn drop(&mut self) {
        if self.abandoned().is_some() {
            // The device may still run the timed-out work: destroying it (or the allocator's
            // memory) now could pull memory from under it. Leave it all to process exit.
            return;
        }
        let _lifecycle = lifecycle();
        // SAFETY: every resource holds an Arc<Shared>, so none is alive here; the device is idle
        // after the wait, the allocator is dropped before the device, the device before the instance.
        unsafe {
            let _ = self.device.device_wait_idle();
            for (_, pass) in self.render_passes.get_mut().unwrap_or_else(|p| p.into_inner()).drain(..) {
                self.device.destroy_render_pass(pass, None);
            }
            self.device.destroy_command_pool(*self.command_pool.get_mut().unwrap_or_else(|p| p.into_inner()), None);
            ManuallyDrop::drop(&mut self.allocator);
            self.device.destroy_device(None);
            if let Some(m) = &mut self.messenger {
                m.destroy();
            }
            self.instance.destroy_instance(None);
        }
    }
}

impl Shared {
    pub(crate) fn entry(&self) -> &ash::Entry {
        &self.entry
    }

    /// After a timeout: what timed out. Resources then leak rather than free memory the
    /// device may still use (the process is expected to exit; the OS reclaims it all).
    pub(crate) fn abandoned(&self) -> Option<String> {
        self.abandoned.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }

    pub(crate) fn is_lost(&self) -> bool {
        self.lost.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// Records a lost device (from any call's VK_ERROR_DEVICE_LOST).
    pub(crate) fn note(&self, e: Error) -> Error {
        if matches!(e, Error::DeviceLost { .. }) {
            self.lost.store(true, std::sync::atomic::Ordering::Relaxed);
        }
        e
    }

    pub(crate) fn abandon(&self, what: &str) {
        self.abandoned.lock().unwrap_or_else(|p| p.into_inner()).get_or_insert_with(|| what.to_string());
    }

    /// The Vulkan 1.1 path's render pass for a colour format (made once, kept until the end).
    pub(crate) fn render_pass(&self, format: vk::Format) -> Result<vk::RenderPass> {
        let mut passes = self.render_passes.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(&(_, pass)) = passes.iter().find(|(f, _)| *f == format) {
            return Ok(pass);
        }
        let pass = super::render_pass::create(self, format)?;
        passes.push((format, pass));
        Ok(pass)
    }
}

/// The feature level vkdeform records commands for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum ApiPath {
    /// Vulkan 1.3: synchronization2 barriers, submits and timestamps; dynamic rendering.
    Vulkan13,
    /// Vulkan 1.1 core with no optional feature enabled: `vkCmdPipelineBarrier`,
    /// `vkQueueSubmit`, render-pass and framebuffer objects. The shaders are SPIR-V 1.3 on
    /// both paths.
    Vulkan11,
}

impl ApiPath {
    /// The path for a device: 1.3 where it has synchronization2 and dynamic rendering and is
    /// not restricted, else 1.1.
    pub fn for_device(info: &DeviceInfo, restricted: bool) -> Self {
        if !restricted && info.synchronization2 && info.dynamic_rendering {
            ApiPath::Vulkan13
        } else {
            ApiPath::Vulkan11
        }
    }

    pub fn describe(self) -> &'static str {
        match self {
            ApiPath::Vulkan13 => "Vulkan 1.3 (synchronization2, dynamic rendering)",
            ApiPath::Vulkan11 => "Vulkan 1.1, no optional features (vkCmdPipelineBarrier, render-pass objects)",
        }
    }

    /// The instance's apiVersion for this path.
    fn instance_version(self) -> u32 {
        match self {
            ApiPath::Vulkan13 => vk::API_VERSION_1_3,
            ApiPath::Vulkan11 => vk::API_VERSION_1_1,
        }
    }
}

/// An open Vulkan device: the root every resource keeps alive.
#[derive(Clone)]
pub struct Context {
    pub(crate) shared: Arc<Shared>,
}

impl Context {
    pub fn new(options: &ContextOptions) -> Result<Self> {
        Self::with_extensions(options, &[], &[])
    }

    /// Opens a device with extra instance and device extensions (the viewer's surface and swapchain).
    pub fn with_extensions(
        options: &ContextOptions,
        instance_extensions: &[&'static CStr],
        device_extensions: &[&'static CStr],
    ) -> Result<Self> {
        // Refuse a malformed VKDEFORM_INJECT rather than run without the faults asked for.
        super::fault::FaultPlan::from_env()?;
        let entry = load_entry()?;
        let log = Arc::new(MessageLog::default());
        let _lifecycle = lifecycle();
        // Restricted mode runs the Vulkan 1.1 path, on a 1.1 instance so that validation
        // rejects anything newer.
        let instance_version =
            if options.restricted { ApiPath::Vulkan11 } else { ApiPath::Vulkan13 }.instance_version();
        let (instance, mut messenger) =
            create_instance(&entry, instance_version, options.validation, instance_extensions, &log)?;
        let cleanup = |instance: &ash::Instance, messenger: &mut Option<Messenger>| {
            // SAFETY: called only on failure paths, before any device exists.
            unsafe {
                if let Some(m) = messenger {
                    m.destroy();
                }
                instance.destroy_instance(None);
            }
        };
        let picked = (|| -> Result<(vk::PhysicalDevice, DeviceInfo)> {
            // SAFETY: plain enumeration.
            let pds = unsafe { instance.enumerate_physical_devices() }.vk("vkEnumeratePhysicalDevices")?;
            if pds.is_empty() {
                return Err(Error::NoDevice(no_device_message()));
            }
            let infos: Vec<DeviceInfo> =
                pds.iter().enumerate().map(|(i, &pd)| describe(&instance, instance_version, i, pd)).collect();
            let chosen = match &options.device {
                Some(sel) => {
                    let by_index = sel.parse::<usize>().ok().filter(|&i| i < infos.len());
                    let by_name = || infos.iter().position(|d| d.name.to_lowercase().contains(&sel.to_lowercase()));
                    by_index.or_else(by_name).ok_or_else(|| {
                        let names: Vec<String> = infos.iter().map(|d| format!("{}: {}", d.index, d.name)).collect();
                        Error::input("--device", format!("no device matches `{sel}`; available: {}", names.join(", ")))
                    })?
                }
                None => {
                    let mut order: Vec<usize> = (0..infos.len()).filter(|&i| infos[i].missing().is_empty()).collect();
                    order.sort_by_key(|&i| rank(&infos[i]));
                    *order.first().ok_or_else(|| Error::Unsupported {
                        device: infos[0].name.clone(),
                        what: infos[0].missing().join(", "),
                    })?
                }
            };
            let mut info = infos[chosen].clone();
            if options.restricted {
                // Only what the Vulkan spec requires of every device.
                info.rgba32f_linear_filter = false;
                info.sparse_residency_image_3d = false;
            }
            let missing = info.missing();
            if !missing.is_empty() {
                return Err(Error::Unsupported { device: info.name.clone(), what: missing.join(", ") });
            }
            Ok((pds[chosen], info))
        })();
        let (physical, info) = match picked {
            Ok(p) => p,
            Err(e) => {
                cleanup(&instance, &mut messenger);
                return Err(e);
            }
        };
        let workgroup = options.workgroup.unwrap_or_else(|| workgroup_for(&info, options.restricted));
        if let Err(e) = check_workgroup(workgroup) {
            cleanup(&instance, &mut messenger);
            return Err(e);
        }
        let block_workgroup = options.block_workgroup.unwrap_or_else(|| block_workgroup_for(&info, options.restricted));
        if let Err(e) = check_block_workgroup_on(block_workgroup, &info) {
            cleanup(&instance, &mut messenger);
            return Err(e);
        }
        let z_run = options.z_run.unwrap_or_else(|| z_run_for(&info, options.restricted));
        if let Err(e) = check_z_run(z_run) {
            cleanup(&instance, &mut messenger);
            return Err(e);
        }
        let family = info.queue_family.expect("checked by missing()");
        let priorities = [1.0f32];
        let queues = [vk::DeviceQueueCreateInfo::default().queue_family_index(family).queue_priorities(&priorities)];
        let api = ApiPath::for_device(&info, options.restricted);
        // No optional Vulkan 1.0 feature is enabled on either path.
        let base = vk::PhysicalDeviceFeatures::default();
        let mut f13 = vk::PhysicalDeviceVulkan13Features::default().synchronization2(true).dynamic_rendering(true);
        let dev_ext = cstr_list(device_extensions);
        let mut dinfo = vk::DeviceCreateInfo::default()
            .queue_create_infos(&queues)
            .enabled_features(&base)
            .enabled_extension_names(&dev_ext);
        if api == ApiPath::Vulkan13 {
            dinfo = dinfo.push_next(&mut f13);
        }
        // SAFETY: physical comes from this instance; every pointer lives for the call.
        let device = match unsafe { instance.create_device(physical, &dinfo, None) } {
            Ok(d) => d,
            Err(r) => {
                cleanup(&instance, &mut messenger);
                return Err(Error::vk("vkCreateDevice", r));
            }
        };
        // SAFETY: family/index 0 were requested at device creation.
        let queue = unsafe { device.get_device_queue(family, 0) };
        let allocator = Allocator::new(&AllocatorCreateDesc {
            instance: instance.clone(),
            device: device.clone(),
            physical_device: physical,
            debug_settings: AllocatorDebugSettings::default(),
            buffer_device_address: false,
            allocation_sizes: AllocationSizes::new(64 << 20, 16 << 20).with_max_device_memblock_size(512 << 20),
        });
        let allocator = match allocator {
            Ok(a) => a,
            Err(e) => {
                // SAFETY: the device has no objects yet.
                unsafe { device.destroy_device(None) };
                cleanup(&instance, &mut messenger);
                return Err(Error::Allocation { what: "the allocator".into(), detail: e.to_string() });
            }
        };
        let pool_info = vk::CommandPoolCreateInfo::default()
            .queue_family_index(family)
            .flags(vk::CommandPoolCreateFlags::RESET_COMMAND_BUFFER | vk::CommandPoolCreateFlags::TRANSIENT);
        // SAFETY: valid create info for this device.
        let pool = unsafe { device.create_command_pool(&pool_info, None) };
        let pool = match pool {
            Ok(p) => p,
            Err(r) => {
                drop(allocator);
                // SAFETY: the device has no objects left.
                unsafe { device.destroy_device(None) };
                cleanup(&instance, &mut messenger);
                return Err(Error::vk("vkCreateCommandPool", r));
            }
        };
        let namer =
            Namer { loader: messenger.as_ref().map(|_| ash::ext::debug_utils::Device::new(&instance, &device)) };
        let shared = Shared {
            entry,
            physical,
            instance,
            messenger,
            device,
            queue: Mutex::new(queue),
            allocator: ManuallyDrop::new(Mutex::new(allocator)),
            command_pool: Mutex::new(pool),
            namer,
            info,
            log,
            validation: options.validation,
            fence_timeout: options.fence_timeout,
            restricted: options.restricted,
            workgroup,
            block_workgroup,
            block_workgroup_set: options.block_workgroup.is_some(),
            z_run,
            api,
            abandoned: Mutex::new(None),
            lost: Default::default(),
            faults: options.inject.clone(),
            render_passes: Mutex::new(Vec::new()),
            recording_ns: Default::default(),
        };
        shared.namer.name(shared.device.handle(), "vkdeform device");
        shared.namer.name(queue, "vkdeform queue (compute + graphics)");
        shared.namer.name(pool, "vkdeform command pool");
        Ok(Self { shared: Arc::new(shared) })
    }

    pub fn info(&self) -> &DeviceInfo {
        &self.shared.info
    }

    pub fn validation_enabled(&self) -> bool {
        self.shared.validation
    }

    /// Acting as the most restricted device (ContextOptions::restricted).
    pub fn restricted(&self) -> bool {
        self.shared.restricted
    }

    /// Host time spent recording command buffers since the context was made (vkBegin- to
    /// vkEndCommandBuffer, the recording closures included; submission and waits excluded).
    pub fn recording_time(&self) -> Duration {
        Duration::from_nanos(self.shared.recording_ns.load(std::sync::atomic::Ordering::Relaxed))
    }

    /// The feature level commands are recorded for.
    pub fn api_path(&self) -> ApiPath {
        self.shared.api
    }

    /// Workgroup shape of the grid kernels.
    pub fn workgroup(&self) -> [u32; 3] {
        self.shared.workgroup
    }

    /// Invocations per 8³ block of the block kernels (`chainmail_block.comp`).
    pub fn block_workgroup(&self) -> u32 {
        self.shared.block_workgroup
    }

    /// Elements along z each invocation of the dense per-element passes takes (red-black
    /// relaxation, the global ChainMail pass)
    /// ([`z_run_for`], or `--z-run`).
    pub fn z_run(&self) -> u32 {
        self.shared.z_run
    }

    /// Whether [`Self::block_workgroup`] was set by the caller (`--block-workgroup`): then the
    /// ChainMail stage keeps it for every scene instead of widening it to fit the loop cap.
    pub fn block_workgroup_set(&self) -> bool {
        self.shared.block_workgroup_set
    }

    /// Validation messages (warnings and errors) seen so far.
    pub fn validation_messages(&self) -> Vec<String> {
        self.shared.log.messages()
    }

    pub fn clear_validation_messages(&self) {
        self.shared.log.clear()
    }

    /// Device memory the allocator holds (its blocks), bytes.
    pub fn device_bytes(&self) -> u64 {
        self.shared.allocator.lock().unwrap_or_else(|p| p.into_inner()).generate_report().total_capacity_bytes
    }

    /// What timed out, once a submission has (the context is then unusable).
    pub fn abandoned(&self) -> Option<String> {
        self.shared.abandoned()
    }

    pub fn wait_idle(&self) -> Result<()> {
        let _q = self.shared.queue.lock().unwrap_or_else(|p| p.into_inner());
        // SAFETY: queue access is serialised by the lock.
        unsafe { self.shared.device.device_wait_idle() }.vk("vkDeviceWaitIdle")
    }

    pub(crate) fn namer(&self) -> &Namer {
        &self.shared.namer
    }
}
