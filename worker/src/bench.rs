//! Benchmarks that print the figures the README quotes: `myomesh-worker bench`.
//!
//! Each benchmark runs its workload `repeat` times and reports the fastest, the median and the
//! slowest wall time, so a number can be reproduced with one command on any machine.

use crate::job;
use crate::pipeline::{self, MeshParams};
use crate::progress::Silent;
use myomesh_proto::spec::JobSpec;
use std::path::Path;
use std::time::Instant;

/// Timing of one workload.
#[derive(Debug, Clone, PartialEq)]
pub struct BenchRow {
    pub name: String,
    pub min: f64,
    pub median: f64,
    pub max: f64,
    /// What the workload produced, for the reader to check it did the real work.
    pub note: String,
}

/// Times `f` `repeat` times.
pub fn time<T>(
    name: &str,
    repeat: usize,
    mut f: impl FnMut() -> T,
    note: impl Fn(&T) -> String,
) -> BenchRow {
    let mut times = Vec::with_capacity(repeat);
    let mut cpu = Vec::with_capacity(repeat);
    let mut last = None;
    for _ in 0..repeat.max(1) {
        let (start, c0) = (Instant::now(), cpu_seconds());
        let r = f();
        times.push(start.elapsed().as_secs_f64());
        cpu.push(cpu_seconds() - c0);
        last = Some(r);
    }
    times.sort_by(f64::total_cmp);
    cpu.sort_by(f64::total_cmp);
    let mut note = last.as_ref().map(&note).unwrap_or_default();
    // On a shared machine the process's CPU time (all threads) is the steadier figure.
    if cpu.iter().all(|c| c.is_finite()) {
        note = format!("cpu min {:.2} s, median {:.2} s; {note}", cpu[0], cpu[cpu.len() / 2]);
    }
    BenchRow {
        name: name.to_string(),
        min: times[0],
        median: times[times.len() / 2],
        max: times[times.len() - 1],
        note,
    }
}

/// User + system CPU seconds of this process so far, all threads (Linux `/proc/self/stat`,
/// in USER_HZ = 100 ticks per second); NaN where that is not readable.
pub fn cpu_seconds() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else { return f64::NAN };
    // Fields after the command name in parentheses: state is field 3, utime 14, stime 15.
    let Some(rest) = stat.rsplit_once(')').map(|(_, r)| r) else { return f64::NAN };
    let f: Vec<&str> = rest.split_whitespace().collect();
    let tick = |i: usize| f.get(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(f64::NAN);
    (tick(11) + tick(12)) / 100.0
}

