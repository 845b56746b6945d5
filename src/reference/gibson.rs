//! Gibson's sequential 3D ChainMail: a first-moved-first-processed list, each neighbour checked
//! against its sponsor's box only, neighbours in the fixed order -x, +x, -y, +y, -z, +z, and
//! every element moved at most once. Exact for homogeneous material; not for inhomogeneous
//! material, which is why the largest-displacement-first variant exists.

use std::collections::VecDeque;

use crate::grid::{Coefficients, DisplacementField};

#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct GibsonReport {
    /// Elements taken from the list (sponsors processed).
    pub processed: u64,
    /// Elements moved.
    pub moved: u64,
}

pub fn gibson_chainmail(field: &mut DisplacementField, coeff: &[Coefficients], epsilon: f32) -> GibsonReport {
    let g = field.geometry;
    let h = g.spacing();
    let tol = h * epsilon;
    let mut moved = vec![false; g.len()];
    let mut list = VecDeque::new();
    for i in 0..g.len() {
        if field.is_pinned(i) {
            moved[i] = true;
            list.push_back(i);
        } else if field.is_held(i) {
            moved[i] = true; // fixed material: never moved, never a sponsor
        }
    }
    let mut report = GibsonReport::default();
    while let Some(s) = list.pop_front() {
        report.processed += 1;
        let e = g.coord(s);
        let ds = field.displacement(s);
        for (axis, dir, n) in g.neighbours(e) {
            let ni = g.index(n);
            if moved[ni] {
                continue;
            }
            let link = Coefficients::link(&coeff[ni], &coeff[s]);
            let cur = field.displacement(ni);
            let mut new = cur;
            for c in 0..3 {
                let (lo, hi) = link.allowed_offset(axis, -dir, c, h[axis]);
                new[c] = cur[c].max(ds[c] + lo).min(ds[c] + hi);
            }
            if (new - cur).abs().cmpgt(tol).any() {
                field.set_displacement(ni, new);
                moved[ni] = true;
                report.moved += 1;
                list.push_back(ni);
            }
        }
    }
    report
}
