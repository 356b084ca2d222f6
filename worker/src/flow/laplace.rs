//! Stage `laplace` [seed 1.4.6, 1.5.3, 1.5.7; Eqs. 1.8–1.10]: the potential flow Δp = 0 on
//! the muscle mesh, whose gradient field the streamline tracer follows to make fibers.
//!
//! `HexMesh ─solve─▶ Potential`. The mesh is optionally refined (every hexahedron split r³
//! times by trilinear interpolation, reference §2.4 step 02 `refineMesh`), the Laplace
//! equation is discretized with isoparametric Q1 (2³ Gauss points) or Q2 (27-node elements
//! over 2 × 2 × 2 linear elements, 3³ Gauss points) Lagrange elements, and solved by
//! conjugate gradients preconditioned with a geometric multigrid V-cycle on the structured
//! grid (module `multigrid` says how it is built), so the cost grows about linearly with the
//! number of unknowns.
//!
//! Boundary conditions (reference §2.4 step 03):
//! * [`Boundary::Dirichlet`] (the original's default): p = 0 on the bottom face (k = 0), p = 1
//!   on the top face (k = nz − 1), Eq. 1.10; natural (zero-flux) conditions elsewhere.
//! * [`Boundary::Neumann`]: ∂p/∂n = F_in = −1/A_bottom on the bottom and F_out = +1/A_top on
//!   the top, n the outward normal, so the total in- and outflow balance,
//!   F_in·A_bottom + F_out·A_top = 0 (Eq. 1.9). The areas are the Gauss-quadrature integrals
//!   of |∂x/∂ξ₁ × ∂x/∂ξ₂| over the actual boundary faces — the same rule as the load vector,
//!   so the discrete load sums to zero to rounding. (The original uses ½|d₁ × d₂| of the
//!   face's corner diagonals: exact for planar bilinear quads, but for Q2 it ignores the
//!   mid-edge nodes, i.e. the curved element edges.) The pure Neumann problem is singular
//!   (constants); we **pin** node (0, 0, 0) to 0 (drop its equation: for a compatible load the
//!   dropped equation holds automatically, so the reduced solution solves the singular
//!   system exactly), then shift p to nodal mean zero. The pin is also a Dirichlet node on
//!   every multigrid level, so the hierarchy stays definite.
//!
//! Dirichlet data are imposed symmetrically: fixed nodes get identity rows and their columns
//! move to the right-hand side, so the system stays SPD for CG.
//!
//! Q2 is preconditioned by the Q1 multigrid hierarchy of the same nodes (Q1 on the nodes of a
//! Q2 mesh is spectrally equivalent to Q2), falling back to Jacobi if a Q1 sub-element is
//! inverted.

mod shape;
mod stencil;
mod q2op;
mod multigrid;
pub mod block;
#[cfg(test)]
mod tests;

use std::time::Instant;

use crate::geom::{Point3, Vector3};
use crate::linalg::{CgParams, LinearOperator, Preconditioner, SolveError, pcg};
use crate::stack::HexMesh;
use multigrid::{Diagonal, FixedSet, MgConfig, Multigrid};
use q2op::Q2Operator;
use shape::{MAX_LOCAL, Rule};
use stencil::{Inverted, Stencil};

/// Ansatz functions [seed 1.4.6: "linear or quadratic ansatz functions"].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Element {
    /// Trilinear 8-node hexahedra.
    #[default]
    Q1,
    /// Triquadratic 27-node hexahedra over 2 × 2 × 2 linear elements (odd node counts).
    Q2,
}

impl Element {
    /// Polynomial degree per direction.
    pub fn order(self) -> usize {
        match self {
            Element::Q1 => 1,
            Element::Q2 => 2,
        }
    }
}

/// Boundary conditions of the potential flow problem.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Boundary {
    /// p = 0 at the bottom (k = 0), p = 1 at the top (k = nz − 1) [seed Eq. 1.10].
    #[default]
    Dirichlet,
    /// Flux −1/A_bottom in at the bottom, +1/A_top out at the top, balanced
    /// F_in·A_bottom = −F_out·A_top [seed Eq. 1.9]; p is returned with nodal mean zero.
    Neumann,
}

