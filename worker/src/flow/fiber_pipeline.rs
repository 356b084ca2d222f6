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
use crate::geom::{Point2, Point3, PolygonIndex};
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
         unusable here (try fibers.step = 0.01, fibers.refinement = 2, or check the z-range)"
    )]
    NothingTraced { traced: usize },
    #[error(
        "{invalid} of {total} fibers stayed invalid after repair (no valid neighbours on both \
         sides); try a smaller fibers.step, fibers.refinement = 2, or a z-range further inside \
         the muscle"
    )]
    Unrepaired { invalid: usize, total: usize },
    /// `Progress::cancelled()` turned true (a pool's job was cancelled); checked between stages.
    #[error("cancelled")]
    Cancelled,
}

/// Ends a run between stages once its job was cancelled.
fn stop_if_cancelled(progress: &dyn Progress) -> Result<(), FiberError> {
    if progress.cancelled() { Err(FiberError::Cancelled) } else { Ok(()) }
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
    stop_if_cancelled(progress)?;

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
    stop_if_cancelled(progress)?;

    let n_points =
        fibers::points_for_element_length(spec.z_range[0], spec.z_range[1], spec.element_length);
    let mid_ring = mid_section(surface, &m.mesh, mesh.multiple_loops)?;
    let (key, stats) =
        key_fibers(&m.mesh, &potential, spec, key_n, n_points, &mid_ring, progress, None)?;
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
    fill_boundary_layer(&mut grid, &BoundaryLayerParams::default());
    let mut untangled = untangle(&sections, &mut grid);
    lap("surface fibers", &mut t);
    progress.report(Stage::Fibers, 0, 1);
    let mut full = fibers::fine_fibers(&grid, spec.fine);
    if spec.corner_stretch {
        fibers::corner_stretch(&mut full, &fibers::StretchParams::default());
    }
    if spec.corner_stretch || spec.fine > 0 {
        untangled += untangle(&sections, &mut full);
    }
    if untangled > 0 {
        warnings.push(format!(
            "{untangled} fiber points were moved to untangle folded or degenerate cross-section quads"
        ));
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

/// One integrator's key fibers against the reference's (RK4 at the seed's h) on the same
/// mesh, flow and seeds (the `bench` rows).
#[derive(Debug, Clone, PartialEq)]
pub struct TraceComparison {
    /// What was compared with the reference, e.g. "hybrid" or "rk4 h = 0.0025".
    pub label: String,
    pub reference_seconds: f64,
    pub seconds: f64,
    /// Fibers traced to both ends by both integrators, and compared.
    pub compared: usize,
    /// Largest and mean distance between corresponding fiber points (same z level), in fiber
    /// element lengths.
    pub max_deviation: f64,
    pub mean_deviation: f64,
    /// Where the largest deviation is: key fiber (i, j), fiber point k, and its z.
    pub worst: (usize, usize, usize, f64),
    /// Fibers whose largest deviation is at least 1 % of the element length.
    pub above_one_percent: usize,
}

/// An integrator and step to compare with the reference in [`compare_integrators`].
#[derive(Debug, Clone, PartialEq)]
pub struct Candidate {
    pub label: String,
    pub integrator: Integrator,
    pub step: f64,
    /// The hybrid's tolerance per fiber element length; `None`: the default,
    /// [`trace::adaptive::HYBRID_RELATIVE_TOLERANCE`].
    pub hybrid_tolerance: Option<f64>,
    /// The hybrid's largest long step, mesh units (also limited by the element's shortest
    /// edge); `None`: the default, three fiber element lengths.
    pub max_step: Option<f64>,
}

/// Traces the key fibers of `spec` with RK4 at h = `spec.step` (the reference) and with each
/// candidate, and compares the fibers (sampled at the fiber levels) that both traced to both
/// end planes.
pub fn compare_integrators(
    surface: &Surface,
    mesh: &MeshSpec,
    spec: &FiberSpec,
    candidates: &[Candidate],
) -> Result<Vec<TraceComparison>, FiberError> {
    let progress = crate::progress::Silent;
    let key_n = (spec.fibers - 1) / (spec.fine + 1) + 1;
    let mesh_spec = MeshSpec { z_range: spec.z_range, ..mesh.clone() };
    let m = pipeline::mesh3d(surface, &mesh_spec, &MeshParams::default(), &progress)?;
    let lp = LaplaceParams { refinement: spec.refinement, ..LaplaceParams::default() };
    let potential = laplace::solve(&m.mesh, &lp)?;
    let n_points =
        fibers::points_for_element_length(spec.z_range[0], spec.z_range[1], spec.element_length);
    let mid_ring = mid_section(surface, &m.mesh, mesh.multiple_loops)?;
    let run = |integrator, step, tol: Option<f64>, max_step: Option<f64>| {
        let s = FiberSpec { integrator, step, ..spec.clone() };
        let t = Instant::now();
        let over = tol.map(|t| (t, max_step));
        let r = key_fibers(&m.mesh, &potential, &s, key_n, n_points, &mid_ring, &progress, over);
        r.map(|(k, _)| (k, t.elapsed().as_secs_f64()))
    };
    let (a, ta) = run(Integrator::Rk4, spec.step, None, None)?;
    let mut out = Vec::new();
    for c in candidates {
        let tol = c.hybrid_tolerance.or(c.max_step.map(|_| HYBRID_DEFAULT_TOLERANCE));
        let (b, tb) = run(c.integrator, c.step, tol, c.max_step)?;
        let d = deviation(&a, &b, key_n, spec.element_length);
        out.push(TraceComparison {
            label: c.label.clone(),
            reference_seconds: ta,
            seconds: tb,
            compared: d.compared,
            max_deviation: d.max,
            mean_deviation: d.mean,
            worst: d.worst,
            above_one_percent: d.above,
        });
    }
    Ok(out)
}

/// How far two tracings' key fibers are apart (see [`deviation`]).
struct Deviation {
    compared: usize,
    max: f64,
    mean: f64,
    worst: (usize, usize, usize, f64),
    above: usize,
}

/// The distance between the interior key fibers of `a` and `b` that both traced to both end
/// planes, in units of `length`: fibers compared, max and mean over all points, where the
/// max is, and how many fibers reach 1 %.
fn deviation(a: &KeyGrid, b: &KeyGrid, key_n: usize, length: f64) -> Deviation {
    let both = |t: &(Termination, Termination)| {
        t.0 == Termination::ReachedEnd && t.1 == Termination::ReachedEnd
    };
    let (mut max, mut sum, mut count, mut compared) = (0.0f64, 0.0, 0usize, 0usize);
    let (mut worst, mut above) = ((0, 0, 0, f64::NAN), 0);
    for j in 1..key_n - 1 {
        for i in 1..key_n - 1 {
            let f = j * key_n + i;
            let ok = a.grid.valid[f]
                && b.grid.valid[f]
                && both(&a.terminations[f])
                && both(&b.terminations[f]);
            if !ok {
                continue;
            }
            compared += 1;
            let mut fiber_max: f64 = 0.0;
            for (k, (p, q)) in a.grid.fiber(i, j).iter().zip(b.grid.fiber(i, j)).enumerate() {
                let d = (p - q).norm() / length;
                if d > max {
                    max = d;
                    worst = (i, j, k, p.z);
                }
                fiber_max = fiber_max.max(d);
                sum += d;
                count += 1;
            }
            if fiber_max >= 0.01 {
                above += 1;
            }
        }
    }
    Deviation { compared, max, mean: sum / count.max(1) as f64, worst, above }
}

/// The hybrid's default tolerance per element length, for candidates that only change its
/// largest step.
const HYBRID_DEFAULT_TOLERANCE: f64 = trace::adaptive::HYBRID_RELATIVE_TOLERANCE;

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

// The inputs of one tracing pass; a struct would only be built at the two call sites.
#[allow(clippy::too_many_arguments)]
fn key_fibers(
    mesh: &HexMesh,
    potential: &Potential,
    spec: &FiberSpec,
    k: usize,
    n_points: usize,
    mid_ring: &[Point2],
    progress: &dyn Progress,
    hybrid: Option<(f64, Option<f64>)>,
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
    let plane = seed_section(mesh, mid, k, mid_ring);
    let z_mid = mesh.node(0, 0, mid).z;
    let seeds: Vec<Point3> = (1..k - 1)
        .flat_map(|j| (1..k - 1).map(move |i| (i, j)))
        .map(|(i, j)| {
            let p = plane[j * k + i];
            Point3::new(p.x, p.y, z_mid)
        })
        .collect();
    let mut stats = KeyStats { traced: seeds.len(), ..KeyStats::default() };
    if seeds.is_empty() {
        return Ok((KeyGrid { grid, terminations }, stats));
    }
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
    let (len, adaptive) =
        (spec.element_length, trace::AdaptiveParams::for_element_length(spec.element_length));
    let params = TraceParams {
        integrator: match spec.integrator {
            Integrator::Euler => trace::Integrator::Euler,
            Integrator::Rk4 => trace::Integrator::Rk4,
            Integrator::Rk45 => trace::Integrator::Rk45,
            Integrator::Hybrid => trace::Integrator::Hybrid,
        },
        adaptive: trace::AdaptiveParams {
            hybrid_tolerance: hybrid.map_or(adaptive.hybrid_tolerance, |(t, _)| t * len),
            hybrid_max_step: hybrid.and_then(|(_, m)| m).or(adaptive.hybrid_max_step),
            ..adaptive
        },
        step: spec.step,
        max_steps: spec.max_steps,
        planes: Some(EndPlanes { z_bottom: zb, z_top: zt }),
        seed_grid: Some((inner, inner)),
        ..TraceParams::default()
    };
    let mut lines = match trace::trace_with_progress(field.as_ref(), &seeds, &params, progress) {
        Err(trace::TraceError::Cancelled) => return Err(FiberError::Cancelled),
        r => r?,
    };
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

/// `f(0) … f(n − 1)` on up to `std::thread::available_parallelism` threads, each taking a
/// contiguous run of indices; the results in index order. The fiber levels are independent,
/// so the results do not depend on the thread count.
pub(crate) fn par_levels<T: Send>(n: usize, f: impl Fn(usize) -> T + Sync) -> Vec<T> {
    let threads = std::thread::available_parallelism().map_or(1, |t| t.get()).min(n.max(1));
    if threads <= 1 {
        return (0..n).map(f).collect();
    }
    let chunk = n.div_ceil(threads);
    let f = &f;
    std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|t| {
                s.spawn(move || (t * chunk..((t + 1) * chunk).min(n)).map(f).collect::<Vec<T>>())
            })
            .collect();
        let mut out = Vec::with_capacity(n);
        for h in handles {
            out.extend(h.join().unwrap_or_else(|e| std::panic::resume_unwind(e)));
        }
        out
    })
}

