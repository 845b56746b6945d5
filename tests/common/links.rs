//! An independent link check: the ChainMail constraints measured on positions, in f64, straight
//! from their definition in docs/ALGORITHM.md ("Tissue coefficients"), sharing no code with the
//! crate's checks (`violation.comp`, `reference::constraints`, `Coefficients::allowed_offset`).
//!
//! For the link from element `e` to `n = e + ê_a` with the mean of the two elements'
//! `(amin, amax, shear)` and rest spacing `h_a`:
//! - on-axis, the gap `(r_n + d_n − r_e − d_e)_a = h_a + d_n[a] − d_e[a]` must lie in
//!   `[amin·h_a, amax·h_a]`;
//! - laterally, for each axis `b ≠ a`, `|d_n[b] − d_e[b]| ≤ shear·h_a`.
//!
//! Violations are in units of `h_a`.

/// What the independent check found.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LinkCheck {
    /// Largest violation of any link, units of that link's h.
    pub max_violation_h: f64,
    /// Links violated by more than the tolerance.
    pub over_tolerance: u32,
    /// Links whose on-axis gap is not positive (neighbours crossed: a fold).
    pub crossed: u32,
    /// Elements with a displacement that is not finite.
    pub non_finite: u32,
    pub links: u32,
}

/// Checks `forward` (RGBA texels, x fastest) against per-element `(amin, amax, shear, _)`
/// coefficients on a grid of `dims` elements spanning `extent`.
pub fn check(dims: [u32; 3], extent: [f32; 3], forward: &[[f32; 4]], coeff: &[[f32; 4]], tol_h: f64) -> LinkCheck {
    let n = (dims[0] * dims[1] * dims[2]) as usize;
    assert_eq!(forward.len(), n, "forward texels for {dims:?}");
    assert_eq!(coeff.len(), n, "coefficient texels for {dims:?}");
    let idx = |x: u32, y: u32, z: u32| (x + dims[0] * (y + dims[1] * z)) as usize;
    let mut out = LinkCheck::default();
    out.non_finite = forward.iter().filter(|t| !t[..3].iter().all(|v| v.is_finite())).count() as u32;
    for z in 0..dims[2] {
        for y in 0..dims[1] {
            for x in 0..dims[0] {
                let e = [x, y, z];
                let ie = idx(x, y, z);
                for a in 0..3 {
                    if e[a] + 1 >= dims[a] {
                        continue;
                    }
                    let mut q = e;
                    q[a] += 1;
                    let iq = idx(q[0], q[1], q[2]);
                    let h = extent[a] as f64 / dims[a] as f64;
                    let mean = |k: usize| (coeff[ie][k] as f64 + coeff[iq][k] as f64) / 2.0;
                    let (amin, amax, shear) = (mean(0), mean(1), mean(2));
                    let de = forward[ie];
                    let dq = forward[iq];
                    let gap = h + dq[a] as f64 - de[a] as f64;
                    let mut worst = (amin * h - gap).max(gap - amax * h).max(0.0) / h;
                    for b in 0..3 {
                        if b != a {
                            let lateral = (dq[b] as f64 - de[b] as f64).abs();
                            worst = worst.max((lateral - shear * h).max(0.0) / h);
                        }
                    }
                    out.links += 1;
                    if gap <= 0.0 {
                        out.crossed += 1;
                    }
                    if worst > tol_h {
                        out.over_tolerance += 1;
                    }
                    out.max_violation_h = out.max_violation_h.max(worst);
                }
            }
        }
    }
    out
}

/// Reads a little-endian f32 RGBA file (forward.f32, coeff.f32 of an export).
pub fn read_texels(path: &std::path::Path) -> Vec<[f32; 4]> {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert_eq!(bytes.len() % 16, 0, "{}: {} bytes is not whole texels", path.display(), bytes.len());
    bytes
        .chunks_exact(16)
        .map(|t| {
            let f = |i: usize| f32::from_le_bytes([t[4 * i], t[4 * i + 1], t[4 * i + 2], t[4 * i + 3]]);
            [f(0), f(1), f(2), f(3)]
        })
        .collect()
}

