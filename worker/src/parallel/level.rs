//! One level on its ranks (reference §2.4 steps 01–04, 12): refine the border, mesh the
//! subdomain by Alg. 1, solve the potential flow once for all subdomains (distributed,
//! [`super::solve`]; or gathered on rank 0), give every rank its subdomain with ghost layers,
//! then trace ([`super::streams`]).

use super::border::{self, Border};
use super::repair;
use super::solve;
use super::streams::{self, Local};
use super::warm;
use super::{Context, Counts, LevelReport, Place, checkpoint, tags};
use crate::boundary::{self, BoundaryParams, BoundaryRing};
use crate::comm::{Comm, ReduceOp, bytes_to_f64s, f64s_to_bytes};
use crate::fibers::FiberGrid;
use crate::geom::{Point2, Point3};
use crate::improve::{self, ImproveParams};
use crate::job::JobError;
use crate::laplace::{self, Boundary, Element, LaplaceParams, Potential};
use crate::pipeline::{self, MeshParams, SliceImprove, SliceParams};
use crate::progress::{Progress, Stage};
use crate::rings::{self, RingParams};
use crate::stack::HexMesh;
use myomesh_proto::spec::{Domain, ElementOrder, FlowBoundary, Triangulation};
use std::time::Instant;

/// The level-0 border: rings at nBPZ heights over the z-range, 4(nBPX − 1) points each, all
/// four faces on the surface (reference §2.3 step 2).
pub fn initial_border(ctx: &Context) -> Result<Border, String> {
    let n = ctx.spec.border_points_x();
    let nz = 2 * ctx.spec.elements_z.div_ceil(2) + 1;
    let [zb, zt] = ctx.spec.z_range;
    let (zmin, zmax) = ctx.surface.z_range();
    if zb < zmin || zt > zmax {
        return Err(format!(
            "the z-range [{zb}, {zt}] is not inside the surface, which spans z ∈ [{zmin}, {zmax}]"
        ));
    }
    let zs = rings::slice_heights(zb, zt, nz);
    let params = RingParams { multiple_loops: ctx.mesh.multiple_loops };
    let sliced = rings::slice(ctx.surface, &zs, &params).map_err(|e| e.to_string())?;
    let ring_list: Vec<_> = sliced.into_iter().map(|s| s.ring).collect();
    let per = 4 * (n - 1);
    let bp = BoundaryParams {
        points_per_ring: per,
        start_x: ctx.mesh.start_x,
        grid_corners: pipeline::grid_corner_points(Domain::Circle2, n, per),
    };
    let rings = boundary::sample(&ring_list, &bp).map_err(|e| e.to_string())?;
    Ok(Border {
        n,
        z: rings.iter().map(|r| r.z).collect(),
        rings: rings.into_iter().map(|r| r.points).collect(),
        surface: [true; 4],
    })
}

/// What one level produced on one rank.
#[derive(Debug)]
pub struct LevelOutcome {
    pub report: LevelReport,
    pub warnings: Vec<String>,
    /// The children's borders (inner levels), child index x + 2y + 4z.
    pub children: Vec<Border>,
    /// The key fibers of this subdomain (last level): n × n fibers over the slab.
    pub grid: FiberGrid,
    /// The refined border the level meshed.
    pub border: Border,
    /// The subdomain's potential with ghost layers (inner levels, distributed solve): the
    /// next level's warm start.
    pub field: Option<Local>,
}

