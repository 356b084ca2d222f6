//! Corner measures of a structured n × n quad grid and the patch of a node.
//!
//! Quad (i, j) has the corners (i, j), (i+1, j), (i+1, j+1), (i, j+1), counter-clockwise
//! when valid. At corner c with edges e1 = p(c+1) − p(c), e2 = p(c−1) − p(c):
//!
//! * the corner Jacobian α_c = det[e1 e2] = e1 × e2 (Knupp 2001; positive: convex, ccw);
//! * the scaled Jacobian α_c / (|e1|·|e2|) = sin of the corner angle, in [−1, 1] (−1 for a
//!   zero edge). Stacked between horizontal slices, a hexahedron's corner scaled Jacobian is
//!   this sine times Δz/|d_k| (d_k its edge along z), so a hex inverts exactly where one of
//!   its two quads does;
//! * the regularised shape measure (Escobar et al. 2003; Ruiz-Gironès et al. for quads)
//!   η_δ = (|e1|² + |e2|²) / (2·h_δ(α)), h_δ(σ) = ½(σ + √(σ² + 4δ²)): 1 for a square corner,
//!   finite (but large) for inverted corners when δ > 0.
//!
//! A node's *patch* is the up to four quads that have it as a corner; every corner whose
//! value the node's position changes belongs to one of them.

use crate::geom::{Point2, cross2};

/// Corners of quad (i, j) in counter-clockwise order.
#[inline]
pub fn quad_corners(p: &[Point2], n: usize, i: usize, j: usize) -> [Point2; 4] {
    [p[j * n + i], p[j * n + i + 1], p[(j + 1) * n + i + 1], p[(j + 1) * n + i]]
}

/// The four corner Jacobians α_c of a quad (corners ccw).
#[inline]
pub fn corner_jacobians(c: &[Point2; 4]) -> [f64; 4] {
    std::array::from_fn(|k| cross2(c[(k + 1) % 4] - c[k], c[(k + 3) % 4] - c[k]))
}

/// The four corner sines (scaled Jacobians) of a quad; −1 where an edge has zero length.
#[inline]
pub fn corner_sines(c: &[Point2; 4]) -> [f64; 4] {
    std::array::from_fn(|k| {
        let (e1, e2) = (c[(k + 1) % 4] - c[k], c[(k + 3) % 4] - c[k]);
        let l = e1.norm() * e2.norm();
        if l > 0.0 { cross2(e1, e2) / l } else { -1.0 }
    })
}

/// Regularised shape measure η_δ of each corner (see the module documentation).
#[inline]
pub fn corner_shapes(c: &[Point2; 4], delta: f64) -> [f64; 4] {
    std::array::from_fn(|k| {
        let (e1, e2) = (c[(k + 1) % 4] - c[k], c[(k + 3) % 4] - c[k]);
        let s = cross2(e1, e2);
        let h = 0.5 * (s + (s * s + 4.0 * delta * delta).sqrt());
        (e1.norm_squared() + e2.norm_squared()) / (2.0 * h.max(f64::MIN_POSITIVE))
    })
}

/// Quads (qi, qj) that have node (i, j) as a corner.
pub fn quads_around(n: usize, i: usize, j: usize) -> impl Iterator<Item = (usize, usize)> {
    let is = [i.checked_sub(1), (i + 1 < n).then_some(i)];
    let js = [j.checked_sub(1), (j + 1 < n).then_some(j)];
    js.into_iter().flatten().flat_map(move |qj| is.into_iter().flatten().map(move |qi| (qi, qj)))
}

/// Summary of a patch: quads with a non-positive corner, the smallest corner Jacobian and the
/// smallest corner sine.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PatchState {
    pub bad: u32,
    pub min_alpha: f64,
    pub min_sine: f64,
}

/// [`PatchState`] of node (i, j)'s patch.
pub fn patch_state(p: &[Point2], n: usize, i: usize, j: usize) -> PatchState {
    let mut s = PatchState { bad: 0, min_alpha: f64::INFINITY, min_sine: f64::INFINITY };
    for (qi, qj) in quads_around(n, i, j) {
        let c = quad_corners(p, n, qi, qj);
        let a = corner_jacobians(&c);
        let sn = corner_sines(&c);
        if a.iter().any(|&x| x <= 0.0) || sn.iter().any(|&x| x <= 0.0) {
            s.bad += 1;
        }
        s.min_alpha = a.iter().copied().fold(s.min_alpha, f64::min);
        s.min_sine = sn.iter().copied().fold(s.min_sine, f64::min);
    }
    s
}

/// Σ η_δ^2 over the corners of node (i, j)'s patch (squared to weight the worst corners).
pub fn patch_shape_energy(p: &[Point2], n: usize, i: usize, j: usize, delta: f64) -> f64 {
    quads_around(n, i, j)
        .map(|(qi, qj)| {
            corner_shapes(&quad_corners(p, n, qi, qj), delta).iter().map(|e| e * e).sum::<f64>()
        })
        .sum()
}

/// Smallest corner sine of quad (i, j).
pub fn quad_min_sine(p: &[Point2], n: usize, i: usize, j: usize) -> f64 {
    corner_sines(&quad_corners(p, n, i, j)).iter().copied().fold(f64::INFINITY, f64::min)
}

/// Quads with a non-positive corner sine, and the smallest corner sine of the grid.
pub fn grid_state(p: &[Point2], n: usize) -> (usize, f64) {
    let (mut bad, mut min) = (0, f64::INFINITY);
    for j in 0..n - 1 {
        for i in 0..n - 1 {
            let s = quad_min_sine(p, n, i, j);
            bad += (s <= 0.0) as usize;
            min = min.min(s);
        }
    }
    (bad, min)
}

/// Mean length of the edges of node (i, j)'s patch quads: the local length scale.
pub fn patch_size(p: &[Point2], n: usize, i: usize, j: usize) -> f64 {
    let (mut s, mut c) = (0.0, 0);
    for (qi, qj) in quads_around(n, i, j) {
        let q = quad_corners(p, n, qi, qj);
        for k in 0..4 {
            s += (q[(k + 1) % 4] - q[k]).norm();
            c += 1;
        }
    }
    if c == 0 { 0.0 } else { s / c as f64 }
}
