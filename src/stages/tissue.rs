//! Tissue coefficients on the GPU (`tissue.comp`): the volume box-filtered to the grid's
//! resolution, classified through the material list into a per-element material index. CPU reference:
//! `reference::tissue::box_filter` followed by `TissueCoefficients::classify`.
//!
//! Dense grids are classified at setup. Bricked grids are classified lazily: nothing at setup,
//! a brick's elements when it becomes resident (`brick_init.comp`, into the forward pool's
//! material atlas), and an element of a brick that is not resident where a kernel reads it
//! (`tissue.glsl`), so that setup does not grow with the grid's element count, as long as a
//! cell is small ([`LAZY_MAX_CELL_VOXELS`]). A bricked grid of larger cells (a coarse grid over
//! a large volume) is classified whole at setup, as a dense grid is, and its kernels read the
//! index: one byte per element, small beside the volume (its cells hold a few hundred voxels of
//! two or four bytes each), instead of summing hundreds of voxels per element in every kernel
//! that reads one.
//!
//! Each shader run's loops are bounded ([`SumPlan`]): lavapipe (Mesa's gallivm) counts the loop
//! iterations of one subgroup's run of a shader and, past 65 535, ends every loop at once without
//! a word, so one long box sum would be cut short silently. `tissue.comp` sums a large cell a few
//! rows per dispatch; the lazy path only ever sums cells of at most [`LAZY_MAX_CELL_VOXELS`].

use bytemuck::{Pod, Zeroable};

use super::groups_for;
use crate::error::{Error, Result};
use crate::grid::{ForwardGrid, GridGeometry, Material, TissueCoefficients};
use crate::shaders;
use crate::vk::{vk, Bound, Buffer, ComputePipeline, Context, DescriptorSet, Image, Named, Sampler};
use crate::volume::Volume;

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct MaterialEntry {
    lo: f32,
    hi: f32,
    amin: f32,
    amax: f32,
    shear: f32,
    fixed: f32,
    _pad: [f32; 2],
}

/// Mirror of `TissueHeader` in `shaders_glsl/tissue.glsl`, ahead of the table's entries.
#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct TissueHeader {
    /// xyz: grid dims, w: material count.
    grid: [i32; 4],
    /// xyz: volume dims, w: the source of a lazily classified grid (0: the volume, 1: the
    /// given index).
    vol: [i32; 4],
    /// x = scale, y = offset: a volume texel t means the intensity t * scale + offset.
    map: [f32; 4],
}

const SOURCE_VOLUME: i32 = 0;
const SOURCE_INDEX: i32 = 1;

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Push {
    grid: [i32; 4],
    vol: [i32; 4],
    /// x = scale, y = offset: a texel t means the intensity t * scale + offset.
    map: [f32; 4],
    /// x = first z of the slab, y = packed words per row, z = slab depth.
    slab: [i32; 4],
    /// x = the first row of each cell this dispatch sums, y = how many rows, z = 1 on the slab's
    /// first dispatch, w = 1 on its last (which classifies).
    rows: [i32; 4],
}

/// Loop iterations one invocation of `tissue.comp` runs per dispatch at most for its box sums
/// (four elements, their rows' voxels and the rows), a quarter of lavapipe's cap of 65 535 per
/// subgroup run: the material search (at most 4 x 256 iterations) and the row that one
/// dispatch always takes (at most 4 x 4097 iterations for a cell 4096 voxels wide) stay under
/// the cap too.
pub const SUM_ITERATIONS: u64 = 16_384;

/// A bricked grid classifies lazily (in the kernels, one whole cell per loop) only cells of at
/// most this many voxels: `brick_init.comp` classifies up to 64 elements per invocation (16³
/// bricks), at most 64 x (256 voxels + 256 rows + 256 materials + 1) = 49 216 loop iterations,
/// under lavapipe's cap; a kernel reading a non-resident neighbour sums at most 256 voxels for it.
pub const LAZY_MAX_CELL_VOXELS: u64 = 256;

