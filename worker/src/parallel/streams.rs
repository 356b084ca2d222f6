//! Steps 05–10 of one level (reference §2.4): seeds on the subdomain's grid nodes, streamlines
//! traced as a pipeline across the z ranks from the vertical centre outwards, sampling at
//! 2·nBPZ − 1 equidistant heights of the slab, surface nodes from ring sections, and the repair
//! mechanisms #1–#4 [seed 1.5.4–1.5.5].

use super::border::{self, Border};
use super::{Context, Counts, Place, checkpoint, tags};
use crate::comm::{Comm, bytes_to_f64s, f64s_to_bytes};
use crate::fibers::{self, FiberGrid, SampleParams};
use crate::geom::{Point2, Point3};
use crate::job::JobError;
use crate::laplace::{self, Element, Potential};
use crate::progress::{Progress, Stage};
use crate::stack::HexMesh;
use crate::trace::{
    self, EndPlanes, GradientField, NodalGradientField, Order, SolutionGradient, TraceParams,
};
use myomesh_proto::spec::{GradientSource, Integrator};

/// This rank's block of the level's (refined) mesh and potential: its subdomain with ghost
/// layers. `offset` is the block's first node in the refined global grid.
#[derive(Debug)]
pub struct Local {
    pub potential: Potential,
    pub offset: [usize; 3],
}

/// Whether grid node (i, j) of an n × n subdomain grid lies on a surface face.
fn on_surface(b: &Border, i: usize, j: usize) -> bool {
    let m = b.n - 1;
    (i == 0 && b.surface[0])
        || (i == m && b.surface[1])
        || (j == 0 && b.surface[2])
        || (j == m && b.surface[3])
}

/// Whether node (i, j) is a seed: every node at the last level, else the faces, the plus sign
/// and the corner lines (reference §2.4 step 05; our lines run through the whole grid).
fn is_seed(n: usize, i: usize, j: usize, final_level: bool) -> bool {
    let (m, h) = (n - 1, (n - 1) / 2);
    let diagonal = |a: usize| a == 1 || a == 2 || a + 1 == m || a + 2 == m;
    final_level
        || i == 0
        || i == m
        || i == h
        || j == 0
        || j == m
        || j == h
        || (diagonal(i) && diagonal(j) && (i == j || i + j == m))
}

/// The heights of the 2·nz − 1 sample levels of a slab (as `fibers::sample_equidistant_z`).
pub fn sample_heights(b: &Border) -> Vec<f64> {
    let (zb, zt) = (b.z[0], b.z[b.z.len() - 1]);
    let ns = 2 * b.z.len() - 1;
    (0..ns)
        .map(|s| if s + 1 == ns { zt } else { zb + (zt - zb) * s as f64 / (ns - 1) as f64 })
        .collect()
}

