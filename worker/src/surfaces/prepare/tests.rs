//! Tests of the `prepare` stage: a synthetic cube with an interior face, transforms, and the
//! shared biceps data (ref §7) with the original's counts.

use super::*;
use crate::geom::{Point3, Vector3};
use crate::surface::{SoupTriangle, from_triangles};
use crate::synth::{MuscleShape, Resolution};

use myomesh_proto::test_support::data_file as shared;

fn read(name: &str, params: &SurfaceParams) -> Surface {
    let soup = myomesh_proto::stl::read_stl_file(&shared(name), Default::default())
        .unwrap_or_else(|e| panic!("{name}: {e}"))
        .triangles;
    from_triangles(&soup, params).unwrap()
}

fn left_biceps() -> Surface {
    read("left_biceps_brachii.stl", &SurfaceParams::default())
}

/// `biceps_full.stl` moved back to left_biceps' position (−635 mm in z, ref §7).
fn biceps_full_shifted() -> Surface {
    let shift = SurfaceParams { translate: Vector3::new(0.0, 0.0, -635.0), ..Default::default() };
    read("biceps_full.stl", &shift)
}

/// The unit cube as two stacked boxes [0,1]²×[0,½] and [0,1]²×[½,1], outward, with the
/// shared face z = ½ (two triangles) inside: like an exported two-element mesh.
fn cube_with_interior_face() -> Vec<SoupTriangle> {
    let p = |x: f64, y: f64, z: f64| [x, y, z];
    let mut tris = Vec::new();
    let mut quad = |a: [f64; 3], b: [f64; 3], c: [f64; 3], d: [f64; 3]| {
        tris.push([a, b, c]);
        tris.push([a, c, d]);
    };
    quad(p(0., 0., 0.), p(0., 1., 0.), p(1., 1., 0.), p(1., 0., 0.)); // bottom, −z
    quad(p(0., 0., 1.), p(1., 0., 1.), p(1., 1., 1.), p(0., 1., 1.)); // top, +z
    for (z0, z1) in [(0.0, 0.5), (0.5, 1.0)] {
        quad(p(0., 0., z0), p(1., 0., z0), p(1., 0., z1), p(0., 0., z1)); // y = 0
        quad(p(1., 1., z0), p(0., 1., z0), p(0., 1., z1), p(1., 1., z1)); // y = 1
        quad(p(0., 1., z0), p(0., 0., z0), p(0., 0., z1), p(0., 1., z1)); // x = 0
        quad(p(1., 0., z0), p(1., 1., z0), p(1., 1., z1), p(1., 0., z1)); // x = 1
    }
    quad(p(0., 0., 0.5), p(1., 0., 0.5), p(1., 1., 0.5), p(0., 1., 0.5)); // interior
    tris
}

#[test]
fn cube_interior_face_is_removed_and_the_cube_kept() {
    let s = from_triangles(&cube_with_interior_face(), &SurfaceParams::default()).unwrap();
    assert!(s.topology().nonmanifold_edges > 0);
    let flags = interior_flags(&s, &InteriorParams::default());
    assert_eq!(flags.iter().filter(|&&f| f).count(), 2);
    assert!(flags[flags.len() - 2..].iter().all(|&f| f), "the interior face is the last two");
    let params = PrepareParams { remove_interior: true, close_holes: true, ..Default::default() };
    let (out, report) = prepare(&s, &params).unwrap();
    assert_eq!(report.removed_triangles, 2);
    assert!(report.holes.unwrap().holes.is_empty());
    let topo = out.topology();
    assert!(topo.closed && topo.consistently_oriented && topo.euler_characteristic == 2);
    assert!((out.signed_volume() - 1.0).abs() < 1e-12);
}

#[test]
fn left_biceps_reproduces_the_original_counts_and_closes() {
    let s = left_biceps();
    assert_eq!(s.triangles.len(), 5952);
    let params = PrepareParams { remove_interior: true, close_holes: true, ..Default::default() };
    let (out, report) = prepare(&s, &params).unwrap();
    assert_eq!(report.removed_triangles, 2124);
    let removed = report.after_removal.as_ref().unwrap();
    assert_eq!(
        (removed.triangles, removed.boundary_edges, removed.nonmanifold_edges),
        (3828, 30, 0)
    );
    // Measured: eight 3-edge loops and one 6-edge loop → 12 patch triangles, exactly as many
    // as biceps_full.stl adds by hand (ref §7).
    let holes = report.holes.as_ref().unwrap();
    let mut sizes: Vec<usize> = holes.holes.iter().map(|h| h.edges).collect();
    sizes.sort();
    assert_eq!(sizes, [3, 3, 3, 3, 3, 3, 3, 3, 6]);
    assert!(holes.holes.iter().all(|h| h.skipped.is_none()));
    assert!(holes.reoriented, "the biceps hull is inward-oriented");
    assert_eq!(out.triangles.len(), 3840);
    let topo = out.topology();
    assert!(topo.closed && topo.consistently_oriented, "{topo:?}");
    assert_eq!(topo.euler_characteristic, 2);
    out.sanity_check().unwrap();
    // biceps_full.stl encloses +320 360 mm³ (ref §7).
    let v = out.signed_volume();
    assert!((v - 320_360.0).abs() < 0.005 * 320_360.0, "volume {v}");
}

