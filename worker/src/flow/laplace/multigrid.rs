//! Geometric multigrid V-cycle on the structured hexahedral grid, used as a CG
//! preconditioner (reference dependencies.md: "a geometric multigrid on the structured hex
//! grid is the way to O(n)").
//!
//! * Hierarchy: each direction with an even number of elements (n − 1 even, n ≥ 3 nodes) is
//!   coarsened by 2, the others are kept (semi-coarsening); coarsening stops when no direction
//!   can be coarsened, at `max_levels` or at `coarsest_unknowns`.
//! * Coarse operators by **rediscretization**: level l+1 is the Q1 stiffness matrix of the
//!   mesh made of every second node of level l. Where that mesh folds (every second node of
//!   a strongly curved fine mesh; on the biceps at ℓ = 2), its inverted Gauss points count with
//!   |det J| (still positive semidefinite) instead of ending the hierarchy there: a
//!   hierarchy cut short left a large coarsest grid to 30 Gauss–Seidel sweeps, slow and weak. This costs one Q1 assembly per level (cheaper
//!   than the Galerkin triple product RAP) and is as good a preconditioner for the smooth
//!   geometries we mesh; CG absorbs the difference from the Galerkin operator.
//! * Transfer: trilinear prolongation P in index space and restriction R = Pᵀ, both masked
//!   by the essential nodes (corrections vanish there).
//! * Smoother: `sweeps` forward Gauss–Seidel sweeps before and as many backward sweeps after
//!   the coarse correction, so the V-cycle is a symmetric linear operator, as PCG needs.
//! * Coarsest level: banded Cholesky when its cost n·b² stays below `direct_limit`, else
//!   `coarse_sweeps` symmetric Gauss–Seidel iterations (also symmetric and linear).

use super::stencil::Stencil;
use crate::linalg::{LinearOperator, Preconditioner};
use crate::stack::HexMesh;

/// Which nodes carry essential (Dirichlet) conditions, on any level of the hierarchy.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum FixedSet {
    /// Bottom (k = 0) and top (k = nz − 1) faces: Eq. 1.10.
    BottomTop,
    /// The whole boundary (manufactured-solution tests).
    AllBoundary,
    /// Only node (0, 0, 0): the pin that makes the pure Neumann problem definite.
    Corner,
    /// Chosen faces and/or the corner (a block's local problem in the distributed solve).
    Faces(super::block::FixedFaces),
}

impl FixedSet {
    /// The mask on an nx × ny × nz grid.
    pub fn mask(self, [nx, ny, nz]: [usize; 3]) -> Vec<bool> {
        let mut m = vec![false; nx * ny * nz];
        for k in 0..nz {
            for j in 0..ny {
                for i in 0..nx {
                    m[(k * ny + j) * nx + i] = match self {
                        FixedSet::BottomTop => k == 0 || k + 1 == nz,
                        FixedSet::AllBoundary => {
                            i == 0 || j == 0 || k == 0 || i + 1 == nx || j + 1 == ny || k + 1 == nz
                        }
                        FixedSet::Corner => i == 0 && j == 0 && k == 0,
                        FixedSet::Faces(f) => {
                            let on =
                                [i == 0, i + 1 == nx, j == 0, j + 1 == ny, k == 0, k + 1 == nz];
                            (f.corner && i == 0 && j == 0 && k == 0)
                                || on.iter().zip(&f.faces).any(|(&o, &w)| o && w)
                        }
                    };
                }
            }
        }
        m
    }
}

/// Tunables of the hierarchy (see [`super::LaplaceParams`] for the defaults' sources).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct MgConfig {
    pub sweeps: usize,
    pub max_levels: usize,
    pub coarsest_unknowns: usize,
    pub direct_limit: f64,
    pub coarse_sweeps: usize,
}

/// One grid of the hierarchy: its baked stencil, essential mask and the per-direction
/// coarsening flags towards the next level.
#[derive(Debug, Clone)]
struct Level {
    st: Stencil,
    fixed: Vec<bool>,
    coarsen: [bool; 3],
}

/// Banded Cholesky factor L (A = L·Lᵀ) with half bandwidth `bw`: row i holds L_i,i−bw..=i.
#[derive(Debug, Clone)]
struct Band {
    n: usize,
    bw: usize,
    l: Vec<f64>,
}

#[derive(Debug, Clone)]
enum Coarse {
    Direct(Band),
    Sweeps(usize),
}

/// The V-cycle preconditioner; level 0 is the fine operator.
#[derive(Debug, Clone)]
pub(super) struct Multigrid {
    levels: Vec<Level>,
    coarse: Coarse,
    sweeps: usize,
}