/// Step 09: the nodes of every surface face at every sample level, equidistant in arc length
/// on the surface's cross-section between the face's end points (ring sections). A corner
/// where two surface faces meet (a muscle corner) sits where the diagonal streamline through
/// (1, 1) continued outwards meets the surface, and moves to the nearby section vertex that
/// makes its turn most convex where it would be reflex (a reflex turn folds the corner quad
/// whatever the interior nodes do).
fn fill_surface(
    ctx: &Context,
    b: &Border,
    grid: &mut FiberGrid,
    zs: &[f64],
    final_level: bool,
    start: usize,
    start_corners: [Option<Point2>; 4],
) -> Result<(), String> {
    let n = b.n;
    let m = n - 1;
    let corners = [(0, 0), (m, 0), (m, m), (0, m)];
    // Faces in ring order: corner c → corner c + 1, and the node of point q along it.
    let faces = [2usize, 1, 3, 0];
    let node = |f: usize, q: usize| match f {
        0 => (q, 0),
        1 => (m, q),
        2 => (m - q, m),
        _ => (0, m - q),
    };
    let surface_face = |f: usize| b.surface[faces[f]];
    if !(0..4).any(surface_face) {
        return Ok(());
    }
    let muscle_corner = |c: usize| surface_face((c + 3) % 4) && surface_face(c);
    let ns = zs.len();
    let start = start.min(ns - 1);
    // From the seed level outwards, as the streamlines were traced: a muscle corner follows
    // its position one level nearer the seed (see `follow`).
    let order: Vec<usize> = (start..ns).chain((0..start).rev()).collect();
    let mut levels: Vec<Vec<Option<Vec<Point2>>>> = vec![Vec::new(); ns];
    let mut placed: Vec<Option<[Point2; 4]>> = vec![None; ns];
    for &s in &order {
        let z = zs[s];
        let poly = ctx.section(z)?;
        let mut pts: Vec<Point2> =
            corners.iter().map(|&c| end_point(b, grid, &poly, c, s)).collect();
        let near = if s >= start { s.checked_sub(1) } else { Some(s + 1) };
        let prev =
            near.filter(|_| s != start).and_then(|q| placed[q].map(|p| (p, (zs[q] - z).abs())));
        let ring = crate::fibers::fold::Ring::new(&poly);
        let mut window = [None; 4];
        if s == start {
            // Where the slab nearer the seed handed its seam over, its corners carry on here.
            for c in (0..4).filter(|&c| muscle_corner(c)) {
                if let Some(p) = start_corners[c] {
                    pts[c] = ring.at(ring.position(p));
                    window[c] = Some((ring.position(pts[c]), 0.0));
                }
            }
        }
        if let Some((p, dz)) = prev {
            for c in (0..4).filter(|&c| muscle_corner(c)) {
                let (at, reach) = follow(&ring, p[c], pts[c], dz);
                pts[c] = between_neighbours(&ring, at, pts[(c + 3) % 4], pts[(c + 1) % 4]);
                window[c] = Some((ring.position(pts[c]), reach));
            }
        }
        let sections = |pts: &[Point2]| -> Vec<Option<Vec<Point2>>> {
            (0..4)
                .map(|f| {
                    surface_face(f)
                        .then(|| border::ring_section(&poly, pts[f], pts[(f + 1) % 4], n))
                })
                .collect()
        };
        let mut secs = sections(&pts);
        for c in 0..4 {
            let (fin, fout) = ((c + 3) % 4, c);
            if !(surface_face(fin) && surface_face(fout)) {
                continue;
            }
            let turn = |secs: &[Option<Vec<Point2>>], p: Point2| {
                let a = secs[fin].as_ref().map(|v| v[n - 2]).unwrap_or(p);
                let e = secs[fout].as_ref().map(|v| v[1]).unwrap_or(p);
                let (u, w) = ((p - a).normalize(), (e - p).normalize());
                (u.x * w.y - u.y * w.x, (e - a).norm())
            };
            let (here, reach) = turn(&secs, pts[c]);
            if here > 0.05 {
                continue;
            }
            let mut best = (here, pts[c]);
            let in_window = |v: Point2| match window[c] {
                Some((a, w)) => ring.signed_arc(a, ring.position(v)).abs() <= w,
                None => true,
            };
            for &v in poly.iter().filter(|v| (**v - pts[c]).norm() <= reach && in_window(**v)) {
                let mut trial = pts.clone();
                trial[c] = v;
                let t = turn(&sections(&trial), v).0;
                if t > best.0 {
                    best = (t, v);
                }
            }
            pts[c] = best.1;
            secs = sections(&pts);
        }
        if final_level {
            for (f, sec) in secs.iter_mut().enumerate() {
                let Some(sec) = sec else { continue };
                let ends = [surface_face((f + 3) % 4), surface_face((f + 1) % 4)];
                if let Some(p) = projected_side(&poly, grid, s, f, n, sec, ends) {
                    *sec = p;
                }
            }
        }
        placed[s] = Some([pts[0], pts[1], pts[2], pts[3]]);
        levels[s] = secs;
    }
    let mut lines: Vec<Vec<Point3>> = vec![Vec::new(); n * n];
    for (s, secs) in levels.iter().enumerate() {
        for (f, sec) in secs.iter().enumerate() {
            let Some(sec) = sec else { continue };
            for (q, p) in sec.iter().enumerate() {
                let (i, j) = node(f, q);
                let line = &mut lines[j * n + i];
                if line.len() == s {
                    line.push(Point3::new(p.x, p.y, zs[s]));
                }
            }
        }
    }
    for (f, line) in lines.iter().enumerate() {
        if line.len() == zs.len() {
            grid.set(f % n, f / n, line);
        }
    }
    Ok(())
}

/// Largest slope (lateral arc length per unit height) at which a muscle corner moves along
/// the surface from one sample level to the next.
const CORNER_SLOPE: f64 = 1.0;

/// A muscle corner at the next sample level (height step `dz`): the point of the section
/// `ring` nearest to its previous position `prev`, moved along the section towards `target`
/// (the corner rule's point at this level) by at most `CORNER_SLOPE · dz`. Returns the point
/// and the arc length it may still move (the window of the reflex-corner search). So the
/// corner fiber is continuous in z: where the rule's point jumps across a bump of the surface
/// (the biceps' groove between its heads, z ≈ 183–220), the corner stays and the surface
/// fibers and the subdomain meshes built from them do not twist.
fn follow(
    ring: &crate::fibers::fold::Ring,
    prev: Point2,
    target: Point2,
    dz: f64,
) -> (Point2, f64) {
    let a = ring.position(prev);
    let d = ring.signed_arc(a, ring.position(target));
    let max = CORNER_SLOPE * dz;
    (ring.at(a + d.clamp(-max, max)), max)
}

/// Smallest share of the arc between a muscle corner's two neighbouring end points (counter-
/// clockwise `before` → `after`) kept on either side of a followed corner.
const CORNER_MARGIN: f64 = 0.2;

/// `p` (on `ring`) kept inside the middle of the arc from `before` to `after`: a followed
/// corner never passes the end point of the interior face next to it (the section between
/// them would run the wrong way round and the subdomain's ring would cross itself).
fn between_neighbours(
    ring: &crate::fibers::fold::Ring,
    p: Point2,
    before: Point2,
    after: Point2,
) -> Point2 {
    let total = ring.perimeter();
    let a = ring.position(before);
    let rel = |q: Point2| (ring.position(q) - a).rem_euclid(total);
    let span = rel(after);
    let (lo, hi) = (CORNER_MARGIN * span, (1.0 - CORNER_MARGIN) * span);
    let r = rel(p);
    if (lo..=hi).contains(&r) {
        p
    } else {
        // Outside the arc: back to its nearer end of the middle part.
        let to_lo = (lo - r).rem_euclid(total);
        let to_hi = (r - hi).rem_euclid(total);
        ring.at(a + if to_lo < to_hi { lo } else { hi })
    }
}

