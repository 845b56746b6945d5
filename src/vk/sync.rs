//! Synchronisation said as named accesses.
//!
//! Every use of a resource is one [`Access`]; the table in [`Access::info`] says which pipeline
//! stage, access mask and image layout it means. A barrier is "these accesses happened, these
//! come next", and [`plan`] turns that into the `vkCmdPipelineBarrier2` fields. This is plain CPU
//! logic and is unit-tested without a GPU.

use ash::vk;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Access {
    /// Nothing yet: contents undefined (first use of a new image).
    Nothing,
    /// `imageLoad` / storage-buffer reads in a compute shader.
    ComputeRead,
    /// `imageStore` / storage-buffer writes (including atomics) in a compute shader.
    ComputeWrite,
    /// Reads and writes in the same compute dispatch (atomics, in-place updates).
    ComputeReadWrite,
    /// Sampled (`texture`, `texelFetch`) in a compute shader.
    ComputeSampled,
    /// Read as `vkCmdDispatchIndirect` / draw-indirect arguments.
    IndirectRead,
    /// Source of a copy.
    TransferRead,
    /// Destination of a copy, fill, update or clear.
    TransferWrite,
    /// Read by the host after a fence wait.
    HostRead,
    /// Written by the host before submission.
    HostWrite,
    /// Sampled in a fragment shader.
    FragmentSampled,
    /// Uniform or storage reads in a vertex shader.
    VertexRead,
    /// Storage-image or storage-buffer reads in a fragment shader.
    FragmentRead,
    /// A uniform buffer read by any shader stage (vertex, fragment, compute).
    UniformRead,
    /// Written as a colour attachment.
    ColorAttachmentWrite,
    /// Handed to the presentation engine.
    Present,
    /// A swapchain image just acquired: its semaphore is waited for at the transfer stage and
    /// its old contents are discarded (the frame's copy overwrites all of it).
    Acquired,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AccessInfo {
    pub stage: vk::PipelineStageFlags2,
    pub access: vk::AccessFlags2,
    pub layout: vk::ImageLayout,
    pub writes: bool,
}

impl Access {
    pub fn info(self) -> AccessInfo {
        use vk::AccessFlags2 as A;
        use vk::ImageLayout as L;
        use vk::PipelineStageFlags2 as S;
        let (stage, access, layout, writes) = match self {
            Access::Nothing => (S::NONE, A::NONE, L::UNDEFINED, false),
            Access::ComputeRead => (S::COMPUTE_SHADER, A::SHADER_STORAGE_READ, L::GENERAL, false),
            Access::ComputeWrite => (S::COMPUTE_SHADER, A::SHADER_STORAGE_WRITE, L::GENERAL, true),
            Access::ComputeReadWrite => {
                (S::COMPUTE_SHADER, A::SHADER_STORAGE_READ | A::SHADER_STORAGE_WRITE, L::GENERAL, true)
            }
            Access::ComputeSampled => (S::COMPUTE_SHADER, A::SHADER_SAMPLED_READ, L::SHADER_READ_ONLY_OPTIMAL, false),
            Access::IndirectRead => (S::DRAW_INDIRECT, A::INDIRECT_COMMAND_READ, L::UNDEFINED, false),
            Access::TransferRead => (S::ALL_TRANSFER, A::TRANSFER_READ, L::TRANSFER_SRC_OPTIMAL, false),
            Access::TransferWrite => (S::ALL_TRANSFER, A::TRANSFER_WRITE, L::TRANSFER_DST_OPTIMAL, true),
            Access::HostRead => (S::HOST, A::HOST_READ, L::GENERAL, false),
            Access::HostWrite => (S::HOST, A::HOST_WRITE, L::GENERAL, true),
            Access::FragmentSampled => (S::FRAGMENT_SHADER, A::SHADER_SAMPLED_READ, L::SHADER_READ_ONLY_OPTIMAL, false),
            Access::VertexRead => (S::VERTEX_SHADER, A::SHADER_READ, L::UNDEFINED, false),
            Access::FragmentRead => (S::FRAGMENT_SHADER, A::SHADER_STORAGE_READ, L::GENERAL, false),
            Access::UniformRead => {
                (S::VERTEX_SHADER | S::FRAGMENT_SHADER | S::COMPUTE_SHADER, A::UNIFORM_READ, L::UNDEFINED, false)
            }
            Access::ColorAttachmentWrite => (
                S::COLOR_ATTACHMENT_OUTPUT,
                A::COLOR_ATTACHMENT_READ | A::COLOR_ATTACHMENT_WRITE,
                L::COLOR_ATTACHMENT_OPTIMAL,
                true,
            ),
            Access::Present => (S::NONE, A::NONE, L::PRESENT_SRC_KHR, false),
            Access::Acquired => (S::ALL_TRANSFER, A::NONE, L::UNDEFINED, false),
        };
        AccessInfo { stage, access, layout, writes }
    }
}

/// The fields of one barrier (memory or image), or `None` when no barrier is needed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BarrierPlan {
    pub src_stage: vk::PipelineStageFlags2,
    pub src_access: vk::AccessFlags2,
    pub dst_stage: vk::PipelineStageFlags2,
    pub dst_access: vk::AccessFlags2,
    pub old_layout: vk::ImageLayout,
    pub new_layout: vk::ImageLayout,
}

