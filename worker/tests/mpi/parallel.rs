//! The parallel algorithm (Alg. 3) run as a user runs it: `mpirun -n 8 myomesh-worker fibers
//! --algorithm parallel --level 1 …` on the biceps, plus the agreement and failure tests.

use crate::support::{mpirun, require_mpirun, serial};
use myomesh_proto::fibers::FiberFile;
use myomesh_worker::fibers::FiberGrid;
use myomesh_worker::geom::Point3;
use std::path::{Path, PathBuf};
use std::time::Instant;

const BIN: &str = env!("CARGO_BIN_EXE_myomesh-worker");

/// `../shared/data` beside the workspace, or `$MYOMESH_DATA`; a missing file fails the test
/// (it must not pass silently without its data).
fn data(name: &str) -> PathBuf {
    myomesh_proto::test_support::data_file(name)
}

/// A temporary directory removed on drop.
struct Scratch(PathBuf);
impl Scratch {
    fn new(tag: &str) -> Scratch {
        let p = std::env::temp_dir().join(format!("myomesh-mpi-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p).expect("temp dir");
        Scratch(p)
    }
}
impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn fibers_args<'a>(stl: &'a str, level: &'a str, out: &'a str) -> Vec<&'a str> {
    vec![
        "-q",
        "fibers",
        "--algorithm",
        "parallel",
        "--level",
        level,
        "--fine",
        "0",
        "--surface",
        stl,
        "--z-range",
        "72:220",
        "--out",
        out,
    ]
}

fn read_grid(path: &Path) -> FiberGrid {
    let f = FiberFile::read(path).expect("fiber file reads");
    let mut g = FiberGrid::new(f.nx(), f.ny(), f.n_points());
    for (q, p) in f.points().iter().enumerate() {
        g.points[q] = Point3::new(p[0], p[1], p[2]);
    }
    g.valid.iter_mut().for_each(|v| *v = true);
    g
}

fn json_number(text: &str, key: &str) -> f64 {
    let at = text.find(&format!("\"{key}\"")).unwrap_or_else(|| panic!("{key} in {text}"));
    let rest = &text[at + key.len() + 3..];
    let end = rest.find([',', '\n', '}']).expect("number end");
    rest[..end].trim().parse().unwrap_or_else(|_| panic!("{key}: {}", &rest[..end]))
}