/// Tunables of [`solve`].
#[derive(Debug, Clone, PartialEq)]
pub struct LaplaceParams {
    /// Default Q1 (the original `generate` driver; `generate_quadratic` selects Q2).
    pub element: Element,
    /// Default Dirichlet (`useNeumannBoundaryConditions` false, reference §2.4 step 03).
    pub boundary: Boundary,
    /// Refinement factor r ≥ 1 per direction, r = 1 none [seed 1.5.7; reference default 1].
    pub refinement: usize,
    /// CG tolerances: default rel_tol 1e-10 (the potential is differentiated, so we solve far
    /// below discretization error), abs_tol 0 (a zero load is caught before iterating),
    /// max_iterations 1000 (multigrid-PCG needs ≈ 10–30).
    pub solver: CgParams,
    /// Multigrid V-cycle preconditioner (default on); off means Jacobi-PCG.
    pub multigrid: bool,
    /// Gauss–Seidel sweeps before (forward) and after (backward) each coarse correction.
    /// Default 1: measured fewest seconds on the distorted-box benchmark.
    pub smoothing_sweeps: usize,
    /// Most multigrid levels, the fine one included. Default 30 (i.e. no limit).
    pub max_levels: usize,
    /// Stop coarsening at this many nodes. Default 512: there banded Cholesky costs ~1 ms.
    pub coarsest_unknowns: usize,
    /// Use banded Cholesky on the coarsest level while its cost n·b² (b = nx·ny + nx + 1)
    /// stays below this. Default 3e8 flops (≈ 0.2 s, once per solve).
    pub direct_limit: f64,
    /// Symmetric Gauss–Seidel iterations on the coarsest level otherwise. Default 30.
    pub coarse_sweeps: usize,
}

impl Default for LaplaceParams {
    fn default() -> Self {
        LaplaceParams {
            element: Element::Q1,
            boundary: Boundary::Dirichlet,
            refinement: 1,
            solver: CgParams { rel_tol: 1e-10, abs_tol: 0.0, max_iterations: 1000 },
            multigrid: true,
            smoothing_sweeps: 1,
            max_levels: 30,
            coarsest_unknowns: 512,
            direct_limit: 3e8,
            coarse_sweeps: 30,
        }
    }
}

/// What a solve reports.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LaplaceInfo {
    /// Nodal degrees of freedom (all nodes of the refined mesh, fixed ones included).
    pub unknowns: usize,
    /// CG iterations.
    pub iterations: usize,
    /// Final relative residual ‖b − A·p‖₂/‖b‖₂.
    pub residual: f64,
    /// Multigrid levels (1 without multigrid).
    pub levels: usize,
    /// Wall time of the CG iteration.
    pub seconds: f64,
    /// Wall time of refinement, assembly and preconditioner setup.
    pub setup_seconds: f64,
    /// Bottom and top face areas (units of length²), from Gauss quadrature of the faces.
    pub area_bottom: f64,
    pub area_top: f64,
}

/// The discrete potential p on the mesh it was solved on.
#[derive(Debug, Clone, PartialEq)]
pub struct Potential {
    /// The (refined) mesh solved on.
    pub mesh: HexMesh,
    pub element: Element,
    /// Nodal values of p, indexed like `mesh.nodes`.
    pub values: Vec<f64>,
    pub info: LaplaceInfo,
}

/// Why the potential cannot be computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LaplaceError {
    #[error("invalid mesh: {0}")]
    InvalidMesh(String),
    #[error("invalid parameter: {0}")]
    InvalidParams(String),
    #[error("Q2 elements need odd node counts in all directions, mesh has {nx}×{ny}×{nz} nodes")]
    NotQuadratic { nx: usize, ny: usize, nz: usize },
    #[error(
        "{element:?} element {index:?} of the (refined) mesh is inverted or degenerate: det J = {det:e} at a Gauss point"
    )]
    InvertedElement { element: Element, index: (usize, usize, usize), det: f64 },
    #[error(
        "the Laplace solve did not converge: relative residual {residual:e} after {iterations} iterations"
    )]
    NotConverged { iterations: usize, residual: f64 },
    #[error("linear solver failed: {0}")]
    Solver(SolveError),
}

impl From<SolveError> for LaplaceError {
    fn from(e: SolveError) -> Self {
        match e {
            SolveError::NotConverged { iterations, residual } => {
                LaplaceError::NotConverged { iterations, residual }
            }
            other => LaplaceError::Solver(other),
        }
    }
}

