//! Tests of the spline stage: analytic tubes (cylinder, elliptic tube), the seam study on
//! the real biceps (committed numbers), the sampled surface's topology, the mesher on it,
//! and the typed errors.

use super::*;
use crate::geom::Vector3;
use std::f64::consts::PI;
use std::path::PathBuf;
use std::sync::OnceLock;

/// m rings × k points of the elliptic tube x = a cos θ, y = b sin θ, z ∈ [0, length],
/// θ_j = 2πj/k + phase (equidistant in angle; for a circle also in arc length).
fn elliptic_rings(a: f64, b: f64, length: f64, m: usize, k: usize) -> Vec<Vec<Point3>> {
    (0..m)
        .map(|r| {
            let z = length * r as f64 / (m - 1) as f64;
            (0..k)
                .map(|j| {
                    let t = 2.0 * PI * j as f64 / k as f64 + 0.3;
                    Point3::new(a * t.cos(), b * t.sin(), z)
                })
                .collect()
        })
        .collect()
}

/// Largest |ρ(S) − 1| over a dense grid, ρ(p) = √((x/a)² + (y/b)²): the relative radial
/// deviation of the spline from the ellipse.
fn radial_deviation(s: &TubularSpline, a: f64, b: f64) -> f64 {
    let mut worst = 0.0f64;
    for i in 0..200 {
        for j in 0..=20 {
            let p = s.eval(i as f64 / 200.0, j as f64 / 20.0);
            worst = worst.max(((p.x / a).powi(2) + (p.y / b).powi(2)).sqrt() - 1.0).abs();
        }
    }
    worst
}

#[test]
fn periodic_fit_reproduces_a_cylinder_with_a_smooth_seam() {
    let rings = elliptic_rings(20.0, 20.0, 100.0, 12, 9);
    let s = fit_rings(&rings, &SplineParams::default()).unwrap();
    assert_eq!(s.control_counts(), (8, 9));
    assert_eq!(s.degrees(), (3, 2));
    let fit = s.fit_error(&rings, &ClosestPointParams::default());
    let dev = radial_deviation(&s, 20.0, 20.0);
    let seam = s.seam_mismatch(51);
    eprintln!("cylinder: fit {fit:?}, radial deviation {dev:.3e}");
    // Cubic periodic B-spline with 8 control points through 9 points on a circle of
    // radius 20 mm: measured 6.8e-6 mm at the data (nearly interpolating) and 0.116 %
    // radial deviation between them (a polynomial spline cannot be exactly circular).
    assert!(fit.max < 1e-5 && fit.rms < 1e-5, "{fit:?}");
    assert!(dev < 1.2e-3, "radial deviation {dev}");
    assert!(seam.max_position_gap < 1e-12, "{seam:?}");
    assert!(seam.max_tangent_angle_deg < 1e-9, "{seam:?}");
    assert!(seam.max_curvature_jump < 1e-12, "{seam:?}");
    // The straight tube: z(v) linear in v up to the quadratic fit, ends exact.
    assert!((s.eval(0.3, 0.0).z - 0.0).abs() < 1e-12);
    assert!((s.eval(0.3, 1.0).z - 100.0).abs() < 1e-12);
}

#[test]
fn periodic_fit_converges_on_an_elliptic_tube() {
    // Half-axes 25 × 15 (synth::MuscleShape::elliptic). Error falls with more points and
    // control points around: measured relative radial deviation for (k, n) = (9, 8) and
    // (36, 32).
    let (a, b) = (25.0, 15.0);
    let coarse = fit_rings(&elliptic_rings(a, b, 200.0, 12, 9), &SplineParams::default()).unwrap();
    let fine_params = SplineParams {
        points: 36,
        control: ControlCounts { periodic: 32, ..Default::default() },
        ..Default::default()
    };
    let fine = fit_rings(&elliptic_rings(a, b, 200.0, 12, 36), &fine_params).unwrap();
    let (dc, df) = (radial_deviation(&coarse, a, b), radial_deviation(&fine, a, b));
    eprintln!("ellipse radial deviation: coarse {dc:.3e}, fine {df:.3e}");
    assert!(dc < 0.02, "{dc}");
    assert!(df < dc / 100.0, "{df} vs {dc}");
    for s in [&coarse, &fine] {
        let seam = s.seam_mismatch(51);
        assert!(seam.max_tangent_angle_deg < 1e-9 && seam.max_position_gap < 1e-12, "{seam:?}");
    }
}