/// Plans the barrier between `prev` and `next` accesses of one resource.
///
/// Rules (as in vk-sync): only writes need to be made available (src access); a read followed
/// by a write needs an execution dependency only; read after read with the same layout needs
/// nothing. `image` decides whether a layout change is part of the barrier.
pub fn plan(prev: &[Access], next: &[Access], image: bool) -> Option<BarrierPlan> {
    let mut p = BarrierPlan {
        src_stage: vk::PipelineStageFlags2::NONE,
        src_access: vk::AccessFlags2::NONE,
        dst_stage: vk::PipelineStageFlags2::NONE,
        dst_access: vk::AccessFlags2::NONE,
        old_layout: vk::ImageLayout::UNDEFINED,
        new_layout: vk::ImageLayout::UNDEFINED,
    };
    let mut prev_writes = false;
    for a in prev {
        let i = a.info();
        p.src_stage |= i.stage;
        if i.writes {
            p.src_access |= i.access;
            prev_writes = true;
        }
        p.old_layout = i.layout;
    }
    let mut next_writes = false;
    for a in next {
        let i = a.info();
        p.dst_stage |= i.stage;
        next_writes |= i.writes;
        p.new_layout = i.layout;
    }
    if image {
        // A compute access is always in GENERAL; a buffer-only access (indirect) never names one.
        for a in prev {
            let l = a.info().layout;
            debug_assert!(l == p.old_layout, "{prev:?} disagree on the image layout");
        }
        for a in next {
            let l = a.info().layout;
            debug_assert!(l == p.new_layout, "{next:?} disagree on the image layout");
        }
    }
    let layout_change = image && p.old_layout != p.new_layout;
    if prev_writes {
        // Make the writes visible to every next access.
        for a in next {
            p.dst_access |= a.info().access;
        }
    } else if !next_writes && !layout_change {
        return None;
    }
    if layout_change {
        for a in next {
            p.dst_access |= a.info().access;
        }
    }
    if !image {
        p.old_layout = vk::ImageLayout::UNDEFINED;
        p.new_layout = vk::ImageLayout::UNDEFINED;
    }
    Some(p)
}

/// A set of [`Access`]es (one bit per variant).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct AccessSet(u32);

impl AccessSet {
    pub const EMPTY: AccessSet = AccessSet(0);

    pub fn of(accesses: &[Access]) -> Self {
        AccessSet(accesses.iter().fold(0, |m, &a| m | a.bit()))
    }

    pub fn is_empty(self) -> bool {
        self.0 == 0
    }