/// Writes plane points `level` (index j·nx + i) back into level k of `grid` (z unchanged).
fn set_level(grid: &mut FiberGrid, k: usize, level: &[Point2]) {
    let np = grid.n_points;
    for (f, q) in level.iter().enumerate() {
        grid.points[f * np + k].x = q.x;
        grid.points[f * np + k].y = q.y;
    }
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
    par_levels(fiber.len(), |k| {
        let params = rings::RingParams { multiple_loops: loops };
        rings::slice_at(surface, &zindex, k, fiber[k].z, &params)
            .map(|r| r.ring.points)
            .map_err(|e| FiberError::Mesh(MeshError::from(e)))
    })
    .into_iter()
    .collect()
}

/// Moves interior fiber points that lie outside the level's cross-section onto it; returns
/// how many moved. `sections[k]` is the cross-section at level k (also used by the parallel
/// pipeline's last step).
pub(crate) fn contain(sections: &[Vec<Point2>], grid: &mut FiberGrid) -> usize {
    let (nx, ny) = (grid.nx, grid.ny);
    let levels = par_levels(sections.len().min(grid.n_points), |k| {
        let ring = &sections[k];
        let index = PolygonIndex::new(ring);
        let mut level = grid.level(k);
        let mut moved = 0;
        for j in 1..ny.saturating_sub(1) {
            for i in 1..nx.saturating_sub(1) {
                let q = level[j * nx + i];
                if !index.contains(q) {
                    level[j * nx + i] = nearest_on_ring(ring, q);
                    moved += 1;
                }
            }
        }
        (level, moved)
    });
    let mut moved = 0;
    for (k, (level, m)) in levels.iter().enumerate() {
        if *m > 0 {
            set_level(grid, k, level);
        }
        moved += m;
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
    // Level by level in parallel: lv[q] is boundary fiber q's point at level k.
    let levels = par_levels(sections.len().min(np), |k| {
        let ring = &sections[k];
        let mut lv: Vec<Point3> = Vec::with_capacity(boundary.len());
        let z = grid.fiber(1, 1)[k].z;
        let level = grid.level(k);
        // The grid's orientation in the plane (the quad checks below are for its sense).
        let sense = fibers::fold::orientation(&level, nx, ny);
        let at = |i: usize, j: usize| level[j * nx + i];
        for &(i, j) in &boundary {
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
            lv.push(Point3::new(hit.x, hit.y, z));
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
            corners.iter().map(|&c| Point2::new(lv[idx(c)].x, lv[idx(c)].y)).collect();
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
            // Also where the corner is nearly straight (sine < CORNER_MIN_SINE): a grid corner
            // on a straight stretch of the ring has exactly collinear edges.
            let here = sense * quad_min_turn(&quad(corner_pts[c]), sense);
            if here > CORNER_MIN_SINE {
                continue;
            }
            let reach = (node(ai, cj, corner_pts[c]) - node(ci, bj, corner_pts[c])).norm();
            let best = ring
                .iter()
                .copied()
                .filter(|v| (v - corner_pts[c]).norm() <= reach)
                .map(|v| (sense * quad_min_turn(&quad(v), sense), v))
                .fold((here, corner_pts[c]), |x, y| if y.0 > x.0 { y } else { x });
            corner_pts[c] = best.1;
        }
        sides = place_sides(ring, &cum, &corner_pts, nx, ny);
        for (c, &corner) in corners.iter().enumerate() {
            lv[idx(corner)] = Point3::new(corner_pts[c].x, corner_pts[c].y, z);
        }
        for (i, j, p) in sides {
            lv[idx((i, j))] = Point3::new(p.x, p.y, z);
        }
        lv
    });
    for (q, &(i, j)) in boundary.iter().enumerate() {
        let fiber: Vec<Point3> = levels.iter().map(|lv| lv[q]).collect();
        grid.set(i, j, &fiber);
    }
}

/// Corners of the surface ring whose quad has a corner sine below this move to the ring
/// vertex nearby that makes the quad most convex. 0.02 ≈ 1.1°: the ring turns by 2–6° over a
/// corner's two edges on the biceps (33 × 33 … 17 × 17), so a corner this straight lies on a
/// flat stretch and a better vertex is near.
const CORNER_MIN_SINE: f64 = 0.02;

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

/// Smallest sine of a corner turn of the quad for a grid of orientation `sense` (±1),
/// returned with that sign: the caller multiplies by `sense` again, so positive is convex
/// (the turns of a quad of a clockwise grid are negative); −1·`sense` for a zero edge.
fn quad_min_turn(q: &[Point2; 4], sense: f64) -> f64 {
    let m = (0..4)
        .map(|m| {
            let (a, b, c) = (q[m], q[(m + 1) % 4], q[(m + 2) % 4]);
            let (u, v) = (b - a, c - b);
            let l = u.norm() * v.norm();
            if l > 0.0 { sense * crate::geom::cross2(u, v) / l } else { -1.0 }
        })
        .fold(f64::INFINITY, f64::min);
    sense * m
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

/// The surface's cross-section at the height of the mesh's middle slice (the seed level).
fn mid_section(
    surface: &Surface,
    mesh: &HexMesh,
    loops: myomesh_proto::spec::MultipleLoops,
) -> Result<Vec<Point2>, FiberError> {
    let zindex = rings::ZIndex::new(surface);
    let mid = (mesh.nz - 1) / 2;
    let z = mesh.node(0, 0, mid).z;
    rings::slice_at(surface, &zindex, mid, z, &rings::RingParams { multiple_loops: loops })
        .map(|r| r.ring.points)
        .map_err(|e| FiberError::Mesh(MeshError::from(e)))
}

/// The K × K key grid on the seed level, whose interior nodes are the seeds: the boundary on
/// the cross-section `ring` — corners at the mesh slice's corner nodes, the other nodes
/// equidistant in arc length between them — and the interior nodes, starting from the mesh
/// slice at the key fibers' index positions, relaxed to the mean of their four neighbours
/// (Tutte's barycentric embedding: on a convex ring every quad is convex, W. T. Tutte, "How to
/// draw a graph", 1963), then checked and untangled ([`fibers::fold`]). The seeds thus fill the
/// section evenly up to the surface: the first row of traced fibers lies one spacing from the
/// surface ring, as the other rows lie from each other.
fn seed_section(mesh: &HexMesh, mid: usize, k: usize, ring: &[Point2]) -> Vec<Point2> {
    let mut g: Vec<Point2> = (0..k * k)
        .map(|q| {
            let (a, b) = index_position(mesh, k, q % k, q / k);
            let p = slice_point(mesh, mid, a, b);
            Point2::new(p.x, p.y)
        })
        .collect();
    if k < 3 || ring.len() < 3 {
        return g;
    }
    let cum = arc_lengths(ring);
    let corner_nodes = [(0, 0), (k - 1, 0), (k - 1, k - 1), (0, k - 1)];
    let corners: Vec<Point2> = corner_nodes
        .iter()
        .map(|&(i, j)| convex_vertex_near(ring, nearest_on_ring(ring, g[j * k + i])))
        .collect();
    for (c, &(i, j)) in corner_nodes.iter().enumerate() {
        g[j * k + i] = corners[c];
    }
    for (i, j, p) in place_sides(ring, &cum, &corners, k, k) {
        g[j * k + i] = p;
    }
    relax_interior(&mut g, k, k, &SeedParams::default());
    let r = fibers::fold::Ring::new(ring);
    fibers::fold::untangle_level(&mut g, k, k, Some(&r), &fibers::fold::FoldParams::default());
    g
}

/// Tunables of the seed grid.
#[derive(Debug, Clone, Copy, PartialEq)]
struct SeedParams {
    /// Gauss–Seidel sweeps of the barycentric relaxation at most. Default 4000 (K = 33 needs
    /// about 2000 to converge to 1e-9 of the section size).
    sweeps: usize,
    /// Stop when no node moves more than this fraction of the grid's bounding-box diagonal.
    /// Default 1e-9.
    tol: f64,
}

impl Default for SeedParams {
    fn default() -> Self {
        SeedParams { sweeps: 4000, tol: 1e-9 }
    }
}

/// Moves every interior node to the mean of its four neighbours until nothing moves
/// (successive over-relaxation would be faster; Gauss–Seidel keeps it simple and monotone).
fn relax_interior(g: &mut [Point2], nx: usize, ny: usize, p: &SeedParams) {
    let (mut lo, mut hi) = (g[0], g[0]);
    for q in g.iter() {
        lo = lo.inf(q);
        hi = hi.sup(q);
    }
    let tol = p.tol * (hi - lo).norm();
    for _ in 0..p.sweeps {
        let mut moved: f64 = 0.0;
        for j in 1..ny - 1 {
            for i in 1..nx - 1 {
                let n = j * nx + i;
                let m = (g[n - 1].coords + g[n + 1].coords + g[n - nx].coords + g[n + nx].coords)
                    * 0.25;
                moved = moved.max((m - g[n].coords).norm());
                g[n] = Point2::from(m);
            }
        }
        if moved <= tol {
            break;
        }
    }
}

/// The ring vertex near `p` (within the two vertices either side of the nearest one) where
/// the counter-clockwise ring turns left the most: a grid corner there has edges on two
/// different ring segments, never exactly collinear, and as far from 180° as the ring allows.
fn convex_vertex_near(ring: &[Point2], p: Point2) -> Point2 {
    let n = ring.len();
    let near = (0..n)
        .min_by(|&a, &b| (ring[a] - p).norm_squared().total_cmp(&(ring[b] - p).norm_squared()))
        .unwrap_or(0);
    let turn = |v: usize| {
        let (a, b, c) = (ring[(v + n - 1) % n], ring[v], ring[(v + 1) % n]);
        let (u, w) = (b - a, c - b);
        let l = u.norm() * w.norm();
        if l > 0.0 { crate::geom::cross2(u, w) / l } else { f64::NEG_INFINITY }
    };
    let best = (0..5)
        .map(|d| (near + n + d - 2) % n)
        .max_by(|&a, &b| turn(a).total_cmp(&turn(b)))
        .unwrap_or(near);
    if turn(best) > 0.0 { ring[best] } else { p }
}

/// Tunables of [`fill_boundary_layer`].
#[derive(Debug, Clone, Copy, PartialEq)]
struct BoundaryLayerParams {
    /// Grid lines are re-spaced over the outermost `(K − 1) / divisor` nodes from each side
    /// (at least 2). Default 4: a quarter of the grid from each side, measured on the biceps
    /// (33 × 33: the gap between the surface ring and the traced fibers next to it is up to
    /// 4 spacings near the ends; re-spacing over 8 nodes leaves ≤ 1.4 spacings).
    divisor: usize,
}

impl Default for BoundaryLayerParams {
    fn default() -> Self {
        BoundaryLayerParams { divisor: 4 }
    }
}

/// Closes the gap between the surface ring and the outermost traced fibers: along every grid
/// line, at every level, the L nodes next to the surface fiber are placed equidistantly in
/// arc length on the polyline from the surface fiber to node L (rows first, then columns), so
/// the spacing grades smoothly from the surface into the traced core. The map is continuous
/// in the fiber positions, so the fibers stay smooth along z; the core beyond L nodes keeps
/// its traced positions.
fn fill_boundary_layer(grid: &mut FiberGrid, p: &BoundaryLayerParams) {
    let (nx, ny, np) = (grid.nx, grid.ny, grid.n_points);
    if nx < 5 || ny < 5 {
        return;
    }
    let layer = |n: usize| ((n - 1) / p.divisor.max(1)).max(2).min((n - 1) / 2);
    let (lx, ly) = (layer(nx), layer(ny));
    // Level by level in parallel (the levels are independent).
    let levels = par_levels(np, |k| {
        let mut level = grid.level(k);
        for j in 1..ny - 1 {
            let row: Vec<usize> = (0..nx).map(|i| j * nx + i).collect();
            respace_line(&mut level, &row[..=lx]);
            let back: Vec<usize> = row.iter().rev().copied().collect();
            respace_line(&mut level, &back[..=lx]);
        }
        for i in 1..nx - 1 {
            let col: Vec<usize> = (0..ny).map(|j| j * nx + i).collect();
            respace_line(&mut level, &col[..=ly]);
            let back: Vec<usize> = col.iter().rev().copied().collect();
            respace_line(&mut level, &back[..=ly]);
        }
        level
    });
    for (k, level) in levels.iter().enumerate() {
        set_level(grid, k, level);
    }
}

/// Places the inner nodes of the polyline through `nodes` equidistantly in arc length on it
/// (the end nodes stay).
fn respace_line(level: &mut [Point2], nodes: &[usize]) {
    let pts: Vec<Point2> = nodes.iter().map(|&n| level[n]).collect();
    let cum = {
        let mut c = vec![0.0];
        for w in pts.windows(2) {
            c.push(c[c.len() - 1] + (w[1] - w[0]).norm());
        }
        c
    };
    let total = cum[cum.len() - 1];
    if total <= 0.0 {
        return;
    }
    let m = nodes.len() - 1;
    for (q, &n) in nodes.iter().enumerate().take(m).skip(1) {
        let s = total * q as f64 / m as f64;
        let e = cum.partition_point(|&c| c <= s).saturating_sub(1).min(m - 1);
        let len = cum[e + 1] - cum[e];
        let t = if len > 0.0 { (s - cum[e]) / len } else { 0.0 };
        level[n] = pts[e] + (pts[e + 1] - pts[e]) * t;
    }
}

/// Checks every level of `grid` for folded and degenerate quads and untangles them
/// ([`fibers::fold::untangle_level`]; surface fibers slide along the level's cross-section).
/// Returns the number of fiber points moved.
pub(crate) fn untangle(sections: &[Vec<Point2>], grid: &mut FiberGrid) -> usize {
    let (nx, ny, np) = (grid.nx, grid.ny, grid.n_points);
    let params = fibers::fold::FoldParams::default();
    let levels = par_levels(sections.len().min(np), |k| {
        let mut level = grid.level(k);
        let r = fibers::fold::Ring::new(&sections[k]);
        let info = fibers::fold::untangle_level(&mut level, nx, ny, Some(&r), &params);
        (level, info.moved)
    });
    let mut moved = 0;
    // Written back whatever moved: moves below the count's threshold are kept too.
    for (k, (level, m)) in levels.iter().enumerate() {
        set_level(grid, k, level);
        moved += m;
    }
    moved
}

/// Plane point of a fiber (for tests and reports): fiber (i, j) at level k.
pub fn level_point(grid: &FiberGrid, i: usize, j: usize, k: usize) -> Point2 {
    let p = grid.fiber(i, j)[k];
    Point2::new(p.x, p.y)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::{MuscleShape, Resolution};

    /// Property over the generated muscles: wherever the mesher succeeds, both fiber grids
    /// have no folded or degenerate cross-section quad at any level, and the surface fibers
    /// lie on the cross-section.
    #[test]
    fn synthetic_muscles_give_fold_free_fiber_grids() {
        let shapes = ["fusiform", "elliptic", "concave", "grooved", "tilted", "kidney", "bent"];
        let mut ran = 0;
        for name in shapes {
            let Some(shape) = MuscleShape::named(name) else { continue };
            let surface = shape.surface(Resolution::default());
            let l = shape.length;
            let spec = FiberSpec {
                z_range: [0.2 * l, 0.8 * l],
                fibers: 9,
                step: 0.2,
                element_length: 1.0,
                integrator: Integrator::Rk45,
                ..FiberSpec::default()
            };
            let r = match fibers3d(&surface, &MeshSpec::default(), &spec, &crate::progress::Silent)
            {
                Ok(r) => r,
                // The 3D mesh is another stage's guarantee; the fibers' is checked where it
                // exists.
                Err(FiberError::Mesh(e)) => {
                    eprintln!("{name}: no mesh ({e})");
                    continue;
                }
                Err(e) => panic!("{name}: {e}"),
            };
            for g in [&r.with_boundary, &r.no_boundary] {
                let q = fibers::quality(g);
                assert!(q.sections.is_valid(), "{name} {}×{}: {:?}", g.nx, g.ny, q.sections);
                assert!(q.angle_variance.is_finite());
            }
            ran += 1;
        }
        assert!(ran >= 3, "only {ran} shapes meshed");
    }

    /// The hybrid integrator's key fibers on a small generated muscle differ from
    /// RK4's at the same h by far less than 1 % of the fiber element length, in fewer steps.
    #[test]
    fn hybrid_fibers_match_rk4_within_a_percent_of_the_element_length() {
        let shape = MuscleShape::named("fusiform").expect("shape");
        let surface = shape.surface(Resolution::default());
        let l = shape.length;
        let spec = FiberSpec {
            z_range: [0.3 * l, 0.7 * l],
            fibers: 7,
            step: 0.05,
            element_length: 0.5,
            ..FiberSpec::default()
        };
        assert_eq!(spec.integrator, Integrator::Hybrid, "the default; the reference is RK4");
        let c = Candidate {
            label: "hybrid".into(),
            integrator: Integrator::Hybrid,
            step: 0.05,
            hybrid_tolerance: None,
            max_step: None,
        };
        let r = compare_integrators(&surface, &MeshSpec::default(), &spec, &[c]).unwrap();
        let r = &r[0];
        eprintln!("{r:?}");
        assert_eq!(r.compared, 25, "{r:?}");
        assert!(r.max_deviation < 0.01, "{r:?}");
        assert!(r.mean_deviation < 0.001, "{r:?}");
    }
}
