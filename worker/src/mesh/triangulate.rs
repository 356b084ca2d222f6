//! Stage `triangulate` [seed 1.4.2]: triangulates one slice, the polygon enclosed by a
//! [`BoundaryRing`], by one of the seed's three methods.
//!
//! * [`Triangulation::Hull`] — Delaunay triangulation of the boundary points alone, i.e. of
//!   their convex hull (the seed's SciPy/Quickhull method). No vertices are added; on concave
//!   slices triangles lie outside the slice, which is what the seed's study shows.
//! * [`Triangulation::Cdt`] — constrained Delaunay triangulation with the ring edges as
//!   constraints, refined (minimum angle, maximum area) with spade, like the seed's use of
//!   Shewchuk's Triangle (`pqa<A>`); refinement may add vertices inside and on the boundary.
//! * [`Triangulation::Fan`] — one centre vertex and the "pie chart" of triangles to the ring.
//!
//! The ring is validated first: at least 3 finite points forming a simple counter-clockwise
//! polygon. Every method returns the ring's points as vertices `0..n` (vertex k = ring point
//! k) and lists every vertex on the boundary with its boundary parameter t (see
//! [`BoundaryVertex`]), which the `harmonic` stage turns into Dirichlet data.

// `!(x > 0.0)` is deliberate throughout: unlike `x <= 0.0` it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use crate::boundary::BoundaryRing;
use crate::geom::{Aabb2, Point2, orient2d, polygon_area, polygon_centroid, vertex_mean};
pub use myomesh_proto::spec::Triangulation;
use spade::handles::FixedVertexHandle;
use spade::{
    AngleLimit, ConstrainedDelaunayTriangulation, DelaunayTriangulation, HasPosition,
    RefinementParameters, Triangulation as _,
};
use thiserror::Error;

/// A vertex on the slice boundary and its boundary parameter t ∈ [0, n_ring): ring point k
/// has t = k, a vertex inserted at fraction α along the edge (k, k+1) has t = k + α.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoundaryVertex {
    pub vertex: u32,
    pub t: f64,
}

/// A triangulation of one slice.
#[derive(Debug, Clone, PartialEq)]
pub struct SliceTriangulation {
    /// Vertices: the ring's boundary points first (vertex k = boundary point k), then any
    /// vertices the method added (on the boundary or inside).
    pub points: Vec<Point2>,
    /// Triangles, counter-clockwise.
    pub triangles: Vec<[u32; 3]>,
    /// Every vertex that carries Dirichlet data, sorted by t.
    pub boundary: Vec<BoundaryVertex>,
    /// Number of ring boundary points (the first `n_ring` vertices).
    pub n_ring: usize,
}

/// Tunables of the triangulation methods.
#[derive(Debug, Clone, PartialEq)]
pub struct TriangulateParams {
    /// Minimum angle of the refined constrained Delaunay triangulation, degrees (seed 1.4.2: 20°).
    pub min_angle_deg: f64,
    /// Largest triangle area of the refinement = bounding-box area / this factor
    /// (the original's `maxAreaFactor`, C++ default 100).
    pub max_area_factor: f64,
    /// Budget of vertices the refinement may add; exceeding it is an error, not a silent stop.
    pub max_additional_vertices: usize,
    /// A fan triangle is accepted when its area is at least this fraction of the mean fan
    /// triangle area (slice area / n). Below it the centre is moved into the polygon's kernel.
    /// Default 1e-6: only guards against (near-)degenerate or inverted triangles; the seed's
    /// centre of gravity is kept whenever it gives a valid fan.
    pub fan_min_area_fraction: f64,
}

impl Default for TriangulateParams {
    fn default() -> Self {
        TriangulateParams {
            min_angle_deg: 20.0,
            max_area_factor: 100.0,
            max_additional_vertices: 200_000,
            fan_min_area_fraction: 1e-6,
        }
    }
}

/// Why a slice could not be triangulated. Every variant names the slice (`index`, `z`).
#[derive(Debug, Clone, PartialEq, Error)]
pub enum TriangulateError {
    #[error("slice {index} (z = {z}): a ring needs at least 3 points, got {count}")]
    TooFewPoints { index: usize, z: f64, count: usize },
    #[error("slice {index} (z = {z}): boundary point {point} is not finite")]
    NonFinite { index: usize, z: f64, point: usize },
    #[error("slice {index} (z = {z}): boundary edge {edge} has zero length")]
    DegenerateEdge { index: usize, z: f64, edge: usize },
    #[error(
        "slice {index} (z = {z}): the ring is not counter-clockwise (signed area {area}); \
         the boundary stage must orient rings counter-clockwise"
    )]
    NotCounterClockwise { index: usize, z: f64, area: f64 },
    #[error("slice {index} (z = {z}): the ring intersects itself (edges {edge_a} and {edge_b})")]
    SelfIntersecting { index: usize, z: f64, edge_a: usize, edge_b: usize },
    #[error(
        "slice {index} (z = {z}): the slice is not star-shaped (its kernel is empty), so no \
         centre fan exists; use --triangulation cdt"
    )]
    NotStarShaped { index: usize, z: f64 },
    #[error(
        "slice {index} (z = {z}): Delaunay refinement needed more than {budget} additional \
         vertices; raise the budget, lower the minimum angle or the max-area factor"
    )]
    RefinementIncomplete { index: usize, z: f64, budget: usize },
    #[error("slice {index} (z = {z}): invalid triangulation parameter {field} = {value}")]
    InvalidParams { index: usize, z: f64, field: &'static str, value: f64 },
    #[error("slice {index} (z = {z}): triangulation failed: {message}")]
    Internal { index: usize, z: f64, message: String },
}

