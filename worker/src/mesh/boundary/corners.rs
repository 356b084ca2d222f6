//! Grid corners placed per slice where the ring turns (`--improve`; issue 9).
//!
//! A grid corner of the square and circle 2 schemes is a quad corner whose two edges are
//! boundary edges, so its angle is π minus the ring's turn there: on a flat stretch the quad,
//! and the hexahedra above and below it, are nearly degenerate whatever the other nodes do.
//! [`super::sample`] moves all four corners together (one drift of the start point); here each
//! corner q gets its own offset d_{k,q} (in boundary-point spacings h_k = L_k/m) from its
//! equidistant position on slice k, the boundary points between two corners equidistant in arc
//! length except next to a corner. The offsets of all slices are chosen together:
//!
//! 1. a common rotation r_k of all corners (up to `max_rotation` sides, so a section that turns
//!    along z carries its corners with it), then
//! 2. coordinate descent over moves of one, two or three neighbouring corners by a common
//!    shift (a corner that must move towards a neighbour takes it along),
//!
//! each move's shifts on every slice by dynamic programming (a shortest path over the slices,
//! states on a grid of `STEP` spacings) of
//!
//! cost = Σ_k Σ_q [W·max(0, τ* − τ) + W_f·max(0, τ_f − τ) + a·|d| + s·|side − side₀| + c·(g − 1)]
//!      + Σ_k Σ_q [b·|Δp|/h + W_f·(tilt loss)],
//!
//! τ the sine of the ring's turn at the corner with its two neighbours one gap away, τ* =
//! `target`, τ_f = `floor` (the max-min part: the corner hexahedron's scaled Jacobian is τ times
//! the node line's tilt factor Δz/√(Δz² + |Δp|²), Δp the corner's in-plane move between slices,
//! which the transition cost charges, with |Δp| ≤ `max_disp`·Δz). The gap g is the corner's
//! first spacing along each side relative to the side's mean spacing: a corner's angle is π
//! minus the ring's turn over its two boundary edges, about κ·g·h on a stretch of curvature κ,
//! so where no offset turns by τ_f the corner gets the smallest g ≤ `max_gap` that does (the
//! other spacings of the side shrink to keep its length). Corner choice by turning angle
//! follows the habit of mapping-based meshers of putting the corners of a structured block at
//! the boundary's convex vertices (summary: `../shared/reference/untangling.md`, "Boundary
//! nodes that slide" and "Across slices"); the max-min weighting of the worst corner follows
//! Freitag and Plassmann (2000).

use super::{BoundaryError, BoundaryParams, BoundaryRing, closest_point, first_start, point_on};
use crate::geom::{Point2, cross2};
use crate::rings::Ring;

/// Tunables of the per-slice corner placement.
#[derive(Debug, Clone, PartialEq)]
pub struct CornerParams {
    /// Turn (sine) a corner should reach: sin 15°.
    pub target: f64,
    /// Largest offset of a corner from its equidistant position (after the common rotation),
    /// in spacings (further capped at 0.7 of a side).
    pub max_offset: f64,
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
    /// Turn (sine) below which a corner's deficit weighs `floor_weight` more: the max-min
    /// part of the cost (the hexahedron's corner SJ is this sine times the node line's tilt
    /// factor, and issue 9 asks for 0.1).
    pub floor: f64,
    /// Weight W_f of the deficit under `floor` (per unit of sine).
    pub floor_weight: f64,
    /// Largest common rotation of the corners, in sides.
    pub max_rotation: f64,
    /// Largest in-plane move of a corner between neighbouring slices relative to Δz.
    pub max_disp: f64,
    /// Largest corner gap (see `corner_gap`) a corner below `floor` may get.
    pub max_gap: f64,
    /// Cost of a corner gap per spacing above `corner_gap`.
    pub gap_weight: f64,
    /// Step of the corner gaps tried.
    pub gap_step: f64,
}