    pub fn union(self, other: AccessSet) -> AccessSet {
        AccessSet(self.0 | other.0)
    }

    pub fn contains(self, other: AccessSet) -> bool {
        self.0 & other.0 == other.0
    }

    /// The accesses in the set, in declaration order.
    pub fn iter(self) -> impl Iterator<Item = Access> {
        Access::ALL.into_iter().filter(move |a| self.0 & a.bit() != 0)
    }

    /// The writing accesses only.
    pub fn writes(self) -> AccessSet {
        AccessSet(self.iter().filter(|a| a.info().writes).fold(0, |m, a| m | a.bit()))
    }

    pub fn has_write(self) -> bool {
        !self.writes().is_empty()
    }

    /// The image layout the accesses need, `None` when none names one (buffer-only accesses);
    /// `Err` with both layouts when they disagree.
    pub fn layout(self) -> Result<Option<vk::ImageLayout>, (vk::ImageLayout, vk::ImageLayout)> {
        let mut out = None;
        for a in self.iter() {
            let l = a.info().layout;
            if l == vk::ImageLayout::UNDEFINED {
                continue;
            }
            match out {
                None => out = Some(l),
                Some(o) if o != l => return Err((o, l)),
                Some(_) => {}
            }
        }
        Ok(out)
    }
}

impl Access {
    pub const ALL: [Access; 17] = [
        Access::Nothing,
        Access::ComputeRead,
        Access::ComputeWrite,
        Access::ComputeReadWrite,
        Access::ComputeSampled,
        Access::IndirectRead,
        Access::TransferRead,
        Access::TransferWrite,
        Access::HostRead,
        Access::HostWrite,
        Access::FragmentSampled,
        Access::VertexRead,
        Access::FragmentRead,
        Access::UniformRead,
        Access::ColorAttachmentWrite,
        Access::Present,
        Access::Acquired,
    ];

    fn bit(self) -> u32 {
        1 << self as u32
    }
}

/// What a resource carries about its use so far: the accesses declared since its last barrier,
/// its last writing accesses and (images) its layout. A fresh resource has none.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Track {
    pub since: AccessSet,
    pub last_write: AccessSet,
    pub layout: vk::ImageLayout,
    /// Accesses whose barrier was recorded ahead of the command that does them (declared
    /// before a timestamp, so that the barrier is not timed): that command needs no other.
    pub ahead: AccessSet,
}

impl Default for Track {
    fn default() -> Self {
        Track {
            since: AccessSet::EMPTY,
            last_write: AccessSet::EMPTY,
            layout: vk::ImageLayout::UNDEFINED,
            ahead: AccessSet::EMPTY,
        }
    }
}