/// The serial fiber job (Alg. 2) with `fibers` × `fibers` fibers on `spec`'s surface and
/// z-range with each integrator (whole jobs in memory, files not written; `repeat` runs, the
/// fastest counts on a shared machine), and rows comparing the integrators' key fibers on the
/// same mesh and flow with the reference, RK4 at the seed's h = 0.01 (deviation in fiber
/// element lengths, max over all points of all fibers and mean). RK4 at h/4 shows the
/// reference's own error: first order across the element faces, where the gradient jumps.
pub fn fibers(spec: &JobSpec, fibers: usize, repeat: usize) -> Vec<BenchRow> {
    use crate::fiber_pipeline::Candidate;
    use myomesh_proto::spec::Integrator;
    let mut rows = Vec::new();
    let surface = match job::load_surface(spec, Path::new(".")) {
        Ok((s, _)) => s,
        Err(e) => {
            let note = format!("failed: {e}");
            return vec![BenchRow { name: "fibers".into(), min: 0.0, median: 0.0, max: 0.0, note }];
        }
    };
    let base = spec.fibers.clone().unwrap_or_default();
    let label = |i: Integrator| match i {
        Integrator::Hybrid => "hybrid",
        Integrator::Rk4 => "rk4 h = 0.01 (default)",
        Integrator::Rk45 => "rk45",
        Integrator::Euler => "euler",
    };
    let sweep = std::env::var("MYOMESH_HYBRID_TOLS").is_ok();
    let jobs: &[Integrator] = if sweep {
        &[Integrator::Hybrid]
    } else {
        &[Integrator::Hybrid, Integrator::Rk4, Integrator::Rk45]
    };
    // The `fibers` command's job: its 3D mesh is improved unless --no-improve
    // (`MYOMESH_BENCH_NO_IMPROVE=1` benches the unimproved mesh).
    let mut spec = spec.clone();
    spec.mesh.improve = std::env::var_os("MYOMESH_BENCH_NO_IMPROVE").is_none();
    let spec = &spec;
    for &integrator in jobs {
        let fs = myomesh_proto::spec::FiberSpec { fibers, integrator, ..base.clone() };
        let name = format!(
            "fibers {fibers}×{fibers} {} (z {}…{})",
            label(integrator),
            fs.z_range[0],
            fs.z_range[1]
        );
        let runs = if integrator == Integrator::Hybrid { repeat } else { 1 };
        rows.push(time(
            &name,
            runs,
            || crate::fiber_pipeline::fibers3d(&surface, &spec.mesh, &fs, &Silent),
            |r| match r {
                Ok(r) => {
                    let q = crate::fibers::quality(&r.with_boundary);
                    let stages: Vec<String> =
                        r.stage_seconds.iter().map(|(n, s)| format!("{n} {s:.2}")).collect();
                    format!(
                        "{}; {} folded, {} degenerate quads",
                        stages.join(", "),
                        q.sections.folded_quads,
                        q.sections.degenerate_quads
                    )
                }
                Err(e) => format!("failed: {e}"),
            },
        ));
    }
    let fs = myomesh_proto::spec::FiberSpec { fibers, ..base };
    let h = fs.step;
    let cand = |label: String, integrator, step, tol| Candidate {
        label,
        integrator,
        step,
        hybrid_tolerance: tol,
        max_step: None,
    };
    let mut candidates = vec![
        cand("hybrid".into(), Integrator::Hybrid, h, None),
        cand("rk45".into(), Integrator::Rk45, h, None),
        cand(format!("rk4 h = {}", h / 4.0), Integrator::Rk4, h / 4.0, None),
    ];
    if let Ok(tols) = std::env::var("MYOMESH_HYBRID_TOLS") {
        // "TOL" or "TOL@MAX_STEP" (the largest long step in mesh units).
        candidates = tols
            .split(',')
            .filter_map(|t| {
                let (tol, max) = t.split_once('@').map_or((t, None), |(a, b)| (a, Some(b)));
                let tol = tol.parse::<f64>().ok()?;
                let max = max.and_then(|m| m.parse::<f64>().ok());
                let label = match max {
                    Some(m) => format!("hybrid tol {tol:e}, max step {m}"),
                    None => format!("hybrid tol {tol:e}"),
                };
                Some(Candidate { max_step: max, ..cand(label, Integrator::Hybrid, h, Some(tol)) })
            })
            .collect();
    }
    let start = Instant::now();
    let c = crate::fiber_pipeline::compare_integrators(&surface, &spec.mesh, &fs, &candidates);
    let t = start.elapsed().as_secs_f64();
    match c {
        Ok(list) => {
            for c in list {
                let (wi, wj, wk, wz) = c.worst;
                let note = format!(
                    "trace {:.2} s vs rk4 h = {h} {:.2} s; {} fibers: deviation max {:.3} %, mean {:.4} % of the element length; {} fibers ≥ 1 %; max at key fiber ({wi}, {wj}) point {wk} (z {wz:.2})",
                    c.seconds,
                    c.reference_seconds,
                    c.compared,
                    100.0 * c.max_deviation,
                    100.0 * c.mean_deviation,
                    c.above_one_percent,
                );
                let name = format!("{} vs rk4 h = {h} key fibers", c.label);
                rows.push(BenchRow {
                    name,
                    min: c.seconds,
                    median: c.seconds,
                    max: c.seconds,
                    note,
                });
            }
        }
        Err(e) => {
            let note = format!("failed: {e}");
            rows.push(BenchRow { name: "integrators".into(), min: t, median: t, max: t, note });
        }
    }
    rows
}

/// The serial mesher on `spec`'s surface: STL read, slicing and meshing, in memory, with and
/// without improvement.
pub fn mesher(spec: &JobSpec, repeat: usize) -> Vec<BenchRow> {
    let mut rows = Vec::new();
    for improve in [false, true] {
        let mut s = spec.clone();
        s.mesh.improve = improve;
        let name = format!(
            "mesh3d {} + {}{} ({} slices, {}×{})",
            s.mesh.triangulation,
            s.mesh.domain,
            if improve { " improved" } else { "" },
            s.mesh.slices,
            s.mesh.grid,
            s.mesh.grid
        );
        rows.push(time(
            &name,
            repeat,
            || {
                job::load_surface(&s, Path::new(".")).map_err(|e| e.to_string()).and_then(
                    |(surf, _)| {
                        pipeline::mesh3d(&surf, &s.mesh, &MeshParams::default(), &Silent)
                            .map_err(|e| e.to_string())
                    },
                )
            },
            |r| match r {
                Ok(m) => format!(
                    "rel_length_std {:.4}, inverted {}",
                    m.quality.rel_length_std, m.quality.inverted_elements
                ),
                Err(e) => format!("failed: {e}"),
            },
        ));
    }
    rows
}

