//! The last level's output (reference §2.9–2.12): m fine fibers per subdomain, resampling to
//! the fiber element length, and a parallel write of both files — rank 0 creates each file
//! under a temporary name with its final length and header, every rank writes its own fibers
//! at the offsets of their structured indices (positional writes, `FileExt::write_all_at`),
//! rank 0 renames the files when all ranks are done — then (rank 0) the optional corner
//! stretch, the quality of both files read back, and `quality.json`.

use super::border::Border;
use super::{Context, LevelReport, Place, checkpoint};
use crate::comm::{Comm, ReduceOp};
use crate::fiber_pipeline as pipeline;
use crate::fibers::{self, FiberGrid};
use crate::geom::Point3;
use crate::job::JobError;
use crate::output;
use crate::progress::{Progress, Stage};
use myomesh_proto::fibers::{FiberFile, FiberHeader};
use myomesh_proto::quality::{EvenSpacingReport, FiberReport, ParallelLevelReport};
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// What the report needs besides the files.
#[derive(Debug)]
pub struct Finish {
    pub reports: Vec<LevelReport>,
    pub warnings: Vec<String>,
    pub t_surface: f64,
    pub start: Instant,
    pub timestamp: Option<i64>,
    pub vtk: bool,
}

/// Global fiber counts of the two files and the fibers this rank writes.
struct Layout {
    /// Fibers per direction with the boundary layer.
    n: usize,
    /// Fibers per direction of one subdomain (after fine fibers).
    nf: usize,
    /// Points per written fiber.
    n_out: usize,
    /// Output points [q0, q1) this rank writes.
    q: [usize; 2],
}

fn layout(ctx: &Context, place: Place, nf: usize, ns: usize) -> Layout {
    let [zb, zt] = ctx.spec.z_range;
    let n_out = fibers::points_for_element_length(zb, zt, ctx.spec.element_length);
    let raw = place.r * (ns - 1);
    // Output point q lies at raw index position u = q·raw/(n_out − 1); rank z owns
    // u ∈ [z·(ns − 1), (z + 1)·(ns − 1)) (the top rank also the end).
    let owner = |q: usize| ((q * raw) / ((n_out - 1) * (ns - 1))).min(place.r - 1);
    let q0 = (0..n_out).find(|&q| owner(q) == place.z).unwrap_or(n_out);
    let q1 = (q0..n_out).find(|&q| owner(q) != place.z).unwrap_or(n_out);
    Layout { n: place.r * (nf - 1) + 1, nf, n_out, q: [q0, q1] }
}

/// Output point q of local fiber `f` (ns points over this rank's slab), by linear
/// interpolation in index space (the points are equidistant in z), z exact.
fn resampled(f: &[Point3], q: usize, place: Place, n_out: usize, z: [f64; 2]) -> Point3 {
    let ns = f.len();
    let raw = (place.r * (ns - 1)) as f64;
    let u = q as f64 * raw / (n_out - 1) as f64 - (place.z * (ns - 1)) as f64;
    let p = (u.floor().max(0.0) as usize).min(ns - 2);
    let a = u - p as f64;
    let mut x = Point3::from(f[p].coords * (1.0 - a) + f[p + 1].coords * a);
    x.z = if q + 1 == n_out { z[1] } else { z[0] + (z[1] - z[0]) * q as f64 / (n_out - 1) as f64 };
    x
}

fn temp_name(name: &str) -> String {
    format!(".{name}.partial")
}