/// The barrier (if any) before accesses `next` of a resource in state `t`, and its state after.
///
/// A barrier is needed when the layout changes, when anything since the last barrier wrote
/// (read or write after write), when `next` writes after anything (write after read), or when
/// `next` reads in a stage or way the last barrier did not make the data visible to. Its source
/// is everything since the last barrier plus the last write, so it chains to the barrier before
/// and makes that write visible to `next` whatever happened in between. Read after read that
/// the last barrier already covered needs nothing. `command`: the accesses are those of the
/// command about to be recorded; otherwise they are declared ahead of it (before a timestamp),
/// and the command that then does them needs no second barrier. Plain CPU logic, unit-tested
/// below.
pub fn plan_use(t: Track, next: AccessSet, image: bool, command: bool) -> (Option<BarrierPlan>, Track) {
    let layout = match next.layout() {
        Ok(Some(l)) if image => l,
        _ => t.layout,
    };
    // A buffer has no layout: a copy within one buffer reads and writes it (TRANSFER_SRC and
    // TRANSFER_DST for an image), which is fine.
    debug_assert!(
        !image || next.layout().is_ok(),
        "{:?} disagree on the image layout",
        next.iter().collect::<Vec<_>>()
    );
    let layout_change = image && layout != t.layout;
    let ahead = if command { AccessSet::EMPTY } else { next };
    if command && !t.ahead.is_empty() && t.ahead.contains(next) && !layout_change {
        // Its barrier is already recorded, and nothing ran since.
        return (None, Track { ahead, ..t });
    }
    let fresh = t.since.is_empty() && t.last_write.is_empty();
    let need = layout_change || (!fresh && (t.since.has_write() || next.has_write() || !t.since.contains(next)));
    let last_write = if next.has_write() { next.writes() } else { t.last_write };
    if !need {
        return (None, Track { since: t.since.union(next), last_write, layout, ahead });
    }
    let prev = t.since.union(t.last_write);
    let mut p = BarrierPlan {
        src_stage: vk::PipelineStageFlags2::NONE,
        src_access: vk::AccessFlags2::NONE,
        dst_stage: vk::PipelineStageFlags2::NONE,
        dst_access: vk::AccessFlags2::NONE,
        old_layout: if image { t.layout } else { vk::ImageLayout::UNDEFINED },
        new_layout: if image { layout } else { vk::ImageLayout::UNDEFINED },
    };
    for a in prev.iter() {
        let i = a.info();
        p.src_stage |= i.stage;
        if i.writes {
            p.src_access |= i.access;
        }
    }
    for a in next.iter() {
        let i = a.info();
        p.dst_stage |= i.stage;
        if prev.has_write() || layout_change {
            // Make the writes (and the layout change) visible to every next access.
            p.dst_access |= i.access;
        }
    }
    // A barrier for new reads only, when nothing wrote since the last one: what that barrier
    // made the data visible to stays visible.
    let since = if next.has_write() || layout_change || t.since.has_write() { next } else { t.since.union(next) };
    (Some(p), Track { since, last_write, layout, ahead })
}

/// The same barrier in Vulkan 1.0 terms (`vkCmdPipelineBarrier`), for the Vulkan 1.1 path.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LegacyPlan {
    pub src_stage: vk::PipelineStageFlags,
    pub src_access: vk::AccessFlags,
    pub dst_stage: vk::PipelineStageFlags,
    pub dst_access: vk::AccessFlags,
}

/// Stages of the access table in Vulkan 1.0 flags: the legacy bits keep their values in
/// `VkPipelineStageFlags2` (ALL_TRANSFER is TRANSFER); an empty mask (no earlier or later
/// work) becomes TOP_OF_PIPE as a source and BOTTOM_OF_PIPE as a destination.
fn legacy_stage(s: vk::PipelineStageFlags2, empty: vk::PipelineStageFlags) -> vk::PipelineStageFlags {
    if s.is_empty() {
        return empty;
    }
    let raw = s.as_raw();
    assert_eq!(raw >> 32, 0, "stage {s:?} has no Vulkan 1.0 equivalent");
    vk::PipelineStageFlags::from_raw(raw as u32)
}

/// Accesses in Vulkan 1.0 flags: the split shader reads (sampled, storage) are SHADER_READ,
/// storage writes SHADER_WRITE; the legacy bits keep their values.
fn legacy_access(a: vk::AccessFlags2) -> vk::AccessFlags {
    use vk::AccessFlags2 as A2;
    let split = A2::SHADER_SAMPLED_READ | A2::SHADER_STORAGE_READ | A2::SHADER_STORAGE_WRITE;
    let mut out = vk::AccessFlags::from_raw((a & !split).as_raw() as u32);
    assert_eq!((a & !split).as_raw() >> 32, 0, "access {a:?} has no Vulkan 1.0 equivalent");
    if a.intersects(A2::SHADER_SAMPLED_READ | A2::SHADER_STORAGE_READ) {
        out |= vk::AccessFlags::SHADER_READ;
    }
    if a.contains(A2::SHADER_STORAGE_WRITE) {
        out |= vk::AccessFlags::SHADER_WRITE;
    }
    out
}

