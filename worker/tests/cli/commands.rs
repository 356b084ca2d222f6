//! `run`, `study`, `demo`, `synth`.

use crate::support::*;

#[test]
fn demo_meshes_a_generated_muscle_and_says_where() {
    let dir = Scratch::new("demo");
    let out = dir.path("demo");
    let o = worker(&["demo", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("results are in"), "{text}");
    for f in ["muscle.stl", "mesh.vts", "mesh.bin", "quality.json"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let q = std::fs::read_to_string(out.join("quality.json")).unwrap();
    assert_eq!(json_number(&q, "inverted_elements"), 0.0, "{q}");
}

#[test]
fn run_a_spec_file_with_a_relative_surface() {
    let dir = Scratch::new("run");
    let o = worker(&["synth", "--shape", "concave", "--out", dir.path("m.stl").to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let spec = r#"{"surface": "m.stl", "mesh": {"z_range": [20, 280], "slices": 21, "points_per_ring": 32,
                   "grid": 9, "triangulation": "cdt", "domain": "circle2", "improve": true}}"#;
    std::fs::write(dir.path("spec.json"), spec).unwrap();
    let o = worker(&[
        "run",
        dir.path("spec.json").to_str().unwrap(),
        "--out",
        dir.path("o").to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let q = std::fs::read_to_string(dir.path("o/quality.json")).unwrap();
    assert_eq!(json_number(&q, "inverted_elements"), 0.0, "{q}");
}

#[test]
fn study_writes_the_table_csv_and_svg() {
    let dir = Scratch::new("study");
    let s = data("biceps_full.stl");
    let o = worker(&[
        "study",
        "--surface",
        s.to_str().unwrap(),
        "--repeat",
        "1",
        "--out",
        dir.path("s").to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let csv = std::fs::read_to_string(dir.path("s/study.csv")).unwrap();
    assert_eq!(csv.lines().count(), 13, "{csv}");
    let svg = std::fs::read_to_string(dir.path("s/study.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
    let table = String::from_utf8_lossy(&o.stdout);
    assert!(table.contains("circle2") && table.contains("square1"), "{table}");
}

#[test]
fn surface_cleans_the_atlas_export_into_a_closed_biceps() {
    let dir = Scratch::new("surface");
    let out = dir.path("clean.stl");
    let s = data("left_biceps_brachii.stl");
    let o = worker(&[
        "surface",
        "--surface",
        s.to_str().unwrap(),
        "--remove-interior",
        "--close-holes",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let report = std::fs::read_to_string(dir.path("clean.stl.json")).unwrap();
    assert_eq!(json_number(&report, "removed_interior_triangles"), 2124.0, "{report}");
    assert_eq!(json_number(&report, "output_triangles"), 3840.0, "{report}");
    assert!(report.contains("\"closed\": true"), "{report}");
    // The cleaned surface meshes like biceps_full (z shifted by −635).
    let o = worker(&[
        "mesh3d",
        "--surface",
        out.to_str().unwrap(),
        "--z-range",
        "-563:-415",
        "--out",
        dir.path("m").to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let q = std::fs::read_to_string(dir.path("m/quality.json")).unwrap();
    assert_eq!(json_number(&q, "inverted_elements"), 0.0, "{q}");
}
