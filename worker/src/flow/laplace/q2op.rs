//! The Q2 stiffness matrix as stored element matrices: per 27-node element the upper triangle
//! of K_e (378 f64), applied element by element. That is ≈ 47 f64 a node, less than CSR
//! (≈ 64 nonzeros a row for triquadratic elements, plus indices) and assembly-free.

use super::shape::{self, MAX_LOCAL, Rule};
use super::stencil::Inverted;
use crate::geom::Point3;
use crate::linalg::LinearOperator;
use crate::stack::HexMesh;

/// Entries of a packed upper triangle of a 27 × 27 matrix.
const PACKED: usize = 27 * 28 / 2;

/// Σ_e K_e over the triquadratic elements, with optional essential nodes: `apply` computes
/// the symmetrically reduced operator (identity rows and columns at fixed nodes).
#[derive(Debug, Clone)]
pub(super) struct Q2Operator {
    n: usize,
    elements: Vec<[u32; 27]>,
    k: Vec<f64>,
    fixed: Vec<bool>,
}

impl Q2Operator {
    /// Assembles the element matrices with 3³ Gauss points; needs odd node counts (checked by
    /// the caller).
    pub fn assemble(mesh: &HexMesh) -> Result<Q2Operator, Inverted> {
        let rule = Rule::stiffness(2);
        let elements = mesh.quadratic_elements().unwrap_or_default();
        let (ex, ey) = ((mesh.nx - 1) / 2, (mesh.ny - 1) / 2);
        let mut k = Vec::with_capacity(elements.len() * PACKED);
        let mut full = [0.0; MAX_LOCAL * MAX_LOCAL];
        let mut xs = [Point3::origin(); MAX_LOCAL];
        for (e, nodes) in elements.iter().enumerate() {
            for (x, &g) in xs.iter_mut().zip(nodes) {
                *x = mesh.nodes[g as usize];
            }
            shape::stiffness(&rule, &xs, &mut full)
                .map_err(|det| Inverted { element: (e % ex, (e / ex) % ey, e / (ex * ey)), det })?;
            for a in 0..27 {
                k.extend_from_slice(&full[a * 27 + a..a * 27 + 27]);
            }
        }
        let n = mesh.nodes.len();
        Ok(Q2Operator { n, elements, k, fixed: vec![false; n] })
    }

    /// y = K·x without any essential conditions (used to move Dirichlet data to the
    /// right-hand side).
    pub fn apply_full(&self, x: &[f64], y: &mut [f64]) {
        self.apply_masked(x, y, false);
    }

    /// Declares the essential nodes of [`LinearOperator::apply`].
    pub fn set_fixed(&mut self, fixed: Vec<bool>) {
        self.fixed = fixed;
    }

    /// The diagonal of the reduced operator.
    pub fn diagonal(&self) -> Vec<f64> {
        let mut d = vec![0.0; self.n];
        for (e, nodes) in self.elements.iter().enumerate() {
            let ke = &self.k[e * PACKED..(e + 1) * PACKED];
            let mut p = 0;
            for a in 0..27 {
                d[nodes[a] as usize] += ke[p];
                p += 27 - a;
            }
        }
        for (d, &f) in d.iter_mut().zip(&self.fixed) {
            if f {
                *d = 1.0;
            }
        }
        d
    }

    fn apply_masked(&self, x: &[f64], y: &mut [f64], masked: bool) {
        y.fill(0.0);
        let mut xe = [0.0; 27];
        let mut ye = [0.0; 27];
        for (e, nodes) in self.elements.iter().enumerate() {
            for a in 0..27 {
                let g = nodes[a] as usize;
                xe[a] = if masked && self.fixed[g] { 0.0 } else { x[g] };
            }
            ye.fill(0.0);
            let ke = &self.k[e * PACKED..(e + 1) * PACKED];
            let mut p = 0;
            for a in 0..27 {
                let mut s = ke[p] * xe[a];
                for b in a + 1..27 {
                    let v = ke[p + b - a];
                    s += v * xe[b];
                    ye[b] += v * xe[a];
                }
                ye[a] += s;
                p += 27 - a;
            }
            for a in 0..27 {
                y[nodes[a] as usize] += ye[a];
            }
        }
        if masked {
            for ((y, &x), &f) in y.iter_mut().zip(x).zip(&self.fixed) {
                if f {
                    *y = x;
                }
            }
        }
    }
}

impl LinearOperator for Q2Operator {
    fn dim(&self) -> usize {
        self.n
    }

    fn apply(&self, x: &[f64], y: &mut [f64]) {
        self.apply_masked(x, y, true);
    }
}
