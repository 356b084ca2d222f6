//! Issue 9's bad-input classes: accepted values that would abort or run away are refused
//! before any work with the documented exit code and a message naming the flag, its value and
//! what would fit; tables with failed rows exit non-zero; `--out` is checked first and a
//! failed run leaves nothing behind.

use crate::support::*;
use std::time::{Duration, Instant};

fn biceps() -> String {
    data("biceps_full.stl").to_string_lossy().into_owned()
}

/// Runs `args`, asserts a refusal (exit 1) within a second, and returns stderr.
fn refused_fast(args: &[&str], env: &[(&str, &str)]) -> String {
    let start = Instant::now();
    let o = worker_env(args, env);
    let took = start.elapsed();
    let err = fails_with(&o, 1);
    assert!(took < Duration::from_secs(1), "took {took:?}: {err}");
    assert!(err.contains("refused before any work"), "{err}");
    err
}

#[test]
fn too_many_fibers_are_refused_with_what_would_fit() {
    let dir = Scratch::new("guard-fibers");
    let out = dir.path("o");
    for n in ["1025", "4097"] {
        let s = biceps();
        let args = ["fibers", "--surface", &s, "--z-range", "72:220", "--fibers", n];
        let mut args = args.to_vec();
        args.extend(["--out", out.to_str().unwrap()]);
        let err = refused_fast(&args, &[]);
        assert!(err.contains("--fibers ≤ ") && err.contains(&format!("(now {n})")), "{err}");
        assert!(err.contains("GB") || err.contains("TB"), "the need in bytes: {err}");
        assert!(!out.exists(), "nothing written");
    }
}

#[test]
fn huge_synthetic_surfaces_are_refused() {
    let dir = Scratch::new("guard-synth");
    let out = dir.path("s.stl");
    let args = ["synth", "--around", "100000", "--along", "100000", "--out", out.to_str().unwrap()];
    let err = refused_fast(&args, &[]);
    assert!(err.contains("--around ≤ ") && err.contains("--along ≤ "), "{err}");
    let err = fails_with(&worker(&["synth", "--around", "4", "--out", out.to_str().unwrap()]), 1);
    assert!(err.contains("--around 4"), "{err}");
}

/// The mesher's options at their maxima, and the Laplace refinement at its maximum, against
/// a configured limit (the machine's own memory is what the limit is otherwise).
#[test]
fn mesh_sizes_at_their_maxima_are_refused_under_a_limit() {
    let dir = Scratch::new("guard-mesh");
    let out = dir.path("o");
    let s = biceps();
    let limit = [("MYOMESH_MAX_MEMORY", "2G")];
    // (`--points-per-ring 100000` alone fits now: 136 MB; its time is what a limit refuses.)
    let cases: [&[&str]; 3] = [
        &["mesh3d", "--grid", "2001", "--points-per-ring", "8000"],
        &["mesh3d", "--slices", "100000", "--grid", "51", "--points-per-ring", "200"],
        &["fibers", "--z-range", "72:220", "--refinement", "16"],
    ];
    for case in cases {
        let mut args = case.to_vec();
        args.extend(["--surface", &s, "--out", out.to_str().unwrap()]);
        let err = refused_fast(&args, &limit);
        assert!(err.contains("MYOMESH_MAX_MEMORY") && err.contains("What would fit"), "{err}");
    }
    let err = refused_fast(
        &["mesh3d", "--surface", &s, "--out", out.to_str().unwrap(), "--points-per-ring", "100000"],
        &[("MYOMESH_MAX_SECONDS", "10")],
    );
    assert!(err.contains("would take about"), "{err}");
    let o =
        worker_env(&["mesh3d", "--surface", &s, "--out", "x"], &[("MYOMESH_MAX_MEMORY", "lots")]);
    assert!(fails_with(&o, 1).contains("MYOMESH_MAX_MEMORY"));
}

