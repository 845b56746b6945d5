//! Memory from gpu-allocator, with errors that name what was being allocated.

use ash::vk;
use gpu_allocator::vulkan::{Allocation, AllocationCreateDesc, AllocationScheme};
use gpu_allocator::{AllocationError, MemoryLocation};

use super::context::Shared;
use crate::error::{Error, Result};

pub(crate) fn allocate(
    shared: &Shared,
    name: &str,
    requirements: vk::MemoryRequirements,
    location: MemoryLocation,
    linear: bool,
) -> Result<Allocation> {
    if shared.faults.fails_allocation(name) {
        return Err(Error::OutOfDeviceMemory { what: format!("{name} (injected)"), bytes: requirements.size });
    }
    let max = shared.info.max_memory_allocation_size;
    if max > 0 && requirements.size > max {
        return Err(Error::OutOfDeviceMemory { what: name.to_string(), bytes: requirements.size });
    }
    let mut allocator = shared.allocator.lock().unwrap_or_else(|p| p.into_inner());
    let scheme = AllocationScheme::GpuAllocatorManaged;
    allocator
        .allocate(&AllocationCreateDesc { name, requirements, location, linear, allocation_scheme: scheme })
        .map_err(|e| match e {
            AllocationError::OutOfMemory => {
                Error::OutOfDeviceMemory { what: name.to_string(), bytes: requirements.size }
            }
            e => Error::Allocation { what: name.to_string(), detail: e.to_string() },
        })
}

pub(crate) fn free(shared: &Shared, allocation: Allocation) {
    let mut allocator = shared.allocator.lock().unwrap_or_else(|p| p.into_inner());
    let _ = allocator.free(allocation);
}