/// Triangulates the slice enclosed by `ring` with `method` [seed 1.4.2].
///
/// Output vertices `0..n` are the ring points; triangles are counter-clockwise; `boundary`
/// lists every vertex carrying Dirichlet data with its boundary parameter t, sorted by t.
pub fn triangulate(
    ring: &BoundaryRing,
    method: Triangulation,
    params: &TriangulateParams,
) -> Result<SliceTriangulation, TriangulateError> {
    validate_ring(ring)?;
    let tri = match method {
        Triangulation::Hull => hull(ring)?,
        Triangulation::Cdt => cdt(ring, params)?,
        Triangulation::Fan => fan(ring, params)?,
    };
    tri.sanity_check().map_err(|message| internal(ring, message))?;
    Ok(tri)
}

impl SliceTriangulation {
    /// Checks the invariants: indices in range, triangles counter-clockwise with positive
    /// area, `boundary` strictly sorted by t ∈ [0, n_ring) with ring vertex k at t = k.
    pub fn sanity_check(&self) -> Result<(), String> {
        let nv = self.points.len();
        if self.n_ring < 3 || self.n_ring > nv {
            return Err(format!("n_ring = {} with {nv} vertices", self.n_ring));
        }
        if let Some(v) = self.points.iter().position(|p| !(p.x.is_finite() && p.y.is_finite())) {
            return Err(format!("vertex {v} is not finite"));
        }
        for (f, t) in self.triangles.iter().enumerate() {
            if t.iter().any(|&v| v as usize >= nv) {
                return Err(format!("triangle {f} {t:?} has an index ≥ {nv}"));
            }
            let [a, b, c] = t.map(|v| self.points[v as usize]);
            if !(orient2d(a, b, c) > 0.0) {
                return Err(format!("triangle {f} {t:?} is not counter-clockwise"));
            }
        }
        let mut ring_seen = 0;
        for (i, b) in self.boundary.iter().enumerate() {
            if b.vertex as usize >= nv || !(b.t >= 0.0 && b.t < self.n_ring as f64) {
                return Err(format!("boundary entry {i} {b:?} out of range"));
            }
            if i > 0 && !(b.t > self.boundary[i - 1].t) {
                return Err(format!("boundary not strictly sorted by t at entry {i}"));
            }
            if (b.vertex as usize) < self.n_ring {
                if b.t != b.vertex as f64 {
                    return Err(format!("ring vertex {} has t = {}", b.vertex, b.t));
                }
                ring_seen += 1;
            }
        }
        if ring_seen != self.n_ring {
            return Err(format!("{ring_seen} of {} ring vertices on the boundary", self.n_ring));
        }
        Ok(())
    }

    /// [`SliceTriangulation::sanity_check`] plus: the first `n_ring` vertices are exactly the
    /// points of `ring`.
    pub fn sanity_check_against(&self, ring: &BoundaryRing) -> Result<(), String> {
        self.sanity_check()?;
        if self.n_ring != ring.points.len() || self.points[..self.n_ring] != ring.points[..] {
            return Err("the first n_ring vertices are not the ring's points".into());
        }
        Ok(())
    }
}

/// Checks that the ring is a simple counter-clockwise polygon of ≥ 3 finite points.
fn validate_ring(ring: &BoundaryRing) -> Result<(), TriangulateError> {
    let (index, z) = (ring.index, ring.z);
    let p = &ring.points;
    let n = p.len();
    if n < 3 {
        return Err(TriangulateError::TooFewPoints { index, z, count: n });
    }
    if let Some(point) = p.iter().position(|q| !(q.x.is_finite() && q.y.is_finite())) {
        return Err(TriangulateError::NonFinite { index, z, point });
    }
    if let Some(edge) = (0..n).find(|&k| p[k] == p[(k + 1) % n]) {
        return Err(TriangulateError::DegenerateEdge { index, z, edge });
    }
    if let Some((edge_a, edge_b)) = find_self_intersection(p) {
        return Err(TriangulateError::SelfIntersecting { index, z, edge_a, edge_b });
    }
    let area = polygon_area(p);
    if !(area > 0.0) {
        return Err(TriangulateError::NotCounterClockwise { index, z, area });
    }
    Ok(())
}

