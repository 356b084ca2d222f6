//! Stage `boundary` [seed 1.4.1]: m equidistant points on every ring, start points aligned
//! from ring to ring. (Skeleton: being implemented.)

use crate::geom::Point2;

pub mod corners;

/// The boundary points of one slice: `points.len()` points equidistant in arc length along
/// the ring, counter-clockwise, `points[0]` the start point. Boundary point k has boundary
/// parameter t = k; a point at fraction α along the edge (k, k+1) has t = k + α.
#[derive(Debug, Clone, PartialEq)]
pub struct BoundaryRing {
    /// Slice index (0 = bottom).
    pub index: usize,
    /// Height of the slice plane.
    pub z: f64,
    pub points: Vec<Point2>,
}

impl BoundaryRing {
    /// The point on the boundary polygon at boundary parameter t (taken modulo the point
    /// count), by linear interpolation along the edge.
    pub fn at(&self, t: f64) -> Point2 {
        let n = self.points.len();
        let t = t.rem_euclid(n as f64);
        let k = (t.floor() as usize).min(n - 1);
        let a = t - k as f64;
        let p = self.points[k];
        if a == 0.0 {
            return p;
        }
        let q = self.points[(k + 1) % n];
        p + (q - p) * a
    }
}

use crate::geom::Vector2;
use crate::rings::Ring;

/// Options of the boundary sampling.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct BoundaryParams {
    /// Boundary points per ring, m [seed 1.4.1].
    pub points_per_ring: usize,
    /// The plane x = x̂ that fixes the first ring's start point. `None`: chosen
    /// automatically (see [`sample`]); the seed tunes x̂ by eye.
    pub start_x: Option<f64>,
    /// Boundary parameters of the grid corners of the slice grid (for an n × n grid on m
    /// boundary points: k·m/4, k = 0..4; fractional when 4 ∤ m, the corner then sits on an
    /// edge). They steer the automatic x̂ and the per-slice drift.
    pub grid_corners: Vec<f64>,
}

/// Candidate planes x = x̂ tried by the automatic start-point choice.
pub const START_CANDIDATES: usize = 200;

/// Why boundary points could not be placed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BoundaryError {
    #[error(
        "slice {index} at z = {z}: the start plane x = {x} does not cut the ring \
         (x ∈ [{}, {}]); choose mesh.start_x inside that range",
        *min as f32,
        *max as f32
    )]
    StartPlaneMisses { index: usize, z: f64, x: f64, min: f64, max: f64 },
    #[error("need at least 3 boundary points per ring, got {0}")]
    TooFewPoints(usize),
}

/// Places `points_per_ring` equidistant points on every ring [seed 1.4.1].
///
/// Start points: on the first (bottom) ring, the lower-y intersection of the ring with the
/// plane x = x̂ (the seed's second condition); on every further ring, the point of the ring
/// closest to the previous ring's start point — a plumb foot on one of its edges or a vertex
/// (the first condition). From the start point, points follow counter-clockwise at arc-length
/// spacing L/m, L the ring's length.
///
/// Without a given x̂, it is chosen so that the boundary points that become grid corners turn
/// as convexly as possible on every ring: among [`START_CANDIDATES`] planes across the first
/// ring (and its centroid), the one maximizing the smallest turn (sine of the turning angle)
/// at a grid-corner point over all rings; ties go to the plane nearest the centroid. A grid
/// corner is a quad corner whose two edges are boundary edges, so a reflex or straight turn
/// there makes the hexahedra above and below it inverted or degenerate whatever the interior
/// nodes do. Without grid corners (e.g. the polar scheme), x̂ is the first ring's centroid.
pub fn sample(rings: &[Ring], params: &BoundaryParams) -> Result<Vec<BoundaryRing>, BoundaryError> {
    sample_for_corners(rings, params, CORNER_TURN_TARGET)
}