/// The last level's surface fibers of face `f` (ring order, as in [`fill_surface`]) at sample
/// level `s`: every node between the face's two end points is the point of the cross-section
/// nearest to the fiber one step inside, so the quads of the boundary layer stand square on
/// the surface wherever the interior fibers run (the equidistant ring section `sec` ignores
/// them: measured on the biceps, ℓ = 1, those quads held 43 % of the 17 × 17 angle variance).
/// `None` (keep `sec`) where an inner fiber is invalid or the nearest points do not follow
/// each other along the section between the end points. Next to a muscle corner (`corner`:
/// the face before / after this one is on the surface too) the node stays on the section: the
/// fiber inside the corner is the inner neighbour of both faces' nodes there.
fn projected_side(
    poly: &[Point2],
    grid: &FiberGrid,
    s: usize,
    f: usize,
    n: usize,
    sec: &[Point2],
    corner: [bool; 2],
) -> Option<Vec<Point2>> {
    let m = n - 1;
    let inner = |q: usize| match f {
        0 => (q, 1),
        1 => (m - 1, q),
        2 => (m - q, m - 1),
        _ => (1, m - q),
    };
    let total = crate::geom::perimeter(poly);
    let (_, s0) = border::project_on_polygon(poly, sec[0]);
    let rel = |p: Point2| (border::project_on_polygon(poly, p).1 - s0).rem_euclid(total);
    let end = rel(sec[m]);
    let mut out = sec.to_vec();
    let (first, stop) = (1 + corner[0] as usize, m - corner[1] as usize);
    let mut last = if corner[0] { rel(sec[1]) } else { 0.0 };
    let end = if corner[1] { rel(sec[m - 1]) } else { end };
    if first >= stop {
        return None;
    }
    for (q, o) in out.iter_mut().enumerate().take(stop).skip(first) {
        let (i, j) = inner(q);
        if !grid.valid[j * grid.nx + i] {
            return None;
        }
        let p = grid.fiber(i, j)[s];
        let (hit, _) = border::project_on_polygon(poly, Point2::new(p.x, p.y));
        let at = rel(hit);
        if at <= last || at >= end {
            return None;
        }
        last = at;
        *o = hit;
    }
    Some(out)
}

/// End point of a surface face at corner `c` and sample level `s`: where the corner is a
/// T-junction (the other face there is an interior face between subdomains) the interior
/// face's streamline, continued in the direction of its last two nodes, meets the surface —
/// so the face between subdomains reaches the surface in its own direction and the quads at
/// the junction do not fold; otherwise (or if those streamlines are invalid) the border's
/// corner point.
fn end_point(b: &Border, grid: &FiberGrid, poly: &[Point2], c: (usize, usize), s: usize) -> Point2 {
    let m = b.n - 1;
    let fallback = {
        let p = b.node_at_sample(c.0, c.1, s);
        Point2::new(p.x, p.y)
    };
    let face_i = if c.0 == 0 { 0 } else { 1 }; // the face with i fixed at this corner
    let face_j = if c.1 == 0 { 2 } else { 3 }; // the face with j fixed
    // Step towards the interior along the interior face.
    let (si, sj) = (if c.0 == 0 { 1 } else { -1 }, if c.1 == 0 { 1 } else { -1 });
    let step: (isize, isize) = match (b.surface[face_i], b.surface[face_j]) {
        (false, true) => (0, sj),
        (true, false) => (si, 0),
        (true, true) => (si, sj),
        _ => return fallback,
    };
    let at =
        |q: isize| ((c.0 as isize + q * step.0) as usize, (c.1 as isize + q * step.1) as usize);
    let (n1, n2) = (at(1), at(2));
    if m < 2 || !grid.valid[n1.1 * grid.nx + n1.0] || !grid.valid[n2.1 * grid.nx + n2.0] {
        return fallback;
    }
    let (p1, p2) = (grid.fiber(n1.0, n1.1)[s], grid.fiber(n2.0, n2.1)[s]);
    let (p1, p2) = (Point2::new(p1.x, p1.y), Point2::new(p2.x, p2.y));
    if !crate::geom::point_in_polygon(p1, poly) {
        return fallback;
    }
    ray_exit(poly, p1, p1 - p2).unwrap_or(fallback)
}

/// The first point where the ray from `p` (inside `poly`) in direction `d` leaves the polygon.
fn ray_exit(poly: &[Point2], p: Point2, d: crate::geom::Vector2) -> Option<Point2> {
    let cross = |a: crate::geom::Vector2, b: crate::geom::Vector2| a.x * b.y - a.y * b.x;
    let mut best: Option<f64> = None;
    for e in 0..poly.len() {
        let (u, v) = (poly[e], poly[(e + 1) % poly.len()]);
        let w = v - u;
        let den = cross(d, w);
        if den.abs() < 1e-300 {
            continue;
        }
        let t = cross(u - p, w) / den;
        let r = cross(u - p, d) / den;
        if t > 0.0 && (0.0..=1.0).contains(&r) && best.is_none_or(|b| t < b) {
            best = Some(t);
        }
    }
    best.map(|t| p + d * t)
}

