//! The Vulkan loader, the instance (with the validation layer and its messenger), and the
//! process-wide lock around creating and destroying instances and devices.

use std::ffi::CStr;
use std::sync::{Arc, Mutex};

use ash::vk;

use super::debug::{cstr_list, messenger_info, MessageLog, Messenger};
use super::device::{describe, DeviceInfo};
use crate::error::{Error, Result, VkResultExt};

const VALIDATION_LAYER: &CStr = c"VK_LAYER_KHRONOS_validation";

/// Held while an instance or a device is created or destroyed, process-wide.
///
/// The Khronos validation layer keeps one global map from dispatch key to layer state, which it
/// changes, unlocked, whenever an instance or a device is created or destroyed
/// (KhronosGroup/Vulkan-ValidationLayers#4391; Debian 12 ships 1.3.239). Two contexts made or
/// dropped at once on two threads, as the test harness does, corrupted the heap ("unaligned tcache
/// chunk", CI, December 2026). Creating and destroying them one at a time removes that race; the
/// tests also run one context at a time (tests/common), since every call reads the same map.
static LIFECYCLE: Mutex<()> = Mutex::new(());

pub(super) fn lifecycle() -> std::sync::MutexGuard<'static, ()> {
    LIFECYCLE.lock().unwrap_or_else(|p| p.into_inner())
}

pub(super) fn load_entry() -> Result<ash::Entry> {
    // SAFETY: loading the system Vulkan loader; no Vulkan calls are in flight.
    unsafe { ash::Entry::load() }.map_err(|e| Error::NoLoader { detail: e.to_string() })
}

pub(super) fn has_layer(entry: &ash::Entry, name: &CStr) -> bool {
    // SAFETY: plain enumeration call.
    let layers = unsafe { entry.enumerate_instance_layer_properties() }.unwrap_or_default();
    layers.iter().any(|l| l.layer_name_as_c_str().map(|n| n == name).unwrap_or(false))
}

pub(super) fn has_instance_extension(entry: &ash::Entry, name: &CStr) -> bool {
    // SAFETY: plain enumeration call.
    let exts = unsafe { entry.enumerate_instance_extension_properties(None) }.unwrap_or_default();
    exts.iter().any(|e| e.extension_name_as_c_str().map(|n| n == name).unwrap_or(false))
}

pub(super) fn create_instance(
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

pub(super) fn no_device_message() -> String {
    "no Vulkan device found; on Debian/Ubuntu install a driver with `apt-get install mesa-vulkan-drivers libvulkan1` \
     (lavapipe runs Vulkan on the CPU), and check `vulkaninfo --summary` (package vulkan-tools)"
        .to_string()
}

/// Lists the physical devices without opening one (for `vkdeform info`).
pub fn list_devices(validation: bool) -> Result<Vec<DeviceInfo>> {
    let entry = load_entry()?;
    let log = Arc::new(MessageLog::default());
    let _lifecycle = lifecycle();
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