/// The largest extent, in voxels, of any cell of an `n`-element axis over `v` voxels.
fn max_cell_extent(n: u32, v: u32) -> u32 {
    (0..n)
        .map(|i| {
            let (lo, hi) = crate::reference::tissue::cell_range(i, n, v);
            hi - lo
        })
        .max()
        .unwrap_or(1)
}

/// How `tissue.comp` sums the cells: `rows_per_dispatch` rows (one y and z of a cell, its voxels
/// along x) of every cell per dispatch, `dispatches` dispatches per slab, so that one invocation
/// runs at most [`SUM_ITERATIONS`] box-sum iterations (or one row, if a row alone is more).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SumPlan {
    /// The largest cell's extent along each axis, in voxels.
    pub max_cell: glam::UVec3,
    pub rows_per_dispatch: u32,
    pub dispatches: u32,
}

impl SumPlan {
    pub fn new(grid: glam::UVec3, vol: glam::UVec3) -> Self {
        let max_cell = glam::UVec3::new(
            max_cell_extent(grid.x, vol.x),
            max_cell_extent(grid.y, vol.y),
            max_cell_extent(grid.z, vol.z),
        );
        let per_row = 4 * (u64::from(max_cell.x) + 1);
        let rows_per_dispatch = (SUM_ITERATIONS / per_row).clamp(1, u64::from(u32::MAX)) as u32;
        let rows = max_cell.y * max_cell.z;
        Self { max_cell, rows_per_dispatch, dispatches: rows.div_ceil(rows_per_dispatch) }
    }

    /// The most voxels any cell covers.
    pub fn cell_voxels(&self) -> u64 {
        u64::from(self.max_cell.x) * u64::from(self.max_cell.y) * u64::from(self.max_cell.z)
    }

    /// The box-sum loop iterations one invocation runs in one dispatch, at most.
    pub fn iterations_per_dispatch(&self) -> u64 {
        4 * u64::from(self.rows_per_dispatch) * (u64::from(self.max_cell.x) + 1)
    }
}

/// The volume as a sampled 3D image: R16_UNORM when every intensity is an integer and they span
/// at most 65535 (CT data, the phantoms), else R32_SFLOAT. A texel `t` means the intensity
/// `t * scale + offset`.
pub struct VolumeImage {
    pub image: Image,
    /// Nearest, for the tissue pass's texelFetch.
    pub sampler: Sampler,
    /// Linear, clamped: the renderer's trilinear lookups.
    pub linear: Sampler,
    pub scale: f32,
    pub offset: f32,
    pub dims: glam::UVec3,
}

impl VolumeImage {
    pub fn upload(ctx: &Context, volume: &Volume) -> Result<Self> {
        let max = ctx.info().max_image_dimension_3d;
        if volume.dims.max_element() > max {
            return Err(Error::input(
                "volume",
                format!("dims {} exceed the device's maxImageDimension3D of {max}", volume.dims),
            ));
        }
        let (lo, hi) = volume.range();
        let integral = volume.data.iter().all(|v| v.fract() == 0.0);
        let r16 = integral && hi - lo <= 65535.0;
        let format = if r16 { vk::Format::R16_UNORM } else { vk::Format::R32_SFLOAT };
        let image = Image::new(
            ctx,
            &format!("volume {}", volume.source),
            crate::vk::Dim::D3,
            volume.dims.to_array(),
            format,
            vk::ImageUsageFlags::SAMPLED | vk::ImageUsageFlags::TRANSFER_DST,
        )?;
        let (scale, offset) = if r16 {
            let texels: Vec<u16> = volume.data.iter().map(|&v| (v - lo) as u16).collect();
            ctx.upload_image(&image, &texels)?;
            (65535.0, lo)
        } else {
            ctx.upload_image(&image, &volume.data)?;
            (1.0, 0.0)
        };
        let sampler = Sampler::new(ctx, "volume sampler (nearest)", false)?;
        let linear = Sampler::new(ctx, "volume sampler (linear)", true)?;
        Ok(Self { image, sampler, linear, scale, offset, dims: volume.dims })
    }
}

