//! The Vulkan layer: one file per concept. All `unsafe` of the crate lives here: the crate
//! root denies `unsafe_code` everywhere else. Here every unsafe operation sits in an `unsafe`
//! block, also inside an `unsafe fn`, and every block says why it is sound in a `// SAFETY:`
//! comment (checked by tests/unsafe_blocks.rs, and by clippy's `undocumented_unsafe_blocks`).
#![deny(unsafe_op_in_unsafe_fn)]
#![warn(clippy::undocumented_unsafe_blocks)]

pub mod barriers;
mod buffer;
pub mod command;
pub mod context;
pub mod debug;
pub mod device;
mod draw;
pub mod fault;
mod graphics;
pub mod image;
mod instance;
mod memory;
pub mod options;
pub mod pipeline;
pub mod query;
mod render_pass;
mod set_cache;
mod submit;
pub mod swapchain;
pub mod sync;

pub use ash::vk;

/// A process-unique id for each buffer, image and sampler: descriptor-set caches key on it, so a
/// new resource that happens to get a freed one's Vulkan handle never matches a stale set.
pub(crate) fn next_resource_id() -> u64 {
    static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(1);
    NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
}
pub use barriers::{Barrier, Use};
pub use buffer::{Buffer, MemoryLocation};
pub use command::Recorder;
pub use context::{
    block_workgroup_for, check_block_workgroup, check_block_workgroup_on, check_workgroup, check_z_run, list_devices,
    max_block_workgroup, restricted_from_env, validation_from_env, workgroup_for, z_run_for, ApiPath, Context,
    ContextOptions, DeviceInfo, DeviceType, CPU_BLOCK_WORKGROUP, CPU_Z_RUN, MAX_Z_RUN, RESTRICTED_BLOCK_WORKGROUP,
    RESTRICTED_WORKGROUP,
};
pub use graphics::{Blend, GraphicsPipeline};
pub use image::{Dim, Image, Sampler};
pub use pipeline::{Binding, BindingAccess, BindingKind, Bound, ComputePipeline, DescriptorSet, Named, Shader};
pub use query::TimestampPool;
pub use set_cache::SetCache;
pub use sync::{Access, AccessSet};
