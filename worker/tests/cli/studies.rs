//! The study commands (`study-levels`, `study-sizes`) on a tiny synthetic muscle at ℓ = 0, run
//! without mpirun; a case that cannot run (ℓ = 1 needs 8 ranks) is a `failed` row and exit 5.

use crate::support::{Scratch, code, stderr, worker};

#[test]
fn study_levels_records_runs_and_failures_and_sizes_reads_them() {
    let dir = Scratch::new("studies");
    let stl = dir.path("m.stl");
    let o = worker(&["synth", "--shape", "fusiform", "--out", stl.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = dir.path("levels");
    let o = worker(&[
        "-q",
        "study-levels",
        "--surface",
        stl.to_str().unwrap(),
        "--z-range",
        "60:240",
        "--mpirun",
        "none",
        "--fibers-args",
        "--elements-z 8",
        "--cases",
        "0:0,1:0",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code(&o), 5, "one case fails → partly failed; stderr:\n{}", stderr(&o));
    assert!(stderr(&o).contains("1 of 2 cases failed: l1m0"), "{}", stderr(&o));
    let csv = std::fs::read_to_string(out.join("levels.csv")).unwrap();
    let ok = csv.lines().find(|l| l.contains(",l0m0,")).expect("row l0m0");
    assert!(ok.starts_with("1,l0m0,0,0,1,ok,9,7,49,"), "{csv}");
    let failed = csv.lines().find(|l| l.contains(",l1m0,")).expect("row l1m0");
    assert!(failed.contains(",failed,") && failed.contains("8 MPI ranks"), "{csv}");
    let svg = std::fs::read_to_string(out.join("levels.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains("l0m0") && svg.contains("failed"));
    assert!(out.join("l0m0/9x9fibers.bin").is_file() && out.join("l0m0.log").is_file());

    // The folder exists now: a second run into it is allowed (a directory output).
    let again = worker(&["-q", "study-sizes", "--cases", "0:0", "--out", out.to_str().unwrap()]);
    assert!(again.status.success(), "{}", stderr(&again));
    let sizes = dir.path("sizes");
    let o = worker(&[
        "-q",
        "study-sizes",
        "--cases",
        "0:0,2:15",
        "--runs",
        out.to_str().unwrap(),
        "--out",
        sizes.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let csv = std::fs::read_to_string(sizes.join("sizes.csv")).unwrap();
    // ℓ = 0, m = 0 measured (9 × 9 fibers of this run's points), ℓ = 2, m = 15 from `sizes`.
    assert!(csv.lines().nth(1).unwrap().contains(",run,9x9,"), "{csv}");
    assert!(csv.lines().nth(2).unwrap().starts_with("2,15,64,513,511,"), "{csv}");
    assert!(csv.lines().nth(2).unwrap().contains(",sizes,"), "{csv}");
}