/// First pair of ring edges (k, k+1) that intersect other than at their shared end point,
/// found by a sweep over the edges sorted by their smallest x: O(n log n + candidate pairs).
fn find_self_intersection(p: &[Point2]) -> Option<(usize, usize)> {
    let n = p.len();
    let seg = |k: usize| (p[k], p[(k + 1) % n]);
    let xmin = |k: usize| p[k].x.min(p[(k + 1) % n].x);
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| xmin(a).total_cmp(&xmin(b)).then(a.cmp(&b)));
    let mut found: Option<(usize, usize)> = None;
    for (oi, &a) in order.iter().enumerate() {
        let (a0, a1) = seg(a);
        let xmax = a0.x.max(a1.x);
        for &b in &order[oi + 1..] {
            if xmin(b) > xmax {
                break;
            }
            let (b0, b1) = seg(b);
            let hit = if (a + 1) % n == b {
                folds_back(a0, a1, b1)
            } else if (b + 1) % n == a {
                folds_back(b0, b1, a1)
            } else {
                segments_touch(a0, a1, b0, b1)
            };
            if hit {
                let pair = (a.min(b), a.max(b));
                // Report the smallest pair so that the message is deterministic.
                found = Some(found.map_or(pair, |f| f.min(pair)));
            }
        }
    }
    found
}

/// Adjacent edges (a, b), (b, c) overlap iff c lies on the line through a, b and turns back.
fn folds_back(a: Point2, b: Point2, c: Point2) -> bool {
    orient2d(a, b, c) == 0.0 && (b - a).dot(&(c - b)) < 0.0
}

/// Whether the closed segments [a, b] and [c, d] share a point.
fn segments_touch(a: Point2, b: Point2, c: Point2, d: Point2) -> bool {
    let o1 = orient2d(a, b, c);
    let o2 = orient2d(a, b, d);
    let o3 = orient2d(c, d, a);
    let o4 = orient2d(c, d, b);
    if o1 * o2 < 0.0 && o3 * o4 < 0.0 {
        return true;
    }
    let on = |p: Point2, q: Point2, r: Point2| {
        r.x >= p.x.min(q.x) && r.x <= p.x.max(q.x) && r.y >= p.y.min(q.y) && r.y <= p.y.max(q.y)
    };
    (o1 == 0.0 && on(a, b, c))
        || (o2 == 0.0 && on(a, b, d))
        || (o3 == 0.0 && on(c, d, a))
        || (o4 == 0.0 && on(c, d, b))
}

fn internal(ring: &BoundaryRing, message: impl Into<String>) -> TriangulateError {
    TriangulateError::Internal { index: ring.index, z: ring.z, message: message.into() }
}

/// A spade vertex that remembers which ring point it is (`u32::MAX` for vertices added by
/// refinement), so that the vertex numbering never depends on spade's handle order.
#[derive(Debug, Clone, Copy)]
struct Vtx {
    pos: spade::Point2<f64>,
    ring: u32,
}

const ADDED: u32 = u32::MAX;

impl HasPosition for Vtx {
    type Scalar = f64;
    fn position(&self) -> spade::Point2<f64> {
        self.pos
    }
}

impl From<spade::Point2<f64>> for Vtx {
    fn from(pos: spade::Point2<f64>) -> Self {
        Vtx { pos, ring: ADDED }
    }
}

fn ring_vertices(ring: &BoundaryRing) -> Vec<Vtx> {
    let v = ring.points.iter().enumerate();
    v.map(|(k, p)| Vtx { pos: spade::Point2::new(p.x, p.y), ring: k as u32 }).collect()
}

fn to_point(p: spade::Point2<f64>) -> Point2 {
    Point2::new(p.x, p.y)
}

/// Every ring point at its own parameter t = k.
fn ring_boundary(n: usize) -> Vec<BoundaryVertex> {
    (0..n).map(|k| BoundaryVertex { vertex: k as u32, t: k as f64 }).collect()
}

/// Method 1: Delaunay triangulation of the ring points (their convex hull). All ring points
/// are Dirichlet vertices, also those inside the hull.
fn hull(ring: &BoundaryRing) -> Result<SliceTriangulation, TriangulateError> {
    let n = ring.points.len();
    let dt = DelaunayTriangulation::<Vtx>::bulk_load_stable(ring_vertices(ring))
        .map_err(|e| internal(ring, format!("Delaunay triangulation: {e:?}")))?;
    if dt.num_vertices() != n {
        return Err(internal(ring, "duplicate boundary points"));
    }
    let triangles =
        dt.inner_faces().map(|f| f.vertices().map(|v| v.data().ring)).collect::<Vec<[u32; 3]>>();
    Ok(SliceTriangulation {
        points: ring.points.clone(),
        triangles,
        boundary: ring_boundary(n),
        n_ring: n,
    })
}

