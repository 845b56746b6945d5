//! Link-constraint violations of a displacement field (the CPU twin of `violation.comp`).

use glam::UVec3;
use serde::Serialize;

use crate::grid::{Coefficients, DisplacementField};

#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct ViolationReport {
    /// Largest violation of any link's box, in units of that link's rest spacing.
    pub max_violation_h: f32,
    /// Links violated by more than the tolerance.
    pub violated_links: u32,
    /// Elements with a NaN or infinite displacement.
    pub non_finite: u32,
    /// Elements where the forward map `x + d(x)` folds: Jacobian determinant <= 0.
    pub folded: u32,
    /// Largest displacement component, model units.
    pub max_displacement: f32,
}

/// Jacobian determinant of `x + d(x)` at element `e`, by central differences (one-sided at the
/// grid's faces), as `violation.comp` computes it.
pub fn jacobian_det(field: &DisplacementField, e: UVec3) -> f32 {
    let g = field.geometry;
    let h = g.spacing();
    let mut cols = [glam::Vec3::ZERO; 3];
    for a in 0..3 {
        let n = g.dims[a];
        let mut col = glam::Vec3::ZERO;
        if n > 1 {
            let (lo, hi, span) = if e[a] == 0 {
                (e[a], e[a] + 1, h[a])
            } else if e[a] == n - 1 {
                (e[a] - 1, e[a], h[a])
            } else {
                (e[a] - 1, e[a] + 1, 2.0 * h[a])
            };
            let (mut el, mut eh) = (e, e);
            el[a] = lo;
            eh[a] = hi;
            col = (field.displacement(g.index(eh)) - field.displacement(g.index(el))) / span;
        }
        col[a] += 1.0;
        cols[a] = col;
    }
    cols[0].dot(cols[1].cross(cols[2]))
}

/// Checks every link once (from its lower element); `tol_h` is in units of h.
pub fn violations(field: &DisplacementField, coeff: &[Coefficients], tol_h: f32) -> ViolationReport {
    let g = field.geometry;
    let h = g.spacing();
    let mut r = ViolationReport::default();
    for idx in 0..g.len() {
        let e = g.coord(idx);
        let de = field.displacement(idx);
        if !de.is_finite() {
            r.non_finite += 1;
            continue;
        }
        r.max_displacement = r.max_displacement.max(de.abs().max_element());
        if !(jacobian_det(field, e) > 0.0) {
            r.folded += 1;
        }
        for axis in 0..3 {
            let mut n = e;
            n[axis] += 1;
            if n[axis] >= g.dims[axis] {
                continue;
            }
            let ni = g.index(n);
            let dn = field.displacement(ni);
            // A non-finite end breaks the link (as violation.comp says it, not through max).
            if !dn.is_finite() {
                r.violated_links += 1;
                continue;
            }
            let link = Coefficients::link(&coeff[idx], &coeff[ni]);
            let mut worst = 0.0f32;
            for c in 0..3 {
                let (lo, hi) = link.allowed_offset(axis, 1, c, h[axis]);
                let off = de[c] - dn[c];
                worst = worst.max((lo - off).max(off - hi));
            }
            let v = worst / h[axis];
            if v.is_finite() {
                r.max_violation_h = r.max_violation_h.max(v.max(0.0));
                if v > tol_h {
                    r.violated_links += 1;
                }
            }
        }
    }
    r
}

/// Per-element largest violation over its six links (for locating problems), in units of h.
pub fn element_violation(field: &DisplacementField, coeff: &[Coefficients], e: UVec3) -> f32 {
    let g = field.geometry;
    let h = g.spacing();
    let idx = g.index(e);
    let de = field.displacement(idx);
    let mut worst = 0.0f32;
    for (axis, dir, n) in g.neighbours(e) {
        let ni = g.index(n);
        let dn = field.displacement(ni);
        // A non-finite end breaks the link without bound (f32::max would drop a NaN).
        if !(de.is_finite() && dn.is_finite()) {
            return f32::INFINITY;
        }
        let link = Coefficients::link(&coeff[idx], &coeff[ni]);
        for c in 0..3 {
            let (lo, hi) = link.allowed_offset(axis, dir, c, h[axis]);
            let off = de[c] - dn[c];
            worst = worst.max(((lo - off).max(off - hi)) / h[axis]);
        }
    }
    worst
}
