//! Sparse linear algebra for the FEM stages: a compressed-sparse-row matrix and a
//! preconditioned conjugate-gradient solver for symmetric positive definite systems.
//!
//! The solver is written against two small traits, [`LinearOperator`] and
//! [`Preconditioner`], so that the 3D Laplace stage can plug in a matrix-free operator or a
//! multigrid preconditioner beside the [`Jacobi`] one used here. [`cg`] is the common case:
//! a [`Csr`] matrix with Jacobi preconditioning.

use thiserror::Error;

/// A square sparse matrix in compressed-sparse-row form. Within a row the column indices are
/// strictly increasing.
#[derive(Debug, Clone, PartialEq)]
pub struct Csr {
    n: usize,
    row_start: Vec<usize>,
    cols: Vec<u32>,
    vals: Vec<f64>,
}

impl Csr {
    /// Builds an n×n matrix from (row, col, value) triplets; duplicate positions are summed
    /// (the usual FEM assembly). Entries outside the matrix are an error.
    pub fn from_triplets(n: usize, triplets: &[(usize, usize, f64)]) -> Result<Csr, SolveError> {
        if n > u32::MAX as usize {
            return Err(SolveError::TooLarge { n });
        }
        let mut count = vec![0usize; n + 1];
        for &(r, c, _) in triplets {
            if r >= n || c >= n {
                return Err(SolveError::IndexOutOfRange { row: r, col: c, n });
            }
            count[r + 1] += 1;
        }
        for r in 0..n {
            count[r + 1] += count[r];
        }
        // Counting sort by row, then sort each row by column and merge duplicates.
        let mut next = count.clone();
        let mut entries = vec![(0u32, 0.0f64); triplets.len()];
        for &(r, c, v) in triplets {
            entries[next[r]] = (c as u32, v);
            next[r] += 1;
        }
        let mut row_start = Vec::with_capacity(n + 1);
        let mut cols = Vec::with_capacity(triplets.len());
        let mut vals = Vec::with_capacity(triplets.len());
        row_start.push(0);
        for r in 0..n {
            let row = &mut entries[count[r]..count[r + 1]];
            row.sort_by_key(|e| e.0);
            for &(c, v) in row.iter() {
                if cols.len() > row_start[r] && *cols.last().unwrap_or(&u32::MAX) == c {
                    if let Some(last) = vals.last_mut() {
                        *last += v;
                    }
                } else {
                    cols.push(c);
                    vals.push(v);
                }
            }
            row_start.push(cols.len());
        }
        Ok(Csr { n, row_start, cols, vals })
    }

    /// Number of rows (= columns).
    pub fn dim(&self) -> usize {
        self.n
    }

    /// Number of stored entries.
    pub fn nnz(&self) -> usize {
        self.vals.len()
    }

    /// The stored entries of row r as (column, value) pairs, columns increasing.
    pub fn row(&self, r: usize) -> impl Iterator<Item = (usize, f64)> + '_ {
        let range = self.row_start[r]..self.row_start[r + 1];
        self.cols[range.clone()].iter().map(|&c| c as usize).zip(self.vals[range].iter().copied())
    }

    /// The diagonal entries (0 where none is stored).
    pub fn diagonal(&self) -> Vec<f64> {
        (0..self.n).map(|r| self.row(r).find(|&(c, _)| c == r).map_or(0.0, |(_, v)| v)).collect()
    }

    /// y = A·x. Panics only on a length mismatch (a bug in the caller): use
    /// [`LinearOperator::apply`] through [`pcg`] for checked use.
    pub fn mul_vec(&self, x: &[f64], y: &mut [f64]) {
        assert!(x.len() == self.n && y.len() == self.n, "Csr::mul_vec: dimension mismatch");
        for r in 0..self.n {
            let mut s = 0.0;
            for k in self.row_start[r]..self.row_start[r + 1] {
                s += self.vals[k] * x[self.cols[k] as usize];
            }
            y[r] = s;
        }
    }
}

/// A square linear operator x ↦ A·x.
pub trait LinearOperator {
    /// Number of rows (= columns).
    fn dim(&self) -> usize;
    /// y = A·x; `x` and `y` have length [`LinearOperator::dim`].
    fn apply(&self, x: &[f64], y: &mut [f64]);
}

impl LinearOperator for Csr {
    fn dim(&self) -> usize {
        self.n
    }
    fn apply(&self, x: &[f64], y: &mut [f64]) {
        self.mul_vec(x, y);
    }
}