impl BarrierPlan {
    pub fn legacy(&self) -> LegacyPlan {
        LegacyPlan {
            src_stage: legacy_stage(self.src_stage, vk::PipelineStageFlags::TOP_OF_PIPE),
            src_access: legacy_access(self.src_access),
            dst_stage: legacy_stage(self.dst_stage, vk::PipelineStageFlags::BOTTOM_OF_PIPE),
            dst_access: legacy_access(self.dst_access),
        }
    }
}

/// The stage at which a timestamp is written after all earlier work: ALL_COMMANDS in
/// synchronization2, BOTTOM_OF_PIPE in Vulkan 1.0 terms.
pub const LEGACY_TIMESTAMP_STAGE: vk::PipelineStageFlags = vk::PipelineStageFlags::BOTTOM_OF_PIPE;

#[cfg(test)]
mod tests {
    use super::*;
    use vk::AccessFlags2 as A;
    use vk::ImageLayout as L;
    use vk::PipelineStageFlags2 as S;

    #[test]
    fn ping_pong_swap_is_write_to_read() {
        let p = plan(&[Access::ComputeWrite], &[Access::ComputeRead], true).unwrap();
        assert_eq!(p.src_stage, S::COMPUTE_SHADER);
        assert_eq!(p.src_access, A::SHADER_STORAGE_WRITE);
        assert_eq!(p.dst_access, A::SHADER_STORAGE_READ);
        assert_eq!((p.old_layout, p.new_layout), (L::GENERAL, L::GENERAL));
    }

    #[test]
    fn read_then_write_is_execution_only() {
        let p = plan(&[Access::ComputeRead], &[Access::ComputeWrite], true).unwrap();
        assert_eq!(p.src_access, A::NONE);
        assert_eq!(p.dst_access, A::NONE);
        assert_eq!(p.dst_stage, S::COMPUTE_SHADER);
    }

    #[test]
    fn read_after_read_needs_nothing() {
        assert_eq!(plan(&[Access::ComputeRead], &[Access::ComputeRead], true), None);
        assert_eq!(plan(&[Access::IndirectRead], &[Access::ComputeRead], false), None);
    }

    #[test]
    fn first_use_transitions_layout() {
        let p = plan(&[Access::Nothing], &[Access::TransferWrite], true).unwrap();
        assert_eq!((p.old_layout, p.new_layout), (L::UNDEFINED, L::TRANSFER_DST_OPTIMAL));
        assert_eq!(p.src_stage, S::NONE);
        assert_eq!(p.dst_access, A::TRANSFER_WRITE);
    }

    #[test]
    fn indirect_arguments_after_compute_write() {
        let p = plan(&[Access::ComputeWrite], &[Access::IndirectRead, Access::ComputeRead], false).unwrap();
        assert_eq!(p.dst_stage, S::DRAW_INDIRECT | S::COMPUTE_SHADER);
        assert_eq!(p.dst_access, A::INDIRECT_COMMAND_READ | A::SHADER_STORAGE_READ);
        assert_eq!(p.old_layout, L::UNDEFINED);
    }

    #[test]
    fn readback_goes_through_transfer_then_host() {
        let p = plan(&[Access::ComputeWrite], &[Access::TransferRead], true).unwrap();
        assert_eq!((p.old_layout, p.new_layout), (L::GENERAL, L::TRANSFER_SRC_OPTIMAL));
        let h = plan(&[Access::TransferWrite], &[Access::HostRead], false).unwrap();
        assert_eq!((h.src_access, h.dst_access), (A::TRANSFER_WRITE, A::HOST_READ));
    }

    #[test]
    fn sampled_read_layout_change_without_writes_still_barriers() {
        let p = plan(&[Access::ComputeRead], &[Access::FragmentSampled], true).unwrap();
        assert_eq!((p.old_layout, p.new_layout), (L::GENERAL, L::SHADER_READ_ONLY_OPTIMAL));
        assert_eq!(p.dst_access, A::SHADER_SAMPLED_READ);
    }

