//! Bad input as a new user would try it: every case ends with a clear message and a
//! non-zero exit, never a panic.

use crate::support::*;

fn mesh(surface: &str, extra: &[&str], dir: &Scratch) -> std::process::Output {
    let out = dir.path("out");
    let mut args = vec!["mesh3d", "--surface", surface, "--out", out.to_str().unwrap()];
    args.extend_from_slice(extra);
    worker(&args)
}

#[test]
fn garbage_file() {
    let dir = Scratch::new("garbage");
    let f = dir.path("garbage.stl");
    std::fs::write(&f, b"\x89PNG\r\n\x1a\n this is not a mesh at all").unwrap();
    let err = fails(&mesh(f.to_str().unwrap(), &[], &dir));
    assert!(err.contains("STL") || err.contains("stl"), "{err}");
    assert!(!dir.path("out").exists() || std::fs::read_dir(dir.path("out")).unwrap().count() == 0);
}

#[test]
fn truncated_binary_stl() {
    let dir = Scratch::new("truncated");
    let bytes = std::fs::read(data("biceps_full.stl")).unwrap();
    let f = dir.path("cut.stl");
    std::fs::write(&f, &bytes[..bytes.len() / 2]).unwrap();
    let err = fails(&mesh(f.to_str().unwrap(), &[], &dir));
    assert!(err.contains("byte"), "the message should say where: {err}");
}

#[test]
fn missing_file() {
    let dir = Scratch::new("missing");
    let err = fails(&mesh(dir.path("nope.stl").to_str().unwrap(), &[], &dir));
    assert!(err.contains("nope.stl"), "{err}");
}

#[test]
fn open_surface() {
    let dir = Scratch::new("open");
    // The biceps with 40 triangles removed around mid-height.
    let bytes = std::fs::read(data("biceps_full.stl")).unwrap();
    let n = u32::from_le_bytes(bytes[80..84].try_into().unwrap()) as usize;
    let mut kept = Vec::new();
    for t in 0..n {
        let rec = &bytes[84 + 50 * t..84 + 50 * t + 50];
        let z = |v: usize| {
            f32::from_le_bytes(rec[12 + 12 * v + 8..12 + 12 * v + 12].try_into().unwrap())
        };
        let zc = (z(0) + z(1) + z(2)) / 3.0;
        if !(140.0..150.0).contains(&zc) {
            kept.extend_from_slice(rec);
        }
    }
    let mut out = bytes[..80].to_vec();
    out.extend_from_slice(&((kept.len() / 50) as u32).to_le_bytes());
    out.extend_from_slice(&kept);
    let f = dir.path("open.stl");
    std::fs::write(&f, out).unwrap();
    let err = fails(&mesh(f.to_str().unwrap(), &["--z-range", "100:200", "--slices", "21"], &dir));
    assert!(err.contains("z = "), "the message should name z: {err}");
}

#[test]
fn z_range_outside_the_surface() {
    let dir = Scratch::new("zrange");
    let s = data("biceps_full.stl");
    let err = fails(&mesh(s.to_str().unwrap(), &["--z-range", "100:400"], &dir));
    assert!(err.contains("344"), "should name the surface's extent: {err}");
}

#[test]
fn two_heads_above_z_265() {
    let dir = Scratch::new("two-heads");
    let s = data("biceps_full.stl");
    let err = fails(&mesh(s.to_str().unwrap(), &["--z-range", "200:300", "--slices", "11"], &dir));
    assert!(err.contains("loops") && err.contains("z = "), "{err}");
}

#[test]
fn three_boundary_points() {
    let dir = Scratch::new("three-points");
    let s = data("biceps_full.stl");
    let err = fails_with(&mesh(s.to_str().unwrap(), &["--points-per-ring", "3"], &dir), 1);
    assert!(err.contains("--points-per-ring 3: an integer in [8, 100000]"), "{err}");
}

