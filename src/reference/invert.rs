//! Inversion of the forward grid on the CPU, as `invert.comp` runs it.
//!
//! For each inverse-grid element at rest position `y`, find `x` with `x + d(x) = y`. The
//! iteration works on the inverse displacement `u = x - y` (small numbers, so its precision does
//! not depend on where in the box `y` lies):
//!
//! - fixed point (the paper's): `u <- u - w * F(u)` with `F(u) = u + d(y + u)`; `w = 1` is
//!   `x <- y - d(x)`, other `w` is damping;
//! - Newton: `u <- u - J^-1 F(u)` with `J = I + grad d`, falling back to the damped step where
//!   `J` is (nearly) singular, halving the step (up to 4 times) while the residual does not
//!   shrink, and then taking a half fixed-point step.
//!
//! It stops after `iterations` steps or when `|F(u)| <= tol` (units of the forward grid's
//! smallest spacing). Output texel: `(u, residual)`.

use glam::{IVec3, Vec3};
use serde::{Deserialize, Serialize};

use super::sample::trilinear;
use crate::grid::{DisplacementField, GridGeometry};

#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InvertMethod {
    /// The paper's iteration `x <- y - d(x)`, optionally damped. Converges where d's
    /// Lipschitz constant is below 1 (rotations under 60 degrees, moderate shear).
    FixedPoint,
    /// Newton's method with backtracking (the default): converges where the forward map is
    /// locally invertible, in a few iterations.
    #[default]
    Newton,
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct InvertSettings {
    pub iterations: u32,
    /// Residual tolerance in units of the forward grid's smallest spacing.
    pub tol_h: f32,
    /// Step factor of the fixed-point iteration (1 = undamped).
    pub damping: f32,
    pub method: InvertMethod,
    /// Start from the previous inverse instead of `x = y`.
    pub warm_start: bool,
    /// The inverse grid is stored in half precision: u is rounded to f16 (nearest even) and its
    /// residual evaluated again at the rounded u; the residual is rounded too (the statistics
    /// are of the stored values).
    pub half: bool,
}

impl Default for InvertSettings {
    fn default() -> Self {
        Self { iterations: 64, tol_h: 1e-5, damping: 1.0, method: InvertMethod::Newton, warm_start: false, half: false }
    }
}

/// Residual histogram with log-spaced bins taken straight from the float's bits, so the GPU
/// and CPU bin every value identically: bin `b` covers one quarter of an octave, from
/// `2^-34` (about 6e-11 h) to `2^10` (1024 h). Zero and smaller values go to bin 0; larger and
/// non-finite ones to the last bin.
pub const HIST_BINS: usize = 176;
/// Biased exponent of the lowest bin (2^-34).
const HIST_EXP_LO: u32 = 127 - 34;

pub fn hist_bin(r: f32) -> usize {
    if !r.is_finite() {
        return HIST_BINS - 1;
    }
    let key = (r.max(0.0).to_bits() >> 21) as i64 - (HIST_EXP_LO as i64) * 4;
    key.clamp(0, HIST_BINS as i64 - 1) as usize
}

/// Upper edge of bin `b`, in units of h.
pub fn hist_upper_edge(b: usize) -> f64 {
    f32::from_bits(((b as u32 + HIST_EXP_LO * 4 + 1) << 21).min(0x7f7f_ffff)) as f64
}

/// The `p`-quantile (0..1) from a histogram, as the upper edge of the bin that reaches it: an
/// upper bound, accurate to one bin (at most 25 % above the true value).
pub fn hist_quantile(hist: &[u32], p: f64) -> f64 {
    let total: u64 = hist.iter().map(|&c| c as u64).sum();
    if total == 0 {
        return 0.0;
    }
    let need = (p * total as f64).ceil().max(1.0) as u64;
    let mut acc = 0u64;
    for (b, &c) in hist.iter().enumerate() {
        acc += c as u64;
        if acc >= need {
            return hist_upper_edge(b);
        }
    }
    hist_upper_edge(hist.len() - 1)
}