    #[test]
    fn every_access_has_a_vulkan_1_0_form() {
        use vk::AccessFlags as A1;
        use vk::PipelineStageFlags as S1;
        // Access::ALL lists every variant, in declaration order (AccessSet::iter relies on it).
        for (i, a) in Access::ALL.iter().enumerate() {
            assert_eq!(*a as usize, i, "{a:?}");
        }
        assert_eq!(Access::ALL.len(), Access::Acquired as usize + 1);
        let all = Access::ALL;
        for a in all {
            for b in all {
                if let Some(p) = plan(&[a], &[b], false) {
                    let l = p.legacy();
                    assert!(!l.src_stage.is_empty() && !l.dst_stage.is_empty(), "{a:?} -> {b:?}");
                    // Nothing an access names is dropped: each 2-bit maps onto a 1.0 bit.
                    assert_eq!(p.src_access.is_empty(), l.src_access.is_empty(), "{a:?} -> {b:?}");
                    assert_eq!(p.dst_access.is_empty(), l.dst_access.is_empty(), "{a:?} -> {b:?}");
                }
            }
        }
        let p = plan(&[Access::ComputeWrite], &[Access::ComputeSampled], true).unwrap().legacy();
        assert_eq!(p.src_stage, S1::COMPUTE_SHADER);
        assert_eq!(p.src_access, A1::SHADER_WRITE);
        assert_eq!(p.dst_access, A1::SHADER_READ);
        let p = plan(&[Access::Nothing], &[Access::TransferWrite], true).unwrap().legacy();
        assert_eq!(p.src_stage, S1::TOP_OF_PIPE);
        assert_eq!(p.dst_stage, S1::TRANSFER);
        assert_eq!(p.dst_access, A1::TRANSFER_WRITE);
        let p = plan(&[Access::ColorAttachmentWrite], &[Access::Present], true).unwrap().legacy();
        assert_eq!(p.dst_stage, S1::BOTTOM_OF_PIPE);
        assert_eq!(p.src_access, A1::COLOR_ATTACHMENT_READ | A1::COLOR_ATTACHMENT_WRITE);
    }

    /// Declares `uses` one after another from a fresh resource; the barriers planned.
    fn declare(uses: &[&[Access]], image: bool) -> Vec<Option<BarrierPlan>> {
        let mut t = Track::default();
        uses.iter()
            .map(|u| {
                let (p, next) = plan_use(t, AccessSet::of(u), image, true);
                t = next;
                p
            })
            .collect()
    }

    #[test]
    fn a_tracked_ping_pong_needs_a_barrier_at_every_swap_and_none_between_reads() {
        use Access::*;
        // Image A: written by pass 1, read by pass 2, read again by a copy-free check, written by pass 3.
        let p = declare(&[&[ComputeWrite], &[ComputeRead], &[ComputeRead], &[ComputeWrite]], true);
        let first = p[0].unwrap();
        assert_eq!((first.old_layout, first.new_layout), (L::UNDEFINED, L::GENERAL));
        let raw = p[1].unwrap();
        assert_eq!((raw.src_access, raw.dst_access), (A::SHADER_STORAGE_WRITE, A::SHADER_STORAGE_READ));
        assert_eq!(p[2], None, "read after read that the last barrier covered");
        let war = p[3].unwrap();
        assert_eq!(war.src_stage, S::COMPUTE_SHADER);
        // The last write is in the source again (it chains; it was already made visible).
        assert_eq!(war.src_access, A::SHADER_STORAGE_WRITE);
        assert_eq!((war.old_layout, war.new_layout), (L::GENERAL, L::GENERAL));
    }