/// Method 2: constrained Delaunay triangulation of the ring, refined to the angle and area
/// limits, inner faces only.
///
/// Boundary parameters of vertices that refinement inserts on a ring edge (k, k+1) are
/// t = k + α with α the position along that edge, found topologically by walking the chain
/// of constraint sub-edges from ring point k to ring point k+1. As ring points are
/// equidistant in arc length, the Dirichlet data `harmonic` derives from t is uniform in arc
/// length along the whole boundary, which is the seed's requirement that border points keep
/// the relations of their distances [1.4.3]. The original instead re-spaces *all* boundary
/// vertices (ring and inserted ones) uniformly in sorted order (reference §3.4), so there an
/// inserted vertex moves the ring points' parameter positions and the Dirichlet data is no
/// longer proportional to arc length; we keep ring point k at exactly t = k so that the
/// parameter grid's boundary nodes coincide with the ring points.
fn cdt(
    ring: &BoundaryRing,
    params: &TriangulateParams,
) -> Result<SliceTriangulation, TriangulateError> {
    let (index, z) = (ring.index, ring.z);
    let n = ring.points.len();
    let bad = |field, value| TriangulateError::InvalidParams { index, z, field, value };
    if !(params.min_angle_deg >= 0.0 && params.min_angle_deg < 60.0) {
        return Err(bad("min_angle_deg", params.min_angle_deg));
    }
    if !(params.max_area_factor > 0.0 && params.max_area_factor.is_finite()) {
        return Err(bad("max_area_factor", params.max_area_factor));
    }
    let edges: Vec<[usize; 2]> = (0..n).map(|k| [k, (k + 1) % n]).collect();
    let mut conflict = None;
    let mut cdt = ConstrainedDelaunayTriangulation::<Vtx>::try_bulk_load_cdt(
        ring_vertices(ring),
        edges,
        |e| {
            conflict.get_or_insert(e);
        },
    )
    .map_err(|e| internal(ring, format!("constrained Delaunay triangulation: {e:?}")))?;
    if let Some([a, b]) = conflict {
        return Err(TriangulateError::SelfIntersecting { index, z, edge_a: a, edge_b: b });
    }
    if cdt.num_vertices() != n || cdt.num_constraints() != n {
        return Err(internal(ring, "duplicate boundary points or overlapping edges"));
    }
    let bbox = Aabb2::of(&ring.points);
    let max_area = bbox.width() * bbox.height() / params.max_area_factor;
    let result = cdt.refine(
        RefinementParameters::new()
            .exclude_outer_faces(true)
            .with_angle_limit(AngleLimit::from_deg(params.min_angle_deg))
            .with_max_allowed_area(max_area)
            .with_max_additional_vertices(params.max_additional_vertices),
    );
    if !result.refinement_complete {
        let budget = params.max_additional_vertices;
        return Err(TriangulateError::RefinementIncomplete { index, z, budget });
    }
    let mut excluded = vec![false; cdt.num_all_faces()];
    for f in &result.excluded_faces {
        excluded[f.index()] = true;
    }

    // New numbering: ring points, then boundary vertices in t order, then interior ones.
    let mut new_index = vec![u32::MAX; cdt.num_vertices()];
    let mut points = ring.points.clone();
    for v in cdt.vertices() {
        let r = v.data().ring;
        if r != ADDED {
            new_index[v.fix().index()] = r;
        }
    }
    let chain = boundary_chain(&cdt, ring)?;
    let mut boundary = Vec::with_capacity(chain.len());
    for &(h, t) in &chain {
        let r = cdt.vertex(h).data().ring;
        let id = if r == ADDED {
            points.push(to_point(cdt.vertex(h).position()));
            new_index[h.index()] = (points.len() - 1) as u32;
            (points.len() - 1) as u32
        } else {
            r
        };
        boundary.push(BoundaryVertex { vertex: id, t });
    }
    let mut triangles = Vec::with_capacity(cdt.num_inner_faces());
    for f in cdt.inner_faces() {
        if excluded[f.fix().index()] {
            continue;
        }
        let mut tri = [0u32; 3];
        for (slot, v) in tri.iter_mut().zip(f.vertices()) {
            let h = v.fix().index();
            if new_index[h] == u32::MAX {
                points.push(to_point(v.position()));
                new_index[h] = (points.len() - 1) as u32;
            }
            *slot = new_index[h];
        }
        triangles.push(tri);
    }
    Ok(SliceTriangulation { points, triangles, boundary, n_ring: n })
}

