//! Stage `quadrangulate` [seed 1.4.4, Fig. 1.14; reference §3.6–3.7]: a structured n×n grid
//! in the parameter domain, mapped back onto the slice through the inverse of the harmonic
//! map.
//!
//! Four parameter grids ([`parameter_grid`]): Square1 (equidistant), Square2 (tangent law on
//! concentric square layers), Circle1 (polar), Circle2 (square-to-circle morph). Grid node
//! (i, j) has index j·n + i (i fastest).
//!
//! Inverse map: every interior grid point is located in the parameter-space image of the
//! slice triangulation (a uniform bucket grid over the image triangles, then barycentric
//! coordinates) and sent to the same barycentric combination of the world triangle. Boundary
//! grid nodes are not interpolated: they are put exactly on the ring at their boundary
//! parameter t ([`boundary_parameter`]), so the mesh reproduces the boundary points.

// `!(x > 0.0)` is deliberate throughout: unlike `x <= 0.0` it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use crate::boundary::BoundaryRing;
use crate::geom::{Point2, Vector2, orient2d};
use crate::harmonic::HarmonicMap;
pub use myomesh_proto::spec::Domain;
use std::f64::consts::{FRAC_1_SQRT_2, FRAC_PI_2, FRAC_PI_4, PI};
use thiserror::Error;

/// The world-space grid of one slice: node (i, j) at `points[j·n + i]`.
#[derive(Debug, Clone, PartialEq)]
pub struct QuadGrid {
    /// Slice index (0 = bottom).
    pub index: usize,
    /// Height of the slice plane.
    pub z: f64,
    /// Nodes per grid direction.
    pub n: usize,
    pub points: Vec<Point2>,
}

impl QuadGrid {
    /// Node (i, j).
    pub fn node(&self, i: usize, j: usize) -> Point2 {
        self.points[j * self.n + i]
    }

    /// Checks n ≥ 2, n² points, all finite.
    pub fn sanity_check(&self) -> Result<(), String> {
        if self.n < 2 || self.points.len() != self.n * self.n {
            return Err(format!("{} points for n = {}", self.points.len(), self.n));
        }
        match self.points.iter().position(|p| !(p.x.is_finite() && p.y.is_finite())) {
            Some(k) => Err(format!("node ({}, {}) is not finite", k % self.n, k / self.n)),
            None => Ok(()),
        }
    }
}

/// Tunables of the inverse map.
#[derive(Debug, Clone, PartialEq)]
pub struct QuadParams {
    /// A grid point is inside a parameter triangle when all three barycentric coordinates are
    /// ≥ −tolerance (dimensionless). Default 1e-12: the original uses 1e-14 (reference §3.7);
    /// slightly looser so that points on shared edges (e.g. the lines u = ½ of the square grids)
    /// are found in one of the two triangles despite rounding.
    pub barycentric_tolerance: f64,
    /// A parameter triangle whose doubled area is ≤ this fraction of its longest edge squared
    /// is degenerate (the map collapses it, seed 1.4.8) and never "contains" a point; points
    /// near it are still reached by the projection. Default 1e-12 (the original: an exactly
    /// singular 2×2 matrix).
    pub degenerate_fraction: f64,
}

impl Default for QuadParams {
    fn default() -> Self {
        QuadParams { barycentric_tolerance: 1e-12, degenerate_fraction: 1e-12 }
    }
}

/// What the inverse map did beyond plain interpolation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct MapInfo {
    /// Interior grid points in no triangle image, projected to the nearest one (e.g. grid
    /// points of a circle domain in a circular segment outside the inscribed polygon).
    pub projected: usize,
}

/// Why a slice could not be quadrangulated.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum QuadError {
    #[error("a grid needs at least 3 nodes per direction, got n = {n}")]
    TooFewNodes { n: usize },
    #[error("the harmonic map does not belong to this ring: {0}")]
    MapMismatch(String),
    #[error("the harmonic map has a non-finite parameter position at vertex {vertex}")]
    NonFinite { vertex: usize },
    #[error("invalid quadrangulation parameter {field} = {value}")]
    InvalidParams { field: &'static str, value: f64 },
}