/// ℓ = 1 on 8 ranks: both files complete, every fiber valid and monotone in z, the quality at
/// least the original's best published runs, the parallel
/// write byte-identical to the serial writer on the same fibers, the inner file the inner
/// fibers of the other; the level-0 mesh and potential of rank 0 identical to a 1-rank run.
#[test]
fn level_one_on_eight_ranks() {
    let _one_at_a_time = serial();
    let stl = data("biceps_full.stl");
    if !require_mpirun() {
        return;
    }
    let dir = Scratch::new("l1");
    let (out, dump) = (dir.0.join("out"), dir.0.join("dump"));
    std::fs::create_dir_all(&dump).unwrap();
    let (stl_s, out_s, dump_s) =
        (stl.to_str().unwrap(), out.to_str().unwrap(), dump.to_str().unwrap());
    let env = [("MYOMESH_PARALLEL_DUMP", dump_s), ("SOURCE_DATE_EPOCH", "1700000000")];
    let mut args = vec!["-x", "MYOMESH_PARALLEL_DUMP", "-x", "SOURCE_DATE_EPOCH", BIN];
    args.extend(fibers_args(stl_s, "1", out_s));
    let r = mpirun(8, args[0], &args[1..], &env);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));

    let q = std::fs::read_to_string(out.join("quality.json")).expect("quality.json");
    assert_eq!(json_number(&q, "valid_fibers"), 289.0, "{q}");
    assert_eq!(json_number(&q, "total_fibers"), 289.0);
    assert_eq!(json_number(&q, "ranks"), 8.0);
    // Quality (reference §3.11b) at least the original's best runs: 17 × 17 angle variance
    // 0.182083, 15 × 15 length / angle variance 0.008644 / 0.108902; no folded or degenerate
    // quad in either file; the even spacing moved the interior fibers.
    let v: serde_json::Value = serde_json::from_str(&q).expect("quality.json parses");
    let nb = &v["no_boundary"];
    let num = |x: &serde_json::Value| x.as_f64().unwrap_or(f64::NAN);
    assert!(num(&v["angle_variance"]) <= 0.182083, "{q}");
    assert!(num(&nb["length_variance"]) <= 0.008644, "{q}");
    assert!(num(&nb["angle_variance"]) <= 0.108902, "{q}");
    for f in [&v, nb] {
        assert_eq!((num(&f["folded_quads"]), num(&f["degenerate_quads"])), (0.0, 0.0), "{q}");
    }
    assert!(num(&v["even_spacing"]["moved_fibers"]) > 0.0, "{q}");
    let with = out.join("17x17fibers.bin");
    let without = out.join("15x15fibers.no_boundary.bin");
    assert_eq!(std::fs::metadata(&with).unwrap().len(), 72 + 17 * 17 * 1481 * 24);
    assert_eq!(std::fs::metadata(&without).unwrap().len(), 72 + 15 * 15 * 1481 * 24);
    assert!(
        !std::fs::read_dir(&out)
            .unwrap()
            .any(|e| { e.unwrap().file_name().to_string_lossy().ends_with(".partial") })
    );
    let g = read_grid(&with);
    for f in 0..g.nx * g.ny {
        let fiber = &g.points[f * g.n_points..(f + 1) * g.n_points];
        assert!(fiber.windows(2).all(|w| w[1].z > w[0].z), "fiber {f} not monotone in z");
        assert!(fiber.iter().all(|p| p.x != 0.0 || p.y != 0.0), "fiber {f} has a zero point");
    }
    for stride in [1, 10, 100] {
        assert_eq!(inverted_hexes(&g, stride), 0, "sampled 3D mesh, stride {stride}");
    }
    // Byte-identical to the serial writer.
    let serial = dir.0.join("serial.bin");
    myomesh_worker::output::write_fibers_bin(&serial, &g, 1_700_000_000).unwrap();
    assert!(std::fs::read(&serial).unwrap() == std::fs::read(&with).unwrap());
    let inner = read_grid(&without);
    assert_eq!(inner.points, g.without_boundary().points);

    // Level 0 on one rank == level 0 on rank 0 of the 8-rank world (mesh and potential).
    let out0 = dir.0.join("out0");
    let dump0 = dir.0.join("dump0");
    std::fs::create_dir_all(&dump0).unwrap();
    let r = std::process::Command::new(BIN)
        .args(fibers_args(stl_s, "0", out0.to_str().unwrap()))
        .env("MYOMESH_PARALLEL_DUMP", &dump0)
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    for name in ["level0_rank0_mesh.f64", "level0_potential.f64"] {
        let (a, b) =
            (std::fs::read(dump.join(name)).unwrap(), std::fs::read(dump0.join(name)).unwrap());
        assert!(!a.is_empty() && a == b, "{name} differs between 1 and 8 ranks");
    }
}

/// ℓ = 0 with m = 3 on one rank (the 9 × 9 key fibers cannot follow the groove between the
/// biceps' heads, which the bilinear fine fibers cut across): both 33 × 33 and 31 × 31 files
/// free of folded and degenerate quads after the untangling's last resorts.
#[test]
fn fine_fibers_across_the_groove_are_untangled() {
    let _one_at_a_time = serial();
    let stl = data("biceps_full.stl");
    let dir = Scratch::new("l0m3");
    let out = dir.0.join("out");
    let mut args = fibers_args(stl.to_str().unwrap(), "0", out.to_str().unwrap());
    let fine = args.iter().position(|a| *a == "--fine").unwrap() + 1;
    args[fine] = "3";
    let r = std::process::Command::new(BIN).args(&args).output().unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let q = std::fs::read_to_string(out.join("quality.json")).expect("quality.json");
    let v: serde_json::Value = serde_json::from_str(&q).expect("quality.json parses");
    let num = |x: &serde_json::Value| x.as_f64().unwrap_or(f64::NAN);
    assert_eq!(num(&v["valid_fibers"]), 1089.0, "{q}");
    for f in [&v, &v["no_boundary"]] {
        assert_eq!((num(&f["folded_quads"]), num(&f["degenerate_quads"])), (0.0, 0.0), "{q}");
    }
    // The 3D meshes sampled from the fibers (every level, every 10th) have no inverted
    // hexahedron: every corner's Jacobian determinant is positive.
    let g = read_grid(&out.join("33x33fibers.bin"));
    for stride in [1, 10] {
        assert_eq!(inverted_hexes(&g, stride), 0, "stride {stride}");
    }
}

