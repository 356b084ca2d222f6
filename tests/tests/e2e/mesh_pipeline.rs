//! Alg. 1 as a job: the real biceps and generated muscles, files read back by the proto
//! readers and by an independent Python reader.

use myomesh_proto::fibers::FiberFile;
use myomesh_proto::quality::MeshReport;
use myomesh_proto::spec::{Domain, JobSpec, Triangulation};
use myomesh_tests::{Scratch, data, read_back};
use myomesh_worker::job;
use myomesh_worker::progress::Silent;
use myomesh_worker::synth::{MuscleShape, Resolution};
use std::path::Path;

fn biceps_spec(t: Triangulation, d: Domain, improve: bool) -> JobSpec {
    let mut spec = JobSpec::new(data("biceps_full.stl").to_string_lossy());
    spec.mesh.triangulation = t;
    spec.mesh.domain = d;
    spec.mesh.improve = improve;
    spec.output.timestamp = Some(1_700_000_000);
    spec
}

#[test]
fn biceps_mesh_files_agree_with_each_other_and_the_report() {
    let dir = Scratch::new("biceps-files");
    let out = job::run(
        &biceps_spec(Triangulation::Fan, Domain::Circle2, false),
        Path::new("."),
        dir.path(),
        &Silent,
    )
    .unwrap();
    let bin = dir.path().join("mesh.bin");
    let vts = dir.path().join("mesh.vts");
    // The independent reader checks sizes, header and that .vts and .bin hold the same nodes.
    let summary = read_back(&[&bin, &vts]);
    assert!(summary.contains("\"vts_dims\": [11, 11, 43]"), "{summary}");
    assert!(summary.contains("opendihu binary fibers version 2"), "{summary}");
    // The proto reader: each vertical node line is one fiber.
    let f = FiberFile::read(&bin).unwrap();
    assert_eq!((f.nx(), f.ny(), f.n_points()), (11, 11, 43));
    let m = &out.result.mesh;
    for (i, j, k) in [(0, 0, 0), (5, 5, 21), (10, 3, 42)] {
        let p = m.node(i, j, k);
        assert_eq!(f.point(i, j, k), [p.x, p.y, p.z]);
    }
    let report =
        MeshReport::from_json(&std::fs::read_to_string(dir.path().join("quality.json")).unwrap())
            .unwrap();
    assert_eq!(report.nodes, [11, 11, 43]);
    assert_eq!(report.quality.inverted_elements, 0);
    assert_eq!(report.quality.slices.len(), 43);
    // Boundary nodes are the boundary points: the bottom ring's start point is node (0, 0, 0).
    let b0 = out.result.boundary[0].points[0];
    assert_eq!((m.node(0, 0, 0).x, m.node(0, 0, 0).y), (b0.x, b0.y));
}

#[test]
fn generated_muscles_mesh_without_inverted_elements() {
    let dir = Scratch::new("synth");
    for name in myomesh_worker::synth::PRESET_NAMES {
        let shape = MuscleShape::named(name).unwrap();
        let stl = dir.path().join(format!("{name}.stl"));
        myomesh_proto::stl::write_stl_file(
            &stl,
            &shape.triangles(Resolution { around: 96, along: 120 }),
            myomesh_proto::stl::StlFormat::Binary,
        )
        .unwrap();
        for t in [Triangulation::Fan, Triangulation::Cdt] {
            let mut spec = JobSpec::new(stl.to_string_lossy());
            spec.mesh.z_range = [0.05 * shape.length, 0.95 * shape.length];
            spec.mesh.triangulation = t;
            let out =
                job::run(&spec, Path::new("."), &dir.path().join(format!("{name}-{t}")), &Silent)
                    .unwrap_or_else(|e| panic!("{name} + {t}: {e}"));
            let q = &out.report.quality;
            assert_eq!(q.inverted_elements, 0, "{name} + {t}: {q:?}");
            assert!(q.min_scaled_jacobian > 0.0, "{name} + {t}");
        }
    }
}
