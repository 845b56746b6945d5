//! The inverse deformation grid on the GPU: one RGBA32F 3D image, per element the inverse
//! displacement `u(y) = x - y` (model units) and, in `w`, the final residual of its inversion in
//! units of the forward grid's smallest spacing. It rests in `Access::ComputeWrite`.

use crate::error::Result;
use crate::grid::{DisplacementField, GridGeometry};
use crate::vk::{Access, Context, Image};

pub struct InverseGrid {
    pub geometry: GridGeometry,
    pub image: Image,
}

impl InverseGrid {
    pub fn new(ctx: &Context, geometry: GridGeometry) -> Result<Self> {
        let image = Image::storage_3d(ctx, "inverse grid", geometry.dims.to_array(), super::forward::FORMAT)?;
        ctx.submit("clear inverse grid", |rec| {
            rec.image_barrier(&image, &[Access::Nothing], &[Access::TransferWrite]);
            rec.clear_image(&image, [0.0; 4]);
            rec.image_barrier(&image, &[Access::TransferWrite], &[Access::ComputeWrite]);
            Ok(())
        })?;
        Ok(Self { geometry, image })
    }

    pub fn read(&self, ctx: &Context) -> Result<DisplacementField> {
        let texels: Vec<[f32; 4]> = ctx.read_image(&self.image, Access::ComputeWrite)?;
        Ok(DisplacementField::from_texels(self.geometry, texels))
    }

    pub fn bytes(&self) -> u64 {
        self.image.byte_size()
    }
}