/// A preconditioner z = M⁻¹·r with M symmetric positive definite.
pub trait Preconditioner {
    /// z = M⁻¹·r.
    fn apply(&self, r: &[f64], z: &mut [f64]);
}

/// Jacobi (diagonal) preconditioner: z_i = r_i / A_ii.
#[derive(Debug, Clone)]
pub struct Jacobi {
    inv_diag: Vec<f64>,
}

impl Jacobi {
    /// The Jacobi preconditioner of `a`; every diagonal entry must be positive and finite
    /// (as it is for any SPD matrix), else [`SolveError::NotPositiveDefinite`].
    pub fn new(a: &Csr) -> Result<Jacobi, SolveError> {
        let d = a.diagonal();
        let mut inv_diag = Vec::with_capacity(d.len());
        for (i, &v) in d.iter().enumerate() {
            if !(v > 0.0 && v.is_finite()) {
                return Err(SolveError::NotPositiveDefinite {
                    iteration: 0,
                    row: Some(i),
                    value: v,
                });
            }
            inv_diag.push(1.0 / v);
        }
        Ok(Jacobi { inv_diag })
    }
}

impl Preconditioner for Jacobi {
    fn apply(&self, r: &[f64], z: &mut [f64]) {
        for ((z, r), d) in z.iter_mut().zip(r).zip(&self.inv_diag) {
            *z = r * d;
        }
    }
}

/// Tunables of the conjugate-gradient solver.
#[derive(Debug, Clone, PartialEq)]
pub struct CgParams {
    /// Stop when ‖b − A·x‖₂ ≤ rel_tol·‖b‖₂. Default 1e-12: the harmonic map is reused as an
    /// exact interpolant (patch test to 1e-10), so we solve to near machine precision.
    pub rel_tol: f64,
    /// … or when ‖b − A·x‖₂ ≤ abs_tol (covers b = 0). Default 1e-14, for matrices with O(1)
    /// entries such as 2D stiffness matrices (which are scale-free).
    pub abs_tol: f64,
    /// Iteration limit; reaching it is [`SolveError::NotConverged`]. Default 10 000.
    pub max_iterations: usize,
}

impl Default for CgParams {
    fn default() -> Self {
        CgParams { rel_tol: 1e-12, abs_tol: 1e-14, max_iterations: 10_000 }
    }
}

/// What a converged solve reports.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CgInfo {
    /// Iterations performed (0 if the initial guess already satisfied the tolerance).
    pub iterations: usize,
    /// Final relative residual ‖b − A·x‖₂ / ‖b‖₂ (the absolute residual if b = 0).
    pub residual: f64,
}