/// The n×n grid of `domain` in the parameter plane, index j·n + i [seed Fig. 1.14;
/// reference §3.6]. With c = (n−1)/2, dx = i − c, dy = j − c, the Chebyshev layer
/// L = max(|dx|, |dy|), the along-side coordinate s (dx on the bottom/top sides of a layer, dy
/// on left/right), α = (s + L)/(2L) and φ = −π/4 + (π/2)α:
///
/// * Square1: (i/(n−1), j/(n−1)).
/// * Square2: like Square1, but the coordinate along the layer's side is ½ + (L/(n−1))·tan φ,
///   the tangent law of the Square2 Dirichlet data applied on every concentric square.
/// * Circle1 (polar): r = i/(n−1), φ = 2πj/(n−1), (r cos φ, r sin φ). Column j = n−1
///   duplicates column j = 0 (a seam: the grid closes on itself) and the nodes i = 0 all
///   collapse to the centre; so the n×n nodes form n×(n−1) distinct cells, like the seed's
///   10 × (11+1) example.
/// * Circle2 (square → circle morph): layer radius a = L/c; bottom side
///   (a sin φ, a(−1/√2 + a(1/√2 − cos φ))), top (a sin φ, a(1/√2 + a(cos φ − 1/√2))), left
///   (a(−1/√2 + a(1/√2 − cos φ)), a sin φ), right (a(1/√2 + a(cos φ − 1/√2)), a sin φ), then
///   rotated by 3π/4; the centre (L = 0) is (0, 0). Small layers are squares, the outer one
///   the unit circle. Diagonal nodes lie on two sides, which give identical values, so the
///   original's sector-classification quirks (reference §3.6) do not matter.
pub fn parameter_grid(domain: Domain, n: usize) -> Vec<Point2> {
    let mut g = Vec::with_capacity(n * n);
    for j in 0..n {
        for i in 0..n {
            g.push(grid_node(domain, n, i, j));
        }
    }
    g
}

/// Boundary parameter t of grid node (i, j), `None` for interior nodes. For Square1, Square2
/// and Circle2 the boundary nodes in counter-clockwise order from (0, 0) (bottom row i
/// ascending, right column j ascending, top row i descending, left column j descending) have
/// index b ∈ [0, 4(n−1)) and t = b·n_ring/(4(n−1)); for Circle1 the outer column i = n−1 has
/// t = j·n_ring/(n−1) (t = 0 on the seam j = n−1). With these t,
/// `harmonic::dirichlet_position(domain, t, n_ring)` is the node's parameter position.
pub fn boundary_parameter(
    domain: Domain,
    n: usize,
    i: usize,
    j: usize,
    n_ring: usize,
) -> Option<f64> {
    if n < 2 || i >= n || j >= n {
        return None;
    }
    let m = n - 1;
    let ring = n_ring as f64;
    if domain == Domain::Circle1 {
        return (i == m).then(|| if j == m { 0.0 } else { j as f64 * ring / m as f64 });
    }
    let b = if j == 0 {
        i
    } else if i == m {
        m + j
    } else if j == m {
        2 * m + (m - i)
    } else if i == 0 {
        3 * m + (m - j)
    } else {
        return None;
    };
    Some(b as f64 * ring / (4 * m) as f64)
}

/// Maps the parameter grid of `domain` onto the slice through the inverse of `map` (see the
/// module documentation). Boundary nodes are `ring.at(t)` exactly.
pub fn quadrangulate(
    ring: &BoundaryRing,
    map: &HarmonicMap,
    domain: Domain,
    n: usize,
    params: &QuadParams,
) -> Result<(QuadGrid, MapInfo), QuadError> {
    if n < 3 {
        return Err(QuadError::TooFewNodes { n });
    }
    validate(ring, map, params)?;
    let locator = Locator::new(map, params, n * n);
    let n_ring = ring.points.len();
    let mut points = Vec::with_capacity(n * n);
    let mut info = MapInfo::default();
    for j in 0..n {
        for i in 0..n {
            let p = match boundary_parameter(domain, n, i, j, n_ring) {
                Some(t) => ring.at(t),
                None => {
                    let (p, projected) = locator.world_point(grid_node(domain, n, i, j));
                    info.projected += projected as usize;
                    p
                }
            };
            points.push(p);
        }
    }
    Ok((QuadGrid { index: ring.index, z: ring.z, n, points }, info))
}

/// Parameter position of grid node (i, j); see [`parameter_grid`].
fn grid_node(domain: Domain, n: usize, i: usize, j: usize) -> Point2 {
    let m = n.saturating_sub(1).max(1) as f64;
    let (x, y) = (i as f64 / m, j as f64 / m);
    match domain {
        Domain::Square1 => Point2::new(x, y),
        Domain::Circle1 => {
            let phi = 2.0 * PI * j as f64 / m;
            Point2::new(x * phi.cos(), x * phi.sin())
        }
        Domain::Square2 => match layer(n, i, j) {
            None => Point2::new(x, y),
            Some((side, l, phi)) => {
                let along = 0.5 + l / m * phi.tan();
                if side.is_horizontal() { Point2::new(along, y) } else { Point2::new(x, along) }
            }
        },
        Domain::Circle2 => match layer(n, i, j) {
            None => Point2::origin(),
            Some((side, l, phi)) => {
                let p = circle2_side(side, l / (0.5 * m), phi);
                // Rotation by 3π/4 (cos = −1/√2, sin = 1/√2), radius kept.
                Point2::new(-FRAC_1_SQRT_2 * (p.x + p.y), FRAC_1_SQRT_2 * (p.x - p.y))
            }
        },
    }
}