/// The tissue coefficients on the GPU: a per-element material index (R8_UINT 3D image, one
/// byte per element: a 256³ grid takes 16 MiB) and the material table (`tissue.glsl`).
///
/// The index is written once (copied from a packed buffer) and then only read, through
/// [`Self::sampler`] with `texelFetch`. R8_UINT is
/// sampled on every Vulkan device, while storing to it needs the optional
/// `shaderStorageImageExtendedFormats`.
pub struct TissueImage {
    /// The index over the whole grid; for a lazily classified grid, one placeholder texel.
    pub index: Image,
    /// Nearest sampler for the index (integer formats are never filtered).
    pub sampler: Sampler,
    pub table: Buffer,
    /// The materials' (amin, amax, shear, fixed) as a uniform buffer of [`MAX_TABLE`] entries
    /// (`tissue.glsl`, `MaterialCoefficients`), zero past the materials.
    pub coefficients: Buffer,
    /// The table's materials, in order.
    pub materials: Vec<Material>,
    /// Elements whose mean matched no material (they took the last one); `None` for a lazily
    /// classified grid, whose elements are only classified when needed
    /// ([`Self::read`] counts them).
    pub unmatched: Option<u32>,
    /// Bricked grids over a volume: nothing classified up front (see the module's doc).
    pub lazy: bool,
}

/// At most this many materials fit the one-byte index.
pub const MAX_TABLE: usize = 256;

/// `tissue.glsl`'s `MaterialCoefficients`: (amin, amax, shear, fixed) of each material, then
/// zeros up to [`MAX_TABLE`] entries (the block's declared size).
pub fn coefficient_words(materials: &[Material]) -> Vec<[f32; 4]> {
    let mut words: Vec<[f32; 4]> =
        materials.iter().map(|m| [m.amin, m.amax, m.shear, f32::from(u8::from(m.fixed))]).collect();
    words.resize(MAX_TABLE, [0.0; 4]);
    words
}

fn coefficients_buffer(ctx: &Context, materials: &[Material]) -> Result<Buffer> {
    ctx.upload_buffer("material coefficients", &coefficient_words(materials), vk::BufferUsageFlags::UNIFORM_BUFFER)
}

/// The table buffer's contents: the header, then one entry per material.
fn table_bytes(header: TissueHeader, materials: &[Material]) -> Vec<u8> {
    let mut bytes = bytemuck::bytes_of(&header).to_vec();
    bytes.extend_from_slice(bytemuck::cast_slice(&table_entries(materials)));
    bytes
}

fn header(grid: glam::UVec3, materials: usize, vol: glam::UVec3, source: i32, map: [f32; 2]) -> TissueHeader {
    TissueHeader {
        grid: [grid.x as i32, grid.y as i32, grid.z as i32, materials as i32],
        vol: [vol.x as i32, vol.y as i32, vol.z as i32, source],
        map: [map[0], map[1], 0.0, 0.0],
    }
}

fn table_entries(materials: &[Material]) -> Vec<MaterialEntry> {
    materials
        .iter()
        .map(|m| {
            let [lo, hi] = m.range_or_all();
            MaterialEntry {
                lo,
                hi,
                amin: m.amin,
                amax: m.amax,
                shear: m.shear,
                fixed: f32::from(u8::from(m.fixed)),
                _pad: [0.0; 2],
            }
        })
        .collect()
}

fn index_image(ctx: &Context, dims: glam::UVec3) -> Result<Image> {
    Image::new(
        ctx,
        "tissue material index",
        crate::vk::Dim::D3,
        dims.to_array(),
        vk::Format::R8_UINT,
        vk::ImageUsageFlags::SAMPLED | vk::ImageUsageFlags::TRANSFER_SRC | vk::ImageUsageFlags::TRANSFER_DST,
    )
}

fn index_sampler(ctx: &Context) -> Result<Sampler> {
    Sampler::new(ctx, "tissue material index sampler (nearest)", false)
}

