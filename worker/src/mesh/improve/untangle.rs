//! Untangling: only invalid or nearly flat quads and their neighbourhood move.
//!
//! Per free node, the smallest corner Jacobian of its patch is maximised (the max-min
//! optimisation of Freitag and Plassmann 2000): every corner Jacobian α_c of the patch is an
//! affine function g_c·x + h_c of the node position x, so max_x min_c α_c(x) is a linear
//! programme in (x, s), solved exactly by enumerating the vertices of its feasible region
//! (≤ 12 constraints plus a trust box of two local edge lengths). The node then moves from
//! its position x₀ towards the optimum x* only as far as needed to bring every corner to the
//! target β = `target_sine`·h² (the zero set of Knupp's untangling objective
//! Σ_c (|α_c − β| − (α_c − β)), Knupp 2001): the smallest λ ∈ [0, 1] with
//! min_c α_c(x₀ + λ(x* − x₀)) ≥ min(β, s*), found by bisection (the minimum of affine
//! functions is concave along the segment). Boundary nodes slide along the ring instead
//! ([`super::slide`]): their parameter t is sampled between the neighbours and at the ring
//! vertices there, then refined. A move is accepted only if its patch gets fewer invalid quads,
//! or as many and a larger smallest corner Jacobian: every accepted move is checked, so the
//! grid never gets worse. Nodes next to a quad that still needs work are swept until none
//! does or a sweep changes nothing; then the neighbourhood grows by one ring of nodes, up to
//! `max_radius`.

// `!(x > y)` is deliberate: unlike `x <= y` it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use super::measure::{
    PatchState, corner_jacobians, patch_size, patch_state, quad_corners, quad_min_sine,
};
use super::slide::Slider;
use crate::geom::{Point2, Vector2};

/// Tunables of the untangler.
#[derive(Debug, Clone, PartialEq)]
pub struct UntangleParams {
    /// A quad needs work when a corner sine is below this (sin 1°: nearly flat corners make
    /// nearly degenerate hexahedra, issue 9 measured 0.007 on the biceps; sin 3° moved so
    /// many nodes on the biceps that rel_length_std rose from 0.236 to 0.257).
    pub trigger_sine: f64,
    /// Target corner Jacobian β relative to the squared local edge length (sin 3°): a margin
    /// so that later small moves keep the corner valid.
    pub target_sine: f64,
    /// Upper bound of sweeps over the active nodes.
    pub max_sweeps: usize,
    /// Largest neighbourhood radius (in grid nodes) around the quads that need work.
    pub max_radius: usize,
    /// Samples of the boundary parameter per slide.
    pub slide_samples: usize,
    /// Smallest parameter gap between neighbouring boundary nodes (boundary-point units).
    pub min_gap: f64,
}

impl Default for UntangleParams {
    fn default() -> Self {
        UntangleParams {
            trigger_sine: 0.017_452_406_437_283_51,
            target_sine: 0.052_335_956_242_943_83,
            max_sweeps: 60,
            max_radius: 4,
            slide_samples: 24,
            min_gap: 0.05,
        }
    }
}

/// What the untangler did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct UntangleInfo {
    /// Accepted node moves (interior and boundary).
    pub moves: usize,
    /// Accepted boundary slides among them.
    pub slides: usize,
    /// Quads with a non-positive corner left.
    pub remaining_invalid: usize,
}

/// Untangles the n × n grid in place (see the module documentation); boundary nodes slide
/// when `slider` is given, else they stay.
pub fn untangle(
    points: &mut [Point2],
    n: usize,
    slider: Option<&mut Slider>,
    params: &UntangleParams,
) -> UntangleInfo {
    untangle_with(points, n, slider, None, params)
}

/// Boundary nodes that move like interior nodes (by the max-min move, not along a ring):
/// those with `free[k]`, to positions that `allow(k, x)` accepts. The subdomain meshes of the
/// parallel algorithm use it for the nodes on the muscle surface that no other subdomain
/// shares (`allow`: inside the cross-section).
pub struct FreeNodes<'a> {
    pub free: &'a [bool],
    pub allow: &'a dyn Fn(usize, Point2) -> bool,
}

impl std::fmt::Debug for FreeNodes<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FreeNodes").field("free", &self.free).finish_non_exhaustive()
    }
}

/// [`untangle`] with the boundary nodes of `free` moving freely (and no slider).
pub fn untangle_free(
    points: &mut [Point2],
    n: usize,
    free: &FreeNodes,
    params: &UntangleParams,
) -> UntangleInfo {
    untangle_with(points, n, None, Some(free), params)
}

