//! Gradient fields ∇p on a [`HexMesh`] as the streamline tracer sees them [seed 1.4.6]:
//! a value per (element, reference coordinate ξ ∈ [0,1]³), behind the [`GradientField`] trait.
//!
//! Elements are isoparametric: the geometry map x(ξ) uses the same Lagrange basis as the
//! field — trilinear over the 8 corners of a linear cell (Q1), triquadratic over the 27
//! nodes of a 2 × 2 × 2 block of linear cells (Q2, [`HexMesh::quadratic_elements`]).
//! A consequence the tests use: nodal values of a linear function a·x + b are reproduced
//! exactly by either basis on any (even distorted) mesh, because Σ N_c = 1 and
//! Σ N_c X_c = x(ξ); so ∇p = a exactly.

use super::trilinear::{self, Trilinear};
use crate::geom::{Point3, Vector3};
use crate::stack::HexMesh;

/// Ansatz order of the elements the field lives on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Order {
    /// Trilinear 8-node elements = the linear cells, (nx−1)·(ny−1)·(nz−1) of them.
    Q1,
    /// Triquadratic 27-node elements over 2 × 2 × 2 linear cells; needs odd node counts.
    Q2,
}

impl Order {
    /// Elements per direction on `mesh` (0 if the mesh has too few nodes).
    pub fn cells(self, mesh: &HexMesh) -> [usize; 3] {
        let n = [mesh.nx, mesh.ny, mesh.nz].map(|n| n.saturating_sub(1));
        match self {
            Order::Q1 => n,
            Order::Q2 => n.map(|e| e / 2),
        }
    }

    /// Nodes per element edge: 2 (Q1) or 3 (Q2).
    pub fn nodes_per_edge(self) -> usize {
        match self {
            Order::Q1 => 2,
            Order::Q2 => 3,
        }
    }
}

/// A gradient field on a structured hex mesh, evaluated per element.
///
/// `cell` is a linear cell index (Q1) or a quadratic element index (Q2), each component
/// below [`Order::cells`]; `xi` are the element's reference coordinates in [0,1]³.
/// Implementations must not panic: for an invalid `cell` they return a non-finite vector,
/// which the tracer reports as [`super::Termination::InvalidGradient`].
pub trait GradientField: Sync {
    fn mesh(&self) -> &HexMesh;
    fn order(&self) -> Order;
    fn gradient(&self, cell: [usize; 3], xi: [f64; 3]) -> Vector3;
}

/// Why a field cannot be built on a mesh.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FieldError {
    #[error("{field} has {got} entries, the mesh has {want} nodes")]
    LengthMismatch { field: &'static str, got: usize, want: usize },
    #[error("{field}[{index}] is not finite")]
    NonFinite { field: &'static str, index: usize },
    #[error("quadratic elements need odd node counts ≥ 3, the mesh has {nx}×{ny}×{nz}")]
    NoQuadraticElements { nx: usize, ny: usize, nz: usize },
    #[error("the mesh has {nodes} nodes for {nx}×{ny}×{nz} (need ≥ 2 per direction)")]
    BadMesh { nx: usize, ny: usize, nz: usize, nodes: usize },
}

/// Checks that `mesh` carries elements of `order`.
pub fn check_mesh(mesh: &HexMesh, order: Order) -> Result<(), FieldError> {
    let (nx, ny, nz) = (mesh.nx, mesh.ny, mesh.nz);
    if nx < 2 || ny < 2 || nz < 2 || mesh.nodes.len() != nx * ny * nz {
        return Err(FieldError::BadMesh { nx, ny, nz, nodes: mesh.nodes.len() });
    }
    if order == Order::Q2 && !mesh.has_quadratic() {
        return Err(FieldError::NoQuadraticElements { nx, ny, nz });
    }
    Ok(())
}

/// The "s" variant [reference §2.5]: ∇p from the nodal solution p through the element's
/// ansatz functions, ∇p(ξ) = J(ξ)⁻ᵀ Σ_c p_c ∇_ξ N_c(ξ), J = ∂x/∂ξ. Elementwise constant on
/// affine Q1 cells (seed 1.4.6), discontinuous across element faces.
#[derive(Debug, Clone)]
pub struct SolutionGradient<'a> {
    mesh: &'a HexMesh,
    order: Order,
    values: Vec<f64>,
}

impl<'a> SolutionGradient<'a> {
    /// `values[n]` = p at node n (mesh node numbering).
    pub fn new(mesh: &'a HexMesh, order: Order, values: Vec<f64>) -> Result<Self, FieldError> {
        check_mesh(mesh, order)?;
        check_nodal(mesh, "values", values.len(), values.iter().map(|v| v.is_finite()))?;
        Ok(SolutionGradient { mesh, order, values })
    }

    /// The nodal values.
    pub fn values(&self) -> &[f64] {
        &self.values
    }
}