/// The four sides of a concentric square layer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Side {
    Bottom,
    Right,
    Top,
    Left,
}

impl Side {
    fn is_horizontal(self) -> bool {
        matches!(self, Side::Bottom | Side::Top)
    }
}

/// Side, Chebyshev layer L (in index units) and angle φ = −π/4 + (π/2)α of node (i, j);
/// `None` for the centre node. A diagonal node is put on the bottom or top side.
fn layer(n: usize, i: usize, j: usize) -> Option<(Side, f64, f64)> {
    let c = (n as f64 - 1.0) / 2.0;
    let (dx, dy) = (i as f64 - c, j as f64 - c);
    let l = dx.abs().max(dy.abs());
    if l == 0.0 {
        return None;
    }
    let (side, s) = if dy.abs() >= dx.abs() {
        (if dy < 0.0 { Side::Bottom } else { Side::Top }, dx)
    } else {
        (if dx < 0.0 { Side::Left } else { Side::Right }, dy)
    };
    let alpha = (s + l) / (2.0 * l);
    Some((side, l, -FRAC_PI_4 + FRAC_PI_2 * alpha))
}

/// The Circle2 morph on one side of a layer of radius a, before the final rotation.
fn circle2_side(side: Side, a: f64, phi: f64) -> Point2 {
    let along = a * phi.sin();
    let across = a * (FRAC_1_SQRT_2 + a * (phi.cos() - FRAC_1_SQRT_2));
    match side {
        Side::Bottom => Point2::new(along, -across),
        Side::Top => Point2::new(along, across),
        Side::Left => Point2::new(-across, along),
        Side::Right => Point2::new(across, along),
    }
}

fn validate(ring: &BoundaryRing, map: &HarmonicMap, params: &QuadParams) -> Result<(), QuadError> {
    let n_ring = ring.points.len();
    let mismatch = |m: String| Err(QuadError::MapMismatch(m));
    if n_ring < 3 {
        return mismatch(format!("the ring has {n_ring} points"));
    }
    if map.world.len() != map.param.len() || map.world.len() < n_ring {
        return mismatch(format!(
            "{} world / {} parameter points",
            map.world.len(),
            map.param.len()
        ));
    }
    if map.world[..n_ring] != ring.points[..] {
        return mismatch("the map's first vertices are not the ring's points".into());
    }
    if map.triangles.is_empty() {
        return mismatch("the map has no triangles".into());
    }
    let nv = map.world.len();
    if map.triangles.iter().any(|t| t.iter().any(|&v| v as usize >= nv)) {
        return mismatch("a triangle index is out of range".into());
    }
    let finite = |p: &Point2| p.x.is_finite() && p.y.is_finite();
    if let Some(vertex) = (0..nv).find(|&v| !finite(&map.param[v]) || !finite(&map.world[v])) {
        return Err(QuadError::NonFinite { vertex });
    }
    for (field, value) in [
        ("barycentric_tolerance", params.barycentric_tolerance),
        ("degenerate_fraction", params.degenerate_fraction),
    ] {
        if !(value >= 0.0 && value.is_finite()) {
            return Err(QuadError::InvalidParams { field, value });
        }
    }
    Ok(())
}

/// Point location in the parameter image of the triangulation: a uniform bucket grid over the
/// image's bounding box, each bucket listing (in increasing order) the triangles whose
/// bounding box overlaps it, stored flat (`start`/`items`, no per-bucket allocation).
struct Locator<'a> {
    map: &'a HarmonicMap,
    tol: f64,
    degenerate: f64,
    origin: Point2,
    cell: Vector2,
    nx: usize,
    ny: usize,
    start: Vec<u32>,
    items: Vec<u32>,
}

