//! Validation messages, object names and pass labels (`VK_EXT_debug_utils`).
//!
//! Every message at warning or error severity is kept in a [`MessageLog`]; tests fail when the
//! log is not empty at the end (the validation "canary").

use std::ffi::{c_void, CStr, CString};
use std::sync::{Arc, Mutex};

use ash::vk;

/// Validation messages collected by the debug messenger.
#[derive(Default, Debug)]
pub struct MessageLog {
    messages: Mutex<Vec<String>>,
}

impl MessageLog {
    pub fn push(&self, message: String) {
        self.messages.lock().unwrap_or_else(|p| p.into_inner()).push(message);
    }

    pub fn messages(&self) -> Vec<String> {
        self.messages.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }

    pub fn count(&self) -> usize {
        self.messages.lock().unwrap_or_else(|p| p.into_inner()).len()
    }

    pub fn clear(&self) {
        self.messages.lock().unwrap_or_else(|p| p.into_inner()).clear();
    }
}

pub(crate) struct Messenger {
    pub loader: ash::ext::debug_utils::Instance,
    pub handle: vk::DebugUtilsMessengerEXT,
    /// Leaked `Arc<MessageLog>` handed to the callback; reclaimed in `destroy`.
    user_data: *const MessageLog,
}

// SAFETY: the raw pointer is only dereferenced by the driver's callback and in `destroy`.
unsafe impl Send for Messenger {}
// SAFETY: as for Send: the log behind the pointer is a MessageLog, which is Sync.
unsafe impl Sync for Messenger {}

pub(crate) fn messenger_info<'a>(user_data: *const MessageLog) -> vk::DebugUtilsMessengerCreateInfoEXT<'a> {
    vk::DebugUtilsMessengerCreateInfoEXT::default()
        .message_severity(vk::DebugUtilsMessageSeverityFlagsEXT::WARNING | vk::DebugUtilsMessageSeverityFlagsEXT::ERROR)
        .message_type(
            vk::DebugUtilsMessageTypeFlagsEXT::GENERAL
                | vk::DebugUtilsMessageTypeFlagsEXT::VALIDATION
                | vk::DebugUtilsMessageTypeFlagsEXT::PERFORMANCE,
        )
        .pfn_user_callback(Some(callback))
        .user_data(user_data as *mut c_void)
}

impl Messenger {
    pub fn new(entry: &ash::Entry, instance: &ash::Instance, log: &Arc<MessageLog>) -> Result<Self, vk::Result> {
        let loader = ash::ext::debug_utils::Instance::new(entry, instance);
        let user_data = Arc::into_raw(log.clone());
        let info = messenger_info(user_data);
        // SAFETY: `info` is valid and `user_data` outlives the messenger (reclaimed in destroy).
        match unsafe { loader.create_debug_utils_messenger(&info, None) } {
            Ok(handle) => Ok(Self { loader, handle, user_data }),
            Err(e) => {
                // SAFETY: reclaim the Arc leaked above; the callback was never registered.
                unsafe { drop(Arc::from_raw(user_data)) };
                Err(e)
            }
        }
    }

    /// # Safety
    /// Called once, after every object of the instance except the instance itself is destroyed.
    pub unsafe fn destroy(&mut self) {
        // SAFETY: the caller guarantees the messenger is no longer used (see # Safety); the
        // Arc was leaked once in `new` and is reclaimed once here.
        unsafe {
            self.loader.destroy_debug_utils_messenger(self.handle, None);
            drop(Arc::from_raw(self.user_data));
        }
    }
}

unsafe extern "system" fn callback(
    severity: vk::DebugUtilsMessageSeverityFlagsEXT,
    kind: vk::DebugUtilsMessageTypeFlagsEXT,
    data: *const vk::DebugUtilsMessengerCallbackDataEXT<'_>,
    user_data: *mut c_void,
) -> vk::Bool32 {
    // SAFETY: the layer passes valid callback data, whose message is a NUL-terminated string,
    // for the duration of the call.
    let text = unsafe { (*data).message_as_c_str() }.map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let message = format!("[{severity:?} {kind:?}] {text}");
    eprintln!("vulkan: {message}");
    if !user_data.is_null() {
        // SAFETY: user_data is the MessageLog leaked in Messenger::new, alive until destroy.
        let log = unsafe { &*(user_data as *const MessageLog) };
        log.push(message);
    }
    vk::FALSE
}

/// Names objects and labels command-buffer regions; a no-op when debug utils are absent.
#[derive(Clone)]
pub struct Namer {
    pub(crate) loader: Option<ash::ext::debug_utils::Device>,
}

impl Namer {
    pub(crate) fn name<H: vk::Handle>(&self, handle: H, name: &str) {
        let Some(loader) = &self.loader else { return };
        let name = CString::new(name.replace('\0', " ")).unwrap_or_default();
        let info = vk::DebugUtilsObjectNameInfoEXT::default().object_handle(handle).object_name(&name);
        // SAFETY: the handle belongs to this device and the info lives for the call.
        let _ = unsafe { loader.set_debug_utils_object_name(&info) };
    }

    pub(crate) fn begin_label(&self, cmd: vk::CommandBuffer, name: &str) {
        let Some(loader) = &self.loader else { return };
        let name = CString::new(name.replace('\0', " ")).unwrap_or_default();
        let label = vk::DebugUtilsLabelEXT::default().label_name(&name);
        // SAFETY: cmd is in the recording state.
        unsafe { loader.cmd_begin_debug_utils_label(cmd, &label) };
    }

    pub(crate) fn end_label(&self, cmd: vk::CommandBuffer) {
        let Some(loader) = &self.loader else { return };
        // SAFETY: paired with begin_label on the same command buffer.
        unsafe { loader.cmd_end_debug_utils_label(cmd) };
    }
}

pub(crate) fn cstr_list(names: &[&'static CStr]) -> Vec<*const std::ffi::c_char> {
    names.iter().map(|n| n.as_ptr()).collect()
}
