//! Alg. 2 on the real biceps: every fiber valid, inside the muscle, rising in z; files read
//! back by the proto reader and the independent Python reader; the 3D mesh sampled from the
//! fiber file consists of fiber points.

use myomesh_proto::fibers::FiberFile;
use myomesh_proto::quality::FiberReport;
use myomesh_proto::spec::{FiberSpec, JobSpec};
use myomesh_tests::{Scratch, data, read_back};
use myomesh_worker::geom::{Point2, point_in_polygon};
use myomesh_worker::job;
use myomesh_worker::progress::Silent;
use myomesh_worker::rings::{self, RingParams, ZIndex};
use std::path::Path;

/// Distance from p to the polygon's edges.
fn distance_to_polygon(p: Point2, poly: &[Point2]) -> f64 {
    let n = poly.len();
    (0..n)
        .map(|e| {
            let (a, b) = (poly[e], poly[(e + 1) % n]);
            let ab = b - a;
            let t = ((p - a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0);
            (a + ab * t - p).norm()
        })
        .fold(f64::INFINITY, f64::min)
}

fn run(n: usize, dir: &Scratch) -> FiberReport {
    let mut spec = JobSpec::new(data("biceps_full.stl").to_string_lossy());
    spec.mesh.improve = true;
    spec.output.timestamp = Some(1_700_000_000);
    // The defaults: the hybrid integrator at the seed's step 0.01 (as fast as RK4 at 0.1 was).
    spec.fibers = Some(FiberSpec { z_range: [72.0, 220.0], fibers: n, ..FiberSpec::default() });
    let out = job::run_fibers(&spec, Path::new("."), dir.path(), &Silent).unwrap();
    out.report
}

#[test]
fn biceps_fibers_are_valid_inside_and_rising() {
    let surface = {
        let stl = myomesh_proto::stl::read_stl_file(&data("biceps_full.stl"), Default::default())
            .unwrap();
        myomesh_worker::surface::from_triangles(&stl.triangles, &Default::default()).unwrap()
    };
    let zindex = ZIndex::new(&surface);
    for n in [9, 33] {
        let dir = Scratch::new(&format!("fibers-{n}"));
        let report = run(n, &dir);
        assert_eq!(report.with_boundary.total_fibers, n * n);
        assert_eq!(report.with_boundary.valid_fibers, n * n, "{report:?}");
        assert_eq!(report.no_boundary.total_fibers, (n - 2) * (n - 2));
        assert_eq!(report.with_boundary.points_per_fiber, 1481);
        let bin = dir.path().join(format!("{n}x{n}fibers.bin"));
        let f = FiberFile::read(&bin).unwrap();
        assert_eq!((f.nx(), f.ny(), f.n_points()), (n, n, 1481));
        let inner =
            FiberFile::read(&dir.path().join(format!("{m}x{m}fibers.no_boundary.bin", m = n - 2)))
                .unwrap();
        assert_eq!(inner.fiber(0, 0), f.fiber(1, 1), "the inner file holds the interior fibers");
        // Inside the muscle: at sampled levels every fiber point lies inside the STL's
        // cross-section, surface fibers on it (within 1e-6 mm).
        for k in [0, 300, 740, 1200, 1480] {
            let z = f.point(0, 0, k)[2];
            let ring =
                rings::slice_at(&surface, &zindex, k, z, &RingParams::default()).unwrap().ring;
            for j in 0..n {
                for i in 0..n {
                    let [x, y, pz] = f.point(i, j, k);
                    assert_eq!(pz, z, "all fibers share the level's z");
                    let p = Point2::new(x, y);
                    let d = distance_to_polygon(p, &ring.points);
                    assert!(
                        point_in_polygon(p, &ring.points) || d < 1e-6,
                        "fiber ({i},{j}) level {k} outside by {d}"
                    );
                }
            }
        }
        // Rising in z, and the .vtp holds the same fibers: checked by the independent reader.
        let summary = read_back(&[&bin, &dir.path().join("fibers.vtp")]);
        assert!(summary.contains("\"z_monotone\": true"), "{summary}");
        assert!(summary.contains(&format!("\"lines\": {}", n * n)), "{summary}");
        assert!(summary.contains("termination_up"), "{summary}");
        // The 3D mesh sampled from the fiber file with strides is made of fiber points.
        let mut grid = myomesh_worker::fibers::FiberGrid::new(n, n, 1481);
        for j in 0..n {
            for i in 0..n {
                let pts: Vec<_> = f
                    .fiber(i, j)
                    .iter()
                    .map(|p| myomesh_worker::geom::Point3::new(p[0], p[1], p[2]))
                    .collect();
                grid.set(i, j, &pts);
            }
        }
        let mesh = myomesh_worker::fibers::sample_mesh(&grid, [2, 2, 50]);
        mesh.sanity_check().unwrap();
        let ix = myomesh_worker::fibers::stride_indices(n, 2);
        let iz = myomesh_worker::fibers::stride_indices(1481, 50);
        let p = mesh.node(1, ix.len() - 1, 3);
        assert_eq!([p.x, p.y, p.z], f.point(ix[1], n - 1, iz[3]));
    }
}

/// The issue "Every muscle meshes cleanly": 17 × 17 fibers on the biceps have no folded or
/// degenerate quad at any level of either file, the arccos angle variance is finite, and
/// `quality.json` holds what the files give.
#[test]
fn biceps_17x17_cross_sections_have_no_folds() {
    let dir = Scratch::new("fibers-17-folds");
    let report = run(17, &dir);
    for (q, name) in [
        (&report.with_boundary, "17x17fibers.bin"),
        (&report.no_boundary, "15x15fibers.no_boundary.bin"),
    ] {
        assert_eq!((q.folded_quads, q.degenerate_quads), (0, 0), "{name}: {q:?}");
        assert!(q.angle_variance.is_finite() && q.min_corner_angle_deg > 0.0, "{q:?}");
        let f = FiberFile::read(&dir.path().join(name)).unwrap();
        let mut grid = myomesh_worker::fibers::FiberGrid::new(f.nx(), f.ny(), f.n_points());
        for j in 0..f.ny() {
            for i in 0..f.nx() {
                let pts: Vec<_> = f
                    .fiber(i, j)
                    .iter()
                    .map(|p| myomesh_worker::geom::Point3::new(p[0], p[1], p[2]))
                    .collect();
                grid.set(i, j, &pts);
            }
        }
        let back = myomesh_worker::fibers::quality(&grid);
        assert_eq!(back.angle_variance, q.angle_variance, "{name}");
        assert_eq!(back.sections.folded_quads, 0);
    }
    assert!(
        report.with_boundary.length_variance < 2.0 * report.no_boundary.length_variance,
        "{report:?}"
    );
}