/// Interior-triangle removal and hole closing on the atlas export (`left_biceps_brachii.stl`),
/// compared with `full` (`biceps_full.stl`) if given.
pub fn surface_repair(left: &Path, full: Option<&Path>, repeat: usize) -> Vec<BenchRow> {
    let runs: Vec<_> =
        (0..repeat.max(1)).map(|_| crate::prepare::benchmark_left_biceps(left, full)).collect();
    let ok: Vec<_> = runs.iter().filter_map(|r| r.as_ref().ok()).collect();
    let Some(last) = ok.last() else {
        let e = runs.into_iter().find_map(|r| r.err()).map(|e| e.to_string()).unwrap_or_default();
        return vec![BenchRow {
            name: "surface repair".into(),
            min: f64::NAN,
            median: f64::NAN,
            max: f64::NAN,
            note: format!("failed: {e}"),
        }];
    };
    let stats = |f: &dyn Fn(&crate::prepare::BicepsBenchmark) -> f64| {
        let mut v: Vec<f64> = ok.iter().map(|r| f(r)).collect();
        v.sort_by(f64::total_cmp);
        (v[0], v[v.len() / 2], v[v.len() - 1])
    };
    let (a, b, c) = stats(&|r| r.removal_seconds);
    let (d, e, f) = stats(&|r| r.closing_seconds);
    let hd =
        last.hausdorff_to_full.as_ref().map_or("-".to_string(), |h| format!("{:.4}", h.distance));
    vec![
        BenchRow {
            name: "interior removal, 4-ray rule (left_biceps_brachii)".into(),
            min: a,
            median: b,
            max: c,
            note: format!(
                "removed {} of {}, kept {}",
                last.removed, last.input_triangles, last.kept
            ),
        },
        BenchRow {
            name: "hole closing".into(),
            min: d,
            median: e,
            max: f,
            note: format!(
                "{} holes, +{} triangles, closed {}, χ {}, Hausdorff to biceps_full {hd} mm",
                last.holes, last.triangles_added, last.closed, last.euler_characteristic
            ),
        },
    ]
}

/// The rows as an aligned table.
pub fn table(rows: &[BenchRow]) -> String {
    let mut s = format!(
        "{:<58} {:>10} {:>10} {:>10}  {}\n",
        "benchmark", "min [s]", "median", "max", "result"
    );
    for r in rows {
        s.push_str(&format!(
            "{:<58} {:>10.4} {:>10.4} {:>10.4}  {}\n",
            r.name, r.min, r.median, r.max, r.note
        ));
    }
    s
}