impl Default for CornerParams {
    fn default() -> Self {
        // W = 200: a deficit of sin 0.6° weighs as much as one spacing of offset. Floor 0.12,
        // offset weight 2 and gaps in steps of ¼ measured on the biceps (43 slices, fan and cdt
        // + circle 2) and the synth shapes: min SJ ≥ 0.12 everywhere, biceps rel. length std
        // 0.223–0.226 (floor 0.13: 0.257; offset weight 1: 0.233–0.236; gap weight 40: 0.264).
        CornerParams {
            target: super::IMPROVE_CORNER_TURN_TARGET,
            max_offset: 4.0,
            deficit_weight: 200.0,
            offset_weight: 2.0,
            change_weight: 2.0,
            corner_gap: 1.0,
            side_weight: 0.5,
            min_side: 0.5,
            rounds: 3,
            floor: 0.12,
            floor_weight: 5000.0,
            max_rotation: 1.5,
            max_disp: 1.0,
            max_gap: 3.0,
            gap_weight: 20.0,
            gap_step: 0.25,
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
    let dz: Vec<f64> =
        (0..rings.len()).map(|k| if k == 0 { 0.0 } else { rings[k].z - rings[k - 1].z }).collect();
    let stack = Stack { arcs: &arcs, h: &h, dz: &dz, corners, m, cp };
    let nc = corners.len();
    let side = m as f64 / nc as f64;
    let reach = cp.max_offset.min(0.7 * side);
    let mut offsets = vec![vec![0.0; rings.len()]; nc];
    // First a common rotation of all corners (sides stay equal): the frame that puts the
    // corners on the turning parts of the ring as a whole (up to `max_rotation` sides, so a
    // section that turns along z carries its corners with it); then per-corner offsets.
    let all: Vec<usize> = (0..nc).collect();
    let rot_states = (cp.max_rotation * side / STEP).floor() as i64;
    let rotation = stack.shift_path(&anchors, &offsets, &all, rot_states, None);
    for (a, (r, hk)) in anchors.iter_mut().zip(rotation.iter().zip(&h)) {
        *a += r * hk;
    }
    // Coordinate descent over moves of one, two or three neighbouring corners by a common
    // shift (a corner that must move towards a neighbour takes it along): each move's shifts
    // on all slices by dynamic programming over the cost of the whole configuration.
    let mut sets: Vec<Vec<usize>> = Vec::new();
    for size in 1..nc.min(4) {
        for q in 0..nc {
            sets.push((0..size).map(|r| (q + r) % nc).collect());
        }
    }
    let states = (2.0 * reach / STEP).floor() as i64;
    for _round in 0..cp.rounds {
        for set in &sets {
            let shift = stack.shift_path(&anchors, &offsets, set, states, Some(reach));
            for &q in set {
                for (o, s) in offsets[q].iter_mut().zip(&shift) {
                    *o += s;
                }
            }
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
            let d: Vec<f64> = offsets.iter().map(|o| o[k]).collect();
            let (_, _, gaps) = stack.config_gaps(k, anchors[k], &d);
            let points: Vec<Point2> =
                (0..m).map(|p| arcs[k].at(arc_of(p as f64, corners, &s, m, len, &gaps))).collect();
            BoundaryRing { index: ring.index, z: ring.z, points }
        })
        .collect())
}

/// Arc position of boundary parameter t: between the corners' parameters `c` (sorted,
/// c[0] = 0) and their arc positions `s` (the last side closing at s[0] + len), the first
/// parameter unit of side q `gaps[q]` mean spacings long and its last `gaps[q + 1]`, the rest
/// uniform.
fn arc_of(t: f64, c: &[f64], s: &[f64], m: usize, len: f64, gaps: &[f64]) -> f64 {
    let nc = c.len();
    let q = c.partition_point(|&x| x <= t).saturating_sub(1);
    let (c0, s0) = (c[q], s[q]);
    let (c1, s1) = if q + 1 < nc { (c[q + 1], s[q + 1]) } else { (m as f64, s[0] + len) };
    let p = c1 - c0;
    if p.is_nan() || p <= 0.0 {
        return s0;
    }
    let w = (s1 - s0) / p; // mean spacing of the side
    let u = t - c0;
    let (g0, g1) = (gaps[q], gaps[(q + 1) % nc]);
    if p <= 2.0 || (g0 == 1.0 && g1 == 1.0) {
        return s0 + u * w;
    }
    // The middle keeps a positive spacing.
    let (g0, g1) = (g0.min(0.45 * p), g1.min(0.45 * p));
    let mid = (p - g0 - g1) / (p - 2.0); // spacing of the middle units
    let a = if u <= 1.0 {
        u * g0
    } else if u >= p - 1.0 {
        p - (p - u) * g1
    } else {
        g0 + (u - 1.0) * mid
    };
    s0 + a * w
}

/// The turn of the ring at corner arc position `at` whose sides are `back` and `fwd`
/// parameter units long with spacings `hb` and `hf`, and the corner gap g that gives it: the
/// default gap, or where its turn is below the floor, the smallest larger gap (step ½, up to
/// `max_gap` and 0.4 of either side) that reaches the floor, else the one that turns most.
/// The corner's quad angle is π minus the turn between its two boundary edges, so longer
/// edges at the corner span more of a gently curved ring.
fn gap_turn(
    arc: &Arc,
    at: f64,
    back: f64,
    fwd: f64,
    hb: f64,
    hf: f64,
    cp: &CornerParams,
) -> (f64, f64) {
    let g0 = cp.corner_gap;
    let t0 = arc.turn2(at, g0 * hb, g0 * hf);
    let mut best = (t0, g0);
    let cap = cp.max_gap.min(0.4 * back.min(fwd));
    let mut g = g0 + cp.gap_step;
    while best.0 < cp.floor && g <= cap + 1e-9 {
        let t = arc.turn2(at, g * hb, g * hf);
        if t > best.0 {
            best = (t, g);
        }
        g += cp.gap_step;
    }
    best
}

/// Offsets on a grid of `STEP` spacings.
const STEP: f64 = 0.125;

/// The rings of a stack as the corner placement sees them.
struct Stack<'a, 'b> {
    arcs: &'a [Arc<'b>],
    /// Mean boundary-point spacing of each ring.
    h: &'a [f64],
    /// z of ring k minus z of ring k − 1 (0 for the first).
    dz: &'a [f64],
    corners: &'a [f64],
    m: usize,
    cp: &'a CornerParams,
}

