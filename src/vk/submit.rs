//! Submitting command buffers.
//!
//! [`Context::submit`] records one command buffer through a [`Recorder`], submits it and waits
//! for its fence (with a timeout). Resources borrowed by the recording closure outlive the wait,
//! so nothing the GPU reads can be freed early. Uploads and readbacks are built on it.

use ash::vk;

use super::buffer::Buffer;
use super::command::Recorder;
use super::context::{ApiPath, Context};
use super::image::Image;
use super::sync::Access;
use crate::error::{Error, Result, VkResultExt};

impl Context {
    /// Records with `record`, submits, and waits for completion (at most the fence timeout).
    pub fn submit<R>(&self, label: &str, record: impl FnOnce(&mut Recorder<'_>) -> Result<R>) -> Result<R> {
        let shared = &self.shared;
        if let Some(earlier) = shared.abandoned() {
            return Err(Error::Unusable { earlier });
        }
        if shared.is_lost() {
            return Err(Error::DeviceLost { call: "an earlier call" });
        }
        if shared.faults.loses_device(label) {
            return Err(shared.note(Error::DeviceLost { call: "vkQueueSubmit (injected)" }));
        }
        let pool = *shared.command_pool.lock().unwrap_or_else(|p| p.into_inner());
        let ainfo = vk::CommandBufferAllocateInfo::default()
            .command_pool(pool)
            .level(vk::CommandBufferLevel::PRIMARY)
            .command_buffer_count(1);
        let cmd = {
            let _guard = shared.command_pool.lock().unwrap_or_else(|p| p.into_inner());
            // SAFETY: the pool is externally synchronised by the lock.
            unsafe { shared.device.allocate_command_buffers(&ainfo) }.vk("vkAllocateCommandBuffers")?[0]
        };
        shared.namer.name(cmd, label);
        let free_cmd = || {
            let _guard = shared.command_pool.lock().unwrap_or_else(|p| p.into_inner());
            // SAFETY: the command buffer is not pending (never submitted or its fence signalled).
            unsafe { shared.device.free_command_buffers(pool, &[cmd]) };
        };
        let begin = vk::CommandBufferBeginInfo::default().flags(vk::CommandBufferUsageFlags::ONE_TIME_SUBMIT);
        // SAFETY: a fresh command buffer.
        if let Err(r) = unsafe { shared.device.begin_command_buffer(cmd, &begin) } {
            free_cmd();
            return Err(Error::vk("vkBeginCommandBuffer", r));
        }
        let t0 = std::time::Instant::now();
        let mut rec = Recorder::wrap(self, cmd);
        rec.begin_label(label);
        let out = record(&mut rec);
        rec.finish();
        // SAFETY: recording state; ending it even on error so it can be freed.
        let ended = unsafe { shared.device.end_command_buffer(cmd) };
        let spent = t0.elapsed().as_nanos() as u64;
        shared.recording_ns.fetch_add(spent, std::sync::atomic::Ordering::Relaxed);
        let out = match (out, ended) {
            (Ok(v), Ok(())) => v,
            (Err(e), _) => {
                rec.rollback();
                free_cmd();
                return Err(e);
            }
            (_, Err(r)) => {
                rec.rollback();
                free_cmd();
                return Err(Error::vk("vkEndCommandBuffer", r));
            }
        };
        let finfo = vk::FenceCreateInfo::default();
        // SAFETY: valid create info.
        let fence = match unsafe { shared.device.create_fence(&finfo, None) } {
            Ok(f) => f,
            Err(r) => {
                rec.rollback();
                free_cmd();
                return Err(Error::vk("vkCreateFence", r));
            }
        };
        shared.namer.name(fence, &format!("{label} fence"));
        let submitted = {
            let queue = shared.queue.lock().unwrap_or_else(|p| p.into_inner());
            // SAFETY: queue access is serialised by the lock; the command buffer is executable.
            unsafe {
                match self.api_path() {
                    ApiPath::Vulkan13 => {
                        let cmds = [vk::CommandBufferSubmitInfo::default().command_buffer(cmd)];
                        let submit = [vk::SubmitInfo2::default().command_buffer_infos(&cmds)];
                        shared.device.queue_submit2(*queue, &submit, fence).map_err(|r| ("vkQueueSubmit2", r))
                    }
                    ApiPath::Vulkan11 => {
                        let cmds = [cmd];
                        let submit = [vk::SubmitInfo::default().command_buffers(&cmds)];
                        shared.device.queue_submit(*queue, &submit, fence).map_err(|r| ("vkQueueSubmit", r))
                    }
                }
            }
        };
        if let Err((call, r)) = submitted {
            // SAFETY: the submission failed, so no queue operation will signal or wait on this fence.
            unsafe { shared.device.destroy_fence(fence, None) };
            rec.rollback();
            free_cmd();
            return Err(shared.note(Error::vk(call, r)));
        }
        let timeout = shared.fence_timeout;
        // SAFETY: the fence belongs to this device.
        match unsafe { shared.device.wait_for_fences(&[fence], true, timeout.as_nanos() as u64) } {
            Ok(()) => {}
            Err(vk::Result::TIMEOUT) => {
                // The work may still run: leak the command buffer and fence, and every resource
                // from now on (their Drops check `abandoned`), rather than free what it uses.
                let what = format!("submission `{label}`");
                shared.abandon(&what);
                return Err(Error::Timeout { what, seconds: timeout.as_secs_f64() });
            }
            Err(r) => return Err(shared.note(Error::vk("vkWaitForFences", r))),
        }
        // SAFETY: the fence signalled, so the command buffer is no longer pending.
        unsafe { shared.device.destroy_fence(fence, None) };
        free_cmd();
        Ok(out)
    }

    /// Uploads `data` into a new device-local storage buffer.
    pub fn upload_buffer<T: bytemuck::Pod>(
        &self,
        name: &str,
        data: &[T],
        usage: vk::BufferUsageFlags,
    ) -> Result<Buffer> {
        let bytes = std::mem::size_of_val(data).max(4) as u64;
        let buf = Buffer::new(
            self,
            name,
            bytes,
            usage | vk::BufferUsageFlags::TRANSFER_DST,
            gpu_allocator::MemoryLocation::GpuOnly,
        )?;
        let staging = Buffer::staging_with(self, &format!("{name} staging"), data)?;
        self.submit(&format!("upload {name}"), |rec| {
            rec.copy_buffer(&staging, &buf, 0, 0, bytes.min(staging.size()));
            Ok(())
        })?;
        Ok(buf)
    }

    /// Uploads tightly packed texels into a whole image. Its next use declares what follows.
    pub fn upload_image<T: bytemuck::Pod>(&self, image: &Image, data: &[T]) -> Result<()> {
        let staging = Buffer::staging_with(self, &format!("{} staging", image.name()), data)?;
        if staging.size() < image.byte_size() {
            return Err(Error::Check(format!("{} bytes do not fill image `{}`", staging.size(), image.name())));
        }
        self.submit(&format!("upload {}", image.name()), |rec| {
            rec.copy_buffer_to_image(&staging, image);
            Ok(())
        })
    }

    /// Reads a whole image back as tightly packed texels (after whatever last used it).
    pub fn read_image<T: bytemuck::Pod>(&self, image: &Image) -> Result<Vec<T>> {
        let readback = Buffer::readback(self, &format!("{} readback", image.name()), image.byte_size())?;
        self.submit(&format!("read back {}", image.name()), |rec| {
            rec.copy_image_to_buffer(image, &readback);
            rec.use_buffer(&readback, &[Access::HostRead]);
            Ok(())
        })?;
        readback.read()
    }

    /// Reads a whole buffer back (after whatever last used it).
    pub fn read_buffer<T: bytemuck::Pod>(&self, buffer: &Buffer) -> Result<Vec<T>> {
        let readback = Buffer::readback(self, &format!("{} readback", buffer.name()), buffer.size())?;
        self.submit(&format!("read back {}", buffer.name()), |rec| {
            rec.copy_buffer(buffer, &readback, 0, 0, buffer.size());
            rec.use_buffer(&readback, &[Access::HostRead]);
            Ok(())
        })?;
        readback.read()
    }
}
