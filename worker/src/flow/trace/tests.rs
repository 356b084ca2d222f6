//! Tests of the tracer with known streamlines: vertical lines on straight and distorted
//! boxes, helices for Euler vs RK4, terminations, search counters and the repair rule.

use super::field::ElementBasis;
use super::*;
use crate::geom::Vector3;
use crate::stack::HexMesh;

/// The box [0,hi₀] × [0,hi₁] × [0,hi₂] with n₀ × n₁ × n₂ nodes.
fn box_mesh(n: [usize; 3], hi: [f64; 3]) -> HexMesh {
    let mut nodes = Vec::new();
    for k in 0..n[2] {
        for j in 0..n[1] {
            for i in 0..n[0] {
                let t = [i, j, k].map(|c| c as f64);
                nodes.push(Point3::new(
                    hi[0] * t[0] / (n[0] - 1) as f64,
                    hi[1] * t[1] / (n[1] - 1) as f64,
                    hi[2] * t[2] / (n[2] - 1) as f64,
                ));
            }
        }
    }
    HexMesh { nx: n[0], ny: n[1], nz: n[2], nodes }
}

/// Moves every interior node by up to `amp` × the node spacing, sinusoidally in all three
/// coordinates: the cells become non-affine (curved faces for Q2), the boundary stays a box.
fn distort(m: &HexMesh, amp: f64) -> HexMesh {
    let mut out = m.clone();
    let n = [m.nx, m.ny, m.nz];
    let (lo, hi) = (m.nodes[0], m.nodes[m.nodes.len() - 1]);
    let h = [0, 1, 2].map(|a| (hi[a] - lo[a]) / (n[a] - 1) as f64);
    for k in 1..m.nz - 1 {
        for j in 1..m.ny - 1 {
            for i in 1..m.nx - 1 {
                let p = m.node(i, j, k);
                let q = m.index(i, j, k);
                let s = [
                    (p.y * 5.0 + p.z * 2.0).sin(),
                    (p.z * 3.0 + p.x * 4.0).sin(),
                    (p.x * 6.0 + p.y * 2.0).sin(),
                ];
                for a in 0..3 {
                    out.nodes[q][a] += amp * h[a] * s[a];
                }
            }
        }
    }
    out
}

fn params(integrator: Integrator, step: f64) -> TraceParams {
    TraceParams { integrator, step, threads: 1, ..TraceParams::default() }
}

fn values(m: &HexMesh, f: impl Fn(Point3) -> f64) -> Vec<f64> {
    m.nodes.iter().map(|&p| f(p)).collect()
}

/// Seeds on an n × n grid over [a,b]² at height z, index j·n + i.
fn seed_grid(n: usize, a: f64, b: f64, z: f64) -> Vec<Point3> {
    let t = |c: usize| a + (b - a) * c as f64 / (n - 1) as f64;
    (0..n * n).map(|q| Point3::new(t(q % n), t(q / n), z)).collect()
}

fn max_sideways(line: &Streamline, seed: Point3) -> f64 {
    line.points.iter().map(|p| (p.x - seed.x).hypot(p.y - seed.y)).fold(0.0, f64::max)
}

#[test]
fn basis_is_a_partition_of_unity() {
    let m = box_mesh([5, 5, 5], [1.0, 1.0, 1.0]);
    for order in [Order::Q1, Order::Q2] {
        for xi in [[0.0, 0.0, 0.0], [0.3, 0.7, 0.1], [1.0, 0.5, 0.25]] {
            let b = ElementBasis::new(&m, order, [1, 0, 1], xi).unwrap();
            let sum: f64 = b.value[..b.n].iter().sum();
            assert!((sum - 1.0).abs() < 1e-14);
            for s in 0..3 {
                let d: f64 = b.grad[..b.n].iter().map(|g| g[s]).sum();
                assert!(d.abs() < 1e-13);
            }
        }
    }
    assert!(ElementBasis::new(&m, Order::Q2, [2, 0, 0], [0.5; 3]).is_none());
}