impl<'a> Locator<'a> {
    /// A locator for about `queries` point look-ups.
    fn new(map: &'a HarmonicMap, params: &QuadParams, queries: usize) -> Locator<'a> {
        let (mut lo, mut hi) = (Point2::new(f64::MAX, f64::MAX), Point2::new(f64::MIN, f64::MIN));
        for t in &map.triangles {
            for &v in t {
                let p = map.param[v as usize];
                lo = Point2::new(lo.x.min(p.x), lo.y.min(p.y));
                hi = Point2::new(hi.x.max(p.x), hi.y.max(p.y));
            }
        }
        // About one triangle per bucket, buckets roughly square — but no more than four
        // buckets per look-up: a slice asks for grid² points, and with many boundary points
        // (`--points-per-ring 100000`) building p buckets would cost far more than the
        // look-ups it saves.
        let ext = Vector2::new((hi.x - lo.x).max(1e-300), (hi.y - lo.y).max(1e-300));
        let nt = (map.triangles.len() as f64).min(4.0 * queries.max(1) as f64);
        let nx = (nt * ext.x / ext.y).sqrt().ceil().clamp(1.0, 2048.0) as usize;
        let ny = (nt * ext.y / ext.x).sqrt().ceil().clamp(1.0, 2048.0) as usize;
        let cell = Vector2::new(ext.x / nx as f64, ext.y / ny as f64);
        let mut loc = Locator {
            map,
            tol: params.barycentric_tolerance,
            degenerate: params.degenerate_fraction,
            origin: lo,
            cell,
            nx,
            ny,
            start: vec![0; nx * ny + 1],
            items: Vec::new(),
        };
        // Two passes (count, fill) over the triangles' cell ranges.
        for pass in 0..2 {
            let mut next = loc.start.clone();
            for (f, t) in map.triangles.iter().enumerate() {
                let (_, _, y0, y1) = loc.cell_range(t);
                for cy in y0..=y1 {
                    let Some((x0, x1)) = loc.row_span(t, cy) else { continue };
                    for cx in x0..=x1 {
                        let c = cy * nx + cx;
                        if pass == 0 {
                            loc.start[c + 1] += 1;
                        } else {
                            loc.items[next[c] as usize] = f as u32;
                            next[c] += 1;
                        }
                    }
                }
            }
            if pass == 0 {
                for c in 0..nx * ny {
                    loc.start[c + 1] += loc.start[c];
                }
                loc.items = vec![0; loc.start[nx * ny] as usize];
            }
        }
        loc
    }

    /// Cell index ranges (inclusive) covered by a triangle's bounding box, widened slightly so
    /// that points within the barycentric tolerance are in range too.
    fn cell_range(&self, t: &[u32; 3]) -> (usize, usize, usize, usize) {
        let p = t.map(|v| self.map.param[v as usize]);
        let pad = 1e-9 * self.cell.x.min(self.cell.y);
        let lo = Point2::new(p[0].x.min(p[1].x).min(p[2].x), p[0].y.min(p[1].y).min(p[2].y));
        let hi = Point2::new(p[0].x.max(p[1].x).max(p[2].x), p[0].y.max(p[1].y).max(p[2].y));
        let (x0, y0) = self.cell_of(lo - Vector2::new(pad, pad));
        let (x1, y1) = self.cell_of(hi + Vector2::new(pad, pad));
        (x0, x1, y0, y1)
    }

    /// The cells of row `cy` the triangle overlaps (inclusive; padded like [`Self::cell_range`]):
    /// the x-extent of the triangle clipped to the row's strip — its vertices inside the strip
    /// and its edges' crossings of the strip's two lines. Bucketing by this instead of the
    /// bounding box keeps long slivers (a fan's triangles run from the centre to the ring)
    /// out of the cells they do not touch: with the bounding box, a fan of p triangles filled
    /// O(p²) bucket entries (`--points-per-ring 100000`: minutes and GBs).
    fn row_span(&self, t: &[u32; 3], cy: usize) -> Option<(usize, usize)> {
        let p = t.map(|v| self.map.param[v as usize]);
        let pad = 1e-9 * self.cell.x.min(self.cell.y);
        let y_lo =
            if cy == 0 { f64::NEG_INFINITY } else { self.origin.y + cy as f64 * self.cell.y - pad };
        let y_hi = if cy + 1 == self.ny {
            f64::INFINITY
        } else {
            self.origin.y + (cy + 1) as f64 * self.cell.y + pad
        };
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        let mut take = |x: f64| {
            lo = lo.min(x);
            hi = hi.max(x);
        };
        for k in 0..3 {
            let (a, b) = (p[k], p[(k + 1) % 3]);
            if (y_lo..=y_hi).contains(&a.y) {
                take(a.x);
            }
            for y in [y_lo, y_hi] {
                if y.is_finite() && (a.y.min(b.y)..=a.y.max(b.y)).contains(&y) && a.y != b.y {
                    take(a.x + (y - a.y) / (b.y - a.y) * (b.x - a.x));
                }
            }
        }
        if !(lo <= hi) {
            return None;
        }
        let (x0, _) = self.cell_of(Point2::new(lo - pad, self.origin.y));
        let (x1, _) = self.cell_of(Point2::new(hi + pad, self.origin.y));
        Some((x0, x1))
    }

    /// The (clamped) cell containing p.
    fn cell_of(&self, p: Point2) -> (usize, usize) {
        let fx = ((p.x - self.origin.x) / self.cell.x).floor();
        let fy = ((p.y - self.origin.y) / self.cell.y).floor();
        let cx = fx.clamp(0.0, (self.nx - 1) as f64) as usize;
        let cy = fy.clamp(0.0, (self.ny - 1) as f64) as usize;
        (cx, cy)
    }

    fn bucket(&self, cx: usize, cy: usize) -> &[u32] {
        let c = cy * self.nx + cx;
        &self.items[self.start[c] as usize..self.start[c + 1] as usize]
    }

    /// World point of parameter point q, and whether it had to be projected.
    fn world_point(&self, q: Point2) -> (Point2, bool) {
        let (cx, cy) = self.cell_of(q);
        for &f in self.bucket(cx, cy) {
            if let Some(w) = self.barycentric(f as usize, q) {
                return (self.combine(f as usize, w), false);
            }
        }
        (self.project(q), true)
    }

    /// Barycentric coordinates of q in parameter triangle f if it contains q (within the
    /// tolerance) and is not degenerate. The sign of the triangle's orientation cancels, so
    /// folded (inverted) image triangles work too.
    fn barycentric(&self, f: usize, q: Point2) -> Option<[f64; 3]> {
        let [a, b, c] = self.map.triangles[f].map(|v| self.map.param[v as usize]);
        let d = orient2d(a, b, c);
        let longest =
            (b - a).norm_squared().max((c - b).norm_squared()).max((a - c).norm_squared());
        if !(d.abs() > self.degenerate * longest) {
            return None;
        }
        let lb = orient2d(a, q, c) / d;
        let lc = orient2d(a, b, q) / d;
        let la = 1.0 - lb - lc;
        (la >= -self.tol && lb >= -self.tol && lc >= -self.tol).then_some([la, lb, lc])
    }

    fn combine(&self, f: usize, w: [f64; 3]) -> Point2 {
        let [a, b, c] = self.map.triangles[f].map(|v| self.map.world[v as usize]);
        Point2::from(a.coords * w[0] + b.coords * w[1] + c.coords * w[2])
    }

    /// The world point of the nearest point of the parameter image to q: the closest point
    /// over all triangle edges (a clamped barycentric combination with one weight 0), found by
    /// searching rings of buckets of growing Chebyshev distance around q's cell until no
    /// closer edge can exist.
    fn project(&self, q: Point2) -> Point2 {
        let (cx, cy) = self.cell_of(q);
        let min_cell = self.cell.x.min(self.cell.y);
        let mut best = (f64::INFINITY, 0usize, [0.0; 3]);
        let max_r = self.nx.max(self.ny);
        for r in 0..=max_r {
            // Cells at ring r are at least (r − 1) cells away from q.
            if r >= 1 && (r - 1) as f64 * min_cell > best.0.sqrt() {
                break;
            }
            let (x0, x1) = (cx.saturating_sub(r), (cx + r).min(self.nx - 1));
            let (y0, y1) = (cy.saturating_sub(r), (cy + r).min(self.ny - 1));
            for y in y0..=y1 {
                for x in x0..=x1 {
                    if x.abs_diff(cx).max(y.abs_diff(cy)) != r {
                        continue;
                    }
                    for &f in self.bucket(x, y) {
                        self.closest_on_edges(f as usize, q, &mut best);
                    }
                }
            }
        }
        self.combine(best.1, best.2)
    }

    /// Updates `best` = (squared distance, triangle, weights) with triangle f's edges.
    fn closest_on_edges(&self, f: usize, q: Point2, best: &mut (f64, usize, [f64; 3])) {
        let p = self.map.triangles[f].map(|v| self.map.param[v as usize]);
        for e in 0..3 {
            let (i, k) = (e, (e + 1) % 3);
            let d = p[k] - p[i];
            let len2 = d.norm_squared();
            let s = if len2 > 0.0 { ((q - p[i]).dot(&d) / len2).clamp(0.0, 1.0) } else { 0.0 };
            let dist2 = (p[i] + d * s - q).norm_squared();
            if dist2 < best.0 {
                let mut w = [0.0; 3];
                w[i] = 1.0 - s;
                w[k] = s;
                *best = (dist2, f, w);
            }
        }
    }
}

// The test vectors are the reference's printed 6-digit values, not constants.
#[allow(clippy::approx_constant)]
#[cfg(test)]
mod tests {
    use super::*;
    use crate::harmonic::{self, HarmonicParams, dirichlet_position};
    use crate::triangulate::{TriangulateParams, Triangulation, triangulate};
    use std::time::Instant;

