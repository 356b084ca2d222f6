//! Stage `harmonic` [seed 1.4.3, Eqs. 1.3–1.7]: the discrete harmonic map y = (u, v) from a
//! slice triangulation onto the parameter domain Ω_p (unit square or unit circle).
//!
//! u and v solve Δu = Δv = 0 on the slice (Eq. 1.3) with Dirichlet data on the boundary
//! (Eq. 1.4): a boundary vertex with boundary parameter t goes to [`dirichlet_position`], the
//! point at fraction s = t/n_ring of the perimeter of ∂Ω_p. As ring points are equidistant in
//! arc length and inserted boundary vertices carry t = k + α, the map of the boundary is
//! uniform in arc length, as the seed requires.
//!
//! Discretization: P1 finite elements, i.e. the standard linear hat functions on triangles,
//! as the seed's text says. The element stiffness matrix is K_ij = A ∇φ_i·∇φ_j (the cotangent
//! formula). The original code (reference §3.5) instead integrated the *bilinear* Q1 functions
//! (1−ξ₁)(1−ξ₂), ξ₁(1−ξ₂), (1−ξ₁)ξ₂ over triangles; those do not sum to one, so the rows of
//! its stiffness matrix do not sum to zero and the solution does not reproduce constants:
//! for the centre fan the centre's value is a weighted mean of the boundary values with
//! weights summing to less than one (2/3 for the reference triangle), which pulls the mapped
//! centre towards the origin of the parameter plane. Our P1 map reproduces linear functions
//! exactly (patch test) and maps the fan centre of a symmetric slice to the domain's centre.
//!
//! The system K_II u_I = −K_IB u_B (Eq. 1.7 with M_u = K_II, M_f = K_IB) is symmetric positive
//! definite and is solved with [`linalg::cg`], once for u and once for v.

// `!(x > 0.0)` is deliberate throughout: unlike `x <= 0.0` it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use crate::geom::Point2;
use crate::linalg::{self, CgInfo, CgParams, Csr, SolveError};
use crate::triangulate::{BoundaryVertex, SliceTriangulation};
pub use myomesh_proto::spec::Domain;
use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};
use thiserror::Error;

/// Tunables of the harmonic-map solve.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct HarmonicParams {
    /// Conjugate-gradient tolerances for the two solves (defaults: see [`CgParams`]).
    pub solver: CgParams,
}

/// The discrete harmonic map of one slice: vertex v of the triangulation sits at `world[v]` in
/// the slice and at `param[v]` = (u, v) in the parameter domain.
#[derive(Debug, Clone, PartialEq)]
pub struct HarmonicMap {
    pub world: Vec<Point2>,
    pub param: Vec<Point2>,
    /// The triangulation's triangles (counter-clockwise in world space; in parameter space
    /// they may be degenerate or folded where the map is not injective, seed 1.4.8).
    pub triangles: Vec<[u32; 3]>,
    /// The two CG solves: `iterations` is their sum, `residual` the larger final residual.
    /// Zero iterations when there is no interior unknown (Hull triangulation).
    pub info: CgInfo,
}

/// Why the harmonic map could not be computed.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum HarmonicError {
    #[error("invalid triangulation: {0}")]
    InvalidTriangulation(String),
    #[error(
        "triangle {triangle} {vertices:?} has non-positive area {area:e} and touches an \
         interior vertex"
    )]
    DegenerateTriangle { triangle: usize, vertices: [u32; 3], area: f64 },
    #[error("interior vertex {vertex} belongs to no triangle")]
    IsolatedVertex { vertex: usize },
    #[error("solving for {component}: {source}")]
    Solve { component: &'static str, source: SolveError },
}