/// How `compute` packs the index: words per padded row and z-slices per slab, so that a slab's
/// packed buffer fits one storage-buffer binding.
fn slab_plan(dims: glam::UVec3, max_range: u64) -> (u32, u32) {
    let words = dims.x.div_ceil(4);
    let slice_bytes = u64::from(words) * 4 * u64::from(dims.y);
    let depth = (max_range / slice_bytes.max(1)).clamp(1, u64::from(dims.z)) as u32;
    (words, depth)
}

/// Dense: computes the coefficients and initialises `forward` at rest with the fixed flags.
/// Bricked: classifies nothing (the grid's bricks are classified when they become resident);
/// only the table, whose header tells the kernels how to classify from `volume`.
pub fn compute(
    ctx: &Context,
    volume: &VolumeImage,
    vol_dims: glam::UVec3,
    forward: &ForwardGrid,
    materials: &[Material],
) -> Result<TissueImage> {
    let plan = SumPlan::new(forward.geometry.dims, vol_dims);
    if forward.is_bricked() && plan.cell_voxels() > LAZY_MAX_CELL_VOXELS {
        // Classified whole now; the kernels read the index (tissue.glsl's given-index source).
        let slab_bytes = u64::from(ctx.info().max_storage_buffer_range);
        return classify_whole(ctx, volume, vol_dims, forward, materials, slab_bytes, SOURCE_INDEX);
    }
    if forward.is_bricked() {
        check_table(materials)?;
        let h = header(forward.geometry.dims, materials.len(), vol_dims, SOURCE_VOLUME, [volume.scale, volume.offset]);
        let table =
            ctx.upload_buffer("material table", &table_bytes(h, materials), vk::BufferUsageFlags::STORAGE_BUFFER)?;
        let index = index_image(ctx, glam::UVec3::ONE)?;
        ctx.upload_image(&index, &[0u8])?;
        return Ok(TissueImage {
            index,
            sampler: index_sampler(ctx)?,
            table,
            coefficients: coefficients_buffer(ctx, materials)?,
            materials: materials.to_vec(),
            unmatched: None,
            lazy: true,
        });
    }
    let slab_bytes = u64::from(ctx.info().max_storage_buffer_range);
    compute_in_slabs(ctx, volume, vol_dims, forward, materials, slab_bytes)
}

fn check_table(materials: &[Material]) -> Result<()> {
    if materials.is_empty() || materials.len() > MAX_TABLE {
        return Err(Error::input(
            "material",
            format!("{} materials: between 1 and {MAX_TABLE} fit the one-byte material index", materials.len()),
        ));
    }
    Ok(())
}

/// The whole grid classified, with the packed index buffer limited to `slab_bytes` (at least
/// one z-slice): larger grids are classified one z-slab at a time, each slab copied into the
/// index image. Dense: also initialises `forward` at rest with the fixed flags (what [`compute`]
/// does). Bricked: the classification alone (`forward` is not touched), as a read-back of a
/// lazily classified grid needs.
pub fn compute_in_slabs(
    ctx: &Context,
    volume: &VolumeImage,
    vol_dims: glam::UVec3,
    forward: &ForwardGrid,
    materials: &[Material],
    slab_bytes: u64,
) -> Result<TissueImage> {
    classify_whole(ctx, volume, vol_dims, forward, materials, slab_bytes, SOURCE_VOLUME)
}

