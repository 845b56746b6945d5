//! The drag's collision pick (`pick.comp`): the first visible sample along a pixel's ray through
//! the deformed volume. CPU reference: `reference::raymarch::pick`.

use super::*;

#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub(super) struct PickResult {
    hit: u32,
    t: f32,
    _pad: [f32; 2],
    deformed: [f32; 4],
    rest: [f32; 4],
}

impl Renderer {
    /// The collision pick at `pixel`: the first sample along its ray through the deformed
    /// volume with TF opacity above zero, marching at `step`. Returns the hit and GPU ms.
    pub fn pick(
        &mut self,
        ctx: &Context,
        volume: &VolumeImage,
        inverse: &InverseGrid,
        view: &View,
        s: &RenderSettings,
        pixel: Vec2,
        step: f32,
    ) -> Result<(Option<PickHit>, f64)> {
        self.ensure_table(ctx, s.slab)?;
        let params = self.params(volume, inverse, view, s, [pixel.x, pixel.y, step, 0.0]);
        let bound = render_bindings(
            shared_bindings(&self.params, volume, inverse, &self.linear, &self.preint),
            &[("Tf", Bound::StorageBuffer(&self.tf_buffer)), ("result", Bound::StorageBuffer(&self.pick_result))],
            inverse,
        );
        let set = self.pick_sets.compute(ctx, &self.pick, "pick set", &bound)?;
        let (params_buf, pipeline, ts, result, readback) =
            (&self.params, &self.pick, &self.timestamps, &self.pick_result, &self.pick_readback);
        ctx.submit("stage 1: collision pick", |rec| {
            rec.reset_queries(ts, 0, 2);
            rec.begin_label("stage 1: manipulation (collision pick)");
            rec.update_buffer(params_buf, 0, bytemuck::bytes_of(&params));
            // Declared ahead, so that the barriers come before the first stamp, not in the timed
            // region (the dispatch declares the same, and needs none then).
            rec.uses_of(&set);
            rec.write_timestamp(ts, 0);
            rec.bind_compute(pipeline, &set);
            rec.dispatch([1, 1, 1]);
            // Declared before the stamp, so that the dispatch is waited for first.
            rec.use_buffer(result, &[Access::TransferRead]);
            rec.write_timestamp(ts, 1);
            rec.copy_buffer(result, readback, 0, 0, result.size());
            rec.use_buffer(readback, &[Access::HostRead]);
            rec.end_label();
            Ok(())
        })?;
        let r: Vec<PickResult> = self.pick_readback.read()?;
        let t = self.timestamps.ticks(2)?;
        let ms = TimestampPool::ms_between(&t, 0, 1, ctx.info().timestamp_period_ns);
        let r = r[0];
        let hit = (r.hit == 1).then(|| PickHit {
            t: r.t,
            deformed: Vec3::new(r.deformed[0], r.deformed[1], r.deformed[2]),
            rest: Vec3::new(r.rest[0], r.rest[1], r.rest[2]),
        });
        Ok((hit, ms))
    }
}
