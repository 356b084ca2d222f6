//! Tests of the layers: unit tests on synthetic tubes, and the biceps
//! (`../shared/data/biceps_full.stl`): muscle belly on [72, 220] mm, distal tendon on
//! [30, 72] sharing the muscle's bottom slice, proximal trunk on [220, 250] sharing its top
//! slice, the two heads on [250, 300] split by the original's plane, and a 10 mm fat layer.
//!
//! The distal tendon starts at 30 mm, not at the original's 10 mm: below z ≈ 30 its
//! horizontal sections are flat and zigzag (isoperimetric ratio 4πA/P² = 0.32 at z = 10,
//! 0.55 at 28.6, 0.84 at 41; ~40 % reflex vertices; the tendon leans ~28° from z), and an
//! 11 × 11 grid (needed to share the muscle's slice) keeps 3 inverted hexahedra on [10, 72]
//! even with 40 boundary smoothing passes (measured; 0 on [30, 72]).
//!
//! The heads only separate at z ≈ 265.5 (one loop at 265, two at 266; measured), so below
//! that the split plane cuts the single loop and each head's slice is its capped half; the
//! trunk [220, 250] stays one tube so it can share the muscle's single top slice. The
//! heads' bottom slices together cover the trunk's top slice (they partition it along the
//! plane), without sharing nodes.

use super::*;
use crate::pipeline::{MeshParams, MeshResult, mesh3d};
use crate::progress::Silent;
use crate::surface::{Surface, SurfaceParams, from_triangles};
use crate::synth::{MuscleShape, Resolution};
use myomesh_proto::fibers::FiberFile;
use myomesh_proto::spec::{Domain, MeshSpec, Triangulation};
use std::path::PathBuf;
use std::sync::OnceLock;

fn spec(z_range: [f64; 2], slices: usize) -> MeshSpec {
    MeshSpec {
        z_range,
        slices,
        points_per_ring: 40,
        grid: 11,
        triangulation: Triangulation::Fan,
        domain: Domain::Circle2,
        improve: true,
        ..MeshSpec::default()
    }
}

fn biceps() -> &'static (Surface, MeshResult) {
    static CELL: OnceLock<(Surface, MeshResult)> = OnceLock::new();
    CELL.get_or_init(|| {
        let path =
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/biceps_full.stl");
        let stl = myomesh_proto::stl::read_stl_file(&path, Default::default()).unwrap();
        let surface = from_triangles(&stl.triangles, &SurfaceParams::default()).unwrap();
        let muscle =
            mesh3d(&surface, &spec([72.0, 220.0], 21), &MeshParams::default(), &Silent).unwrap();
        (surface, muscle)
    })
}

/// Tendons: no grid improvement (measured: it leaves more inverted quads on these thin
/// sections than it removes) and 40 boundary smoothing passes.
fn tendon_spec(
    name: &str,
    mesh: MeshSpec,
    attach: Attach,
    split: Option<SplitPlane>,
) -> TendonSpec {
    let mesh = MeshSpec { improve: false, ..mesh };
    TendonSpec {
        name: name.to_string(),
        mesh,
        attach,
        split,
        boundary_smoothing: 40,
        ..TendonSpec::default()
    }
}

fn report(t: &TendonTube) {
    eprintln!(
        "{}: {}×{}×{} nodes, min SJ {:.4}, mean SJ {:.4}, inverted {}, interface {:?}, {:.3} s, \
         warnings {}",
        t.name,
        t.mesh.nx,
        t.mesh.ny,
        t.mesh.nz,
        t.quality.min_scaled_jacobian,
        t.quality.mean_scaled_jacobian,
        t.quality.inverted_elements,
        t.interface.map(|i| i.max_distance),
        t.seconds,
        t.warnings.len()
    );
}

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("myomesh-layers-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn ring_indices_go_around_once() {
    let r = ring_indices(4, 3);
    assert_eq!(r.len(), 2 * 3 + 2 * 2);
    assert_eq!(r[0], (0, 0));
    assert_eq!(r[3], (3, 0));
    assert_eq!(r[5], (3, 2));
    assert_eq!(r[9], (0, 1));
    let mut sorted = r.clone();
    sorted.sort();
    sorted.dedup();
    assert_eq!(sorted.len(), r.len());
}

#[test]
fn fat_layer_on_a_synthetic_muscle_has_the_thickness_and_conforms() {
    let s = MuscleShape::fusiform().surface(Resolution::default());
    let (z0, z1) = s.z_range();
    let m = mesh3d(&s, &spec([z0 + 10.0, z1 - 10.0], 9), &MeshParams::default(), &Silent).unwrap();
    let fat = fat_layer(&m.mesh, &FatParams::default()).unwrap();
    assert_eq!((fat.ns, fat.nl, fat.nz), (40, 5, 9));
    assert_eq!(fat.interface_distance, 0.0);
    assert_eq!(fat.quality.inverted_elements, 0);
    for k in 0..fat.nz {
        for s in 0..fat.ns {
            let d = (fat.node(s, 4, k) - fat.node(s, 0, k)).norm();
            assert!((d - 10.0).abs() < 1e-9, "{d}");
        }
    }
}

