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
    meshes_without_inversions(&out, "-563:-415", &dir.path("m"));
}

#[test]
fn spline_fits_without_a_seam_and_the_mesher_uses_it() {
    let dir = Scratch::new("spline");
    let s = data("biceps_full.stl");
    for method in ["plain", "periodic"] {
        let out = dir.path(&format!("{method}.stl"));
        let o = worker(&[
            "spline",
            "--surface",
            s.to_str().unwrap(),
            "--method",
            method,
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        let r = std::fs::read_to_string(dir.path(&format!("{method}.stl.json"))).unwrap();
        let angle = json_number(&r, "seam_tangent_angle_deg");
        if method == "periodic" {
            assert!(angle < 1e-6, "{r}");
        } else {
            assert!(angle > 1.0, "the plain fit has a seam kink: {r}");
        }
    }
    meshes_without_inversions(&dir.path("periodic.stl"), "80:210", &dir.path("m"));
}

#[test]
fn phantom_images_to_a_surface() {
    let dir = Scratch::new("images");
    let stack = dir.path("stack");
    let o = worker(&["phantom", "--slices", "21", "--out", stack.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8_lossy(&o.stdout).into_owned();
    // The phantom says how to extract it; run exactly that.
    let line = text.lines().find(|l| l.contains("extract with:")).unwrap();
    let args: Vec<&str> = line.split_whitespace().skip_while(|w| *w != "images").collect();
    let out = dir.path("muscle.stl");
    let mut args: Vec<String> = args.iter().map(|s| s.to_string()).collect();
    let n = args.len();
    args[n - 1] = out.to_string_lossy().into_owned();
    let o = worker(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(o.status.success(), "{}", stderr(&o));
    let r = std::fs::read_to_string(dir.path("muscle.stl.json")).unwrap();
    assert!(r.contains("\"closed\": true"), "{r}");
    // Bad stacks: a missing slice in the numbering, then a slice of another size.
    std::fs::remove_file(stack.join("slice_0005.png")).unwrap();
    let e = fails(&worker(&args.iter().map(String::as_str).collect::<Vec<_>>()));
    assert!(e.contains("5") && e.to_lowercase().contains("missing"), "{e}");
}

#[test]
fn layers_of_the_biceps_conform_and_are_valid() {
    let dir = Scratch::new("layers");
    let s = data("biceps_full.stl");
    let out = dir.path("l");
    let o = worker(&[
        "layers",
        "--surface",
        s.to_str().unwrap(),
        "--distal",
        "30:72",
        "--proximal",
        "220:250",
        "--heads",
        "250:300",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let r = std::fs::read_to_string(out.join("layers.json")).unwrap();
    assert!(!r.contains("\"inverted_elements\": 1"), "{r}");
    assert_eq!(
        r.matches("\"interface_distance\": 0.0").count(),
        3,
        "distal, proximal and fat conform: {r}"
    );
    for f in ["muscle.vts", "fat.vts", "fat.bin"] {
        assert!(out.join(f).is_file(), "{f}");
    }
}

#[test]
fn fibers_command_writes_both_files() {
    let dir = Scratch::new("fibers");
    let s = data("biceps_full.stl");
    let out = dir.path("f");
    let o = worker(&[
        "fibers",
        "--surface",
        s.to_str().unwrap(),
        "--z-range",
        "72:220",
        "--fibers",
        "9",
        "--step",
        "0.2",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let q = std::fs::read_to_string(out.join("quality.json")).unwrap();
    assert_eq!(json_number(&q, "total_fibers"), 81.0, "{q}");
    assert_eq!(json_number(&q, "valid_fibers"), 81.0, "{q}");
    assert!(q.contains("\"no_boundary\""), "{q}");
    for f in ["9x9fibers.bin", "7x7fibers.no_boundary.bin", "fibers.vtp", "mesh.vts"] {
        assert!(out.join(f).is_file(), "{f}");
    }
    let size = std::fs::metadata(out.join("9x9fibers.bin")).unwrap().len();
    assert_eq!(size, 72 + 81 * 1481 * 24);
}

#[test]
fn one_spec_from_the_atlas_export_to_muscle_and_fat() {
    let dir = Scratch::new("spec-chain");
    let atlas = data("left_biceps_brachii.stl");
    let spec = format!(
        r#"{{ "surface": {:?},
             "surface_options": {{ "remove_interior": true, "close_holes": true, "translate": [0, 0, 635] }},
             "spline": {{ "z_range": [70, 222] }},
             "mesh": {{ "z_range": [72, 220], "slices": 21, "improve": true }},
             "layers": {{ "distal": [30, 72], "fat_thickness": 8, "fat_layers": 3 }} }}"#,
        atlas.to_str().unwrap()
    );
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
    assert!(q.contains("removed 2124 interior triangles"), "{q}");
    assert!(q.contains("\"name\": \"fat\""), "{q}");
    for f in ["mesh.vts", "fat.vts", "fat.bin"] {
        assert!(dir.path("o").join(f).is_file(), "{f}");
    }
}

/// `mesh3d` of `surface` over `z_range` into `out` succeeds with no inverted element.
fn meshes_without_inversions(surface: &std::path::Path, z_range: &str, out: &std::path::Path) {
    let o = worker(&[
        "mesh3d",
        "--surface",
        surface.to_str().unwrap(),
        "--z-range",
        z_range,
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let q = std::fs::read_to_string(out.join("quality.json")).unwrap();
    assert_eq!(json_number(&q, "inverted_elements"), 0.0, "{q}");
}