/// Position on the border ∂Ω_p of the parameter domain for boundary parameter t ∈ [0, n_ring)
/// (taken modulo n_ring), with s = t/n_ring ∈ [0, 1) the fraction of the perimeter [seed
/// Eq. 1.4; reference §3.5]. Dimensionless; counter-clockwise like the rings.
///
/// * Circle1, Circle2 (unit circle): φ = 2πs, y = (cos φ, sin φ).
/// * Square1 (unit square walked counter-clockwise from (0, 0)): with q = 4s, side ⌊q⌋ and
///   α = q − ⌊q⌋: bottom (α, 0), right (1, α), top (1 − α, 1), left (0, 1 − α).
/// * Square2: the same sides, but the coordinate along a side is f(α) = ½ + ½·tan(−π/4 + π/2·α)
///   (top and left reversed: f(1 − α)), which crowds points towards the corners.
pub fn dirichlet_position(domain: Domain, t: f64, n_ring: usize) -> Point2 {
    let s = (t / n_ring as f64).rem_euclid(1.0);
    match domain {
        Domain::Circle1 | Domain::Circle2 => {
            let phi = 2.0 * PI * s;
            Point2::new(phi.cos(), phi.sin())
        }
        Domain::Square1 => square_side(s, |a| a),
        Domain::Square2 => square_side(s, |a| 0.5 + 0.5 * (-FRAC_PI_4 + FRAC_PI_2 * a).tan()),
    }
}

/// The unit square's perimeter at fraction s, with `f` the position law along a side.
fn square_side(s: f64, f: impl Fn(f64) -> f64) -> Point2 {
    let q = 4.0 * s;
    let side = (q.floor() as usize).min(3);
    let a = (q - side as f64).clamp(0.0, 1.0);
    match side {
        0 => Point2::new(f(a), 0.0),
        1 => Point2::new(1.0, f(a)),
        2 => Point2::new(f(1.0 - a), 1.0),
        _ => Point2::new(0.0, f(1.0 - a)),
    }
}

/// Computes the harmonic map of `tri` onto `domain` [seed 1.4.3]: Dirichlet data
/// [`dirichlet_position`] at every boundary vertex, P1 FEM inside.
pub fn solve(
    tri: &SliceTriangulation,
    domain: Domain,
    params: &HarmonicParams,
) -> Result<HarmonicMap, HarmonicError> {
    let data: Vec<Point2> =
        tri.boundary.iter().map(|b| dirichlet_position(domain, b.t, tri.n_ring)).collect();
    solve_dirichlet(tri, &data, params)
}

/// Tunables of the harmonic fan centre ([`solve_centred_fan`]).
#[derive(Debug, Clone, PartialEq)]
pub struct FanCentreParams {
    /// Fixed-point iterations at most.
    pub max_iterations: usize,
    /// Stop when the centre moves less than this fraction of the slice's diameter.
    pub tolerance: f64,
}

impl Default for FanCentreParams {
    fn default() -> Self {
        // On the biceps the iteration settles to 1e-9 within about 6 steps.
        FanCentreParams { max_iterations: 20, tolerance: 1e-9 }
    }
}