#[test]
fn left_biceps_matches_biceps_full() {
    let s = left_biceps();
    let params = PrepareParams { remove_interior: true, close_holes: true, ..Default::default() };
    let (out, _) = prepare(&s, &params).unwrap();
    let full = biceps_full_shifted();
    let h = hausdorff(&out, &full, &HausdorffParams::default());
    // Measured 0.0046 mm: float32 rounding of biceps_full (ref §7: vertices within 5.4e-3 mm).
    assert!(h.distance < 0.01, "{h:?}");
    let (vo, vf) = (out.signed_volume(), full.signed_volume());
    assert!((vo - vf).abs() < 1e-4 * vf, "{vo} vs {vf}");
    // Triangle for triangle: every output triangle (the 3828 kept and the 12 patches) has a
    // biceps_full triangle with the same centroid within 0.01 mm, so the least-area patches
    // are the manual repair.
    let bvh = Bvh::new(&full);
    let centroid = |s: &Surface, t: &[u32; 3]| {
        Point3::from(t.iter().map(|&v| s.vertices[v as usize].coords).sum::<Vector3>() / 3.0)
    };
    let matched = out
        .triangles
        .iter()
        .filter(|t| {
            let p = centroid(&out, t);
            let n = bvh.nearest(p).unwrap();
            (p - centroid(&full, &full.triangles[n.triangle])).norm() < 1e-2
        })
        .count();
    assert_eq!((matched, full.triangles.len()), (3840, 3840));
}

#[test]
fn removal_does_not_depend_on_scale_or_position() {
    // The original ran on the cm mesh (×0.1); relative tolerances make that irrelevant.
    for (scale, dz) in [(0.1, 0.0), (10.0, 0.0), (1.0, 635.0)] {
        let p =
            SurfaceParams { scale, translate: Vector3::new(0.0, 0.0, dz), ..Default::default() };
        let s = read("left_biceps_brachii.stl", &p);
        let n = interior_flags(&s, &InteriorParams::default()).iter().filter(|&&f| f).count();
        assert_eq!(n, 2124, "scale {scale}, dz {dz}");
    }
}

#[test]
fn seed_directions_flag_a_similar_set() {
    // The seed's text gives (±1, ±1, 1/3); the implementation used the default directions.
    let s = left_biceps();
    let p = InteriorParams { directions: SEED_DIRECTIONS, ..Default::default() };
    let seed = interior_flags(&s, &p).iter().filter(|&&f| f).count();
    let original = interior_flags(&s, &InteriorParams::default()).iter().filter(|&&f| f).count();
    eprintln!("seed directions remove {seed}, original directions {original}");
    assert!(seed.abs_diff(original) < 100, "{seed} vs {original}");
}

#[test]
fn removal_is_fast() {
    let s = left_biceps();
    let t = std::time::Instant::now();
    let n = interior_flags(&s, &InteriorParams::default()).iter().filter(|&&f| f).count();
    let secs = t.elapsed().as_secs_f64();
    assert_eq!(n, 2124);
    // Measured ≈ 0.013 s in release; the bound leaves room for a debug build and a busy box.
    assert!(secs < 5.0, "{secs} s");
}

#[test]
fn prepare_is_deterministic() {
    let s = left_biceps();
    let params = PrepareParams {
        remove_interior: true,
        close_holes: true,
        align_z: true,
        scale: 0.1,
        ..Default::default()
    };
    let (a, ra) = prepare(&s, &params).unwrap();
    let (b, rb) = prepare(&s, &params).unwrap();
    assert_eq!(a, b);
    assert_eq!(ra.transform, rb.transform);
}

#[test]
fn reported_transform_maps_input_to_output() {
    let s = MuscleShape::fusiform().surface(Resolution { around: 24, along: 20 });
    let params = PrepareParams {
        scale: 0.1,
        translate: [1.0, 2.0, 3.0],
        rotate: Some(Rotation::AxisAngle { axis: [1.0, 1.0, 0.0], degrees: 25.0, center: None }),
        align_z: true,
        ..Default::default()
    };
    let (out, report) = prepare(&s, &params).unwrap();
    for (p, q) in s.vertices.iter().zip(&out.vertices) {
        assert!((report.transform.apply(*p) - q).norm() < 1e-10);
    }
    // Aligning undoes the tilt: the axis is z again (the shape is symmetric about its axis).
    let a = report.alignment.unwrap();
    let r = report.transform.linear;
    let z = Vector3::new(r[2][0], r[2][1], r[2][2]) / 0.1;
    assert!((z.z - 1.0).abs() < 1e-6, "{a:?}");
    let back = report.transform.inverse().unwrap().apply_surface(&out);
    for (p, q) in s.vertices.iter().zip(&back.vertices) {
        assert!((p - q).norm() < 1e-9);
    }
}

