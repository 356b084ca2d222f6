//! The trilinear (Q1) element kernel of the tracer: one cell's 8 corners gathered once, its
//! map x(ξ) = Σ_c N_c(ξ) X_c, the Jacobian J = ∂x/∂ξ and the basis gradients ∇_ξ N_c —
//! the same formulas as the general 27-node [`ElementBasis`](super::field::ElementBasis),
//! without its 1 KB of zero-filled arrays per evaluation. Point location (Newton) and the
//! gradient evaluate it tens of millions of times in a fiber job: measured on the biceps
//! 33 × 33 (RK4, h = 0.01), building `ElementBasis` and copying it was half the trace time.

use crate::geom::{Point3, Vector3};
use crate::stack::HexMesh;

/// The corners of one trilinear cell, lexicographic (x fastest): corner c = a + 2b + 4d is
/// node (i + a, j + b, k + d).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Trilinear {
    pub nodes: [usize; 8],
    pub x: [Vector3; 8],
}

/// N_c(ξ) and ∇_ξ N_c(ξ) of the 8 trilinear basis functions, N_c = L_a(ξ₁) L_b(ξ₂) L_d(ξ₃)
/// with L_0(t) = 1 − t, L_1(t) = t.
#[inline]
pub(crate) fn basis(xi: [f64; 3]) -> ([f64; 8], [[f64; 3]; 8]) {
    let l = xi.map(|t| [1.0 - t, t]);
    let dl = [-1.0, 1.0];
    let mut n = [0.0; 8];
    let mut g = [[0.0; 3]; 8];
    for c in 0..8 {
        let (a, b, d) = (c & 1, (c >> 1) & 1, c >> 2);
        n[c] = l[0][a] * l[1][b] * l[2][d];
        g[c] = [dl[a] * l[1][b] * l[2][d], l[0][a] * dl[b] * l[2][d], l[0][a] * l[1][b] * dl[d]];
    }
    (n, g)
}

impl Trilinear {
    /// `None` if `cell` is not a linear cell of `mesh` (or the node array does not match the
    /// mesh's dimensions).
    #[inline]
    pub fn new(mesh: &HexMesh, cell: [usize; 3]) -> Option<Self> {
        let (nx, ny, nz) = (mesh.nx, mesh.ny, mesh.nz);
        if cell[0] + 1 >= nx || cell[1] + 1 >= ny || cell[2] + 1 >= nz {
            return None;
        }
        if mesh.nodes.len() != nx * ny * nz {
            return None;
        }
        let base = mesh.index(cell[0], cell[1], cell[2]);
        let mut nodes = [0; 8];
        let mut x = [Vector3::zeros(); 8];
        for c in 0..8 {
            nodes[c] = base + (c & 1) + ((c >> 1) & 1) * nx + (c >> 2) * nx * ny;
            x[c] = mesh.nodes[nodes[c]].coords;
        }
        Some(Trilinear { nodes, x })
    }

    /// x(ξ) and J[r][s] = ∂x_r/∂ξ_s.
    #[inline]
    pub fn point_and_jacobian(&self, xi: [f64; 3]) -> (Point3, [[f64; 3]; 3]) {
        let (n, g) = basis(xi);
        let mut p = Vector3::zeros();
        for c in 0..8 {
            p += self.x[c] * n[c];
        }
        (Point3::from(p), self.jacobian_with(&g))
    }

    /// x(ξ).
    #[inline]
    pub fn point(&self, xi: [f64; 3]) -> Point3 {
        let (n, _) = basis(xi);
        let mut p = Vector3::zeros();
        for c in 0..8 {
            p += self.x[c] * n[c];
        }
        Point3::from(p)
    }

    /// J = Σ_c X_c ⊗ ∇_ξ N_c for given basis gradients.
    #[inline]
    pub fn jacobian_with(&self, g: &[[f64; 3]; 8]) -> [[f64; 3]; 3] {
        let mut j = [[0.0; 3]; 3];
        for c in 0..8 {
            for r in 0..3 {
                for s in 0..3 {
                    j[r][s] += self.x[c][r] * g[c][s];
                }
            }
        }
        j
    }
}