#[test]
fn bad_fat_parameters_are_errors() {
    let s = MuscleShape::fusiform().surface(Resolution::default());
    let (z0, z1) = s.z_range();
    let m = mesh3d(&s, &spec([z0 + 10.0, z1 - 10.0], 3), &MeshParams::default(), &Silent).unwrap();
    for p in [
        FatParams { thickness: f64::NAN, ..FatParams::default() },
        FatParams { thickness: -1.0, ..FatParams::default() },
        FatParams { layers: 0, ..FatParams::default() },
    ] {
        let e = fat_layer(&m.mesh, &p).unwrap_err();
        assert!(matches!(e, LayerError::InvalidParam { .. }), "{e}");
    }
    // Far thicker than the muscle's concavity allows is refused, not returned tangled.
    let grooved = MuscleShape::grooved().surface(Resolution::default());
    let (z0, z1) = grooved.z_range();
    let g = mesh3d(&grooved, &spec([z0 + 10.0, z1 - 10.0], 3), &MeshParams::default(), &Silent)
        .unwrap();
    let p = FatParams { thickness: 500.0, max_smoothing_passes: 8, ..FatParams::default() };
    match fat_layer(&g.mesh, &p) {
        Err(LayerError::FatInvalid { .. }) => {}
        Ok(f) => assert_eq!(f.quality.inverted_elements, 0),
        Err(e) => panic!("{e}"),
    }
}

#[test]
fn self_intersection_finds_a_bow_tie() {
    use crate::geom::Point2;
    let bow = [Point2::new(0., 0.), Point2::new(1., 1.), Point2::new(1., 0.), Point2::new(0., 1.)];
    assert!(fat::self_intersection(&bow).is_some());
    let sq = [Point2::new(0., 0.), Point2::new(1., 0.), Point2::new(1., 1.), Point2::new(0., 1.)];
    assert_eq!(fat::self_intersection(&sq), None);
}

#[test]
fn attaching_without_a_muscle_or_with_a_split_is_an_error() {
    let (surface, muscle) = biceps();
    let t = tendon_spec("t", spec([10.0, 72.0], 5), Attach::MuscleBottom, None);
    assert!(matches!(tendon(surface, &t, None), Err(LayerError::MissingMuscle(_))));
    let t = tendon_spec(
        "t",
        spec([220.0, 300.0], 5),
        Attach::MuscleTop,
        Some(SplitPlane::biceps_proximal()),
    );
    assert!(matches!(tendon(surface, &t, Some(muscle)), Err(LayerError::SplitAttached)));
    // A grid that differs from the muscle's cannot share its slice.
    let t = tendon_spec(
        "t",
        MeshSpec { grid: 9, points_per_ring: 32, ..spec([10.0, 72.0], 5) },
        Attach::MuscleBottom,
        None,
    );
    let e = tendon(surface, &t, Some(muscle)).unwrap_err();
    assert!(matches!(e, LayerError::InterfaceMismatch { .. }), "{e}");
}

#[test]
fn biceps_distal_tendon_shares_the_muscles_bottom_slice() {
    let (surface, muscle) = biceps();
    let t = tendon_spec("tendon1", spec([30.0, 72.0], 7), Attach::MuscleBottom, None);
    let mesh = tendon(surface, &t, Some(muscle)).unwrap();
    assert_eq!(mesh.tubes.len(), 1);
    let tube = &mesh.tubes[0];
    report(tube);
    tube.mesh.sanity_check().unwrap();
    let i = tube.interface.unwrap();
    assert_eq!((i.tendon_slice, i.muscle_slice), (6, 0));
    assert_eq!(i.max_distance, 0.0);
    assert_eq!(interface_distance(&tube.mesh, 6, &muscle.mesh, 0).unwrap(), 0.0);
    // Without boundary smoothing the zigzag of the sections inverts elements: refused.
    let raw = TendonSpec { boundary_smoothing: 0, ..t };
    let e = tendon(surface, &raw, Some(muscle)).unwrap_err();
    assert!(matches!(e, LayerError::Inverted { .. }), "{e}");
    assert_eq!(tube.quality.inverted_elements, 0);
    assert!(tube.quality.min_scaled_jacobian > 0.0);
}