/// Whether the links can all hold with the pinned elements where they are: per component the
/// constraints are difference constraints `d_e[c] − d_n[c] ∈ [lo, hi]` (the definitions above:
/// on-axis `[−(amax − 1)·h, (1 − amin)·h]`, laterally `[−shear·h, shear·h]`), a graph with
/// non-negative edge weights, so with the pins' values fixed a solution exists iff for every
/// two pinned elements `p`, `q`: `d_q[c] − d_p[c] ≤ dist_c(p → q)` (shortest path, Dijkstra).
/// Returns the largest excess over all pairs of distinct pinned elements and components, in
/// units of the smallest h (≤ 0: feasible; minus the least slack). Independent of ChainMail: it says whether pins really pull against each other.
pub fn pin_conflict_h(dims: [u32; 3], extent: [f32; 3], forward: &[[f32; 4]], coeff: &[[f32; 4]]) -> f64 {
    use std::cmp::Reverse;
    use std::collections::BinaryHeap;
    // Pinned and fixed-material elements never move: both are fixed values of the system.
    const HELD: u32 = (1 << 31) | (1 << 30);
    let n = (dims[0] * dims[1] * dims[2]) as usize;
    let coord = |i: usize| {
        let i = i as u32;
        [i % dims[0], (i / dims[0]) % dims[1], i / (dims[0] * dims[1])]
    };
    let idx = |e: [u32; 3]| (e[0] + dims[0] * (e[1] + dims[1] * e[2])) as usize;
    let h: [f64; 3] = std::array::from_fn(|a| extent[a] as f64 / dims[a] as f64);
    let hmin = h.iter().copied().fold(f64::INFINITY, f64::min);
    let pins: Vec<usize> = (0..n).filter(|&i| forward[i][3].to_bits() & HELD != 0).collect();
    // Weight of the edge e -> q (q = e ± ê_a) for component c: the most d_q[c] may exceed d_e[c].
    let weight = |e: usize, q: usize, a: usize, plus: bool, c: usize| -> f64 {
        let mean = |k: usize| (coeff[e][k] as f64 + coeff[q][k] as f64) / 2.0;
        if c == a {
            // Gap h + d_q - d_e (q ahead) in [amin h, amax h]: d_q - d_e <= (amax - 1) h ahead,
            // <= (1 - amin) h behind.
            if plus {
                (mean(1) - 1.0) * h[a]
            } else {
                (1.0 - mean(0)) * h[a]
            }
        } else {
            mean(2) * h[a]
        }
    };
    let mut worst = f64::NEG_INFINITY;
    for c in 0..3 {
        for &p in &pins {
            let mut dist = vec![f64::INFINITY; n];
            dist[p] = 0.0;
            let mut heap = BinaryHeap::new();
            heap.push(Reverse((0u64, p)));
            while let Some(Reverse((bits, e))) = heap.pop() {
                let de = f64::from_bits(bits);
                if de > dist[e] {
                    continue;
                }
                let ce = coord(e);
                for a in 0..3 {
                    for plus in [false, true] {
                        let mut q = ce;
                        if plus {
                            if ce[a] + 1 >= dims[a] {
                                continue;
                            }
                            q[a] += 1;
                        } else {
                            if ce[a] == 0 {
                                continue;
                            }
                            q[a] -= 1;
                        }
                        let qi = idx(q);
                        let nd = de + weight(e, qi, a, plus, c);
                        if nd < dist[qi] {
                            dist[qi] = nd;
                            // Non-negative f64 bits order like the numbers.
                            heap.push(Reverse((nd.to_bits(), qi)));
                        }
                    }
                }
            }
            for &q in pins.iter().filter(|&&q| q != p) {
                let excess = (forward[q][c] as f64 - forward[p][c] as f64) - dist[q];
                worst = worst.max(excess / hmin);
            }
        }
    }
    worst
}