/// Runs level `place.level` on the ranks of `comm` (8^level ranks).
pub fn run_level(
    ctx: &Context,
    comm: &dyn Comm,
    progress: &dyn Progress,
    place: Place,
    parent: &Border,
    parent_field: Option<&Local>,
    final_level: bool,
) -> Result<LevelOutcome, JobError> {
    let lv = Some(place.level);
    let mut laps: Vec<(String, f64)> = Vec::new();
    let mut t = Instant::now();
    let mut lap = |name: &str, t: &mut Instant| {
        laps.push((format!("level {} {name}", place.level), t.elapsed().as_secs_f64()));
        *t = Instant::now();
    };
    let root = comm.rank() == 0;

    // 01 + 02: refine, mesh every slice.
    if root {
        progress.report(Stage::Slices, 0, comm.size());
    }
    let meshed = super::guarded(|| refine_and_mesh(ctx, place, parent));
    let (border, sub) = checkpoint(comm, progress, lv, "mesh", meshed)?;
    let (q, _) = crate::quality::evaluate(&sub);
    let mut mq = [q.min_scaled_jacobian, q.inverted_elements as f64];
    comm.all_reduce(&mut mq[..1], ReduceOp::Min);
    comm.all_reduce(&mut mq[1..], ReduceOp::Sum);
    if root {
        progress.report(Stage::Slices, comm.size(), comm.size());
    }
    lap("mesh", &mut t);

    // 03 + 04: one Laplace solve for all subdomains, every rank's subdomain with ghost layers.
    if root {
        progress.report(Stage::Laplace, 0, 1);
    }
    let mut warm_started = false;
    let mut initial_residual = f64::NAN;
    let (local, info) = if solve::gathered() {
        let global = gather_mesh(comm, place, &sub);
        let solved = match &global {
            Some(m) => {
                check_global(ctx, place, sub.nx, sub.nz, m).and_then(|_| solve(ctx, m)).map(Some)
            }
            None => Ok(None),
        };
        let solved =
            solved.and_then(|p| ctx.injected(place.rank, place.level, "laplace").map(|_| p));
        let potential = checkpoint(comm, progress, lv, "laplace", solved)?;
        dump(place, &sub, potential.as_ref());
        let info = potential.as_ref().map(|p| p.info).unwrap_or_default();
        if root {
            progress.report(Stage::Laplace, 1, 1);
        }
        lap("laplace", &mut t);
        let local = distribute(ctx, comm, place, &sub, potential.as_ref());
        (checkpoint(comm, progress, lv, "ghost layers", local)?, info)
    } else {
        let setup = solve_setup(ctx, comm, place, &sub)
            .and_then(|s| ctx.injected(place.rank, place.level, "laplace").map(|_| s));
        let mut solver = checkpoint(comm, progress, lv, "laplace", setup)?;
        if place.level > 0 && warm::enabled() {
            let t = Instant::now();
            let m = solver.mesh();
            let guess = warm::from_parent(comm, place.level, parent_field, &m.nodes, m.nx, m.ny);
            warm_started = solver.warm_start(comm, guess.as_deref());
            if std::env::var_os("MYOMESH_SOLVE_LOG").is_some() {
                eprintln!("warm start rank {}: {:.3} s", place.rank, t.elapsed().as_secs_f64());
            }
        }
        let solved = solver.solve(comm);
        initial_residual = solver.initial_residual();
        let (values, info) = checkpoint(comm, progress, lv, "laplace", solved)?;
        if root {
            progress.report(Stage::Laplace, 1, 1);
        }
        lap("laplace", &mut t);
        let (potential, offset) = solver.ghosts(comm, &values, ghost(ctx, sub.nx), info);
        let own = Potential { mesh: solver.mesh().clone(), values, ..potential.clone() };
        dump(place, &sub, (comm.size() == 1).then_some(&own));
        dump_block(place, &own);
        (Local { potential, offset }, info)
    };
    lap("ghost layers", &mut t);

    // 05–10: streamlines, sampling, borders, repairs.
    let (grid, counts) =
        streams::trace_level(ctx, comm, progress, place, &border, &sub, &local, final_level)?;
    lap("trace", &mut t);
    let mut total = counts.to_vec();
    comm.all_reduce(&mut total, ReduceOp::Sum);
    let total = Counts::from_vec(&total);
    let mut warnings = Vec::new();
    let repaired: f64 = total.repaired.iter().sum();
    if root {
        // The level's streamlines over all its ranks: valid (as traced or repaired) of traced.
        let valid = (total.reached + repaired).min(total.traced);
        progress.report(Stage::Trace, valid as usize, total.traced as usize);
    }
    if root && repaired > 0.0 {
        let msg = format!(
            "level {}: {} of {} streamlines invalid; repaired {} from neighbours (#1), {} corners \
             from the border (#2), {} along faces (#3), {} key fibers (#4)",
            place.level,
            total.invalid,
            total.traced,
            total.repaired[0],
            total.repaired[1],
            total.repaired[2],
            total.repaired[3]
        );
        progress.warn(&msg);
        warnings.push(msg);
    }
    let children = if final_level { Vec::new() } else { children(&grid, &border) };
    // Peak memory: every rank's or NaN where unknown (then the level reports none).
    let mine = super::peak_rss_mib().unwrap_or(f64::NAN);
    let (mut rss_max, mut rss_sum) = ([mine], [mine]);
    comm.all_reduce(&mut rss_max, ReduceOp::Max);
    comm.all_reduce(&mut rss_sum, ReduceOp::Sum);
    let peak_rss_mib = rss_sum[0].is_finite().then_some([rss_max[0], rss_sum[0]]);
    Ok(LevelOutcome {
        report: LevelReport {
            level: place.level,
            ranks: comm.size(),
            stage_seconds: laps,
            counts: total,
            min_scaled_jacobian: mq[0],
            inverted_elements: mq[1] as usize,
            laplace_unknowns: info.unknowns,
            laplace_iterations: info.iterations,
            laplace_residual: info.residual,
            laplace_warm_start: warm_started,
            laplace_initial_residual: initial_residual,
            peak_rss_mib,
        },
        warnings,
        children,
        grid,
        border,
        field: (!final_level && !solve::gathered()).then_some(local),
    })
}