    #[test]
    fn write_after_write_is_never_skipped() {
        use Access::*;
        let p = declare(&[&[ComputeWrite], &[ComputeWrite], &[ComputeReadWrite], &[ComputeReadWrite]], false);
        assert_eq!(p[0], None, "a fresh buffer needs no barrier before its first use");
        for (i, b) in p.iter().enumerate().skip(1) {
            let b = b.unwrap_or_else(|| panic!("use {i}: no barrier after a write"));
            assert!(b.src_access.contains(A::SHADER_STORAGE_WRITE) && b.dst_access.contains(A::SHADER_STORAGE_WRITE));
        }
    }

    #[test]
    fn a_read_in_a_stage_the_last_barrier_did_not_cover_gets_one() {
        use Access::*;
        let p = declare(&[&[TransferWrite], &[ComputeRead], &[FragmentRead], &[FragmentRead, ComputeRead]], false);
        assert_eq!(p[2].unwrap().dst_stage, S::FRAGMENT_SHADER);
        assert_eq!(p[2].unwrap().src_stage, S::COMPUTE_SHADER | S::ALL_TRANSFER, "chains to the barrier before");
        assert_eq!(p[2].unwrap().dst_access, A::SHADER_STORAGE_READ, "the transfer write made visible");
        assert_eq!(p[3], None);
    }

    #[test]
    fn layout_changes_always_barrier_and_carry_the_old_layout() {
        use Access::*;
        let p =
            declare(&[&[TransferWrite], &[ComputeSampled], &[FragmentSampled], &[ComputeWrite], &[TransferRead]], true);
        let l: Vec<_> = p.iter().map(|b| b.map(|b| (b.old_layout, b.new_layout))).collect();
        assert_eq!(l[0], Some((L::UNDEFINED, L::TRANSFER_DST_OPTIMAL)));
        assert_eq!(l[1], Some((L::TRANSFER_DST_OPTIMAL, L::SHADER_READ_ONLY_OPTIMAL)));
        // Same layout, new stage: a barrier without a layout change.
        assert_eq!(l[2], Some((L::SHADER_READ_ONLY_OPTIMAL, L::SHADER_READ_ONLY_OPTIMAL)));
        assert_eq!(l[3], Some((L::SHADER_READ_ONLY_OPTIMAL, L::GENERAL)));
        assert_eq!(l[4], Some((L::GENERAL, L::TRANSFER_SRC_OPTIMAL)));
        assert_eq!(p[4].unwrap().src_access, A::SHADER_STORAGE_WRITE);
    }

    #[test]
    fn indirect_arguments_and_compute_reads_of_one_buffer_share_a_barrier() {
        use Access::*;
        let p = declare(&[&[TransferWrite], &[IndirectRead, ComputeReadWrite], &[IndirectRead]], false);
        let b = p[1].unwrap();
        assert_eq!(b.dst_stage, S::DRAW_INDIRECT | S::COMPUTE_SHADER);
        assert!(b.dst_access.contains(A::INDIRECT_COMMAND_READ));
        assert!(p[2].is_some(), "the dispatch wrote the buffer: the next read waits");
    }

    #[test]
    fn a_use_declared_ahead_of_a_timestamp_is_not_barriered_again_by_its_command() {
        use Access::*;
        let written = plan_use(Track::default(), AccessSet::of(&[ComputeWrite]), true, true).1;
        // Declared ahead (before the stamp): the barrier is recorded then.
        let (first, t) = plan_use(written, AccessSet::of(&[ComputeWrite]), true, false);
        assert!(first.is_some());
        // The dispatch that does it: nothing more.
        let (again, t) = plan_use(t, AccessSet::of(&[ComputeWrite]), true, true);
        assert_eq!(again, None);
        // The next dispatch writing it waits for that one.
        assert!(plan_use(t, AccessSet::of(&[ComputeWrite]), true, true).0.is_some());
        // Declared ahead as a read, then written by the command: that is not what was declared.
        let (_, t) = plan_use(written, AccessSet::of(&[ComputeRead]), true, false);
        assert!(plan_use(t, AccessSet::of(&[ComputeWrite]), true, true).0.is_some());
    }
}