/// Writes both files from every rank; rank 0 then finishes them and writes `quality.json`.
/// Collective on `comm`. Rank 0 returns the files written, the others an empty list.
#[allow(clippy::too_many_arguments)]
pub fn write_all(
    ctx: &Context,
    comm: &dyn Comm,
    progress: &dyn Progress,
    place: Place,
    grid: &FiberGrid,
    _border: &Border,
    out: &Path,
    finish: Finish,
) -> Result<Vec<PathBuf>, JobError> {
    let lv = Some(place.level);
    let t_write = Instant::now();
    let root = comm.rank() == 0;
    let fine = fibers::fine_fibers(grid, ctx.spec.fine);
    let lay = layout(ctx, place, fine.nx, fine.n_points);
    let (with_name, without_name) = fibers::file_names("", lay.n);
    let ts = output::timestamp(finish.timestamp);
    let headers = [
        FiberHeader::version2(lay.n, lay.n, lay.n_out, ts),
        FiberHeader::version2(lay.n - 2, lay.n - 2, lay.n_out, ts),
    ];
    let temps = [out.join(temp_name(&with_name)), out.join(temp_name(&without_name))];
    if root {
        progress.report(Stage::Output, 0, 3);
    }
    // Rank 0 creates both files with their final length (zeros: the format's invalid fibers).
    let created = if root {
        (|| -> Result<(), String> {
            std::fs::create_dir_all(out)
                .map_err(|e| format!("cannot create {}: {e}", out.display()))?;
            for (path, h) in temps.iter().zip(&headers) {
                let f = std::fs::File::create(path)
                    .map_err(|e| format!("cannot create {}: {e}", path.display()))?;
                let len = h.layout().map_err(|e| e.to_string())?.file_len();
                f.set_len(len).map_err(|e| format!("cannot size {}: {e}", path.display()))?;
                f.write_all_at(&h.to_bytes(), 0)
                    .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
            }
            Ok(())
        })()
    } else {
        Ok(())
    };
    checkpoint(comm, progress, lv, "create files", created)?;

    // Every rank writes its fibers: lateral columns [x·(nf − 1), …) without the shared last
    // one (except the last rank), output points of its own slab.
    let written = super::guarded(|| -> Result<usize, String> {
        ctx.injected(place.rank, place.level, "write")?;
        let files: Vec<std::fs::File> = temps
            .iter()
            .map(|p| {
                std::fs::OpenOptions::new()
                    .write(true)
                    .open(p)
                    .map_err(|e| format!("cannot open {}: {e}", p.display()))
            })
            .collect::<Result<_, _>>()?;
        let layouts: Vec<_> =
            headers.iter().map(|h| h.layout().expect("checked by rank 0")).collect();
        let z = [ctx.spec.z_range[0], ctx.spec.z_range[1]];
        let owned = |c: usize| if c + 1 == place.r { lay.nf } else { lay.nf - 1 };
        let mut invalid = 0;
        let mut buf = Vec::new();
        for j in 0..owned(place.y) {
            for i in 0..owned(place.x) {
                let (gi, gj) = (place.x * (lay.nf - 1) + i, place.y * (lay.nf - 1) + j);
                if !fine.valid[j * fine.nx + i] {
                    invalid += 1;
                    continue;
                }
                let f = fine.fiber(i, j);
                buf.clear();
                for q in lay.q[0]..lay.q[1] {
                    let p = resampled(f, q, place, lay.n_out, z);
                    for c in [p.x, p.y, p.z] {
                        buf.extend_from_slice(&c.to_le_bytes());
                    }
                }
                if buf.is_empty() {
                    continue;
                }
                let at = layouts[0].point_offset(gi, gj, lay.q[0]);
                files[0]
                    .write_all_at(&buf, at)
                    .map_err(|e| format!("write {}: {e}", temps[0].display()))?;
                let inner = (1..lay.n - 1).contains(&gi) && (1..lay.n - 1).contains(&gj);
                if inner {
                    let at = layouts[1].point_offset(gi - 1, gj - 1, lay.q[0]);
                    files[1]
                        .write_all_at(&buf, at)
                        .map_err(|e| format!("write {}: {e}", temps[1].display()))?;
                }
            }
        }
        for f in &files {
            f.sync_data().map_err(|e| format!("sync: {e}"))?;
        }
        Ok(invalid)
    });
    let invalid = checkpoint(comm, progress, lv, "write", written)?;
    let mut inv = [invalid as f64];
    comm.all_reduce(&mut inv, ReduceOp::Sum);
    let t_write = t_write.elapsed().as_secs_f64();

    // Rank 0: corner stretch, rename, quality, report.
    let done = if root {
        super::guarded(|| {
            finish_files(
                ctx,
                out,
                &temps,
                [&with_name, &without_name],
                ts,
                lay.n,
                finish,
                comm.size(),
                t_write,
            )
        })
    } else {
        Ok(Vec::new())
    };
    let files = checkpoint(comm, progress, lv, "report", done)?;
    if root {
        progress.report(Stage::Output, 3, 3);
    }
    Ok(files)
}