/// Steps 01 and 02 on one rank: the refined border and the subdomain mesh (nBPXNew² × nBPZ).
fn refine_and_mesh(
    ctx: &Context,
    place: Place,
    parent: &Border,
) -> Result<(Border, HexMesh), String> {
    dump_parent(ctx, place, parent);
    let border = refine_border(ctx, parent)?;
    ctx.injected(place.rank, place.level, "mesh")?;
    let mut border = border;
    let mut mesh = mesh_slices(ctx, place, &mut border)?;
    untangle_in_z(ctx, place, &mut border, &mut mesh).map_err(|e| {
        format!("subdomain ({}, {}, {}) of level {}: {e}", place.x, place.y, place.z, place.level)
    })?;
    Ok((border, mesh))
}

/// Step 01: the parent's border refined (new surface points on the section), grid corners
/// moved where the ring turns convexly.
fn refine_border(ctx: &Context, parent: &Border) -> Result<Border, String> {
    let mut err = None;
    // A new surface point goes to the middle, in arc length, of the shorter section arc
    // between its two neighbours (the nearest section point to the chord's midpoint can lie
    // beyond a neighbour where the section curves sharply, near the muscle's ends, and the
    // reversed pair folds the subdomain's boundary quad there).
    let mut border = parent.refined_between(&mut |_, z, a, b| match ctx.section(z) {
        Ok(poly) => border::arc_midpoint(&poly, a, b),
        Err(e) => {
            err = Some(e);
            Point2::from((a.coords + b.coords) * 0.5)
        }
    });
    if let Some(e) = err {
        return Err(e);
    }
    convex_corners(ctx, &mut border)?;
    Ok(border)
}

/// Step 02: every slice of the refined border meshed by Alg. 1 with its boundary fixed,
/// fixed and smoothed, stacked.
/// Folds left with the border fixed are repaired with the subdomain's own surface nodes free
/// ([`repair::unfold_slice`]); where those move, `border` follows the mesh.
///
/// The slices are independent (each seeded by its global index), so at level 0, where this
/// rank works alone and the others wait, they are meshed on [`level0_threads`] threads: the
/// same bits as one after the other.
fn mesh_slices(ctx: &Context, place: Place, border: &mut Border) -> Result<HexMesh, String> {
    let own = repair::own_surface_nodes(border);
    let (n, nz) = (border.n, border.z.len());
    let params = MeshParams::default();
    // The slices are meshed without improvement, which then runs with the boundary nodes
    // fixed: they are the border points shared with the neighbouring subdomains (the
    // serial mesher lets them slide along the ring, which would break conformity).
    let job = SliceJob {
        sp: SliceParams {
            method: ctx.mesh.triangulation,
            domain: ctx.mesh.domain,
            n,
            improve: SliceImprove::None,
            params: &params,
        },
        own: &own,
        seed: ctx.mesh.seed,
        improve: ctx.spec.improve_mesh,
        untangle: ctx.mesh.untangle,
        first_k: place.z * (nz - 1),
    };
    // The cross-sections come from the context's cache, which is not shared between threads.
    let sections = if job.improve || job.untangle {
        border.z.iter().map(|&z| ctx.section(z).map(Some)).collect::<Result<Vec<_>, _>>()?
    } else {
        vec![None; nz]
    };
    let threads = if place.level == 0 { level0_threads() } else { 1 };
    let per = nz.div_ceil(threads.max(1));
    let rings = &border.rings;
    let results: Vec<Result<MeshedSlice, String>> = if threads <= 1 {
        (0..nz).map(|k| job.mesh(k, &rings[k], border.z[k], sections[k].as_deref())).collect()
    } else {
        std::thread::scope(|scope| {
            let handles: Vec<_> = (0..nz)
                .step_by(per)
                .map(|k0| {
                    let (job, sections, zs) = (&job, &sections, &border.z);
                    scope.spawn(move || {
                        (k0..(k0 + per).min(nz))
                            .map(|k| job.mesh(k, &rings[k], zs[k], sections[k].as_deref()))
                            .collect::<Vec<_>>()
                    })
                })
                .collect();
            handles.into_iter().flat_map(|h| h.join().expect("a slice thread panicked")).collect()
        })
    };
    let mut grids = Vec::with_capacity(nz);
    for (ring, r) in border.rings.iter_mut().zip(results) {
        let (points, new_ring) = r?;
        *ring = new_ring;
        grids.push(points);
    }
    HexMesh::from_slices(n, &grids, &border.z).map_err(|e| e.to_string())
}

/// Threads for the level-0 slices: the machine's parallelism (at most 8), as the other ranks
/// wait for level 0; `MYOMESH_LEVEL0_THREADS` overrides it (1: one after the other).
fn level0_threads() -> usize {
    std::env::var("MYOMESH_LEVEL0_THREADS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |p| p.get().min(8)))
}

/// One meshed slice: its grid points and its ring after the repairs.
type MeshedSlice = (Vec<Point2>, Vec<Point2>);

/// What meshing one slice of a subdomain needs (plain data: shared between threads).
struct SliceJob<'a> {
    sp: SliceParams<'a>,
    own: &'a [bool],
    seed: u64,
    improve: bool,
    untangle: bool,
    /// The global index of the subdomain's first slice.
    first_k: usize,
}

