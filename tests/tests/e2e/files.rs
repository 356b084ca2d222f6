//! Issue 10: the fiber-file toolbox on the shared `box1.bin` and every mesh format read back
//! by independent readers (`tests/tools/read_meshes.py`: meshio for .vtu/.msh/.inp, the
//! stdlib XML parser for .vts) — counts, coordinates, node ordering and positive Jacobians.
//! meshio must be installed (`pip install meshio`); without it the test fails and says so.

use myomesh_proto::fibers::FiberFile;
use myomesh_tests::{Scratch, data};
use myomesh_worker::toolbox::examine::{ExamineParams, examine};
use myomesh_worker::toolbox::export::{fibers_to_vtk, write_sampled};
use myomesh_worker::toolbox::refine::refine;
use myomesh_worker::toolbox::sample::SampleParams;
use myomesh_worker::toolbox::transform::{Transform, transform};
use std::path::{Path, PathBuf};
use std::process::Command;

fn read_meshes(bin: &Path, strides: &str, files: &[PathBuf]) -> String {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/read_meshes.py");
    let out = Command::new("python3")
        .arg(&script)
        .arg(bin)
        .arg(strides)
        .args(files)
        .output()
        .expect("python3 is needed for the independent read-back of the mesh formats");
    assert!(
        out.status.success(),
        "independent reader rejected the files (meshio missing? `pip install meshio`):\n{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("utf-8")
}

#[test]
fn refined_box_in_every_format_reads_back() {
    let dir = Scratch::new("files");
    let fine = dir.path().join("fine.bin");
    let info = refine(&data("box1.bin"), 3, &fine, 1).unwrap();
    assert_eq!((info.nx, info.ny, info.n_points), (17, 17, 13));
    let f = FiberFile::read(&fine).unwrap();
    assert_eq!(f.n_fibers(), 289);

    let report = examine(&fine, &ExamineParams { pictures: None, png_size: 64 }).unwrap();
    assert_eq!((report.valid_fibers, report.folded_quads), (289, 0));
    // A box: every quad corner is a right angle.
    assert!(report.angle_variance < 1e-20, "{}", report.angle_variance);

    let mut files = Vec::new();
    for name in ["fibers.vtu", "fibers.vts"] {
        let out = dir.path().join(name);
        fibers_to_vtk(&fine, &out).unwrap();
        files.push(out);
    }
    for (quadratic, prefix) in [(false, "lin"), (true, "quad")] {
        for ext in ["vtu", "msh", "inp"] {
            let out = dir.path().join(format!("{prefix}.{ext}"));
            let params = SampleParams { strides: [2, 2, 2], quadratic, ..SampleParams::default() };
            let s = write_sampled(&fine, &params, &out).unwrap();
            assert_eq!(s.non_positive, 0);
            files.push(out);
        }
    }
    let summary = read_meshes(&fine, "2,2,2", &files);
    let checked = summary.lines().filter(|l| l.starts_with('{')).count();
    assert_eq!(checked, files.len(), "{summary}");
    assert!(summary.contains(&format!("\"points\": {}", 289 * 13)), "{summary}");

    // A mirrored grid (left-handed i, j, k) still gives positive cells in every format.
    let mirrored = dir.path().join("mirrored.bin");
    transform(&fine, Transform::ReverseX, &mirrored, 1).unwrap();
    let mut files = vec![dir.path().join("fibers_m.vtu")];
    fibers_to_vtk(&mirrored, &files[0]).unwrap();
    for (quadratic, name) in [(false, "lin_m.msh"), (true, "quad_m.vtu"), (true, "quad_m.inp")] {
        let out = dir.path().join(name);
        let params = SampleParams { strides: [3, 2, 3], quadratic, ..SampleParams::default() };
        write_sampled(&mirrored, &params, &out).unwrap();
        files.push(out);
    }
    read_meshes(&mirrored, "3,2,3", &files);
}

#[test]
fn partitioned_meshes_cover_the_file() {
    let dir = Scratch::new("files-partitioned");
    let fine = dir.path().join("fine.bin");
    refine(&data("box1.bin"), 3, &fine, 1).unwrap();
    let out = dir.path().join("meshes.json");
    let params = SampleParams { strides: [2, 2, 2], subdomains: [2, 2, 1], ..Default::default() };
    let info = write_sampled(&fine, &params, &out).unwrap();
    assert_eq!(info.subdomains, 4);
    let text = std::fs::read_to_string(&out).unwrap();
    // Elements of the subdomains add up to the serial mesh's 8 × 8 × 6.
    let parts = myomesh_worker::toolbox::sample::sample(&fine, &params).unwrap();
    let ex: usize =
        parts.meshes.iter().filter(|m| m.coordinates[1] == 0).map(|m| m.n_elements[0]).sum();
    let ey: usize =
        parts.meshes.iter().filter(|m| m.coordinates[0] == 0).map(|m| m.n_elements[1]).sum();
    assert_eq!((ex, ey, parts.meshes[0].n_elements[2]), (8, 8, 6));
    assert!(text.contains("nodePositions") && text.contains("nElements"));
}