/// [`sample`] with the corner turn that stops the per-slice drift of the start point (see
/// [`sample_with_drift`]): `--improve` asks for sin 15° ([`IMPROVE_CORNER_TURN_TARGET`]),
/// since its quality pass cannot open a grid corner that sits on a flat stretch.
pub fn sample_for_corners(
    rings: &[Ring],
    params: &BoundaryParams,
    corner_target: f64,
) -> Result<Vec<BoundaryRing>, BoundaryError> {
    let m = params.points_per_ring;
    if m < 3 {
        return Err(BoundaryError::TooFewPoints(m));
    }
    let Some(first) = rings.first() else { return Ok(Vec::new()) };
    let centroid_x = crate::geom::polygon_centroid(&first.points).x;
    let x = match params.start_x {
        Some(x) => x,
        None if params.grid_corners.is_empty() => centroid_x,
        None => best_start_x(rings, m, &params.grid_corners, centroid_x),
    };
    let start = first_start(first, Some(x))?;
    if params.grid_corners.is_empty() {
        return sample_from(rings, m, start);
    }
    Ok(sample_with_drift(rings, m, start, &params.grid_corners, corner_target))
}

/// Per-slice corner choice: the largest drift of the start point from the seed's
/// continuation point, in boundary-point spacings.
pub const MAX_DRIFT: f64 = 5.0;
/// Largest change of the drift from one slice to the next, in spacings (continuity).
pub const DRIFT_STEP: f64 = 0.25;
/// Drift candidates per slice on each side of the previous drift.
const DRIFT_CANDIDATES: usize = 10;
/// Corner turn (sine of the turning angle) below which the default sampling drifts the start
/// point: sin 1.15° (0.02), i.e. only where a corner is reflex or nearly straight (measured on
/// the biceps: a target of sin 15° moved the corners on most slices and raised
/// rel_length_std from 0.236 to 0.252).
pub const CORNER_TURN_TARGET: f64 = 0.02;
/// The corner turn target of `--improve`: sin 15°.
pub const IMPROVE_CORNER_TURN_TARGET: f64 = 0.258_819_045_102_520_76;

/// Like [`sample_from`], but every ring's points start a drift d_k (in spacings L/m) past the
/// seed's continuation point, chosen per slice so that the grid-corner points turn convexly
/// (issue 9: one start plane for all slices left some slices with a reflex grid corner, whose
/// quad no interior move can fix). d_k stays within [`DRIFT_STEP`] of d_{k−1} (the corners
/// move continuously from slice to slice) and within ±[`MAX_DRIFT`]; among the candidates the
/// one with the largest min(corner turn, [`CORNER_TURN_TARGET`]) wins, ties going to the
/// smallest drift and then the smallest change, so slices whose corners already turn well
/// keep (or return step by step to) the seed's points. Where no candidate in the step
/// window reaches half the target, the whole drift window is searched.
fn sample_with_drift(
    rings: &[Ring],
    m: usize,
    start: OnRing,
    corners: &[f64],
    target: f64,
) -> Vec<BoundaryRing> {
    let mut out: Vec<BoundaryRing> = Vec::with_capacity(rings.len());
    let mut anchor_prev: Option<Point2> = None;
    let mut drift = 0.0f64;
    for ring in rings {
        let anchor = match anchor_prev {
            None => start,
            Some(p) => closest_point(&ring.points, p),
        };
        anchor_prev = Some(point_on(&ring.points, anchor));
        let h = crate::geom::perimeter(&ring.points) / m as f64;
        let mut best: Option<(f64, f64, f64, Vec<Point2>)> = None; // (score, change, drift, pts)
        for c in 0..=2 * DRIFT_CANDIDATES {
            let step = DRIFT_STEP * (c as f64 - DRIFT_CANDIDATES as f64) / DRIFT_CANDIDATES as f64;
            let d = (drift + step).clamp(-MAX_DRIFT, MAX_DRIFT);
            let pts = equidistant(&ring.points, advance(&ring.points, anchor, d * h), m);
            let score = corner_turn(&pts, corners).min(target);
            let change = (d - drift).abs();
            let better = match &best {
                None => true,
                Some((bs, bc, bd, _)) => {
                    score > bs + 1e-12
                        || (score >= bs - 1e-12
                            && (d.abs() < bd.abs() - 1e-12
                                || (d.abs() <= bd.abs() + 1e-12 && change < bc - 1e-12)))
                }
            };
            if better {
                best = Some((score, change, d, pts));
            }
        }
        if best.as_ref().is_some_and(|b| b.0 < 0.5 * CORNER_TURN_TARGET) {
            // Still a poor corner: search the whole drift window, continuity yields.
            let steps = (MAX_DRIFT / DRIFT_STEP * 2.0).ceil() as i64;
            for c in -steps..=steps {
                let d = c as f64 * MAX_DRIFT / steps as f64;
                let pts = equidistant(&ring.points, advance(&ring.points, anchor, d * h), m);
                let score = corner_turn(&pts, corners).min(target);
                let change = (d - drift).abs();
                if best.as_ref().is_some_and(|b| {
                    score > b.0 + 1e-12 || (score >= b.0 - 1e-12 && change < b.1 - 1e-12)
                }) {
                    best = Some((score, change, d, pts));
                }
            }
        }
        let (_, _, d, points) = best.expect("at least one drift candidate");
        drift = d;
        out.push(BoundaryRing { index: ring.index, z: ring.z, points });
    }
    out
}