#[test]
fn isoparametric_elements_reproduce_linear_fields_on_distorted_meshes() {
    let m = distort(&box_mesh([5, 7, 9], [1.0, 1.5, 2.0]), 0.3);
    let a = Vector3::new(0.3, -1.2, 0.7);
    let p = values(&m, |x| a.dot(&x.coords) + 2.0);
    let grads: Vec<Vector3> = m.nodes.iter().map(|x| Vector3::new(x.y, 2.0 * x.z, -x.x)).collect();
    for order in [Order::Q1, Order::Q2] {
        let s = SolutionGradient::new(&m, order, p.clone()).unwrap();
        let g = NodalGradientField::new(&m, order, grads.clone()).unwrap();
        let dims = order.cells(&m);
        for (q, xi) in [[0.1, 0.2, 0.3], [0.9, 0.5, 0.0], [0.5, 0.5, 0.5]].iter().enumerate() {
            let cell = [q % dims[0], (q + 1) % dims[1], (2 * q) % dims[2]];
            assert!((s.gradient(cell, *xi) - a).norm() < 1e-11, "{order:?} {cell:?}");
            let x = ElementBasis::new(&m, order, cell, *xi).unwrap().point(&m);
            let want = Vector3::new(x.y, 2.0 * x.z, -x.x);
            assert!((g.gradient(cell, *xi) - want).norm() < 1e-12, "{order:?} {cell:?}");
        }
        assert!(s.gradient([99, 0, 0], [0.5; 3]).x.is_nan(), "invalid cell → NaN, no panic");
    }
}

#[test]
fn newton_inverts_distorted_elements() {
    let m = distort(&box_mesh([7, 7, 7], [1.0, 1.0, 1.0]), 0.3);
    for order in [Order::Q1, Order::Q2] {
        let geom = locate::Geometry::new(&m, order).unwrap();
        let dims = geom.dims;
        let mut stats = SearchStats::default();
        let mut hint = ([0, 0, 0], [0.5; 3]);
        for q in 0..40 {
            let cell = [q % dims[0], (q / 2) % dims[1], (q / 3) % dims[2]];
            let xi = [
                0.05 + 0.9 * ((q * 7) % 11) as f64 / 10.0,
                0.37,
                0.05 + 0.9 * ((q * 3) % 5) as f64 / 4.0,
            ];
            let x = ElementBasis::new(&m, order, cell, xi).unwrap().point(&m);
            let loc = geom.locate(x, hint, false, &NewtonParams::default(), &mut stats).unwrap();
            assert_eq!(loc.cell, cell, "{order:?} point {q}");
            assert!((0..3).all(|a| (loc.xi[a] - xi[a]).abs() < 1e-8), "{order:?} point {q}");
            hint = (loc.cell, loc.xi);
        }
        let outside = Point3::new(1.5, 0.5, 0.5);
        assert!(geom.locate(outside, hint, false, &NewtonParams::default(), &mut stats).is_none());
    }
}

#[test]
fn straight_box_gives_exact_vertical_lines() {
    let m = box_mesh([6, 6, 11], [1.0, 1.0, 2.0]);
    let field = SolutionGradient::new(&m, Order::Q1, values(&m, |x| x.z)).unwrap();
    let seeds = seed_grid(5, 0.1, 0.9, 1.0);
    for integrator in [Integrator::Euler, Integrator::Rk4] {
        let p = TraceParams { seed_grid: Some((5, 5)), ..params(integrator, 0.01) };
        let r = trace(&field, &seeds, &p).unwrap();
        assert_eq!(r.lines.len(), 25);
        for (line, seed) in r.lines.iter().zip(&seeds) {
            assert!(max_sideways(line, *seed) < 1e-12);
            assert_eq!((line.down, line.up), (Termination::ReachedEnd, Termination::ReachedEnd));
            assert_eq!(line.points[0].z, 0.0);
            assert_eq!(line.points.last().unwrap().z, 2.0);
            assert!((199..=203).contains(&line.points.len()), "{}", line.points.len());
            assert!(
                line.points.windows(2).all(|w| w[1].z > w[0].z && w[1].z - w[0].z <= 0.01 + 1e-12)
            );
        }
        assert_eq!(r.stats.global_searches, 0);
        assert_eq!(r.stats.seed_global_searches, 1, "only the first seed, from element 0");
        assert!(r.stats.seeds_outside.is_empty());
    }
}

