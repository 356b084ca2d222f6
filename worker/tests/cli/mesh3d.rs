//! `mesh3d` on the real biceps: the headline run and its files.

use crate::support::*;

fn biceps(tri: &str, domain: &str, extra: &[&str], dir: &Scratch) -> std::process::Output {
    let surface = data("biceps_full.stl");
    let out = dir.path("out");
    let mut args = vec![
        "mesh3d",
        "--surface",
        surface.to_str().unwrap(),
        "--z-range",
        "40:260",
        "--slices",
        "43",
        "--points-per-ring",
        "40",
        "--grid",
        "11",
        "--triangulation",
        tri,
        "--domain",
        domain,
        "--out",
        out.to_str().unwrap(),
        "--timestamp",
        "1700000000",
    ];
    args.extend_from_slice(extra);
    worker(&args)
}

#[test]
fn fan_circle2_on_the_biceps_beats_the_original() {
    let dir = Scratch::new("fan-circle2");
    let o = biceps("fan", "circle2", &[], &dir);
    assert!(o.status.success(), "{}", stderr(&o));
    let q = std::fs::read_to_string(dir.path("out/quality.json")).unwrap();
    assert_eq!(json_number(&q, "inverted_elements"), 0.0);
    assert!(json_number(&q, "min_scaled_jacobian") > 0.0);
    // The original's numbers for this run (issue 2): 0.244, 0.0459, 0.241.
    assert!(json_number(&q, "rel_length_std") <= 0.244, "{q}");
    assert!(json_number(&q, "length_variance") <= 0.0459, "{q}");
    assert!(json_number(&q, "angle_variance") <= 0.241, "{q}");
    for f in ["mesh.vts", "mesh.bin", "quality.json", "quality.svg"] {
        assert!(dir.path("out").join(f).is_file(), "{f} missing");
    }
    // Nothing half-written is left behind.
    let names: Vec<String> = std::fs::read_dir(dir.path("out"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names.len(), 4, "{names:?}");
}

#[test]
fn cdt_circle2_has_no_inverted_element() {
    let dir = Scratch::new("cdt-circle2");
    let o = biceps("cdt", "circle2", &[], &dir);
    assert!(o.status.success(), "{}", stderr(&o));
    let q = std::fs::read_to_string(dir.path("out/quality.json")).unwrap();
    assert_eq!(json_number(&q, "inverted_elements"), 0.0, "{q}");
    assert!(json_number(&q, "min_scaled_jacobian") > 0.0);
}

#[test]
fn improvement_raises_validity_and_keeps_the_defaults_quality() {
    let dir = Scratch::new("fan-circle2-improve");
    let o = biceps("fan", "circle2", &["--improve"], &dir);
    assert!(o.status.success(), "{}", stderr(&o));
    let q = std::fs::read_to_string(dir.path("out/quality.json")).unwrap();
    // Issue 9: --improve gives 0 inverted and min scaled Jacobian >= 0.1 (measured 0.1205;
    // default 0.0137), with quality no worse than the default's (0.236 / 0.241; measured
    // 0.223 / 0.220, the original with improvement 0.163 / 0.218 and inverted elements).
    assert_eq!(json_number(&q, "inverted_elements"), 0.0, "{q}");
    assert!(json_number(&q, "min_scaled_jacobian") >= 0.1, "{q}");
    assert!(json_number(&q, "angle_variance") <= 0.241, "{q}");
    assert!(json_number(&q, "rel_length_std") <= 0.236, "{q}");
    assert!(json_number(&q, "length_variance") <= 0.0459, "{q}");
}

#[test]
fn all_twelve_combinations_produce_a_mesh() {
    let dir = Scratch::new("all12");
    for tri in ["hull", "cdt", "fan"] {
        for domain in ["square1", "square2", "circle1", "circle2"] {
            let o = biceps(tri, domain, &["--quiet"], &dir);
            assert!(o.status.success(), "{tri} + {domain}: {}", stderr(&o));
        }
    }
}

#[test]
fn reruns_are_byte_identical() {
    let a = Scratch::new("rerun-a");
    let b = Scratch::new("rerun-b");
    assert!(biceps("cdt", "circle2", &["--improve"], &a).status.success());
    assert!(biceps("cdt", "circle2", &["--improve"], &b).status.success());
    for f in ["mesh.bin", "mesh.vts"] {
        let x = std::fs::read(a.path("out").join(f)).unwrap();
        let y = std::fs::read(b.path("out").join(f)).unwrap();
        assert!(x == y, "{f} differs between two identical runs");
    }
}
