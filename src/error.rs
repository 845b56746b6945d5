//! The library's one error type.

use std::path::PathBuf;

use ash::vk;

pub type Result<T, E = Error> = std::result::Result<T, E>;

#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// Bad user input: a scene key, a CLI value, a volume file. `key` names what is wrong.
    #[error("{key}: {message}")]
    Input { key: String, message: String },

    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },

    /// The Vulkan loader could not be found or loaded.
    #[error(
        "cannot load the Vulkan loader ({detail}); install it with `apt-get install libvulkan1 mesa-vulkan-drivers`"
    )]
    NoLoader { detail: String },

    /// No usable physical device (or the one asked for is not there).
    #[error("{0}")]
    NoDevice(String),

    /// Validation was asked for but the Khronos layer is not installed.
    #[error("validation was requested but VK_LAYER_KHRONOS_validation is not available; install it with `apt-get install vulkan-validationlayers`")]
    NoValidationLayer,

    /// The device lacks something vkdeform needs.
    #[error("the device `{device}` lacks {what}")]
    Unsupported { device: String, what: String },

    #[error("out of device memory while allocating {what} ({bytes} bytes); use a coarser grid or a smaller volume")]
    OutOfDeviceMemory { what: String, bytes: u64 },

    /// A deformation grid did not fit: names the grid, its size and a setting that would fit.
    #[error("out of device memory for the {grid} ({dims}, {mib:.1} MiB {storage}; the allocation that failed: {what}); {advice}")]
    GridOutOfMemory { grid: String, dims: String, storage: String, mib: f64, what: String, advice: String },

    #[error("the Vulkan device was lost during {call}; the GPU driver reset or crashed, no results were written")]
    DeviceLost { call: &'static str },

    /// A submission outran the fence timeout. The device may still be running it, so nothing
    /// it uses can be freed: the context is unusable from then on.
    #[error(
        "timed out after {seconds} s waiting for {what}; the device may still be running it, so vkdeform stops \
         using it (raise --fence-timeout for large grids on slow devices)"
    )]
    Timeout { what: String, seconds: f64 },

    /// Work was submitted after an earlier timeout.
    #[error("the device is unusable after an earlier timeout ({earlier}); no more work is submitted")]
    Unusable { earlier: String },

    #[error("{call} failed: {result}")]
    Vulkan { call: &'static str, result: vk::Result },

    #[error("memory allocation for {what} failed: {detail}")]
    Allocation { what: String, detail: String },

    /// A result that a check on the engine's own output refused (a GPU/CPU mismatch, a NaN).
    #[error("{0}")]
    Check(String),
}

impl Error {
    pub fn input(key: &str, message: impl Into<String>) -> Self {
        Error::Input { key: key.to_string(), message: message.into() }
    }

    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io { path: path.into(), source }
    }

    /// Maps a failed Vulkan call to the most specific variant.
    pub fn vk(call: &'static str, result: vk::Result) -> Self {
        match result {
            vk::Result::ERROR_DEVICE_LOST => Error::DeviceLost { call },
            vk::Result::ERROR_OUT_OF_DEVICE_MEMORY => Error::OutOfDeviceMemory { what: call.to_string(), bytes: 0 },
            _ => Error::Vulkan { call, result },
        }
    }

    /// Whether the error comes from what the user gave us (exit code 2) rather than the system.
    pub fn is_user_input(&self) -> bool {
        matches!(self, Error::Input { .. } | Error::Io { .. })
    }
}

/// `.vk("vkCreateBuffer")?` on an `ash` result.
pub trait VkResultExt<T> {
    fn vk(self, call: &'static str) -> Result<T>;
}

impl<T> VkResultExt<T> for std::result::Result<T, vk::Result> {
    fn vk(self, call: &'static str) -> Result<T> {
        self.map_err(|r| Error::vk(call, r))
    }
}