/// Reads a written fiber file into a grid; fibers whose points are all zero are invalid.
fn read_grid(path: &Path) -> Result<FiberGrid, String> {
    let f = FiberFile::read(path).map_err(|e| format!("read back {}: {e}", path.display()))?;
    let (nx, ny, np) = (f.nx(), f.ny(), f.n_points());
    let mut g = FiberGrid::new(nx, ny, np);
    for (q, p) in f.points().iter().enumerate() {
        g.points[q] = Point3::new(p[0], p[1], p[2]);
    }
    for fi in 0..nx * ny {
        g.valid[fi] =
            g.points[fi * np..(fi + 1) * np].iter().any(|p| p.x != 0.0 || p.y != 0.0 || p.z != 0.0);
    }
    Ok(g)
}

/// The written grid finished as the serial pipeline finishes its own: interior fiber points
/// outside their level's cross-section are moved onto it ([`pipeline::contain`]), then folded
/// or degenerate quads are untangled ([`pipeline::untangle`], surface fibers sliding along the
/// cross-section). The subdomains' fibers meet at their faces, and where streamlines converge
/// near a muscle corner the last level's quads can fold. The serial pipeline's re-spacing of
/// the outer quarter is not applied: measured on the biceps (ℓ = 1) it raises the 15 × 15
/// length variance from 0.0143 to 0.0155 and the 17 × 17 angle variance from 0.178 to 0.189.
/// Returns the number of fiber points moved (0: the grid is unchanged).
fn untangle(ctx: &Context, grid: &mut FiberGrid) -> Result<usize, String> {
    let sections = (0..grid.n_points)
        .map(|k| ctx.section(grid.fiber(0, 0)[k].z))
        .collect::<Result<Vec<_>, String>>()?;
    let clamped = pipeline::contain(&sections, grid);
    Ok(clamped + pipeline::untangle(&sections, grid))
}

