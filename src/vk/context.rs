//! Instance, physical-device choice, the logical device with its one queue, and the allocator.

use std::ffi::CStr;
use std::mem::ManuallyDrop;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use ash::vk;
use gpu_allocator::vulkan::{Allocator, AllocatorCreateDesc};
use gpu_allocator::{AllocationSizes, AllocatorDebugSettings};

use super::debug::{cstr_list, messenger_info, MessageLog, Messenger, Namer};
use crate::error::{Error, Result, VkResultExt};

const VALIDATION_LAYER: &CStr = c"VK_LAYER_KHRONOS_validation";

/// How to open a device.
#[derive(Clone, Debug)]
pub struct ContextOptions {
    /// Enable the Khronos validation layer with synchronization validation.
    pub validation: bool,
    /// `N` (index in `vkdeform info`) or a case-insensitive part of the device name.
    pub device: Option<String>,
    /// Longest wait for one submission's fence.
    pub fence_timeout: Duration,
    /// Act as the most restricted device Vulkan allows: only the format features the spec
    /// requires (no linear filtering of RGBA32F, no sparse residency), an unusual workgroup
    /// shape, 8³ bricks and a small memory budget (`VKDEFORM_RESTRICTED=1`), so that the
    /// embedded-GPU paths run on any device.
    pub restricted: bool,
    /// Workgroup shape of the grid kernels (default: chosen from the device).
    pub workgroup: Option<[u32; 3]>,
    /// Injected faults (tests; `VKDEFORM_INJECT`, see `vk::fault`).
    pub inject: super::fault::FaultPlan,
}

impl Default for ContextOptions {
    fn default() -> Self {
        Self {
            validation: validation_from_env(),
            device: None,
            fence_timeout: Duration::from_secs(120),
            restricted: restricted_from_env(),
            workgroup: None,
            // A bad VKDEFORM_INJECT is refused by Context::new (it parses the variable again).
            inject: super::fault::FaultPlan::from_env().unwrap_or_default(),
        }
    }
}

/// `VKDEFORM_RESTRICTED=1` forces the most restricted mode.
pub fn restricted_from_env() -> bool {
    std::env::var("VKDEFORM_RESTRICTED").map(|v| v == "1" || v.eq_ignore_ascii_case("true")).unwrap_or(false)
}

/// The workgroup shape in restricted mode: tall and thin, unlike any default.
pub const RESTRICTED_WORKGROUP: [u32; 3] = [2, 4, 8];

/// Checks a workgroup shape for the grid kernels: 64 invocations (the inversion reduces over
/// 64), each side a power of two of at most 8 (the brick kernels stride over 8³ bricks).
pub fn check_workgroup(w: [u32; 3]) -> Result<()> {
    let ok = w.iter().all(|&s| s.is_power_of_two() && s <= 8) && w.iter().product::<u32>() == 64;
    if ok {
        Ok(())
    } else {
        Err(Error::input(
            "--workgroup",
            format!("{}x{}x{} must have 64 invocations with sides 1, 2, 4 or 8", w[0], w[1], w[2]),
        ))
    }
}

/// The workgroup shape for a device: x as wide as a subgroup allows (up to 8) so that a
/// subgroup reads along rows of the grid, then y, then z, 64 invocations in all.
pub fn workgroup_for(info: &DeviceInfo, restricted: bool) -> [u32; 3] {
    if restricted {
        return RESTRICTED_WORKGROUP;
    }
    if info.subgroup_size >= 16 {
        [8, 4, 2]
    } else {
        [4, 4, 4]
    }
}

/// `VKDEFORM_VALIDATION=1` switches validation on.
pub fn validation_from_env() -> bool {
    std::env::var("VKDEFORM_VALIDATION").map(|v| v == "1" || v.eq_ignore_ascii_case("true")).unwrap_or(false)
}

/// The kind of a physical device, as Vulkan reports it; prints and serialises as Vulkan's
/// names (`DISCRETE_GPU`, ...), which `info` and the benches' provenance show.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum DeviceType {
    DiscreteGpu,
    IntegratedGpu,
    VirtualGpu,
    Cpu,
    Other,
}

impl DeviceType {
    pub fn from_vk(t: vk::PhysicalDeviceType) -> Self {
        match t {
            vk::PhysicalDeviceType::DISCRETE_GPU => Self::DiscreteGpu,
            vk::PhysicalDeviceType::INTEGRATED_GPU => Self::IntegratedGpu,
            vk::PhysicalDeviceType::VIRTUAL_GPU => Self::VirtualGpu,
            vk::PhysicalDeviceType::CPU => Self::Cpu,
            _ => Self::Other,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::DiscreteGpu => "DISCRETE_GPU",
            Self::IntegratedGpu => "INTEGRATED_GPU",
            Self::VirtualGpu => "VIRTUAL_GPU",
            Self::Cpu => "CPU",
            Self::Other => "OTHER",
        }
    }
}