/// Accuracy of one inversion.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct InverseStats {
    /// Elements of the inverse grid.
    pub elements: u32,
    /// Elements the inversion evaluated: all of them on a dense grid, those of resident
    /// inverse bricks on a bricked one. Every figure below is over these alone: an element of
    /// a brick that is not resident is not counted as an exact residual.
    pub evaluated: u32,
    pub max_residual_h: f32,
    pub mean_residual_h: f64,
    /// Quantiles from the histogram (upper bin edges, see `hist_quantile`).
    pub p50_residual_h: f64,
    pub p99_residual_h: f64,
    /// Elements whose residual stayed above the tolerance (or is not finite).
    pub not_converged: u32,
    pub non_finite: u32,
    /// Most iterations any element used, and the total.
    pub iterations_max: u32,
    pub iterations_total: u64,
    #[serde(skip)]
    pub histogram: Vec<u32>,
}

impl InverseStats {
    pub fn from_residuals(residuals: &[f32], iterations: &[u32], tol_h: f32) -> Self {
        let mut hist = vec![0u32; HIST_BINS];
        let n = residuals.len() as u32;
        let mut s = InverseStats { elements: n, evaluated: n, ..Default::default() };
        let mut sum = 0.0f64;
        for (&r, &it) in residuals.iter().zip(iterations) {
            hist[hist_bin(r)] += 1;
            if !r.is_finite() {
                s.non_finite += 1;
                s.not_converged += 1;
                continue;
            }
            if r > tol_h {
                s.not_converged += 1;
            }
            s.max_residual_h = s.max_residual_h.max(r);
            sum += r as f64;
            s.iterations_max = s.iterations_max.max(it);
            s.iterations_total += it as u64;
        }
        s.mean_residual_h = if residuals.is_empty() { 0.0 } else { sum / residuals.len() as f64 };
        s.p50_residual_h = hist_quantile(&hist, 0.5);
        s.p99_residual_h = hist_quantile(&hist, 0.99);
        s.histogram = hist;
        s
    }
}

/// Position of inverse element `j` in the forward grid's texel-index space, as an integer base
/// and a fraction in [0, 1): `(j + 0.5) * n_f / n_i - 0.5`.
#[inline]
pub fn inverse_to_forward_index(j: u32, n_inv: u32, n_fwd: u32) -> (i32, f32) {
    let ratio = n_fwd as f32 / n_inv as f32;
    let q = (j as f32 + 0.5) * ratio - 0.5;
    let base = q.floor();
    (base as i32, q - base)
}

/// Solves `(I + grad) x = f` by cofactors, in the same order of operations as `invert.comp`
/// (so GPU and CPU iterate bit for bit); `None` where the determinant is below 1e-6 or not finite.
pub fn newton_step(grad: &glam::Mat3, f: Vec3) -> Option<Vec3> {
    // a[r][c] = d(x + d(x))_r / dx_c; glam's columns hold d/dx_c.
    let a = |r: usize, c: usize| grad.col(c)[r] + if r == c { 1.0 } else { 0.0 };
    let (a00, a01, a02) = (a(0, 0), a(0, 1), a(0, 2));
    let (a10, a11, a12) = (a(1, 0), a(1, 1), a(1, 2));
    let (a20, a21, a22) = (a(2, 0), a(2, 1), a(2, 2));
    let c00 = a11 * a22 - a12 * a21;
    let c01 = a12 * a20 - a10 * a22;
    let c02 = a10 * a21 - a11 * a20;
    let c10 = a02 * a21 - a01 * a22;
    let c11 = a00 * a22 - a02 * a20;
    let c12 = a01 * a20 - a00 * a21;
    let c20 = a01 * a12 - a02 * a11;
    let c21 = a02 * a10 - a00 * a12;
    let c22 = a00 * a11 - a01 * a10;
    let det = a00 * c00 + a01 * c01 + a02 * c02;
    if !(det.abs() > 1e-6) || !det.is_finite() {
        return None;
    }
    let inv = 1.0 / det;
    Some(Vec3::new(
        (c00 * f.x + c10 * f.y + c20 * f.z) * inv,
        (c01 * f.x + c11 * f.y + c21 * f.z) * inv,
        (c02 * f.x + c12 * f.y + c22 * f.z) * inv,
    ))
}

/// `x` rounded to the nearest half-precision value (ties to even), as the GPU stores it.
pub fn round_f16(x: f32) -> f32 {
    half::f16::from_f32(x).to_f32()
}