/// Hexahedra (i, j, k)–(i+1, j+1, k+stride) of the structured mesh through the fibers with a
/// non-positive Jacobian determinant at a corner.
fn inverted_hexes(g: &FiberGrid, stride: usize) -> usize {
    let at = |i: usize, j: usize, k: usize| g.points[(j * g.nx + i) * g.n_points + k].coords;
    let mut bad = 0;
    let mut k = 0;
    while k + stride < g.n_points {
        for j in 0..g.ny - 1 {
            for i in 0..g.nx - 1 {
                let inverted = (0..8).any(|c| {
                    let (di, dj, dk) = (c & 1, (c >> 1) & 1, (c >> 2) & 1);
                    let x = at(i + di, j + dj, k + dk * stride);
                    let sign = |d: usize| if d == 0 { 1.0 } else { -1.0 };
                    let ex = (at(i + 1 - di, j + dj, k + dk * stride) - x) * sign(di);
                    let ey = (at(i + di, j + 1 - dj, k + dk * stride) - x) * sign(dj);
                    let ez = (at(i + di, j + dj, k + (1 - dk) * stride) - x) * sign(dk);
                    ex.cross(&ey).dot(&ez) <= 0.0
                });
                bad += inverted as usize;
            }
        }
        k += stride;
    }
    bad
}

/// A failure (an error, then a panic) injected on rank 3 at level 1, and one on rank 0 at
/// level 0 (where the other ranks are idle), ends the job on every rank with rank, level and
/// stage named, quickly and without MPI_Abort.
#[test]
fn failure_on_one_rank_ends_the_job_everywhere() {
    let _one_at_a_time = serial();
    let stl = data("biceps_full.stl");
    if !require_mpirun() {
        return;
    }
    let dir = Scratch::new("fail");
    let out = dir.0.join("out");
    let mut args = vec!["-x", "MYOMESH_INJECT_FAILURE", BIN];
    args.extend(fibers_args(stl.to_str().unwrap(), "1", out.to_str().unwrap()));
    // The job fails on every rank, quickly, with stderr naming where (each rank that reports
    // first ends mpirun; each names the failing rank).
    let failing = |inject: &str, named: &str| {
        let t = Instant::now();
        let r = mpirun(8, args[0], &args[1..], &[("MYOMESH_INJECT_FAILURE", inject)]);
        let secs = t.elapsed().as_secs_f64();
        let err = String::from_utf8_lossy(&r.stderr).into_owned();
        assert!(!r.status.success(), "{inject}: {err}");
        assert!(err.contains(named), "{inject}: {err}");
        assert!(!err.contains("MPI_Abort"), "{inject}: {err}");
        assert!(secs < 10.0, "{inject}: took {secs} s");
        err
    };
    failing("3:1:mesh", "rank 3, level 1, stage mesh");
    // A bug (a panic) on one rank ends the job the same way instead of leaving the others
    // waiting for it.
    let err = failing("3:1:mesh:panic", "rank 3, level 1, stage mesh");
    assert!(err.contains("internal error"), "{err}");
    // Level 0 runs on rank 0 alone while the other seven wait for its children's borders: its
    // failure ends the job on all of them too (it used to leave them waiting forever).
    failing("0:0:mesh", "rank 0, level 0, stage mesh");
}

/// Fewer ranks than 8^ℓ: the same clear error on every rank before any work.
#[test]
fn too_few_ranks_is_refused_on_every_rank() {
    let _one_at_a_time = serial();
    let stl = data("biceps_full.stl");
    if !require_mpirun() {
        return;
    }
    let dir = Scratch::new("few");
    let out = dir.0.join("out");
    let mut args = vec![BIN];
    args.extend(fibers_args(stl.to_str().unwrap(), "1", out.to_str().unwrap()));
    let r = mpirun(2, args[0], &args[1..], &[]);
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(!r.status.success());
    // Every rank refuses by itself (no communication happens first), but mpirun ends the job
    // when the first rank exits non-zero, so the other rank's line may be cut off.
    assert!(err.matches("needs 8 MPI ranks").count() >= 1, "{err}");
    assert!(!out.exists());
}