/// Repairs #2 (corners from the border) and #3 (runs of invalid streamlines along the faces
/// and centre lines, interpolated between the valid ends by index distance); #4 (the key-fiber
/// repair over the whole grid) at the last level. Returns the counts of #2, #3, #4.
fn repair(b: &Border, grid: &mut FiberGrid, final_level: bool) -> [usize; 3] {
    let n = grid.nx;
    let (m, h) = (n - 1, (n - 1) / 2);
    let ns = grid.n_points;
    let mut counts = [0; 3];
    for (i, j) in [(0, 0), (m, 0), (0, m), (m, m)] {
        if !grid.valid[j * n + i] {
            let f: Vec<Point3> = (0..ns).map(|s| b.node_at_sample(i, j, s)).collect();
            grid.set(i, j, &f);
            counts[0] += 1;
        }
    }
    let mut line = |grid: &mut FiberGrid, nodes: Vec<(usize, usize)>| {
        let valid: Vec<usize> =
            (0..nodes.len()).filter(|&q| grid.valid[nodes[q].1 * n + nodes[q].0]).collect();
        for w in valid.windows(2) {
            let (a, e) = (w[0], w[1]);
            for q in a + 1..e {
                let t = (q - a) as f64 / (e - a) as f64;
                let (pa, pe) = (
                    grid.fiber(nodes[a].0, nodes[a].1).to_vec(),
                    grid.fiber(nodes[e].0, nodes[e].1).to_vec(),
                );
                let f: Vec<Point3> = pa
                    .iter()
                    .zip(&pe)
                    .map(|(p, r)| {
                        let mut x = Point3::from(p.coords * (1.0 - t) + r.coords * t);
                        x.z = p.z;
                        x
                    })
                    .collect();
                grid.set(nodes[q].0, nodes[q].1, &f);
                counts[1] += 1;
            }
        }
    };
    for c in [0, m] {
        line(grid, (0..n).map(|j| (c, j)).collect());
        line(grid, (0..n).map(|i| (i, c)).collect());
    }
    line(grid, (0..n).map(|j| (h, j)).collect());
    line(grid, (0..n).map(|i| (i, h)).collect());
    if final_level {
        let before = grid.valid_count();
        fibers::repair(grid);
        counts[2] = grid.valid_count() - before;
    }
    counts
}

/// Fibers of `nodes` as a message: per node a validity flag and its points.
fn pack(grid: &FiberGrid, nodes: &[(usize, usize)], levels: std::ops::Range<usize>) -> Vec<u8> {
    let mut v = Vec::new();
    for &(i, j) in nodes {
        v.push(if grid.valid[j * grid.nx + i] { 1.0 } else { 0.0 });
        for p in &grid.fiber(i, j)[levels.clone()] {
            v.extend([p.x, p.y, p.z]);
        }
    }
    f64s_to_bytes(&v)
}

/// The inverse of [`pack`]: per node `Some(points)` if valid.
fn unpack(bytes: &[u8], count: usize, levels: usize) -> Result<Vec<Option<Vec<Point3>>>, String> {
    let v = bytes_to_f64s(bytes);
    let per = 1 + 3 * levels;
    if v.len() != count * per {
        return Err(format!("malformed streamline message: {} values for {count} fibers", v.len()));
    }
    Ok(v.chunks_exact(per)
        .map(|c| {
            (c[0] == 1.0)
                .then(|| c[1..].chunks_exact(3).map(|p| Point3::new(p[0], p[1], p[2])).collect())
        })
        .collect())
}

/// Repair #1 (reference §2.8-1, `communicateEdgeStreamlines`): streamlines on a face between
/// two ranks are traced by both; the lower rank's copy (after its repairs) replaces the upper
/// one's, so both children meshes share the same border nodes; in x, then in y (which also
/// settles the nodes shared by four subdomains). Only the ranks of one pipeline stage call it.
fn exchange_faces(comm: &dyn Comm, place: Place, grid: &mut FiberGrid) -> Result<usize, String> {
    let n = grid.nx;
    let ns = grid.n_points;
    let mut replaced = 0;
    for axis in 0..2 {
        let (c, tag) =
            if axis == 0 { (place.x, tags::LATERAL_X) } else { (place.y, tags::LATERAL_Y) };
        let node = |q: usize, at: usize| if axis == 0 { (at, q) } else { (q, at) };
        let neighbour = |d: isize| {
            let mut p = [place.x as isize, place.y as isize];
            p[axis] += d;
            place.rank_of(p[0] as usize, p[1] as usize, place.z)
        };
        let mut outgoing = Vec::new();
        if c + 1 < place.r {
            let nodes: Vec<_> = (0..n).map(|q| node(q, n - 1)).collect();
            outgoing.push((neighbour(1), pack(grid, &nodes, 0..ns)));
        }
        let from: Vec<usize> = if c > 0 { vec![neighbour(-1)] } else { Vec::new() };
        if outgoing.is_empty() && from.is_empty() {
            continue;
        }
        let got = comm.exchange(tag, &outgoing, &from);
        if let Some(bytes) = got.first() {
            for (q, f) in unpack(bytes, n, ns)?.into_iter().enumerate() {
                if let Some(f) = f {
                    let (i, j) = node(q, 0);
                    if !grid.valid[j * n + i] {
                        replaced += 1;
                    }
                    grid.set(i, j, &f);
                }
            }
        }
    }
    Ok(replaced)
}

fn field<'a>(ctx: &Context, p: &'a Potential) -> Result<Box<dyn GradientField + 'a>, String> {
    let order = match p.element {
        Element::Q1 => Order::Q1,
        Element::Q2 => Order::Q2,
    };
    Ok(match ctx.spec.gradient {
        GradientSource::Solution => Box::new(
            SolutionGradient::new(&p.mesh, order, p.values.clone()).map_err(|e| e.to_string())?,
        ),
        GradientSource::Field => Box::new(
            NodalGradientField::new(&p.mesh, order, laplace::nodal_gradient(p))
                .map_err(|e| e.to_string())?,
        ),
    })
}