#[allow(clippy::too_many_arguments)]
fn finish_files(
    ctx: &Context,
    out: &Path,
    temps: &[PathBuf; 2],
    names: [&str; 2],
    ts: i32,
    n: usize,
    finish: Finish,
    ranks: usize,
    t_write: f64,
) -> Result<Vec<PathBuf>, String> {
    let mut finish = finish;
    let t = Instant::now();
    let finals = [out.join(names[0]), out.join(names[1])];
    let mut full = read_grid(&temps[0])?;
    let inner;
    if ctx.spec.corner_stretch {
        // Like the original, the stretch runs on rank 0 on the whole written grid.
        fibers::corner_stretch(&mut full, &fibers::StretchParams::default());
    }
    let mut moved = untangle(ctx, &mut full)?;
    let even = ctx.spec.even_spacing.then(|| {
        let t = Instant::now();
        let r = fibers::even::even_out(&mut full, &fibers::even::EvenParams::default());
        (r, t)
    });
    if even.as_ref().is_some_and(|(r, _)| r.moved > 0) {
        // The offsets keep every quad valid at the sampled heights; the untangling checks
        // (and, rarely, mends) all the others.
        moved += untangle(ctx, &mut full)?;
    }
    let even = even.map(|(r, t)| EvenSpacingReport {
        moved_fibers: r.moved,
        largest_offset: r.largest_offset,
        objective_before: r.before,
        objective_after: r.after,
        seconds: t.elapsed().as_secs_f64(),
    });
    if moved > 0 {
        finish.warnings.push(format!(
            "{moved} fiber points were moved into the cross-section or to untangle folded or \
             degenerate cross-section quads"
        ));
    }
    let changed = even.as_ref().is_some_and(|e| e.moved_fibers > 0);
    if ctx.spec.corner_stretch || moved > 0 || changed {
        inner = full.without_boundary();
        output::write_fibers_bin(&finals[0], &full, ts)
            .map_err(|e| format!("write {}: {e}", finals[0].display()))?;
        output::write_fibers_bin(&finals[1], &inner, ts)
            .map_err(|e| format!("write {}: {e}", finals[1].display()))?;
        for p in temps {
            let _ = std::fs::remove_file(p);
        }
    } else {
        inner = read_grid(&temps[1])?;
        for (a, b) in temps.iter().zip(&finals) {
            std::fs::rename(a, b)
                .map_err(|e| format!("rename {} → {}: {e}", a.display(), b.display()))?;
        }
    }
    let mut files = finals.to_vec();
    if finish.vtk {
        let codes = vec![(-1, -1); full.nx * full.ny];
        let p = out.join("fibers.vtp");
        output::write_fibers_vtp(&p, &full, &codes)
            .map_err(|e| format!("write {}: {e}", p.display()))?;
        files.push(p);
    }
    let quality = fibers::file_quality;
    let last = finish.reports.last().cloned().unwrap_or_default();
    let mut stage_seconds = vec![("surface".to_string(), finish.t_surface)];
    for r in &finish.reports {
        stage_seconds.extend(r.stage_seconds.iter().cloned());
    }
    stage_seconds.push(("write".to_string(), t_write));
    if let Some(e) = &even {
        stage_seconds.push(("even spacing".to_string(), e.seconds));
    }
    let min_sj = finish.reports.iter().map(|r| r.min_scaled_jacobian).fold(f64::INFINITY, f64::min);
    let sum = |f: &dyn Fn(&LevelReport) -> f64| finish.reports.iter().map(f).sum::<f64>() as usize;
    let mut report = FiberReport {
        with_boundary: quality(&full, names[0]),
        no_boundary: quality(&inner, names[1]),
        min_scaled_jacobian: min_sj,
        inverted_elements: finish.reports.iter().map(|r| r.inverted_elements).sum(),
        traced: sum(&|r| r.counts.traced),
        reached_both_ends: sum(&|r| r.counts.reached),
        completed: 0,
        repaired: sum(&|r| r.counts.repaired.iter().sum()),
        clamped_points: 0,
        global_searches: sum(&|r| r.counts.global_searches),
        laplace_unknowns: last.laplace_unknowns,
        laplace_iterations: last.laplace_iterations,
        laplace_residual: last.laplace_residual,
        seconds: 0.0,
        stage_seconds,
        warnings: finish.warnings.clone(),
        ranks: Some(ranks),
        levels: finish
            .reports
            .iter()
            .map(|r| ParallelLevelReport {
                level: r.level,
                ranks: r.ranks,
                stage_seconds: r.stage_seconds.clone(),
                streamlines_traced: r.counts.traced as usize,
                streamlines_valid: r.counts.reached as usize,
                streamlines_invalid: r.counts.invalid as usize,
                repaired: r.counts.repaired.map(|x| x as usize),
                min_scaled_jacobian: r.min_scaled_jacobian,
                inverted_elements: r.inverted_elements,
                laplace_unknowns: r.laplace_unknowns,
                laplace_iterations: r.laplace_iterations,
                laplace_residual: r.laplace_residual,
                laplace_warm_start: r.laplace_warm_start,
                laplace_initial_residual: r
                    .laplace_initial_residual
                    .is_finite()
                    .then_some(r.laplace_initial_residual),
                peak_rss_mib_max: r.peak_rss_mib.map(|m| m[0]),
                peak_rss_mib_total: r.peak_rss_mib.map(|m| m[1]),
            })
            .collect(),
        even_spacing: even,
    };
    report.stage_seconds.push(("report".to_string(), t.elapsed().as_secs_f64()));
    let _ = n;
    report.seconds = finish.start.elapsed().as_secs_f64();
    let qp = out.join("quality.json");
    myomesh_proto::atomic::write_file(&qp, report.to_json().as_bytes())
        .map_err(|e| format!("write {}: {e}", qp.display()))?;
    files.push(qp);
    Ok(files)
}
