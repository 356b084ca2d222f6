//! Element kernels of the Laplace stage: Lagrange ansatz functions on the reference cube
//! ξ ∈ \[0,1\]³ (the OpenDiHu convention), Gauss rules, the isoparametric Jacobian, element
//! stiffness matrices, boundary-face integrals and gradient evaluation [seed 1.4.6].
//!
//! Local node a of an element with order q (1 = Q1, 2 = Q2) sits at lattice position
//! (aₓ, a_y, a_z) ∈ {0..q}³ with a = aₓ + (q+1)·(a_y + (q+1)·a_z): x fastest, the order of
//! [`HexMesh::linear_elements`] and [`HexMesh::quadratic_elements`].

use crate::geom::{Point3, Vector3};
use crate::stack::HexMesh;

/// Largest number of local nodes (Q2: 27).
pub(super) const MAX_LOCAL: usize = 27;

/// 1D Gauss–Legendre rules mapped to \[0,1\]: (points, weights), exact for degree 2n−1.
pub(super) fn gauss_1d(n: usize) -> (&'static [f64], &'static [f64]) {
    const P1: [f64; 1] = [0.5];
    const W1: [f64; 1] = [1.0];
    // 0.5 ∓ 0.5/√3
    const P2: [f64; 2] = [0.211_324_865_405_187_1, 0.788_675_134_594_812_9];
    const W2: [f64; 2] = [0.5, 0.5];
    // 0.5 ∓ 0.5·√(3/5)
    const P3: [f64; 3] = [0.112_701_665_379_258_3, 0.5, 0.887_298_334_620_741_7];
    const W3: [f64; 3] = [5.0 / 18.0, 8.0 / 18.0, 5.0 / 18.0];
    // Abramowitz–Stegun 25.4.30, mapped to [0,1].
    const P5: [f64; 5] = [
        0.046_910_077_030_668_0,
        0.230_765_344_947_158_5,
        0.5,
        0.769_234_655_052_841_5,
        0.953_089_922_969_332,
    ];
    const W5: [f64; 5] = [
        0.118_463_442_528_094_5,
        0.239_314_335_249_683_2,
        0.284_444_444_444_444_4,
        0.239_314_335_249_683_2,
        0.118_463_442_528_094_5,
    ];
    match n {
        1 => (&P1, &W1),
        2 => (&P2, &W2),
        3 => (&P3, &W3),
        _ => (&P5, &W5),
    }
}

/// 1D Lagrange basis of order q on the equidistant nodes of \[0,1\] and its derivative at t.
/// Q1: 1−t, t. Q2: (1−t)(1−2t), 4t(1−t), t(2t−1).
#[inline]
fn basis_1d(q: usize, t: f64) -> ([f64; 3], [f64; 3]) {
    if q == 1 {
        ([1.0 - t, t, 0.0], [-1.0, 1.0, 0.0])
    } else {
        (
            [(1.0 - t) * (1.0 - 2.0 * t), 4.0 * t * (1.0 - t), t * (2.0 * t - 1.0)],
            [4.0 * t - 3.0, 4.0 - 8.0 * t, 4.0 * t - 1.0],
        )
    }
}

/// Values N_a(ξ) and reference gradients ∂N_a/∂ξ of the (q+1)³ tensor-product ansatz
/// functions; returns the number of local nodes.
#[inline]
pub(super) fn shape(
    q: usize,
    xi: [f64; 3],
    n: &mut [f64; MAX_LOCAL],
    dn: &mut [[f64; 3]; MAX_LOCAL],
) -> usize {
    let (vx, dx) = basis_1d(q, xi[0]);
    let (vy, dy) = basis_1d(q, xi[1]);
    let (vz, dz) = basis_1d(q, xi[2]);
    let m = q + 1;
    let mut a = 0;
    for c in 0..m {
        for b in 0..m {
            for i in 0..m {
                n[a] = vx[i] * vy[b] * vz[c];
                dn[a] = [dx[i] * vy[b] * vz[c], vx[i] * dy[b] * vz[c], vx[i] * vy[b] * dz[c]];
                a += 1;
            }
        }
    }
    a
}

/// Jacobian J_mc = ∂x_m/∂ξ_c = Σ_a x_a,m ∂N_a/∂ξ_c of the isoparametric map.
#[inline]
pub(super) fn jacobian(xs: &[Point3], dn: &[[f64; 3]]) -> [[f64; 3]; 3] {
    let mut j = [[0.0; 3]; 3];
    for (x, d) in xs.iter().zip(dn) {
        for m in 0..3 {
            for c in 0..3 {
                j[m][c] += x[m] * d[c];
            }
        }
    }
    j
}