fn untangle_with(
    points: &mut [Point2],
    n: usize,
    mut slider: Option<&mut Slider>,
    free: Option<&FreeNodes>,
    params: &UntangleParams,
) -> UntangleInfo {
    let mut info = UntangleInfo::default();
    let mut radius = 1;
    for _ in 0..params.max_sweeps {
        let active = active_nodes(points, n, params.trigger_sine, radius);
        if active.is_empty() {
            break;
        }
        let mut moved = false;
        for k in active {
            let (i, j) = (k % n, k / n);
            let interior = i > 0 && j > 0 && i + 1 < n && j + 1 < n;
            let ok = if interior {
                move_interior(points, n, i, j, params, &|_| true)
            } else if let Some(f) = free.filter(|f| f.free[k]) {
                move_interior(points, n, i, j, params, &|x| (f.allow)(k, x))
            } else if let Some(s) = slider.as_deref_mut() {
                let ok = slide(points, n, i, j, s, params);
                info.slides += ok as usize;
                ok
            } else {
                false
            };
            moved |= ok;
            info.moves += ok as usize;
        }
        if !moved {
            if radius >= params.max_radius {
                break;
            }
            radius += 1;
        }
    }
    info.remaining_invalid = super::measure::grid_state(points, n).0;
    info
}

/// Nodes within `radius` (Chebyshev, in index space) of a corner of a quad whose smallest
/// corner sine is below `trigger`, in index order.
fn active_nodes(p: &[Point2], n: usize, trigger: f64, radius: usize) -> Vec<usize> {
    let mut mark = vec![false; n * n];
    for j in 0..n - 1 {
        for i in 0..n - 1 {
            if quad_min_sine(p, n, i, j) < trigger {
                let (i0, j0) = (i.saturating_sub(radius - 1), j.saturating_sub(radius - 1));
                let (i1, j1) = ((i + radius).min(n - 1), (j + radius).min(n - 1));
                for jj in j0..=j1 {
                    for ii in i0..=i1 {
                        mark[jj * n + ii] = true;
                    }
                }
            }
        }
    }
    (0..n * n).filter(|&k| mark[k]).collect()
}

/// Whether patch state `b` is better than `a` for untangling: fewer invalid quads, or as
/// many and a larger smallest corner Jacobian.
fn better(b: PatchState, a: PatchState, eps: f64) -> bool {
    b.bad < a.bad || (b.bad == a.bad && b.min_alpha > a.min_alpha + eps)
}

/// Smallest improvement of a corner Jacobian worth a move, relative to h².
const ALPHA_EPS: f64 = 1e-9;

/// The affine corner Jacobians α_c(x) = g_c·x + h_c of node k's patch that depend on x.
fn affine_corners(p: &mut [Point2], n: usize, i: usize, j: usize) -> Vec<(Vector2, f64)> {
    let k = j * n + i;
    let x0 = p[k];
    let eval = |p: &[Point2]| -> Vec<f64> {
        super::measure::quads_around(n, i, j)
            .flat_map(|(qi, qj)| corner_jacobians(&quad_corners(p, n, qi, qj)))
            .collect()
    };
    let a0 = eval(p);
    p[k] = x0 + Vector2::new(1.0, 0.0);
    let ax = eval(p);
    p[k] = x0 + Vector2::new(0.0, 1.0);
    let ay = eval(p);
    p[k] = x0;
    // Affine in x: the finite differences are the exact gradient (up to rounding).
    let mut out = Vec::with_capacity(a0.len());
    for c in 0..a0.len() {
        let g = Vector2::new(ax[c] - a0[c], ay[c] - a0[c]);
        if g.norm_squared() > 0.0 {
            out.push((g, a0[c] - g.dot(&x0.coords)));
        }
    }
    out
}