/// The constraint chain of the refined CDT as (vertex, t) in boundary order from ring point 0.
/// Every vertex on it has exactly two constraint edges (the ring is simple), so the chain is
/// walked purely topologically; geometry only enters in α, the projection of an inserted
/// vertex onto its ring edge.
fn boundary_chain(
    cdt: &ConstrainedDelaunayTriangulation<Vtx>,
    ring: &BoundaryRing,
) -> Result<Vec<(FixedVertexHandle, f64)>, TriangulateError> {
    let n = ring.points.len();
    let ring_of = |h: FixedVertexHandle| cdt.vertex(h).data().ring;
    let neighbours = |h: FixedVertexHandle| -> Result<[FixedVertexHandle; 2], TriangulateError> {
        let v = cdt.vertex(h);
        let mut out = v.out_edges().filter(|e| e.is_constraint_edge()).map(|e| e.to().fix());
        match (out.next(), out.next(), out.next()) {
            (Some(a), Some(b), None) => Ok([a, b]),
            _ => Err(internal(ring, "a boundary vertex does not have two constraint edges")),
        }
    };
    let step = |prev: FixedVertexHandle, cur: FixedVertexHandle| {
        neighbours(cur).map(|[a, b]| if a == prev { b } else { a })
    };
    let limit = cdt.num_vertices() + 1;
    let start = cdt.vertices().find(|v| v.data().ring == 0).map(|v| v.fix());
    let start = start.ok_or_else(|| internal(ring, "ring point 0 missing"))?;
    // Of the two directions from ring point 0, the forward one reaches ring point 1 first.
    let [a, b] = neighbours(start)?;
    let (mut prev, mut cur) = (start, a);
    for _ in 0..limit {
        if ring_of(cur) != ADDED {
            break;
        }
        (prev, cur) = (cur, step(prev, cur)?);
    }
    let first = if ring_of(cur) == 1 { a } else { b };

    let mut chain = Vec::with_capacity(2 * n);
    chain.push((start, 0.0));
    let (mut prev, mut cur) = (start, first);
    let mut k = 0; // the ring edge (k, k+1) being walked
    let mut last_alpha = 0.0;
    for _ in 0..limit {
        if cur == start {
            break;
        }
        let r = ring_of(cur);
        if r == ADDED {
            let (p0, p1) = (ring.points[k], ring.points[(k + 1) % n]);
            let d = p1 - p0;
            let q = to_point(cdt.vertex(cur).position());
            let alpha = ((q - p0).dot(&d) / d.norm_squared()).clamp(0.0, 1.0);
            if alpha < last_alpha {
                return Err(internal(ring, format!("inserted vertices on edge {k} out of order")));
            }
            last_alpha = alpha;
            chain.push((cur, k as f64 + alpha));
        } else {
            if r as usize != k + 1 {
                return Err(internal(ring, format!("constraint chain skips from {k} to {r}")));
            }
            k += 1;
            last_alpha = 0.0;
            chain.push((cur, k as f64));
        }
        (prev, cur) = (cur, step(prev, cur)?);
    }
    if cur != start || k != n - 1 {
        return Err(internal(ring, "the constraint chain does not close"));
    }
    Ok(chain)
}

/// Method 3: one centre vertex c and the fan (c, k, k+1). The centre is the centre of gravity
/// (vertex mean) of the ring points as in the seed; if that gives a fan triangle with area
/// below `fan_min_area_fraction` · (slice area / n) — the slice is not star-shaped from it —
/// the centre moves to the area centroid of the polygon's kernel (the set from which the
/// whole slice is visible), which lies strictly inside the kernel when that has positive
/// area. An empty (or degenerate) kernel is [`TriangulateError::NotStarShaped`].
fn fan(
    ring: &BoundaryRing,
    params: &TriangulateParams,
) -> Result<SliceTriangulation, TriangulateError> {
    let p = &ring.points;
    let n = p.len();
    let min_area = params.fan_min_area_fraction * polygon_area(p) / n as f64;
    let valid = |c: Point2| (0..n).all(|k| 0.5 * orient2d(c, p[k], p[(k + 1) % n]) >= min_area);
    let mut centre = vertex_mean(p);
    if !valid(centre) {
        centre = kernel(p)
            .filter(|k| k.len() >= 3)
            .map(|k| polygon_centroid(&k))
            .filter(|&c| valid(c))
            .ok_or(TriangulateError::NotStarShaped { index: ring.index, z: ring.z })?;
    }
    let mut points = p.clone();
    points.push(centre);
    let c = n as u32;
    let triangles = (0..n).map(|k| [c, k as u32, ((k + 1) % n) as u32]).collect();
    Ok(SliceTriangulation { points, triangles, boundary: ring_boundary(n), n_ring: n })
}