/// det J and J⁻¹ (the adjugate over the determinant); J⁻¹ is meaningless when det J = 0.
#[inline]
pub(super) fn invert(j: &[[f64; 3]; 3]) -> (f64, [[f64; 3]; 3]) {
    let c00 = j[1][1] * j[2][2] - j[1][2] * j[2][1];
    let c01 = j[1][2] * j[2][0] - j[1][0] * j[2][2];
    let c02 = j[1][0] * j[2][1] - j[1][1] * j[2][0];
    let det = j[0][0] * c00 + j[0][1] * c01 + j[0][2] * c02;
    let s = 1.0 / det;
    let inv = [
        [
            c00 * s,
            (j[0][2] * j[2][1] - j[0][1] * j[2][2]) * s,
            (j[0][1] * j[1][2] - j[0][2] * j[1][1]) * s,
        ],
        [
            c01 * s,
            (j[0][0] * j[2][2] - j[0][2] * j[2][0]) * s,
            (j[0][2] * j[1][0] - j[0][0] * j[1][2]) * s,
        ],
        [
            c02 * s,
            (j[0][1] * j[2][0] - j[0][0] * j[2][1]) * s,
            (j[0][0] * j[1][1] - j[0][1] * j[1][0]) * s,
        ],
    ];
    (det, inv)
}

/// Physical gradient ∇ₓN = J⁻ᵀ ∇_ξN, i.e. (∇ₓN)_m = Σ_c (J⁻¹)_cm ∂N/∂ξ_c.
#[inline]
pub(super) fn phys_grad(inv: &[[f64; 3]; 3], d: &[f64; 3]) -> [f64; 3] {
    let mut g = [0.0; 3];
    for m in 0..3 {
        g[m] = inv[0][m] * d[0] + inv[1][m] * d[1] + inv[2][m] * d[2];
    }
    g
}

/// Precomputed reference shape data at the points of a tensor Gauss rule.
#[derive(Debug, Clone)]
pub(super) struct Rule {
    pub nloc: usize,
    pub weights: Vec<f64>,
    pub points: Vec<[f64; 3]>,
    pub n: Vec<[f64; MAX_LOCAL]>,
    pub dn: Vec<[[f64; 3]; MAX_LOCAL]>,
}

impl Rule {
    /// The (g)³-point Gauss rule for order-q elements.
    pub fn new(q: usize, g: usize) -> Rule {
        let (p, w) = gauss_1d(g);
        let mut r = Rule {
            nloc: (q + 1).pow(3),
            weights: Vec::new(),
            points: Vec::new(),
            n: Vec::new(),
            dn: Vec::new(),
        };
        for c in 0..p.len() {
            for b in 0..p.len() {
                for a in 0..p.len() {
                    let xi = [p[a], p[b], p[c]];
                    let mut n = [0.0; MAX_LOCAL];
                    let mut dn = [[0.0; 3]; MAX_LOCAL];
                    shape(q, xi, &mut n, &mut dn);
                    r.weights.push(w[a] * w[b] * w[c]);
                    r.points.push(xi);
                    r.n.push(n);
                    r.dn.push(dn);
                }
            }
        }
        r
    }

    /// Stiffness rule: 2³ Gauss points for Q1, 3³ for Q2 (the original's choice, exact on
    /// affine elements).
    pub fn stiffness(q: usize) -> Rule {
        Rule::new(q, q + 1)
    }
}

/// Element stiffness K_ab = Σ_g w_g |det J_g| ∇ₓN_a·∇ₓN_b (row major, nloc × nloc) of the
/// weak Laplacian ∫ ∇p·∇v [seed Eq. 1.8]. Units: length (for ξ-independent p). Returns the
/// offending det J if it is not positive (or not finite) at a Gauss point.
pub(super) fn stiffness(rule: &Rule, xs: &[Point3], k: &mut [f64]) -> Result<(), f64> {
    stiffness_with(rule, xs, k, false)
}

/// [`stiffness`], or with `tolerant` for elements inverted at some Gauss points: those count
/// with |det J| (J⁻¹J⁻ᵀ is positive definite whatever the sign of det J, so K_e stays positive
/// semidefinite), singular ones not at all. For the coarse operators of the multigrid
/// preconditioner, where a mesh of every second node of a strongly curved fine mesh can fold.
pub(super) fn stiffness_with(
    rule: &Rule,
    xs: &[Point3],
    k: &mut [f64],
    tolerant: bool,
) -> Result<(), f64> {
    let nl = rule.nloc;
    k[..nl * nl].fill(0.0);
    let mut g = [[0.0; 3]; MAX_LOCAL];
    for (w, dn) in rule.weights.iter().zip(&rule.dn) {
        let j = jacobian(xs, &dn[..nl]);
        let (det, inv) = invert(&j);
        if !(det > 0.0 && det.is_finite()) {
            if !tolerant {
                return Err(det);
            }
            if !(det != 0.0 && det.is_finite() && inv.iter().flatten().all(|v| v.is_finite())) {
                continue;
            }
        }
        for a in 0..nl {
            g[a] = phys_grad(&inv, &dn[a]);
        }
        let s = w * det.abs();
        for a in 0..nl {
            let ga = g[a];
            for b in a..nl {
                let v = s * (ga[0] * g[b][0] + ga[1] * g[b][1] + ga[2] * g[b][2]);
                k[a * nl + b] += v;
            }
        }
    }
    for a in 0..nl {
        for b in 0..a {
            k[a * nl + b] = k[b * nl + a];
        }
    }
    Ok(())
}

