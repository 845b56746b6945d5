//! Derived barriers: what the [`Recorder`] does with declared uses.
//!
//! Barriers are derived, not written: every command declares what it does to the resources it
//! names (a copy reads its source and writes its destination; a dispatch uses what its
//! descriptor set binds, as the shader declares it), and a stage may declare more with
//! [`Recorder::uses`]. Each `Image` and `Buffer` carries its accesses so far (`sync::Track`);
//! before a command the recorder plans, from each resource's track and its next accesses,
//! the one `vkCmdPipelineBarrier2` the command needs (`sync::plan_use`). Only images vkdeform
//! does not own (swapchain images) take a hand-written [`Barrier`].

use std::sync::{Arc, Mutex};

use ash::vk;

use super::buffer::Buffer;
use super::command::Recorder;
use super::context::ApiPath;
use super::image::{color_range, Image};
use super::pipeline::DescriptorSet;
use super::sync::{plan, plan_use, Access, AccessSet, BarrierPlan, Track};

/// A hand-written transition of an image vkdeform does not own (a swapchain image), whose
/// accesses no track records.
pub enum Barrier<'a> {
    SwapchainImage { image: vk::Image, from: &'a [Access], to: &'a [Access] },
}

/// A declared use of a resource: the accesses that come next. The recorder adds the barrier.
pub enum Use<'a> {
    Image(&'a Image, &'a [Access]),
    Buffer(&'a Buffer, &'a [Access]),
}

/// What a barrier applies to.
#[derive(Clone, Copy)]
pub(crate) enum Target {
    Buffer(vk::Buffer),
    Image(vk::Image),
}

/// One resource's accesses declared for the next command.
pub(super) struct Pending {
    pub id: u64,
    pub track: Arc<Mutex<Track>>,
    pub target: Target,
    pub next: AccessSet,
}

/// The vectors one barrier fills; they keep their capacity across calls.
#[derive(Default)]
pub(super) struct BarrierScratch {
    planned: Vec<(Target, BarrierPlan)>,
    buffers: Vec<vk::BufferMemoryBarrier2<'static>>,
    images: Vec<vk::ImageMemoryBarrier2<'static>>,
}

pub(super) fn lock(t: &Mutex<Track>) -> std::sync::MutexGuard<'_, Track> {
    t.lock().unwrap_or_else(|p| p.into_inner())
}