/// The point at a position on a closed polygon.
fn point_on(pts: &[Point2], at: OnRing) -> Point2 {
    let n = pts.len();
    pts[at.edge] + (pts[(at.edge + 1) % n] - pts[at.edge]) * at.s
}

/// The position `dist` (may be negative) further counter-clockwise along the closed polygon.
fn advance(pts: &[Point2], at: OnRing, dist: f64) -> OnRing {
    let n = pts.len();
    let len = |e: usize| (pts[(e + 1) % n] - pts[e]).norm();
    let total: f64 = (0..n).map(len).sum();
    if total.is_nan() || total <= 0.0 {
        return at;
    }
    let mut left = dist.rem_euclid(total) + at.s * len(at.edge);
    let mut e = at.edge;
    for _ in 0..=n {
        let l = len(e);
        if left <= l {
            return OnRing { edge: e, s: if l > 0.0 { left / l } else { 0.0 } };
        }
        left -= l;
        e = (e + 1) % n;
    }
    at
}

fn sample_from(
    rings: &[Ring],
    m: usize,
    start: OnRing,
) -> Result<Vec<BoundaryRing>, BoundaryError> {
    let mut out: Vec<BoundaryRing> = Vec::with_capacity(rings.len());
    for ring in rings {
        let start = match out.last() {
            None => start,
            Some(prev) => closest_point(&ring.points, prev.points[0]),
        };
        out.push(BoundaryRing {
            index: ring.index,
            z: ring.z,
            points: equidistant(&ring.points, start, m),
        });
    }
    Ok(out)
}

/// The automatic x̂ (see [`sample`]).
fn best_start_x(rings: &[Ring], m: usize, corners: &[f64], centroid_x: f64) -> f64 {
    let (lo, hi) = rings[0]
        .points
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| (a.min(p.x), b.max(p.x)));
    let mut candidates: Vec<f64> = (0..START_CANDIDATES)
        .map(|c| lo + (hi - lo) * (c as f64 + 0.5) / START_CANDIDATES as f64)
        .collect();
    candidates.push(centroid_x);
    let mut best = (f64::NEG_INFINITY, f64::INFINITY, centroid_x); // (score, distance, x)
    for x in candidates {
        let Ok(start) = first_start(&rings[0], Some(x)) else { continue };
        let Ok(sampled) = sample_from(rings, m, start) else { continue };
        let score =
            sampled.iter().map(|b| corner_turn(&b.points, corners)).fold(f64::INFINITY, f64::min);
        let dist = (x - centroid_x).abs();
        if score > best.0 + 1e-12 || (score >= best.0 - 1e-12 && dist < best.1) {
            best = (score, dist, x);
        }
    }
    best.2
}

