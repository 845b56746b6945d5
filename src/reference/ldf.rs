//! Largest-displacement-first sequential ChainMail (Schill et al.), run per displacement
//! component. Every ChainMail constraint involves one component only, so each component is an
//! independent system of difference constraints; processing the element with the largest
//! displacement change first is Dijkstra's algorithm on it, and reaches the exact
//! minimal-motion equilibrium of a single grab from rest (in any material).

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use crate::grid::{Coefficients, DisplacementField};

#[derive(PartialEq)]
struct Key(f32, usize);

impl Eq for Key {}

impl PartialOrd for Key {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for Key {
    fn cmp(&self, other: &Self) -> Ordering {
        // Larger change first; ties by lower index so the order is fixed.
        self.0.total_cmp(&other.0).then_with(|| other.1.cmp(&self.1))
    }
}

/// Statistics of one run.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LdfReport {
    /// Elements popped from the queue over all three components.
    pub processed: u64,
    /// Element moves over all three components.
    pub moves: u64,
}

/// Propagates the pinned elements' displacement. `start` is the state before the grab (the
/// displacement change is measured against it); pinned elements never move.
pub fn ldf_chainmail(
    field: &mut DisplacementField,
    coeff: &[Coefficients],
    start: &DisplacementField,
    epsilon: f32,
) -> LdfReport {
    let g = field.geometry;
    let h = g.spacing();
    let mut report = LdfReport::default();
    for c in 0..3 {
        let tol = epsilon * h[c];
        let mut done = vec![false; g.len()];
        let mut heap = BinaryHeap::new();
        for i in 0..g.len() {
            if field.is_pinned(i) {
                let change = (field.texels[i][c] - start.texels[i][c]).abs();
                heap.push(Key(change, i));
            }
        }
        while let Some(Key(_, i)) = heap.pop() {
            if done[i] {
                continue;
            }
            done[i] = true;
            report.processed += 1;
            let e = g.coord(i);
            let ds = field.texels[i][c];
            for (axis, dir, n) in g.neighbours(e) {
                let ni = g.index(n);
                if done[ni] || field.is_held(ni) {
                    continue;
                }
                // Seen from n, the sponsor e lies in direction -dir.
                let link = Coefficients::link(&coeff[ni], &coeff[i]);
                let (lo, hi) = link.allowed_offset(axis, -dir, c, h[axis]);
                let cur = field.texels[ni][c];
                let new = cur.max(ds + lo).min(ds + hi);
                if (new - cur).abs() > tol {
                    field.texels[ni][c] = new;
                    report.moves += 1;
                    heap.push(Key((new - start.texels[ni][c]).abs(), ni));
                }
            }
        }
    }
    report
}
