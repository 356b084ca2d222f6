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
    for_quads_around(n, i, j, |qi, qj| {
        add_to_state(&mut s, &QuadCorners::of(&quad_corners(p, n, qi, qj)));
    });
    s
}

/// Σ η_δ^2 over the corners of node (i, j)'s patch (squared to weight the worst corners).
pub fn patch_shape_energy(p: &[Point2], n: usize, i: usize, j: usize, delta: f64) -> f64 {
    patch_state_and_energy(p, n, i, j, delta).1
}

/// [`patch_state`] and [`patch_shape_energy`] in one pass over the patch (the quality pass
/// scores every trial position by both): bit for bit the same numbers as the two.
pub fn patch_state_and_energy(
    p: &[Point2],
    n: usize,
    i: usize,
    j: usize,
    delta: f64,
) -> (PatchState, f64) {
    let mut s = PatchState { bad: 0, min_alpha: f64::INFINITY, min_sine: f64::INFINITY };
    let mut energy = -0.0;
    let dd = 4.0 * delta * delta;
    for_quads_around(n, i, j, |qi, qj| {
        let q = QuadCorners::of(&quad_corners(p, n, qi, qj));
        add_to_state(&mut s, &q);
        let mut e = -0.0;
        for k in 0..4 {
            let a = q.alpha[k];
            let h = 0.5 * (a + (a * a + dd).sqrt());
            let eta = q.sq[k] / (2.0 * h.max(f64::MIN_POSITIVE));
            e += eta * eta;
        }
        energy += e;
    });
    (s, energy)
}

/// The corner values of one quad with each edge's length computed once: the same numbers
/// as [`corner_jacobians`], [`corner_sines`] and the numerators of [`corner_shapes`]
/// (corner k's second edge p(k−1) − p(k) is edge k − 1 reversed: the same length bits).
struct QuadCorners {
    alpha: [f64; 4],
    sine: [f64; 4],
    /// |e1|² + |e2|² of every corner.
    sq: [f64; 4],
}

impl QuadCorners {
    #[inline]
    fn of(c: &[Point2; 4]) -> QuadCorners {
        let e: [crate::geom::Vector2; 4] = std::array::from_fn(|k| c[(k + 1) % 4] - c[k]);
        let len: [f64; 4] = std::array::from_fn(|k| e[k].norm());
        let len2: [f64; 4] = std::array::from_fn(|k| e[k].norm_squared());
        let mut q = QuadCorners { alpha: [0.0; 4], sine: [0.0; 4], sq: [0.0; 4] };
        for k in 0..4 {
            let b = (k + 3) % 4;
            let a = cross2(e[k], c[b] - c[k]);
            let l = len[k] * len[b];
            q.alpha[k] = a;
            q.sine[k] = if l > 0.0 { a / l } else { -1.0 };
            q.sq[k] = len2[k] + len2[b];
        }
        q
    }
}

#[inline]
fn add_to_state(s: &mut PatchState, q: &QuadCorners) {
    if q.alpha.iter().any(|&x| x <= 0.0) || q.sine.iter().any(|&x| x <= 0.0) {
        s.bad += 1;
    }
    s.min_alpha = q.alpha.iter().copied().fold(s.min_alpha, f64::min);
    s.min_sine = q.sine.iter().copied().fold(s.min_sine, f64::min);
}

/// Calls `f(qi, qj)` for the quads of [`quads_around`], in its order, without the iterator
/// adaptors (the quality pass evaluates patches millions of times).
#[inline]
fn for_quads_around(n: usize, i: usize, j: usize, mut f: impl FnMut(usize, usize)) {
    let (i0, i1) = (i > 0, i + 1 < n);
    if j > 0 {
        if i0 {
            f(i - 1, j - 1);
        }
        if i1 {
            f(i, j - 1);
        }
    }
    if j + 1 < n {
        if i0 {
            f(i - 1, j);
        }
        if i1 {
            f(i, j);
        }
    }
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