impl SliceJob<'_> {
    /// Slice `k` of the subdomain: its grid points and its ring after the repairs.
    fn mesh(
        &self,
        k: usize,
        ring: &[Point2],
        z: f64,
        section: Option<&[Point2]>,
    ) -> Result<MeshedSlice, String> {
        let (sp, n) = (&self.sp, self.sp.n);
        let br = BoundaryRing { index: k, z, points: ring.to_vec() };
        // A subdomain slice need not be star-shaped: where the centre fan does not exist, the
        // constrained Delaunay triangulation takes over for that slice.
        let g = match pipeline::mesh_slice(&br, sp) {
            Ok(g) => g,
            Err(e) if sp.method == Triangulation::Fan => {
                let cdt = SliceParams { method: Triangulation::Cdt, ..sp.clone() };
                pipeline::mesh_slice(&br, &cdt).map_err(|e2| format!("{e}; with cdt: {e2}"))?
            }
            Err(e) => return Err(e.to_string()),
        };
        let mut points = g.points;
        // Seeded by the global slice index: the slice shared with the z-neighbour (this
        // subdomain's top, its bottom) is meshed identically on both ranks.
        let global_k = self.first_k + k;
        // With the border fixed, the constrained quality pass (off in the serial mesher, where
        // boundary nodes slide) lowers the fibers' angle variance: ℓ = 1 on the biceps,
        // 17 × 17: 0.162 with 8 sweeps, 0.194 without.
        let base = &sp.params.improve;
        let ip = ImproveParams {
            seed: self.seed.wrapping_add(global_k as u64),
            quality: improve::QualityParams { sweeps: 8, ..base.quality.clone() },
            ..base.clone()
        };
        if self.improve {
            improve::untangle_on_ring(&mut points, n, None, sp.domain, &ip);
            improve::improve_on_ring(&mut points, n, None, sp.domain, &ip);
        } else if self.untangle {
            improve::untangle_on_ring(&mut points, n, None, sp.domain, &ip);
        }
        let mut ring = ring.to_vec();
        if let Some(section) = section {
            repair::unfold_slice(&mut points, n, self.own, section, &ip.untangle);
            for (b, p) in ring.iter_mut().enumerate() {
                let (i, j) = border::ring_node(n, b);
                *p = points[j * n + i];
            }
        }
        Ok((points, ring))
    }
}

/// Hexahedra between valid slices can still invert where consecutive slices shear against
/// each other (a node line that jumps sideways between two heights), and the solver rejects an
/// element inverted at a Gauss point of its refined sub-elements even when its corners are
/// fine. [`repair::untangle_hexes`] moves the nodes around them in their slices, never making
/// the mesh worse: interior nodes and the subdomain's own surface nodes (kept inside the
/// cross-section), of every slice not shared with a z-neighbour. `border` follows the moved
/// surface nodes. Errs naming the element and its slices if inverted elements remain.
fn untangle_in_z(
    ctx: &Context,
    place: Place,
    border: &mut Border,
    mesh: &mut HexMesh,
) -> Result<usize, String> {
    let (n, nz) = (mesh.nx, mesh.nz);
    let own = repair::own_surface_nodes(border);
    let samples = repair::sample_points(ctx.spec.refinement.max(1));
    let slice_free = |k: usize| {
        (k > 0 && k + 1 < nz) || (k == 0 && place.z == 0) || (k + 1 == nz && place.z + 1 == place.r)
    };
    let movable = |i: usize, j: usize, k: usize| {
        slice_free(k) && ((i > 0 && j > 0 && i + 1 < n && j + 1 < n) || own[j * n + i])
    };
    let zs = border.z.clone();
    let allow = |i: usize, j: usize, k: usize, x: Point2| {
        let interior = i > 0 && j > 0 && i + 1 < n && j + 1 < n;
        interior || ctx.section(zs[k]).is_ok_and(|s| crate::geom::point_in_polygon(x, &s))
    };
    let params = repair::HexRepairParams::default();
    let result = repair::untangle_hexes(mesh, &samples, &movable, &allow, &params);
    for (k, ring) in border.rings.iter_mut().enumerate() {
        for (b, p) in ring.iter_mut().enumerate() {
            let (i, j) = border::ring_node(n, b);
            let q = mesh.node(i, j, k);
            *p = Point2::new(q.x, q.y);
        }
    }
    result.map_err(|bad| {
        let (bi, bj, bk) = bad[0];
        let folded = |k: usize| improve::count_invalid(&mesh.slice(k), n);
        let z = |k: usize| mesh.node(0, 0, k).z;
        format!(
            "{} inverted elements remain after the hexahedron repair, first ({bi}, {bj}, {bk}) \
             between slices {bk} and {} at z = {:.1}…{:.1} (folded quads: {} in slice {bk}, {} in \
             slice {}); the muscle may be too thin or too sharply bent there for the subdomain \
             mesh: move the fiber z-range (--z-range of `fibers`, --fiber-z-range of `myomesh \
             submit`) further inside the muscle",
            bad.len(),
            bk + 1,
            z(bk),
            z(bk + 1),
            folded(bk),
            folded(bk + 1),
            bk + 1
        )
    })
}