/// Solves Δp = 0 [seed Eq. 1.8] with the boundary conditions of `params.boundary`
/// (Eq. 1.10 or 1.9) on `mesh` refined by `params.refinement`. p is dimensionless for
/// Dirichlet; for Neumann it has units 1/length (flux 1/A through the bottom).
pub fn solve(mesh: &HexMesh, params: &LaplaceParams) -> Result<Potential, LaplaceError> {
    let start = Instant::now();
    let mesh = prepare(mesh, params)?;
    let q = params.element.order();
    let n = mesh.nodes.len();
    let (mb, mt, ab, at) = shape::face_integrals(&mesh, q);
    let mut x = vec![0.0; n];
    let mut load = vec![0.0; n];
    let set = match params.boundary {
        Boundary::Dirichlet => {
            let s = mesh.nx * mesh.ny;
            x[n - s..].fill(1.0);
            FixedSet::BottomTop
        }
        Boundary::Neumann => {
            if !(ab > 0.0 && at > 0.0) {
                return Err(LaplaceError::InvalidMesh(format!(
                    "bottom/top face areas {ab:e}, {at:e} must be positive for Neumann fluxes"
                )));
            }
            for (l, (b, t)) in load.iter_mut().zip(mb.iter().zip(&mt)) {
                *l = -b / ab + t / at;
            }
            FixedSet::Corner
        }
    };
    let mut p = solve_system(mesh, params, set, x, &load, start)?;
    if params.boundary == Boundary::Neumann {
        let mean = p.values.iter().sum::<f64>() / n as f64;
        p.values.iter_mut().for_each(|v| *v -= mean);
    }
    p.info.area_bottom = ab;
    p.info.area_top = at;
    Ok(p)
}

/// Solves Δp = 0 with p = `exact` at every boundary node of the (refined) mesh; the
/// manufactured-solution path of the convergence tests. `params.boundary` is ignored.
pub fn solve_dirichlet_all(
    mesh: &HexMesh,
    exact: &dyn Fn(Point3) -> f64,
    params: &LaplaceParams,
) -> Result<Potential, LaplaceError> {
    let start = Instant::now();
    let mesh = prepare(mesh, params)?;
    let fixed = FixedSet::AllBoundary.mask([mesh.nx, mesh.ny, mesh.nz]);
    let x: Vec<f64> =
        mesh.nodes.iter().zip(&fixed).map(|(p, &f)| if f { exact(*p) } else { 0.0 }).collect();
    if x.iter().any(|v| !v.is_finite()) {
        return Err(LaplaceError::InvalidParams("non-finite boundary data".into()));
    }
    let load = vec![0.0; x.len()];
    let (.., ab, at) = shape::face_integrals(&mesh, params.element.order());
    let mut p = solve_system(mesh, params, FixedSet::AllBoundary, x, &load, start)?;
    (p.info.area_bottom, p.info.area_top) = (ab, at);
    Ok(p)
}

/// Subdivides every hexahedron r³ times: new node (X, Y, Z) lies in old cell
/// (⌊X/r⌋, ⌊Y/r⌋, ⌊Z/r⌋) (the last cell for the last node) at local coordinates
/// ((X mod r)/r, …), and its position is the trilinear interpolation of the cell's corners
/// (reference §2.4 step 02 `refineMesh`) [seed 1.5.7]. r ≤ 1, or a mesh whose node count does
/// not match its dimensions, is returned unchanged.
pub fn refine(mesh: &HexMesh, r: usize) -> HexMesh {
    let dims = [mesh.nx, mesh.ny, mesh.nz];
    if r <= 1 || dims.iter().any(|&n| n < 2) || mesh.nodes.len() != dims.iter().product::<usize>() {
        return mesh.clone();
    }
    let nd = dims.map(|n| (n - 1) * r + 1);
    let cell = |x: usize, n: usize| {
        let c = (x / r).min(n - 2);
        (c, (x - c * r) as f64 / (r as f64))
    };
    let mut nodes = Vec::with_capacity(nd.iter().product());
    for z in 0..nd[2] {
        let (ck, tk) = cell(z, dims[2]);
        for y in 0..nd[1] {
            let (cj, tj) = cell(y, dims[1]);
            for x in 0..nd[0] {
                let (ci, ti) = cell(x, dims[0]);
                let mut p = Vector3::zeros();
                for c in 0..8 {
                    let (a, b, d) = (c & 1, (c >> 1) & 1, c >> 2);
                    let w = (if a == 1 { ti } else { 1.0 - ti })
                        * (if b == 1 { tj } else { 1.0 - tj })
                        * (if d == 1 { tk } else { 1.0 - tk });
                    p += mesh.node(ci + a, cj + b, ck + d).coords * w;
                }
                nodes.push(Point3::from(p));
            }
        }
    }
    HexMesh { nx: nd[0], ny: nd[1], nz: nd[2], nodes }
}

