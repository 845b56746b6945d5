//! The forward deformation grid on the GPU: two RGBA32F 3D storage images for ping-pong.
//!
//! Between submissions both images rest in `Access::ComputeWrite` (layout GENERAL), and they
//! agree texel for texel; a ChainMail deformation keeps that true (see stages::chainmail).

use crate::error::Result;
use crate::grid::{DisplacementField, GridGeometry};
use crate::vk::{vk, Access, Context, Image};

pub const FORMAT: vk::Format = vk::Format::R32G32B32A32_SFLOAT;

pub struct ForwardGrid {
    pub geometry: GridGeometry,
    images: [Image; 2],
    /// Each element's displacement when the current ChainMail deformation began, written the
    /// first time it moves in that deformation (ChainMail's conflict rule measures from it).
    start: Image,
    current: usize,
}

impl ForwardGrid {
    /// Both images at rest: zero displacement, no flags.
    pub fn new(ctx: &Context, geometry: GridGeometry) -> Result<Self> {
        let e = geometry.dims.to_array();
        let images = [
            Image::storage_3d(ctx, "forward grid A", e, FORMAT)?,
            Image::storage_3d(ctx, "forward grid B", e, FORMAT)?,
        ];
        let start = Image::storage_3d(ctx, "forward grid deformation start", e, FORMAT)?;
        ctx.submit("clear forward grid", |rec| {
            for img in images.iter().chain([&start]) {
                rec.image_barrier(img, &[Access::Nothing], &[Access::TransferWrite]);
                rec.clear_image(img, [0.0; 4]);
                rec.image_barrier(img, &[Access::TransferWrite], &[Access::ComputeWrite]);
            }
            Ok(())
        })?;
        Ok(Self { geometry, images, start, current: 0 })
    }

    /// The image holding the latest state.
    pub fn current(&self) -> &Image {
        &self.images[self.current]
    }

    /// The other ping-pong image.
    pub fn other(&self) -> &Image {
        &self.images[1 - self.current]
    }

    pub fn images(&self) -> (&Image, &Image) {
        (&self.images[0], &self.images[1])
    }

    /// Index (0 = A, 1 = B) of the image holding the latest state.
    pub fn current_index(&self) -> usize {
        self.current
    }

    pub fn image(&self, index: usize) -> &Image {
        &self.images[index]
    }

    /// The deformation-start image (see the field).
    pub fn start(&self) -> &Image {
        &self.start
    }

    /// Records that the image `index` now holds the latest state.
    pub fn set_current(&mut self, index: usize) {
        self.current = index;
    }

    /// Replaces both images' contents (e.g. a saved state).
    pub fn upload(&self, ctx: &Context, field: &DisplacementField) -> Result<()> {
        for img in &self.images {
            ctx.upload_image(img, &field.texels, Access::ComputeWrite)?;
        }
        Ok(())
    }

    pub fn read(&self, ctx: &Context) -> Result<DisplacementField> {
        let texels: Vec<[f32; 4]> = ctx.read_image(self.current(), Access::ComputeWrite)?;
        Ok(DisplacementField::from_texels(self.geometry, texels))
    }

    /// Bytes of GPU memory the three images take.
    pub fn bytes(&self) -> u64 {
        self.images.iter().map(|i| i.byte_size()).sum::<u64>() + self.start.byte_size()
    }
}
