//! Tissue coefficients on the GPU (`tissue.comp`): the volume box-filtered to the grid's
//! resolution, classified through the material list. CPU reference:
//! `reference::tissue::box_filter` followed by `TissueCoefficients::classify`.

use bytemuck::{Pod, Zeroable};

use super::{groups_for, LOCAL_SIZE};
use crate::error::{Error, Result};
use crate::grid::{ForwardGrid, GridGeometry, Material, TissueCoefficients};
use crate::shaders;
use crate::vk::{vk, Access, BindingKind, Bound, Buffer, ComputePipeline, Context, DescriptorSet, Image, Sampler};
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

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Push {
    grid: [i32; 4],
    vol: [i32; 4],
    /// x = scale, y = offset: a texel t means the intensity t * scale + offset.
    map: [f32; 4],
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

/// Rests in these accesses: sampled by compute (tissue, ray casting, picking) and fragment shaders.
pub const VOLUME_REST: [Access; 2] = [Access::ComputeSampled, Access::FragmentSampled];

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
            ctx.upload_image_for(&image, &texels, &VOLUME_REST)?;
            (65535.0, lo)
        } else {
            ctx.upload_image_for(&image, &volume.data, &VOLUME_REST)?;
            (1.0, 0.0)
        };
        let sampler = Sampler::new(ctx, "volume sampler (nearest)", false)?;
        let linear = Sampler::new(ctx, "volume sampler (linear)", true)?;
        Ok(Self { image, sampler, linear, scale, offset, dims: volume.dims })
    }
}

/// The per-element coefficients as an RGBA32F 3D image: (amin, amax, shear, material index).
pub struct TissueImage {
    pub image: Image,
    /// Elements whose mean matched no material (they took the last one).
    pub unmatched: u32,
}

/// Computes the coefficients and initialises `forward` at rest with the fixed flags.
pub fn compute(
    ctx: &Context,
    volume: &VolumeImage,
    vol_dims: glam::UVec3,
    forward: &ForwardGrid,
    materials: &[Material],
) -> Result<TissueImage> {
    let geometry = &forward.geometry;
    let pipeline = ComputePipeline::new(
        ctx,
        "tissue coefficients",
        shaders::TISSUE_COMP,
        &[
            BindingKind::SampledImage,
            BindingKind::StorageImage,
            BindingKind::StorageBuffer,
            BindingKind::StorageBuffer,
            BindingKind::StorageImage,
            BindingKind::StorageImage,
        ],
        std::mem::size_of::<Push>() as u32,
        &LOCAL_SIZE,
    )?;
    let table: Vec<MaterialEntry> = materials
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
        .collect();
    let table = ctx.upload_buffer("material table", &table, vk::BufferUsageFlags::STORAGE_BUFFER)?;
    let stats = Buffer::storage(ctx, "tissue stats", 16)?;
    let image =
        Image::storage_3d(ctx, "tissue coefficients", geometry.dims.to_array(), vk::Format::R32G32B32A32_SFLOAT)?;
    let set = DescriptorSet::new(
        ctx,
        &pipeline,
        "tissue coefficients set",
        &[
            Bound::SampledImage(&volume.image, &volume.sampler),
            Bound::StorageImage(&image),
            Bound::StorageBuffer(&table),
            Bound::StorageBuffer(&stats),
            Bound::StorageImage(forward.image(0)),
            Bound::StorageImage(forward.image(1)),
        ],
    )?;
    let push = Push {
        grid: [geometry.dims.x as i32, geometry.dims.y as i32, geometry.dims.z as i32, materials.len() as i32],
        vol: [vol_dims.x as i32, vol_dims.y as i32, vol_dims.z as i32, 0],
        map: [volume.scale, volume.offset, 0.0, 0.0],
    };
    ctx.submit("tissue coefficients", |rec| {
        rec.buffer_barrier(&stats, &[Access::Nothing], &[Access::TransferWrite]);
        rec.fill_buffer(&stats, 0);
        rec.barrier(&[
            crate::vk::Barrier::Buffer {
                buffer: &stats,
                from: &[Access::TransferWrite],
                to: &[Access::ComputeReadWrite],
            },
            crate::vk::Barrier::Buffer { buffer: &table, from: &[Access::TransferWrite], to: &[Access::ComputeRead] },
            crate::vk::Barrier::Image { image: &image, from: &[Access::Nothing], to: &[Access::ComputeWrite] },
            crate::vk::Barrier::Image {
                image: forward.image(0),
                from: &[Access::ComputeWrite],
                to: &[Access::ComputeWrite],
            },
            crate::vk::Barrier::Image {
                image: forward.image(1),
                from: &[Access::ComputeWrite],
                to: &[Access::ComputeWrite],
            },
        ]);
        rec.bind_compute(&pipeline, &set);
        rec.push(&pipeline, &push);
        rec.dispatch(groups_for(geometry.dims));
        Ok(())
    })?;
    let unmatched = ctx.read_buffer::<u32>(&stats, Access::ComputeWrite)?[0];
    Ok(TissueImage { image, unmatched })
}

impl TissueImage {
    pub fn read(&self, ctx: &Context, materials: &[Material]) -> Result<TissueCoefficients> {
        let texels: Vec<[f32; 4]> = ctx.read_image(&self.image, Access::ComputeWrite)?;
        let mut t = TissueCoefficients::from_texels(&texels, materials);
        t.unmatched = self.unmatched as usize;
        Ok(t)
    }

    /// Replaces the coefficients (for tests and synthetic materials).
    pub fn upload(ctx: &Context, geometry: &GridGeometry, tissue: &TissueCoefficients) -> Result<Self> {
        let image =
            Image::storage_3d(ctx, "tissue coefficients", geometry.dims.to_array(), vk::Format::R32G32B32A32_SFLOAT)?;
        ctx.upload_image(&image, &tissue.texels(), Access::ComputeWrite)?;
        Ok(Self { image, unmatched: tissue.unmatched as u32 })
    }

    pub fn bytes(&self) -> u64 {
        self.image.byte_size()
    }
}
