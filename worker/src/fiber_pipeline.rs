//! The serial fiber algorithm (Alg. 2) as one call: the 3D mesh of Alg. 1 on the fibers'
//! z-range → Laplace potential flow → streamlines from seeds on the middle slice → fibers at
//! equidistant z, completed, repaired and refined → the two fiber grids (with and without the
//! boundary layer) and their quality.
//!
//! Key fiber (i, j) of a K × K key grid starts on the middle slice at the index-space position
//! (i/(K−1)·(nx−1), j/(K−1)·(ny−1)) of the mesh's grid (bilinear in its quads): the seeds are
//! at regular subdivisions of the 3D elements [seed 1.4.6], as dense as asked.
//!
//! The outermost ring of fibers lies on the muscle surface. At every fiber level z_k the four
//! corner fibers are where the diagonal ray from the neighbouring interior fiber, continuing the
//! direction from the next one inwards, leaves the surface's cross-section at z_k; the other
//! surface fibers are equidistant in arc length between them. The surface fibers thus follow
//! the traced interior fibers instead of the slices' index lines, which twist relative to the
//! flow (measured on the biceps, 33 × 33: length variance 0.47 with index-line surface fibers;
//! 17 × 17: 0.041 with rays for every surface fiber, 0.026 with arc-equidistant sides). Where no second interior fiber exists (a 3 × 3 key
//! grid), the ray points from the interior fiber to the provisional surface fiber on the
//! slices' boundary index line, which also anchors the repair of interior fibers next to the
//! surface before the final ring is built.

use crate::fibers::{self, FiberGrid, SampleParams};
use crate::geom::{Point2, Point3, point_in_polygon};
use crate::laplace::{self, Boundary, Element, LaplaceParams, Potential};
use crate::pipeline::{self, MeshError, MeshParams, MeshResult};
use crate::progress::{Progress, Stage};
use crate::rings;
use crate::stack::HexMesh;
use crate::surface::Surface;
use crate::trace::{
    self, CompletionParams, EndPlanes, GradientField, NodalGradientField, Order, SolutionGradient,
    Termination, TraceParams,
};
use myomesh_proto::spec::{
    ElementOrder, FiberSpec, FlowBoundary, GradientSource, Integrator, MeshSpec,
};
use std::time::Instant;

/// Why fibers could not be built.
#[derive(Debug, thiserror::Error)]
pub enum FiberError {
    #[error(transparent)]
    Mesh(#[from] MeshError),
    #[error("potential flow: {0}")]
    Laplace(#[from] laplace::LaplaceError),
    #[error("gradient field: {0}")]
    Field(#[from] trace::FieldError),
    #[error("streamline tracing: {0}")]
    Trace(#[from] trace::TraceError),
    #[error(
        "none of the {traced} streamlines reached both end planes; the flow field or the step is \
         unusable here (try --step 0.01, --refinement 2, or check the z-range)"
    )]
    NothingTraced { traced: usize },
    #[error(
        "{invalid} of {total} fibers stayed invalid after repair (no valid neighbours on both \
         sides); try a smaller --step, --refinement 2, or a z-range further inside the muscle"
    )]
    Unrepaired { invalid: usize, total: usize },
}

/// Everything a fiber run produced.
#[derive(Debug)]
pub struct FiberResult {
    pub mesh: MeshResult,
    pub potential_info: laplace::LaplaceInfo,
    /// N × N fibers including the surface ring.
    pub with_boundary: FiberGrid,
    /// (N − 2) × (N − 2) fibers.
    pub no_boundary: FiberGrid,
    /// Per key fiber (index j·K + i of the key grid): how its two branches ended (surface
    /// fibers: `ReachedEnd`).
    pub terminations: Vec<(Termination, Termination)>,
    pub traced: usize,
    pub reached_both_ends: usize,
    pub completed: usize,
    pub repaired: usize,
    /// Interior fiber points that lay outside the surface's cross-section (where the mesh's
    /// chords cut inside a concave surface) and were moved onto it.
    pub clamped: usize,
    pub global_searches: usize,
    pub stage_seconds: Vec<(String, f64)>,
    pub warnings: Vec<String>,
}