/// Test hook for the agreement tests: with `MYOMESH_PARALLEL_DUMP=dir`, every rank writes its
/// subdomain mesh (`level{l}_rank{r}_mesh.f64`) and rank 0 the level's potential
/// (`level{l}_potential.f64`), little-endian f64s. Failures to write are ignored.
fn dump(place: Place, sub: &HexMesh, potential: Option<&Potential>) {
    let Ok(dir) = std::env::var("MYOMESH_PARALLEL_DUMP") else { return };
    let dir = std::path::Path::new(&dir);
    let nodes: Vec<f64> = sub.nodes.iter().flat_map(|p| [p.x, p.y, p.z]).collect();
    let name = format!("level{}_rank{}_mesh.f64", place.level, place.rank);
    let _ = std::fs::write(dir.join(name), f64s_to_bytes(&nodes));
    if let Some(p) = potential {
        let name = format!("level{}_potential.f64", place.level);
        let _ = std::fs::write(dir.join(name), f64s_to_bytes(&p.values));
    }
}

/// Test hook (see [`dump`]): the parent border this rank refines and meshes
/// (`level{l}_rank{r}_parent.bin`, [`Border::to_bytes`]) and the options
/// (`level{l}_rank{r}_spec.json`), so one subdomain's mesh can be rebuilt without `mpirun`.
fn dump_parent(ctx: &Context, place: Place, parent: &Border) {
    let Ok(dir) = std::env::var("MYOMESH_PARALLEL_DUMP") else { return };
    let dir = std::path::Path::new(&dir);
    let stem = format!("level{}_rank{}", place.level, place.rank);
    let _ = std::fs::write(dir.join(format!("{stem}_parent.bin")), parent.to_bytes());
    let spec = serde_json::json!({ "fibers": ctx.spec, "mesh": ctx.mesh });
    let _ = std::fs::write(dir.join(format!("{stem}_spec.json")), spec.to_string());
}

/// Sine of the turn at `p` from `a` to `e` (positive: convex for a counter-clockwise ring).
fn turn(a: Point2, p: Point2, e: Point2) -> f64 {
    let (u, w) = ((p - a).normalize(), (e - p).normalize());
    u.x * w.y - u.y * w.x
}

/// A grid corner between two surface faces (a muscle corner) whose ring turns reflexly or
/// straight there would fold its corner quad whatever the interior nodes do (its two edges are
/// boundary edges): such a corner moves to the cross-section vertex near it that turns most
/// convexly (within half the distance to its ring neighbours). Only muscle corners move: they
/// belong to this subdomain alone.
fn convex_corners(ctx: &Context, b: &mut Border) -> Result<(), String> {
    let m = b.n - 1;
    let len = 4 * m;
    // Corner c at ring index c·m; the faces before and after it in ring order.
    let faces = [(0, 2), (2, 1), (1, 3), (3, 0)];
    for (c, &(before, after)) in faces.iter().enumerate() {
        if !(b.surface[before] && b.surface[after]) {
            continue;
        }
        let at = c * m;
        for k in 0..b.z.len() {
            let ring = &b.rings[k];
            let (a, p, e) = (ring[(at + len - 1) % len], ring[at], ring[(at + 1) % len]);
            let here = turn(a, p, e);
            if here > 0.05 {
                continue;
            }
            let reach = 0.5 * (a - p).norm().min((e - p).norm());
            let poly = ctx.section(b.z[k])?;
            let best = poly
                .iter()
                .copied()
                .filter(|v| (v - p).norm() <= reach)
                .map(|v| (turn(a, v, e), v))
                .fold((here, p), |x, y| if y.0 > x.0 { y } else { x });
            b.rings[k][at] = best.1;
        }
    }
    Ok(())
}

/// Step 02 (partition): rank 0 receives every subdomain mesh and stacks the level's global
/// mesh, R·(n − 1) + 1 nodes per lateral direction, R·(nz − 1) + 1 in z. Collective.
fn gather_mesh(comm: &dyn Comm, place: Place, sub: &HexMesh) -> Option<HexMesh> {
    let flat = |m: &HexMesh| -> Vec<f64> { m.nodes.iter().flat_map(|p| [p.x, p.y, p.z]).collect() };
    if comm.rank() != 0 {
        comm.send(0, tags::MESH, &f64s_to_bytes(&flat(sub)));
        return None;
    }
    let (n, nz, r) = (sub.nx, sub.nz, place.r);
    let (g, gz) = (r * (n - 1) + 1, r * (nz - 1) + 1);
    let mut nodes = vec![Point3::origin(); g * g * gz];
    for q in 0..comm.size() {
        let data = if q == 0 { flat(sub) } else { bytes_to_f64s(&comm.recv(q, tags::MESH)) };
        let pq = Place::new(place.level, q);
        let (ox, oy, oz) = (pq.x * (n - 1), pq.y * (n - 1), pq.z * (nz - 1));
        for k in 0..nz {
            for j in 0..n {
                for i in 0..n {
                    let s = 3 * ((k * n + j) * n + i);
                    nodes[((oz + k) * g + oy + j) * g + ox + i] =
                        Point3::new(data[s], data[s + 1], data[s + 2]);
                }
            }
        }
    }
    Some(HexMesh { nx: g, ny: g, nz: gz, nodes })
}