#[test]
fn distorted_box_keeps_vertical_lines_and_local_search() {
    let straight = box_mesh([9, 9, 13], [1.0, 1.0, 2.0]);
    let m = distort(&straight, 0.3);
    let seeds = seed_grid(9, 0.1, 0.9, 1.03);
    let analytic = AnalyticField::new(&m, |_| Vector3::new(0.0, 0.0, 1.0));
    let q1 = SolutionGradient::new(&m, Order::Q1, values(&m, |x| x.z)).unwrap();
    let q2 = SolutionGradient::new(&m, Order::Q2, values(&m, |x| x.z)).unwrap();
    let fields: [&dyn GradientField; 3] = [&analytic, &q1, &q2];
    for (f, field) in fields.iter().enumerate() {
        for integrator in [Integrator::Euler, Integrator::Rk4] {
            let p = TraceParams { seed_grid: Some((9, 9)), ..params(integrator, 0.02) };
            let r = trace(*field, &seeds, &p).unwrap();
            for (line, seed) in r.lines.iter().zip(&seeds) {
                assert!(max_sideways(line, *seed) < 1e-9, "field {f} {integrator:?}");
                assert!(line.is_complete());
                assert_eq!(line.points[0].z, 0.0);
                assert_eq!(line.points.last().unwrap().z, 2.0);
            }
            assert_eq!(r.stats.global_searches, 0, "field {f} {integrator:?}");
            // Seeds 0.1 apart on cells 0.05–0.2 wide sometimes skip a cell: only the
            // tracing itself must stay local.
            assert!(r.stats.seed_global_searches <= 10, "{}", r.stats.seed_global_searches);
            assert!(r.stats.neighbour_hits > 0);
        }
    }
}

#[test]
fn helix_errors_show_first_and_fourth_order() {
    let rows = euler_rk4_study();
    for &(h, e, r) in &rows {
        eprintln!("h = {h:<5} euler {e:.3e} rk4 {r:.3e}");
    }
    // Observed orders between h = 0.1 and 0.01.
    let (a, b) = (rows[0], rows[rows.len() - 1]);
    let euler = (a.1 / b.1).log10();
    let rk4 = (a.2 / b.2).log10();
    assert!((0.95..1.05).contains(&euler), "Euler order {euler}");
    assert!((3.8..4.2).contains(&rk4), "RK4 order {rk4}");
    // Committed reference numbers (measured): within ±20 %.
    let reference = [
        (0.1, 4.573e-2, 5.248e-7),
        (0.05, 2.271e-2, 3.294e-8),
        (0.02, 9.007e-3, 8.498e-10),
        (0.01, 4.485e-3, 5.320e-11),
    ];
    for (row, want) in rows.iter().zip(reference) {
        assert_eq!(row.0, want.0);
        assert!((row.1 / want.1 - 1.0).abs() < 0.2, "Euler h = {}: {}", row.0, row.1);
        assert!((row.2 / want.2 - 1.0).abs() < 0.2, "RK4 h = {}: {}", row.0, row.2);
    }
}

#[test]
fn terminations() {
    let m = box_mesh([6, 6, 6], [1.0, 1.0, 1.0]);
    let seed = [Point3::new(0.5, 0.5, 0.5)];
    let sideways = AnalyticField::new(&m, |_| Vector3::new(1.0, 0.0, 0.1));
    let r = trace(&sideways, &seed, &params(Integrator::Rk4, 0.01)).unwrap();
    let l = &r.lines[0];
    assert_eq!((l.down, l.up), (Termination::LeftDomain, Termination::LeftDomain));
    assert!(l.points[0].x <= 0.01 && l.points.last().unwrap().x >= 0.99);
    assert!(l.points.iter().all(|p| (0.0..=1.0).contains(&p.x)));
    assert_eq!(r.stats.global_searches, 0, "leaving the mesh's box needs no global search");

    let zero = AnalyticField::new(&m, |_| Vector3::zeros());
    let l = &trace(&zero, &seed, &params(Integrator::Euler, 0.01)).unwrap().lines[0];
    assert_eq!(
        (l.down, l.up, l.points.len()),
        (Termination::Stagnation, Termination::Stagnation, 1)
    );

    let up = AnalyticField::new(&m, |_| Vector3::z());
    let p = TraceParams { max_steps: 5, ..params(Integrator::Rk4, 0.01) };
    let l = &trace(&up, &seed, &p).unwrap().lines[0];
    assert_eq!((l.down, l.up, l.points.len()), (Termination::MaxSteps, Termination::MaxSteps, 11));

    let nan = AnalyticField::new(&m, |_| Vector3::repeat(f64::NAN));
    let l = &trace(&nan, &seed, &params(Integrator::Rk4, 0.01)).unwrap().lines[0];
    assert_eq!(l.up, Termination::InvalidGradient);
}