/// The kernel of a counter-clockwise polygon: a box around it clipped by the inner
/// half-plane of every edge (Sutherland–Hodgman, O(n²)). `None` if it is empty.
fn kernel(p: &[Point2]) -> Option<Vec<Point2>> {
    let n = p.len();
    let b = Aabb2::of(p);
    let m = b.diagonal();
    let mut poly = vec![
        Point2::new(b.min.x - m, b.min.y - m),
        Point2::new(b.max.x + m, b.min.y - m),
        Point2::new(b.max.x + m, b.max.y + m),
        Point2::new(b.min.x - m, b.max.y + m),
    ];
    let mut next = Vec::with_capacity(n + 4);
    for k in 0..n {
        let (a, e) = (p[k], p[(k + 1) % n]);
        next.clear();
        for i in 0..poly.len() {
            let (s, t) = (poly[i], poly[(i + 1) % poly.len()]);
            let (ds, dt) = (orient2d(a, e, s), orient2d(a, e, t));
            if ds >= 0.0 {
                next.push(s);
            }
            if (ds >= 0.0) != (dt >= 0.0) {
                next.push(s + (t - s) * (ds / (ds - dt)));
            }
        }
        std::mem::swap(&mut poly, &mut next);
        if poly.len() < 3 {
            return None;
        }
    }
    Some(poly)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::Vector2;
    use std::f64::consts::PI;

    /// n points equidistant in arc length along the closed polygon `poly`, from poly[0].
    fn resample(poly: &[Point2], n: usize) -> Vec<Point2> {
        let m = poly.len();
        let total = crate::geom::perimeter(poly);
        let h = total / n as f64;
        let mut out = Vec::with_capacity(n);
        let (mut edge, mut walked) = (0usize, 0.0);
        for k in 0..n {
            let target = k as f64 * h;
            loop {
                let (a, b) = (poly[edge % m], poly[(edge + 1) % m]);
                let len = (b - a).norm();
                if target <= walked + len || edge + 1 >= m {
                    out.push(a + (b - a) * ((target - walked) / len).clamp(0.0, 1.0));
                    break;
                }
                walked += len;
                edge += 1;
            }
        }
        out
    }

    fn ring_of(points: Vec<Point2>) -> BoundaryRing {
        BoundaryRing { index: 7, z: 42.0, points }
    }

    fn curve(n_fine: usize, f: impl Fn(f64) -> Point2) -> Vec<Point2> {
        (0..n_fine).map(|k| f(2.0 * PI * k as f64 / n_fine as f64)).collect()
    }

    fn circle(n: usize) -> BoundaryRing {
        ring_of(resample(&curve(2000, |a| Point2::new(5.0 + 10.0 * a.cos(), 10.0 * a.sin())), n))
    }

    fn ellipse(n: usize) -> BoundaryRing {
        ring_of(resample(&curve(2000, |a| Point2::new(20.0 * a.cos(), 8.0 * a.sin())), n))
    }

    /// A bean (kidney): concave on one side, star-shaped from its centroid.
    fn bean(n: usize) -> BoundaryRing {
        let r = |a: f64| 10.0 * (1.0 - 0.6 * (a.sin()).max(0.0).powi(3)) * (1.0 + 0.3 * a.cos());
        ring_of(resample(&curve(2000, |a| Point2::new(r(a) * a.cos() * 1.5, r(a) * a.sin())), n))
    }

    /// An L with arms 10 long and 2 wide: star-shaped (kernel = the corner square [0,2]²)
    /// but not from its vertex mean.
    fn l_shape(n: usize) -> BoundaryRing {
        let corners = [(0.0, 0.0), (10.0, 0.0), (10.0, 2.0), (2.0, 2.0), (2.0, 10.0), (0.0, 10.0)];
        ring_of(resample(&corners.map(|(x, y)| Point2::new(x, y)), n))
    }

    /// A five-pointed star: non-convex, star-shaped from its centre.
    fn star(n: usize) -> BoundaryRing {
        let v: Vec<Point2> = (0..10)
            .map(|k| {
                let a = PI / 2.0 + PI * k as f64 / 5.0;
                let r = if k % 2 == 0 { 10.0 } else { 5.0 };
                Point2::new(r * a.cos(), r * a.sin())
            })
            .collect();
        ring_of(resample(&v, n))
    }

    /// A U shape: not star-shaped.
    fn u_shape(n: usize) -> BoundaryRing {
        let corners = [
            (0.0, 0.0),
            (6.0, 0.0),
            (6.0, 6.0),
            (4.0, 6.0),
            (4.0, 2.0),
            (2.0, 2.0),
            (2.0, 6.0),
            (0.0, 6.0),
        ];
        ring_of(resample(&corners.map(|(x, y)| Point2::new(x, y)), n))
    }

    fn area_sum(t: &SliceTriangulation) -> f64 {
        let p = |v: u32| t.points[v as usize];
        t.triangles.iter().map(|&[a, b, c]| 0.5 * orient2d(p(a), p(b), p(c))).sum()
    }

    fn min_angle_deg(a: Point2, b: Point2, c: Point2) -> f64 {
        let ang = |p: Point2, q: Point2, r: Point2| (q - p).angle(&(r - p));
        ang(a, b, c).min(ang(b, c, a)).min(ang(c, a, b)).to_degrees()
    }

    /// Convex hull area (monotone chain).
    fn hull_area(p: &[Point2]) -> f64 {
        let mut s = p.to_vec();
        s.sort_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
        let mut h: Vec<Point2> = Vec::new();
        for pass in 0..2 {
            let start = h.len();
            for &q in &s {
                while h.len() >= start + 2 && orient2d(h[h.len() - 2], h[h.len() - 1], q) <= 0.0 {
                    h.pop();
                }
                h.push(q);
            }
            h.pop();
            if pass == 0 {
                s.reverse();
            }
        }
        polygon_area(&h)
    }

    fn shapes() -> Vec<(&'static str, BoundaryRing)> {
        vec![
            ("circle", circle(64)),
            ("ellipse", ellipse(80)),
            ("bean", bean(90)),
            ("L", l_shape(96)),
            ("star", star(100)),
        ]
    }

    #[test]
    fn cdt_quality_boundary_and_area() {
        let params = TriangulateParams::default();
        for (name, ring) in shapes() {
            let t = triangulate(&ring, Triangulation::Cdt, &params).unwrap();
            t.sanity_check_against(&ring).unwrap();
            let area = polygon_area(&ring.points);
            assert!((area_sum(&t) - area).abs() < 1e-9 * area, "{name}: area");
            let bbox = Aabb2::of(&ring.points);
            let max_area = bbox.width() * bbox.height() / params.max_area_factor;
            let diam = bbox.diagonal();
            let p = |v: u32| t.points[v as usize];
            let mut worst = 180.0f64;
            for &[a, b, c] in &t.triangles {
                assert!(
                    0.5 * orient2d(p(a), p(b), p(c)) <= max_area * (1.0 + 1e-9),
                    "{name}: area"
                );
                worst = worst.min(min_angle_deg(p(a), p(b), p(c)));
            }
            assert!(worst >= 20.0 - 1e-6, "{name}: min angle {worst}");
            // Boundary vertices: t consistent with position; every ring point at t = k.
            assert!(t.boundary.len() >= ring.points.len());
            for b in &t.boundary {
                let e = (ring.at(b.t) - t.points[b.vertex as usize]).norm();
                assert!(e <= 1e-9 * diam, "{name}: boundary vertex {b:?} off by {e}");
            }
            // Vertices that are not on the boundary are strictly inside (no vertex lost).
            let on_boundary = t.boundary.len();
            assert!(t.points.len() > on_boundary, "{name}: no interior vertices");
        }
    }

    #[test]
    fn cdt_splits_long_boundary_edges() {
        // A coarse ring (12 points on a circle) forces refinement to split boundary edges.
        let ring = circle(12);
        let t = triangulate(&ring, Triangulation::Cdt, &TriangulateParams::default()).unwrap();
        t.sanity_check_against(&ring).unwrap();
        let added: Vec<_> = t.boundary.iter().filter(|b| b.vertex as usize >= 12).collect();
        assert!(!added.is_empty());
        for b in added {
            assert!(b.t.fract() > 0.0);
            assert!((ring.at(b.t) - t.points[b.vertex as usize]).norm() < 1e-12 * 20.0);
        }
        // Vertex order: ring, then added boundary vertices, then interior ones, so the
        // boundary vertices are exactly 0..boundary.len().
        for b in &t.boundary {
            assert!((b.vertex as usize) < t.boundary.len());
        }
    }

    #[test]
    fn cdt_budget_is_checked_and_deterministic() {
        let ring = ellipse(80);
        let p = TriangulateParams { max_additional_vertices: 10, ..TriangulateParams::default() };
        assert_eq!(
            triangulate(&ring, Triangulation::Cdt, &p),
            Err(TriangulateError::RefinementIncomplete { index: 7, z: 42.0, budget: 10 })
        );
        let p = TriangulateParams::default();
        let a = triangulate(&ring, Triangulation::Cdt, &p).unwrap();
        let b = triangulate(&ring, Triangulation::Cdt, &p).unwrap();
        assert_eq!(a, b);
    }

    #[test]
    fn hull_triangulates_the_convex_hull() {
        for (name, ring) in shapes() {
            let t = triangulate(&ring, Triangulation::Hull, &TriangulateParams::default()).unwrap();
            t.sanity_check_against(&ring).unwrap();
            assert_eq!(t.points.len(), ring.points.len(), "{name}: no added vertices");
            assert_eq!(t.boundary.len(), ring.points.len());
            let h = hull_area(&ring.points);
            assert!((area_sum(&t) - h).abs() < 1e-9 * h, "{name}: {} vs {h}", area_sum(&t));
        }
        // On a concave slice the hull is larger than the slice.
        let ring = bean(90);
        assert!(hull_area(&ring.points) > polygon_area(&ring.points) * 1.01);
    }

    #[test]
    fn fan_centre_rules() {
        for (name, ring) in shapes() {
            let t = triangulate(&ring, Triangulation::Fan, &TriangulateParams::default()).unwrap();
            t.sanity_check_against(&ring).unwrap();
            let n = ring.points.len();
            assert_eq!((t.points.len(), t.triangles.len()), (n + 1, n), "{name}");
            let area = polygon_area(&ring.points);
            assert!((area_sum(&t) - area).abs() < 1e-9 * area, "{name}");
        }
        // Circle: the centre is the vertex mean (seed rule).
        let ring = circle(64);
        let t = triangulate(&ring, Triangulation::Fan, &TriangulateParams::default()).unwrap();
        assert_eq!(t.points[64], vertex_mean(&ring.points));
        // L: the vertex mean is outside the kernel, the centre moves into [0,2]².
        let ring = l_shape(96);
        assert!(vertex_mean(&ring.points).x > 2.0);
        let t = triangulate(&ring, Triangulation::Fan, &TriangulateParams::default()).unwrap();
        let c = t.points[96];
        assert!(c.x > 0.0 && c.x < 2.0 && c.y > 0.0 && c.y < 2.0, "{c:?}");
        assert!((c - Point2::new(1.0, 1.0)).norm() < 1e-9);
    }

    #[test]
    fn fan_rejects_a_non_star_shaped_slice() {
        let err = triangulate(&u_shape(80), Triangulation::Fan, &TriangulateParams::default());
        assert_eq!(err, Err(TriangulateError::NotStarShaped { index: 7, z: 42.0 }));
        assert!(err.unwrap_err().to_string().contains("--triangulation cdt"));
        // The CDT handles it.
        let t =
            triangulate(&u_shape(80), Triangulation::Cdt, &TriangulateParams::default()).unwrap();
        assert!((area_sum(&t) - 28.0).abs() < 1e-9);
    }

    #[test]
    fn invalid_rings_are_errors() {
        let p = TriangulateParams::default();
        let tri = |pts: Vec<(f64, f64)>| {
            let ring = ring_of(pts.into_iter().map(|(x, y)| Point2::new(x, y)).collect());
            let mut r = Vec::new();
            for m in Triangulation::ALL {
                r.push(triangulate(&ring, m, &p).err());
            }
            r
        };
        let all = |r: Vec<Option<TriangulateError>>, f: fn(&TriangulateError) -> bool| {
            r.iter().all(|e| e.as_ref().is_some_and(f))
        };
        use TriangulateError as E;
        assert!(all(tri(vec![(0.0, 0.0), (1.0, 0.0)]), |e| matches!(
            e,
            E::TooFewPoints { count: 2, .. }
        )));
        assert!(all(tri(vec![(0.0, 0.0), (1.0, f64::NAN), (0.0, 1.0)]), |e| matches!(
            e,
            E::NonFinite { point: 1, .. }
        )));
        assert!(all(tri(vec![(0.0, 0.0), (0.0, 1.0), (1.0, 0.0)]), |e| matches!(
            e,
            E::NotCounterClockwise { .. }
        )));
        assert!(all(tri(vec![(0.0, 0.0), (1.0, 0.0), (1.0, 0.0), (0.0, 1.0)]), |e| matches!(
            e,
            E::DegenerateEdge { edge: 1, .. }
        )));
        // Bow tie.
        let bow = vec![(0.0, 0.0), (1.0, 1.0), (1.0, 0.0), (0.0, 1.0)];
        assert!(all(tri(bow), |e| matches!(e, E::SelfIntersecting { edge_a: 0, edge_b: 2, .. })));
        // A vertex touching a non-adjacent edge.
        let touch = vec![(0.0, 0.0), (4.0, 0.0), (4.0, 4.0), (2.0, 0.0), (0.0, 4.0)];
        assert!(all(tri(touch), |e| matches!(e, E::SelfIntersecting { .. })));
        // A spike folding back on itself.
        let fold = vec![(0.0, 0.0), (4.0, 0.0), (4.0, 4.0), (4.0, 2.0), (0.0, 4.0)];
        assert!(all(tri(fold), |e| matches!(e, E::SelfIntersecting { .. })));
        // The error names the slice.
        let e = tri(vec![(0.0, 0.0), (1.0, 0.0)]).remove(0).unwrap();
        assert!(e.to_string().contains("slice 7") && e.to_string().contains("z = 42"));
        // Bad parameters.
        let ring = circle(16);
        let bad = TriangulateParams { min_angle_deg: 70.0, ..p.clone() };
        assert!(matches!(
            triangulate(&ring, Triangulation::Cdt, &bad),
            Err(E::InvalidParams { .. })
        ));
    }

    #[test]
    fn triangle_ring_and_large_rings() {
        let ring =
            ring_of(vec![Point2::new(0.0, 0.0), Point2::new(1.0, 0.0), Point2::new(0.0, 1.0)]);
        for m in Triangulation::ALL {
            triangulate(&ring, m, &TriangulateParams::default())
                .unwrap()
                .sanity_check_against(&ring)
                .unwrap();
        }
        // Far from the origin, many points.
        let pts = curve(3000, |a| Point2::new(1e4 + 30.0 * a.cos(), -2e4 + 20.0 * a.sin()));
        let ring = ring_of(pts.iter().map(|p| p + Vector2::new(0.0, 0.0)).collect());
        for m in Triangulation::ALL {
            triangulate(&ring, m, &TriangulateParams::default())
                .unwrap()
                .sanity_check_against(&ring)
                .unwrap();
        }
    }
}