/// The assembled level mesh before the solve: an inverted element is named by its
/// subdomain (x, y, z), rank and the subdomain's slices (n × n × nz nodes per subdomain).
fn check_global(
    ctx: &Context,
    place: Place,
    n: usize,
    nz: usize,
    mesh: &HexMesh,
) -> Result<(), String> {
    let bad = repair::bad_hexes(mesh, &repair::sample_points(ctx.spec.refinement.max(1)));
    let Some(&(i, j, k)) = bad.first() else { return Ok(()) };
    let (x, y, z) = (i / (n - 1), j / (n - 1), k / (nz - 1));
    Err(format!(
        "{} inverted elements in the assembled level-{} mesh, first ({i}, {j}, {k}): subdomain \
         ({x}, {y}, {z}) (rank {}), element ({}, {}) between its slices {} and {}",
        bad.len(),
        place.level,
        place.rank_of(x, y, z),
        i % (n - 1),
        j % (n - 1),
        k % (nz - 1),
        k % (nz - 1) + 1
    ))
}

fn laplace_params(ctx: &Context) -> LaplaceParams {
    LaplaceParams {
        element: match ctx.spec.element {
            ElementOrder::Q1 => Element::Q1,
            ElementOrder::Q2 => Element::Q2,
        },
        boundary: match ctx.spec.boundary {
            FlowBoundary::Dirichlet => Boundary::Dirichlet,
            FlowBoundary::Neumann => Boundary::Neumann,
        },
        refinement: ctx.spec.refinement,
        ..LaplaceParams::default()
    }
}

fn solve(ctx: &Context, mesh: &HexMesh) -> Result<Potential, String> {
    laplace::solve(mesh, &laplace_params(ctx)).map_err(|e| e.to_string())
}

/// Step 03 distributed ([`solve`]): this rank's block of the refined level mesh and the
/// solver's setup. Collective.
fn solve_setup(
    ctx: &Context,
    comm: &dyn Comm,
    place: Place,
    sub: &HexMesh,
) -> Result<solve::LevelSolver, String> {
    let r = ctx.spec.refinement.max(1);
    let layout = solve::Layout {
        level: place.level,
        e: [sub.nx - 1, sub.ny - 1, sub.nz - 1].map(|e| e * r),
    };
    let mut laplace = laplace_params(ctx);
    if place.level >= 2 {
        laplace.solver.rel_tol = DEEP_REL_TOL;
    }
    let params = solve::SolveParams { laplace, ..Default::default() };
    solve::setup(comm, layout, laplace::refine(sub, r), &params)
}

/// The CG tolerance ‖r‖ ≤ tol·‖b‖ of the distributed solve from ℓ = 2 on (the serial
/// solver's 1e-10 below). The level-2 problem of the biceps has 1.69 M unknowns and its solve
/// was two thirds of the job: warm-started at ‖r₀‖ = 8.4e-4·‖b‖, it takes 35 iterations
/// instead of 54 (level-2 solve 21 s instead of about 33 s, job 48 s instead of about 60 s).
/// Measured on the 31 × 31 file with `--no-even` and every level's solve at 1e-8 against
/// 1e-10: fiber points within 0.0003 mm (median per level; 0.3 % of the 0.1 mm fiber
/// element) below z = 190, at most 0.016 mm (the bottom end, where the streamlines have run
/// longest); length / angle variance 0.017641 / 0.13102 against 0.017644 / 0.13094. Above
/// z ≈ 190, next to the groove between the biceps' heads, the untangling's discrete choices
/// (corner vertex, re-embedded region) turn such differences into different, equally valid
/// cross-sections, and so does the even spacing's pattern search everywhere (with it:
/// 0.01239 / 0.1267, 3 / 0 folded / degenerate quads, against 0.01256 / 0.1268, 3 / 1).
/// Levels 0 and 1 (29 k and 219 k unknowns, ≤ 2 s) keep 1e-10.
const DEEP_REL_TOL: f64 = 1e-8;

/// Test hook (see [`dump`]): every rank's block of the distributed potential,
/// `level{l}_rank{r}_potential.f64`.
fn dump_block(place: Place, own: &Potential) {
    let Ok(dir) = std::env::var("MYOMESH_PARALLEL_DUMP") else { return };
    let name = format!("level{}_rank{}_potential.f64", place.level, place.rank);
    let _ = std::fs::write(std::path::Path::new(&dir).join(name), f64s_to_bytes(&own.values));
}