#[test]
fn seeds_outside_give_one_point_lines() {
    let m = box_mesh([4, 4, 4], [1.0, 1.0, 1.0]);
    let field = AnalyticField::new(&m, |_| Vector3::z());
    let seeds =
        [Point3::new(0.5, 0.5, 0.5), Point3::new(2.0, 0.5, 0.5), Point3::new(0.5, 0.5, 1.0)];
    let r = trace(&field, &seeds, &params(Integrator::Rk4, 0.1)).unwrap();
    assert_eq!(r.stats.seeds_outside, vec![1]);
    assert_eq!(r.lines[1].points, vec![seeds[1]]);
    assert_eq!(
        (r.lines[1].down, r.lines[1].up),
        (Termination::LeftDomain, Termination::LeftDomain)
    );
    // A seed on the top plane: the up branch ends at once, the line still reaches both ends.
    assert!(r.lines[2].is_complete());
    assert_eq!(r.lines[2].points.last().unwrap().z, 1.0);
}

#[test]
fn oversized_steps_are_refused_or_counted() {
    let m = box_mesh([11, 11, 41], [1.0, 1.0, 1.0]);
    let field = AnalyticField::new(&m, |_| Vector3::z());
    let seeds = [Point3::new(0.55, 0.55, 0.5)];
    match trace(&field, &seeds, &params(Integrator::Euler, 0.1)) {
        Err(TraceError::StepTooLarge { step, min_edge }) => {
            assert_eq!(step, 0.1);
            assert!((min_edge - 0.025).abs() < 1e-12);
        }
        other => panic!("expected StepTooLarge, got {other:?}"),
    }
    let p = TraceParams { allow_large_step: true, ..params(Integrator::Euler, 0.1) };
    let r = trace(&field, &seeds, &p).unwrap();
    assert!(r.lines[0].is_complete());
    assert!(r.stats.global_searches > 0, "skipping elements needs the global search");
}

#[test]
fn bad_inputs_are_errors() {
    let even = box_mesh([4, 4, 4], [1.0, 1.0, 1.0]);
    let v = values(&even, |x| x.z);
    assert!(matches!(
        SolutionGradient::new(&even, Order::Q2, v.clone()),
        Err(FieldError::NoQuadraticElements { .. })
    ));
    assert!(matches!(
        SolutionGradient::new(&even, Order::Q1, v[1..].to_vec()),
        Err(FieldError::LengthMismatch { .. })
    ));
    let mut nan = v.clone();
    nan[3] = f64::NAN;
    assert!(matches!(
        SolutionGradient::new(&even, Order::Q1, nan),
        Err(FieldError::NonFinite { index: 3, .. })
    ));
    let field = SolutionGradient::new(&even, Order::Q1, v).unwrap();
    let seed = [Point3::new(0.5, 0.5, 0.5)];
    for bad in [
        TraceParams { step: f64::NAN, ..TraceParams::default() },
        TraceParams { step: -0.1, ..TraceParams::default() },
        TraceParams { max_steps: 0, ..TraceParams::default() },
        TraceParams {
            planes: Some(EndPlanes { z_bottom: 1.0, z_top: 0.0 }),
            ..TraceParams::default()
        },
    ] {
        assert!(
            matches!(trace(&field, &seed, &bad), Err(TraceError::InvalidParam { .. })),
            "{bad:?}"
        );
    }
    let nan_seed = [Point3::new(0.5, f64::NAN, 0.5)];
    assert_eq!(
        trace(&field, &nan_seed, &TraceParams::default()),
        Err(TraceError::NonFiniteSeed { index: 0 })
    );
    let broken = HexMesh { nx: 4, ny: 4, nz: 4, nodes: vec![] };
    let f = AnalyticField::new(&broken, |_| Vector3::z());
    assert!(matches!(
        trace(&f, &seed, &TraceParams::default()),
        Err(TraceError::Field(FieldError::BadMesh { .. }))
    ));
}