/// The parallel algorithm (Alg. 3) at each ℓ of `levels` on `surface`, z `z_range`: `mpirun
/// --oversubscribe -n 8^ℓ` of this executable's `fibers --algorithm parallel --level ℓ --fine 0`
/// (the user's command, files written to a temporary directory), `repeat` times. One row for
/// the whole job (wall time of the `mpirun`), then one per stage as `quality.json` reports it
/// (surface, per level: mesh, laplace, ghost layers, trace; write, report), so the growth from
/// ℓ to ℓ + 1 can be read per stage; the job row's note adds each level's peak resident memory
/// (largest rank and the sum over the level's ranks, `quality.json` `levels[].peak_rss_mib_*`).
pub fn parallel(
    surface: &Path,
    z_range: (f64, f64),
    levels: &[usize],
    repeat: usize,
) -> Vec<BenchRow> {
    let failed = |name: String, e: String| BenchRow {
        name,
        min: 0.0,
        median: 0.0,
        max: 0.0,
        note: format!("failed: {e}"),
    };
    let exe = match std::env::current_exe() {
        Ok(e) => e,
        Err(e) => return vec![failed("parallel".into(), e.to_string())],
    };
    let mut rows = Vec::new();
    for &level in levels {
        let ranks = 8usize.pow(level as u32);
        let name = format!("parallel ℓ = {level}, {ranks} ranks (z {}…{})", z_range.0, z_range.1);
        let mut walls = Vec::new();
        let mut stages: Vec<(String, Vec<f64>)> = Vec::new();
        let mut note = String::new();
        for run in 0..repeat.max(1) {
            let out = std::env::temp_dir()
                .join(format!("myomesh-bench-parallel-{}-{level}-{run}", std::process::id()));
            let start = Instant::now();
            let r = std::process::Command::new("mpirun")
                .args(["--oversubscribe", "-n", &ranks.to_string()])
                .arg(&exe)
                .args(["--quiet", "fibers", "--algorithm", "parallel", "--fine", "0"])
                .args(["--level", &level.to_string(), "--surface"])
                .arg(surface)
                .arg("--z-range")
                .arg(format!("{}:{}", z_range.0, z_range.1))
                .arg("--out")
                .arg(&out)
                .env("OMPI_ALLOW_RUN_AS_ROOT", "1")
                .env("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1")
                .env("OMPI_MCA_rmaps_base_oversubscribe", "1")
                .output();
            let wall = start.elapsed().as_secs_f64();
            let quality = std::fs::read_to_string(out.join("quality.json"));
            let _ = std::fs::remove_dir_all(&out);
            let r = match r {
                Ok(r) => r,
                Err(e) => {
                    note = format!("failed: mpirun: {e}");
                    break;
                }
            };
            if !r.status.success() {
                let err = String::from_utf8_lossy(&r.stderr);
                // The ranks' own message (naming rank, level and stage), not mpirun's trailer.
                let last = err
                    .lines()
                    .find(|l| l.trim_start().starts_with("error"))
                    .or_else(|| err.lines().rev().find(|l| l.chars().any(char::is_alphanumeric)))
                    .unwrap_or("");
                note = format!("failed: {}", last.trim());
                break;
            }
            let q: serde_json::Value = match quality.map_err(|e| e.to_string()).and_then(|s| {
                serde_json::from_str(&s).map_err(|e: serde_json::Error| e.to_string())
            }) {
                Ok(q) => q,
                Err(e) => {
                    note = format!("failed: quality.json: {e}");
                    break;
                }
            };
            walls.push(wall);
            for s in q["stage_seconds"].as_array().into_iter().flatten() {
                let (Some(n), Some(t)) = (s[0].as_str(), s[1].as_f64()) else { continue };
                match stages.iter_mut().find(|x| x.0 == n) {
                    Some(x) => x.1.push(t),
                    None => stages.push((n.to_string(), vec![t])),
                }
            }
            let inner = &q["no_boundary"];
            note = format!(
                "{}/{} valid; with boundary {:.4} / {:.4}, without {:.4} / {:.4}; {} Laplace unknowns",
                q["valid_fibers"],
                q["total_fibers"],
                q["length_variance"].as_f64().unwrap_or(f64::NAN),
                q["angle_variance"].as_f64().unwrap_or(f64::NAN),
                inner["length_variance"].as_f64().unwrap_or(f64::NAN),
                inner["angle_variance"].as_f64().unwrap_or(f64::NAN),
                q["laplace_unknowns"]
            );
            let rss: Vec<String> = q["levels"]
                .as_array()
                .into_iter()
                .flatten()
                .filter_map(|l| {
                    let (m, t) =
                        (l["peak_rss_mib_max"].as_f64()?, l["peak_rss_mib_total"].as_f64()?);
                    Some(format!("level {} {m:.0}/{t:.0}", l["level"]))
                })
                .collect();
            if !rss.is_empty() {
                note.push_str(&format!(
                    "; peak RSS MiB (largest rank/all ranks): {}",
                    rss.join(", ")
                ));
            }
            let its: Vec<String> = q["levels"]
                .as_array()
                .into_iter()
                .flatten()
                .map(|l| {
                    let warm =
                        if l["laplace_warm_start"].as_bool() == Some(true) { " warm" } else { "" };
                    format!("level {} {}{warm}", l["level"], l["laplace_iterations"])
                })
                .collect();
            if !its.is_empty() {
                note.push_str(&format!("; Laplace iterations: {}", its.join(", ")));
            }
        }
        let row = |name: String, mut t: Vec<f64>, note: String| {
            t.sort_by(f64::total_cmp);
            BenchRow { name, min: t[0], median: t[t.len() / 2], max: t[t.len() - 1], note }
        };
        if walls.is_empty() {
            rows.push(failed(name, note.trim_start_matches("failed: ").to_string()));
            continue;
        }
        rows.push(row(name, walls, note));
        for (stage, t) in stages {
            rows.push(row(format!("  ℓ = {level}: {stage}"), t, String::new()));
        }
    }
    rows
}