/// Traces, samples, fills and repairs the subdomain's grid (steps 05–10) in pipeline stages:
/// with one z rank both directions from the middle level; otherwise rank z = R/2 upwards from
/// its bottom and z = R/2 − 1 downwards from its top first, then each further rank from the
/// end points of the previous one. Collective on `comm` (every rank calls it).
pub fn trace_level(
    ctx: &Context,
    comm: &dyn Comm,
    progress: &dyn Progress,
    place: Place,
    b: &Border,
    sub: &HexMesh,
    local: &Local,
    final_level: bool,
) -> Result<(FiberGrid, Counts), JobError> {
    let lv = Some(place.level);
    let n = b.n;
    let nz = b.z.len();
    let zs = sample_heights(b);
    let ns = zs.len();
    let (zb, zt) = (zs[0], zs[ns - 1]);
    let mut grid = FiberGrid::new(n, n, ns);
    let mut counts = Counts::default();
    let half = place.r / 2;
    let (stages, my_stage, seed_level, up) = if place.r == 1 {
        (1, 0, (nz - 1) / 2, true)
    } else if place.z >= half {
        (half, place.z - half, 0, true)
    } else {
        (half, half - 1 - place.z, nz - 1, false)
    };
    let mut received: Option<Vec<Option<Vec<Point3>>>> = None;
    // The last level's seeds: the seed slices of all subdomains smoothed as one grid.
    if final_level {
        let seed_z = if place.r == 1 { 0 } else { half };
        let own = (place.z == seed_z).then(|| sub.slice(seed_level));
        let z = sub.node(0, 0, seed_level).z;
        let seeds = smoothed_seeds(ctx, comm, place, n, own.as_deref(), z);
        if let Some(s) = seeds {
            received = Some(
                s.into_iter()
                    .zip(all_nodes_of(n))
                    .map(|(p, (i, j))| {
                        Some(vec![Point3::new(p.x, p.y, sub.node(i, j, seed_level).z)])
                    })
                    .collect(),
            );
        }
    }
    let all_nodes: Vec<(usize, usize)> = (0..n).flat_map(|j| (0..n).map(move |i| (i, j))).collect();
    for stage in 0..stages {
        let work = if stage == my_stage {
            super::guarded(|| {
                trace_stage(
                    ctx,
                    place,
                    b,
                    sub,
                    local,
                    final_level,
                    &zs,
                    seed_level,
                    received.take(),
                    &mut grid,
                    &mut counts,
                )
            })
        } else {
            Ok(())
        };
        checkpoint(comm, progress, lv, "trace", work)?;
        if comm.rank() == 0 {
            // One unit more than the pipeline's stages: the level's count of valid
            // streamlines of all traced closes the stage (`level::run_level`).
            progress.report(Stage::Trace, stage + 1, stages + 1);
        }
        let lateral = if stage == my_stage {
            exchange_faces(comm, place, &mut grid).map(|r| counts.repaired[0] += r as f64)
        } else {
            Ok(())
        };
        checkpoint(comm, progress, lv, "exchange faces", lateral)?;
        if stages == 1 {
            break;
        }
        // Pipeline: the end points go to the next rank in tracing direction.
        let mut outgoing = Vec::new();
        let mut from = Vec::new();
        if stage == my_stage {
            let next = if up {
                (place.z + 1 < place.r).then(|| place.z + 1)
            } else {
                place.z.checked_sub(1)
            };
            if let Some(z) = next {
                let s = if up { ns - 1 } else { 0 };
                outgoing
                    .push((place.rank_of(place.x, place.y, z), pack(&grid, &all_nodes, s..s + 1)));
            }
        }
        if stage + 1 == my_stage {
            let prev = if up { place.z - 1 } else { place.z + 1 };
            from.push(place.rank_of(place.x, place.y, prev));
        }
        let mut got = Ok(());
        if !(outgoing.is_empty() && from.is_empty()) {
            let msgs = comm.exchange(tags::SEEDS, &outgoing, &from);
            if let Some(bytes) = msgs.first() {
                match unpack(bytes, n * n, 1) {
                    Ok(v) => {
                        received = Some(v.into_iter().map(|f| f.map(|p| p.to_vec())).collect())
                    }
                    Err(e) => got = Err(e),
                }
            }
        }
        checkpoint(comm, progress, lv, "pipeline", got)?;
    }
    let _ = (zb, zt);
    Ok((grid, counts))
}

fn all_nodes_of(n: usize) -> Vec<(usize, usize)> {
    (0..n).flat_map(|j| (0..n).map(move |i| (i, j))).collect()
}

/// Tunables of the last level's global seed smoothing ([`smoothed_seeds`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SeedParams {
    /// Sweeps (each an interior Gauss–Seidel sweep and a boundary sliding pass). Default 500
    /// (the interior settles within that on the biceps, ℓ = 1).
    pub sweeps: usize,
    /// Fraction of the way to its target a boundary node moves per pass. Default 0.5.
    pub blend: f64,
    /// Weight of orthogonality in a boundary node's target: its target along the
    /// cross-section is (1 − w)·(the arc midpoint of its ring neighbours) + w·(the foot of its
    /// inner neighbour). Default 0.0125, measured on the biceps (ℓ = 1, m = 0, 15 × 15 length /
    /// angle variance): 0 → 0.0126 / 0.126 (equal spacing only), 0.01 → 0.0125 / 0.117,
    /// 0.015 → 0.0129 / 0.113, 0.02 → 0.0134 / 0.109, 0.05 → 0.020 / 0.090, 1 → 0.127 /
    /// 0.051 (a free-sliding boundary: right angles, but the spacing goes conformal); the
    /// 31 × 31 length variance (ℓ = 1, m = 1) rises above 0.0214 from w ≈ 0.015 on.
    pub orthogonality: f64,
}

impl Default for SeedParams {
    fn default() -> Self {
        SeedParams { sweeps: 500, blend: 0.5, orthogonality: 0.0125 }
    }
}