impl Multigrid {
    /// Builds the hierarchy from the fine mesh and its baked Q1 stencil `fine`.
    pub fn new(mesh: &HexMesh, fine: Stencil, set: FixedSet, cfg: &MgConfig) -> Multigrid {
        let mut levels = vec![Level { fixed: set.mask(fine.dims), st: fine, coarsen: [false; 3] }];
        let mut mesh = mesh.clone();
        while levels.len() < cfg.max_levels.max(1) {
            let dims = [mesh.nx, mesh.ny, mesh.nz];
            if dims.iter().product::<usize>() <= cfg.coarsest_unknowns {
                break;
            }
            let coarsen = dims.map(|n| n >= 3 && (n - 1) % 2 == 0);
            if !coarsen.iter().any(|&c| c) {
                break;
            }
            let coarse = subsample(&mesh, coarsen);
            let Ok(mut st) = Stencil::assemble_q1_with(&coarse, true) else { break };
            let fixed = set.mask(st.dims);
            st.bake_fixed(&fixed);
            if let Some(last) = levels.last_mut() {
                last.coarsen = coarsen;
            }
            levels.push(Level { st, fixed, coarsen: [false; 3] });
            mesh = coarse;
        }
        let last = &levels[levels.len() - 1].st;
        let [nx, ny, _] = last.dims;
        let bw = nx * ny + nx + 1;
        let cost = last.len() as f64 * (bw * bw) as f64;
        let coarse = if cost <= cfg.direct_limit {
            Band::factor(last).map_or(Coarse::Sweeps(cfg.coarse_sweeps), Coarse::Direct)
        } else {
            Coarse::Sweeps(cfg.coarse_sweeps)
        };
        Multigrid { levels, coarse, sweeps: cfg.sweeps.max(1) }
    }

    /// The fine operator.
    pub fn fine(&self) -> &Stencil {
        &self.levels[0].st
    }

    /// Number of levels.
    pub fn levels(&self) -> usize {
        self.levels.len()
    }

    /// The grids' node dimensions, fine first, and whether the coarsest is solved directly.
    pub fn shape(&self) -> (Vec<[usize; 3]>, bool) {
        let dims = self.levels.iter().map(|l| l.st.dims).collect();
        (dims, matches!(self.coarse, Coarse::Direct(_)))
    }

    /// x = V(l)·b, the V-cycle from level l with zero initial guess.
    fn vcycle(&self, l: usize, b: &[f64], x: &mut [f64]) {
        let lev = &self.levels[l];
        x.fill(0.0);
        if l + 1 == self.levels.len() {
            match &self.coarse {
                Coarse::Direct(band) => band.solve(b, x),
                Coarse::Sweeps(s) => {
                    for _ in 0..*s {
                        lev.st.gauss_seidel(b, x, true);
                        lev.st.gauss_seidel(b, x, false);
                    }
                }
            }
            return;
        }
        for _ in 0..self.sweeps {
            lev.st.gauss_seidel(b, x, true);
        }
        let mut r = vec![0.0; x.len()];
        lev.st.apply(x, &mut r);
        for (r, b) in r.iter_mut().zip(b) {
            *r = b - *r;
        }
        let next = &self.levels[l + 1];
        let mut rc = vec![0.0; next.st.len()];
        transfer(lev, next, &mut r, &mut rc, true);
        let mut xc = vec![0.0; rc.len()];
        self.vcycle(l + 1, &rc, &mut xc);
        transfer(lev, next, x, &mut xc, false);
        for _ in 0..self.sweeps {
            lev.st.gauss_seidel(b, x, false);
        }
    }
}

impl Preconditioner for Multigrid {
    fn apply(&self, r: &[f64], z: &mut [f64]) {
        self.vcycle(0, r, z);
    }
}

/// The mesh of every second node in the flagged directions.
fn subsample(mesh: &HexMesh, coarsen: [bool; 3]) -> HexMesh {
    let s = coarsen.map(|c| if c { 2 } else { 1 });
    let (nx, ny, nz) =
        ((mesh.nx - 1) / s[0] + 1, (mesh.ny - 1) / s[1] + 1, (mesh.nz - 1) / s[2] + 1);
    let mut nodes = Vec::with_capacity(nx * ny * nz);
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                nodes.push(mesh.node(i * s[0], j * s[1], k * s[2]));
            }
        }
    }
    HexMesh { nx, ny, nz, nodes }
}

/// 1D trilinear-interpolation weights of fine index f: [(coarse index, weight); ≤ 2].
#[inline]
fn weights(f: usize, coarsened: bool) -> ([(usize, f64); 2], usize) {
    if !coarsened {
        ([(f, 1.0), (0, 0.0)], 1)
    } else if f % 2 == 0 {
        ([(f / 2, 1.0), (0, 0.0)], 1)
    } else {
        ([(f / 2, 0.5), (f / 2 + 1, 0.5)], 2)
    }
}