    const ALL: [Domain; 4] = [Domain::Square1, Domain::Square2, Domain::Circle1, Domain::Circle2];

    fn assert_close(got: Point2, want: (f64, f64), tol: f64, what: &str) {
        let e = (got - Point2::new(want.0, want.1)).norm();
        assert!(e < tol, "{what}: got {got:?}, want {want:?}");
    }

    fn ring_of(points: Vec<Point2>) -> BoundaryRing {
        BoundaryRing { index: 3, z: 1.5, points }
    }

    fn circle(n: usize, r: f64) -> BoundaryRing {
        ring_of(
            (0..n)
                .map(|k| {
                    let a = 2.0 * PI * k as f64 / n as f64;
                    Point2::new(r * a.cos(), r * a.sin())
                })
                .collect(),
        )
    }

    fn ellipse(n: usize, a: f64, b: f64) -> BoundaryRing {
        ring_of(
            (0..n)
                .map(|k| {
                    let t = 2.0 * PI * k as f64 / n as f64;
                    Point2::new(a * t.cos(), b * t.sin())
                })
                .collect(),
        )
    }

    #[test]
    fn circle2_test_vectors() {
        let g = parameter_grid(Domain::Circle2, 5);
        let rows: [[(f64, f64); 5]; 5] = [
            [
                (1.0, 0.0),
                (0.923880, 0.382683),
                (0.707107, 0.707107),
                (0.382683, 0.923880),
                (0.0, 1.0),
            ],
            [
                (0.923880, -0.382683),
                (0.5, 0.0),
                (0.301777, 0.301777),
                (0.0, 0.5),
                (-0.382683, 0.923880),
            ],
            [
                (0.707107, -0.707107),
                (0.301777, -0.301777),
                (0.0, 0.0),
                (-0.301777, 0.301777),
                (-0.707107, 0.707107),
            ],
            [
                (0.382683, -0.923880),
                (0.0, -0.5),
                (-0.301777, -0.301777),
                (-0.5, 0.0),
                (-0.923880, 0.382683),
            ],
            [
                (0.0, -1.0),
                (-0.382683, -0.923880),
                (-0.707107, -0.707107),
                (-0.923880, -0.382683),
                (-1.0, 0.0),
            ],
        ];
        for (j, row) in rows.iter().enumerate() {
            for (i, &w) in row.iter().enumerate() {
                assert_close(g[j * 5 + i], w, 1e-6, &format!("n = 5 ({i}, {j})"));
            }
        }
        let g = parameter_grid(Domain::Circle2, 7);
        let row1 = [
            (0.965926, -0.258819),
            (0.666667, 0.0),
            (0.581857, 0.221060),
            (0.425381, 0.425381),
            (0.221060, 0.581857),
            (0.0, 0.666667),
            (-0.258819, 0.965926),
        ];
        let row3 = [
            (0.707107, -0.707107),
            (0.425381, -0.425381),
            (0.189679, -0.189679),
            (0.0, 0.0),
            (-0.189679, 0.189679),
            (-0.425381, 0.425381),
            (-0.707107, 0.707107),
        ];
        for i in 0..7 {
            assert_close(g[7 + i], row1[i], 1e-6, &format!("n = 7 ({i}, 1)"));
            assert_close(g[3 * 7 + i], row3[i], 1e-6, &format!("n = 7 ({i}, 3)"));
        }
    }