/// Smallest sine of the turning angle at the given boundary parameters (positive: convex):
/// at parameter t, the turn from p(t − 1) → p(t) to p(t) → p(t + 1), p linear along the
/// edges. At a boundary point (integer t) this is the polygon's turn there; at a corner on
/// an edge (4 ∤ m) it is the turn of the chords over the vertices next to it, so a corner in
/// the middle of a straight stretch scores 0 (issue 9: `--points-per-ring 41` left such
/// corners undetected and the quads at them flat).
fn corner_turn(p: &[Point2], corners: &[f64]) -> f64 {
    let n = p.len();
    let at = |t: f64| {
        let t = t.rem_euclid(n as f64);
        let k = (t.floor() as usize).min(n - 1);
        let a = t - k as f64;
        if a == 0.0 { p[k] } else { p[k] + (p[(k + 1) % n] - p[k]) * a }
    };
    corners
        .iter()
        .map(|&t| {
            let (a, b, c) = (at(t - 1.0), at(t), at(t + 1.0));
            let (u, v) = (b - a, c - b);
            let d = u.norm() * v.norm();
            if d > 0.0 { crate::geom::cross2(u, v) / d } else { -1.0 }
        })
        .fold(f64::INFINITY, f64::min)
}

/// Position on a closed polygon: edge `edge` (from vertex edge to edge+1), parameter `s` ∈ [0,1].
#[derive(Debug, Clone, Copy, PartialEq)]
struct OnRing {
    edge: usize,
    s: f64,
}

fn first_start(ring: &Ring, start_x: Option<f64>) -> Result<OnRing, BoundaryError> {
    let pts = &ring.points;
    let x = start_x.unwrap_or_else(|| crate::geom::polygon_centroid(pts).x);
    let n = pts.len();
    let mut best: Option<(f64, OnRing)> = None;
    for e in 0..n {
        let (p, q) = (pts[e], pts[(e + 1) % n]);
        // Half-open in x so a vertex on the plane is counted by exactly one of its edges.
        if (p.x <= x) == (q.x <= x) {
            continue;
        }
        let s = (x - p.x) / (q.x - p.x);
        let y = p.y + s * (q.y - p.y);
        if best.is_none_or(|(by, _)| y < by) {
            best = Some((y, OnRing { edge: e, s }));
        }
    }
    best.map(|b| b.1).ok_or_else(|| {
        let (min, max) = pts
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| (a.min(p.x), b.max(p.x)));
        BoundaryError::StartPlaneMisses { index: ring.index, z: ring.z, x, min, max }
    })
}

/// The point of the closed polygon nearest to `target`: the plumb foot p + t·u on the edge
/// with t = (v·u)/|u|² clamped to the edge [seed 1.4.1].
fn closest_point(pts: &[Point2], target: Point2) -> OnRing {
    let n = pts.len();
    let mut best = (f64::INFINITY, OnRing { edge: 0, s: 0.0 });
    for e in 0..n {
        let (p, q) = (pts[e], pts[(e + 1) % n]);
        let u: Vector2 = q - p;
        let len2 = u.norm_squared();
        let s = if len2 > 0.0 { ((target - p).dot(&u) / len2).clamp(0.0, 1.0) } else { 0.0 };
        let d = (p + u * s - target).norm_squared();
        if d < best.0 {
            best = (d, OnRing { edge: e, s });
        }
    }
    best.1
}