/// For a fan triangulation: moves the centre vertex to where the harmonic map sends it to
/// the centre of the parameter domain ((0,0) of the unit circle, (½,½) of the square), and
/// returns the moved triangulation with its map.
///
/// With one interior vertex the discrete map places the domain centre wherever the fan's
/// piecewise-linear inverse puts it; the seed's centre of gravity has no reason to be that
/// point, and the grid's inner layers are then pulled off-centre. The fixed point
/// c ← y⁻¹(centre), solved again after each move, makes the centre vertex and the domain
/// centre correspond. A step that would invert or flatten a fan triangle is not taken. (The
/// original's optimized centre, its triangulation type 3, serves the same purpose with an
/// ad-hoc objective; reference §3.4.) Measured on the biceps (43 slices, 40 points, 11 × 11,
/// circle 2): relative edge-length std 0.2439 → 0.2358, script length variance 0.0478 →
/// 0.0456.
pub fn solve_centred_fan(
    tri: &SliceTriangulation,
    domain: Domain,
    params: &HarmonicParams,
    centre: &FanCentreParams,
) -> Result<(SliceTriangulation, HarmonicMap), HarmonicError> {
    let mut tri = tri.clone();
    let mut map = solve(&tri, domain, params)?;
    let c = tri.n_ring;
    if tri.points.len() != c + 1 {
        return Ok((tri, map)); // not a fan
    }
    let n = tri.n_ring;
    let diameter = crate::geom::Aabb2::of(&tri.points[..n]).diagonal();
    let target = if domain.is_circle() { Point2::new(0.0, 0.0) } else { Point2::new(0.5, 0.5) };
    let min_area = 1e-6 * crate::geom::polygon_area(&tri.points[..n]) / n as f64;
    for _ in 0..centre.max_iterations {
        let Some(x) = preimage(&map, target) else { break };
        let fan_ok = (0..n).all(|k| {
            0.5 * crate::geom::orient2d(x, tri.points[k], tri.points[(k + 1) % n]) >= min_area
        });
        if !fan_ok {
            break;
        }
        let step = (x - tri.points[c]).norm();
        tri.points[c] = x;
        map = solve(&tri, domain, params)?;
        if step <= centre.tolerance * diameter {
            break;
        }
    }
    Ok((tri, map))
}

/// The world point the map sends to parameter point `y`: barycentric in the first parameter
/// triangle that contains it.
fn preimage(map: &HarmonicMap, y: Point2) -> Option<Point2> {
    for t in &map.triangles {
        let [a, b, d] = t.map(|v| v as usize);
        let (pa, pb, pd) = (map.param[a], map.param[b], map.param[d]);
        let det = crate::geom::orient2d(pa, pb, pd);
        if det <= 0.0 {
            continue;
        }
        let l1 = crate::geom::orient2d(y, pb, pd) / det;
        let l2 = crate::geom::orient2d(pa, y, pd) / det;
        let l3 = 1.0 - l1 - l2;
        if l1 >= 0.0 && l2 >= 0.0 && l3 >= 0.0 {
            let w = map.world[a].coords * l1 + map.world[b].coords * l2 + map.world[d].coords * l3;
            return Some(Point2::from(w));
        }
    }
    None
}

/// The discrete harmonic extension of arbitrary Dirichlet data: `data[i]` is the (u, v)
/// prescribed at vertex `tri.boundary[i].vertex`. Every other vertex is an unknown of
/// K_II y_I = −K_IB y_B, with the P1 stiffness K_ij = Σ_e A_e ∇φ_i·∇φ_j.
pub fn solve_dirichlet(
    tri: &SliceTriangulation,
    data: &[Point2],
    params: &HarmonicParams,
) -> Result<HarmonicMap, HarmonicError> {
    let nv = tri.points.len();
    let (dof, n_free) = number_unknowns(tri, data.len())?;
    let mut param = vec![Point2::origin(); nv];
    for (b, &d) in tri.boundary.iter().zip(data) {
        param[b.vertex as usize] = d;
    }
    let mut info = CgInfo::default();
    if n_free > 0 {
        let (k_ii, rhs) = assemble(tri, &dof, n_free, &param)?;
        let mut sol = [vec![0.0; n_free], vec![0.0; n_free]];
        for (c, name) in [(0, "u"), (1, "v")] {
            let i = linalg::cg(&k_ii, &rhs[c], &mut sol[c], &params.solver)
                .map_err(|source| HarmonicError::Solve { component: name, source })?;
            info.iterations += i.iterations;
            info.residual = info.residual.max(i.residual);
        }
        for (v, &d) in dof.iter().enumerate() {
            if d != u32::MAX {
                param[v] = Point2::new(sol[0][d as usize], sol[1][d as usize]);
            }
        }
    }
    Ok(HarmonicMap { world: tri.points.clone(), param, triangles: tri.triangles.clone(), info })
}