    #[test]
    fn square2_test_vectors() {
        let g = parameter_grid(Domain::Square2, 5);
        let row0 = [0.0, 0.292893, 0.5, 0.707107, 1.0];
        for i in 0..5 {
            assert_close(g[i], (row0[i], 0.0), 1e-6, &format!("({i}, 0)"));
        }
        let row1 = [(0.0, 0.292893), (0.25, 0.25), (0.5, 0.25), (0.75, 0.25), (1.0, 0.292893)];
        for i in 0..5 {
            assert_close(g[5 + i], row1[i], 1e-6, &format!("({i}, 1)"));
        }
    }

    #[test]
    fn diagonal_nodes_agree_on_both_sides() {
        // A diagonal node lies on a horizontal and a vertical side of its layer: both formulas
        // give the same point, so the original's sector-classification quirks are harmless.
        for n in [4, 5, 6, 7, 10, 11] {
            let (c, m) = ((n as f64 - 1.0) / 2.0, (n - 1) as f64);
            for i in 0..n {
                for j in [i, n - 1 - i] {
                    let (dx, dy) = (i as f64 - c, j as f64 - c);
                    let l = dx.abs();
                    if l == 0.0 {
                        continue;
                    }
                    let phi = |s: f64| -FRAC_PI_4 + FRAC_PI_2 * (s + l) / (2.0 * l);
                    let h = if dy < 0.0 { Side::Bottom } else { Side::Top };
                    let v = if dx < 0.0 { Side::Left } else { Side::Right };
                    let p = circle2_side(h, l / c, phi(dx));
                    let q = circle2_side(v, l / c, phi(dy));
                    assert!((p - q).norm() < 1e-14, "Circle2 n = {n} ({i}, {j}): {p:?} vs {q:?}");
                    let (x, y) = (i as f64 / m, j as f64 / m);
                    assert!((0.5 + l / m * phi(dx).tan() - x).abs() < 1e-14);
                    assert!((0.5 + l / m * phi(dy).tan() - y).abs() < 1e-14);
                }
            }
        }
    }