/// Restriction rc = M_c Pᵀ M_f rf (`restrict`), or prolongation xf += M_f P M_c xc, where
/// M zeroes the essential nodes; both loop over fine nodes so they are exact transposes.
fn transfer(fine: &Level, coarse: &Level, xf: &mut [f64], xc: &mut [f64], restrict: bool) {
    let [nx, ny, nz] = fine.st.dims;
    let [cx, cy, _] = coarse.st.dims;
    let c = fine.coarsen;
    if restrict {
        xc.fill(0.0);
    }
    for k in 0..nz {
        let (wk, nk) = weights(k, c[2]);
        for j in 0..ny {
            let (wj, nj) = weights(j, c[1]);
            for i in 0..nx {
                let f = (k * ny + j) * nx + i;
                if fine.fixed[f] {
                    continue;
                }
                let (wi, ni) = weights(i, c[0]);
                let mut acc = 0.0;
                for &(kc, a) in &wk[..nk] {
                    for &(jc, b) in &wj[..nj] {
                        for &(ic, d) in &wi[..ni] {
                            let g = (kc * cy + jc) * cx + ic;
                            if coarse.fixed[g] {
                                continue;
                            }
                            let w = a * b * d;
                            if restrict {
                                xc[g] += w * xf[f];
                            } else {
                                acc += w * xc[g];
                            }
                        }
                    }
                }
                if !restrict {
                    xf[f] += acc;
                }
            }
        }
    }
}

impl Band {
    /// Cholesky factor of the (baked, SPD) stencil in lexicographic order; `None` if a pivot
    /// is not positive.
    fn factor(st: &Stencil) -> Option<Band> {
        let [nx, ny, nz] = st.dims;
        let n = st.len();
        let bw = nx * ny + nx + 1;
        let w = bw + 1;
        let mut l = vec![0.0; n * w];
        // Lower triangle of A into the band: entry (r, c), c ≤ r, at r·w + (c + bw − r).
        for k in 0..nz {
            for j in 0..ny {
                for i in 0..nx {
                    let r = (k * ny + j) * nx + i;
                    for (o, &v) in st.a[r].iter().enumerate() {
                        let (di, dj, dk) = (o % 3, (o / 3) % 3, o / 9);
                        let ok = (i + di >= 1 && i + di <= nx)
                            && (j + dj >= 1 && j + dj <= ny)
                            && (k + dk >= 1 && k + dk <= nz);
                        if !ok || v == 0.0 {
                            continue;
                        }
                        let c = ((k + dk - 1) * ny + (j + dj - 1)) * nx + (i + di - 1);
                        if c <= r {
                            l[r * w + c + bw - r] = v;
                        }
                    }
                }
            }
        }
        for r in 0..n {
            let c0 = r.saturating_sub(bw);
            for c in c0..=r {
                let k0 = c0.max(c.saturating_sub(bw));
                let mut s = l[r * w + c + bw - r];
                let (rr, rc) = (r * w + bw - r, c * w + bw - c);
                for k in k0..c {
                    s -= l[rr + k] * l[rc + k];
                }
                if c == r {
                    if !(s > 0.0 && s.is_finite()) {
                        return None;
                    }
                    l[r * w + bw] = s.sqrt();
                } else {
                    l[r * w + c + bw - r] = s / l[c * w + bw];
                }
            }
        }
        Some(Band { n, bw, l })
    }

    /// x = (L·Lᵀ)⁻¹·b.
    fn solve(&self, b: &[f64], x: &mut [f64]) {
        let (n, bw, w) = (self.n, self.bw, self.bw + 1);
        for r in 0..n {
            let mut s = b[r];
            for c in r.saturating_sub(bw)..r {
                s -= self.l[r * w + c + bw - r] * x[c];
            }
            x[r] = s / self.l[r * w + bw];
        }
        for r in (0..n).rev() {
            let v = x[r] / self.l[r * w + bw];
            x[r] = v;
            for c in r.saturating_sub(bw)..r {
                x[c] -= self.l[r * w + c + bw - r] * v;
            }
        }
    }
}

/// Diagonal (Jacobi) preconditioner z = r / diag, for operators that are not [`crate::linalg::Csr`].
#[derive(Debug, Clone)]
pub(super) struct Diagonal(pub Vec<f64>);

impl Preconditioner for Diagonal {
    fn apply(&self, r: &[f64], z: &mut [f64]) {
        for ((z, r), d) in z.iter_mut().zip(r).zip(&self.0) {
            *z = r / d;
        }
    }
}