#[test]
fn rotation_round_trip_through_prepare() {
    let s = MuscleShape::tilted().surface(Resolution { around: 16, along: 12 });
    let c = [10.0, -5.0, 100.0];
    let fwd = Rotation::Euler { degrees: [30.0, -20.0, 75.0], center: Some(c) };
    let (r1, _) = prepare(&s, &PrepareParams { rotate: Some(fwd), ..Default::default() }).unwrap();
    // The inverse of Rz·Ry·Rx is Rx⁻¹·Ry⁻¹·Rz⁻¹: three axis–angle steps.
    let mut back = r1;
    for (axis, deg) in [([0.0, 0.0, 1.0], -75.0), ([0.0, 1.0, 0.0], 20.0), ([1.0, 0.0, 0.0], -30.0)]
    {
        let rot = Rotation::AxisAngle { axis, degrees: deg, center: Some(c) };
        back =
            prepare(&back, &PrepareParams { rotate: Some(rot), ..Default::default() }).unwrap().0;
    }
    let err =
        s.vertices.iter().zip(&back.vertices).map(|(p, q)| (p - q).norm()).fold(0.0, f64::max);
    assert!(err < 1e-10, "{err}");
    assert!((back.signed_volume() - s.signed_volume()).abs() < 1e-8 * s.signed_volume());
}

#[test]
fn negative_scale_keeps_normals_outward() {
    let s = MuscleShape::fusiform().surface(Resolution { around: 16, along: 12 });
    let (out, _) = prepare(&s, &PrepareParams { scale: -2.0, ..Default::default() }).unwrap();
    assert!((out.signed_volume() - 8.0 * s.signed_volume()).abs() < 1e-9 * out.signed_volume());
}

#[test]
fn bad_parameters_are_errors() {
    let s = MuscleShape::fusiform().surface(Resolution { around: 8, along: 4 });
    let cases: Vec<(PrepareParams, &str)> = vec![
        (PrepareParams { scale: 0.0, ..Default::default() }, "scale"),
        (PrepareParams { translate: [0.0, f64::NAN, 0.0], ..Default::default() }, "translate.y"),
        (
            PrepareParams {
                rotate: Some(Rotation::AxisAngle { axis: [0.0; 3], degrees: 3.0, center: None }),
                ..Default::default()
            },
            "rotate",
        ),
        (
            PrepareParams {
                interior: InteriorParams { min_distance: -1.0, ..Default::default() },
                ..Default::default()
            },
            "interior.min_distance",
        ),
    ];
    for (p, want) in cases {
        match prepare(&s, &p) {
            Err(PrepareError::InvalidParams { field, .. }) => assert_eq!(field, want),
            other => panic!("{want}: {other:?}"),
        }
    }
    let empty = Surface { vertices: vec![], triangles: vec![] };
    assert!(matches!(
        prepare(&empty, &PrepareParams::default()),
        Err(PrepareError::InvalidSurface(_))
    ));
}

#[test]
fn benchmark_reports_the_figures() {
    let b =
        benchmark_left_biceps(&shared("left_biceps_brachii.stl"), Some(&shared("biceps_full.stl")))
            .unwrap();
    eprintln!("{b:#?}");
    assert_eq!(
        (b.input_triangles, b.removed, b.kept, b.holes, b.triangles_added),
        (5952, 2124, 3828, 9, 12)
    );
    assert!(b.closed && b.euler_characteristic == 2);
    assert!(b.hausdorff_to_full.unwrap().distance < 0.01);
}

#[test]
fn interior_removal_never_opens_a_closed_manifold() {
    // Issue 9: on the closed biceps_full.stl the four-ray rule alone flags real triangles in
    // the deep folds (13, measured) and removing them opened the surface (χ = −9). Only
    // flagged triangles connected to a non-manifold edge are removed, so nothing goes here.
    let full = biceps_full_shifted();
    let flagged = interior_flags(&full, &InteriorParams::default()).iter().filter(|&&f| f).count();
    assert!(flagged > 0, "the rule alone flags triangles of the closed surface");
    let params = PrepareParams { remove_interior: true, ..Default::default() };
    let (out, report) = prepare(&full, &params).unwrap();
    assert_eq!(report.removed_triangles, 0);
    let topo = out.topology();
    assert!(topo.closed && topo.consistently_oriented && topo.euler_characteristic == 2);
    assert_eq!(out.triangles.len(), full.triangles.len());
}