impl std::fmt::Display for DeviceType {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl serde::Serialize for DeviceType {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

/// What vkdeform knows and checks about a physical device.
#[derive(Clone, Debug, serde::Serialize)]
pub struct DeviceInfo {
    pub index: usize,
    pub name: String,
    pub device_type: DeviceType,
    pub driver_name: String,
    pub driver_info: String,
    pub api_version: String,
    pub max_image_dimension_3d: u32,
    pub max_compute_work_group_count: [u32; 3],
    pub max_compute_work_group_invocations: u32,
    pub max_storage_buffer_range: u32,
    pub max_memory_allocation_size: u64,
    pub max_push_constants_size: u32,
    pub subgroup_size: u32,
    pub timestamp_period_ns: f32,
    pub timestamp_valid_bits: u32,
    pub device_local_bytes: u64,
    pub sparse_residency_image_3d: bool,
    pub synchronization2: bool,
    pub dynamic_rendering: bool,
    /// The device's apiVersion as Vulkan encodes it.
    pub api_version_raw: u32,
    pub rgba32f_storage: bool,
    pub rgba32f_linear_filter: bool,
    pub rgba16f_storage: bool,
    pub queue_family: Option<u32>,
}

impl DeviceInfo {
    /// Plain-words list of what vkdeform needs and this device lacks.
    pub fn missing(&self) -> Vec<String> {
        let mut m = Vec::new();
        if self.queue_family.is_none() {
            m.push("a queue family with both graphics and compute".to_string());
        }
        if self.api_version_raw < vk::API_VERSION_1_1 {
            m.push(format!("Vulkan 1.1 (the device offers {})", self.api_version));
        }
        if !self.rgba32f_storage {
            m.push("R32G32B32A32_SFLOAT 3D storage images".to_string());
        }
        if self.timestamp_valid_bits == 0 {
            m.push("timestamp queries on the compute queue".to_string());
        }
        m
    }

