//! Tests of the Laplace stage: patch tests (Dirichlet 0/1 and Neumann reproduce linear
//! potentials exactly), manufactured-solution convergence against committed reference
//! errors, solver scaling and symmetry, error paths.

use super::multigrid::{FixedSet, MgConfig, Multigrid};
use super::stencil::Stencil;
use super::*;

/// Harmonic: Δ(eˣ cos y) = eˣ cos y − eˣ cos y = 0 and Δ(xyz) = 0.
fn exact(p: Point3) -> f64 {
    p.x.exp() * p.y.cos() + p.x * p.y * p.z
}

fn unit_box(n: usize) -> HexMesh {
    distorted_box([n, n, n], [1.0, 1.0, 1.0], 0.05)
}

/// \[0,L\] box whose nodes move tangentially to its faces:
/// x = Lₓ(u + a·sin πu·sin πv), y = L_y(v + a·sin πv·sin πw), z = L_z(w + a·sin πw·sin πu).
fn straight_box_moved_nodes(n: [usize; 3], size: [f64; 3], a: f64) -> HexMesh {
    use std::f64::consts::PI;
    let mut m = distorted_box(n, [1.0; 3], 0.0);
    for p in &mut m.nodes {
        let (su, sv, sw) = ((PI * p.x).sin(), (PI * p.y).sin(), (PI * p.z).sin());
        *p = Point3::new(
            size[0] * (p.x + a * su * sv),
            size[1] * (p.y + a * sv * sw),
            size[2] * (p.z + a * sw * su),
        );
    }
    m
}

fn params(element: Element) -> LaplaceParams {
    LaplaceParams { element, ..LaplaceParams::default() }
}

/// Deterministic pseudo-random numbers in [−1, 1) (64-bit LCG, Knuth's MMIX constants).
fn lcg(seed: &mut u64) -> f64 {
    *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    (*seed >> 11) as f64 / (1u64 << 52) as f64 - 1.0
}

#[test]
fn refine_interpolates_trilinearly() {
    let m = unit_box(3);
    assert_eq!(refine(&m, 1), m);
    let r = refine(&m, 2);
    assert_eq!((r.nx, r.ny, r.nz), (7, 7, 7));
    assert_eq!(r.node(2, 4, 6), m.node(1, 2, 3));
    let mid = (m.node(1, 1, 1).coords + m.node(2, 1, 1).coords) * 0.5;
    assert!((r.node(3, 2, 2).coords - mid).norm() < 1e-15);
    // On an affine box refinement equals the finer box.
    let a = distorted_box([2, 3, 1], [1.0, 2.0, 3.0], 0.0);
    let fine = distorted_box([6, 9, 3], [1.0, 2.0, 3.0], 0.0);
    let ra = refine(&a, 3);
    assert!(ra.nodes.iter().zip(&fine.nodes).all(|(p, q)| (p - q).norm() < 1e-14));
}

#[test]
fn dirichlet_patch_test_reproduces_z_over_height() {
    // A straight box with non-affinely displaced nodes: p = z/2 solves the continuous problem
    // (the lateral faces are vertical planes, so ∂p/∂n = 0 there) and lies in the
    // isoparametric Q1 and Q2 spaces, so it is reproduced to solver tolerance.
    let mesh = straight_box_moved_nodes([4, 6, 8], [1.0, 1.5, 2.0], 0.08);
    for element in [Element::Q1, Element::Q2] {
        let p = solve(&mesh, &params(element)).unwrap();
        for (x, v) in p.mesh.nodes.iter().zip(&p.values) {
            assert!((v - x.z / 2.0).abs() < 1e-9, "{element:?} {x} {v}");
        }
        let want = Vector3::new(0.0, 0.0, 0.5);
        for g in nodal_gradient(&p) {
            assert!((g - want).norm() < 1e-8, "{element:?} {g}");
        }
        let g = gradient_at(&p, (1, 1, 1), [0.3, 0.7, 0.1]);
        assert!((g - want).norm() < 1e-8, "{element:?} {g}");
        assert!(gradient_at(&p, (100, 0, 0), [0.5; 3]).x.is_nan());
        assert!((p.info.area_bottom - 1.5).abs() < 1e-12 && (p.info.area_top - 1.5).abs() < 1e-12);
    }
}

#[test]
fn neumann_on_a_box_is_linear_up_to_a_constant() {
    // Flux 1/A through A = 2·1 gives ∂p/∂z = 1/2; refinement 2 exercises the refined path.
    let mesh = distorted_box([2, 1, 3], [2.0, 1.0, 3.0], 0.0);
    for element in [Element::Q1, Element::Q2] {
        let prm = LaplaceParams { boundary: Boundary::Neumann, refinement: 2, ..params(element) };
        let p = solve(&mesh, &prm).unwrap();
        let mean_z = p.mesh.nodes.iter().map(|x| x.z).sum::<f64>() / p.values.len() as f64;
        for (x, v) in p.mesh.nodes.iter().zip(&p.values) {
            assert!((v - (x.z - mean_z) / 2.0).abs() < 1e-8, "{element:?} {x} {v}");
        }
        for g in nodal_gradient(&p) {
            assert!((g - Vector3::new(0.0, 0.0, 0.5)).norm() < 1e-8, "{element:?} {g}");
        }
        assert!((p.info.area_bottom - 2.0).abs() < 1e-12);
    }
}