/// [`compute_in_slabs`], with the table's header naming `source` for the bricked kernels
/// (`SOURCE_INDEX`: they read the index this writes).
fn classify_whole(
    ctx: &Context,
    volume: &VolumeImage,
    vol_dims: glam::UVec3,
    forward: &ForwardGrid,
    materials: &[Material],
    slab_bytes: u64,
    source: i32,
) -> Result<TissueImage> {
    let geometry = &forward.geometry;
    check_table(materials)?;
    let pipeline = ComputePipeline::new(
        ctx,
        "tissue coefficients",
        if forward.is_bricked() { &shaders::TISSUE_BRICKED_COMP } else { &shaders::TISSUE_COMP },
        std::mem::size_of::<Push>() as u32,
        &ctx.workgroup(),
    )?;
    let h = header(geometry.dims, materials.len(), vol_dims, source, [volume.scale, volume.offset]);
    let table =
        ctx.upload_buffer("material table", &table_bytes(h, materials), vk::BufferUsageFlags::STORAGE_BUFFER)?;
    let stats = Buffer::storage(ctx, "tissue stats", 16)?;
    let index = index_image(ctx, geometry.dims)?;
    let plan = SumPlan::new(geometry.dims, vol_dims);
    // Summed over several dispatches, a slab's partial sums (four bytes per element) must fit one
    // storage-buffer binding too.
    let (words, slab) =
        slab_plan(geometry.dims, if plan.dispatches > 1 { (slab_bytes / 4).max(1) } else { slab_bytes });
    let slab_elements = u64::from(words) * 4 * u64::from(geometry.dims.y) * u64::from(slab);
    let packed = Buffer::storage(ctx, "tissue packed index", slab_elements)?;
    let partial =
        Buffer::storage(ctx, "tissue partial sums", if plan.dispatches > 1 { slab_elements * 4 } else { 16 })?;
    let mut bound = vec![
        ("volume", Bound::SampledImage(&volume.image, &volume.sampler)),
        ("MaterialOut", Bound::StorageBuffer(&packed)),
        ("Materials", Bound::StorageBuffer(&table)),
        ("stats", Bound::StorageBuffer(&stats)),
        ("Partial", Bound::StorageBuffer(&partial)),
    ];
    if !forward.is_bricked() {
        bound.extend([
            ("forward_a", Bound::StorageImage(forward.image(0))),
            ("forward_b", Bound::StorageImage(forward.image(1))),
        ]);
    }
    let set = DescriptorSet::new(ctx, &pipeline, "tissue coefficients set", &bound)?;
    let rows = plan.rows_per_dispatch;
    let push_for = |z0: u32, depth: u32, d: u32| Push {
        grid: [geometry.dims.x as i32, geometry.dims.y as i32, geometry.dims.z as i32, materials.len() as i32],
        vol: [vol_dims.x as i32, vol_dims.y as i32, vol_dims.z as i32, 0],
        map: [volume.scale, volume.offset, 0.0, 0.0],
        slab: [z0 as i32, words as i32, depth as i32, 0],
        rows: [(d * rows) as i32, rows as i32, i32::from(d == 0), i32::from(d + 1 == plan.dispatches)],
    };
    ctx.submit("tissue coefficients", |rec| {
        rec.fill_buffer(&stats, 0);
        rec.bind_compute(&pipeline, &set);
        let mut z0 = 0;
        while z0 < geometry.dims.z {
            let depth = slab.min(geometry.dims.z - z0);
            for d in 0..plan.dispatches {
                rec.push(&pipeline, &push_for(z0, depth, d));
                rec.dispatch(groups_for(glam::UVec3::new(words, geometry.dims.y, depth), ctx.workgroup()));
            }
            rec.copy_buffer_to_image_slab(&packed, &index, z0, depth, words * 4);
            z0 += depth;
        }
        Ok(())
    })?;
    let sampler = index_sampler(ctx)?;
    let unmatched = ctx.read_buffer::<u32>(&stats)?[0];
    Ok(TissueImage {
        index,
        sampler,
        table,
        coefficients: coefficients_buffer(ctx, materials)?,
        materials: materials.to_vec(),
        unmatched: Some(unmatched),
        lazy: false,
    })
}

impl TissueImage {
    /// The coefficients per element, expanded from the index and the table. A lazily
    /// classified grid is classified whole for it (`tissue.comp`, on demand; `volume` is what
    /// the grid was classified from).
    pub fn read(&self, ctx: &Context, volume: &VolumeImage, forward: &ForwardGrid) -> Result<TissueCoefficients> {
        if self.lazy {
            let slab_bytes = u64::from(ctx.info().max_storage_buffer_range);
            return compute_in_slabs(ctx, volume, volume.dims, forward, &self.materials, slab_bytes)?.expand(ctx);
        }
        self.expand(ctx)
    }