    /// Optional features: missing ones only limit what some commands can do.
    pub fn optional_missing(&self) -> Vec<String> {
        let mut m = Vec::new();
        if !self.synchronization2 || !self.dynamic_rendering {
            m.push("Vulkan 1.3 synchronization2 or dynamic rendering (the Vulkan 1.1 path is used)".to_string());
        }
        if !self.sparse_residency_image_3d {
            m.push("sparseResidencyImage3D (bricking is done in software)".to_string());
        }
        if !self.rgba32f_linear_filter {
            m.push("linear filtering of RGBA32F (the shaders interpolate manually)".to_string());
        }
        if !self.rgba16f_storage {
            m.push("RGBA16F storage images".to_string());
        }
        m
    }
}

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

fn load_entry() -> Result<ash::Entry> {
    // SAFETY: loading the system Vulkan loader; no Vulkan calls are in flight.
    unsafe { ash::Entry::load() }.map_err(|e| Error::NoLoader { detail: e.to_string() })
}

fn has_layer(entry: &ash::Entry, name: &CStr) -> bool {
    // SAFETY: plain enumeration call.
    let layers = unsafe { entry.enumerate_instance_layer_properties() }.unwrap_or_default();
    layers.iter().any(|l| l.layer_name_as_c_str().map(|n| n == name).unwrap_or(false))
}

fn has_instance_extension(entry: &ash::Entry, name: &CStr) -> bool {
    // SAFETY: plain enumeration call.
    let exts = unsafe { entry.enumerate_instance_extension_properties(None) }.unwrap_or_default();
    exts.iter().any(|e| e.extension_name_as_c_str().map(|n| n == name).unwrap_or(false))
}

fn create_instance(
    entry: &ash::Entry,
    api_version: u32,
    validation: bool,
    extra_extensions: &[&'static CStr],
    log: &Arc<MessageLog>,
) -> Result<(ash::Instance, Option<Messenger>)> {
    if validation && !has_layer(entry, VALIDATION_LAYER) {
        return Err(Error::NoValidationLayer);
    }
    let debug_utils = has_instance_extension(entry, ash::ext::debug_utils::NAME) || validation;
    let mut extensions: Vec<&'static CStr> = extra_extensions.to_vec();
    if debug_utils {
        extensions.push(ash::ext::debug_utils::NAME);
    }
    let layers: Vec<&'static CStr> = if validation { vec![VALIDATION_LAYER] } else { vec![] };
    let ext_ptrs = cstr_list(&extensions);
    let layer_ptrs = cstr_list(&layers);
    let app =
        vk::ApplicationInfo::default().application_name(c"vkdeform").engine_name(c"vkdeform").api_version(api_version);
    let enables = [vk::ValidationFeatureEnableEXT::SYNCHRONIZATION_VALIDATION];
    let mut features = vk::ValidationFeaturesEXT::default().enabled_validation_features(&enables);
    // Messages raised while the instance itself is created or destroyed go to the log as well.
    let log_ptr = Arc::as_ptr(log);
    let mut early_messenger = messenger_info(log_ptr);
    let mut info = vk::InstanceCreateInfo::default()
        .application_info(&app)
        .enabled_extension_names(&ext_ptrs)
        .enabled_layer_names(&layer_ptrs);
    if validation {
        info = info.push_next(&mut features).push_next(&mut early_messenger);
    }
    // SAFETY: every pointer in `info` lives until the call returns; log outlives the instance.
    let instance = unsafe { entry.create_instance(&info, None) }.map_err(|r| match r {
        vk::Result::ERROR_INCOMPATIBLE_DRIVER => Error::NoDevice(
            "no Vulkan 1.1 driver found (vkCreateInstance: ERROR_INCOMPATIBLE_DRIVER); install one, e.g. `apt-get install mesa-vulkan-drivers` for lavapipe".into(),
        ),
        r => Error::vk("vkCreateInstance", r),
    })?;
    let messenger = if debug_utils {
        match Messenger::new(entry, &instance, log) {
            Ok(m) => Some(m),
            Err(r) => {
                // SAFETY: nothing else was created from the instance yet.
                unsafe { instance.destroy_instance(None) };
                return Err(Error::vk("vkCreateDebugUtilsMessengerEXT", r));
            }
        }
    } else {
        None
    };
    Ok((instance, messenger))
}

fn describe(instance: &ash::Instance, instance_version: u32, index: usize, pd: vk::PhysicalDevice) -> DeviceInfo {
    // SAFETY: `pd` comes from enumerate_physical_devices on this instance; all structs live for the calls.
    unsafe {
        let device_version = instance.get_physical_device_properties(pd).api_version;
        // Structs newer than the version in use are not chained: on a Vulkan 1.1 instance only
        // 1.1 core structs and those of extensions the device offers.
        let effective = device_version.min(instance_version);
        let has_ext = |name: &CStr| {
            instance
                .enumerate_device_extension_properties(pd)
                .map(|exts| exts.iter().any(|e| e.extension_name_as_c_str() == Ok(name)))
                .unwrap_or(false)
        };
        let mut driver = vk::PhysicalDeviceDriverProperties::default();
        let mut subgroup = vk::PhysicalDeviceSubgroupProperties::default();
        let mut maintenance3 = vk::PhysicalDeviceMaintenance3Properties::default();
        let mut props2 = vk::PhysicalDeviceProperties2::default().push_next(&mut subgroup).push_next(&mut maintenance3);
        if effective >= vk::API_VERSION_1_2 || has_ext(ash::khr::driver_properties::NAME) {
            props2 = props2.push_next(&mut driver);
        }
        instance.get_physical_device_properties2(pd, &mut props2);
        let props = props2.properties;
        let mut f13 = vk::PhysicalDeviceVulkan13Features::default();
        let mut feats2 = vk::PhysicalDeviceFeatures2::default();
        if effective >= vk::API_VERSION_1_3 {
            feats2 = feats2.push_next(&mut f13);
        }
        instance.get_physical_device_features2(pd, &mut feats2);
        let feats = feats2.features;
        let families = instance.get_physical_device_queue_family_properties(pd);
        let family = families.iter().position(|f| {
            f.queue_flags.contains(vk::QueueFlags::GRAPHICS | vk::QueueFlags::COMPUTE) && f.timestamp_valid_bits > 0
        });
        let family = family.or_else(|| {
            families.iter().position(|f| f.queue_flags.contains(vk::QueueFlags::GRAPHICS | vk::QueueFlags::COMPUTE))
        });
        let fmt = |f: vk::Format| instance.get_physical_device_format_properties(pd, f).optimal_tiling_features;
        let rgba32 = fmt(vk::Format::R32G32B32A32_SFLOAT);
        let rgba16 = fmt(vk::Format::R16G16B16A16_SFLOAT);
        let mem = instance.get_physical_device_memory_properties(pd);
        let device_local_bytes = mem.memory_heaps[..mem.memory_heap_count as usize]
            .iter()
            .filter(|h| h.flags.contains(vk::MemoryHeapFlags::DEVICE_LOCAL))
            .map(|h| h.size)
            .max()
            .unwrap_or(0);
        let v = props.api_version;
        DeviceInfo {
            index,
            name: props.device_name_as_c_str().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default(),
            device_type: DeviceType::from_vk(props.device_type),
            driver_name: driver.driver_name_as_c_str().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default(),
            driver_info: driver.driver_info_as_c_str().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default(),
            api_version: format!(
                "{}.{}.{}",
                vk::api_version_major(v),
                vk::api_version_minor(v),
                vk::api_version_patch(v)
            ),
            max_image_dimension_3d: props.limits.max_image_dimension3_d,
            max_compute_work_group_count: props.limits.max_compute_work_group_count,
            max_compute_work_group_invocations: props.limits.max_compute_work_group_invocations,
            max_storage_buffer_range: props.limits.max_storage_buffer_range,
            max_memory_allocation_size: maintenance3.max_memory_allocation_size,
            max_push_constants_size: props.limits.max_push_constants_size,
            subgroup_size: subgroup.subgroup_size,
            timestamp_period_ns: props.limits.timestamp_period,
            timestamp_valid_bits: family.map(|f| families[f].timestamp_valid_bits).unwrap_or(0),
            device_local_bytes,
            sparse_residency_image_3d: feats.sparse_residency_image3_d == vk::TRUE,
            synchronization2: f13.synchronization2 == vk::TRUE,
            dynamic_rendering: f13.dynamic_rendering == vk::TRUE,
            api_version_raw: v,
            rgba32f_storage: rgba32.contains(vk::FormatFeatureFlags::STORAGE_IMAGE),
            rgba32f_linear_filter: rgba32.contains(vk::FormatFeatureFlags::SAMPLED_IMAGE_FILTER_LINEAR),
            rgba16f_storage: rgba16.contains(vk::FormatFeatureFlags::STORAGE_IMAGE),
            queue_family: family.map(|f| f as u32),
        }
    }
}

/// Preference when no device is named: discrete, integrated, virtual, CPU, other (the enum's order).
fn rank(info: &DeviceInfo) -> DeviceType {
    info.device_type
}

fn no_device_message() -> String {
    "no Vulkan device found; on Debian/Ubuntu install a driver with `apt-get install mesa-vulkan-drivers libvulkan1` \
     (lavapipe runs Vulkan on the CPU), and check `vulkaninfo --summary` (package vulkan-tools)"
        .to_string()
}

/// Lists the physical devices without opening one (for `vkdeform info`).
pub fn list_devices(validation: bool) -> Result<Vec<DeviceInfo>> {
    let entry = load_entry()?;
    let log = Arc::new(MessageLog::default());
    let (instance, mut messenger) = create_instance(&entry, vk::API_VERSION_1_3, validation, &[], &log)?;
    // SAFETY: plain enumeration; the instance is destroyed right after.
    let pds = unsafe { instance.enumerate_physical_devices() };
    let out: std::result::Result<Vec<DeviceInfo>, vk::Result> =
        pds.map(|pds| pds.iter().enumerate().map(|(i, &pd)| describe(&instance, vk::API_VERSION_1_3, i, pd)).collect());
    // SAFETY: nothing else was created from the instance.
    unsafe {
        if let Some(m) = &mut messenger {
            m.destroy();
        }
        instance.destroy_instance(None);
    }
    let out: Vec<DeviceInfo> = out.vk("vkEnumeratePhysicalDevices")?;
    if out.is_empty() {
        return Err(Error::NoDevice(no_device_message()));
    }
    Ok(out)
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

#[cfg(test)]
mod device_type_tests {
    use super::*;

    #[test]
    fn device_types_rank_and_print_as_vulkan_names() {
        let all = [
            vk::PhysicalDeviceType::CPU,
            vk::PhysicalDeviceType::OTHER,
            vk::PhysicalDeviceType::VIRTUAL_GPU,
            vk::PhysicalDeviceType::DISCRETE_GPU,
            vk::PhysicalDeviceType::INTEGRATED_GPU,
        ];
        let mut types: Vec<DeviceType> = all.iter().map(|&t| DeviceType::from_vk(t)).collect();
        types.sort();
        let names: Vec<String> = types.iter().map(|t| t.to_string()).collect();
        assert_eq!(names, ["DISCRETE_GPU", "INTEGRATED_GPU", "VIRTUAL_GPU", "CPU", "OTHER"]);
        // Each prints as Vulkan's own name for it (the `{:?}` of ash's enum, which the
        // provenance strings used before).
        for t in all.iter().filter(|&&t| t != vk::PhysicalDeviceType::OTHER) {
            assert_eq!(DeviceType::from_vk(*t).name(), format!("{t:?}"));
        }
        assert_eq!(serde_json::to_string(&DeviceType::Cpu).unwrap(), "\"CPU\"");
    }
}