/// Ghost layer width in refined elements: half a subdomain towards every lateral neighbour
/// (the original: 2r elements), so streamlines on and near the subdomain faces stay inside.
fn ghost(ctx: &Context, n: usize) -> usize {
    ctx.spec.refinement.max(1) * (n - 1) / 2
}

/// Refined node index ranges [lo, hi] of subdomain `q`'s block with ghost layers.
fn block(ctx: &Context, place: Place, q: usize, n: usize, nz: usize) -> [[usize; 2]; 3] {
    let r = ctx.spec.refinement.max(1);
    let pq = Place::new(place.level, q);
    let g = ghost(ctx, n);
    let last = place.r * (n - 1) * r;
    let lat = |c: usize| {
        let lo = c * (n - 1) * r;
        [lo.saturating_sub(g), (lo + (n - 1) * r + g).min(last)]
    };
    [lat(pq.x), lat(pq.y), [pq.z * (nz - 1) * r, (pq.z + 1) * (nz - 1) * r]]
}

/// Step 04: rank 0 sends every rank its block of the refined mesh and the solution (node
/// positions and values; the gradient is recomputed locally from them). Collective.
fn distribute(
    ctx: &Context,
    comm: &dyn Comm,
    place: Place,
    sub: &HexMesh,
    potential: Option<&Potential>,
) -> Result<Local, String> {
    let (n, nz) = (sub.nx, sub.nz);
    let element = laplace_params(ctx).element;
    let cut = |p: &Potential, q: usize| -> Vec<f64> {
        let [bx, by, bz] = block(ctx, place, q, n, nz);
        let m = &p.mesh;
        let mut v = Vec::new();
        for k in bz[0]..=bz[1] {
            for j in by[0]..=by[1] {
                for i in bx[0]..=bx[1] {
                    let idx = m.index(i, j, k);
                    let x = m.nodes[idx];
                    v.extend([x.x, x.y, x.z, p.values[idx]]);
                }
            }
        }
        v
    };
    let mine = match potential {
        Some(p) => {
            for q in 1..comm.size() {
                comm.send(q, tags::FIELD, &f64s_to_bytes(&cut(p, q)));
            }
            cut(p, 0)
        }
        None => bytes_to_f64s(&comm.recv(0, tags::FIELD)),
    };
    let [bx, by, bz] = block(ctx, place, place.rank, n, nz);
    let dims = [bx[1] - bx[0] + 1, by[1] - by[0] + 1, bz[1] - bz[0] + 1];
    if mine.len() != 4 * dims[0] * dims[1] * dims[2] {
        return Err(format!("field block of {} values for {dims:?} nodes", mine.len()));
    }
    let nodes = mine.chunks_exact(4).map(|c| Point3::new(c[0], c[1], c[2])).collect();
    let values = mine.chunks_exact(4).map(|c| c[3]).collect();
    let mesh = HexMesh { nx: dims[0], ny: dims[1], nz: dims[2], nodes };
    Ok(Local {
        potential: Potential { mesh, element, values, info: Default::default() },
        offset: [bx[0], by[0], bz[0]],
    })
}

/// Step 08: the borders of the 8 children from the subdomain's n × n grid of sampled
/// streamlines (2·nz − 1 levels): child (cx, cy, cz) takes grid nodes
/// [c·(nBPX − 1), c·(nBPX − 1) + nBPX) per lateral direction and levels [cz·(nz − 1), …].
fn children(grid: &FiberGrid, parent: &Border) -> Vec<Border> {
    let n = grid.nx;
    let h = (n - 1) / 2;
    let nz = parent.z.len();
    let mut out = Vec::with_capacity(8);
    for c in 0..8 {
        let (cx, cy, cz) = (c % 2, (c / 2) % 2, c / 4);
        let cn = h + 1;
        let mut rings = Vec::with_capacity(nz);
        let mut z = Vec::with_capacity(nz);
        for kk in 0..nz {
            let s = cz * (nz - 1) + kk;
            let ring: Vec<Point2> = (0..4 * (cn - 1))
                .map(|b| {
                    let (i, j) = border::ring_node(cn, b);
                    let p = grid.fiber(cx * h + i, cy * h + j)[s];
                    Point2::new(p.x, p.y)
                })
                .collect();
            z.push(grid.fiber(0, 0)[s].z);
            rings.push(ring);
        }
        let surface = [
            cx == 0 && parent.surface[0],
            cx == 1 && parent.surface[1],
            cy == 0 && parent.surface[2],
            cy == 1 && parent.surface[3],
        ];
        out.push(Border { n: cn, z, rings, surface });
    }
    out
}