    fn expand(&self, ctx: &Context) -> Result<TissueCoefficients> {
        let index: Vec<u8> = ctx.read_image(&self.index)?;
        let n = self.index.texel_count() as usize;
        let mut t = TissueCoefficients {
            coeff: Vec::with_capacity(n),
            material: Vec::with_capacity(n),
            fixed: Vec::with_capacity(n),
            unmatched: self.unmatched.unwrap_or(0) as usize,
        };
        for &m in &index[..n] {
            let mat = self.materials.get(m as usize).ok_or_else(|| {
                Error::Check(format!("material index {m} beyond the table of {}", self.materials.len()))
            })?;
            t.coeff.push(mat.coefficients());
            t.material.push(m as u32);
            t.fixed.push(mat.fixed);
        }
        Ok(t)
    }

    /// Uploads given per-element coefficients (tests and synthetic materials): the distinct
    /// (coefficients, fixed) pairs become the table, at most 256 of them.
    pub fn upload(ctx: &Context, geometry: &GridGeometry, tissue: &TissueCoefficients) -> Result<Self> {
        let mut materials: Vec<Material> = Vec::new();
        let mut index = Vec::with_capacity(tissue.coeff.len());
        for (c, &fixed) in tissue.coeff.iter().zip(&tissue.fixed) {
            let found = materials
                .iter()
                .position(|m| m.amin == c.amin && m.amax == c.amax && m.shear == c.shear && m.fixed == fixed);
            let i = match found {
                Some(i) => i,
                None => {
                    if materials.len() == MAX_TABLE {
                        return Err(Error::input(
                            "material",
                            format!("more than {MAX_TABLE} distinct materials do not fit the one-byte material index"),
                        ));
                    }
                    materials.push(Material {
                        name: format!("synthetic {}", materials.len()),
                        range: None,
                        amin: c.amin,
                        amax: c.amax,
                        shear: c.shear,
                        fixed,
                    });
                    materials.len() - 1
                }
            };
            index.push(i as u8);
        }
        let image = index_image(ctx, geometry.dims)?;
        ctx.upload_image(&image, &index)?;
        // A bricked grid over given coefficients takes its bricks' materials from this index.
        let h = header(geometry.dims, materials.len(), glam::UVec3::ONE, SOURCE_INDEX, [1.0, 0.0]);
        let table =
            ctx.upload_buffer("material table", &table_bytes(h, &materials), vk::BufferUsageFlags::STORAGE_BUFFER)?;
        Ok(Self {
            index: image,
            sampler: index_sampler(ctx)?,
            table,
            coefficients: coefficients_buffer(ctx, &materials)?,
            materials,
            unmatched: Some(tissue.unmatched as u32),
            lazy: false,
        })
    }

    /// The tissue bindings of a grid kernel (`tissue.glsl`): the index and the table, and for a
    /// bricked grid the volume it classifies from and the forward pool's material atlas.
    pub fn bound<'a>(&'a self, grid: &'a ForwardGrid, volume: &'a VolumeImage) -> Vec<Named<'a>> {
        let mut bound = self.sources(volume, grid.is_bricked());
        if let Some(atlas) = grid.material_atlas() {
            bound.push(("material_atlas", Bound::StorageImage(atlas)));
        }
        bound
    }

    /// [`Self::bound`] less the material atlas (which the forward grid adds itself).
    pub fn sources<'a>(&'a self, volume: &'a VolumeImage, bricked: bool) -> Vec<Named<'a>> {
        let mut bound = vec![
            ("material_index", Bound::SampledImage(&self.index, &self.sampler)),
            ("MaterialTable", Bound::StorageBuffer(&self.table)),
            ("MaterialCoefficients", Bound::UniformBuffer(&self.coefficients)),
        ];
        if bricked {
            bound.push(("tissue_volume", Bound::SampledImage(&volume.image, &volume.sampler)));
        }
        bound
    }

    /// GPU bytes: the index image, the table and the coefficients' uniform buffer.
    pub fn bytes(&self) -> u64 {
        self.index.byte_size() + self.table.size() + self.coefficients.size()
    }
}