#[test]
fn biceps_proximal_trunk_and_two_heads() {
    let (surface, muscle) = biceps();
    let trunk = tendon_spec("tendon2", spec([220.0, 250.0], 7), Attach::MuscleTop, None);
    let trunk = tendon(surface, &trunk, Some(muscle)).unwrap();
    let tube = &trunk.tubes[0];
    report(tube);
    let i = tube.interface.unwrap();
    assert_eq!((i.tendon_slice, i.muscle_slice), (0, 20));
    assert_eq!(i.max_distance, 0.0);
    assert_eq!(tube.quality.inverted_elements, 0);

    let heads = tendon_spec(
        "tendon2",
        spec([250.0, 300.0], 11),
        Attach::Free,
        Some(SplitPlane::biceps_proximal()),
    );
    let heads = tendon(surface, &heads, None).unwrap();
    assert_eq!(heads.tubes.len(), 2);
    let names: Vec<&str> = heads.tubes.iter().map(|t| t.name.as_str()).collect();
    assert_eq!(names, ["tendon2a", "tendon2b"]);
    let plane = SplitPlane::biceps_proximal();
    for (t, sign) in heads.tubes.iter().zip([1.0, -1.0]) {
        report(t);
        t.mesh.sanity_check().unwrap();
        assert_eq!(t.quality.inverted_elements, 0, "{}", t.name);
        assert!(t.quality.min_scaled_jacobian > 0.0);
        // Every node lies on the tube's side of the plane (up to rounding of the cap).
        for p in &t.mesh.nodes {
            let [a, b, d] = plane.line_at(p.z).unwrap();
            assert!(sign * (a * p.x + b * p.y - d) <= 1e-9, "{} {p:?}", t.name);
        }
    }
    // The heads' bottom slices partition the trunk's top slice: their areas add up to it.
    let area = |m: &crate::stack::HexMesh, k: usize| {
        let r: Vec<_> = ring_indices(m.nx, m.ny)
            .iter()
            .map(|&(i, j)| {
                let p = m.node(i, j, k);
                crate::geom::Point2::new(p.x, p.y)
            })
            .collect();
        crate::geom::polygon_area(&r).abs()
    };
    let top = area(&tube.mesh, tube.mesh.nz - 1);
    let halves = area(&heads.tubes[0].mesh, 0) + area(&heads.tubes[1].mesh, 0);
    assert!((halves / top - 1.0).abs() < 0.02, "{halves} vs {top}");
}

#[test]
fn biceps_fat_layer_covers_all_four_sides_and_files_read_back() {
    let (surface, muscle) = biceps();
    let fat = fat_layer(&muscle.mesh, &FatParams::default()).unwrap();
    eprintln!(
        "fat: {}×{}×{} nodes, min SJ {:.4}, mean SJ {:.4}, inverted {}, passes {}, {:.3} s",
        fat.ns,
        fat.nl,
        fat.nz,
        fat.quality.min_scaled_jacobian,
        fat.quality.mean_scaled_jacobian,
        fat.quality.inverted_elements,
        fat.smoothing_passes,
        fat.seconds
    );
    assert_eq!((fat.ns, fat.nl, fat.nz), (40, 5, 21));
    assert_eq!(fat.interface_distance, 0.0);
    assert_eq!(fat_interface_distance(&muscle.mesh, &fat).unwrap(), 0.0);
    assert_eq!(fat.quality.inverted_elements, 0);
    assert!(fat.quality.min_scaled_jacobian > 0.0);

    let dir = temp_dir("fat");
    let files = write_fat(&dir, "biceps_fat", &fat, 0).unwrap();
    assert_eq!(files.len(), 2);
    let f = FiberFile::read(&files[1]).unwrap();
    assert_eq!((f.nx(), f.ny(), f.n_points()), (41, 5, 21));
    for k in [0, 10, 20] {
        for l in 0..5 {
            for s in 0..=40 {
                let p = fat.node(s, l, k);
                assert_eq!(f.point(s, l, k), [p.x, p.y, p.z]);
            }
        }
    }
    let vts = std::fs::read_to_string(&files[0]).unwrap();
    assert!(vts.contains("WholeExtent=\"0 40 0 4 0 20\""), "{}", &vts[..300]);

    let t = tendon_spec("tendon1", spec([30.0, 72.0], 7), Attach::MuscleBottom, None);
    let mesh = tendon(surface, &t, Some(muscle)).unwrap();
    let files = write_tendon(&dir, &mesh, 0).unwrap();
    let f = FiberFile::read(&files[1]).unwrap();
    assert_eq!((f.nx(), f.ny(), f.n_points()), (11, 11, 7));
    // The tendon file's top points are the muscle's bottom slice.
    for j in 0..11 {
        for i in 0..11 {
            let p = muscle.mesh.node(i, j, 0);
            assert_eq!(f.point(i, j, 6), [p.x, p.y, p.z]);
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
