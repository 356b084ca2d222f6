//! Grid corners placed per slice where the ring turns (`--improve`; issue 9).
//!
//! A grid corner of the square and circle 2 schemes is a quad corner whose two edges are
//! boundary edges, so its angle is π minus the ring's turn there: on a flat stretch the quad,
//! and the hexahedra above and below it, are nearly degenerate whatever the other nodes do.
//! [`super::sample`] moves all four corners together (one drift of the start point); here each
//! corner q gets its own offset d_{k,q} (in boundary-point spacings h_k = L_k/m) from its
//! equidistant position on slice k, the boundary points between two corners equidistant in arc
//! length. Per corner, the offsets of all slices are chosen together by dynamic programming
//! (a shortest path over slices, states d on a grid of step δ, |d| ≤ `max_offset`):
//!
//! cost = Σ_k W·max(0, τ* − τ_k(d_k)) + a·|d_k| + b·|d_k − d_{k−1}|, |d_k − d_{k−1}| ≤ δ,
//!
//! τ_k(d) the sine of the ring's turn at the corner's arc position with neighbours one spacing
//! away, τ* = `target`. The step bound keeps the corner's node line tilted by at most
//! `max_shift`·Δz between slices (δ·h ≤ `max_shift`·Δz), so the stacked hexahedra stay square
//! in z; a and b keep corners equidistant where they already turn well. Corner choice by
//! turning angle follows the habit of mapping-based meshers of putting the corners of a
//! structured block at the boundary's convex vertices (summary:
//! `../shared/reference/untangling.md`, "Boundary nodes that slide" and "Across slices").

use super::{BoundaryError, BoundaryParams, BoundaryRing, closest_point, first_start, point_on};
use crate::geom::{Point2, cross2};
use crate::rings::Ring;

/// Tunables of the per-slice corner placement.
#[derive(Debug, Clone, PartialEq)]
pub struct CornerParams {
    /// Turn (sine) a corner should reach: sin 15°.
    pub target: f64,
    /// Largest offset of a corner from its equidistant position, in spacings (further capped
    /// at 0.3 of a side so the corners keep their order and sides keep 40 % of their length).
    pub max_offset: f64,
    /// Largest in-plane shift of a corner between neighbouring slices relative to Δz.
    pub max_shift: f64,
    /// Weight W of the turn deficit (per unit of sine).
    pub deficit_weight: f64,
    /// Weight a of the offset (per spacing).
    pub offset_weight: f64,
    /// Weight b of the change between slices (per spacing).
    pub change_weight: f64,
    /// The first and last spacing of every side, next to a corner, relative to the side's
    /// mean spacing g (the others shrink to keep the side's length): the corner's angle is
    /// π minus the ring's turn over its two boundary edges, about κ·g·h for curvature κ, so
    /// g > 1 opens corners on gently curved stretches.
    pub corner_gap: f64,
    /// Weight of a side's deviation from its equidistant length (per spacing).
    pub side_weight: f64,
    /// Shortest side relative to its equidistant length.
    pub min_side: f64,
    /// Rounds of the coordinate descent over the corners.
    pub rounds: usize,
}

impl Default for CornerParams {
    fn default() -> Self {
        // W = 200: a deficit of sin 0.3° weighs as much as one spacing of offset.
        CornerParams {
            target: super::IMPROVE_CORNER_TURN_TARGET,
            max_offset: 4.0,
            max_shift: 0.3,
            deficit_weight: 200.0,
            offset_weight: 1.0,
            change_weight: 2.0,
            corner_gap: 1.0,
            side_weight: 0.5,
            min_side: 0.5,
            rounds: 3,
        }
    }
}

/// A closed polygon with its cumulative arc lengths.
struct Arc<'a> {
    pts: &'a [Point2],
    cum: Vec<f64>,
    len: f64,
}