impl Stack<'_, '_> {
    /// Cost of corner offsets `d` (spacings) on slice k with arc position `anchor` of
    /// parameter 0, and each corner's turn: per corner W·max(0, τ* − τ) + W_f·max(0, τ_f − τ)
    /// for the ring's turn τ there, measured with the spacings its two sides get, a·|d| and
    /// the sides' deviations from their equidistant length; infinite where a side is shorter
    /// than `min_side` of it.
    fn config(&self, k: usize, anchor: f64, d: &[f64]) -> (f64, Vec<f64>) {
        let (cost, turns, _) = self.config_gaps(k, anchor, d);
        (cost, turns)
    }

    /// [`Stack::config`] and each corner's gap (see [`gap_turn`]).
    fn config_gaps(&self, k: usize, anchor: f64, d: &[f64]) -> (f64, Vec<f64>, Vec<f64>) {
        let (cp, m, h) = (self.cp, self.m as f64, self.h[k]);
        let nc = self.corners.len();
        let c = self.corners;
        let mut cost = 0.0;
        let mut turns = vec![0.0; nc];
        let mut gaps = vec![cp.corner_gap; nc];
        for q in 0..nc {
            let (qp, qn) = ((q + nc - 1) % nc, (q + 1) % nc);
            // Nominal sides in parameter units (the last closes the ring), then the actual.
            let wrap = |x: f64| if x <= 0.0 { x + m } else { x };
            let (pb, pf) = (wrap(c[q] - c[qp]), wrap(c[qn] - c[q]));
            let (back, fwd) = (pb + d[q] - d[qp], pf + d[qn] - d[q]);
            if back < cp.min_side * pb || fwd < cp.min_side * pf {
                return (f64::INFINITY, turns, gaps);
            }
            let at = anchor + (c[q] + d[q]) * h;
            let (t, g) = gap_turn(&self.arcs[k], at, back, fwd, back / pb * h, fwd / pf * h, cp);
            turns[q] = t;
            gaps[q] = g;
            cost += cp.gap_weight * (g - cp.corner_gap)
                + cp.deficit_weight * (cp.target - t).max(0.0)
                + cp.floor_weight * (cp.floor - t).max(0.0)
                + cp.offset_weight * d[q].abs()
                + cp.side_weight * (fwd - pf).abs();
        }
        (cost, turns, gaps)
    }