/// Extreme values the parser accepts: each ends in a result, a refusal or a solver failure
/// with its reason (0, 1, 3), never an abort (134), a panic (101) or a signal; the limits keep
/// every case short.
#[test]
fn no_accepted_value_aborts() {
    let dir = Scratch::new("guard-extremes");
    let out = dir.path("o");
    let s = biceps();
    let env = [("MYOMESH_MAX_MEMORY", "2G"), ("MYOMESH_MAX_SECONDS", "5")];
    let cases: [&[&str]; 12] = [
        &["fibers", "--z-range", "72:220", "--fibers", "4097", "--fine", "2047"],
        &["fibers", "--z-range", "72:220", "--step", "1e-9"],
        &["fibers", "--z-range", "72:220", "--element-length", "1e-6"],
        &["fibers", "--z-range", "72:220", "--step", "1e6"],
        &["mesh3d", "--slices", "2", "--grid", "3", "--points-per-ring", "8"],
        &["mesh3d", "--start-x", "1e9"],
        &["mesh3d", "--scale", "1e-9"],
        &["mesh3d", "--scale", "1e9"],
        &["mesh3d", "--translate", "1e9,-1e9,1e9"],
        &["mesh3d", "--z-range", "-1e9:1e9"],
        &["mesh3d", "--timestamp", "-1"],
        &["mesh3d", "--seed", "18446744073709551615"],
    ];
    for case in cases {
        let mut args = case.to_vec();
        args.extend(["--surface", &s, "--out", out.to_str().unwrap()]);
        let o = worker_env(&args, &env);
        // A result, a refusal or a solver failure that says why; never a bug or an abort.
        let c = code(&o);
        assert!(matches!(c, 0 | 1 | 3), "{case:?}: exit {c}\n{}", stderr(&o));
        let err = stderr(&o);
        assert!(!err.contains("panicked") && !err.contains("internal error"), "{case:?}: {err}");
        let _ = std::fs::remove_dir_all(&out);
    }
}

#[test]
fn negative_numbers_parse_without_equals_and_are_refused_by_name() {
    let dir = Scratch::new("guard-negative");
    let out = dir.path("o");
    let s = biceps();
    let o = worker(&["fibers", "--surface", &s, "--step", "-1", "--out", out.to_str().unwrap()]);
    assert!(fails_with(&o, 1).contains("--step -1: a positive step length"));
    let o = worker(&[
        "layers",
        "--surface",
        &s,
        "--fat-thickness",
        "-1",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(fails_with(&o, 1).contains("--fat-thickness -1: a thickness ≥ 0"));
    let o = worker(&[
        "surface",
        "--surface",
        &s,
        "--scale",
        "-1",
        "--out",
        dir.path("s.stl").to_str().unwrap(),
    ]);
    assert!(fails_with(&o, 1).contains("--scale -1: a positive factor"));
    let o = worker(&["mesh3d", "--surface", &s, "--scale", "-1", "--out", out.to_str().unwrap()]);
    assert!(fails_with(&o, 1).contains("--scale -1: a positive factor"));
}

#[test]
fn usage_errors_exit_2_and_help_documents_the_codes() {
    assert_eq!(code(&worker(&["mesh3d", "--bogus"])), 2);
    assert_eq!(code(&worker(&["no-such-command"])), 2);
    let help = worker(&["--help"]);
    assert_eq!(code(&help), 0);
    let text = String::from_utf8_lossy(&help.stdout);
    for line in [
        "Exit status:",
        "1  bad input or refused",
        "2  usage",
        "3  internal",
        "4  output",
        "5  partly failed",
    ] {
        assert!(text.contains(line), "{line} missing from --help:\n{text}");
    }
}

#[test]
fn out_naming_an_existing_file_is_refused_before_any_work() {
    let dir = Scratch::new("guard-out-file");
    let file = dir.path("taken");
    std::fs::write(&file, b"keep me").unwrap();
    let s = biceps();
    let err = refused_out(&["mesh3d", "--surface", &s, "--out", file.to_str().unwrap()]);
    assert!(err.contains("is an existing file"), "{err}");
    assert_eq!(std::fs::read(&file).unwrap(), b"keep me");
    // A file command refuses an existing directory.
    let err = refused_out(&["synth", "--out", dir.0.to_str().unwrap()]);
    assert!(err.contains("is an existing directory"), "{err}");
}

fn refused_out(args: &[&str]) -> String {
    let start = Instant::now();
    let err = fails_with(&worker(args), 1);
    assert!(start.elapsed() < Duration::from_secs(1), "{err}");
    err
}

#[test]
fn file_commands_create_the_output_folder() {
    let dir = Scratch::new("guard-folders");
    let s = biceps();
    let out = dir.path("new/sub/s.stl");
    let o = worker(&["surface", "--surface", &s, "--out", out.to_str().unwrap()]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert!(out.is_file() && dir.path("new/sub/s.stl.json").is_file());
    let out = dir.path("other/m.stl");
    let o = worker(&["synth", "--out", out.to_str().unwrap()]);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert!(out.is_file());
}

#[test]
fn a_run_failing_in_its_layers_step_leaves_nothing() {
    let dir = Scratch::new("guard-partial");
    let spec = dir.path("spec.json");
    let text = format!(
        r#"{{"surface": "{}", "mesh": {{"z_range": [72, 220], "slices": 11}},
            "layers": {{"distal": [60, 100]}}}}"#,
        biceps()
    );
    std::fs::write(&spec, text).unwrap();
    let out = dir.path("o");
    let err =
        fails_with(&worker(&["run", spec.to_str().unwrap(), "--out", out.to_str().unwrap()]), 1);
    assert!(err.contains("reaches into the muscle"), "{err}");
    assert!(
        !out.exists(),
        "the partial products are removed: {:?}",
        std::fs::read_dir(&out).map(|d| d.count())
    );
    // Into an existing folder: its old files stay, the new ones go.
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("notes.txt"), b"mine").unwrap();
    fails_with(&worker(&["run", spec.to_str().unwrap(), "--out", out.to_str().unwrap()]), 1);
    let left: Vec<_> = std::fs::read_dir(&out).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(left, ["notes.txt"]);
}