/// Step 12: parents of level `l` send child c to rank (2x + c%2, 2y + (c/2)%2, 2z + c/4) of
/// level l + 1; every rank of level l + 1 receives its border. Collective on `comm`.
pub fn send_children(
    comm: &dyn Comm,
    l: usize,
    children: Option<Vec<Border>>,
) -> Result<Option<Border>, String> {
    let me = comm.rank();
    let next = Place::new(l + 1, me);
    let mut own = None;
    let mut outgoing = Vec::new();
    if let Some(ch) = children {
        let p = Place::new(l, me);
        for (c, b) in ch.into_iter().enumerate() {
            let to = next.rank_of(2 * p.x + c % 2, 2 * p.y + (c / 2) % 2, 2 * p.z + c / 4);
            if to == me {
                own = Some(b);
            } else {
                outgoing.push((to, b.to_bytes()));
            }
        }
    }
    let receives = me < 8usize.pow(l as u32 + 1);
    let parent = Place::new(l, 0).rank_of(next.x / 2, next.y / 2, next.z / 2);
    let from: Vec<usize> = if receives && parent != me { vec![parent] } else { Vec::new() };
    if outgoing.is_empty() && from.is_empty() {
        return Ok(own.filter(|_| receives));
    }
    let got = comm.exchange(tags::BORDERS, &outgoing, &from);
    if let Some(bytes) = got.first() {
        own = Some(
            Border::from_bytes(bytes)
                .ok_or_else(|| format!("malformed border message from rank {parent}"))?,
        );
    }
    Ok(own.filter(|_| receives))
}

#[cfg(test)]
mod replay {
    use super::*;
    use myomesh_proto::spec::{FiberSpec, JobSpec, MeshSpec};

    /// `MYOMESH_REPLAY=dir:level:rank cargo test --release -p myomesh-worker replay -- --ignored
    /// --nocapture`: rebuilds one subdomain's mesh from a [`dump_parent`] dump.
    #[test]
    #[ignore]
    fn replay_subdomain() {
        let v = std::env::var("MYOMESH_REPLAY").expect("MYOMESH_REPLAY=dir:level:rank,rank");
        let p: Vec<&str> = v.split(':').collect();
        let (dir, level): (&str, usize) = (p[0], p[1].parse().unwrap());
        let stl = std::env::var("MYOMESH_REPLAY_STL")
            .unwrap_or("/work/shared/data/biceps_full.stl".into());
        let js = JobSpec::new(stl);
        let (surface, _) = crate::job::load_surface(&js, std::path::Path::new(".")).unwrap();
        for rank in p[2].split(',').map(|r| r.parse::<usize>().unwrap()) {
            let stem = format!("{dir}/level{level}_rank{rank}");
            let parent =
                Border::from_bytes(&std::fs::read(format!("{stem}_parent.bin")).unwrap()).unwrap();
            let j: serde_json::Value = serde_json::from_str(
                &std::fs::read_to_string(format!("{stem}_spec.json")).unwrap(),
            )
            .unwrap();
            let fs: FiberSpec = serde_json::from_value(j["fibers"].clone()).unwrap();
            let ms: MeshSpec = serde_json::from_value(j["mesh"].clone()).unwrap();
            let ctx = Context::new(&fs, &ms, &surface);
            let place = Place::new(level, rank);
            let t = Instant::now();
            let mut border = refine_border(&ctx, &parent).unwrap();
            let _ = std::fs::write(format!("{stem}_refined.bin"), border.to_bytes());
            let mut m = mesh_slices(&ctx, place, &mut border).unwrap();
            let flat = |m: &HexMesh| -> Vec<f64> {
                m.nodes.iter().flat_map(|p| [p.x, p.y, p.z]).collect()
            };
            let _ = std::fs::write(format!("{stem}_slices.f64"), f64s_to_bytes(&flat(&m)));
            if std::env::var("MYOMESH_REPLAY_SECTIONS").is_ok() {
                for (k, z) in border.z.iter().enumerate() {
                    let sec = ctx.section(*z).unwrap();
                    let f: Vec<f64> = sec.iter().flat_map(|p| [p.x, p.y]).collect();
                    let _ = std::fs::write(format!("{stem}_section{k}.f64"), f64s_to_bytes(&f));
                }
            }
            let folded: Vec<(usize, usize)> = (0..m.nz)
                .map(|k| (k, improve::count_invalid(&m.slice(k), m.nx)))
                .filter(|x| x.1 > 0)
                .collect();
            let nbad = repair::bad_hexes(&m, &repair::sample_points(2)).len();
            let t1 = t.elapsed().as_secs_f64();
            let r = untangle_in_z(&ctx, place, &mut border, &mut m);
            let _ = std::fs::write(format!("{stem}_untangled.f64"), f64s_to_bytes(&flat(&m)));
            let (q, _) = crate::quality::evaluate(&m);
            eprintln!(
                "rank {rank} ({},{},{}): mesh {t1:.2} s, z {:.2} s; folded (slice, quads) {folded:?}, \
                 bad hexes {nbad} -> {:?}; min SJ {:.3} inverted {}",
                place.x,
                place.y,
                place.z,
                t.elapsed().as_secs_f64() - t1,
                r,
                q.min_scaled_jacobian,
                q.inverted_elements
            );
        }
    }
}