/// The seeds of the last level [seed 1.5.4, line 3.9]: the subdomains' meshes at the seed
/// height `own_z` (the slice at the vertical centre, shared by the two middle z ranks) form
/// one structured grid of R·(n − 1) + 1 nodes per direction; its interior nodes — those on the
/// faces between subdomains included — are smoothed as one grid (the seed's Laplacian
/// smoothing, 1.5.2: each node to the weighted centre of its eight neighbours, a move kept only
/// if its four quads stay strictly convex). Each subdomain was smoothed with its own border
/// fixed, so without this the grid kinks at every face between subdomains (measured on the
/// biceps, ℓ = 1: the x-edges of the 15 × 15 grid at the seed height 0.74–1.58 of their mean).
///
/// The surface nodes (not traced; the last level's surface fibers come from
/// `fill_surface`) only shape the interior: they start equidistant in arc length between the
/// four grid corners on the cross-section at the seed height and slide along it with the
/// smoothing ([`slide_boundary`], [`SeedParams`]), so the column next to the surface is spaced
/// like its neighbours instead of inheriting the subdomains' unequal ring sections (biceps,
/// ℓ = 1: 15 × 15 length / angle variance 0.0138 / 0.124 with them fixed). Every rank computes
/// the same smoothing from the gathered slices and returns its own n × n block (x fastest);
/// `own` is this rank's seed slice if it holds one. Collective on `comm`.
fn smoothed_seeds(
    ctx: &Context,
    comm: &dyn Comm,
    place: Place,
    n: usize,
    own: Option<&[Point2]>,
    own_z: f64,
) -> Option<Vec<Point2>> {
    let mut flat: Vec<f64> =
        own.map(|s| s.iter().flat_map(|p| [p.x, p.y]).collect()).unwrap_or_default();
    if own.is_some() {
        flat.push(own_z);
    }
    let all = comm.all_gather(&f64s_to_bytes(&flat));
    let r = place.r;
    let g = r * (n - 1) + 1;
    let mut grid = vec![Point2::origin(); g * g];
    let mut filled = vec![false; g * g];
    let mut z = None;
    for (q, bytes) in all.iter().enumerate() {
        let v = bytes_to_f64s(bytes);
        if v.len() != 2 * n * n + 1 {
            continue;
        }
        z = Some(v[2 * n * n]);
        let pq = Place::new(place.level, q);
        for j in 0..n {
            for i in 0..n {
                let k = (pq.y * (n - 1) + j) * g + pq.x * (n - 1) + i;
                grid[k] = Point2::new(v[2 * (j * n + i)], v[2 * (j * n + i) + 1]);
                filled[k] = true;
            }
        }
    }
    if filled.iter().any(|f| !f) {
        return None;
    }
    // Without a cross-section (it was found at every level before) the surface nodes stay.
    let poly = z.and_then(|z| ctx.section(z).ok());
    smooth_seed_grid(&mut grid, g, poly.as_deref(), &SeedParams::default());
    let half = r / 2;
    let seed_ranks = if r == 1 { 0..=0 } else { half - 1..=half };
    seed_ranks.contains(&place.z).then(|| {
        all_nodes_of(n)
            .into_iter()
            .map(|(i, j)| grid[(place.y * (n - 1) + j) * g + place.x * (n - 1) + i])
            .collect()
    })
}

/// [`smoothed_seeds`]' smoothing of the g × g grid `s`: with a cross-section `poly`, the
/// boundary first equidistant between the grid corners ([`equidistant_sides`]), then
/// `p.sweeps` times one interior sweep of [`smooth_grid`] and one pass of [`slide_boundary`];
/// without one, [`smooth_grid`] with the boundary fixed.
pub fn smooth_seed_grid(s: &mut [Point2], g: usize, poly: Option<&[Point2]>, p: &SeedParams) {
    let Some(poly) = poly.filter(|_| g >= 3) else {
        smooth_grid(s, g, p.sweeps);
        return;
    };
    let ring = crate::fibers::fold::Ring::new(poly);
    equidistant_sides(s, g, &ring);
    for _ in 0..p.sweeps {
        smooth_grid(s, g, 1);
        slide_boundary(s, g, &ring, p);
    }
}

/// The boundary nodes of the g × g grid `s` moved onto the cross-section `ring`, each side
/// equidistant in arc length between its two grid corners (which stay where their nearest
/// section points are). The grid runs counter-clockwise like the section.
fn equidistant_sides(s: &mut [Point2], g: usize, ring: &crate::fibers::fold::Ring) {
    let total = ring.perimeter();
    let m = g - 1;
    let corners = [(0, 0), (m, 0), (m, m), (0, m)];
    let mut at: Vec<f64> = corners.iter().map(|&(i, j)| ring.position(s[j * g + i])).collect();
    for c in 1..4 {
        while at[c] < at[c - 1] {
            at[c] += total;
        }
    }
    for c in 0..4 {
        let (a, e) = (at[c], if c == 3 { at[0] + total } else { at[c + 1] });
        for q in 0..m {
            let (i, j) = border::ring_node(g, c * m + q);
            s[j * g + i] = ring.at(a + (e - a) * q as f64 / m as f64);
        }
    }
}