/// Runs Alg. 2 on a prepared surface. `mesh` gives the 3D mesh's options (its z-range is
/// replaced by the fibers').
pub fn fibers3d(
    surface: &Surface,
    mesh: &MeshSpec,
    spec: &FiberSpec,
    progress: &dyn Progress,
) -> Result<FiberResult, FiberError> {
    let mut laps = Vec::new();
    let mut t = Instant::now();
    let mut lap = |name: &str, t: &mut Instant| {
        laps.push((name.to_string(), t.elapsed().as_secs_f64()));
        *t = Instant::now();
    };
    let key_n = (spec.fibers - 1) / (spec.fine + 1) + 1;
    let mesh_spec = MeshSpec { z_range: spec.z_range, ..mesh.clone() };
    let m = pipeline::mesh3d(surface, &mesh_spec, &MeshParams::default(), progress)?;
    lap("mesh", &mut t);

    let lp = LaplaceParams {
        element: match spec.element {
            ElementOrder::Q1 => Element::Q1,
            ElementOrder::Q2 => Element::Q2,
        },
        boundary: match spec.boundary {
            FlowBoundary::Dirichlet => Boundary::Dirichlet,
            FlowBoundary::Neumann => Boundary::Neumann,
        },
        refinement: spec.refinement,
        ..LaplaceParams::default()
    };
    progress.report(Stage::Laplace, 0, 1);
    let potential = laplace::solve(&m.mesh, &lp)?;
    progress.report(Stage::Laplace, 1, 1);
    lap("laplace", &mut t);

    let n_points =
        fibers::points_for_element_length(spec.z_range[0], spec.z_range[1], spec.element_length);
    let (key, stats) = key_fibers(&m.mesh, &potential, spec, key_n, n_points, progress)?;
    lap("trace", &mut t);

    let mut grid = key.grid;
    let invalid: Vec<bool> = grid.valid.iter().map(|v| !v).collect();
    let repaired = invalid.iter().filter(|&&v| v).count();
    // Repair against the provisional surface ring, build the final ring from the interior,
    // repair again against it, and rebuild the ring from the repaired interior.
    let info = fibers::repair(&mut grid);
    if info.unrepaired > 0 {
        return Err(FiberError::Unrepaired { invalid: info.unrepaired, total: grid.nx * grid.ny });
    }
    if key_traced(&stats) == 0 && stats.traced > 0 {
        return Err(FiberError::NothingTraced { traced: stats.traced });
    }
    let mut warnings = Vec::new();
    if 2 * key_traced(&stats) < stats.traced {
        warnings.push(format!(
            "only {} of {} streamlines reached both end planes (or were completed); the others \
             were interpolated from their neighbours",
            key_traced(&stats),
            stats.traced
        ));
    }
    let sections = cross_sections(surface, &grid, mesh.multiple_loops)?;
    surface_fibers(&sections, &mut grid);
    if repaired > 0 {
        for (f, &bad) in invalid.iter().enumerate() {
            let (i, j) = (f % grid.nx, f / grid.nx);
            if bad && i > 0 && j > 0 && i + 1 < grid.nx && j + 1 < grid.ny {
                grid.valid[f] = false;
            }
        }
        fibers::repair(&mut grid);
        surface_fibers(&sections, &mut grid);
    }
    let clamped = contain(&sections, &mut grid);
    lap("surface fibers", &mut t);
    progress.report(Stage::Fibers, 0, 1);
    let mut full = fibers::fine_fibers(&grid, spec.fine);
    if spec.corner_stretch {
        fibers::corner_stretch(&mut full, &fibers::StretchParams::default());
    }
    let inner = full.without_boundary();
    progress.report(Stage::Fibers, 1, 1);
    lap("fibers", &mut t);
    Ok(FiberResult {
        mesh: m,
        potential_info: potential.info,
        with_boundary: full,
        no_boundary: inner,
        terminations: key.terminations,
        traced: stats.traced,
        reached_both_ends: stats.reached,
        completed: stats.completed,
        repaired,
        clamped,
        global_searches: stats.global_searches,
        stage_seconds: laps,
        warnings,
    })
}

struct KeyGrid {
    grid: FiberGrid,
    terminations: Vec<(Termination, Termination)>,
}