#[test]
fn thread_count_does_not_change_results() {
    let m = distort(&box_mesh([9, 9, 13], [1.0, 1.0, 2.0]), 0.3);
    let p = values(&m, |x| x.z + 0.05 * (3.0 * x.x).sin() * (2.0 * x.y).cos());
    let field = SolutionGradient::new(&m, Order::Q2, p).unwrap();
    let seeds = seed_grid(7, 0.05, 0.95, 1.0);
    let run = |threads| {
        let p = TraceParams { threads, seed_grid: Some((7, 7)), ..params(Integrator::Rk4, 0.02) };
        trace(&field, &seeds, &p).unwrap()
    };
    let serial = run(1);
    assert_eq!(serial, run(2));
    assert_eq!(serial, run(3));
}

/// Lines of the constant field (0.2, 0, 1) on a 3 × 3 seed grid: parallel slanted lines.
fn slanted_lines() -> Vec<Streamline> {
    let m = box_mesh([9, 9, 9], [2.0, 2.0, 2.0]);
    let field = AnalyticField::new(&m, |_| Vector3::new(0.2, 0.0, 1.0));
    let seeds = seed_grid(3, 0.8, 1.2, 1.0);
    trace(&field, &seeds, &params(Integrator::Rk4, 0.01)).unwrap().lines
}

#[test]
fn lines_leaving_shortly_before_an_end_are_completed_from_neighbours() {
    let exact = slanted_lines();
    let mut lines = exact.clone();
    // Centre line: cut above z = 1.96 (up) and below z = 0.03 (down); line 1: cut at z = 1.5.
    lines[4].points.retain(|p| (0.03..=1.96).contains(&p.z));
    lines[4].up = Termination::LeftDomain;
    lines[4].down = Termination::LeftDomain;
    lines[1].points.retain(|p| p.z <= 1.5);
    lines[1].up = Termination::LeftDomain;
    let n = complete_from_neighbours(&mut lines, (3, 3), &CompletionParams::default()).unwrap();
    assert_eq!(n, 2, "the centre's two ends; line 1 misses 25 % > 5 %");
    assert_eq!((lines[4].down, lines[4].up), (Termination::Completed, Termination::Completed));
    assert_eq!(lines[1].up, Termination::LeftDomain);
    let (a, b) = (&lines[4].points, &exact[4].points);
    assert_eq!(a.first().unwrap().z, 0.0);
    assert_eq!(a.last().unwrap().z, 2.0);
    assert!((a.first().unwrap() - b.first().unwrap()).norm() < 1e-9);
    assert!((a.last().unwrap() - b.last().unwrap()).norm() < 1e-9);
    assert!(a.windows(2).all(|w| w[1].z > w[0].z));
    assert_eq!(
        complete_from_neighbours(&mut lines, (2, 3), &CompletionParams::default()),
        Err(TraceError::GridMismatch { lines: 9, nx: 2, ny: 3 })
    );
}

/// Tracing speed on a 20 × 20 × 40 distorted box (run with `--ignored --nocapture`).
#[test]
#[ignore]
fn speed_on_a_20x20x40_mesh() {
    let m = distort(&box_mesh([20, 20, 40], [1.0, 1.0, 2.0]), 0.2);
    let p = values(&m, |x| x.z + 0.05 * (3.0 * x.x).sin() * (2.0 * x.y).cos());
    let field = SolutionGradient::new(&m, Order::Q1, p).unwrap();
    let seeds = seed_grid(19, 0.025, 0.975, 1.0);
    for integrator in [Integrator::Euler, Integrator::Rk4] {
        for threads in [1, 2] {
            let par =
                TraceParams { threads, seed_grid: Some((19, 19)), ..params(integrator, 0.01) };
            let t = std::time::Instant::now();
            let r = trace(&field, &seeds, &par).unwrap();
            let s = t.elapsed().as_secs_f64();
            let complete = r.lines.iter().filter(|l| l.is_complete()).count();
            eprintln!(
                "{integrator:?} threads {threads}: {} lines ({complete} complete) in {s:.3} s = {:.0} lines/s, {:.2e} steps/s; {:?}",
                r.lines.len(),
                r.lines.len() as f64 / s,
                r.stats.steps as f64 / s,
                r.stats
            );
        }
    }
}