/// One sliding pass over the boundary nodes of the g × g grid `s` on the cross-section
/// `ring` (grid corners stay): each moves along the section `p.blend` of the way to its
/// target, a mix of the arc midpoint of its two ring neighbours (equal spacing) and the foot
/// of its inner neighbour, the node one step into the grid (orthogonal grid lines), weighted
/// by `p.orthogonality`; it stays strictly between its ring neighbours (a tenth of their
/// distance away from each), so the boundary keeps its order.
fn slide_boundary(s: &mut [Point2], g: usize, ring: &crate::fibers::fold::Ring, p: &SeedParams) {
    let total = ring.perimeter();
    let m = g - 1;
    let len = 4 * m;
    let node = |b: usize| {
        let (i, j) = border::ring_node(g, b % len);
        j * g + i
    };
    let inward = |b: usize| {
        let (i, j) = border::ring_node(g, b);
        let (i, j) = match b / m {
            0 => (i, j + 1),
            1 => (i - 1, j),
            2 => (i, j - 1),
            _ => (i + 1, j),
        };
        j * g + i
    };
    for b in (0..len).filter(|b| b % m != 0) {
        // Arc positions relative to the previous ring node, counter-clockwise.
        let base = ring.position(s[node(b + len - 1)]);
        let rel = |q: Point2| (ring.position(q) - base).rem_euclid(total);
        let (here, next) = (rel(s[node(b)]), rel(s[node(b + 1)]));
        if !(here > 0.0 && here < next) {
            continue;
        }
        let mut foot = rel(s[inward(b)]);
        if foot > 0.5 * (next + total) {
            foot -= total; // just behind the previous node
        }
        let w = p.orthogonality;
        let target = w * foot + (1.0 - w) * 0.5 * next;
        let t = (here + p.blend * (target - here)).clamp(0.1 * next, 0.9 * next);
        s[node(b)] = ring.at(base + t);
    }
}

/// Whether quad (qi, qj) of a g × g grid turns strictly with orientation `sign` at every corner.
fn quad_convex(s: &[Point2], g: usize, qi: usize, qj: usize, sign: f64) -> bool {
    let q = [s[qj * g + qi], s[qj * g + qi + 1], s[(qj + 1) * g + qi + 1], s[(qj + 1) * g + qi]];
    (0..4).all(|c| {
        let (a, b) = (q[(c + 3) % 4] - q[c], q[(c + 1) % 4] - q[c]);
        sign * (b.x * a.y - b.y * a.x) > 0.0
    })
}

/// Gauss–Seidel Laplacian smoothing of the interior nodes of a g × g grid (weights 2 for the
/// edge neighbours, 1 for the diagonal ones), a move kept only where the node's quads stay
/// strictly convex (or were not convex before), until the largest move falls below 1e-6 of
/// the mean edge or after `sweeps` sweeps.
pub fn smooth_grid(s: &mut [Point2], g: usize, sweeps: usize) {
    if g < 3 {
        return;
    }
    let sign = if crate::fibers::fold::orientation(s, g, g) < 0.0 { -1.0 } else { 1.0 };
    let h = (0..g - 1).map(|i| (s[i + 1] - s[i]).norm()).sum::<f64>() / (g - 1) as f64;
    let quads = |i: usize, j: usize| [(i - 1, j - 1), (i, j - 1), (i - 1, j), (i, j)];
    for _ in 0..sweeps {
        let mut largest = 0.0f64;
        for j in 1..g - 1 {
            for i in 1..g - 1 {
                let at = |a: usize, b: usize| s[b * g + a].coords;
                let c = (at(i - 1, j) + at(i + 1, j) + at(i, j - 1) + at(i, j + 1)) * 2.0
                    + at(i - 1, j - 1)
                    + at(i + 1, j - 1)
                    + at(i - 1, j + 1)
                    + at(i + 1, j + 1);
                let new = Point2::from(c / 12.0);
                let old = s[j * g + i];
                let was: Vec<bool> =
                    quads(i, j).iter().map(|&(a, b)| quad_convex(s, g, a, b, sign)).collect();
                s[j * g + i] = new;
                let ok = quads(i, j)
                    .iter()
                    .zip(&was)
                    .all(|(&(a, b), &w)| !w || quad_convex(s, g, a, b, sign));
                if ok {
                    largest = largest.max((new - old).norm());
                } else {
                    s[j * g + i] = old;
                }
            }
        }
        if largest <= 1e-6 * h {
            break;
        }
    }
}