/// Unknown number of every vertex (`u32::MAX` for Dirichlet vertices) and the unknown count;
/// checks the indices the solve relies on.
fn number_unknowns(
    tri: &SliceTriangulation,
    n_data: usize,
) -> Result<(Vec<u32>, usize), HarmonicError> {
    let nv = tri.points.len();
    let bad = |m: String| Err(HarmonicError::InvalidTriangulation(m));
    if n_data != tri.boundary.len() {
        return bad(format!(
            "{n_data} Dirichlet values for {} boundary vertices",
            tri.boundary.len()
        ));
    }
    if tri.n_ring < 3 || tri.n_ring > nv {
        return bad(format!("n_ring = {} with {nv} vertices", tri.n_ring));
    }
    let mut dof = vec![0u32; nv];
    for &BoundaryVertex { vertex, t } in &tri.boundary {
        let v = vertex as usize;
        if v >= nv || !t.is_finite() {
            return bad(format!("boundary vertex {vertex} (t = {t}) invalid"));
        }
        if dof[v] == u32::MAX {
            return bad(format!("vertex {vertex} listed twice on the boundary"));
        }
        dof[v] = u32::MAX;
    }
    let mut n_free = 0usize;
    for d in dof.iter_mut().filter(|d| **d != u32::MAX) {
        *d = n_free as u32;
        n_free += 1;
    }
    if let Some((f, t)) =
        tri.triangles.iter().enumerate().find(|(_, t)| t.iter().any(|&v| v as usize >= nv))
    {
        return bad(format!("triangle {f} {t:?} has an index ≥ {nv}"));
    }
    Ok((dof, n_free))
}

