//! Verification: the CPU references beside the GPU, frame by frame (`verify`), and the
//! differences between the two.

use super::*;

pub(super) struct CpuMirror {
    pub(super) field: DisplacementField,
    pub(super) inverse: DisplacementField,
    pub(super) coeff: TissueCoefficients,
    pub(super) pass_counter: u32,
    /// Also run the global rule beside a block-scheduled ChainMail (benchmarks).
    pub(super) time_global_rule: bool,
    /// The last frame's global-rule run, when `time_global_rule`.
    pub(super) global_rule: Option<GlobalRuleTiming>,
}

impl CpuMirror {
    /// The CPU references' relaxation and inversion of this frame (its ChainMail ran before,
    /// taking `cpu_chainmail` passes and ms), and their largest differences from the GPU's grids.
    pub(super) fn verify_frame(
        &mut self,
        ctx: &Context,
        (forward_grid, inverse_grid): (&ForwardGrid, &InverseGrid),
        p: &crate::scene::PipelineSpec,
        (relax_initial, relax_passes, relax_settings): (Region, u32, &RelaxSettings),
        invert_settings: &InvertSettings,
        cpu_chainmail: Option<(u32, f64)>,
    ) -> Result<Verification> {
        let t0 = std::time::Instant::now();
        let cpu_relax = if relax_passes > 0 && !relax_initial.is_empty() {
            reference::relax::relax(&mut self.field, &self.coeff.coeff, relax_initial, relax_settings, relax_passes)
        } else {
            PassReport::default()
        };
        let cpu_relax_ms = t0.elapsed().as_secs_f64() * 1e3;
        let t1 = std::time::Instant::now();
        let (inverse, cpu_inverse) =
            reference::invert::invert(&self.field, inverse_grid.geometry, Some(&self.inverse), invert_settings);
        let cpu_invert_ms = t1.elapsed().as_secs_f64() * 1e3;
        self.inverse = inverse;
        let gpu_forward = forward_grid.read(ctx)?;
        let gpu_inverse = inverse_grid.read(ctx)?;
        let (cpu_chainmail_passes, cpu_chainmail_ms) = cpu_chainmail.unwrap_or((0, 0.0));
        let tol = p.invert_tol;
        let h = forward_grid.geometry.spacing().min_element() as f64;
        let (mut inv_diff, mut res_diff, mut mismatch) = (0.0f64, 0.0f64, 0u32);
        for (a, b) in gpu_inverse.texels.iter().zip(&self.inverse.texels) {
            let (ca, cb) = (a[3] <= tol, b[3] <= tol);
            if ca && cb {
                let d = (0..3).map(|c| (a[c] as f64 - b[c] as f64).abs()).fold(0.0, f64::max);
                inv_diff = inv_diff.max(d / h);
                res_diff = res_diff.max((a[3] as f64 - b[3] as f64).abs());
            } else if ca != cb {
                mismatch += 1;
            }
        }
        Ok(Verification {
            forward_max_diff_h: max_diff_h(&gpu_forward, &self.field),
            inverse_max_diff_h: inv_diff,
            residual_max_diff_h: res_diff,
            inverse_converged_mismatch: mismatch,
            cpu_chainmail_passes,
            cpu_relax_passes: cpu_relax.passes,
            cpu_relax,
            cpu_inverse,
            cpu_chainmail_ms,
            cpu_relax_ms,
            cpu_invert_ms,
            cpu_global_rule: self.global_rule.take(),
        })
    }

    pub(super) fn new(geometry: GridGeometry, inverse: GridGeometry, coeff: TissueCoefficients) -> Self {
        let mut field = DisplacementField::at_rest(geometry);
        field.set_fixed(&coeff.fixed);
        Self {
            field,
            inverse: DisplacementField::at_rest(inverse),
            coeff,
            pass_counter: 1,
            time_global_rule: false,
            global_rule: None,
        }
    }
}

/// Largest per-component displacement difference in units of the smallest rest spacing.
pub fn max_diff_h(a: &DisplacementField, b: &DisplacementField) -> f64 {
    max_diff_h_with(a, b, a.geometry.spacing().min_element())
}

/// Largest per-component displacement difference in units of `h`.
pub fn max_diff_h_with(a: &DisplacementField, b: &DisplacementField, h: f32) -> f64 {
    a.texels
        .iter()
        .zip(&b.texels)
        .map(|(x, y)| (0..3).map(|c| (x[c] as f64 - y[c] as f64).abs()).fold(0.0, f64::max))
        .fold(0.0, f64::max)
        / h as f64
}