#[test]
fn face_areas_come_from_the_curved_faces() {
    // x ← x(1 + 0.2y²) on the unit box: both end faces have area 1 + 0.2/3. The map is
    // biquadratic, so Q2 integrates it exactly; Q1 (bilinear faces) only to O(h²). The
    // original's corner-diagonal formula on the single Q2 face would give the Q1 value of
    // the coarse corner quad, 1.1.
    let mut mesh = distorted_box([2, 2, 2], [1.0, 1.0, 1.0], 0.0);
    mesh.nodes.iter_mut().for_each(|p| p.x *= 1.0 + 0.2 * p.y * p.y);
    let exact_area = 1.0 + 0.2 / 3.0;
    let (.., ab, at) = shape::face_integrals(&mesh, 2);
    assert!((ab - exact_area).abs() < 1e-14 && (at - exact_area).abs() < 1e-14, "{ab} {at}");
    let (.., ab1, _) = shape::face_integrals(&mesh, 1);
    assert!((ab1 - 1.075).abs() < 1e-14, "{ab1}"); // two bilinear strips: 1 + 0.2·(0.25/2+1.25/2)/2
    let neu = LaplaceParams { boundary: Boundary::Neumann, ..params(Element::Q2) };
    let p = solve(&mesh, &neu).unwrap();
    assert!((p.info.area_top - exact_area).abs() < 1e-14);
}

/// Committed reference L2 errors of the manufactured solution `exact` on `unit_box(n)`,
/// n = 8, 16, 32 linear elements per direction (measured with this code, release build).
const Q1_ERRORS: [f64; 3] = [1.286809e-3, 3.217753e-4, 8.044840e-5];
const Q2_ERRORS: [f64; 3] = [2.023846e-4, 2.540493e-5, 3.179178e-6];

fn convergence(element: Element, reference: [f64; 3], rate: f64) {
    let mut errors = [0.0; 3];
    for (e, n) in errors.iter_mut().zip([8, 16, 32]) {
        let p = solve_dirichlet_all(&unit_box(n), &exact, &params(element)).unwrap();
        *e = l2_error(&p, &exact);
    }
    for (e, r) in errors.iter().zip(&reference) {
        assert!((e / r - 1.0).abs() < 1e-3, "{element:?}: error {e:e}, reference {r:e}");
    }
    for w in errors.windows(2) {
        let observed = (w[0] / w[1]).log2();
        assert!((observed - rate).abs() < 0.05, "{element:?}: rate {observed}");
    }
}

#[test]
fn q1_converges_at_second_order_in_l2() {
    convergence(Element::Q1, Q1_ERRORS, 2.0);
}

#[test]
fn q2_converges_at_third_order_in_l2() {
    convergence(Element::Q2, Q2_ERRORS, 3.0);
}

#[test]
fn multigrid_iterations_stay_bounded() {
    let mut jacobi = Vec::new();
    for n in [8, 16, 32, 64] {
        let mesh = unit_box(n);
        let d = solve(&mesh, &params(Element::Q1)).unwrap();
        assert!(d.info.iterations <= 10 && d.info.residual <= 1e-10, "n={n} {:?}", d.info);
        let neu = LaplaceParams { boundary: Boundary::Neumann, ..params(Element::Q1) };
        let nm = solve(&mesh, &neu).unwrap();
        assert!(nm.info.iterations <= 16, "n={n} {:?}", nm.info);
        if n <= 32 {
            let q2 = solve(&mesh, &params(Element::Q2)).unwrap();
            assert!(q2.info.iterations <= 40, "n={n} {:?}", q2.info);
            let j = solve(&mesh, &LaplaceParams { multigrid: false, ..params(Element::Q1) });
            let j = j.unwrap();
            let diff = j.values.iter().zip(&d.values).map(|(a, b)| (a - b).abs());
            assert!(diff.fold(0.0, f64::max) < 1e-8);
            jacobi.push(j.info.iterations);
        }
    }
    // Jacobi-PCG iterations grow ~ 1/h; multigrid ones do not.
    assert!(jacobi[2] > 3 * jacobi[0], "{jacobi:?}");
}