/// Assembles K_II (CSR) and the right-hand sides −K_IB u_B, −K_IB v_B from the P1 element
/// matrices K_ij = (e_i·e_j)/(4A), e_i the edge opposite vertex i (counter-clockwise), A the
/// triangle area [seed Eq. 1.7, with correct linear hat functions].
fn assemble(
    tri: &SliceTriangulation,
    dof: &[u32],
    n_free: usize,
    dirichlet: &[Point2],
) -> Result<(Csr, [Vec<f64>; 2]), HarmonicError> {
    let mut triplets = Vec::with_capacity(9 * tri.triangles.len());
    let mut rhs = [vec![0.0; n_free], vec![0.0; n_free]];
    for (f, t) in tri.triangles.iter().enumerate() {
        if t.iter().all(|&v| dof[v as usize] == u32::MAX) {
            continue;
        }
        let p = t.map(|v| tri.points[v as usize]);
        let e = [p[2] - p[1], p[0] - p[2], p[1] - p[0]];
        let area = 0.5 * crate::geom::cross2(e[2], -e[1]);
        if !(area > 0.0) {
            return Err(HarmonicError::DegenerateTriangle { triangle: f, vertices: *t, area });
        }
        for i in 0..3 {
            let di = dof[t[i] as usize];
            if di == u32::MAX {
                continue;
            }
            for j in 0..3 {
                let k = e[i].dot(&e[j]) / (4.0 * area);
                let dj = dof[t[j] as usize];
                if dj == u32::MAX {
                    let g = dirichlet[t[j] as usize];
                    rhs[0][di as usize] -= k * g.x;
                    rhs[1][di as usize] -= k * g.y;
                } else {
                    triplets.push((di as usize, dj as usize, k));
                }
            }
        }
    }
    let k_ii = Csr::from_triplets(n_free, &triplets)
        .map_err(|source| HarmonicError::Solve { component: "assembly", source })?;
    if let Some(r) = k_ii.diagonal().iter().position(|&d| !(d > 0.0)) {
        let vertex = dof.iter().position(|&d| d as usize == r).unwrap_or(usize::MAX);
        return Err(HarmonicError::IsolatedVertex { vertex });
    }
    Ok((k_ii, rhs))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::boundary::BoundaryRing;
    use crate::triangulate::{TriangulateParams, Triangulation, triangulate};

    fn ring_of(points: Vec<Point2>) -> BoundaryRing {
        BoundaryRing { index: 0, z: 0.0, points }
    }

    fn circle(n: usize, r: f64, c: Point2, phase: f64) -> BoundaryRing {
        ring_of(
            (0..n)
                .map(|k| {
                    let a = phase + 2.0 * PI * k as f64 / n as f64;
                    c + crate::geom::Vector2::new(a.cos(), a.sin()) * r
                })
                .collect(),
        )
    }

    fn ellipse(n: usize) -> BoundaryRing {
        // Not equidistant in arc length, which does not matter for these tests.
        ring_of(
            (0..n)
                .map(|k| {
                    let a = 2.0 * PI * k as f64 / n as f64;
                    Point2::new(3.0 + 20.0 * a.cos(), -2.0 + 8.0 * a.sin())
                })
                .collect(),
        )
    }

    #[test]
    fn dirichlet_positions() {
        let n = 16;
        let close = |a: Point2, b: Point2| (a - b).norm() < 1e-14;
        assert!(close(dirichlet_position(Domain::Circle1, 0.0, n), Point2::new(1.0, 0.0)));
        assert!(close(dirichlet_position(Domain::Circle2, 4.0, n), Point2::new(0.0, 1.0)));
        assert!(close(dirichlet_position(Domain::Circle1, 16.0, n), Point2::new(1.0, 0.0)));
        for (t, p) in [(0.0, (0.0, 0.0)), (2.0, (0.5, 0.0)), (4.0, (1.0, 0.0)), (6.0, (1.0, 0.5))] {
            assert!(close(dirichlet_position(Domain::Square1, t, n), Point2::new(p.0, p.1)));
        }
        for (t, p) in [(8.0, (1.0, 1.0)), (11.0, (0.25, 1.0)), (13.0, (0.0, 0.75))] {
            assert!(close(dirichlet_position(Domain::Square1, t, n), Point2::new(p.0, p.1)));
        }
        // Square2 on the bottom: α = 1/4 → 0.5 + 0.5 tan(−π/8) = 0.292893…
        let q = dirichlet_position(Domain::Square2, 1.0, n);
        assert!((q.x - 0.292_893_218_813_452_5).abs() < 1e-12 && q.y == 0.0);
        let q = dirichlet_position(Domain::Square2, 11.0, n); // top, α = 3/4 → x = 1 − f(3/4)
        assert!((q.x - 0.292_893_218_813_452_5).abs() < 1e-12 && q.y == 1.0);
        let q = dirichlet_position(Domain::Square2, 13.0, n); // left, α = 1/4 → y = 1 − f(1/4)
        assert!((q.y - 0.707_106_781_186_547_5).abs() < 1e-12 && q.x == 0.0);
        // Continuity at the corners.
        for d in [Domain::Square1, Domain::Square2] {
            for c in 1..4 {
                let t = 4.0 * c as f64;
                let (a, b) = (dirichlet_position(d, t - 1e-12, n), dirichlet_position(d, t, n));
                assert!((a - b).norm() < 1e-11, "{d:?} corner {c}");
            }
        }
    }

    #[test]
    fn patch_test_linear_data_is_reproduced() {
        let ring = ellipse(48);
        let tri = triangulate(&ring, Triangulation::Cdt, &TriangulateParams::default()).unwrap();
        assert!(tri.points.len() > tri.boundary.len() + 20, "CDT must have interior vertices");
        let g = |p: Point2| Point2::new(0.3 + 1.7 * p.x - 0.4 * p.y, -2.0 + 0.25 * p.x + 0.9 * p.y);
        let data: Vec<Point2> =
            tri.boundary.iter().map(|b| g(tri.points[b.vertex as usize])).collect();
        let params = HarmonicParams {
            solver: CgParams { rel_tol: 1e-14, abs_tol: 1e-15, ..CgParams::default() },
        };
        let map = solve_dirichlet(&tri, &data, &params).unwrap();
        let mut worst = 0.0f64;
        for (w, p) in map.world.iter().zip(&map.param) {
            worst = worst.max((g(*w) - p).norm());
        }
        assert!(worst < 1e-10, "patch test error {worst}");
        // Also with the default tolerance the error stays far below the mesh size.
        let map = solve_dirichlet(&tri, &data, &HarmonicParams::default()).unwrap();
        let worst =
            map.world.iter().zip(&map.param).map(|(w, p)| (g(*w) - p).norm()).fold(0.0, f64::max);
        eprintln!("patch test error with the default tolerance: {worst:e}");
        assert!(worst < 1e-10, "patch test error with default tolerance {worst}");
    }

    #[test]
    fn circle_maps_to_a_similarity() {
        let (r, c, phase) = (7.0, Point2::new(2.0, -1.0), 0.3);
        let ring = circle(64, r, c, phase);
        let tri = triangulate(&ring, Triangulation::Cdt, &TriangulateParams::default()).unwrap();
        let map = solve(&tri, Domain::Circle2, &HarmonicParams::default()).unwrap();
        let (cs, sn) = ((-phase).cos(), (-phase).sin());
        let mut worst = 0.0f64;
        for (w, p) in map.world.iter().zip(&map.param) {
            let d = (w - c) / r;
            let expect = Point2::new(cs * d.x - sn * d.y, sn * d.x + cs * d.y);
            worst = worst.max((expect - p).norm());
        }
        // Inserted boundary vertices lie on chords but map onto the arc: ≈ 1 − cos(π/64).
        assert!(worst < 3e-3, "deviation from a similarity {worst}");
        assert!(map.info.iterations > 0 && map.info.residual <= 1e-12);
    }

    #[test]
    fn fan_centre_of_regular_polygon() {
        for n in [3, 8, 17, 400] {
            let ring = circle(n, 5.0, Point2::new(10.0, 20.0), 0.0);
            let tri =
                triangulate(&ring, Triangulation::Fan, &TriangulateParams::default()).unwrap();
            let map = solve(&tri, Domain::Circle1, &HarmonicParams::default()).unwrap();
            assert!(map.param[n].coords.norm() < 1e-12, "n = {n}: {:?}", map.param[n]);
            if n % 4 == 0 {
                let map = solve(&tri, Domain::Square1, &HarmonicParams::default()).unwrap();
                assert!((map.param[n] - Point2::new(0.5, 0.5)).norm() < 1e-12);
            }
        }
    }

    #[test]
    fn hull_has_no_unknowns() {
        let ring = ellipse(30);
        let tri = triangulate(&ring, Triangulation::Hull, &TriangulateParams::default()).unwrap();
        let map = solve(&tri, Domain::Square1, &HarmonicParams::default()).unwrap();
        assert_eq!(map.info, CgInfo::default());
        for b in &tri.boundary {
            assert_eq!(map.param[b.vertex as usize], dirichlet_position(Domain::Square1, b.t, 30));
        }
    }

    #[test]
    fn invalid_input_is_an_error() {
        let ring = circle(8, 1.0, Point2::origin(), 0.0);
        let mut tri =
            triangulate(&ring, Triangulation::Fan, &TriangulateParams::default()).unwrap();
        tri.points.push(Point2::new(0.1, 0.1)); // an unknown in no triangle
        assert!(matches!(
            solve(&tri, Domain::Circle1, &HarmonicParams::default()),
            Err(HarmonicError::IsolatedVertex { vertex: 9 })
        ));
        tri.points.pop();
        tri.points[8] = tri.points[0]; // the centre on the boundary: degenerate triangles
        assert!(matches!(
            solve(&tri, Domain::Circle1, &HarmonicParams::default()),
            Err(HarmonicError::DegenerateTriangle { .. })
        ));
        tri.triangles[0][1] = 99;
        assert!(matches!(
            solve(&tri, Domain::Circle1, &HarmonicParams::default()),
            Err(HarmonicError::InvalidTriangulation(_))
        ));
    }
}