#[test]
fn plain_fit_closes_in_position_but_kinks_triple_wrap_nearly_smooth() {
    // An off-centre ellipse so the seam is not a symmetry line.
    let rings: Vec<Vec<Point3>> = elliptic_rings(25.0, 15.0, 100.0, 12, 9)
        .into_iter()
        .map(|r| r.into_iter().map(|p| p + Vector3::new(3.0, -2.0, 0.0)).collect())
        .collect();
    let seam = |method| {
        fit_rings(&rings, &SplineParams { method, ..Default::default() }).unwrap().seam_mismatch(51)
    };
    let (plain, triple, periodic) =
        (seam(FitMethod::Plain), seam(FitMethod::TripleWrap), seam(FitMethod::Periodic));
    eprintln!("ellipse seams: plain {plain:?}\ntriple {triple:?}\nperiodic {periodic:?}");
    assert!(plain.max_position_gap < 1e-12, "{plain:?}");
    assert!(plain.max_tangent_angle_deg > 1.0, "{plain:?}");
    assert!(triple.max_tangent_angle_deg < plain.max_tangent_angle_deg / 5.0, "{triple:?}");
    assert!(periodic.max_tangent_angle_deg < 1e-9, "{periodic:?}");
}

#[test]
fn derivatives_match_finite_differences() {
    let rings = elliptic_rings(25.0, 15.0, 100.0, 12, 9);
    for method in FitMethod::ALL {
        let s = fit_rings(&rings, &SplineParams { method, ..Default::default() }).unwrap();
        let h = 1e-6;
        for &(u, v) in &[(0.37, 0.41), (0.61, 0.77), (0.13, 0.52)] {
            let d = s.derivatives(u, v);
            let fu = (s.eval(u + h, v) - s.eval(u - h, v)) / (2.0 * h);
            let fv = (s.eval(u, v + h) - s.eval(u, v - h)) / (2.0 * h);
            let fuu = (s.derivatives(u + h, v).su - s.derivatives(u - h, v).su) / (2.0 * h);
            let fuv = (s.derivatives(u, v + h).su - s.derivatives(u, v - h).su) / (2.0 * h);
            let fvv = (s.derivatives(u, v + h).sv - s.derivatives(u, v - h).sv) / (2.0 * h);
            assert!((d.su - fu).norm() < 1e-5 * (1.0 + fu.norm()), "{method:?} su");
            assert!((d.sv - fv).norm() < 1e-5 * (1.0 + fv.norm()), "{method:?} sv");
            assert!((d.suu - fuu).norm() < 1e-4 * (1.0 + fuu.norm()), "{method:?} suu");
            assert!((d.suv - fuv).norm() < 1e-4 * (1.0 + fuv.norm()), "{method:?} suv");
            assert!((d.svv - fvv).norm() < 1e-4 * (1.0 + fvv.norm()), "{method:?} svv");
        }
    }
}

#[test]
fn sampled_tube_is_closed_with_planar_caps() {
    let rings = elliptic_rings(25.0, 15.0, 100.0, 12, 9);
    let s = fit_rings(&rings, &SplineParams::default()).unwrap();
    let surf = s.to_surface(64, 40, true);
    surf.sanity_check().unwrap();
    let t = surf.topology();
    assert!(t.closed && t.consistently_oriented && t.euler_characteristic == 2, "{t:?}");
    assert_eq!(surf.vertices.len(), 64 * 40 + 2);
    assert_eq!(surf.z_range(), (0.0, 100.0));
    assert_eq!(s.cap_heights(64), (0.0, 100.0));
    // Volume close to π a b L, and positive (outward normals).
    let v = surf.signed_volume();
    let exact = PI * 25.0 * 15.0 * 100.0;
    assert!((v / exact - 1.0).abs() < 0.01, "{v} vs {exact}");
    let open = s.to_surface(64, 40, false);
    assert_eq!(open.topology().boundary_edges, 128);
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let good = elliptic_rings(20.0, 20.0, 100.0, 12, 9);
    let p = SplineParams::default();
    let mut short = good.clone();
    short[3].pop();
    assert_eq!(
        fit_rings(&short, &p),
        Err(SplineError::RingSize { ring: 3, points: 8, expected: 9 })
    );
    let mut nan = good.clone();
    nan[2][5].x = f64::NAN;
    assert_eq!(fit_rings(&nan, &p), Err(SplineError::NonFinite { ring: 2, point: 5 }));
    assert_eq!(fit_rings(&good[..1], &p), Err(SplineError::TooFewRings(1)));
    let many =
        SplineParams { control: ControlCounts { periodic: 10, ..Default::default() }, ..p.clone() };
    assert!(matches!(
        fit_rings(&good, &many),
        Err(SplineError::ControlCount { direction: "u", .. })
    ));
    let mut dup = good.clone();
    dup[4][2] = dup[4][1];
    assert_eq!(fit_rings(&dup, &p), Err(SplineError::Coincident { ring: 4 }));
    let deg = SplineParams { degree_u: 7, ..p.clone() };
    assert!(matches!(fit_rings(&good, &deg), Err(SplineError::Param { field: "degree_u", .. })));
    let surf = fit_rings(&good, &p).unwrap().to_surface(32, 20, true);
    assert!(matches!(fit_surface(&surf, (-5.0, 50.0), &p), Err(SplineError::ZRange { .. })));
    assert!(matches!(fit_surface(&surf, (50.0, 10.0), &p), Err(SplineError::ZRange { .. })));
}