/// At most this many materials fit [`MaterialNeighbours`]' four bits per element.
pub const PACKED_MATERIALS: usize = 16;

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct NeighboursPush {
    dims: [i32; 4],
}

/// Dense grids: each element's material and its six face neighbours' in one R32_UINT texel
/// (`material_neighbours.comp`; bits 0-3 the element's, then four bits per neighbour -x, +x, -y,
/// +y, -z, +z, the element's own where there is none), so that relaxation (`relax.comp`) and the
/// global ChainMail pass (`chainmail.comp`) read one texel where they read seven bytes of the
/// index (`tissue.glsl`, `materials_around`): on lavapipe those reads were about a third of a
/// relaxation pass (docs/PERFORMANCE.md, "Relaxation: an element's materials in one texel").
/// Four bits per material: a table of more than [`PACKED_MATERIALS`] keeps the index alone, and
/// this is a one-texel placeholder that no kernel reads. Four bytes per element (a 256³ grid:
/// 64 MiB) beside the forward grid's 48; like the index, not counted by `Engine::memory` or
/// the dense size that `Storage::Auto` weighs. CPU reference: `reference::tissue::neighbour_codes`.
pub struct MaterialNeighbours {
    pub image: Image,
    /// The codes are there (the table has at most [`PACKED_MATERIALS`] materials).
    pub packed: bool,
}

impl MaterialNeighbours {
    pub fn new(ctx: &Context, tissue: &TissueImage, dims: glam::UVec3) -> Result<Self> {
        let packed = tissue.materials.len() <= PACKED_MATERIALS && !tissue.lazy;
        let extent = if packed { dims } else { glam::UVec3::ONE };
        let image = Image::storage_3d(ctx, "material neighbours", extent.to_array(), vk::Format::R32_UINT)?;
        if !packed {
            ctx.submit("material neighbours: placeholder", |rec| {
                rec.clear_image_u32(&image, 0);
                Ok(())
            })?;
            return Ok(Self { image, packed });
        }
        let pipeline = ComputePipeline::new(
            ctx,
            "material neighbours",
            &shaders::MATERIAL_NEIGHBOURS_COMP,
            std::mem::size_of::<NeighboursPush>() as u32,
            &ctx.workgroup(),
        )?;
        let set = DescriptorSet::new(
            ctx,
            &pipeline,
            "material neighbours set",
            &[
                ("material_index", Bound::SampledImage(&tissue.index, &tissue.sampler)),
                ("material_neighbours", Bound::StorageImage(&image)),
            ],
        )?;
        let push = NeighboursPush { dims: [dims.x as i32, dims.y as i32, dims.z as i32, 0] };
        ctx.submit("material neighbours", |rec| {
            rec.bind_compute(&pipeline, &set);
            rec.push(&pipeline, &push);
            rec.dispatch(groups_for(dims, ctx.workgroup()));
            Ok(())
        })?;
        Ok(Self { image, packed })
    }

    /// The binding of the kernels that read it (`tissue.glsl`, `materials_around`).
    pub fn bound(&self) -> Named<'_> {
        ("material_neighbours", Bound::StorageImage(&self.image))
    }

    /// Specialization constant 3 (`PACKED_NEIGHBOURS`) of those kernels.
    pub fn spec(neighbours: Option<&Self>) -> u32 {
        u32::from(neighbours.is_some_and(|n| n.packed))
    }

    /// The codes, x fastest (tests); `None` for the placeholder.
    pub fn read(&self, ctx: &Context) -> Result<Option<Vec<u32>>> {
        if !self.packed {
            return Ok(None);
        }
        ctx.read_image::<u32>(&self.image).map(Some)
    }

    /// GPU bytes.
    pub fn bytes(&self) -> u64 {
        self.image.byte_size()
    }
}