#[derive(Default)]
struct KeyStats {
    traced: usize,
    reached: usize,
    completed: usize,
    global_searches: usize,
}

fn key_traced(s: &KeyStats) -> usize {
    s.reached + s.completed
}

/// Position of key fiber (i, j) in the mesh's index space.
fn index_position(mesh: &HexMesh, k: usize, i: usize, j: usize) -> (f64, f64) {
    let d = (k - 1) as f64;
    (i as f64 / d * (mesh.nx - 1) as f64, j as f64 / d * (mesh.ny - 1) as f64)
}

/// Bilinear interpolation of slice `s`'s grid at index-space position (a, b).
fn slice_point(mesh: &HexMesh, s: usize, a: f64, b: f64) -> Point3 {
    let (i0, j0) = ((a.floor() as usize).min(mesh.nx - 2), (b.floor() as usize).min(mesh.ny - 2));
    let (u, v) = (a - i0 as f64, b - j0 as f64);
    let p = |i: usize, j: usize| mesh.node(i, j, s);
    let q = p(i0, j0).coords * ((1.0 - u) * (1.0 - v))
        + p(i0 + 1, j0).coords * (u * (1.0 - v))
        + p(i0, j0 + 1).coords * ((1.0 - u) * v)
        + p(i0 + 1, j0 + 1).coords * (u * v);
    Point3::from(q)
}

fn key_fibers(
    mesh: &HexMesh,
    potential: &Potential,
    spec: &FiberSpec,
    k: usize,
    n_points: usize,
    progress: &dyn Progress,
) -> Result<(KeyGrid, KeyStats), FiberError> {
    let [zb, zt] = spec.z_range;
    let mut grid = FiberGrid::new(k, k, n_points);
    let mut terminations = vec![(Termination::ReachedEnd, Termination::ReachedEnd); k * k];
    let sample = SampleParams::default();
    // Provisional surface fibers along the slices' boundary index lines: anchors for repairing
    // interior fibers next to the surface; replaced by `surface_fibers` afterwards.
    for j in 0..k {
        for i in 0..k {
            if i != 0 && j != 0 && i != k - 1 && j != k - 1 {
                continue;
            }
            let (a, b) = index_position(mesh, k, i, j);
            let line: Vec<Point3> = (0..mesh.nz).map(|s| slice_point(mesh, s, a, b)).collect();
            if let Some(f) = fibers::sample_equidistant_z(&line, zb, zt, n_points, &sample) {
                grid.set(i, j, &f);
            }
        }
    }
    // Interior fibers: traced from the middle slice.
    let mid = (mesh.nz - 1) / 2;
    let inner = k.saturating_sub(2);
    let seeds: Vec<Point3> = (1..k - 1)
        .flat_map(|j| (1..k - 1).map(move |i| (i, j)))
        .map(|(i, j)| {
            let (a, b) = index_position(mesh, k, i, j);
            slice_point(mesh, mid, a, b)
        })
        .collect();
    let mut stats = KeyStats { traced: seeds.len(), ..KeyStats::default() };
    if seeds.is_empty() {
        return Ok((KeyGrid { grid, terminations }, stats));
    }
    progress.report(Stage::Trace, 0, seeds.len());
    let order = match potential.element {
        Element::Q1 => Order::Q1,
        Element::Q2 => Order::Q2,
    };
    let field: Box<dyn GradientField + '_> = match spec.gradient {
        GradientSource::Solution => {
            Box::new(SolutionGradient::new(&potential.mesh, order, potential.values.clone())?)
        }
        GradientSource::Field => Box::new(NodalGradientField::new(
            &potential.mesh,
            order,
            laplace::nodal_gradient(potential),
        )?),
    };
    let params = TraceParams {
        integrator: match spec.integrator {
            Integrator::Euler => trace::Integrator::Euler,
            Integrator::Rk4 => trace::Integrator::Rk4,
            Integrator::Rk45 => trace::Integrator::Rk45,
        },
        adaptive: trace::AdaptiveParams::for_element_length(spec.element_length),
        step: spec.step,
        planes: Some(EndPlanes { z_bottom: zb, z_top: zt }),
        seed_grid: Some((inner, inner)),
        ..TraceParams::default()
    };
    let mut lines = trace::trace(field.as_ref(), &seeds, &params)?;
    stats.global_searches = lines.stats.global_searches as usize;
    stats.completed = trace::complete_from_neighbours(
        &mut lines.lines,
        (inner, inner),
        &CompletionParams::default(),
    )?;
    for (q, line) in lines.lines.iter().enumerate() {
        let (i, j) = (q % inner + 1, q / inner + 1);
        terminations[j * k + i] = (line.down, line.up);
        let ok = |t: Termination| matches!(t, Termination::ReachedEnd | Termination::Completed);
        if line.down == Termination::ReachedEnd && line.up == Termination::ReachedEnd {
            stats.reached += 1;
        }
        if ok(line.down) && ok(line.up) {
            if let Some(f) = fibers::sample_equidistant_z(&line.points, zb, zt, n_points, &sample) {
                grid.set(i, j, &f);
            }
        }
    }
    progress.report(Stage::Trace, seeds.len(), seeds.len());
    Ok((KeyGrid { grid, terminations }, stats))
}