/// `biceps_full.stl` (closed, mm), welded.
fn biceps() -> &'static Surface {
    static S: OnceLock<Surface> = OnceLock::new();
    S.get_or_init(|| {
        let path =
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/biceps_full.stl");
        let mesh = myomesh_proto::stl::read_stl_file(&path, Default::default())
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        crate::surface::from_triangles(&mesh.triangles, &Default::default()).unwrap()
    })
}

/// The original's range (ref §5).
const BICEPS_Z: (f64, f64) = (70.0, 222.0);

/// |measured − committed| ≤ tol · max(1, |committed|).
fn close(measured: f64, committed: f64, tol: f64) -> bool {
    (measured - committed).abs() <= tol * committed.abs().max(1.0)
}

#[test]
fn biceps_seam_study() {
    // The seed's Fig. 1.10 in numbers: 12 rings × 9 points on z ∈ [70, 222] mm, degrees
    // (3, 2), centripetal; control points 9 (plain), 25 (triple wrap), 8 (periodic) × 9.
    let rows = seam_study(biceps(), BICEPS_Z, &SplineParams::default()).unwrap();
    for r in &rows {
        eprintln!(
            "{:12} gap {:.3e} mm, angle {:.4}°, Δκ {:.3e}/mm, fit max {:.4} mm rms {:.4} mm",
            r.method.name(),
            r.seam.max_position_gap,
            r.seam.max_tangent_angle_deg,
            r.seam.max_curvature_jump,
            r.fit_max,
            r.fit_rms
        );
    }
    let methods: Vec<FitMethod> = rows.iter().map(|r| r.method).collect();
    assert_eq!(methods, FitMethod::ALL);
    let (plain, triple, periodic) = (&rows[0], &rows[1], &rows[2]);
    // Committed measurements (seed §1.3.5): (gap mm, angle °, Δκ 1/mm, fit max mm, rms mm).
    // Plain: closed by the end constraints, but the 9-control-point fit folds back at the
    // seam — the tangents are antiparallel near the top ring (118.7° at the bottom ring).
    assert!(plain.seam.max_position_gap < 1e-9, "{plain:?}");
    assert!(close(plain.seam.max_tangent_angle_deg, 179.9987, 1e-3), "{plain:?}");
    assert!(close(plain.seam.max_curvature_jump, 0.1721, 1e-2), "{plain:?}");
    assert!(close(plain.fit_max, 0.8594, 1e-3) && close(plain.fit_rms, 0.2366, 1e-3), "{plain:?}");
    // Triple wrap: a 0.29 mm gap and 0.1–1.6° over the belly, 5.7° at the top ring.
    assert!(close(triple.seam.max_position_gap, 0.2860, 1e-2), "{triple:?}");
    assert!(close(triple.seam.max_tangent_angle_deg, 5.741, 1e-2), "{triple:?}");
    assert!(close(triple.seam.max_curvature_jump, 0.01271, 1e-2), "{triple:?}");
    assert!(
        close(triple.fit_max, 2.0523, 1e-3) && close(triple.fit_rms, 0.6695, 1e-3),
        "{triple:?}"
    );
    // Periodic: continuous to rounding by construction (measured exactly 0).
    assert!(periodic.seam.max_position_gap < 1e-9, "{periodic:?}");
    assert!(periodic.seam.max_tangent_angle_deg < 1e-9, "{periodic:?}");
    assert!(periodic.seam.max_curvature_jump < 1e-9, "{periodic:?}");
    assert!(close(periodic.fit_max, 1.1792, 1e-3), "{periodic:?}");
    assert!(close(periodic.fit_rms, 0.3681, 1e-3), "{periodic:?}");
}