/// ∇p at reference coordinates ξ ∈ \[0,1\]³ of element `element` = (i, j, k) (the "s"
/// evaluation): ∇p = J⁻ᵀ Σ_a p_a ∇_ξN_a(ξ), J = ∂x/∂ξ the isoparametric Jacobian. Q1 elements
/// are indexed like [`HexMesh::linear_elements`], Q2 like [`HexMesh::quadratic_elements`].
/// Constant per element for Q1 only on parallelepipeds; ξ outside \[0,1\]³ extrapolates. No
/// allocation. NaN components for an element that does not exist or a singular Jacobian.
pub fn gradient_at(p: &Potential, element: (usize, usize, usize), xi: [f64; 3]) -> Vector3 {
    let q = p.element.order();
    match shape::element_origin(&p.mesh, q, element) {
        Some(o) if p.values.len() == p.mesh.nodes.len() => {
            shape::gradient_in(&p.mesh, q, &p.values, o, xi)
        }
        _ => Vector3::repeat(f64::NAN),
    }
}

/// The nodal gradient field g (reference §2.4 step 03): at every node the average, over the
/// elements containing it, of that element's ∇p evaluated at the node's own reference
/// coordinates — ξ ∈ {0,1}³ for Q1, ξ ∈ {0,½,1}³ for Q2. (The original derives ξ from the
/// bits of the local dof index, which is right for Q1 only; for Q2 it evaluates mid-edge,
/// face and centre nodes at the wrong ξ.) Units: p per length.
pub fn nodal_gradient(p: &Potential) -> Vec<Vector3> {
    let q = p.element.order();
    let m = &p.mesh;
    let n = m.nodes.len();
    let mut sum = vec![Vector3::zeros(); n];
    let mut count = vec![0u32; n];
    if p.values.len() != n || [m.nx, m.ny, m.nz].iter().any(|&c| c <= q) {
        return sum;
    }
    let e = [(m.nx - 1) / q, (m.ny - 1) / q, (m.nz - 1) / q];
    for ek in 0..e[2] {
        for ej in 0..e[1] {
            for ei in 0..e[0] {
                let o = [ei * q, ej * q, ek * q];
                for c in 0..=q {
                    for b in 0..=q {
                        for a in 0..=q {
                            let xi = [a, b, c].map(|t| t as f64 / q as f64);
                            let g = shape::gradient_in(m, q, &p.values, o, xi);
                            let idx = m.index(o[0] + a, o[1] + b, o[2] + c);
                            sum[idx] += g;
                            count[idx] += 1;
                        }
                    }
                }
            }
        }
    }
    for (s, &c) in sum.iter_mut().zip(&count) {
        if c > 0 {
            *s /= c as f64;
        }
    }
    sum
}

/// ‖p_h − p‖_L2(Ω_h) = (Σ_e ∫_e (p_h − p(x))² dx)^½ with 5³ Gauss points per element (exact
/// to degree 9 in ξ), x(ξ) the isoparametric map. For convergence tests. NaN if `p` is
/// inconsistent (values not matching the mesh).
pub fn l2_error(p: &Potential, exact: &dyn Fn(Point3) -> f64) -> f64 {
    let q = p.element.order();
    let m = &p.mesh;
    if p.values.len() != m.nodes.len() || [m.nx, m.ny, m.nz].iter().any(|&c| c <= q) {
        return f64::NAN;
    }
    let rule = Rule::new(q, 5);
    let e = [(m.nx - 1) / q, (m.ny - 1) / q, (m.nz - 1) / q];
    let mut idx = [0usize; MAX_LOCAL];
    let mut xs = [Point3::origin(); MAX_LOCAL];
    let mut err = 0.0;
    for ek in 0..e[2] {
        for ej in 0..e[1] {
            for ei in 0..e[0] {
                let nl = shape::gather(m, q, [ei * q, ej * q, ek * q], &mut idx, &mut xs);
                for g in 0..rule.weights.len() {
                    let (nv, dn) = (&rule.n[g], &rule.dn[g]);
                    let (det, _) = shape::invert(&shape::jacobian(&xs[..nl], &dn[..nl]));
                    let mut x = Vector3::zeros();
                    let mut ph = 0.0;
                    for a in 0..nl {
                        x += xs[a].coords * nv[a];
                        ph += p.values[idx[a]] * nv[a];
                    }
                    let d = ph - exact(Point3::from(x));
                    err += rule.weights[g] * det.abs() * d * d;
                }
            }
        }
    }
    err.sqrt()
}