/// max over the box |x − c|∞ ≤ r of min_c (g_c·x + h_c): the best vertex of the LP.
fn max_min(cons: &[(Vector2, f64)], c: Point2, r: f64) -> (Point2, f64) {
    let f =
        |x: Point2| cons.iter().map(|(g, h)| g.dot(&x.coords) + h).fold(f64::INFINITY, f64::min);
    let inside =
        |x: Point2| (x.x - c.x).abs() <= r * (1.0 + 1e-9) && (x.y - c.y).abs() <= r * (1.0 + 1e-9);
    let mut best = (c, f(c));
    let mut consider = |x: Point2| {
        if x.x.is_finite() && x.y.is_finite() && inside(x) {
            let v = f(x);
            if v > best.1 {
                best = (x, v);
            }
        }
    };
    for sx in [-1.0, 1.0] {
        for sy in [-1.0, 1.0] {
            consider(Point2::new(c.x + sx * r, c.y + sy * r));
        }
    }
    let m = cons.len();
    for a in 0..m {
        for b in a + 1..m {
            // Two constraints equal and a box side active.
            let (ga, ha) = cons[a];
            let (gb, hb) = cons[b];
            let d = ga - gb;
            let e = hb - ha; // d·x = e
            for side in [-1.0, 1.0] {
                let xv = c.x + side * r;
                if d.y != 0.0 {
                    consider(Point2::new(xv, (e - d.x * xv) / d.y));
                }
                let yv = c.y + side * r;
                if d.x != 0.0 {
                    consider(Point2::new((e - d.y * yv) / d.x, yv));
                }
            }
            for q in b + 1..m {
                // Three constraints equal: d·x = e, (ga − gq)·x = hq − ha.
                let (gq, hq) = cons[q];
                let d2 = ga - gq;
                let e2 = hq - ha;
                let det = d.x * d2.y - d.y * d2.x;
                if det != 0.0 {
                    consider(Point2::new((e * d2.y - d.y * e2) / det, (d.x * e2 - e * d2.x) / det));
                }
            }
        }
    }
    best
}

/// One max-min move of node (i, j) (interior, or a free boundary node) to a position that
/// `allow` accepts; whether it was accepted.
fn move_interior(
    p: &mut [Point2],
    n: usize,
    i: usize,
    j: usize,
    params: &UntangleParams,
    allow: &dyn Fn(Point2) -> bool,
) -> bool {
    let k = j * n + i;
    let before = patch_state(p, n, i, j);
    let h = patch_size(p, n, i, j);
    if !(h > 0.0) {
        return false;
    }
    let cons = affine_corners(p, n, i, j);
    if cons.is_empty() {
        return false;
    }
    let x0 = p[k];
    let (xs, s) = max_min(&cons, x0, 2.0 * h);
    let f =
        |x: Point2| cons.iter().map(|(g, c)| g.dot(&x.coords) + c).fold(f64::INFINITY, f64::min);
    let want = (params.target_sine * h * h).min(s);
    if !(s > f(x0) + ALPHA_EPS * h * h) || f(x0) >= want {
        return false;
    }
    let (mut lo, mut hi) = (0.0, 1.0);
    for _ in 0..40 {
        let mid = 0.5 * (lo + hi);
        if f(x0 + (xs - x0) * mid) >= want { hi = mid } else { lo = mid }
    }
    let x = x0 + (xs - x0) * hi;
    if !allow(x) {
        return false;
    }
    p[k] = x;
    if better(patch_state(p, n, i, j), before, ALPHA_EPS * h * h) {
        true
    } else {
        p[k] = x0;
        false
    }
}

/// One slide of boundary node (i, j) along the ring; whether it was accepted.
fn slide(
    p: &mut [Point2],
    n: usize,
    i: usize,
    j: usize,
    s: &mut Slider,
    params: &UntangleParams,
) -> bool {
    let k = j * n + i;
    let Some(slot) = s.slot(k) else { return false };
    let (lo, hi) = s.range(slot);
    if !(hi > lo) {
        return false;
    }
    let t0 = s.t(slot);
    let before = patch_state(p, n, i, j);
    let h = patch_size(p, n, i, j);
    let eps = ALPHA_EPS * h * h;
    if before.bad == 0 && before.min_alpha >= params.target_sine * h * h {
        return false; // boundary nodes stay where their patch is fine
    }
    let x0 = p[k];
    let eval = |p: &mut [Point2], t: f64| {
        p[k] = s.at(t);
        patch_state(p, n, i, j)
    };
    let mut best = (t0, before);
    let steps = params.slide_samples.max(2);
    let samples = (0..=steps).map(|q| lo + (hi - lo) * q as f64 / steps as f64);
    let corner = s.is_corner(slot);
    let cands: Vec<f64> = if corner {
        s.vertices_in(lo, hi).collect()
    } else {
        samples.chain(s.vertices_in(lo, hi)).collect()
    };
    for t in cands {
        let st = eval(p, t);
        if better(st, best.1, eps) {
            best = (t, st);
        }
    }
    // Refine around the best sample by halving steps.
    let mut step = (hi - lo) / steps as f64;
    for _ in 0..if corner { 0 } else { 12 } {
        step *= 0.5;
        for t in [best.0 - step, best.0 + step] {
            if t > lo && t < hi {
                let st = eval(p, t);
                if better(st, best.1, eps) {
                    best = (t, st);
                }
            }
        }
    }
    p[k] = x0;
    if best.0 != t0 && better(best.1, before, eps) {
        s.set(slot, best.0, p);
        true
    } else {
        false
    }
}