#[test]
fn vcycle_is_symmetric_positive_definite() {
    let mesh = distorted_box([8, 6, 12], [1.0, 1.0, 2.0], 0.1);
    let fixed = FixedSet::BottomTop.mask([9, 7, 13]);
    let mut st = Stencil::assemble_q1(&mesh).unwrap();
    st.bake_fixed(&fixed);
    let cfg = MgConfig {
        sweeps: 1,
        max_levels: 30,
        coarsest_unknowns: 50,
        direct_limit: 1e9,
        coarse_sweeps: 5,
    };
    for direct in [1e9, 0.0] {
        let mg = Multigrid::new(
            &mesh,
            st.clone(),
            FixedSet::BottomTop,
            &MgConfig { direct_limit: direct, ..cfg },
        );
        assert!(mg.levels() >= 3);
        let mut seed = 7;
        let n = st.len();
        let u: Vec<f64> = (0..n).map(|_| lcg(&mut seed)).collect();
        let v: Vec<f64> = (0..n).map(|_| lcg(&mut seed)).collect();
        let (mut mu, mut mv) = (vec![0.0; n], vec![0.0; n]);
        mg.apply(&u, &mut mu);
        mg.apply(&v, &mut mv);
        let (a, b) = (crate::linalg::dot(&v, &mu), crate::linalg::dot(&u, &mv));
        assert!((a - b).abs() <= 1e-12 * a.abs().max(b.abs()), "{a} {b}");
        assert!(crate::linalg::dot(&u, &mu) > 0.0);
    }
}

#[test]
fn q2_nodal_gradient_is_exact_for_triquadratic_potentials() {
    // f = x² − y² + xz is triquadratic; on an affine Q2 mesh its interpolant is f itself, so
    // the nodal gradient must equal ∇f = (2x + z, −2y, x) at every node — mid-edge, face and
    // centre nodes included (where the original's ξ-from-bits formula is wrong).
    let mesh = distorted_box([4, 2, 6], [1.0, 2.0, 3.0], 0.0);
    let f = |p: &Point3| p.x * p.x - p.y * p.y + p.x * p.z;
    let values = mesh.nodes.iter().map(f).collect();
    let p = Potential { mesh, element: Element::Q2, values, info: LaplaceInfo::default() };
    for (x, g) in p.mesh.nodes.iter().zip(nodal_gradient(&p)) {
        let want = Vector3::new(2.0 * x.x + x.z, -2.0 * x.y, x.x);
        assert!((g - want).norm() < 1e-12, "{x} {g} {want}");
    }
    let g = gradient_at(&p, (1, 0, 2), [0.25, 0.5, 0.75]);
    let x = Point3::new(0.625, 1.0, 2.75);
    assert!((g - Vector3::new(2.0 * x.x + x.z, -2.0 * x.y, x.x)).norm() < 1e-12, "{g}");
}

#[test]
fn errors_name_the_problem() {
    let mut mesh = unit_box(2);
    let q2 = params(Element::Q2);
    assert!(matches!(
        solve(&distorted_box([3, 2, 2], [1.0; 3], 0.0), &q2),
        Err(LaplaceError::NotQuadratic { nx: 4, .. })
    ));
    let bad = LaplaceParams { refinement: 0, ..q2.clone() };
    assert!(matches!(solve(&mesh, &bad), Err(LaplaceError::InvalidParams(_))));
    let few = LaplaceParams { solver: CgParams { max_iterations: 1, ..q2.solver }, ..q2.clone() };
    match solve(&unit_box(8), &few) {
        Err(LaplaceError::NotConverged { iterations: 1, residual }) => assert!(residual > 1e-10),
        other => panic!("{other:?}"),
    }
    let i = mesh.index(2, 2, 2);
    mesh.nodes[i] = Point3::new(0.2, 0.2, 0.2);
    match solve(&mesh, &params(Element::Q1)) {
        Err(LaplaceError::InvertedElement { index: (1, 1, 1), det, .. }) => assert!(det <= 0.0),
        other => panic!("{other:?}"),
    }
    mesh.nodes.pop();
    assert!(matches!(solve(&mesh, &q2), Err(LaplaceError::InvalidMesh(_))));
}

/// `cargo test --release -p myomesh-worker --lib laplace_scaling -- --ignored --nocapture`
#[test]
#[ignore = "benchmark"]
fn laplace_scaling() {
    for (n, it, s) in scaling_table(&[20, 32, 48, 64, 96]) {
        eprintln!("{n:>9} unknowns  {it:>3} iterations  {s:>7.3} s");
    }
    // Setup/solve split, a size with few factors 2 (100 = 4·25), Neumann and Q2.
    let neu = LaplaceParams { boundary: Boundary::Neumann, ..params(Element::Q1) };
    for (n, prm) in [
        (96, params(Element::Q1)),
        (100, params(Element::Q1)),
        (96, neu),
        (64, params(Element::Q2)),
    ] {
        let p = solve(&unit_box(n), &prm).unwrap();
        eprintln!("n={n} {:?} {:?}: {:?}", prm.element, prm.boundary, p.info);
    }
}