impl GradientField for SolutionGradient<'_> {
    fn mesh(&self) -> &HexMesh {
        self.mesh
    }
    fn order(&self) -> Order {
        self.order
    }
    fn gradient(&self, cell: [usize; 3], xi: [f64; 3]) -> Vector3 {
        if self.order == Order::Q1 {
            return self.gradient_q1(cell, xi);
        }
        let Some(b) = ElementBasis::new(self.mesh, self.order, cell, xi) else {
            return Vector3::repeat(f64::NAN);
        };
        let mut g_xi = [0.0; 3];
        for c in 0..b.n {
            let u = self.values[b.nodes[c]];
            for s in 0..3 {
                g_xi[s] += u * b.grad[c][s];
            }
        }
        let j = b.jacobian(self.mesh);
        let jt = [0, 1, 2].map(|r| [0, 1, 2].map(|s| j[s][r]));
        match solve3(&jt, g_xi) {
            Some(g) => Vector3::new(g[0], g[1], g[2]),
            None => Vector3::repeat(f64::NAN),
        }
    }
}

impl SolutionGradient<'_> {
    /// [`GradientField::gradient`] on a trilinear cell through the [`Trilinear`] kernel.
    fn gradient_q1(&self, cell: [usize; 3], xi: [f64; 3]) -> Vector3 {
        let Some(e) = Trilinear::new(self.mesh, cell) else {
            return Vector3::repeat(f64::NAN);
        };
        let (_, dn) = trilinear::basis(xi);
        let mut g_xi = [0.0; 3];
        for c in 0..8 {
            let u = self.values[e.nodes[c]];
            for s in 0..3 {
                g_xi[s] += u * dn[c][s];
            }
        }
        let j = e.jacobian_with(&dn);
        let jt = [0, 1, 2].map(|r| [0, 1, 2].map(|s| j[s][r]));
        match solve3(&jt, g_xi) {
            Some(g) => Vector3::new(g[0], g[1], g[2]),
            None => Vector3::repeat(f64::NAN),
        }
    }
}

/// The "g" variant [reference §2.5]: interpolation of a nodal gradient field,
/// g(ξ) = Σ_c N_c(ξ) g_c — trilinear (Q1) or triquadratic (Q2).
#[derive(Debug, Clone)]
pub struct NodalGradientField<'a> {
    mesh: &'a HexMesh,
    order: Order,
    gradients: Vec<Vector3>,
}

impl<'a> NodalGradientField<'a> {
    /// `gradients[n]` = ∇p at node n.
    pub fn new(
        mesh: &'a HexMesh,
        order: Order,
        gradients: Vec<Vector3>,
    ) -> Result<Self, FieldError> {
        check_mesh(mesh, order)?;
        let finite = gradients.iter().map(|g| g.iter().all(|c| c.is_finite()));
        check_nodal(mesh, "gradients", gradients.len(), finite)?;
        Ok(NodalGradientField { mesh, order, gradients })
    }
}

impl GradientField for NodalGradientField<'_> {
    fn mesh(&self) -> &HexMesh {
        self.mesh
    }
    fn order(&self) -> Order {
        self.order
    }
    fn gradient(&self, cell: [usize; 3], xi: [f64; 3]) -> Vector3 {
        if self.order == Order::Q1 {
            let Some(e) = Trilinear::new(self.mesh, cell) else {
                return Vector3::repeat(f64::NAN);
            };
            let (n, _) = trilinear::basis(xi);
            return (0..8).map(|c| self.gradients[e.nodes[c]] * n[c]).sum();
        }
        match ElementBasis::new(self.mesh, self.order, cell, xi) {
            Some(b) => (0..b.n).map(|c| self.gradients[b.nodes[c]] * b.value[c]).sum(),
            None => Vector3::repeat(f64::NAN),
        }
    }
}

/// A field given as a function of position, f(x(ξ)), on the trilinear cells of a mesh:
/// manufactured fields for tests and the Euler/RK4 study, or any analytic flow.
pub struct AnalyticField<'a, F> {
    mesh: &'a HexMesh,
    f: F,
}

impl<F> std::fmt::Debug for AnalyticField<'_, F> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("AnalyticField")
            .field("mesh", &(self.mesh.nx, self.mesh.ny, self.mesh.nz))
            .finish()
    }
}

impl<'a, F: Fn(Point3) -> Vector3 + Sync> AnalyticField<'a, F> {
    pub fn new(mesh: &'a HexMesh, f: F) -> Self {
        AnalyticField { mesh, f }
    }
}

impl<F: Fn(Point3) -> Vector3 + Sync> GradientField for AnalyticField<'_, F> {
    fn mesh(&self) -> &HexMesh {
        self.mesh
    }
    fn order(&self) -> Order {
        Order::Q1
    }
    fn gradient(&self, cell: [usize; 3], xi: [f64; 3]) -> Vector3 {
        match Trilinear::new(self.mesh, cell) {
            Some(e) => (self.f)(e.point(xi)),
            None => Vector3::repeat(f64::NAN),
        }
    }
}