/// Lattice origin and stride of element e = (i, j, k): Q1 elements start at node (i, j, k),
/// Q2 elements at (2i, 2j, 2k). `None` if the element does not exist.
#[inline]
pub(super) fn element_origin(
    mesh: &HexMesh,
    q: usize,
    e: (usize, usize, usize),
) -> Option<[usize; 3]> {
    let o = [e.0 * q, e.1 * q, e.2 * q];
    let ok = o[0] + q < mesh.nx && o[1] + q < mesh.ny && o[2] + q < mesh.nz;
    ok.then_some(o)
}

/// Global node indices and positions of the element with lattice origin `o`.
#[inline]
pub(super) fn gather(
    mesh: &HexMesh,
    q: usize,
    o: [usize; 3],
    idx: &mut [usize; MAX_LOCAL],
    xs: &mut [Point3; MAX_LOCAL],
) -> usize {
    let m = q + 1;
    let mut a = 0;
    for c in 0..m {
        for b in 0..m {
            for i in 0..m {
                let g = mesh.index(o[0] + i, o[1] + b, o[2] + c);
                idx[a] = g;
                xs[a] = mesh.nodes[g];
                a += 1;
            }
        }
    }
    a
}

/// ∇p at reference point ξ of the element at lattice origin `o`: ∇p = J⁻ᵀ Σ_a p_a ∇_ξN_a.
/// NaN components if det J = 0 there.
pub(super) fn gradient_in(
    mesh: &HexMesh,
    q: usize,
    values: &[f64],
    o: [usize; 3],
    xi: [f64; 3],
) -> Vector3 {
    let mut idx = [0usize; MAX_LOCAL];
    let mut xs = [Point3::origin(); MAX_LOCAL];
    let nl = gather(mesh, q, o, &mut idx, &mut xs);
    let mut n = [0.0; MAX_LOCAL];
    let mut dn = [[0.0; 3]; MAX_LOCAL];
    shape(q, xi, &mut n, &mut dn);
    let j = jacobian(&xs[..nl], &dn[..nl]);
    let (det, inv) = invert(&j);
    if det == 0.0 || !det.is_finite() {
        return Vector3::repeat(f64::NAN);
    }
    let mut gxi = [0.0; 3];
    for a in 0..nl {
        let p = values[idx[a]];
        for c in 0..3 {
            gxi[c] += p * dn[a][c];
        }
    }
    let g = phys_grad(&inv, &gxi);
    Vector3::new(g[0], g[1], g[2])
}

/// Integrals over the bottom (ξ₃ = 0, mesh k = 0) and top (ξ₃ = 1, k = nz−1) boundary faces:
/// per node m_a = ∫ N_a dA, and the face areas A = ∫ dA, with dA = |∂x/∂ξ₁ × ∂x/∂ξ₂| dξ₁dξ₂
/// by (q+1)² Gauss points. Because Σ_a N_a = 1, Σ_a m_a = A to rounding, which makes the
/// Neumann load of Eq. 1.9 exactly balanced.
pub(super) fn face_integrals(mesh: &HexMesh, q: usize) -> (Vec<f64>, Vec<f64>, f64, f64) {
    let n = mesh.nodes.len();
    let (mut mb, mut mt) = (vec![0.0; n], vec![0.0; n]);
    let (mut ab, mut at) = (0.0, 0.0);
    let (p, w) = gauss_1d(q + 1);
    let (ex, ey) = ((mesh.nx - 1) / q, (mesh.ny - 1) / q);
    let ez = (mesh.nz - 1) / q;
    let mut idx = [0usize; MAX_LOCAL];
    let mut xs = [Point3::origin(); MAX_LOCAL];
    let mut nv = [0.0; MAX_LOCAL];
    let mut dn = [[0.0; 3]; MAX_LOCAL];
    for (top, kz, zeta) in [(false, 0, 0.0), (true, ez - 1, 1.0)] {
        for ej in 0..ey {
            for ei in 0..ex {
                let nl = gather(mesh, q, [ei * q, ej * q, kz * q], &mut idx, &mut xs);
                for (s, ws) in p.iter().zip(w) {
                    for (r, wr) in p.iter().zip(w) {
                        shape(q, [*r, *s, zeta], &mut nv, &mut dn);
                        let j = jacobian(&xs[..nl], &dn[..nl]);
                        let t1 = Vector3::new(j[0][0], j[1][0], j[2][0]);
                        let t2 = Vector3::new(j[0][1], j[1][1], j[2][1]);
                        let da = t1.cross(&t2).norm() * wr * ws;
                        let (m, area) = if top { (&mut mt, &mut at) } else { (&mut mb, &mut ab) };
                        *area += da;
                        for a in 0..nl {
                            m[idx[a]] += nv[a] * da;
                        }
                    }
                }
            }
        }
    }
    (mb, mt, ab, at)
}