/// The Dormand–Prince pair at fixed steps (smallest = largest step): the helix error at the
/// top plane falls with order ≥ 4 (fifth-order steps; the plane crossing on the cubic
/// Hermite dense output is fourth order).
#[test]
fn rk45_fixed_steps_converge_with_high_order() {
    let fixed = |h: f64| {
        let a = AdaptiveParams {
            tolerance: 1.0,
            max_step: Some(h),
            min_step: Some(h),
            element_faces: false,
            ..AdaptiveParams::default()
        };
        study::helix_error_with(&TraceParams {
            integrator: Integrator::Rk45,
            step: h,
            adaptive: a,
            threads: 1,
            ..TraceParams::default()
        })
    };
    let errs: Vec<(f64, f64)> = [0.1, 0.05, 0.025].iter().map(|&h| (h, fixed(h))).collect();
    for (h, e) in &errs {
        eprintln!("rk45 fixed h = {h}: {e:.3e}");
    }
    let order = (errs[0].1 / errs[2].1).log2() / 2.0;
    eprintln!("observed order {order:.2}");
    assert!(order > 3.8, "order {order}");
    assert!(errs[0].1 < 1e-6, "{errs:?}");
}

/// Error control: the helix error at the top follows the tolerance, and a looser tolerance
/// takes fewer steps.
#[test]
fn rk45_error_follows_the_tolerance() {
    let mut rows = Vec::new();
    for tol in [1e-6, 1e-8, 1e-10] {
        let p = TraceParams {
            integrator: Integrator::Rk45,
            adaptive: AdaptiveParams { tolerance: tol, ..AdaptiveParams::default() },
            threads: 1,
            ..TraceParams::default()
        };
        let (err, steps) = study::helix_error_and_steps(&p);
        eprintln!("tol {tol:.0e}: error {err:.3e} in {steps} steps");
        assert!(err < 10.0 * tol, "tol {tol}: error {err}");
        rows.push(steps);
    }
    assert!(rows[0] <= rows[1] && rows[1] < rows[2], "{rows:?}");
    // The largest step is the element edge: 2.83 units of arc need ≥ 14 steps of 0.2.
    assert!(rows[0] >= 14, "{rows:?}");
}