fn check_nodal(
    mesh: &HexMesh,
    field: &'static str,
    got: usize,
    mut finite: impl Iterator<Item = bool>,
) -> Result<(), FieldError> {
    if got != mesh.nodes.len() {
        return Err(FieldError::LengthMismatch { field, got, want: mesh.nodes.len() });
    }
    match finite.position(|ok| !ok) {
        Some(index) => Err(FieldError::NonFinite { field, index }),
        None => Ok(()),
    }
}

/// 1D Lagrange basis on [0,1] and its derivative: linear (1−t, t) or quadratic on the
/// nodes 0, ½, 1: ((1−t)(1−2t), 4t(1−t), t(2t−1)), derivatives (4t−3, 4−8t, 4t−1).
fn lagrange(order: Order, t: f64) -> ([f64; 3], [f64; 3]) {
    match order {
        Order::Q1 => ([1.0 - t, t, 0.0], [-1.0, 1.0, 0.0]),
        Order::Q2 => (
            [(1.0 - t) * (1.0 - 2.0 * t), 4.0 * t * (1.0 - t), t * (2.0 * t - 1.0)],
            [4.0 * t - 3.0, 4.0 - 8.0 * t, 4.0 * t - 1.0],
        ),
    }
}

/// The tensor-product basis N_c(ξ) = L_a(ξ₁) L_b(ξ₂) L_d(ξ₃) of one element at one ξ,
/// nodes in lexicographic order (x fastest) as in [`HexMesh::linear_elements`] /
/// [`HexMesh::quadratic_elements`].
#[derive(Debug, Clone)]
pub(crate) struct ElementBasis {
    pub n: usize,
    pub nodes: [usize; 27],
    pub value: [f64; 27],
    /// ∇_ξ N_c.
    pub grad: [[f64; 3]; 27],
}

impl ElementBasis {
    /// `None` if `cell` is not an element of `order` on `mesh`.
    pub fn new(mesh: &HexMesh, order: Order, cell: [usize; 3], xi: [f64; 3]) -> Option<Self> {
        let dims = order.cells(mesh);
        if (0..3).any(|a| cell[a] >= dims[a]) || mesh.nodes.len() != mesh.nx * mesh.ny * mesh.nz {
            return None;
        }
        let m = order.nodes_per_edge();
        let base = cell.map(|c| c * (m - 1));
        let [(vx, dx), (vy, dy), (vz, dz)] = xi.map(|t| lagrange(order, t));
        let mut b =
            ElementBasis { n: m * m * m, nodes: [0; 27], value: [0.0; 27], grad: [[0.0; 3]; 27] };
        let mut c = 0;
        for k in 0..m {
            for j in 0..m {
                for i in 0..m {
                    b.nodes[c] = mesh.index(base[0] + i, base[1] + j, base[2] + k);
                    b.value[c] = vx[i] * vy[j] * vz[k];
                    b.grad[c] =
                        [dx[i] * vy[j] * vz[k], vx[i] * dy[j] * vz[k], vx[i] * vy[j] * dz[k]];
                    c += 1;
                }
            }
        }
        Some(b)
    }

    /// x(ξ) = Σ N_c X_c.
    pub fn point(&self, mesh: &HexMesh) -> Point3 {
        let s: Vector3 =
            (0..self.n).map(|c| mesh.nodes[self.nodes[c]].coords * self.value[c]).sum();
        Point3::from(s)
    }

    /// J[r][s] = ∂x_r/∂ξ_s = Σ X_c,r ∂N_c/∂ξ_s.
    pub fn jacobian(&self, mesh: &HexMesh) -> [[f64; 3]; 3] {
        let mut j = [[0.0; 3]; 3];
        for c in 0..self.n {
            let x = mesh.nodes[self.nodes[c]];
            for r in 0..3 {
                for s in 0..3 {
                    j[r][s] += x[r] * self.grad[c][s];
                }
            }
        }
        j
    }
}

/// Solves the 3 × 3 system A y = b by Cramer's rule; `None` if A is singular (det = 0)
/// or the solution is not finite.
pub(crate) fn solve3(a: &[[f64; 3]; 3], b: [f64; 3]) -> Option<[f64; 3]> {
    let det3 = |m: &[[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det3(a);
    if d == 0.0 || !d.is_finite() {
        return None;
    }
    let mut y = [0.0; 3];
    for col in 0..3 {
        let mut m = *a;
        for r in 0..3 {
            m[r][col] = b[r];
        }
        y[col] = det3(&m) / d;
    }
    y.iter().all(|v| v.is_finite()).then_some(y)
}