/// The surface's cross-section at every fiber level.
fn cross_sections(
    surface: &Surface,
    grid: &FiberGrid,
    loops: myomesh_proto::spec::MultipleLoops,
) -> Result<Vec<Vec<Point2>>, FiberError> {
    let zindex = rings::ZIndex::new(surface);
    let f = grid.valid.iter().position(|&v| v).unwrap_or(0);
    let fiber = &grid.points[f * grid.n_points..(f + 1) * grid.n_points];
    fiber
        .iter()
        .enumerate()
        .map(|(k, p)| {
            rings::slice_at(surface, &zindex, k, p.z, &rings::RingParams { multiple_loops: loops })
                .map(|r| r.ring.points)
                .map_err(|e| FiberError::Mesh(MeshError::from(e)))
        })
        .collect()
}

/// Moves interior fiber points that lie outside the level's cross-section onto it; returns
/// how many moved.
fn contain(sections: &[Vec<Point2>], grid: &mut FiberGrid) -> usize {
    let (nx, ny, np) = (grid.nx, grid.ny, grid.n_points);
    let mut moved = 0;
    for j in 1..ny.saturating_sub(1) {
        for i in 1..nx.saturating_sub(1) {
            let f = (j * nx + i) * np;
            for (k, ring) in sections.iter().enumerate() {
                let p = grid.points[f + k];
                let q = Point2::new(p.x, p.y);
                if !point_in_polygon(q, ring) {
                    let r = nearest_on_ring(ring, q);
                    grid.points[f + k].x = r.x;
                    grid.points[f + k].y = r.y;
                    moved += 1;
                }
            }
        }
    }
    moved
}