/// On a distorted mesh with a Q1 solution gradient (kinks at every face) the adaptive
/// streamlines stay within a small fraction of a step width of RK4's at h = 0.01, with far
/// fewer field evaluations.
#[test]
fn rk45_agrees_with_rk4_across_element_faces() {
    let m = distort(&box_mesh([10, 10, 20], [1.0, 1.0, 2.0]), 0.2);
    let p = values(&m, |x| x.z + 0.05 * (3.0 * x.x).sin() * (2.0 * x.y).cos());
    let field = SolutionGradient::new(&m, Order::Q1, p).unwrap();
    let seeds = seed_grid(5, 0.2, 0.8, 1.0);
    let rk4 = trace(&field, &seeds, &params(Integrator::Rk4, 0.01)).unwrap();
    let a = AdaptiveParams { tolerance: 1e-7, output_spacing: 0.01, ..AdaptiveParams::default() };
    let rk45 =
        trace(&field, &seeds, &TraceParams { adaptive: a, ..params(Integrator::Rk45, 0.01) })
            .unwrap();
    let mut worst: f64 = 0.0;
    for (l4, l5) in rk4.lines.iter().zip(&rk45.lines) {
        assert!(l5.points.windows(2).all(|w| w[1].z > w[0].z), "z rises monotonically");
        if !(l4.is_complete() && l5.is_complete()) {
            continue;
        }
        for q in &l4.points {
            // The adaptive line at the height of q, by linear interpolation.
            let s = l5.points.partition_point(|p| p.z < q.z).clamp(1, l5.points.len() - 1);
            let (a, b) = (l5.points[s - 1], l5.points[s]);
            let t = ((q.z - a.z) / (b.z - a.z)).clamp(0.0, 1.0);
            worst = worst.max((a + (b - a) * t - q).norm());
        }
    }
    eprintln!(
        "rk45 vs rk4: {} vs {} steps, max deviation {worst:.2e}",
        rk45.stats.steps, rk4.stats.steps
    );
    // Both against RK4 at h = 0.0005 (the reference): the kinks at the faces cost RK4 at
    // h = 0.01 about as much accuracy as the error control.
    let fine = trace(&field, &seeds, &params(Integrator::Rk4, 0.0005)).unwrap();
    let dev = |l: &Streamlines| {
        let mut w: f64 = 0.0;
        for (lf, l5) in fine.lines.iter().zip(&l.lines) {
            if !(lf.is_complete() && l5.is_complete()) {
                continue;
            }
            for q in lf.points.iter().step_by(50) {
                let s = l5.points.partition_point(|p| p.z < q.z).clamp(1, l5.points.len() - 1);
                let (a, b) = (l5.points[s - 1], l5.points[s]);
                let t = ((q.z - a.z) / (b.z - a.z)).clamp(0.0, 1.0);
                w = w.max((a + (b - a) * t - q).norm());
            }
        }
        w
    };
    let (e4, e45) = (dev(&rk4), dev(&rk45));
    eprintln!("against RK4 h = 0.0005: rk4 {e4:.2e}, rk45 {e45:.2e}");
    assert!(e45 < 1e-4 && e45 < 2.0 * e4, "rk45 {e45:.2e}, rk4 {e4:.2e}");
    let steps = (rk45.stats.steps + rk45.stats.rejected_steps, rk4.stats.steps);
    assert!(steps.0 * 5 < steps.1, "{steps:?}");
}

/// The height-matched distance between two streamlines: the largest distance from a point of
/// `a` to `b` at the same z (linear on `b`), over the points of `a` every `stride`.
fn deviation_at_z(a: &Streamline, b: &Streamline, stride: usize) -> f64 {
    let mut w: f64 = 0.0;
    for q in a.points.iter().step_by(stride) {
        let s = b.points.partition_point(|p| p.z < q.z).clamp(1, b.points.len() - 1);
        let (p0, p1) = (b.points[s - 1], b.points[s]);
        let t = ((q.z - p0.z) / (p1.z - p0.z)).clamp(0.0, 1.0);
        w = w.max((p0 + (p1 - p0) * t - q).norm());
    }
    w
}

/// The hybrid integrator on a distorted mesh with a Q1 solution gradient (a kink at every
/// face): RK4's streamlines at the same h, up to the tolerance, with far fewer field
/// evaluations — while RK4 at h itself is first order across the faces (its distance to
/// RK4 at h/8 is far larger than the hybrid's distance to it).
#[test]
fn hybrid_reproduces_rk4_across_element_faces() {
    let m = distort(&box_mesh([10, 10, 20], [1.0, 1.0, 2.0]), 0.2);
    let p = values(&m, |x| x.z + 0.05 * (3.0 * x.x).sin() * (2.0 * x.y).cos());
    let field = SolutionGradient::new(&m, Order::Q1, p).unwrap();
    let seeds = seed_grid(5, 0.2, 0.8, 1.0);
    let rk4 = trace(&field, &seeds, &params(Integrator::Rk4, 0.01)).unwrap();
    let a = AdaptiveParams {
        hybrid_tolerance: 1e-8,
        output_spacing: 0.01,
        ..AdaptiveParams::default()
    };
    let hy =
        trace(&field, &seeds, &TraceParams { adaptive: a, ..params(Integrator::Hybrid, 0.01) })
            .unwrap();
    let fine = trace(&field, &seeds, &params(Integrator::Rk4, 0.00125)).unwrap();
    let (mut to_rk4, mut rk4_error): (f64, f64) = (0.0, 0.0);
    for ((l4, lh), lf) in rk4.lines.iter().zip(&hy.lines).zip(&fine.lines) {
        assert!(lh.points.windows(2).all(|w| w[1].z > w[0].z), "z rises monotonically");
        assert_eq!((lh.down, lh.up), (l4.down, l4.up), "same terminations");
        if l4.is_complete() {
            assert_eq!(lh.points.last().unwrap().z, l4.points.last().unwrap().z);
            to_rk4 = to_rk4.max(deviation_at_z(l4, lh, 1));
            rk4_error = rk4_error.max(deviation_at_z(lf, l4, 8));
        }
    }
    let evals = (hy.stats.steps, rk4.stats.steps);
    eprintln!("hybrid vs rk4: {to_rk4:.2e} ({evals:?} steps); rk4 vs rk4 h/8: {rk4_error:.2e}");
    assert!(to_rk4 < 1e-6, "hybrid vs rk4 {to_rk4:.2e}");
    assert!(to_rk4 * 20.0 < rk4_error, "{to_rk4:.2e} vs {rk4_error:.2e}");
    assert!(evals.0 * 4 < evals.1, "{evals:?}");
}