#[test]
fn a_fiber_job_refuses_a_conflicting_mesh_z_range() {
    let dir = Scratch::new("guard-zrange");
    let spec = dir.path("spec.json");
    let text = format!(
        r#"{{"surface": "{}", "mesh": {{"z_range": [50, 250]}}, "fibers": {{"z_range": [72, 220]}}}}"#,
        biceps()
    );
    std::fs::write(&spec, text).unwrap();
    let err = fails_with(
        &worker(&["run", spec.to_str().unwrap(), "--out", dir.path("o").to_str().unwrap()]),
        1,
    );
    assert!(err.contains("mesh.z_range = [50, 250]") && err.contains("fibers.z_range"), "{err}");
}

#[test]
fn study_with_every_row_failed_exits_5() {
    let dir = Scratch::new("guard-study");
    // A flat square at z = 0: every combination fails (the z-range is not inside it).
    let flat = dir.path("flat.stl");
    let tris = [
        [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0]],
        [[0.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]],
    ];
    myomesh_proto::stl::write_stl_file(&flat, &tris, myomesh_proto::stl::StlFormat::Binary)
        .unwrap();
    let o = worker(&[
        "study",
        "--surface",
        flat.to_str().unwrap(),
        "--repeat",
        "1",
        "--out",
        dir.path("s").to_str().unwrap(),
    ]);
    let err = fails_with(&o, 5);
    assert!(err.contains("12 of 12 combinations failed"), "{err}");
    assert!(dir.path("s/study.csv").is_file(), "the table is kept");
}

#[test]
fn fiber_study_with_an_even_fiber_count_is_refused() {
    let dir = Scratch::new("guard-fiber-study");
    let s = biceps();
    let o = worker(&[
        "fiber-study",
        "--surface",
        &s,
        "--fibers",
        "2",
        "--out",
        dir.path("f").to_str().unwrap(),
    ]);
    assert!(fails_with(&o, 1).contains("--fibers 2: an odd integer"));
}

#[test]
fn bench_with_an_unreadable_atlas_exits_5() {
    let dir = Scratch::new("guard-bench");
    let atlas = dir.path("random.stl");
    let bytes: Vec<u8> =
        (0..5000u32).map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8).collect();
    std::fs::write(&atlas, bytes).unwrap();
    let s = biceps();
    let o =
        worker(&["bench", "--surface", &s, "--atlas", atlas.to_str().unwrap(), "--repeat", "1"]);
    let err = fails_with(&o, 5);
    assert!(err.contains("benchmarks failed"), "{err}");
}

/// A long stage that reports nothing (a large spline fit) still shows progress once a second.
#[test]
fn long_silent_stages_show_a_heartbeat() {
    use std::io::Read;
    let dir = Scratch::new("guard-heartbeat");
    let s = biceps();
    let out = dir.path("s.stl");
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_myomesh-worker"))
        .args(["spline", "--surface", &s, "--rings", "1000", "--points", "1000"])
        .args(["--out", out.to_str().unwrap()])
        .stderr(std::process::Stdio::piped())
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(2600));
    child.kill().unwrap();
    child.wait().unwrap();
    let mut err = String::new();
    child.stderr.take().unwrap().read_to_string(&mut err).unwrap();
    assert!(err.matches("working…").count() >= 2, "no heartbeat in 2.6 s:\n{err}");
}