/// The tissue bindings of a kernel that reads the packed materials on a dense grid
/// (`relax.comp`, `chainmail.comp`): `tissue` and, when dense, `neighbours` (required then; a
/// bricked grid's variants read the index or the atlas alone).
pub(crate) fn with_neighbours<'a>(
    grid: &ForwardGrid,
    tissue: &[Named<'a>],
    neighbours: Option<&'a MaterialNeighbours>,
) -> Result<Vec<Named<'a>>> {
    let mut with: Vec<Named<'a>> = tissue.iter().map(|(name, b)| (*name, b.reborrow())).collect();
    if !grid.is_bricked() {
        let n = neighbours.ok_or_else(|| Error::Check("a dense grid kernel needs the material neighbours".into()))?;
        with.push(n.bound());
    }
    Ok(with)
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::UVec3;

    /// The uniform block's words, worked by hand: each material's (amin, amax, shear, fixed) in
    /// table order, then zeros to the block's 256 entries, 4 KiB in all.
    #[test]
    fn coefficient_words_hold_each_material_then_zeros() {
        let soft = Material { name: "soft".into(), range: None, amin: 0.5, amax: 2.0, shear: 0.25, fixed: false };
        let bone = Material { name: "bone".into(), range: None, amin: 0.9, amax: 1.1, shear: 0.0625, fixed: true };
        let w = coefficient_words(&[soft, bone]);
        assert_eq!(w.len(), MAX_TABLE);
        assert_eq!(w[0], [0.5, 2.0, 0.25, 0.0]);
        assert_eq!(w[1], [0.9, 1.1, 0.0625, 1.0]);
        assert!(w[2..].iter().all(|e| *e == [0.0; 4]));
        assert_eq!(std::mem::size_of_val(w.as_slice()), 4096);
    }

    /// The plan covers every row of the largest cell and keeps each dispatch within the budget
    /// (or one row, when a row alone is over it); cells of a few voxels take one dispatch.
    #[test]
    fn sum_plans_bound_each_dispatch() {
        for (grid, vol) in [
            (UVec3::new(4, 2, 2), UVec3::new(256, 128, 128)),
            (UVec3::new(64, 64, 64), UVec3::new(256, 256, 108)),
            (UVec3::new(3, 5, 7), UVec3::new(2048, 1000, 999)),
            (UVec3::new(1, 1, 1), UVec3::new(4096, 64, 64)),
            (UVec3::new(100, 100, 100), UVec3::new(10, 20, 30)),
        ] {
            let p = SumPlan::new(grid, vol);
            let row = 4 * (u64::from(p.max_cell.x) + 1);
            assert!(p.iterations_per_dispatch() <= SUM_ITERATIONS.max(row), "{grid} over {vol}: {p:?}");
            assert!(u64::from(p.rows_per_dispatch) * u64::from(p.dispatches) >= u64::from(p.max_cell.y * p.max_cell.z));
            assert!(
                u64::from(p.rows_per_dispatch) * u64::from(p.dispatches - 1) < u64::from(p.max_cell.y * p.max_cell.z)
            );
        }
        // The Cranium CT (256 x 256 x 108) under a 64³ grid: cells of at most 4 x 4 x 3 voxels, one
        // dispatch, classified lazily when bricked.
        let demo = SumPlan::new(UVec3::splat(64), UVec3::new(256, 256, 108));
        assert_eq!((demo.max_cell, demo.dispatches), (UVec3::new(4, 4, 3), 1));
        assert!(demo.cell_voxels() <= LAZY_MAX_CELL_VOXELS);
        // A 24³ grid over it: cells of up to 12 x 12 x 5 voxels, over the lazy bound (docs/ARCHITECTURE.md).
        assert_eq!(SumPlan::new(UVec3::splat(24), UVec3::new(256, 256, 108)).cell_voxels(), 720);
        // One cell of 4096 x 64 x 64 voxels: a row (16 388 iterations) per dispatch.
        let wide = SumPlan::new(UVec3::ONE, UVec3::new(4096, 64, 64));
        assert_eq!((wide.rows_per_dispatch, wide.dispatches, wide.iterations_per_dispatch()), (1, 4096, 16_388));
    }
}