/// A box \[0,L\]³-like test and benchmark mesh with n = (ex, ey, ez) elements and a smooth,
/// non-affine distortion of amplitude `a` (fraction of the edge length), on reference
/// coordinates (u, v, w) ∈ \[0,1\]³:
/// x = Lₓ(u + a·sin πv·sin πw), y = L_y(v + a·sin πw·sin πu), z = L_z(w + a·sin πu·sin πv·sin πw).
/// Bottom (z = 0) and top (z = L_z) stay planar, the lateral faces are curved.
pub fn distorted_box(n: [usize; 3], size: [f64; 3], a: f64) -> HexMesh {
    use std::f64::consts::PI;
    let n = n.map(|e| e.max(1));
    let mut nodes = Vec::with_capacity((n[0] + 1) * (n[1] + 1) * (n[2] + 1));
    for k in 0..=n[2] {
        let w = k as f64 / n[2] as f64;
        for j in 0..=n[1] {
            let v = j as f64 / n[1] as f64;
            for i in 0..=n[0] {
                let u = i as f64 / n[0] as f64;
                let (su, sv, sw) = ((PI * u).sin(), (PI * v).sin(), (PI * w).sin());
                nodes.push(Point3::new(
                    size[0] * (u + a * sv * sw),
                    size[1] * (v + a * sw * su),
                    size[2] * (w + a * su * sv * sw),
                ));
            }
        }
    }
    HexMesh { nx: n[0] + 1, ny: n[1] + 1, nz: n[2] + 1, nodes }
}

/// Solver scaling benchmark: Q1 Dirichlet 0/1 (Eq. 1.10) on [`distorted_box`] meshes with
/// `s` elements per direction for each s in `sizes` (multigrid works best when s has many
/// factors 2), default [`LaplaceParams`]. Returns (unknowns, CG iterations, wall seconds
/// of assembly + setup + solve); a failed solve reports 0 iterations and NaN seconds.
pub fn scaling_table(sizes: &[usize]) -> Vec<(usize, usize, f64)> {
    let params = LaplaceParams::default();
    sizes
        .iter()
        .map(|&s| {
            let mesh = distorted_box([s, s, s], [1.0, 1.0, 1.0], 0.05);
            let unknowns = mesh.nodes.len();
            match solve(&mesh, &params) {
                Ok(p) => (unknowns, p.info.iterations, p.info.seconds + p.info.setup_seconds),
                Err(_) => (unknowns, 0, f64::NAN),
            }
        })
        .collect()
}

/// Validates parameters and mesh and applies the refinement.
fn prepare(mesh: &HexMesh, params: &LaplaceParams) -> Result<HexMesh, LaplaceError> {
    let s = &params.solver;
    if params.refinement == 0 {
        return Err(LaplaceError::InvalidParams("refinement must be ≥ 1".into()));
    }
    if !(s.rel_tol >= 0.0 && s.abs_tol >= 0.0 && s.rel_tol.is_finite() && s.abs_tol.is_finite()) {
        return Err(LaplaceError::InvalidParams("solver tolerances must be finite, ≥ 0".into()));
    }
    let dims = [mesh.nx, mesh.ny, mesh.nz];
    if dims.iter().any(|&n| n < 2) {
        return Err(LaplaceError::InvalidMesh(format!("{dims:?} nodes: need ≥ 2 per direction")));
    }
    if mesh.nodes.len() != dims.iter().product::<usize>() {
        return Err(LaplaceError::InvalidMesh(format!("{} nodes for {dims:?}", mesh.nodes.len())));
    }
    if let Some(i) = mesh.nodes.iter().position(|p| !p.coords.iter().all(|c| c.is_finite())) {
        return Err(LaplaceError::InvalidMesh(format!("node {i} is not finite")));
    }
    let mesh = refine(mesh, params.refinement);
    if mesh.nodes.len() > u32::MAX as usize {
        return Err(LaplaceError::InvalidMesh(format!("{} nodes exceed u32", mesh.nodes.len())));
    }
    if params.element == Element::Q2 && !mesh.has_quadratic() {
        return Err(LaplaceError::NotQuadratic { nx: mesh.nx, ny: mesh.ny, nz: mesh.nz });
    }
    Ok(mesh)
}