/// Builds the surface ring of fibers from the interior ones (see the module documentation).
fn surface_fibers(sections: &[Vec<Point2>], grid: &mut FiberGrid) {
    let (nx, ny, np) = (grid.nx, grid.ny, grid.n_points);
    if nx < 3 || ny < 3 {
        return;
    }
    let boundary: Vec<(usize, usize)> = (0..ny)
        .flat_map(|j| (0..nx).map(move |i| (i, j)))
        .filter(|&(i, j)| i == 0 || j == 0 || i == nx - 1 || j == ny - 1)
        .collect();
    let mut out: Vec<Vec<Point3>> = vec![Vec::with_capacity(np); boundary.len()];
    for (k, ring) in sections.iter().enumerate().take(np) {
        let z = grid.fiber(1, 1)[k].z;
        let level = grid.level(k);
        let at = |i: usize, j: usize| level[j * nx + i];
        for (q, &(i, j)) in boundary.iter().enumerate() {
            // The interior neighbour one step in, and the next one further in.
            let step = |c: usize, n: usize| {
                if c == 0 {
                    1isize
                } else if c == n - 1 {
                    -1
                } else {
                    0
                }
            };
            let (di, dj) = (step(i, nx), step(j, ny));
            let p1 = at((i as isize + di) as usize, (j as isize + dj) as usize);
            let (i2, j2) = (i as isize + 2 * di, j as isize + 2 * dj);
            let inside = |c: isize, n: usize| c >= 1 && c <= n as isize - 2;
            let p2 = if inside(i2, nx) && inside(j2, ny) {
                at(i2 as usize, j2 as usize)
            } else {
                // No second fiber inwards: point from p1 towards this fiber's current position.
                p1 - (at(i, j) - p1)
            };
            let hit = ray_exit(ring, p1, p1 - p2).unwrap_or_else(|| nearest_on_ring(ring, p1));
            out[q].push(Point3::new(hit.x, hit.y, z));
        }
        // Side fibers: equidistant in arc length along the cross-section between the corner
        // fibers' points (as the original samples ring sections between corner streamlines,
        // reference §2.4 step 09), which keeps them in order along the surface. A corner whose
        // quad would not be convex (its two surface edges turn the wrong way) moves to the ring
        // vertex near it that makes the quad most convex, and its two sides are placed again.
        let cum = arc_lengths(ring);
        let corners = [(0, 0), (nx - 1, 0), (nx - 1, ny - 1), (0, ny - 1)];
        let idx =
            |c: (usize, usize)| boundary.iter().position(|&b| b == c).expect("boundary fiber");
        let mut corner_pts: Vec<Point2> =
            corners.iter().map(|&c| Point2::new(out[idx(c)][k].x, out[idx(c)][k].y)).collect();
        let mut sides = place_sides(ring, &cum, &corner_pts, nx, ny);
        for (c, &(ci, cj)) in corners.iter().enumerate() {
            let (ai, bj) = (if ci == 0 { 1 } else { ci - 1 }, if cj == 0 { 1 } else { cj - 1 });
            let (i0, j0) = (ci.min(ai), cj.min(bj));
            let node = |i: usize, j: usize, corner: Point2| {
                if (i, j) == (ci, cj) {
                    corner
                } else if i == 0 || j == 0 || i == nx - 1 || j == ny - 1 {
                    sides.iter().find(|s| (s.0, s.1) == (i, j)).map_or(corner, |s| s.2)
                } else {
                    at(i, j)
                }
            };
            let quad = |p: Point2| {
                [node(i0, j0, p), node(i0 + 1, j0, p), node(i0 + 1, j0 + 1, p), node(i0, j0 + 1, p)]
            };
            let here = quad_min_turn(&quad(corner_pts[c]));
            if here > 0.0 {
                continue;
            }
            let reach = (node(ai, cj, corner_pts[c]) - node(ci, bj, corner_pts[c])).norm();
            let best = ring
                .iter()
                .copied()
                .filter(|v| (v - corner_pts[c]).norm() <= reach)
                .map(|v| (quad_min_turn(&quad(v)), v))
                .fold((here, corner_pts[c]), |x, y| if y.0 > x.0 { y } else { x });
            corner_pts[c] = best.1;
        }
        sides = place_sides(ring, &cum, &corner_pts, nx, ny);
        for (c, &corner) in corners.iter().enumerate() {
            out[idx(corner)][k] = Point3::new(corner_pts[c].x, corner_pts[c].y, z);
        }
        for (i, j, p) in sides {
            out[idx((i, j))][k] = Point3::new(p.x, p.y, z);
        }
    }
    for (q, &(i, j)) in boundary.iter().enumerate() {
        grid.set(i, j, &out[q]);
    }
}

/// The non-corner surface fibers (i, j, position) equidistant in arc length between the four
/// corner points, counter-clockwise: side 0 is j = 0 (i ascending), then i = nx − 1, j = ny − 1
/// (i descending) and i = 0.
fn place_sides(
    ring: &[Point2],
    cum: &[f64],
    corners: &[Point2],
    nx: usize,
    ny: usize,
) -> Vec<(usize, usize, Point2)> {
    let total = cum[ring.len()];
    let s: Vec<f64> = corners.iter().map(|&c| arc_position(ring, cum, c)).collect();
    let mut out = Vec::with_capacity(2 * (nx + ny));
    for side in 0..4 {
        let (s0, s1) = (s[side], s[(side + 1) % 4]);
        let span = (s1 - s0).rem_euclid(total);
        let count = if side % 2 == 0 { nx - 1 } else { ny - 1 };
        for m in 1..count {
            let (i, j) = match side {
                0 => (m, 0),
                1 => (nx - 1, m),
                2 => (nx - 1 - m, ny - 1),
                _ => (0, ny - 1 - m),
            };
            out.push((i, j, point_at_arc(ring, cum, s0 + span * m as f64 / count as f64)));
        }
    }
    out
}