/// One rank's work in its pipeline stage.
fn trace_stage(
    ctx: &Context,
    place: Place,
    b: &Border,
    sub: &HexMesh,
    local: &Local,
    final_level: bool,
    zs: &[f64],
    seed_level: usize,
    received: Option<Vec<Option<Vec<Point3>>>>,
    grid: &mut FiberGrid,
    counts: &mut Counts,
) -> Result<(), String> {
    ctx.injected(place.rank, place.level, "trace")?;
    let n = b.n;
    let ns = zs.len();
    let (zb, zt) = (zs[0], zs[ns - 1]);
    let nodes: Vec<(usize, usize)> = (0..n)
        .flat_map(|j| (0..n).map(move |i| (i, j)))
        .filter(|&(i, j)| is_seed(n, i, j, final_level) && !on_surface(b, i, j))
        .collect();
    let m = n - 1;
    let start_corners = [(0, 0), (m, 0), (m, m), (0, m)].map(|(i, j)| {
        let p = received.as_ref().and_then(|r| r[j * n + i].as_ref()).and_then(|f| f.first());
        p.map(|p| Point2::new(p.x, p.y))
    });
    let seeds: Vec<Point3> = nodes
        .iter()
        .map(|&(i, j)| {
            received
                .as_ref()
                .and_then(|r| r[j * n + i].as_ref().map(|p| p[0]))
                .unwrap_or_else(|| sub.node(i, j, seed_level))
        })
        .collect();
    if !seeds.is_empty() {
        let f = field(ctx, &local.potential)?;
        let params = TraceParams {
            integrator: match ctx.spec.integrator {
                Integrator::Euler => trace::Integrator::Euler,
                Integrator::Rk4 => trace::Integrator::Rk4,
                Integrator::Rk45 => trace::Integrator::Rk45,
                Integrator::Hybrid => trace::Integrator::Hybrid,
            },
            adaptive: trace::AdaptiveParams::for_element_length(ctx.spec.element_length),
            step: ctx.spec.step,
            max_steps: ctx.spec.max_steps,
            planes: Some(EndPlanes { z_bottom: zb, z_top: zt }),
            threads: 1,
            // Subdomain meshes have very short edges at their corners (a 180° boundary angle
            // in a grid corner); the step need not resolve them (the original never checks).
            allow_large_step: true,
            ..TraceParams::default()
        };
        let lines = trace::trace(f.as_ref(), &seeds, &params).map_err(|e| e.to_string())?;
        counts.traced += seeds.len() as f64;
        counts.global_searches += lines.stats.global_searches as f64;
        let sp = SampleParams::default();
        for (&(i, j), line) in nodes.iter().zip(&lines.lines) {
            match fibers::sample_equidistant_z(&line.points, zb, zt, ns, &sp) {
                Some(f) => {
                    grid.set(i, j, &f);
                    counts.reached += 1.0;
                }
                None => counts.invalid += 1.0,
            }
        }
    }
    fill_surface(ctx, b, grid, zs, final_level, 2 * seed_level, start_corners)?;
    let r = repair(b, grid, final_level);
    counts.repaired[1] += r[0] as f64;
    counts.repaired[2] += r[1] as f64;
    counts.repaired[3] += r[2] as f64;
    if final_level {
        let bad = grid.valid.iter().filter(|v| !**v).count();
        counts.unrepaired += bad as f64;
        if bad > 0 {
            return Err(format!("{bad} of {} key fibers stayed invalid after repair", n * n));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// With a cross-section, the seed smoothing puts the boundary nodes on it in order
    /// between the fixed grid corners, evens out boundary nodes crowded on one side, and
    /// folds no quad.
    #[test]
    fn seed_smoothing_slides_the_boundary_along_the_section() {
        let g = 9;
        let m = g - 1;
        let circle: Vec<Point2> = (0..400)
            .map(|k| {
                let a = std::f64::consts::TAU * k as f64 / 400.0;
                Point2::new(a.cos(), a.sin())
            })
            .collect();
        // A square grid whose boundary nodes crowd towards the corners (squared spacing).
        let grade = |t: f64| 0.5 - 0.5 * (std::f64::consts::PI * t).cos();
        let mut s: Vec<Point2> = (0..g * g)
            .map(|k| {
                let (u, v) = (grade((k % g) as f64 / m as f64), grade((k / g) as f64 / m as f64));
                Point2::new(1.4 * u - 0.7, 1.4 * v - 0.7)
            })
            .collect();
        let corners: Vec<Point2> = [0, m, g * g - 1, m * g].iter().map(|&k| s[k]).collect();
        smooth_seed_grid(&mut s, g, Some(&circle), &SeedParams::default());
        let ring = crate::fibers::fold::Ring::new(&circle);
        let arcs: Vec<f64> = (0..4 * m)
            .map(|b| {
                let (i, j) = border::ring_node(g, b);
                let p = s[j * g + i];
                assert!((p.coords.norm() - 1.0).abs() < 1e-3, "{b}: {p:?} off the circle");
                ring.position(p)
            })
            .collect();
        for (c, &k) in [0, m, g * g - 1, m * g].iter().enumerate() {
            assert!((s[k] - ring.at(ring.position(corners[c]))).norm() < 1e-9, "corner {c} moved");
        }
        // Boundary spacing: in order and nearly even (the grid corners sit at 45°, so even
        // spacing is 2π/32).
        let gaps: Vec<f64> = (0..4 * m)
            .map(|b| (arcs[(b + 1) % (4 * m)] - arcs[b]).rem_euclid(ring.perimeter()))
            .collect();
        let h = ring.perimeter() / (4 * m) as f64;
        for (b, gap) in gaps.iter().enumerate() {
            assert!((gap / h - 1.0).abs() < 0.1, "gap {b}: {gap} against {h}");
        }
        let q = crate::fibers::fold::check_level(
            &s,
            g,
            g,
            &crate::fibers::fold::FoldParams::default(),
            None,
        );
        assert!(q.is_valid(), "{q:?}");
    }

    /// The global seed smoothing keeps the boundary, evens out a graded interior and never
    /// folds a quad.
    #[test]
    fn seed_smoothing_evens_a_graded_grid() {
        let g = 9;
        let grade = |t: f64| t * t; // nodes crowd towards 0
        let mut s: Vec<Point2> = (0..g * g)
            .map(|k| {
                let (i, j) = (k % g, k / g);
                let (u, v) = (i as f64 / 8.0, j as f64 / 8.0);
                let inner = i > 0 && j > 0 && i + 1 < g && j + 1 < g;
                if inner { Point2::new(grade(u), grade(v)) } else { Point2::new(u, v) }
            })
            .collect();
        let boundary: Vec<Point2> = s.clone();
        smooth_grid(&mut s, g, 500);
        for k in 0..g * g {
            let (i, j) = (k % g, k / g);
            if i == 0 || j == 0 || i + 1 == g || j + 1 == g {
                assert_eq!(s[k], boundary[k]);
            } else {
                // The uniform grid is the fixed point of the smoothing.
                let want = Point2::new(i as f64 / 8.0, j as f64 / 8.0);
                assert!((s[k] - want).norm() < 1e-4, "{k}: {:?}", s[k]);
            }
        }
        let q = crate::fibers::fold::check_level(
            &s,
            g,
            g,
            &crate::fibers::fold::FoldParams::default(),
            None,
        );
        assert!(q.is_valid());
    }
}