/// Assembles, imposes the essential nodes of `set` with values taken from `x` (which is also
/// the initial guess), adds the natural-condition `load`, and runs PCG.
fn solve_system(
    mesh: HexMesh,
    params: &LaplaceParams,
    set: FixedSet,
    mut x: Vec<f64>,
    load: &[f64],
    start: Instant,
) -> Result<Potential, LaplaceError> {
    let element = params.element;
    let inverted =
        |e: Inverted| LaplaceError::InvertedElement { element, index: e.element, det: e.det };
    let fixed = set.mask([mesh.nx, mesh.ny, mesh.nz]);
    let cfg = MgConfig {
        sweeps: params.smoothing_sweeps,
        max_levels: params.max_levels,
        coarsest_unknowns: params.coarsest_unknowns,
        direct_limit: params.direct_limit,
        coarse_sweeps: params.coarse_sweeps,
    };
    let mut b = vec![0.0; x.len()];
    // b = load − A·g on free rows, b = g on fixed rows (symmetric elimination).
    let finish_rhs = |b: &mut [f64], x: &[f64]| {
        for i in 0..b.len() {
            b[i] = if fixed[i] { x[i] } else { load[i] - b[i] };
        }
    };
    let (info, levels, setup) = match element {
        Element::Q1 => {
            let mut st = Stencil::assemble_q1(&mesh).map_err(inverted)?;
            st.apply(&x, &mut b);
            finish_rhs(&mut b, &x);
            st.bake_fixed(&fixed);
            if params.multigrid {
                let mg = Multigrid::new(&mesh, st, set, &cfg);
                let setup = start.elapsed().as_secs_f64();
                (run(mg.fine(), &mg, &b, &mut x, params)?, mg.levels(), setup)
            } else {
                let d = Diagonal(st.diagonal());
                let setup = start.elapsed().as_secs_f64();
                (run(&st, &d, &b, &mut x, params)?, 1, setup)
            }
        }
        Element::Q2 => {
            let mut op = Q2Operator::assemble(&mesh).map_err(inverted)?;
            op.apply_full(&x, &mut b);
            finish_rhs(&mut b, &x);
            op.set_fixed(fixed.clone());
            let q1 = if params.multigrid { Stencil::assemble_q1(&mesh).ok() } else { None };
            if let Some(mut st) = q1 {
                st.bake_fixed(&fixed);
                let mg = Multigrid::new(&mesh, st, set, &cfg);
                let setup = start.elapsed().as_secs_f64();
                (run(&op, &mg, &b, &mut x, params)?, mg.levels(), setup)
            } else {
                let d = Diagonal(op.diagonal());
                let setup = start.elapsed().as_secs_f64();
                (run(&op, &d, &b, &mut x, params)?, 1, setup)
            }
        }
    };
    let seconds = start.elapsed().as_secs_f64() - setup;
    let info = LaplaceInfo {
        unknowns: x.len(),
        iterations: info.iterations,
        residual: info.residual,
        levels,
        seconds,
        setup_seconds: setup,
        area_bottom: 0.0,
        area_top: 0.0,
    };
    Ok(Potential { mesh, element, values: x, info })
}

/// PCG with the solver tolerances of `params`.
fn run<A: LinearOperator, M: Preconditioner>(
    a: &A,
    m: &M,
    b: &[f64],
    x: &mut [f64],
    params: &LaplaceParams,
) -> Result<crate::linalg::CgInfo, LaplaceError> {
    Ok(pcg(a, m, b, x, &params.solver)?)
}
