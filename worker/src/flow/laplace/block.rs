//! The solver's pieces for one block of a larger structured mesh, for the distributed solve
//! of `crate::parallel::solve`: the block's stiffness matrix without boundary conditions
//! (its share of the global operator, summed over the blocks that hold a node), the block's
//! face integrals (its share of the Neumann load) and a multigrid V-cycle for the block with
//! essential conditions on chosen faces (the local solver of an additive Schwarz method).

use super::multigrid::{FixedSet, MgConfig, Multigrid};
use super::q2op::Q2Operator;
use super::shape;
use super::stencil::{Inverted, Stencil};
use super::{Element, LaplaceError, LaplaceParams};
use crate::linalg::{LinearOperator, Preconditioner};
use crate::stack::HexMesh;

/// The element stiffness matrices of one block summed over its elements, K_s = Σ_{e ⊂ s} K_e
/// [seed Eq. 1.8], no essential conditions.
#[derive(Debug, Clone)]
pub struct BlockOperator(Op);

#[derive(Debug, Clone)]
enum Op {
    Q1(Stencil),
    Q2(Q2Operator),
}

impl BlockOperator {
    /// Assembles K_s on `mesh` (Q2 needs odd node counts, i.e. an even number of linear
    /// elements per direction, aligned with the global Q2 elements).
    pub fn assemble(mesh: &HexMesh, element: Element) -> Result<BlockOperator, LaplaceError> {
        let inverted =
            |e: Inverted| LaplaceError::InvertedElement { element, index: e.element, det: e.det };
        match element {
            Element::Q1 => Ok(BlockOperator(Op::Q1(Stencil::assemble_q1(mesh).map_err(inverted)?))),
            Element::Q2 => {
                if !mesh.has_quadratic() {
                    return Err(LaplaceError::NotQuadratic {
                        nx: mesh.nx,
                        ny: mesh.ny,
                        nz: mesh.nz,
                    });
                }
                Ok(BlockOperator(Op::Q2(Q2Operator::assemble(mesh).map_err(inverted)?)))
            }
        }
    }

    /// y = K_s·x.
    pub fn apply(&self, x: &[f64], y: &mut [f64]) {
        match &self.0 {
            Op::Q1(st) => st.apply(x, y),
            Op::Q2(op) => op.apply_full(x, y),
        }
    }
}

/// The bottom (k = 0) and top (k = nz − 1) face integrals of the block: per node ∫ N_a dA and
/// the two face areas (see `shape::face_integrals`).
pub fn face_integrals(mesh: &HexMesh, element: Element) -> (Vec<f64>, Vec<f64>, f64, f64) {
    shape::face_integrals(mesh, element.order())
}

/// Which nodes of a block are essential (zero) in its local problem: whole faces, in the
/// order i = 0, i = nx − 1, j = 0, j = ny − 1, k = 0, k = nz − 1, and node (0, 0, 0).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FixedFaces {
    pub faces: [bool; 6],
    pub corner: bool,
}

impl FixedFaces {
    /// The mask on an nx × ny × nz grid.
    pub fn mask(self, dims: [usize; 3]) -> Vec<bool> {
        FixedSet::Faces(self).mask(dims)
    }
}

/// One multigrid V-cycle (the serial solver's: Q1 rediscretization, symmetric Gauss–Seidel,
/// banded Cholesky on the coarsest grid) for the Q1 operator of a block with the nodes of
/// `fixed` essential: a symmetric positive definite approximation of the inverse of the
/// block's Dirichlet problem, zero at the fixed nodes when the input is zero there.
#[derive(Debug, Clone)]
pub struct BlockVCycle(Multigrid);

impl BlockVCycle {
    pub fn new(
        mesh: &HexMesh,
        fixed: FixedFaces,
        params: &LaplaceParams,
    ) -> Result<BlockVCycle, LaplaceError> {
        // Tolerant of folds: the V-cycle only preconditions (the block's operator is assembled
        // strictly), and the coarse grid of the distributed solve can fold.
        let mut st = Stencil::assemble_q1_with(mesh, true).map_err(|e| {
            LaplaceError::InvertedElement { element: Element::Q1, index: e.element, det: e.det }
        })?;
        let set = FixedSet::Faces(fixed);
        st.bake_fixed(&set.mask(st.dims));
        let cfg = MgConfig {
            sweeps: params.smoothing_sweeps,
            max_levels: params.max_levels,
            coarsest_unknowns: params.coarsest_unknowns,
            direct_limit: params.direct_limit,
            coarse_sweeps: params.coarse_sweeps,
        };
        Ok(BlockVCycle(Multigrid::new(mesh, st, set, &cfg)))
    }

    /// z = V·r (`r` should be zero at the fixed nodes; z is then zero there too).
    pub fn apply(&self, r: &[f64], z: &mut [f64]) {
        self.0.apply(r, z);
    }

    /// z = M_k·r: `k` V-cycles as a stationary iteration from zero, z ← z + V·(r − A·z)
    /// (k ≤ 1: one V-cycle). Symmetric positive definite like V itself (M_k = Σ_{i<k}
    /// (I − V·A)^i·V), and closer to A⁻¹.
    pub fn apply_cycles(&self, r: &[f64], z: &mut [f64], k: usize) {
        self.0.apply(r, z);
        let mut res = vec![0.0; r.len()];
        let mut dz = vec![0.0; r.len()];
        for _ in 1..k {
            self.0.fine().apply(z, &mut res);
            for (q, b) in res.iter_mut().zip(r) {
                *q = b - *q;
            }
            self.0.apply(&res, &mut dz);
            for (x, d) in z.iter_mut().zip(&dz) {
                *x += d;
            }
        }
    }

    /// Multigrid levels.
    pub fn levels(&self) -> usize {
        self.0.levels()
    }

    /// The grids' node dimensions, fine first, and whether the coarsest is solved directly
    /// (banded Cholesky) rather than by Gauss–Seidel sweeps.
    pub fn shape(&self) -> (Vec<[usize; 3]>, bool) {
        self.0.shape()
    }
}