/// One-sided sampled distances (max, mean) between the spline tube's side and the STL on
/// [80, 210] mm: each side cropped to the range is measured against the other side whole, so
/// the crop's ragged ends do not count.
fn spline_to_stl(side: &Surface) -> ((f64, f64), (f64, f64)) {
    let p = crate::prepare::HausdorffParams::default();
    let (lo, hi) = (80.0, 210.0);
    let a = crate::prepare::hausdorff(&side.crop_z(lo, hi), biceps(), &p).a_to_b;
    let b = crate::prepare::hausdorff(&biceps().crop_z(lo, hi), side, &p).a_to_b;
    ((a.max, a.mean), (b.max, b.mean))
}

#[test]
fn biceps_spline_surface_is_closed_close_to_the_stl_and_meshes() {
    let (s, report) = fit_surface(biceps(), BICEPS_Z, &SplineParams::default()).unwrap();
    assert_eq!(report.data.len(), 12);
    assert!(report.data.iter().all(|r| r.len() == 9));
    let surf = s.to_surface(100, 100, true);
    surf.sanity_check().unwrap();
    let t = surf.topology();
    assert!(t.closed && t.consistently_oriented && t.euler_characteristic == 2, "{t:?}");
    assert_eq!(s.cap_heights(100), BICEPS_Z);
    assert_eq!(surf.z_range(), BICEPS_Z);
    let volume = surf.signed_volume();
    let ((s2t_max, s2t_mean), (t2s_max, t2s_mean)) = spline_to_stl(&s.to_surface(100, 100, false));
    eprintln!(
        "volume {volume:.0} mm³; spline→STL max {s2t_max:.3} mean {s2t_mean:.3}; STL→spline \
         max {t2s_max:.3} mean {t2s_mean:.3} mm"
    );
    assert!(close(volume, 286_434.0, 1e-4), "{volume}");
    // A 12 × 9 grid smooths the surface: mean deviations below 1 mm, a few mm at the
    // features between the 9 points per ring.
    assert!(close(s2t_max, SPLINE_TO_STL.0, 1e-2) && close(s2t_mean, SPLINE_TO_STL.1, 1e-2));
    assert!(close(t2s_max, STL_TO_SPLINE.0, 1e-2) && close(t2s_mean, STL_TO_SPLINE.1, 1e-2));

    let spec = myomesh_proto::spec::MeshSpec {
        z_range: [80.0, 210.0],
        slices: 21,
        points_per_ring: 40,
        grid: 11,
        ..Default::default()
    };
    let mesh = crate::pipeline::mesh3d(
        &surf,
        &spec,
        &crate::pipeline::MeshParams::default(),
        &crate::progress::Silent,
    )
    .unwrap();
    eprintln!(
        "mesh: min scaled Jacobian {:.4}, mean {:.4}",
        mesh.quality.min_scaled_jacobian, mesh.quality.mean_scaled_jacobian
    );
    assert_eq!(mesh.quality.inverted_elements, 0);
    assert_eq!(mesh.quality.inverted_quads, 0);
}

/// Committed (max, mean) one-sided distances of [`spline_to_stl`] for the default fit, mm.
const SPLINE_TO_STL: (f64, f64) = (5.032, 0.487);
const STL_TO_SPLINE: (f64, f64) = (5.555, 0.591);

#[test]
fn finer_grids_approach_the_stl() {
    // 24 rings × 36 points, 32 × 16 control points: the fit error falls to a quarter of a
    // millimetre, the spline→STL distance below a millimetre (measured 0.68 mm, STL→spline
    // 1.08 mm, mean 0.09 mm).
    let p = SplineParams {
        rings: 24,
        points: 36,
        control: ControlCounts { periodic: 32, v: 16, ..Default::default() },
        ..Default::default()
    };
    let (s, report) = fit_surface(biceps(), BICEPS_Z, &p).unwrap();
    let ((s2t_max, _), (t2s_max, t2s_mean)) = spline_to_stl(&s.to_surface(200, 150, false));
    eprintln!(
        "fine: fit {:?}; spline→STL {s2t_max:.3}, STL→spline {t2s_max:.3} (mean {t2s_mean:.3})",
        report.fit
    );
    assert!(
        close(report.fit.max, 0.2689, 1e-2) && close(report.fit.rms, 0.05366, 1e-2),
        "{:?}",
        report.fit
    );
    assert!(s2t_max < 1.0 && t2s_max < 1.2, "{s2t_max} {t2s_max}");
    let seam = s.seam_mismatch(101);
    assert!(seam.max_tangent_angle_deg < 1e-9, "{seam:?}");
}
