//! Issue 10: the fiber-file toolbox on the shared `box1.bin` and every mesh format read back
//! by independent readers (`tests/tools/read_meshes.py`: meshio for .vtu/.msh/.inp/.xdmf,
//! the `vtk` package for .vts/.vtp/.vtu/.xdmf, `gmsh` for .msh, the stdlib XML parser for
//! .vts) — counts, coordinates, node ordering, groups and positive Jacobians.
//! meshio, h5py (meshio's XDMF reader imports it) and vtk must be installed
//! (`deploy/install-deps.sh`); without them the test fails and says so. Without gmsh the
//! reader prints "SKIP gmsh: …" and checks the .msh files with meshio only.

use myomesh_proto::fibers::FiberFile;
use myomesh_tests::{Scratch, data};
use myomesh_worker::toolbox::examine::{ExamineParams, examine};
use myomesh_worker::toolbox::export::{
    PartFile, fibers_to_vtk, write_sampled, write_sampled_parts,
};
use myomesh_worker::toolbox::refine::refine;
use myomesh_worker::toolbox::sample::SampleParams;
use myomesh_worker::toolbox::transform::{Transform, transform};
use std::path::{Path, PathBuf};
use std::process::Command;

fn read_meshes(bin: &Path, strides: &str, files: &[PathBuf]) -> String {
    read_meshes_parts(bin, strides, &[], files)
}

fn read_meshes_parts(bin: &Path, strides: &str, parts: &[PartFile], files: &[PathBuf]) -> String {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/read_meshes.py");
    let mut cmd = Command::new("python3");
    cmd.arg(&script).arg(bin).arg(strides);
    for p in parts {
        cmd.arg("--part").arg(format!("{}={}", p.name, p.path.display()));
    }
    let out = cmd
        .args(files)
        .output()
        .expect("python3 is needed for the independent read-back of the mesh formats");
    assert!(
        out.status.success(),
        "independent reader rejected the files (meshio/vtk missing? deploy/install-deps.sh):\n{}{}",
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
    for name in ["fibers.vtu", "fibers.vts", "fibers.vtp"] {
        let out = dir.path().join(name);
        fibers_to_vtk(&fine, &out).unwrap();
        files.push(out);
    }
    for (quadratic, prefix) in [(false, "lin"), (true, "quad")] {
        for ext in ["vtu", "msh", "inp", "xdmf"] {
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

    // Muscle + tendon + fat in one file per format: one group each (a shifted copy stands in
    // for a tendon tube's .bin from `layers`, a scaled one for the fat layer's).
    let tendon = dir.path().join("tendon.bin");
    transform(&fine, Transform::Translate([0.0, 0.0, -20.0]), &tendon, 1).unwrap();
    let fat = dir.path().join("fat.bin");
    transform(&fine, Transform::Scale(1.5), &fat, 1).unwrap();
    let parts = [
        PartFile { name: "tendon_distal".into(), path: tendon },
        PartFile { name: "fat".into(), path: fat },
    ];
    let mut files = Vec::new();
    for (quadratic, prefix) in [(false, "parts_lin"), (true, "parts_quad")] {
        for ext in ["vtu", "msh", "inp", "xdmf"] {
            let out = dir.path().join(format!("{prefix}.{ext}"));
            let params = SampleParams { strides: [2, 2, 2], quadratic, ..SampleParams::default() };
            let s = write_sampled_parts(&fine, &params, &parts, &out).unwrap();
            assert_eq!((s.non_positive, s.cells), (0, if quadratic { 3 * 48 } else { 3 * 384 }));
            files.push(out);
        }
    }
    let summary = read_meshes_parts(&fine, "2,2,2", &parts, &files);
    assert_eq!(summary.matches("\"tendon_distal\", \"fat\"").count(), files.len(), "{summary}");

    // A mirrored grid (left-handed i, j, k) still gives positive cells in every format.
    let mirrored = dir.path().join("mirrored.bin");
    transform(&fine, Transform::ReverseX, &mirrored, 1).unwrap();
    let mut files = vec![dir.path().join("fibers_m.vtu")];
    fibers_to_vtk(&mirrored, &files[0]).unwrap();
    for (quadratic, name) in
        [(false, "lin_m.msh"), (true, "quad_m.vtu"), (true, "quad_m.inp"), (true, "quad_m.xdmf")]
    {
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