#[test]
fn two_by_two_grid() {
    let dir = Scratch::new("grid2");
    let s = data("biceps_full.stl");
    let err = fails_with(&mesh(s.to_str().unwrap(), &["--grid", "2"], &dir), 1);
    assert!(err.contains("--grid 2: an integer in [3, 2001]"), "{err}");
}

#[test]
fn reversed_z_range_and_bad_numbers() {
    let dir = Scratch::new("reversed");
    let s = data("biceps_full.stl");
    let err = fails_with(&mesh(s.to_str().unwrap(), &["--z-range", "200:100"], &dir), 1);
    assert!(err.contains("--z-range 200:100: the bottom must lie below the top"), "{err}");
    assert!(!err.contains("z_range"), "a command speaks flags: {err}");
    let o = mesh(s.to_str().unwrap(), &["--z-range", "abc"], &dir);
    assert_eq!(code(&o), 2, "a value that does not parse is a usage error");
    assert!(!stderr(&o).contains("panicked"));
}

#[test]
fn bad_job_spec() {
    let dir = Scratch::new("spec");
    let f = dir.path("spec.json");
    std::fs::write(&f, r#"{"surface": "x.stl", "mesh": {"grid": 1, "slices": 0}}"#).unwrap();
    let err = fails_with(
        &worker(&["run", f.to_str().unwrap(), "--out", dir.path("o").to_str().unwrap()]),
        1,
    );
    assert!(err.contains("mesh.grid = 1") && err.contains("mesh.slices = 0"), "{err}");
    std::fs::write(&f, r#"{"surface": "x.stl", "mesh": {"grdi": 11}}"#).unwrap();
    let err =
        fails(&worker(&["run", f.to_str().unwrap(), "--out", dir.path("o").to_str().unwrap()]));
    assert!(err.contains("grdi"), "{err}");
}

#[test]
fn bad_fiber_options() {
    let dir = Scratch::new("fiber-options");
    let s = data("biceps_full.stl");
    let run = |extra: &[&str]| {
        let out = dir.path("o");
        let mut args = vec![
            "fibers",
            "--surface",
            s.to_str().unwrap(),
            "--z-range",
            "72:220",
            "--out",
            out.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        fails(&worker(&args))
    };
    let e = run(&["--fibers", "8"]);
    assert!(e.contains("--fibers 8: an odd integer in [3, 4097]"), "{e}");
    let e = run(&["--refinement", "0"]);
    assert!(e.contains("--refinement 0: an integer in [1, 16]"), "{e}");
    // A step larger than the elements would skip elements: refused with both lengths.
    let e = run(&["--step", "50"]);
    assert!(e.contains("step") && e.contains("50"), "{e}");
    let e = run(&["--fibers", "9", "--fine", "2"]);
    assert!(e.contains("--fine 2:") && e.contains("one of 0, 1, 3"), "{e}");
    assert!(!e.contains("fibers.fine"), "{e}");
}

/// `--spline RINGSxPOINTS`: a value outside the fit's limits or not of that form is a usage
/// error naming the limit; a fit extending past the surface is refused saying where the
/// surface ends; a good one meshes the fit and says how far it is from the surface.
#[test]
fn spline_option() {
    let dir = Scratch::new("spline-option");
    let s = data("biceps_full.stl");
    for bad in ["3x12", "20", "20xabc"] {
        let o = mesh(s.to_str().unwrap(), &["--z-range", "72:220", "--spline", bad], &dir);
        assert_eq!(code(&o), 2, "--spline {bad}");
        let err = stderr(&o);
        assert!(err.contains("RINGSxPOINTS") || err.contains("must be a whole number"), "{err}");
        assert!(!err.contains("panicked"), "{err}");
    }
    let err = fails_with(
        &mesh(s.to_str().unwrap(), &["--z-range", "1:343", "--spline", "12x9"], &dir),
        1,
    );
    assert!(err.contains("spans z ∈ [0, 344"), "{err}");
    let o = mesh(s.to_str().unwrap(), &["--z-range", "72:220", "--spline", "20x12"], &dir);
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    assert!(stderr(&o).contains("spline fit of z ∈ [70, 222]"), "{}", stderr(&o));
}