    #[test]
    fn boundary_nodes_sit_at_their_dirichlet_position() {
        for domain in ALL {
            for n in [3, 4, 5, 8, 11] {
                let n_ring = 4 * (n - 1) * 3 + 1; // not a multiple of the node count
                let g = parameter_grid(domain, n);
                let mut count = 0;
                for j in 0..n {
                    for i in 0..n {
                        if let Some(t) = boundary_parameter(domain, n, i, j, n_ring) {
                            assert!((0.0..n_ring as f64).contains(&t));
                            let d = dirichlet_position(domain, t, n_ring);
                            assert!(
                                (d - g[j * n + i]).norm() < 1e-12,
                                "{domain:?} n = {n} ({i}, {j})"
                            );
                            count += 1;
                        }
                    }
                }
                let expect = if domain == Domain::Circle1 { n } else { 4 * (n - 1) };
                assert_eq!(count, expect);
            }
        }
    }

    #[test]
    fn circle1_seam_and_centre() {
        let n = 6;
        let g = parameter_grid(Domain::Circle1, n);
        for i in 0..n {
            assert!((g[(n - 1) * n + i] - g[i]).norm() < 1e-14);
            assert!(g[i * n].coords.norm() == 0.0);
        }
    }

    #[test]
    fn fan_circle2_on_a_circle_is_the_scaled_grid() {
        let r = 4.0;
        let ring = circle(64, r);
        let tri = triangulate(&ring, Triangulation::Fan, &TriangulateParams::default()).unwrap();
        let map = harmonic::solve(&tri, Domain::Circle2, &HarmonicParams::default()).unwrap();
        for n in [5, 8, 11] {
            let (grid, info) =
                quadrangulate(&ring, &map, Domain::Circle2, n, &QuadParams::default()).unwrap();
            grid.sanity_check().unwrap();
            assert_eq!((grid.index, grid.z, grid.n), (3, 1.5, n));
            let g = parameter_grid(Domain::Circle2, n);
            for (k, (p, q)) in grid.points.iter().zip(&g).enumerate() {
                // The fan is the inscribed 64-gon: radial error ≤ r(1 − cos(π/64)).
                assert!((p - q * r).norm() < r * 2e-3, "n = {n} node {k}: {p:?} vs {:?}", q * r);
            }
            let _ = info;
        }
    }

    #[test]
    fn inverse_map_on_an_ellipse() {
        // The exact harmonic map of an ellipse onto the square is not known in closed form,
        // but the round trip is: mapping the world grid forward again (piecewise linearly on
        // the same triangulation) must return the parameter grid.
        let ring = ellipse(80, 12.0, 5.0);
        let tri = triangulate(&ring, Triangulation::Cdt, &TriangulateParams::default()).unwrap();
        for domain in ALL {
            let map = harmonic::solve(&tri, domain, &HarmonicParams::default()).unwrap();
            let n = 9;
            let (grid, info) =
                quadrangulate(&ring, &map, domain, n, &QuadParams::default()).unwrap();
            let g = parameter_grid(domain, n);
            let fwd = HarmonicMap {
                world: map.param.clone(),
                param: map.world.clone(),
                triangles: map.triangles.clone(),
                info: map.info,
            };
            let back = Locator::new(&fwd, &QuadParams::default(), fwd.triangles.len());
            let mut worst = 0.0f64;
            for j in 1..n - 1 {
                for i in 1..n - 1 {
                    let (p, _) = back.world_point(grid.node(i, j));
                    worst = worst.max((p - g[j * n + i]).norm());
                }
            }
            assert!(worst < 1e-9, "{domain:?}: round-trip error {worst}");
            assert_eq!(info.projected, 0, "{domain:?}");
            // Boundary nodes are on the ring.
            for b in 0..n {
                if let Some(t) = boundary_parameter(domain, n, n - 1, b, 80) {
                    assert_eq!(grid.node(n - 1, b), ring.at(t));
                }
            }
            // All interior nodes lie inside the ellipse.
            for p in &grid.points {
                assert!((p.x / 12.0).powi(2) + (p.y / 5.0).powi(2) <= 1.0 + 1e-9);
            }
        }
    }

    #[test]
    fn even_n_and_projection_count() {
        // A coarse circle: Circle2 grid points in the circular segments outside the inscribed
        // hexagon are projected, never an error.
        let ring = circle(6, 1.0);
        let tri = triangulate(&ring, Triangulation::Fan, &TriangulateParams::default()).unwrap();
        let map = harmonic::solve(&tri, Domain::Circle2, &HarmonicParams::default()).unwrap();
        for n in [4, 6, 10, 20] {
            let (grid, info) =
                quadrangulate(&ring, &map, Domain::Circle2, n, &QuadParams::default()).unwrap();
            grid.sanity_check().unwrap();
            if n == 20 {
                assert!(info.projected > 0);
            }
            for p in &grid.points {
                assert!(p.coords.norm() <= 1.0 + 1e-12);
            }
        }
    }