/// The hybrid integrator on the helix (a smooth field): with a tight tolerance its error is
/// RK4's near the faces and converges with order ≈ 4 in h; with a loose one it follows the
/// tolerance.
#[test]
fn hybrid_converges_with_rk4_order_on_the_helix() {
    let run = |h: f64, tol: f64| {
        let a = AdaptiveParams { hybrid_tolerance: tol, ..AdaptiveParams::default() };
        study::helix_error_and_steps(&TraceParams {
            integrator: Integrator::Hybrid,
            step: h,
            adaptive: a,
            threads: 1,
            ..TraceParams::default()
        })
    };
    let errs: Vec<(f64, f64)> = [0.1, 0.05, 0.025].iter().map(|&h| (h, run(h, 1e-14).0)).collect();
    for (h, e) in &errs {
        eprintln!("hybrid h = {h}: {e:.3e}");
    }
    let order = (errs[0].1 / errs[2].1).log2() / 2.0;
    eprintln!("observed order {order:.2}");
    assert!(order > 3.5, "order {order}");
    let (e_loose, steps_loose) = run(0.01, 1e-6);
    let (e_tight, steps_tight) = run(0.01, 1e-9);
    eprintln!(
        "h = 0.01: tol 1e-6 {e_loose:.2e} ({steps_loose} steps), 1e-9 {e_tight:.2e} ({steps_tight})"
    );
    assert!(e_loose < 1e-5 && e_tight < 1e-8, "{e_loose:.2e} {e_tight:.2e}");
    assert!(steps_loose < steps_tight && steps_tight < 283, "{steps_loose} {steps_tight}");
}

/// Progress: the count reaches the number of streamlines; a cancelled job stops with
/// `Cancelled`.
#[test]
fn tracing_reports_progress_and_stops_when_cancelled() {
    use crate::progress::{Progress, Stage};
    use std::sync::Mutex;
    struct Log(Mutex<Vec<(usize, usize)>>, bool);
    impl Progress for Log {
        fn report(&self, stage: Stage, done: usize, total: usize) {
            assert_eq!(stage, Stage::Trace);
            self.0.lock().unwrap().push((done, total));
        }
        fn cancelled(&self) -> bool {
            self.1
        }
    }
    let m = box_mesh([5, 5, 9], [1.0, 1.0, 2.0]);
    let field = SolutionGradient::new(&m, Order::Q1, values(&m, |x| x.z)).unwrap();
    let seeds = seed_grid(4, 0.1, 0.9, 1.0);
    let log = Log(Mutex::new(Vec::new()), false);
    let r = trace_with_progress(&field, &seeds, &params(Integrator::Rk4, 0.01), &log).unwrap();
    assert_eq!(r.lines.len(), 16);
    assert_eq!(log.0.lock().unwrap().last(), Some(&(16, 16)));
    let cancelled = Log(Mutex::new(Vec::new()), true);
    // Long enough that the first report (after 0.25 s) comes before the end.
    let slow = TraceParams { threads: 2, ..params(Integrator::Rk4, 0.00002) };
    let many = seed_grid(10, 0.1, 0.9, 1.0);
    match trace_with_progress(&field, &many, &slow, &cancelled) {
        Err(TraceError::Cancelled) => {}
        other => panic!("{:?}", other.map(|r| r.lines.len())),
    }
}
