//! The Q1 stiffness matrix of a structured hexahedral mesh as a 27-point stencil: node n
//! stores its couplings to the nodes at offsets (dᵢ, dⱼ, d_k) ∈ {−1,0,1}³ as 27 f64 (216
//! bytes a node, against ≈ 324 for CSR with u32 indices), applied line by line without
//! index arrays. Also the Gauss–Seidel sweeps the multigrid smoother is made of.

use super::shape::{self, MAX_LOCAL, Rule};
use crate::geom::Point3;
use crate::linalg::LinearOperator;
use crate::stack::HexMesh;

/// Position of the centre (diagonal) entry in a stencil.
pub(super) const CENTRE: usize = 13;

/// Stencil slot of offset (di, dj, dk) ∈ {−1,0,1}³.
#[inline]
fn slot(di: isize, dj: isize, dk: isize) -> usize {
    ((dk + 1) * 9 + (dj + 1) * 3 + (di + 1)) as usize
}

/// A 27-point stencil operator on an nx × ny × nz node grid (node index (k·ny + j)·nx + i).
/// Couplings leaving the grid are zero.
#[derive(Debug, Clone)]
pub(super) struct Stencil {
    pub dims: [usize; 3],
    pub a: Vec<[f64; 27]>,
}

/// An element whose Jacobian determinant is not positive at a Gauss point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Inverted {
    pub element: (usize, usize, usize),
    pub det: f64,
}

impl Stencil {
    /// Assembles the Q1 stiffness matrix K = Σ_e K_e [seed Eq. 1.8] with 2³ Gauss points.
    pub fn assemble_q1(mesh: &HexMesh) -> Result<Stencil, Inverted> {
        Self::assemble_q1_with(mesh, false)
    }

    /// [`Stencil::assemble_q1`]; with `tolerant`, inverted Gauss points count with |det J|
    /// ([`shape::stiffness_with`]) instead of failing: for multigrid coarse levels.
    pub fn assemble_q1_with(mesh: &HexMesh, tolerant: bool) -> Result<Stencil, Inverted> {
        let rule = Rule::stiffness(1);
        let mut st =
            Stencil { dims: [mesh.nx, mesh.ny, mesh.nz], a: vec![[0.0; 27]; mesh.nodes.len()] };
        let mut idx = [0usize; MAX_LOCAL];
        let mut xs = [Point3::origin(); MAX_LOCAL];
        let mut k = [0.0; 64];
        for ek in 0..mesh.nz - 1 {
            for ej in 0..mesh.ny - 1 {
                for ei in 0..mesh.nx - 1 {
                    shape::gather(mesh, 1, [ei, ej, ek], &mut idx, &mut xs);
                    shape::stiffness_with(&rule, &xs[..8], &mut k, tolerant)
                        .map_err(|det| Inverted { element: (ei, ej, ek), det })?;
                    for a in 0..8 {
                        let row = &mut st.a[idx[a]];
                        for b in 0..8 {
                            let d = |c: usize, s: usize| ((c >> s) & 1) as isize;
                            let o = slot(d(b, 0) - d(a, 0), d(b, 1) - d(a, 1), d(b, 2) - d(a, 2));
                            row[o] += k[a * 8 + b];
                        }
                    }
                }
            }
        }
        Ok(st)
    }

    /// Number of nodes.
    pub fn len(&self) -> usize {
        self.a.len()
    }

    /// Imposes essential conditions symmetrically: rows of fixed nodes become identity rows,
    /// couplings of free nodes to fixed nodes are removed (their contribution belongs on the
    /// right-hand side, moved there by the caller before this call).
    pub fn bake_fixed(&mut self, fixed: &[bool]) {
        let [nx, ny, nz] = self.dims;
        for k in 0..nz {
            for j in 0..ny {
                for i in 0..nx {
                    let n = (k * ny + j) * nx + i;
                    if fixed[n] {
                        self.a[n] = [0.0; 27];
                        self.a[n][CENTRE] = 1.0;
                        continue;
                    }
                    for_neighbours(self.dims, i, j, k, |o, m| {
                        if fixed[m] {
                            self.a[n][o] = 0.0;
                        }
                    });
                }
            }
        }
    }

    /// Σ_{o ≠ centre} a_n,o · x_{n+o}: the off-diagonal part of row n = (i, j, k).
    #[inline]
    fn off_diagonal(&self, x: &[f64], i: usize, j: usize, k: usize) -> f64 {
        let [nx, ny, nz] = self.dims;
        let n = (k * ny + j) * nx + i;
        let row = &self.a[n];
        let mut s = 0.0;
        let (k0, k1) = (k.saturating_sub(1), (k + 1).min(nz - 1));
        let (j0, j1) = (j.saturating_sub(1), (j + 1).min(ny - 1));
        let (i0, i1) = (i.saturating_sub(1), (i + 1).min(nx - 1));
        for kk in k0..=k1 {
            for jj in j0..=j1 {
                let base = (kk * ny + jj) * nx;
                let o = 9 * (kk + 1 - k) + 3 * (jj + 1 - j) + 1;
                for ii in i0..=i1 {
                    s += row[o + ii - i] * x[base + ii];
                }
            }
        }
        s - row[CENTRE] * x[n]
    }