    #[test]
    fn errors() {
        let ring = circle(12, 1.0);
        let tri = triangulate(&ring, Triangulation::Fan, &TriangulateParams::default()).unwrap();
        let map = harmonic::solve(&tri, Domain::Square1, &HarmonicParams::default()).unwrap();
        let q = QuadParams::default();
        assert_eq!(
            quadrangulate(&ring, &map, Domain::Square1, 2, &q),
            Err(QuadError::TooFewNodes { n: 2 })
        );
        let other = circle(12, 2.0);
        assert!(matches!(
            quadrangulate(&other, &map, Domain::Square1, 5, &q),
            Err(QuadError::MapMismatch(_))
        ));
        let mut bad = map.clone();
        bad.param[12].x = f64::NAN;
        assert_eq!(
            quadrangulate(&ring, &bad, Domain::Square1, 5, &q),
            Err(QuadError::NonFinite { vertex: 12 })
        );
    }

    #[test]
    fn timing_101_grid_on_cdt() {
        let ring = ellipse(200, 30.0, 18.0);
        let params = TriangulateParams { max_area_factor: 2000.0, ..TriangulateParams::default() };
        let tri = triangulate(&ring, Triangulation::Cdt, &params).unwrap();
        let map = harmonic::solve(&tri, Domain::Circle2, &HarmonicParams::default()).unwrap();
        let start = Instant::now();
        let (grid, info) =
            quadrangulate(&ring, &map, Domain::Circle2, 101, &QuadParams::default()).unwrap();
        let dt = start.elapsed();
        grid.sanity_check().unwrap();
        eprintln!(
            "101×101 grid on {} triangles: {:.2} ms ({} projected, {} CG iterations)",
            map.triangles.len(),
            dt.as_secs_f64() * 1e3,
            info.projected,
            map.info.iterations
        );
        assert!(map.triangles.len() >= 2000);
        assert!(dt.as_secs_f64() < 0.1, "{dt:?}");
    }

    /// A concave bean (as in the triangulate tests), 40 equidistant-ish points.
    fn bean(n: usize) -> BoundaryRing {
        let r = |a: f64| 10.0 * (1.0 - 0.6 * a.sin().max(0.0).powi(3)) * (1.0 + 0.3 * a.cos());
        let pts = (0..n).map(|k| {
            let a = 2.0 * PI * k as f64 / n as f64;
            Point2::new(1.5 * r(a) * a.cos(), r(a) * a.sin())
        });
        ring_of(pts.collect())
    }

    #[test]
    fn every_method_and_domain_on_a_concave_slice() {
        // Hull on a concave slice folds the parameter image; the map must still succeed, and
        // the whole per-slice chain stays fast (43 biceps slices: 40 points, 11×11 grid).
        let ring = bean(40);
        let start = Instant::now();
        let mut projected = 0;
        for _ in 0..43 {
            for method in Triangulation::ALL {
                let tri = triangulate(&ring, method, &TriangulateParams::default()).unwrap();
                for domain in ALL {
                    let map = harmonic::solve(&tri, domain, &HarmonicParams::default()).unwrap();
                    let (grid, info) =
                        quadrangulate(&ring, &map, domain, 11, &QuadParams::default()).unwrap();
                    grid.sanity_check().unwrap();
                    projected += info.projected;
                }
            }
        }
        let dt = start.elapsed().as_secs_f64();
        eprintln!("43 slices × 3 methods × 4 domains: {:.1} ms ({projected} projected)", dt * 1e3);
        assert!(dt < 2.0);
    }

    #[test]
    fn random_star_shaped_slices_never_fail() {
        // Property test with a fixed seed: random star-shaped polygons (random radii at sorted
        // random angles) go through every method and domain without error.
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut rnd = move || {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        for case in 0..40 {
            let n = 8 + (rnd() * 60.0) as usize;
            let mut angles: Vec<f64> = (0..n).map(|_| rnd() * 2.0 * PI).collect();
            angles.sort_by(f64::total_cmp);
            let pts = angles.iter().map(|&a| {
                let r = 5.0 + 5.0 * rnd();
                Point2::new(100.0 + r * a.cos(), -50.0 + r * a.sin())
            });
            let ring = ring_of(pts.collect());
            for method in Triangulation::ALL {
                let tri = match triangulate(&ring, method, &TriangulateParams::default()) {
                    Ok(t) => t,
                    Err(e) => panic!("case {case} {method:?}: {e}"),
                };
                tri.sanity_check_against(&ring).unwrap();
                for domain in ALL {
                    let map = harmonic::solve(&tri, domain, &HarmonicParams::default()).unwrap();
                    let (grid, _) =
                        quadrangulate(&ring, &map, domain, 7, &QuadParams::default()).unwrap();
                    grid.sanity_check().unwrap();
                }
            }
        }
    }
}
