//! What a physical device is and offers (`DeviceInfo`, `DeviceType`), read from Vulkan.

use std::ffi::CStr;

use ash::vk;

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
    pub max_compute_work_group_size: [u32; 3],
    pub max_storage_buffer_range: u32,
    pub max_memory_allocation_size: u64,
    pub max_push_constants_size: u32,
    pub max_compute_shared_memory_size: u32,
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

pub(crate) fn describe(
    instance: &ash::Instance,
    instance_version: u32,
    index: usize,
    pd: vk::PhysicalDevice,
) -> DeviceInfo {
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
            max_compute_work_group_size: props.limits.max_compute_work_group_size,
            max_storage_buffer_range: props.limits.max_storage_buffer_range,
            max_memory_allocation_size: maintenance3.max_memory_allocation_size,
            max_push_constants_size: props.limits.max_push_constants_size,
            max_compute_shared_memory_size: props.limits.max_compute_shared_memory_size,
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
pub(crate) fn rank(info: &DeviceInfo) -> DeviceType {
    info.device_type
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
