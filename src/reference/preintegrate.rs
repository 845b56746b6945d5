//! The pre-integration table on the CPU (the twin of `preintegrate.comp`).
//!
//! Entry `(i, j)` (i = front, j = back) holds the premultiplied colour and opacity of a slab of
//! thickness `slab` (model units) through which the normalised scalar runs linearly from
//! `i / (n - 1)` to `j / (n - 1)`. The optical TF is sampled from its 1D table; its opacity is per
//! `OPACITY_UNIT_LENGTH` and becomes the extinction `-ln(1 - alpha) / OPACITY_UNIT_LENGTH`.

use crate::volume::transfer::OPACITY_UNIT_LENGTH;

/// Integration steps per table entry.
pub const STEPS: u32 = 32;

/// Linear lookup in a 1D table over [0, 1] (entry `i` at `i / (n - 1)`).
pub fn tf_lookup(table: &[[f32; 4]], s: f32) -> [f32; 4] {
    let n = table.len();
    let q = s.clamp(0.0, 1.0) * (n - 1) as f32;
    let i = (q.floor() as usize).min(n - 2);
    let f = q - i as f32;
    let mut out = [0.0; 4];
    for c in 0..4 {
        out[c] = table[i][c] + (table[i + 1][c] - table[i][c]) * f;
    }
    out
}

/// Extinction per model unit of an opacity given per `OPACITY_UNIT_LENGTH`.
pub fn extinction(alpha: f32) -> f32 {
    -(1.0 - alpha.min(0.9999)).ln() / OPACITY_UNIT_LENGTH
}

/// One entry: the slab from normalised scalar `sf` (front) to `sb` (back).
pub fn segment(tf_table: &[[f32; 4]], sf: f32, sb: f32, slab: f32) -> [f32; 4] {
    let mut c = [0.0f32; 3];
    let mut a = 0.0f32;
    let mut transmit = 1.0f32;
    let dt = slab / STEPS as f32;
    for k in 0..STEPS {
        let t = (k as f32 + 0.5) / STEPS as f32;
        let s = sf + (sb - sf) * t;
        let v = tf_lookup(tf_table, s);
        let alpha = 1.0 - (-extinction(v[3]) * dt).exp();
        let w = transmit * alpha;
        for i in 0..3 {
            c[i] += w * v[i];
        }
        a += w;
        transmit *= 1.0 - alpha;
    }
    [c[0], c[1], c[2], a]
}

/// The whole `n` x `n` table, row `j` (back scalar) after row `j - 1`.
pub fn table(tf_table: &[[f32; 4]], n: usize, slab: f32) -> Vec<[f32; 4]> {
    let mut out = Vec::with_capacity(n * n);
    for j in 0..n {
        for i in 0..n {
            out.push(segment(tf_table, i as f32 / (n - 1) as f32, j as f32 / (n - 1) as f32, slab));
        }
    }
    out
}

/// Bilinear lookup in the table at normalised front and back scalars, as a linear sampler at
/// `((s * (n - 1) + 0.5) / n)` computes it.
pub fn lookup(table: &[[f32; 4]], n: usize, sf: f32, sb: f32) -> [f32; 4] {
    let qf = sf.clamp(0.0, 1.0) * (n - 1) as f32;
    let qb = sb.clamp(0.0, 1.0) * (n - 1) as f32;
    let (i, j) = ((qf.floor() as usize).min(n - 2), (qb.floor() as usize).min(n - 2));
    let (fi, fj) = (qf - i as f32, qb - j as f32);
    let at = |i: usize, j: usize| table[j * n + i];
    let mut out = [0.0; 4];
    for c in 0..4 {
        let a = at(i, j)[c] + (at(i + 1, j)[c] - at(i, j)[c]) * fi;
        let b = at(i, j + 1)[c] + (at(i + 1, j + 1)[c] - at(i, j + 1)[c]) * fi;
        out[c] = a + (b - a) * fj;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_constant_slab_has_the_closed_form_opacity() {
        let tf = vec![[1.0, 0.5, 0.0, 0.5]; 8];
        let slab = 2.0 * OPACITY_UNIT_LENGTH;
        let e = segment(&tf, 0.3, 0.3, slab);
        // Two unit lengths of opacity 0.5: 1 - 0.5^2 = 0.75; colour premultiplied.
        assert!((e[3] - 0.75).abs() < 1e-5, "{e:?}");
        assert!((e[0] - 0.75).abs() < 1e-5 && (e[1] - 0.375).abs() < 1e-5);
    }

    #[test]
    fn empty_space_is_transparent() {
        let tf = vec![[1.0, 1.0, 1.0, 0.0]; 8];
        assert_eq!(segment(&tf, 0.0, 1.0, 0.01), [0.0; 4]);
    }
}