    /// One Gauss–Seidel sweep x_n ← (b_n − Σ_{m≠n} a_nm x_m)/a_nn in lexicographic order
    /// (`forward`) or its reverse. A forward sweep followed by a backward one is the symmetric
    /// Gauss–Seidel smoother.
    ///
    /// Interior nodes take [`Stencil::off_diagonal_interior`], the same sum in the same order
    /// without the bounds: the same bits, without the index arithmetic of the general row.
    pub fn gauss_seidel(&self, b: &[f64], x: &mut [f64], forward: bool) {
        let [nx, ny, nz] = self.dims;
        let mut node = |i: usize, j: usize, k: usize| {
            let n = (k * ny + j) * nx + i;
            let d = self.a[n][CENTRE];
            let inner = i > 0 && j > 0 && k > 0 && i + 1 < nx && j + 1 < ny && k + 1 < nz;
            let off = if inner {
                self.off_diagonal_interior(x, n)
            } else {
                self.off_diagonal(x, i, j, k)
            };
            x[n] = (b[n] - off) / d;
        };
        if forward {
            for k in 0..nz {
                for j in 0..ny {
                    for i in 0..nx {
                        node(i, j, k);
                    }
                }
            }
        } else {
            for k in (0..nz).rev() {
                for j in (0..ny).rev() {
                    for i in (0..nx).rev() {
                        node(i, j, k);
                    }
                }
            }
        }
    }

    /// [`Stencil::off_diagonal`] of a node n with all 26 neighbours in the grid.
    #[inline]
    fn off_diagonal_interior(&self, x: &[f64], n: usize) -> f64 {
        let [nx, ny, _] = self.dims;
        let row = &self.a[n];
        let mut s = 0.0;
        for dk in 0..3 {
            for dj in 0..3 {
                let base = n + dk * nx * ny + dj * nx - nx * ny - nx - 1;
                let o = 9 * dk + 3 * dj;
                let xs = &x[base..base + 3];
                s += row[o] * xs[0];
                s += row[o + 1] * xs[1];
                s += row[o + 2] * xs[2];
            }
        }
        s - row[CENTRE] * x[n]
    }

    /// The diagonal entries.
    pub fn diagonal(&self) -> Vec<f64> {
        self.a.iter().map(|r| r[CENTRE]).collect()
    }
}

/// Calls f(slot, neighbour index) for the in-grid neighbours of node (i, j, k), itself included.
#[inline]
fn for_neighbours(dims: [usize; 3], i: usize, j: usize, k: usize, mut f: impl FnMut(usize, usize)) {
    let [nx, ny, nz] = dims;
    for kk in k.saturating_sub(1)..=(k + 1).min(nz - 1) {
        for jj in j.saturating_sub(1)..=(j + 1).min(ny - 1) {
            for ii in i.saturating_sub(1)..=(i + 1).min(nx - 1) {
                let o = 9 * (kk + 1 - k) + 3 * (jj + 1 - j) + (ii + 1 - i);
                f(o, (kk * ny + jj) * nx + ii);
            }
        }
    }
}

impl LinearOperator for Stencil {
    fn dim(&self) -> usize {
        self.a.len()
    }

    /// y = A·x, one grid line (fixed j, k) at a time: for each of the 9 neighbour lines the
    /// three x-offsets are applied with contiguous access.
    fn apply(&self, x: &[f64], y: &mut [f64]) {
        let [nx, ny, nz] = self.dims;
        for k in 0..nz {
            for j in 0..ny {
                let row = (k * ny + j) * nx;
                let yl = &mut y[row..row + nx];
                yl.fill(0.0);
                let st = &self.a[row..row + nx];
                for kk in k.saturating_sub(1)..=(k + 1).min(nz - 1) {
                    for jj in j.saturating_sub(1)..=(j + 1).min(ny - 1) {
                        let nb = (kk * ny + jj) * nx;
                        let xl = &x[nb..nb + nx];
                        let o = 9 * (kk + 1 - k) + 3 * (jj + 1 - j) + 1;
                        line(st, xl, yl, o);
                    }
                }
            }
        }
    }
}

/// y_i += a_i,o−1 x_{i−1} + a_i,o x_i + a_i,o+1 x_{i+1} along one grid line.
#[inline]
fn line(st: &[[f64; 27]], xl: &[f64], yl: &mut [f64], o: usize) {
    let nx = xl.len();
    if nx == 1 {
        yl[0] += st[0][o] * xl[0];
        return;
    }
    yl[0] += st[0][o] * xl[0] + st[0][o + 1] * xl[1];
    for i in 1..nx - 1 {
        let s = &st[i];
        yl[i] += s[o - 1] * xl[i - 1] + s[o] * xl[i] + s[o + 1] * xl[i + 1];
    }
    let l = nx - 1;
    yl[l] += st[l][o - 1] * xl[l - 1] + st[l][o] * xl[l];
}