/// Failures of the sparse solvers.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SolveError {
    #[error("CG did not converge: relative residual {residual:e} after {iterations} iterations")]
    NotConverged { iterations: usize, residual: f64 },
    #[error(
        "matrix is not positive definite (CG breakdown at iteration {iteration}, row {row:?}, value {value:e})"
    )]
    NotPositiveDefinite { iteration: usize, row: Option<usize>, value: f64 },
    #[error("dimension mismatch: {what} has length {found}, expected {expected}")]
    DimensionMismatch { what: &'static str, expected: usize, found: usize },
    #[error("matrix entry ({row}, {col}) outside a {n}×{n} matrix")]
    IndexOutOfRange { row: usize, col: usize, n: usize },
    #[error("matrix dimension {n} exceeds the u32 index range")]
    TooLarge { n: usize },
    #[error("non-finite value in the {what}")]
    NonFinite { what: &'static str },
}

/// Solves A·x = b for symmetric positive definite A by Jacobi-preconditioned conjugate
/// gradients, starting from the given `x` (warm start). Converged when
/// ‖b − A·x‖₂ ≤ max(rel_tol·‖b‖₂, abs_tol).
pub fn cg(a: &Csr, b: &[f64], x: &mut [f64], params: &CgParams) -> Result<CgInfo, SolveError> {
    let m = Jacobi::new(a)?;
    pcg(a, &m, b, x, params)
}

/// Preconditioned conjugate gradients (Saad, Iterative Methods, Alg. 9.1) for SPD `a` and SPD
/// preconditioner `m`, from the initial guess in `x`. The residual is recomputed from its
/// recurrence, not from A·x; a breakdown pᵀAp ≤ 0 means A is not positive definite.
pub fn pcg<A: LinearOperator, M: Preconditioner>(
    a: &A,
    m: &M,
    b: &[f64],
    x: &mut [f64],
    params: &CgParams,
) -> Result<CgInfo, SolveError> {
    let n = a.dim();
    if b.len() != n {
        return Err(SolveError::DimensionMismatch {
            what: "right-hand side",
            expected: n,
            found: b.len(),
        });
    }
    if x.len() != n {
        return Err(SolveError::DimensionMismatch {
            what: "solution vector",
            expected: n,
            found: x.len(),
        });
    }
    if b.iter().chain(x.iter()).any(|v| !v.is_finite()) {
        return Err(SolveError::NonFinite { what: "right-hand side or initial guess" });
    }
    let b_norm = norm(b);
    let scale = if b_norm > 0.0 { b_norm } else { 1.0 };
    let target = (params.rel_tol * b_norm).max(params.abs_tol);

    let mut r = vec![0.0; n];
    a.apply(x, &mut r);
    for (ri, bi) in r.iter_mut().zip(b) {
        *ri = bi - *ri;
    }
    let mut r_norm = norm(&r);
    if r_norm <= target {
        return Ok(CgInfo { iterations: 0, residual: r_norm / scale });
    }
    let mut z = vec![0.0; n];
    m.apply(&r, &mut z);
    let mut p = z.clone();
    let mut q = vec![0.0; n];
    let mut rz = dot(&r, &z);
    for it in 1..=params.max_iterations {
        a.apply(&p, &mut q);
        let pq = dot(&p, &q);
        if !(pq > 0.0 && pq.is_finite()) {
            return Err(SolveError::NotPositiveDefinite { iteration: it, row: None, value: pq });
        }
        let alpha = rz / pq;
        for i in 0..n {
            x[i] += alpha * p[i];
            r[i] -= alpha * q[i];
        }
        r_norm = norm(&r);
        if r_norm <= target {
            return Ok(CgInfo { iterations: it, residual: r_norm / scale });
        }
        m.apply(&r, &mut z);
        let rz_new = dot(&r, &z);
        if !(rz_new > 0.0 && rz_new.is_finite()) {
            return Err(SolveError::NotPositiveDefinite {
                iteration: it,
                row: None,
                value: rz_new,
            });
        }
        let beta = rz_new / rz;
        rz = rz_new;
        for i in 0..n {
            p[i] = z[i] + beta * p[i];
        }
    }
    Err(SolveError::NotConverged { iterations: params.max_iterations, residual: r_norm / scale })
}

/// Euclidean inner product.
pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Euclidean norm.
pub fn norm(a: &[f64]) -> f64 {
    dot(a, a).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 1D Poisson matrix tridiag(−1, 2, −1) of size n.
    fn poisson_1d(n: usize) -> Csr {
        let mut t = Vec::new();
        for i in 0..n {
            t.push((i, i, 2.0));
            if i > 0 {
                t.push((i, i - 1, -1.0));
            }
            if i + 1 < n {
                t.push((i, i + 1, -1.0));
            }
        }
        Csr::from_triplets(n, &t).unwrap()
    }

    /// 5-point 2D Poisson matrix on an m×m interior grid, assembled from duplicate
    /// triplets (the diagonal 4 as four 1s) to exercise duplicate summation.
    fn poisson_2d(m: usize) -> Csr {
        let id = |i: usize, j: usize| j * m + i;
        let mut t = Vec::new();
        for j in 0..m {
            for i in 0..m {
                for _ in 0..4 {
                    t.push((id(i, j), id(i, j), 1.0));
                }
                if i > 0 {
                    t.push((id(i, j), id(i - 1, j), -1.0));
                }
                if i + 1 < m {
                    t.push((id(i, j), id(i + 1, j), -1.0));
                }
                if j > 0 {
                    t.push((id(i, j), id(i, j - 1), -1.0));
                }
                if j + 1 < m {
                    t.push((id(i, j), id(i, j + 1), -1.0));
                }
            }
        }
        Csr::from_triplets(m * m, &t).unwrap()
    }

    #[test]
    fn triplets_sum_duplicates_and_sort() {
        let a = Csr::from_triplets(
            2,
            &[(1, 1, 2.0), (0, 1, 1.0), (0, 0, 3.0), (1, 1, 5.0), (0, 1, 1.0)],
        )
        .unwrap();
        assert_eq!(a.nnz(), 3);
        assert_eq!(a.row(0).collect::<Vec<_>>(), vec![(0, 3.0), (1, 2.0)]);
        assert_eq!(a.row(1).collect::<Vec<_>>(), vec![(1, 7.0)]);
        assert_eq!(a.diagonal(), vec![3.0, 7.0]);
        let mut y = [0.0; 2];
        a.mul_vec(&[1.0, 2.0], &mut y);
        assert_eq!(y, [7.0, 14.0]);
        assert!(matches!(
            Csr::from_triplets(2, &[(2, 0, 1.0)]),
            Err(SolveError::IndexOutOfRange { .. })
        ));
    }

    #[test]
    fn poisson_1d_quadratic_solution() {
        // −u'' = 2 on (0,1), u(0)=u(1)=0: u = x(1−x), reproduced exactly by the 3-point stencil.
        let n = 99;
        let h = 1.0 / (n + 1) as f64;
        let a = poisson_1d(n);
        let b = vec![2.0 * h * h; n];
        let mut x = vec![0.0; n];
        let info = cg(&a, &b, &mut x, &CgParams::default()).unwrap();
        assert!(info.residual <= 1e-12);
        assert!(info.iterations <= n + 1, "{info:?}");
        for (i, xi) in x.iter().enumerate() {
            let s = (i + 1) as f64 * h;
            assert!((xi - s * (1.0 - s)).abs() < 1e-10, "{i}: {xi}");
        }
    }

    #[test]
    fn poisson_2d_bilinear_solution() {
        // Discrete harmonic u = x·y + x + 2y with Dirichlet data moved to the right-hand side.
        let m = 30;
        let a = poisson_2d(m);
        let g = |i: isize, j: isize| {
            let (x, y) = (i as f64, j as f64);
            x * y + x + 2.0 * y
        };
        let mut b = vec![0.0; m * m];
        for j in 0..m as isize {
            for i in 0..m as isize {
                let mut s = 0.0;
                for (di, dj) in [(-1, 0), (1, 0), (0, -1), (0, 1)] {
                    let (ii, jj) = (i + di, j + dj);
                    if ii < 0 || jj < 0 || ii >= m as isize || jj >= m as isize {
                        s += g(ii, jj);
                    }
                }
                b[j as usize * m + i as usize] = s;
            }
        }
        let mut x = vec![0.0; m * m];
        let info = cg(&a, &b, &mut x, &CgParams::default()).unwrap();
        assert!(info.residual <= 1e-12);
        for j in 0..m {
            for i in 0..m {
                let e = (x[j * m + i] - g(i as isize, j as isize)).abs();
                assert!(e < 1e-9, "({i},{j}) error {e}");
            }
        }
    }

    #[test]
    fn zero_rhs_and_warm_start() {
        let a = poisson_1d(10);
        let mut x = vec![0.0; 10];
        let info = cg(&a, &[0.0; 10], &mut x, &CgParams::default()).unwrap();
        assert_eq!(info.iterations, 0);
        // Warm start from the exact solution converges in 0 iterations.
        let xs: Vec<f64> = (0..10).map(|i| i as f64).collect();
        let mut b = vec![0.0; 10];
        a.mul_vec(&xs, &mut b);
        let mut x = xs.clone();
        assert_eq!(cg(&a, &b, &mut x, &CgParams::default()).unwrap().iterations, 0);
    }

    #[test]
    fn errors() {
        let a = poisson_1d(50);
        let b = vec![1.0; 50];
        let mut x = vec![0.0; 50];
        let p = CgParams { max_iterations: 3, ..CgParams::default() };
        assert!(matches!(
            cg(&a, &b, &mut x, &p),
            Err(SolveError::NotConverged { iterations: 3, .. })
        ));
        let mut x = vec![0.0; 49];
        assert!(matches!(cg(&a, &b, &mut x, &p), Err(SolveError::DimensionMismatch { .. })));
        let neg = Csr::from_triplets(2, &[(0, 0, 1.0), (1, 1, -1.0)]).unwrap();
        let mut x = vec![0.0; 2];
        assert!(matches!(
            cg(&neg, &[1.0, 1.0], &mut x, &CgParams::default()),
            Err(SolveError::NotPositiveDefinite { row: Some(1), .. })
        ));
        // Indefinite with a positive diagonal: breakdown detected inside the iteration.
        let indef =
            Csr::from_triplets(2, &[(0, 0, 1.0), (0, 1, 2.0), (1, 0, 2.0), (1, 1, 1.0)]).unwrap();
        let mut x = vec![0.0; 2];
        assert!(matches!(
            cg(&indef, &[1.0, -1.0], &mut x, &CgParams::default()),
            Err(SolveError::NotPositiveDefinite { .. })
        ));
    }
}
