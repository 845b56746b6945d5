//! Buffers that free themselves.

use std::sync::{Arc, Mutex};

use ash::vk;

use super::sync::Track;
use gpu_allocator::vulkan::Allocation;
pub use gpu_allocator::MemoryLocation;

use super::context::{Context, Shared};
use super::memory;
use crate::error::{Error, Result, VkResultExt};

pub struct Buffer {
    shared: Arc<Shared>,
    pub(crate) raw: vk::Buffer,
    allocation: Option<Allocation>,
    size: u64,
    name: String,
    id: u64,
    /// Its accesses so far, from which the recorder derives its barriers (`sync::plan_use`).
    pub(crate) track: Arc<Mutex<Track>>,
}

impl Buffer {
    pub fn new(
        ctx: &Context,
        name: &str,
        size: u64,
        usage: vk::BufferUsageFlags,
        location: MemoryLocation,
    ) -> Result<Self> {
        let shared = ctx.shared.clone();
        if size == 0 {
            return Err(Error::Check(format!("buffer `{name}` would be empty")));
        }
        if usage.contains(vk::BufferUsageFlags::STORAGE_BUFFER) && size > shared.info.max_storage_buffer_range as u64 {
            return Err(Error::OutOfDeviceMemory { what: format!("{name} (over maxStorageBufferRange)"), bytes: size });
        }
        let info = vk::BufferCreateInfo::default().size(size).usage(usage).sharing_mode(vk::SharingMode::EXCLUSIVE);
        // SAFETY: valid create info.
        let raw = unsafe { shared.device.create_buffer(&info, None) }.vk("vkCreateBuffer")?;
        // SAFETY: raw was just created on this device.
        let req = unsafe { shared.device.get_buffer_memory_requirements(raw) };
        let allocation = match memory::allocate(&shared, name, req, location, true) {
            Ok(a) => a,
            Err(e) => {
                // SAFETY: the buffer is unbound and unused.
                unsafe { shared.device.destroy_buffer(raw, None) };
                return Err(e);
            }
        };
        // SAFETY: the allocation satisfies `req` and is bound once.
        if let Err(r) = unsafe { shared.device.bind_buffer_memory(raw, allocation.memory(), allocation.offset()) } {
            // SAFETY: the buffer was just created, never bound or used; nothing else holds it.
            unsafe { shared.device.destroy_buffer(raw, None) };
            memory::free(&shared, allocation);
            return Err(Error::vk("vkBindBufferMemory", r));
        }
        shared.namer.name(raw, name);
        Ok(Self {
            shared,
            raw,
            allocation: Some(allocation),
            size,
            name: name.to_string(),
            id: super::next_resource_id(),
            track: Arc::default(),
        })
    }

    /// A device-local storage buffer (also a copy source/destination).
    pub fn storage(ctx: &Context, name: &str, size: u64) -> Result<Self> {
        Self::new(
            ctx,
            name,
            size,
            vk::BufferUsageFlags::STORAGE_BUFFER
                | vk::BufferUsageFlags::TRANSFER_SRC
                | vk::BufferUsageFlags::TRANSFER_DST,
            MemoryLocation::GpuOnly,
        )
    }

    /// A host-visible buffer for reading results back.
    pub fn readback(ctx: &Context, name: &str, size: u64) -> Result<Self> {
        Self::new(ctx, name, size, vk::BufferUsageFlags::TRANSFER_DST, MemoryLocation::GpuToCpu)
    }

    /// A host-visible buffer holding `data`, for uploads.
    pub fn staging_with<T: bytemuck::Pod>(ctx: &Context, name: &str, data: &[T]) -> Result<Self> {
        let bytes: &[u8] = bytemuck::cast_slice(data);
        let mut b = Self::new(
            ctx,
            name,
            bytes.len().max(4) as u64,
            vk::BufferUsageFlags::TRANSFER_SRC,
            MemoryLocation::CpuToGpu,
        )?;
        b.write(0, bytes)?;
        Ok(b)
    }

    /// Unique in the process, never reused (unlike a Vulkan handle): what caches key on.
    pub fn id(&self) -> u64 {
        self.id
    }

    pub fn size(&self) -> u64 {
        self.size
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    /// Writes into a host-visible buffer.
    pub fn write(&mut self, offset: u64, bytes: &[u8]) -> Result<()> {
        let name = self.name.clone();
        let slice = self
            .allocation
            .as_mut()
            .and_then(|a| a.mapped_slice_mut())
            .ok_or_else(|| Error::Check(format!("buffer `{name}` is not host-visible")))?;
        let start = offset as usize;
        let end = start.checked_add(bytes.len()).filter(|&e| e <= slice.len()).ok_or_else(|| {
            Error::Check(format!("write of {} bytes at {offset} overruns buffer `{name}`", bytes.len()))
        })?;
        slice[start..end].copy_from_slice(bytes);
        Ok(())
    }

    /// Reads a host-visible buffer (after the fence of the copy into it).
    pub fn read<T: bytemuck::Pod>(&self) -> Result<Vec<T>> {
        let slice = self
            .allocation
            .as_ref()
            .and_then(|a| a.mapped_slice())
            .ok_or_else(|| Error::Check(format!("buffer `{}` is not host-visible", self.name)))?;
        let n = self.size as usize / std::mem::size_of::<T>();
        Ok(bytemuck::pod_collect_to_vec(&slice[..n * std::mem::size_of::<T>()]))
    }
}

impl Drop for Buffer {
    fn drop(&mut self) {
        if self.shared.abandoned().is_some() {
            return; // a timed-out submission may still use it (Shared::abandon)
        }
        // SAFETY: submissions are waited for before they return, so the GPU no longer uses it.
        unsafe { self.shared.device.destroy_buffer(self.raw, None) };
        if let Some(a) = self.allocation.take() {
            memory::free(&self.shared, a);
        }
    }
}