/// `m` points at arc-length spacing L/m along the closed ccw polygon, counter-clockwise from
/// the polygon's point nearest to `target` (the seed's first start-point condition): how
/// [`sample`] continues a ring, for stages that build rings one at a time.
pub fn equidistant_from(pts: &[Point2], target: Point2, m: usize) -> Vec<Point2> {
    equidistant(pts, closest_point(pts, target), m)
}

/// `m` points at arc-length spacing L/m along the closed polygon, counter-clockwise from `start`.
fn equidistant(pts: &[Point2], start: OnRing, m: usize) -> Vec<Point2> {
    let n = pts.len();
    let lengths: Vec<f64> = (0..n).map(|e| (pts[(e + 1) % n] - pts[e]).norm()).collect();
    let total: f64 = lengths.iter().sum();
    let h = total / m as f64;
    let mut out = Vec::with_capacity(m);
    let point = |e: usize, s: f64| pts[e] + (pts[(e + 1) % n] - pts[e]) * s;
    out.push(point(start.edge, start.s));
    // Walk edges from the start position; `left` = arc length still to go to the next sample.
    let mut e = start.edge;
    let mut pos = start.s * lengths[e]; // arc position within edge e
    let mut left = h;
    while out.len() < m {
        let rest = lengths[e] - pos;
        if left <= rest && lengths[e] > 0.0 {
            pos += left;
            out.push(point(e, pos / lengths[e]));
            left = h;
        } else {
            left -= rest;
            e = (e + 1) % n;
            pos = 0.0;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn circle(index: usize, z: f64, n: usize, r: f64, phase: f64) -> Ring {
        let points = (0..n)
            .map(|k| {
                let a = phase + std::f64::consts::TAU * k as f64 / n as f64;
                Point2::new(r * a.cos(), r * a.sin())
            })
            .collect();
        Ring { index, z, points }
    }

    #[test]
    fn points_are_equidistant_and_start_below_the_centre() {
        let rings = vec![circle(0, 0.0, 400, 2.0, 0.1), circle(1, 1.0, 400, 2.0, 0.3)];
        let b =
            sample(&rings, &BoundaryParams { points_per_ring: 16, ..Default::default() }).unwrap();
        let p = &b[0].points;
        assert_eq!(p.len(), 16);
        // Start: x = 0 (centroid), lower y.
        assert!(p[0].x.abs() < 1e-9 && p[0].y < -1.99, "{:?}", p[0]);
        // Counter-clockwise: the second point has positive x.
        assert!(p[1].x > 0.0);
        let d: Vec<f64> = (0..16).map(|k| (p[(k + 1) % 16] - p[k]).norm()).collect();
        let (lo, hi) = d.iter().fold((f64::INFINITY, 0.0f64), |(a, b), &x| (a.min(x), b.max(x)));
        assert!(hi - lo < 1e-3, "{lo} {hi}");
        // Second ring starts at the plumb foot of the first start point.
        assert!((b[1].points[0] - p[0]).norm() < 1e-3);
    }

    #[test]
    fn start_plane_outside_is_an_error() {
        let rings = vec![circle(0, 5.0, 40, 1.0, 0.0)];
        let e = sample(
            &rings,
            &BoundaryParams { points_per_ring: 8, start_x: Some(3.0), grid_corners: vec![] },
        )
        .unwrap_err();
        assert!(e.to_string().contains("x ∈ [-1"), "{e}");
    }

    #[test]
    fn at_interpolates_and_wraps() {
        let r = BoundaryRing {
            index: 0,
            z: 0.0,
            points: vec![
                Point2::new(0., 0.),
                Point2::new(1., 0.),
                Point2::new(1., 1.),
                Point2::new(0., 1.),
            ],
        };
        assert_eq!(r.at(0.5), Point2::new(0.5, 0.0));
        assert_eq!(r.at(3.5), Point2::new(0.0, 0.5));
        assert_eq!(r.at(4.0), Point2::new(0.0, 0.0));
    }
}
