//! Stage 1, manipulation: the eight grid elements nearest a model-space point are pinned and
//! moved (`grab.comp`). Pins of earlier grabs are released unless held. The mouse-ray collision
//! pick of the renderer issue produces the same `Grab`: a point and a move.

use bytemuck::{Pod, Zeroable};
use glam::{UVec3, Vec3};

use crate::error::{Error, Result};
use crate::grid::{DisplacementField, ForwardGrid, GridGeometry};
use crate::shaders;
use crate::vk::{vk, Bound, ComputePipeline, Context, DescriptorSet, Recorder};

/// One grab: pin the elements nearest `at` (rest model coordinates) and add `mv`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Grab {
    pub at: Vec3,
    pub mv: Vec3,
    /// Keep the pins for later grabs.
    pub hold: bool,
}

#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Pod, Zeroable)]
pub struct GrabEntry {
    pub x: u32,
    pub y: u32,
    pub z: u32,
    /// 1 = pin and move, 2 = release.
    pub op: u32,
}

pub const OP_PIN: u32 = 1;
pub const OP_RELEASE: u32 = 2;

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Push {
    mv: [f32; 4],
    count: [u32; 4],
}

/// The host's record of which elements are pinned, and by which grab.
#[derive(Clone, Debug, Default)]
pub struct Pins {
    /// (element, held)
    pub pinned: Vec<(UVec3, bool)>,
}

impl Pins {
    /// Entries for `grab`: releases of un-held pins, then the new pins. Updates the record.
    pub fn entries_for(&mut self, geometry: &GridGeometry, grab: &Grab) -> Vec<GrabEntry> {
        let new = geometry.nearest_eight(grab.at);
        let mut out = Vec::new();
        self.pinned.retain(|&(e, held)| {
            if !held && !new.contains(&e) {
                out.push(GrabEntry { x: e.x, y: e.y, z: e.z, op: OP_RELEASE });
            }
            held
        });
        for e in new {
            out.push(GrabEntry { x: e.x, y: e.y, z: e.z, op: OP_PIN });
            if !self.pinned.iter().any(|&(p, _)| p == e) {
                self.pinned.push((e, grab.hold));
            } else if grab.hold {
                self.pinned.iter_mut().filter(|(p, _)| *p == e).for_each(|(_, h)| *h = true);
            }
        }
        out
    }

    pub fn elements(&self) -> Vec<UVec3> {
        self.pinned.iter().map(|&(e, _)| e).collect()
    }
}

/// Applies grab entries to a CPU field exactly as `grab.comp` does.
pub fn apply_cpu(field: &mut DisplacementField, entries: &[GrabEntry], mv: Vec3) {
    use crate::grid::field::PINNED_BIT;
    for g in entries {
        let i = field.geometry.index(UVec3::new(g.x, g.y, g.z));
        let f = field.flags(i);
        if g.op == OP_PIN {
            let d = field.displacement(i) + mv;
            field.set_displacement(i, d);
            field.set_flags(i, f | PINNED_BIT);
        } else {
            field.set_flags(i, f & !PINNED_BIT);
        }
    }
}

pub struct GrabStage {
    pipeline: ComputePipeline,
    sets: DescriptorSet,
    entries: crate::vk::Buffer,
}

pub const MAX_ENTRIES: usize = 256;

impl GrabStage {
    pub fn new(ctx: &Context, grid: &ForwardGrid) -> Result<Self> {
        let pool = grid.pool();
        let (code, spec) = match pool {
            None => (&shaders::GRAB_COMP, vec![]),
            Some(p) => (&shaders::GRAB_BRICKED_COMP, p.layout.spec([1, 1, 1]).to_vec()),
        };
        let pipeline = ComputePipeline::new(ctx, "grab", code, std::mem::size_of::<Push>() as u32, &spec)?;
        let entries = crate::vk::Buffer::new(
            ctx,
            "grab entries",
            (MAX_ENTRIES * std::mem::size_of::<GrabEntry>()) as u64,
            vk::BufferUsageFlags::STORAGE_BUFFER | vk::BufferUsageFlags::TRANSFER_DST,
            crate::vk::MemoryLocation::GpuOnly,
        )?;
        let sets = Self::set(ctx, &pipeline, &entries, grid)?;
        Ok(Self { pipeline, sets, entries })
    }

    /// Makes the set again over the grid's current images (after its pool grew).
    pub fn rebind(&mut self, ctx: &Context, grid: &ForwardGrid) -> Result<()> {
        self.sets = Self::set(ctx, &self.pipeline, &self.entries, grid)?;
        Ok(())
    }

    fn set(
        ctx: &Context,
        pipeline: &ComputePipeline,
        entries: &crate::vk::Buffer,
        grid: &ForwardGrid,
    ) -> Result<DescriptorSet> {
        let (a, b) = grid.images();
        let mut bound = vec![
            ("grid_a", Bound::StorageImage(a)),
            ("grid_b", Bound::StorageImage(b)),
            ("Entries", Bound::StorageBuffer(entries)),
        ];
        if let Some(p) = grid.pool() {
            bound.extend([("page_table", Bound::StorageImage(&p.page)), ("start", Bound::StorageImage(grid.start()))]);
        }
        DescriptorSet::new(ctx, pipeline, "grab set", &bound)
    }

    /// Records the grab (its barriers follow from its set: the grid images and the entries).
    /// Bricked, the grabbed elements' texels before the grab are saved in the start atlas with
    /// the marker `first_pass` of the deformation that follows (so that it can be undone).
    pub fn record(&self, rec: &mut Recorder<'_>, entries: &[GrabEntry], mv: Vec3, first_pass: u32) -> Result<()> {
        if entries.len() > MAX_ENTRIES {
            return Err(Error::Check(format!("{} grab entries exceed {MAX_ENTRIES}", entries.len())));
        }
        if entries.is_empty() {
            return Ok(());
        }
        rec.begin_label("stage 1: manipulation (grab)");
        rec.update_buffer(&self.entries, 0, bytemuck::cast_slice(entries));
        rec.bind_compute(&self.pipeline, &self.sets);
        let count = [entries.len() as u32, first_pass, 0, 0];
        rec.push(&self.pipeline, &Push { mv: [mv.x, mv.y, mv.z, 0.0], count });
        rec.dispatch([(entries.len() as u32).div_ceil(64), 1, 1]);
        rec.end_label();
        Ok(())
    }
}
