//! The pre-integration table (`preintegrate.comp`), rebuilt when the TF or the slab changes.
//! CPU reference: `reference::preintegrate`.

use super::*;

impl Renderer {
    /// Rebuilds the pre-integration table when the TF or the slab changed. Returns its GPU ms
    /// (0 when it was current).
    pub fn ensure_table(&mut self, ctx: &Context, slab: f32) -> Result<f64> {
        if self.built_for.as_ref().map(|(tf, s)| tf == &self.tf && *s == slab).unwrap_or(false) {
            return Ok(0.0);
        }
        let table = self.tf.table(TF_TABLE);
        let push = PreintPush {
            sizes: [PREINT_TABLE as i32, TF_TABLE as i32, crate::reference::preintegrate::STEPS as i32, 0],
            params: [slab, OPACITY_UNIT_LENGTH, 0.0, 0.0],
        };
        ctx.submit("pre-integration table", |rec| {
            rec.reset_queries(&self.timestamps, 0, 2);
            rec.write_timestamp(&self.timestamps, 0);
            rec.begin_label("pre-integration table");
            rec.update_buffer(&self.tf_buffer, 0, bytemuck::cast_slice(&table));
            rec.bind_compute(&self.preint_pipeline, &self.preint_set);
            rec.push(&self.preint_pipeline, &push);
            let g = (PREINT_TABLE as u32).div_ceil(8);
            rec.dispatch([g, g, 1]);
            rec.end_label();
            rec.write_timestamp(&self.timestamps, 1);
            Ok(())
        })?;
        self.built_for = Some((self.tf.clone(), slab));
        let t = self.timestamps.ticks(2)?;
        Ok(TimestampPool::ms_between(&t, 0, 1, ctx.info().timestamp_period_ns))
    }

    /// The pre-integration table as the GPU built it (for tests).
    pub fn read_table(&self, ctx: &Context) -> Result<Vec<[f32; 4]>> {
        ctx.read_image(&self.preint)
    }
}