/// Inverts one element; returns `(u, residual in h, iterations)`.
pub fn invert_element(
    forward: &DisplacementField,
    base: IVec3,
    frac: Vec3,
    u0: Vec3,
    s: &InvertSettings,
) -> (Vec3, f32, u32) {
    let h = forward.geometry.spacing();
    // Reciprocals, multiplied: the same arithmetic as the shader (see sample.glsl).
    let inv_h = Vec3::ONE / h;
    let inv_h_min = 1.0 / h.min_element();
    let mut u = u0;
    let eval = |u: Vec3| {
        let q = frac + u * inv_h;
        let (d, j) = trilinear(forward, base, q);
        let f = u + d;
        let len = (f.x * f.x + f.y * f.y + f.z * f.z).sqrt();
        (f, len * inv_h_min, j)
    };
    let (mut f, mut r, mut jac) = eval(u);
    let mut k = 0;
    while !(r <= s.tol_h) && k < s.iterations && r.is_finite() {
        let newton = s.method == InvertMethod::Newton;
        let mut step = f * s.damping;
        if newton {
            if let Some(d) = newton_step(&jac, f) {
                step = d;
            }
        }
        let mut un = u - step;
        let (mut fn_, mut rn, mut jn) = eval(un);
        k += 1;
        // Newton backtracks: halve the step while the residual does not shrink (at most 4 times),
        // then falls back to a half fixed-point step (kinks of the trilinear map defeat Newton).
        let mut halvings = 0;
        while newton && !(rn < r) && halvings < 5 && k < s.iterations {
            step = if halvings < 4 { step * 0.5 } else { f * 0.5 };
            un = u - step;
            (fn_, rn, jn) = eval(un);
            k += 1;
            halvings += 1;
        }
        u = un;
        (f, r, jac) = (fn_, rn, jn);
    }
    if s.half {
        u = Vec3::new(round_f16(u.x), round_f16(u.y), round_f16(u.z));
        (_, r, _) = eval(u);
        r = round_f16(r);
    }
    (u, r, k)
}

/// Inverts `forward` onto a grid of `inverse` geometry (same model box). `previous` is last
/// frame's inverse, used when warm-starting.
pub fn invert(
    forward: &DisplacementField,
    inverse: GridGeometry,
    previous: Option<&DisplacementField>,
    s: &InvertSettings,
) -> (DisplacementField, InverseStats) {
    let nf = forward.geometry.dims;
    let ni = inverse.dims;
    let mut out = DisplacementField::at_rest(inverse);
    let mut residuals = Vec::with_capacity(inverse.len());
    let mut iterations = Vec::with_capacity(inverse.len());
    for idx in 0..inverse.len() {
        let j = inverse.coord(idx);
        let (bx, fx) = inverse_to_forward_index(j.x, ni.x, nf.x);
        let (by, fy) = inverse_to_forward_index(j.y, ni.y, nf.y);
        let (bz, fz) = inverse_to_forward_index(j.z, ni.z, nf.z);
        let u0 = match (s.warm_start, previous) {
            (true, Some(p)) => p.displacement(idx),
            _ => Vec3::ZERO,
        };
        let (u, r, k) = invert_element(forward, IVec3::new(bx, by, bz), Vec3::new(fx, fy, fz), u0, s);
        out.texels[idx] = [u.x, u.y, u.z, r];
        residuals.push(r);
        iterations.push(k);
    }
    let stats = InverseStats::from_residuals(&residuals, &iterations, s.tol_h);
    (out, stats)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bins_are_quarter_octaves_from_the_bits() {
        assert_eq!(hist_bin(0.0), 0);
        assert_eq!(hist_bin(1e-20), 0);
        assert_eq!(hist_bin(f32::NAN), HIST_BINS - 1);
        assert_eq!(hist_bin(1e9), HIST_BINS - 1);
        let b = hist_bin(1.0);
        assert_eq!(b, 34 * 4);
        assert_eq!(hist_upper_edge(b), 1.25);
        assert_eq!(hist_bin(1.2499999), b);
        assert_eq!(hist_bin(1.25), b + 1);
        let hist: Vec<u32> = (0..HIST_BINS).map(|i| u32::from(i == b)).collect();
        assert_eq!(hist_quantile(&hist, 0.99), 1.25);
    }
}