    /// Shifts s_k = i·STEP, |i| ≤ `states`, of the corners in `set` on every slice (the
    /// others stay), minimising Σ_k config cost + Σ_k transition cost by dynamic programming
    /// over the slices. A transition costs b per spacing a corner moves in the plane and the
    /// floor deficit its hexahedra gain from the tilt of its node line, τ·Δz/√(Δz² + |Δp|²)
    /// (the scaled Jacobian of a hexahedron at the corner); a corner may move at most
    /// `max_disp`·Δz. With `reach`, no offset may exceed it. Zero shifts when no path exists.
    fn shift_path(
        &self,
        anchors: &[f64],
        offsets: &[Vec<f64>],
        set: &[usize],
        states: i64,
        reach: Option<f64>,
    ) -> Vec<f64> {
        let nz = anchors.len();
        let w = (2 * states + 1) as usize;
        let s_of = |i: usize| (i as i64 - states) as f64 * STEP;
        let mut local = vec![vec![f64::INFINITY; w]; nz];
        let mut corner = vec![vec![Vec::new(); w]; nz]; // (turn, point) of each corner in set
        for k in 0..nz {
            for i in 0..w {
                let mut d: Vec<f64> = offsets.iter().map(|o| o[k]).collect();
                for &q in set {
                    d[q] += s_of(i);
                }
                if reach.is_some_and(|r| set.iter().any(|&q| d[q].abs() > r + 1e-9)) {
                    continue;
                }
                let (cost, turns) = self.config(k, anchors[k], &d);
                if cost.is_finite() {
                    local[k][i] = cost;
                    corner[k][i] = set
                        .iter()
                        .map(|&q| {
                            let at = anchors[k] + (self.corners[q] + d[q]) * self.h[k];
                            (turns[q], self.arcs[k].at(at))
                        })
                        .collect();
                }
            }
        }
        let (cp, f) = (self.cp, self.cp.floor);
        let transition = |k: usize, j: usize, i: usize| {
            let mut c = 0.0;
            let dz = self.dz[k];
            for (a, b) in corner[k - 1][j].iter().zip(&corner[k][i]) {
                let disp = (b.1 - a.1).norm();
                if disp > cp.max_disp * dz {
                    return f64::INFINITY;
                }
                let tilt = dz / (dz * dz + disp * disp).sqrt();
                c += cp.change_weight * disp / self.h[k];
                for t in [a.0, b.0] {
                    c += cp.floor_weight * ((f - t * tilt).max(0.0) - (f - t).max(0.0));
                }
            }
            c
        };
        let mut cost = local[0].clone();
        let mut from = vec![vec![0usize; w]; nz];
        for k in 1..nz {
            let mut next = vec![f64::INFINITY; w];
            for i in 0..w {
                if !local[k][i].is_finite() {
                    continue;
                }
                let (mut best, mut arg) = (f64::INFINITY, states as usize);
                for (j, cj) in cost.iter().enumerate() {
                    if cj.is_finite() {
                        let c = cj + transition(k, j, i);
                        if c < best {
                            (best, arg) = (c, j);
                        }
                    }
                }
                next[i] = best + local[k][i];
                from[k][i] = arg;
            }
            cost = next;
        }
        // Ties keep the current offsets (shift 0).
        let zero = states as usize;
        let mut i = (0..w).fold(zero, |b, a| if cost[a] < cost[b] { a } else { b });
        if !cost[i].is_finite() {
            return vec![0.0; nz];
        }
        let mut out = vec![0.0; nz];
        for k in (0..nz).rev() {
            out[k] = s_of(i);
            i = from[k][i];
        }
        out
    }
}