impl<'a> Arc<'a> {
    fn new(pts: &'a [Point2]) -> Arc<'a> {
        let n = pts.len();
        let mut cum = Vec::with_capacity(n + 1);
        cum.push(0.0);
        for e in 0..n {
            cum.push(cum[e] + (pts[(e + 1) % n] - pts[e]).norm());
        }
        let len = cum[n];
        Arc { pts, cum, len }
    }

    /// The point at arc length s (modulo the length) from vertex 0.
    fn at(&self, s: f64) -> Point2 {
        let n = self.pts.len();
        let s = s.rem_euclid(self.len);
        let e = self.cum.partition_point(|&c| c <= s).saturating_sub(1).min(n - 1);
        let l = self.cum[e + 1] - self.cum[e];
        let a = if l > 0.0 { (s - self.cum[e]) / l } else { 0.0 };
        self.pts[e] + (self.pts[(e + 1) % n] - self.pts[e]) * a
    }

    /// Sine of the turn at arc length s with neighbours hb before and hf after.
    fn turn2(&self, s: f64, hb: f64, hf: f64) -> f64 {
        let (a, b, c) = (self.at(s - hb), self.at(s), self.at(s + hf));
        let (u, v) = (b - a, c - b);
        let d = u.norm() * v.norm();
        if d > 0.0 { cross2(u, v) / d } else { -1.0 }
    }
}

/// Boundary points of every ring with per-slice grid corners (see the module
/// documentation). The start point of the first ring is the one [`super::sample`] picks.
pub fn sample_turned(
    rings: &[Ring],
    params: &BoundaryParams,
    cp: &CornerParams,
) -> Result<Vec<BoundaryRing>, BoundaryError> {
    let m = params.points_per_ring;
    let corners = &params.grid_corners;
    if corners.is_empty() || rings.len() < 2 || m < 8 {
        return super::sample(rings, params);
    }
    let first = &rings[0];
    let centroid_x = crate::geom::polygon_centroid(&first.points).x;
    let x = params.start_x.unwrap_or_else(|| super::best_start_x(rings, m, corners, centroid_x));
    let mut at = first_start(first, Some(x))?;
    let arcs: Vec<Arc> = rings.iter().map(|r| Arc::new(&r.points)).collect();
    // Anchor arc positions: the seed's continuation of the start point.
    let mut anchors = Vec::with_capacity(rings.len());
    for (k, ring) in rings.iter().enumerate() {
        if k > 0 {
            at = closest_point(&ring.points, point_on(&rings[k - 1].points, at));
        }
        let a = &arcs[k];
        anchors.push(a.cum[at.edge] + at.s * (a.cum[at.edge + 1] - a.cum[at.edge]));
    }
    let h: Vec<f64> = arcs.iter().map(|a| a.len / m as f64).collect();
    if !h.iter().all(|&x| x > 0.0) {
        return super::sample(rings, params);
    }
    // States: offsets on a grid of `STEP` spacings; between slices k−1 and k a corner may move
    // by max_shift·Δz, i.e. `jumps[k]` states (at least one).
    const STEP: f64 = 0.125;
    let jumps: Vec<usize> = (0..rings.len())
        .map(|k| {
            if k == 0 {
                return 0;
            }
            let dz = rings[k].z - rings[k - 1].z;
            ((cp.max_shift * dz / (h[k].max(h[k - 1]) * STEP)).floor() as usize).clamp(1, 16)
        })
        .collect();
    let nc = corners.len();
    let side = m as f64 / nc as f64;
    let reach = cp.max_offset.min(0.7 * side);
    let states = (reach / STEP).floor() as i64;
    // First a common rotation of all corners (sides stay equal): the frame that puts the
    // corners on the turning parts of the ring as a whole; then per-corner offsets from it.
    let rot_states = (0.5 * side / STEP).floor() as i64;
    let rotation = best_path(&jumps, rot_states, STEP, cp, |k, r| {
        let deficit: f64 = corners
            .iter()
            .map(|&c| (cp.target - arcs[k].turn2(anchors[k] + (c + r) * h[k], h[k], h[k])).max(0.0))
            .sum();
        cp.deficit_weight * deficit + cp.offset_weight * r.abs()
    });
    for (a, (r, hk)) in anchors.iter_mut().zip(rotation.iter().zip(&h)) {
        *a += r * hk;
    }
    // Coordinate descent over the corners: each corner's path by dynamic programming, the
    // turn measured with the spacings its two sides have given the other corners' paths.
    let mut offsets = vec![vec![0.0; rings.len()]; nc];
    for _round in 0..cp.rounds {
        for q in 0..nc {
            let (qp, qn) = ((q + nc - 1) % nc, (q + 1) % nc);
            let cq = corners[q];
            let cprev = if q == 0 { corners[qp] - m as f64 } else { corners[qp] };
            let cnext = if qn == 0 { corners[qn] + m as f64 } else { corners[qn] };
            let (dp, dn) = (offsets[qp].clone(), offsets[qn].clone());
            let g = cp.corner_gap;
            let local = |k: usize, d: f64| {
                let back = (cq + d) - (cprev + dp[k]); // side lengths in spacings
                let fwd = (cnext + dn[k]) - (cq + d);
                let (pb, pf) = (cq - cprev, cnext - cq);
                if back < cp.min_side * pb || fwd < cp.min_side * pf {
                    return f64::INFINITY;
                }
                let s = anchors[k] + (cq + d) * h[k];
                let t = arcs[k].turn2(s, g * back / pb * h[k], g * fwd / pf * h[k]);
                cp.deficit_weight * (cp.target - t).max(0.0)
                    + cp.offset_weight * d.abs()
                    + cp.side_weight * ((back - pb).abs() + (fwd - pf).abs())
            };
            offsets[q] = best_path(&jumps, states, STEP, cp, local);
        }
    }
    Ok(rings
        .iter()
        .enumerate()
        .map(|(k, ring)| {
            let s: Vec<f64> = corners
                .iter()
                .zip(&offsets)
                .map(|(&c, d)| anchors[k] + (c + d[k]) * h[k])
                .collect();
            let len = arcs[k].len;
            let points: Vec<Point2> = (0..m)
                .map(|p| arcs[k].at(arc_of(p as f64, corners, &s, m, len, cp.corner_gap)))
                .collect();
            BoundaryRing { index: ring.index, z: ring.z, points }
        })
        .collect())
}

/// Arc position of boundary parameter t: between the corners' parameters `c` (sorted,
/// c[0] = 0) and their arc positions `s` (the last side closing at s[0] + len), the first and
/// last parameter unit of a side g mean spacings long, the rest uniform.
fn arc_of(t: f64, c: &[f64], s: &[f64], m: usize, len: f64, g: f64) -> f64 {
    let q = c.partition_point(|&x| x <= t).saturating_sub(1);
    let (c0, s0) = (c[q], s[q]);
    let (c1, s1) = if q + 1 < c.len() { (c[q + 1], s[q + 1]) } else { (m as f64, s[0] + len) };
    let p = c1 - c0;
    if p.is_nan() || p <= 0.0 {
        return s0;
    }
    let w = (s1 - s0) / p; // mean spacing of the side
    let u = t - c0;
    if p <= 2.0 || g == 1.0 {
        return s0 + u * w;
    }
    let g = g.min(0.5 * p - 0.01); // the middle keeps a positive spacing
    let mid = (p - 2.0 * g) / (p - 2.0); // spacing of the middle units
    let a = if u <= 1.0 {
        u * g
    } else if u >= p - 1.0 {
        p - (p - u) * g
    } else {
        g + (u - 1.0) * mid
    };
    s0 + a * w
}

/// The offsets d_k (spacings) of one corner on every slice: the cheapest path of the module
/// documentation's cost over the states d = i·step, |i| ≤ `states`.
fn best_path(
    jumps: &[usize],
    states: i64,
    step: f64,
    cp: &CornerParams,
    cost_of: impl Fn(usize, f64) -> f64,
) -> Vec<f64> {
    let slices = jumps.len();
    let w = (2 * states + 1) as usize;
    let d = |i: usize| (i as i64 - states) as f64 * step;
    let local = |k: usize, i: usize| cost_of(k, d(i));
    let mut cost: Vec<f64> = (0..w).map(|i| local(0, i)).collect();
    let mut from = vec![vec![0usize; w]; slices];
    for k in 1..slices {
        let mut next = vec![f64::INFINITY; w];
        for i in 0..w {
            let (mut best, mut arg) = (f64::INFINITY, i);
            for j in i.saturating_sub(jumps[k])..=(i + jumps[k]).min(w - 1) {
                let c = cost[j] + cp.change_weight * step * (i as f64 - j as f64).abs();
                if c < best {
                    (best, arg) = (c, j);
                }
            }
            next[i] = best + local(k, i);
            from[k][i] = arg;
        }
        cost = next;
    }
    let mut i = (0..w).min_by(|&a, &b| cost[a].total_cmp(&cost[b])).unwrap_or(states as usize);
    let mut out = vec![0.0; slices];
    for k in (0..slices).rev() {
        out[k] = d(i);
        i = from[k][i];
    }
    out
}