/// Smallest sine of a corner turn of the quad (counter-clockwise; negative: reflex).
fn quad_min_turn(q: &[Point2; 4]) -> f64 {
    (0..4)
        .map(|m| {
            let (a, b, c) = (q[m], q[(m + 1) % 4], q[(m + 2) % 4]);
            let (u, v) = (b - a, c - b);
            let l = u.norm() * v.norm();
            if l > 0.0 { crate::geom::cross2(u, v) / l } else { -1.0 }
        })
        .fold(f64::INFINITY, f64::min)
}

/// Cumulative arc length at each vertex of the closed polygon; entry n is the perimeter.
fn arc_lengths(ring: &[Point2]) -> Vec<f64> {
    let n = ring.len();
    let mut cum = Vec::with_capacity(n + 1);
    cum.push(0.0);
    for e in 0..n {
        cum.push(cum[e] + (ring[(e + 1) % n] - ring[e]).norm());
    }
    cum
}

/// Arc-length position of the point of the polygon nearest to p.
fn arc_position(ring: &[Point2], cum: &[f64], p: Point2) -> f64 {
    let n = ring.len();
    let mut best = (f64::INFINITY, 0.0);
    for e in 0..n {
        let (a, b) = (ring[e], ring[(e + 1) % n]);
        let ab = b - a;
        let l2 = ab.norm_squared();
        let t = if l2 > 0.0 { ((p - a).dot(&ab) / l2).clamp(0.0, 1.0) } else { 0.0 };
        let d = (a + ab * t - p).norm_squared();
        if d < best.0 {
            best = (d, cum[e] + t * (cum[e + 1] - cum[e]));
        }
    }
    best.1
}

/// The polygon point at arc length s (taken modulo the perimeter).
fn point_at_arc(ring: &[Point2], cum: &[f64], s: f64) -> Point2 {
    let n = ring.len();
    let s = s.rem_euclid(cum[n]);
    let e = cum.partition_point(|&c| c <= s).saturating_sub(1).min(n - 1);
    let len = cum[e + 1] - cum[e];
    let t = if len > 0.0 { (s - cum[e]) / len } else { 0.0 };
    ring[e] + (ring[(e + 1) % n] - ring[e]) * t
}

/// The first crossing of the ray p + t·d (t > 0) with the closed polygon — for p inside,
/// where the ray leaves the cross-section; `None` if it never crosses.
fn ray_exit(ring: &[Point2], p: Point2, d: crate::geom::Vector2) -> Option<Point2> {
    if d.norm_squared() == 0.0 {
        return None;
    }
    let n = ring.len();
    let mut best: Option<f64> = None;
    for e in 0..n {
        let (a, b) = (ring[e], ring[(e + 1) % n]);
        let ab = b - a;
        let den = crate::geom::cross2(d, ab);
        if den == 0.0 {
            continue;
        }
        let ap = a - p;
        let t = crate::geom::cross2(ap, ab) / den;
        let u = crate::geom::cross2(ap, d) / den;
        if t > 0.0 && (0.0..=1.0).contains(&u) {
            best = Some(best.map_or(t, |bt: f64| bt.min(t)));
        }
    }
    best.map(|t| p + d * t)
}

fn nearest_on_ring(ring: &[Point2], p: Point2) -> Point2 {
    let n = ring.len();
    let mut best = (f64::INFINITY, ring[0]);
    for e in 0..n {
        let (a, b) = (ring[e], ring[(e + 1) % n]);
        let ab = b - a;
        let l2 = ab.norm_squared();
        let t = if l2 > 0.0 { ((p - a).dot(&ab) / l2).clamp(0.0, 1.0) } else { 0.0 };
        let q = a + ab * t;
        let d = (q - p).norm_squared();
        if d < best.0 {
            best = (d, q);
        }
    }
    best.1
}

/// Plane point of a fiber (for tests and reports): fiber (i, j) at level k.
pub fn level_point(grid: &FiberGrid, i: usize, j: usize, k: usize) -> Point2 {
    let p = grid.fiber(i, j)[k];
    Point2::new(p.x, p.y)
}
