//! The deformed volume resampled on the volume's own grid, for export (`resample.comp`).

use super::*;

impl Renderer {
    /// The deformed volume resampled on the volume's own grid (voxel centres), with the inverse
    /// grid interpolated in the shader; for export.
    pub fn resample(&mut self, ctx: &Context, volume: &VolumeImage, inverse: &InverseGrid) -> Result<Vec<f32>> {
        let s = RenderSettings {
            width: 1,
            height: 1,
            slab: 1.0 / 256.0,
            illumination: false,
            mode: RenderMode::Raycast,
            inverse_filter: InverseFilter::Manual,
            deform: true,
            skip: false,
        };
        self.ensure_table(ctx, s.slab)?;
        let box_extent = inverse.geometry.model_box.extent;
        let view = crate::render::Camera::default().view(box_extent, 1, 1);
        let params = self.params(volume, inverse, &view, &s, [0.0; 4]);
        let out = Image::new(
            ctx,
            "deformed volume",
            Dim::D3,
            volume.dims.to_array(),
            vk::Format::R32_SFLOAT,
            vk::ImageUsageFlags::STORAGE | vk::ImageUsageFlags::TRANSFER_SRC,
        )?;
        // An export, not a frame: its output image is new each time, so no cache.
        let bound = render_bindings(
            shared_bindings(&self.params, volume, inverse, &self.linear, &self.preint),
            &[("deformed", Bound::StorageImage(&out))],
            inverse,
        );
        let set = DescriptorSet::new(ctx, &self.resample, "resample set", &bound)?;
        let (params_buf, pipeline) = (&self.params, &self.resample);
        ctx.submit("resample deformed volume", |rec| {
            rec.begin_label("resample deformed volume");
            rec.update_buffer(params_buf, 0, bytemuck::bytes_of(&params));
            rec.bind_compute(pipeline, &set);
            rec.dispatch(crate::stages::groups_for(volume.dims, [4, 4, 4])); // resample.comp: 4x4x4
            rec.end_label();
            Ok(())
        })?;
        ctx.read_image(&out)
    }
}