impl Recorder<'_> {
    /// Declares what comes next for each resource (for accesses no command declares itself:
    /// host reads, draws, a resource handed to the next stage). The barrier is recorded
    /// before the next command.
    pub fn uses(&mut self, uses: &[Use<'_>]) {
        for u in uses {
            match *u {
                Use::Image(i, a) => self.declare(i.id(), &i.track, Target::Image(i.raw), AccessSet::of(a)),
                Use::Buffer(b, a) => self.declare(b.id(), &b.track, Target::Buffer(b.raw), AccessSet::of(a)),
            }
        }
    }

    /// Shorthand for one image's use.
    pub fn use_image(&mut self, image: &Image, next: &[Access]) {
        self.uses(&[Use::Image(image, next)]);
    }

    /// Shorthand for one buffer's use.
    pub fn use_buffer(&mut self, buffer: &Buffer, next: &[Access]) {
        self.uses(&[Use::Buffer(buffer, next)]);
    }

    pub(super) fn declare(&mut self, id: u64, track: &Arc<Mutex<Track>>, target: Target, next: AccessSet) {
        if let Some(i) = self.pending.iter().position(|p| p.id == id) {
            let merged = self.pending[i].next.union(next);
            if matches!(target, Target::Image(_)) && merged.layout().is_err() {
                // Two layouts for one image before the same command: the earlier declaration
                // gets its own, ordinary barrier first (only it: the others stay pending for
                // the command, which then records theirs).
                let earlier = self.pending.swap_remove(i);
                self.record_now(earlier);
            } else {
                self.pending[i].next = merged;
                return;
            }
        }
        self.pending.push(Pending { id, track: track.clone(), target, next });
    }

    /// Plans every declared use against its resource's track and records the barriers they
    /// need as one `vkCmdPipelineBarrier2`, before the command about to be recorded.
    pub(super) fn flush(&mut self) {
        self.flush_for(true);
    }

    /// As [`Self::flush`], ahead of the commands that will do the declared accesses (before a
    /// timestamp): those commands then record no second barrier for them.
    pub(super) fn flush_ahead(&mut self) {
        self.flush_for(false);
    }

    /// Plans and records one declaration on its own, as before a command.
    fn record_now(&mut self, p: Pending) {
        let pending = std::mem::replace(&mut self.pending, vec![p]);
        self.flush_for(true);
        self.pending = pending;
    }

    fn flush_for(&mut self, command: bool) {
        if self.pending.is_empty() {
            return;
        }
        let mut s = std::mem::take(&mut self.scratch);
        s.planned.clear();
        for p in self.pending.drain(..) {
            let mut t = lock(&p.track);
            let (plan, after) = plan_use(*t, p.next, matches!(p.target, Target::Image(_)), command);
            if after != *t {
                // The value before this recording: kept once per resource (so no allocation
                // per barrier once every resource of the recording has been seen).
                if !self.journal.iter().any(|(j, _)| Arc::ptr_eq(j, &p.track)) {
                    self.journal.push((p.track.clone(), *t));
                }
                *t = after;
            }
            if let Some(plan) = plan {
                s.planned.push((p.target, plan));
            }
        }
        self.record_planned(&mut s);
        self.scratch = s;
    }

    /// Hand-written transitions of images no track records (swapchain images).
    pub fn barrier(&mut self, barriers: &[Barrier<'_>]) {
        self.flush_ahead();
        let mut s = std::mem::take(&mut self.scratch);
        s.planned.clear();
        for b in barriers {
            let Barrier::SwapchainImage { image, from, to } = b;
            if let Some(p) = plan(from, to, true) {
                s.planned.push((Target::Image(*image), p));
            }
        }
        self.record_planned(&mut s);
        self.scratch = s;
    }

    fn record_planned(&mut self, s: &mut BarrierScratch) {
        if s.planned.is_empty() {
            return;
        }
        match self.ctx.api_path() {
            ApiPath::Vulkan13 => self.barrier2(s),
            ApiPath::Vulkan11 => self.barrier1(&s.planned),
        }
    }

    /// synchronization2: one `vkCmdPipelineBarrier2` with per-barrier stages.
    fn barrier2(&mut self, s: &mut BarrierScratch) {
        let BarrierScratch { planned, buffers, images } = s;
        buffers.clear();
        images.clear();
        for &(target, ref p) in planned.iter() {
            match target {
                Target::Buffer(buffer) => buffers.push(
                    vk::BufferMemoryBarrier2::default()
                        .src_stage_mask(p.src_stage)
                        .src_access_mask(p.src_access)
                        .dst_stage_mask(p.dst_stage)
                        .dst_access_mask(p.dst_access)
                        .src_queue_family_index(vk::QUEUE_FAMILY_IGNORED)
                        .dst_queue_family_index(vk::QUEUE_FAMILY_IGNORED)
                        .buffer(buffer)
                        .offset(0)
                        .size(vk::WHOLE_SIZE),
                ),
                Target::Image(image) => images.push(
                    vk::ImageMemoryBarrier2::default()
                        .src_stage_mask(p.src_stage)
                        .src_access_mask(p.src_access)
                        .dst_stage_mask(p.dst_stage)
                        .dst_access_mask(p.dst_access)
                        .old_layout(p.old_layout)
                        .new_layout(p.new_layout)
                        .src_queue_family_index(vk::QUEUE_FAMILY_IGNORED)
                        .dst_queue_family_index(vk::QUEUE_FAMILY_IGNORED)
                        .image(image)
                        .subresource_range(color_range()),
                ),
            }
        }
        let dep = vk::DependencyInfo::default().buffer_memory_barriers(buffers).image_memory_barriers(images);
        // SAFETY: every handle is live for the submission (borrowed by the recording closure).
        unsafe { self.dev().cmd_pipeline_barrier2(self.cmd, &dep) };
    }

    /// Vulkan 1.0 barriers: `vkCmdPipelineBarrier` takes one pair of stage masks for all its
    /// barriers, so each planned barrier is its own call (exactly the stages it names, no
    /// wider than the synchronization2 form).
    fn barrier1(&mut self, planned: &[(Target, BarrierPlan)]) {
        for &(target, ref p) in planned {
            let l = p.legacy();
            // One barrier per call, so no vectors: at most one of the two slices is non-empty.
            let (mut buffers, mut images) = (None, None);
            match target {
                Target::Buffer(buffer) => {
                    buffers = Some(
                        vk::BufferMemoryBarrier::default()
                            .src_access_mask(l.src_access)
                            .dst_access_mask(l.dst_access)
                            .src_queue_family_index(vk::QUEUE_FAMILY_IGNORED)
                            .dst_queue_family_index(vk::QUEUE_FAMILY_IGNORED)
                            .buffer(buffer)
                            .offset(0)
                            .size(vk::WHOLE_SIZE),
                    )
                }
                Target::Image(image) => {
                    images = Some(
                        vk::ImageMemoryBarrier::default()
                            .src_access_mask(l.src_access)
                            .dst_access_mask(l.dst_access)
                            .old_layout(p.old_layout)
                            .new_layout(p.new_layout)
                            .src_queue_family_index(vk::QUEUE_FAMILY_IGNORED)
                            .dst_queue_family_index(vk::QUEUE_FAMILY_IGNORED)
                            .image(image)
                            .subresource_range(color_range()),
                    )
                }
            }
            // SAFETY: every handle is live for the submission (borrowed by the recording closure).
            unsafe {
                self.dev().cmd_pipeline_barrier(
                    self.cmd,
                    l.src_stage,
                    l.dst_stage,
                    vk::DependencyFlags::empty(),
                    &[],
                    buffers.as_slice(),
                    images.as_slice(),
                )
            };
        }
    }

    /// Declares what the draws or dispatch with `set` will do to what it binds. A dispatch
    /// declares its bound set itself; this is for declaring it ahead, before a timestamp, so
    /// that the timed region holds the dispatch and not the barrier before it.
    pub fn uses_of(&mut self, set: &DescriptorSet) {
        for u in &set.uses {
            self.declare(u.id, &u.track, u.target, AccessSet::of(&[u.access]));
        }
    }

    /// Declares a command's own accesses and records the barriers before it.
    pub(super) fn before(&mut self, uses: &[Use<'_>]) {
        self.uses(uses);
        self.flush();
    }
}
