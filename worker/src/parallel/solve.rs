//! Step 03 distributed: one Laplace solve of the level's global mesh on all its ranks, each
//! rank holding the (refined) block of its own subdomain, and the ghost layers of the solution
//! exchanged between neighbours (step 04) instead of gathered on and sent from rank 0.
//!
//! The method is the two-level overlapping additive Schwarz preconditioner of Smith, Bjørstad
//! and Gropp (*Domain Decomposition*, 1996, §1.3 and Ch. 5; Toselli–Widlund 2005, Ch. 3) inside
//! conjugate gradients (Saad, Alg. 9.1):
//! * **Data.** The level's refined grid has G = R·e + 1 nodes per direction (R = 2^ℓ subdomains,
//!   e refined elements per subdomain). Rank s holds the closed box B_s of its subdomain's nodes;
//!   neighbouring boxes share their interface nodes (faces, edges, corners: up to 26
//!   neighbours), and every vector is stored *consistently* (equal values on every copy).
//! * **Operator.** Rank s assembles K_s, the sum of the element matrices of its own elements
//!   (Q1 stencil or Q2 element matrices of [`crate::laplace::block`]); A·x = Σ_s K_s x_s, so a
//!   product is a local product plus one interface sum with the neighbours. Every sum over
//!   the copies of a node adds the ranks' parts in rank order, so all copies agree bitwise.
//! * **Boundary conditions** as in the serial solver: Dirichlet 0/1 on the bottom and top faces
//!   (Eq. 1.10) eliminated symmetrically, or the Neumann fluxes ∓1/A (Eq. 1.9) with the global
//!   node (0, 0, 0) pinned and the nodal mean subtracted afterwards; the face areas A are sums
//!   over the ranks of the bottom and top subdomains.
//! * **Preconditioner** M⁻¹ = Σ_s R_sᵀ V_s R_s + P V_0 Pᵀ: V_s is one multigrid V-cycle of the
//!   serial solver on B_s grown by an overlap of δ elements into the neighbours (zero on the
//!   artificial faces), V_0 a V-cycle on a coarse grid of every c-th node of the global grid,
//!   solved on rank 0 for all ranks, with trilinear interpolation P. Both parts are symmetric
//!   positive definite, so CG applies; the coarse part carries the global coupling, so the
//!   iteration count does not grow with the number of subdomains (Smith et al. Thm. 5.1: κ ≲ 1 +
//!   H/δ).
//! * **Dot products** are sums over the nodes each rank owns (every node has one owner), summed on
//!   rank 0 in rank order and sent back (point-to-point messages awaited asleep, see
//!   [`reduce_on_root`]); CG runs in the Chronopoulos–Gear form with one such reduction per
//!   iteration, which also carries the coarse residual, so the coarse problem is solved once,
//!   on rank 0 ([`LevelSolver::solve`]). The stopping test ‖r‖ ≤ rel_tol·‖b‖ is the serial
//!   solver's.
//! * **Initial guess**: p linear in z between the bottom and top faces (for Neumann the flux 1/A
//!   through a prism), a close guess for a muscle-shaped domain; at levels ℓ ≥ 1 the warm start
//!   from the previous level's potential replaces it ([`LevelSolver::warm_start`],
//!   [`super::warm`]).
//! * **Ghost layers**: every rank receives the positions and values of its block grown by the
//!   ghost width from the ranks holding them.

use super::{Place, tags};
use crate::comm::{Comm, ReduceOp, bytes_to_f64s, f64s_to_bytes};
use crate::geom::Point3;
use crate::laplace::block::{self, BlockOperator, BlockVCycle, FixedFaces};
use crate::laplace::{Boundary, Element, LaplaceInfo, LaplaceParams, Potential};
use crate::stack::HexMesh;
use std::time::Instant;

/// Whether the level's Laplace problem is solved the old way, gathered on rank 0 with the
/// serial solver and distributed from there (`MYOMESH_LAPLACE_SOLVE=gathered`, for comparison).
pub fn gathered() -> bool {
    std::env::var("MYOMESH_LAPLACE_SOLVE").is_ok_and(|v| v == "gathered")
}

/// Tunables of the distributed solve.
#[derive(Debug, Clone, PartialEq)]
pub struct SolveParams {
    /// Element, boundary conditions, tolerances and multigrid settings (the serial solver's).
    pub laplace: LaplaceParams,
    /// Overlap δ of the local problems laterally and in z, as fractions of the subdomain's
    /// elements per direction, rounded up to an even number of elements (at least 2, at most
    /// one subdomain). Default 0.125 and 0.02 (2 elements each at ℓ = 1): on the biceps, ℓ = 1,
    /// 55 iterations, as many as with [0.25, 0.125] (55) or [0.5, 0.25] (58), at the least work.
    pub overlap: [f64; 2],
    /// Coarse-grid elements per subdomain and direction, at most (the stride c ≥ e / this, a
    /// divisor of e; in z the largest divisor of e_z not above c). Default 8. 0 disables the
    /// coarse grid (one-level Schwarz, whose iterations grow with R).
    pub coarse_elements: usize,
    /// The coarse grid has at most this many times the nodes of one rank's block (the stride
    /// grows until it fits); rank 0 solves it while the others wait. Default 8: at ℓ = 2 the
    /// stride stays 2 (with 1 it grew to 4, whose coarse mesh of every 4th node has inverted
    /// elements on the biceps, so the solve ran without a coarse grid: 185 iterations, 90
    /// with stride 2), at ℓ = 1 it is 2 either way. On the biceps, ℓ = 1 (8 ranks): 85
    /// iterations without a coarse grid, 51/55/38 with 2/4/8 coarse elements per subdomain,
    /// 24 with the full fine grid.
    pub coarse_size: f64,
    /// Gauss–Seidel sweeps before and after each coarse correction in the local and coarse
    /// V-cycles (the serial solver's `smoothing_sweeps`); 0 (default) chooses 1 up to ℓ = 1
    /// and 2 from ℓ = 2 on. Measured on the biceps (warm start): ℓ = 2 39 iterations with 2
    /// sweeps against 92 with 1 (and 56 with 3); ℓ = 1 29 against 36, which does not pay for
    /// the ~1.5 times dearer V-cycle there.
    pub sweeps: usize,
    /// V-cycles per coarse solve (a stationary iteration, symmetric positive definite for any
    /// count). Default 1.
    pub coarse_cycles: usize,
    /// Scale each local correction by D_s = m^(−½) on both sides (m: how many overlapping
    /// blocks hold the node), so the overlapping corrections average instead of adding up:
    /// Σ_s R_sᵀ D_s V_s D_s R_s stays symmetric positive definite. Default on.
    pub weighted: bool,
}

impl Default for SolveParams {
    fn default() -> Self {
        SolveParams {
            laplace: LaplaceParams::default(),
            overlap: [0.125, 0.02],
            coarse_elements: 8,
            coarse_size: 8.0,
            coarse_cycles: 1,
            sweeps: 0,
            weighted: true,
        }
    }
}

/// Closed boxes of global node indices, [lo, hi] per direction.
type Box3 = [[usize; 2]; 3];

fn dims(b: &Box3) -> [usize; 3] {
    b.map(|[l, h]| h - l + 1)
}

fn count(b: &Box3) -> usize {
    dims(b).iter().product()
}

fn intersect(a: &Box3, b: &Box3) -> Option<Box3> {
    let mut o = [[0; 2]; 3];
    for d in 0..3 {
        o[d] = [a[d][0].max(b[d][0]), a[d][1].min(b[d][1])];
        if o[d][0] > o[d][1] {
            return None;
        }
    }
    Some(o)
}

/// Calls f(local index in `outer`, global index) for every node of `inner` ⊆ `outer`, in
/// lexicographic order (i fastest).
fn for_nodes(outer: &Box3, inner: &Box3, mut f: impl FnMut(usize, [usize; 3])) {
    let [nx, ny, _] = dims(outer);
    for k in inner[2][0]..=inner[2][1] {
        for j in inner[1][0]..=inner[1][1] {
            let row = ((k - outer[2][0]) * ny + (j - outer[1][0])) * nx - outer[0][0];
            for i in inner[0][0]..=inner[0][1] {
                f(row + i, [i, j, k]);
            }
        }
    }
}

/// The `w` values per node of `inner`, taken from `data` on `outer`.
fn extract(outer: &Box3, data: &[f64], w: usize, inner: &Box3) -> Vec<f64> {
    let mut v = Vec::with_capacity(count(inner) * w);
    for_nodes(outer, inner, |l, _| v.extend_from_slice(&data[l * w..(l + 1) * w]));
    v
}

/// How a level's refined grid is split: R³ subdomains of e = (eₓ, e_y, e_z) elements.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Layout {
    pub level: usize,
    pub e: [usize; 3],
}

impl Layout {
    /// Subdomains per direction.
    pub fn r(&self) -> usize {
        1 << self.level
    }
    /// Global nodes per direction.
    pub fn nodes(&self) -> [usize; 3] {
        self.e.map(|e| self.r() * e + 1)
    }
    /// The node box of subdomain (rank) q.
    pub fn own(&self, q: usize) -> Box3 {
        let p = Place::new(self.level, q);
        let c = [p.x, p.y, p.z];
        std::array::from_fn(|d| [c[d] * self.e[d], (c[d] + 1) * self.e[d]])
    }
    /// The node box of q grown by `w` elements per direction, clipped to the grid.
    pub fn grown(&self, q: usize, w: [usize; 3]) -> Box3 {
        let (o, g) = (self.own(q), self.nodes());
        std::array::from_fn(|d| [o[d][0].saturating_sub(w[d]), (o[d][1] + w[d]).min(g[d] - 1)])
    }
}

/// The neighbour pattern of one target box per rank, T_q = B_q grown by `w`: which parts this
/// rank receives (T_me ∩ B_t) and sends (B_me ∩ T_t).
#[derive(Debug, Clone)]
struct Halo {
    tag: u16,
    own: Box3,
    target: Box3,
    recv: Vec<(usize, Box3)>,
    send: Vec<(usize, Box3)>,
}

impl Halo {
    fn new(layout: &Layout, ranks: usize, me: usize, w: [usize; 3], tag: u16) -> Halo {
        let (own, target) = (layout.own(me), layout.grown(me, w));
        let others = (0..ranks).filter(|&t| t != me);
        let recv = others.clone().filter_map(|t| Some((t, intersect(&target, &layout.own(t))?)));
        let send = others.filter_map(|t| Some((t, intersect(&own, &layout.grown(t, w))?)));
        Halo { tag, own, target, recv: recv.collect(), send: send.collect() }
    }

    fn swap(
        &self,
        comm: &dyn Comm,
        out: &[(usize, Box3)],
        from: &[(usize, Box3)],
        data: &dyn Fn(&Box3) -> Vec<f64>,
    ) -> Vec<Vec<f64>> {
        if out.is_empty() && from.is_empty() {
            return Vec::new();
        }
        let outgoing: Vec<(usize, Vec<u8>)> =
            out.iter().map(|(t, b)| (*t, f64s_to_bytes(&data(b)))).collect();
        let ranks: Vec<usize> = from.iter().map(|(t, _)| *t).collect();
        comm.exchange(self.tag, &outgoing, &ranks).iter().map(|b| bytes_to_f64s(b)).collect()
    }

    /// `w` values per node on the target box from the values on the own box; a node held by
    /// several ranks takes the lowest rank's value, so all copies agree. Collective on the
    /// ranks of the pattern.
    fn gather(&self, comm: &dyn Comm, own: &[f64], w: usize) -> Vec<f64> {
        let got = self.swap(comm, &self.send, &self.recv, &|b| extract(&self.own, own, w, b));
        let mut parts: Vec<(usize, &Box3, &[f64])> =
            self.recv.iter().zip(&got).map(|((t, b), v)| (*t, b, v.as_slice())).collect();
        parts.push((comm.rank(), &self.own, own));
        parts.sort_by_key(|p| std::cmp::Reverse(p.0));
        let mut out = vec![0.0; count(&self.target) * w];
        for (_, b, v) in parts {
            let mut s = 0;
            for_nodes(&self.target, b, |l, _| {
                out[l * w..(l + 1) * w].copy_from_slice(&v[s..s + w]);
                s += w;
            });
        }
        out
    }

    /// The sum over all ranks' target-box values onto the own box (the transpose of
    /// [`Halo::gather`]): each node's parts are added in rank order, so all copies agree.
    fn scatter_add(&self, comm: &dyn Comm, target: &[f64]) -> Vec<f64> {
        let got = self.swap(comm, &self.recv, &self.send, &|b| extract(&self.target, target, 1, b));
        let mine = extract(&self.target, target, 1, &self.own);
        let mut parts: Vec<(usize, &Box3, &[f64])> =
            self.send.iter().zip(&got).map(|((t, b), v)| (*t, b, v.as_slice())).collect();
        parts.push((comm.rank(), &self.own, &mine));
        parts.sort_by_key(|p| p.0);
        let mut out = vec![0.0; count(&self.own)];
        for (_, b, v) in parts {
            let mut s = 0;
            for_nodes(&self.own, b, |l, _| {
                out[l] += v[s];
                s += 1;
            });
        }
        out
    }
}

/// The coarse part of the preconditioner: every `stride`-th global node, its Q1 V-cycle and
/// the fixed coarse nodes.
#[derive(Debug, Clone)]
struct Coarse {
    stride: [usize; 3],
    dims: [usize; 3],
    /// On rank 0 only, which solves the coarse problem for all ranks (`None` elsewhere, and
    /// on rank 0 if the coarse operator could not be built: the correction is then zero).
    vcycle: Option<BlockVCycle>,
    fixed: Vec<bool>,
}

/// One rank's share of the distributed solve, set up and ready to iterate.
#[derive(Debug)]
pub struct LevelSolver {
    layout: Layout,
    params: SolveParams,
    /// The own block of the refined mesh.
    mesh: HexMesh,
    op: BlockOperator,
    fixed: Vec<bool>,
    owned: Vec<bool>,
    interface: Halo,
    overlap: Halo,
    local: BlockVCycle,
    /// D_s on the grown block (all 1 unweighted); zero at the local problem's fixed nodes.
    local_weight: Vec<f64>,
    coarse: Option<Coarse>,
    /// Load (consistent) and initial guess with the essential values.
    load: Vec<f64>,
    x0: Vec<f64>,
    areas: [f64; 2],
    setup_seconds: f64,
    /// ‖r₀‖/‖b‖ of the last solve (NaN before it).
    initial_residual: std::cell::Cell<f64>,
}

/// Assembles rank `comm.rank()`'s part: `own` is its block of the refined level mesh (the
/// subdomain refined r times). Collective: all exchanges happen before the first local
/// failure, so an `Err` (inverted element, Q2 on an odd block) is safe to `agree` on.
pub fn setup(
    comm: &dyn Comm,
    layout: Layout,
    own: HexMesh,
    params: &SolveParams,
) -> Result<LevelSolver, String> {
    let start = Instant::now();
    let params = &with_env_overrides(params);
    let (me, ranks) = (comm.rank(), comm.size());
    let delta: [usize; 3] = std::array::from_fn(|d| {
        let f = params.overlap[d / 2];
        let e = layout.e[d];
        ((e as f64 * f / 2.0).ceil() as usize * 2).clamp(2, e.max(2)).min(e)
    });
    let interface = Halo::new(&layout, ranks, me, [0; 3], tags::SOLVE);
    let overlap = Halo::new(&layout, ranks, me, delta, tags::SOLVE);
    let flat: Vec<f64> = own.nodes.iter().flat_map(|p| [p.x, p.y, p.z]).collect();
    let ext = overlap.gather(comm, &flat, 3);
    let coarse_mesh = coarse_grid(comm, &layout, &overlap.own, &flat, params);
    let bottom = own.nodes.iter().map(|p| p.z).fold(f64::INFINITY, f64::min);
    let top = own.nodes.iter().map(|p| p.z).fold(f64::NEG_INFINITY, f64::max);
    let mut zr = [bottom, -top];
    comm.all_reduce(&mut zr, ReduceOp::Min);
    let (zb, zt) = (zr[0], -zr[1]);
    let sweeps = match params.sweeps {
        0 if layout.level >= 2 => 2,
        0 => 1,
        s => s,
    };
    let lp = &LaplaceParams { smoothing_sweeps: sweeps, ..params.laplace.clone() };
    let boundary = lp.boundary;
    let element = lp.element;

    // Areas and the Neumann load: the bottom subdomains' bottom faces, the top ones' tops.
    let g = layout.nodes();
    let own_box = overlap.own;
    let (mb, mt, ab, at) = block::face_integrals(&own, element);
    let (is_bottom, is_top) = (own_box[2][0] == 0, own_box[2][1] == g[2] - 1);
    let mut areas = [if is_bottom { ab } else { 0.0 }, if is_top { at } else { 0.0 }];
    comm.all_reduce(&mut areas, ReduceOp::Sum);
    let partial: Vec<f64> = match boundary {
        Boundary::Dirichlet => vec![0.0; own.nodes.len()],
        Boundary::Neumann => mb
            .iter()
            .zip(&mt)
            .map(|(b, t)| {
                let bt = if is_bottom { -b / areas[0] } else { 0.0 };
                bt + if is_top { t / areas[1] } else { 0.0 }
            })
            .collect(),
    };
    let load = interface.scatter_add(comm, &partial);
    let coarse = coarse_mesh.map(|(m, stride, dims)| {
        let fixed = coarse_fixed(boundary);
        let vcycle = m.and_then(|m| match BlockVCycle::new(&m, fixed, lp) {
            Ok(v) => Some(v),
            Err(e) => {
                eprintln!(
                    "warning: level {} Laplace solve without its coarse grid (stride {stride:?}): {e}",
                    layout.level
                );
                None
            }
        });
        Coarse { stride, dims, vcycle, fixed: fixed.mask(dims) }
    });
    // From here on, failures are local.
    if boundary == Boundary::Neumann && !(areas[0] > 0.0 && areas[1] > 0.0) {
        return Err(format!(
            "bottom/top face areas {:e}, {:e} must be positive",
            areas[0], areas[1]
        ));
    }
    let op = BlockOperator::assemble(&own, element).map_err(|e| format!("own block: {e}"))?;
    let ext_box = overlap.target;
    let [ex, ey, ez] = dims(&ext_box);
    let ext_mesh = HexMesh {
        nx: ex,
        ny: ey,
        nz: ez,
        nodes: ext.chunks_exact(3).map(|c| Point3::new(c[0], c[1], c[2])).collect(),
    };
    let local_set = FixedFaces {
        faces: std::array::from_fn(|f| {
            let (d, hi) = (f / 2, f % 2 == 1);
            let artificial = if hi { ext_box[d][1] < g[d] - 1 } else { ext_box[d][0] > 0 };
            artificial || (d == 2 && boundary == Boundary::Dirichlet)
        }),
        corner: boundary == Boundary::Neumann && ext_box.iter().all(|r| r[0] == 0),
    };
    let local = BlockVCycle::new(&ext_mesh, local_set, lp)
        .map_err(|e| format!("overlapping block {ext_box:?}: {e}"))?;
    let local_fixed = local_set.mask([ex, ey, ez]);
    let mut local_weight = vec![1.0; local_fixed.len()];
    if params.weighted {
        let boxes: Vec<Box3> = (0..ranks).map(|q| layout.grown(q, delta)).collect();
        for_nodes(&ext_box, &ext_box, |l, idx| {
            let inside = |b: &Box3| (0..3).all(|d| b[d][0] <= idx[d] && idx[d] <= b[d][1]);
            local_weight[l] = 1.0 / (boxes.iter().filter(|b| inside(b)).count() as f64).sqrt();
        });
    }
    for (w, &f) in local_weight.iter_mut().zip(&local_fixed) {
        if f {
            *w = 0.0;
        }
    }
    let mut fixed = vec![false; own.nodes.len()];
    let mut owned = vec![false; own.nodes.len()];
    let mut x0 = vec![0.0; own.nodes.len()];
    for_nodes(&own_box, &own_box, |l, [i, j, k]| {
        let idx = [i, j, k];
        owned[l] = (0..3).all(|d| idx[d] < own_box[d][1] || own_box[d][1] == g[d] - 1);
        let z = own.nodes[l].z;
        match boundary {
            Boundary::Dirichlet => {
                fixed[l] = k == 0 || k == g[2] - 1;
                x0[l] = if k == 0 {
                    0.0
                } else if k == g[2] - 1 {
                    1.0
                } else {
                    (z - zb) / (zt - zb)
                };
            }
            Boundary::Neumann => {
                fixed[l] = i == 0 && j == 0 && k == 0;
                x0[l] = if fixed[l] { 0.0 } else { 2.0 * (z - zb) / (areas[0] + areas[1]) };
            }
        }
    });
    Ok(LevelSolver {
        layout,
        params: params.clone(),
        mesh: own,
        op,
        fixed,
        owned,
        interface,
        overlap,
        local,
        local_weight,
        coarse,
        load,
        x0,
        areas,
        setup_seconds: start.elapsed().as_secs_f64(),
        initial_residual: std::cell::Cell::new(f64::NAN),
    })
}

/// `params` with `MYOMESH_SOLVE_PARAMS=OVERLAP_XY,OVERLAP_Z,COARSE_ELEMENTS,COARSE_SIZE`
/// and optionally `,SWEEPS,REL_TOL[,COARSE_CYCLES]` (Gauss–Seidel sweeps of the V-cycles, CG
/// tolerance, V-cycles per coarse solve)
/// applied (for measuring other settings without a rebuild; every rank must see the same).
fn with_env_overrides(params: &SolveParams) -> SolveParams {
    let mut p = params.clone();
    let Ok(v) = std::env::var("MYOMESH_SOLVE_PARAMS") else { return p };
    let f: Vec<f64> = v.split(',').filter_map(|x| x.trim().parse().ok()).collect();
    if let [a, b, c, d, ..] = f[..] {
        p.overlap = [a, b];
        p.coarse_elements = c as usize;
        p.coarse_size = d;
    }
    if let [_, _, _, _, sweeps, tol, ..] = f[..] {
        p.sweeps = sweeps as usize;
        p.laplace.solver.rel_tol = tol;
    }
    if let [_, _, _, _, _, _, cycles] = f[..] {
        p.coarse_cycles = cycles as usize;
    }
    p
}

/// The essential nodes of the coarse problem: the Dirichlet faces, or the Neumann pin.
fn coarse_fixed(boundary: Boundary) -> FixedFaces {
    match boundary {
        Boundary::Dirichlet => {
            FixedFaces { faces: [false, false, false, false, true, true], corner: false }
        }
        Boundary::Neumann => FixedFaces { faces: [false; 6], corner: true },
    }
}

/// The coarse grid (every c-th global node): its strides and node dimensions on every rank,
/// the mesh on rank 0 only (which solves the coarse problem), from every rank's own nodes;
/// `None` without a coarse grid. Collective.
fn coarse_grid(
    comm: &dyn Comm,
    layout: &Layout,
    own_box: &Box3,
    flat: &[f64],
    params: &SolveParams,
) -> Option<(Option<HexMesh>, [usize; 3], [usize; 3])> {
    let per_subdomain = params.coarse_elements;
    // One subdomain: its V-cycle already is the serial solver's whole hierarchy.
    if per_subdomain == 0 || layout.r() == 1 {
        return None;
    }
    let g = layout.nodes();
    let limit = params.coarse_size * count(own_box) as f64;
    let largest_divisor = |e: usize, at_most: usize| (1..=at_most).rev().find(|c| e % c == 0);
    let (c, cz) = (layout.e[0].div_ceil(per_subdomain).max(1)..=layout.e[0])
        .filter(|c| layout.e[0] % c == 0)
        .filter_map(|c| Some((c, largest_divisor(layout.e[2], c)?)))
        .find(|&(c, cz)| {
            let n = ((g[0] - 1) / c + 1) * ((g[1] - 1) / c + 1) * ((g[2] - 1) / cz + 1);
            n as f64 <= limit
        })?;
    let stride = [c, c, cz];
    let cd: [usize; 3] = std::array::from_fn(|d| (g[d] - 1) / stride[d] + 1);
    let sub_of = |b: &Box3| -> Box3 {
        std::array::from_fn(|d| [b[d][0].div_ceil(stride[d]), b[d][1] / stride[d]])
    };
    let sub = sub_of(own_box);
    let mut mine = Vec::with_capacity(count(&sub) * 3);
    let sub_fine: Box3 = std::array::from_fn(|d| sub[d].map(|v| v * stride[d]));
    for_nodes(own_box, &sub_fine, |l, [i, j, k]| {
        if i % stride[0] == 0 && j % stride[1] == 0 && k % stride[2] == 0 {
            mine.extend_from_slice(&flat[3 * l..3 * l + 3]);
        }
    });
    // To rank 0 only: the other ranks need the grid's shape, not its nodes.
    if comm.rank() != 0 {
        comm.exchange(tags::SOLVE + 2000, &[(0, f64s_to_bytes(&mine))], &[]);
        return Some((None, stride, cd));
    }
    let from: Vec<usize> = (1..comm.size()).collect();
    let mut all = vec![f64s_to_bytes(&mine)];
    all.extend(comm.exchange(tags::SOLVE + 2000, &[], &from));
    let full: Box3 = std::array::from_fn(|d| [0, cd[d] - 1]);
    let mut nodes = vec![Point3::origin(); count(&full)];
    for (q, bytes) in all.iter().enumerate() {
        let v = bytes_to_f64s(bytes);
        let mut s = 0;
        for_nodes(&full, &sub_of(&layout.own(q)), |l, _| {
            nodes[l] = Point3::new(v[s], v[s + 1], v[s + 2]);
            s += 3;
        });
    }
    Some((Some(HexMesh { nx: cd[0], ny: cd[1], nz: cd[2], nodes }), stride, cd))
}

/// α and β of a Chronopoulos–Gear CG iteration from γ = (r, u), δ = (A·u, u) and the
/// previous iteration's (γ, α): β = γ/γ₋, α = γ/(δ − β·γ/α₋); the first iteration (no
/// previous one) has β = 0, α = γ/δ.
fn cg_step(gamma: f64, delta: f64, prev: Option<(f64, f64)>) -> (f64, f64) {
    match prev {
        None => (gamma / delta, 0.0),
        Some((g, a)) => {
            let beta = gamma / g;
            (gamma / (delta - beta * gamma / a), beta)
        }
    }
}

/// Tag of the solver's reductions.
const REDUCE_TAG: u16 = tags::SOLVE + 1000;

/// Sums `partial` over all ranks on rank 0, in rank order (so the sums do not depend on
/// message timing), and returns `reply(sums)`, computed on rank 0, on every rank. Two
/// point-to-point messages per rank, each awaited asleep ([`Comm::exchange`]): on more ranks
/// than cores this costs less than a barrier followed by `MPI_Allreduce`, whose busy-waiting
/// ranks take the cores from the ones still working.
fn reduce_on_root(
    comm: &dyn Comm,
    partial: Vec<f64>,
    clock: &Clock,
    reply: impl FnOnce(Vec<f64>) -> Vec<f64>,
) -> Vec<f64> {
    let (me, n) = (comm.rank(), comm.size());
    if n == 1 {
        return reply(partial);
    }
    let t = Instant::now();
    if me == 0 {
        let from: Vec<usize> = (1..n).collect();
        let got = comm.exchange(REDUCE_TAG, &[], &from);
        let mut sums = partial;
        for bytes in &got {
            for (s, v) in sums.iter_mut().zip(bytes_to_f64s(bytes)) {
                *s += v;
            }
        }
        clock.add(Clock::REDUCE, t);
        let out = reply(sums);
        let t = Instant::now();
        let bytes = f64s_to_bytes(&out);
        let outgoing: Vec<(usize, Vec<u8>)> = from.iter().map(|&q| (q, bytes.clone())).collect();
        comm.exchange(REDUCE_TAG, &outgoing, &[]);
        clock.add(Clock::REDUCE, t);
        out
    } else {
        let got = comm.exchange(REDUCE_TAG, &[(0, f64s_to_bytes(&partial))], &[0]);
        clock.add(Clock::REDUCE, t);
        bytes_to_f64s(&got[0])
    }
}

/// Where one rank's solve spends its time (`MYOMESH_SOLVE_LOG=1` prints it per rank).
#[derive(Debug, Default)]
struct Clock([std::cell::Cell<f64>; 5]);

impl Clock {
    const LOCAL: usize = 0;
    const COARSE: usize = 1;
    const PRODUCT: usize = 2;
    const EXCHANGE: usize = 3;
    const REDUCE: usize = 4;

    fn add(&self, what: usize, since: Instant) {
        let c = &self.0[what];
        c.set(c.get() + since.elapsed().as_secs_f64());
    }

    fn get(&self, what: usize) -> f64 {
        self.0[what].get()
    }
}

/// 1D trilinear weights of fine index f on a coarse grid of stride c: [(coarse, weight); 2].
#[inline]
fn weights(f: usize, c: usize, last: usize) -> [(usize, f64); 2] {
    let cell = (f / c).min(last.saturating_sub(1));
    let t = (f - cell * c) as f64 / c as f64;
    [(cell, 1.0 - t), ((cell + 1).min(last), t)]
}

impl LevelSolver {
    /// Replaces the initial guess at the free nodes by `guess` (one value per node of the own
    /// block, consistent across the copies; NaN where there is none, and the linear guess
    /// stays there). For Neumann it is shifted to 0 at the pinned node, the solution's gauge.
    /// Returns whether every rank had a guess. Collective.
    pub fn warm_start(&mut self, comm: &dyn Comm, guess: Option<&[f64]>) -> bool {
        let guess = guess.filter(|g| g.len() == self.x0.len());
        let mut flags = [if guess.is_some() { 1.0 } else { 0.0 }, 0.0];
        if self.params.laplace.boundary == Boundary::Neumann && comm.rank() == 0 {
            // The pin is global node (0, 0, 0), the first node of rank 0's block.
            let pin = guess.map_or(0.0, |g| g[0]);
            flags[1] = if pin.is_finite() { pin } else { 0.0 };
        }
        let mut all = [flags[0]];
        comm.all_reduce(&mut all, ReduceOp::Min);
        let mut shift = [flags[1]];
        comm.all_reduce(&mut shift, ReduceOp::Sum);
        if let Some(g) = guess {
            for ((x, &v), &f) in self.x0.iter_mut().zip(g).zip(&self.fixed) {
                if !f && v.is_finite() {
                    *x = v - shift[0];
                }
            }
        }
        // The copies of an interface node were interpolated separately: the lowest rank's
        // value for all, or CG would carry their difference to the end.
        self.x0 = self.interface.gather(comm, &self.x0, 1);
        all[0] == 1.0
    }

    /// ‖r₀‖/‖b‖ of the last solve: how close the initial guess was.
    pub fn initial_residual(&self) -> f64 {
        self.initial_residual.get()
    }

    /// Σ over owned nodes of a·b, this rank's part.
    fn local_dot(&self, a: &[f64], b: &[f64]) -> f64 {
        a.iter().zip(b).zip(&self.owned).filter(|(_, o)| **o).map(|((x, y), _)| x * y).sum()
    }

    /// y = A·x (no boundary conditions), consistent.
    fn product(&self, comm: &dyn Comm, x: &[f64], clock: &Clock) -> Vec<f64> {
        let t = Instant::now();
        let mut y = vec![0.0; x.len()];
        self.op.apply(x, &mut y);
        clock.add(Clock::PRODUCT, t);
        let t = Instant::now();
        let y = self.interface.scatter_add(comm, &y);
        clock.add(Clock::EXCHANGE, t);
        y
    }

    /// y = A·x with the rows of the essential nodes zeroed.
    fn masked_product(&self, comm: &dyn Comm, x: &[f64], clock: &Clock) -> Vec<f64> {
        let mut y = self.product(comm, x, clock);
        for (v, &f) in y.iter_mut().zip(&self.fixed) {
            if f {
                *v = 0.0;
            }
        }
        y
    }

    /// z = M⁻¹·r, the two-level additive Schwarz preconditioner, given the coarse part's
    /// solution `xc` = V₀·Pᵀ·r (empty without a coarse grid).
    fn precondition(&self, comm: &dyn Comm, r: &[f64], xc: &[f64], clock: &Clock) -> Vec<f64> {
        let t = Instant::now();
        let mut re = self.overlap.gather(comm, r, 1);
        clock.add(Clock::EXCHANGE, t);
        let t = Instant::now();
        for (v, w) in re.iter_mut().zip(&self.local_weight) {
            *v *= w;
        }
        let mut ze = vec![0.0; re.len()];
        self.local.apply(&re, &mut ze);
        for (v, w) in ze.iter_mut().zip(&self.local_weight) {
            *v *= w;
        }
        clock.add(Clock::LOCAL, t);
        let t = Instant::now();
        let mut z = self.overlap.scatter_add(comm, &ze);
        clock.add(Clock::EXCHANGE, t);
        if let Some(c) = &self.coarse {
            self.prolong_add(c, xc, &mut z);
        }
        for (v, &f) in z.iter_mut().zip(&self.fixed) {
            if f {
                *v = 0.0;
            }
        }
        z
    }

    /// Trilinear weights of own node `idx` on the coarse grid, per direction.
    fn coarse_weights(c: &Coarse, idx: [usize; 3]) -> [[(usize, f64); 2]; 3] {
        std::array::from_fn(|d| weights(idx[d], c.stride[d], c.dims[d] - 1))
    }

    /// This rank's part of Pᵀ·v for each v of `vs`, concatenated (owned nodes only; the sum
    /// over the ranks is Pᵀ·v). Empty without a coarse grid.
    fn restrict(&self, vs: &[&[f64]]) -> Vec<f64> {
        let Some(c) = &self.coarse else { return Vec::new() };
        let own = &self.overlap.own;
        let [cx, cy, cz] = c.dims;
        let nc = cx * cy * cz;
        let mut vc = vec![0.0; nc * vs.len()];
        for_nodes(own, own, |l, idx| {
            if !self.owned[l] || vs.iter().all(|v| v[l] == 0.0) {
                return;
            }
            let [wi, wj, wk] = Self::coarse_weights(c, idx);
            for (kc, a) in wk {
                for (jc, b) in wj {
                    for (ic, d) in wi {
                        let (q, ab) = ((kc * cy + jc) * cx + ic, a * b * d);
                        for (m, v) in vs.iter().enumerate() {
                            vc[m * nc + q] += ab * v[l];
                        }
                    }
                }
            }
        });
        vc
    }

    /// z += P·xc.
    fn prolong_add(&self, c: &Coarse, xc: &[f64], z: &mut [f64]) {
        let own = &self.overlap.own;
        let [cx, cy, _] = c.dims;
        for_nodes(own, own, |l, idx| {
            let [wi, wj, wk] = Self::coarse_weights(c, idx);
            let mut s = 0.0;
            for (kc, a) in wk {
                for (jc, b) in wj {
                    for (ic, d) in wi {
                        s += a * b * d * xc[(kc * cy + jc) * cx + ic];
                    }
                }
            }
            z[l] += s;
        });
    }

    /// xc = V₀·rc on rank 0 (fixed coarse nodes zeroed first); zeros without a coarse
    /// V-cycle.
    fn coarse_solve(&self, mut rc: Vec<f64>, clock: &Clock) -> Vec<f64> {
        let Some(c) = &self.coarse else { return Vec::new() };
        let mut xc = vec![0.0; rc.len()];
        if let Some(v) = &c.vcycle {
            let t = Instant::now();
            for (x, &f) in rc.iter_mut().zip(&c.fixed) {
                if f {
                    *x = 0.0;
                }
            }
            v.apply_cycles(&rc, &mut xc, self.params.coarse_cycles);
            clock.add(Clock::COARSE, t);
        }
        xc
    }

    /// Runs preconditioned CG from the warm start in the Chronopoulos–Gear form (one global
    /// reduction per iteration instead of PCG's two, the same iterates in exact arithmetic:
    /// A. T. Chronopoulos and C. W. Gear, "s-step iterative methods for symmetric linear
    /// systems", J. Comput. Appl. Math. 25, 1989; Ghysels & Vanroose 2014, Alg. 2). With
    /// u = M⁻¹r and w = A·u, one reduction gives γ = (r, u), δ = (w, u) and ‖r‖²; then
    /// β = γ/γ₋, α = γ/(δ − β·γ/α₋), p ← u + β·p, s ← w + β·s, x ← x + α·p, r ← r − α·s.
    /// The coarse residual Pᵀr of the next iteration, Pᵀr − α·(Pᵀw + β·Pᵀs), rides on the
    /// same reduction: rank 0, which sums the ranks' parts in rank order, computes α and β as
    /// every rank does, solves the coarse problem and sends its solution back with the sums
    /// (so the coarse V-cycle runs once, not on every rank). Returns the own block's nodal
    /// potential (consistent) and the solve's report. Collective; every rank returns the
    /// same `Ok`/`Err`.
    pub fn solve(&self, comm: &dyn Comm) -> Result<(Vec<f64>, LaplaceInfo), String> {
        let start = Instant::now();
        let clock = Clock::default();
        let cg = &self.params.laplace.solver;
        let n = self.mesh.nodes.len();
        let mut x = self.x0.clone();
        // ‖b‖ of the serial solver's reduced system: load − A·g on free rows, g on fixed ones.
        let g: Vec<f64> = (0..n).map(|i| if self.fixed[i] { x[i] } else { 0.0 }).collect();
        let ag = self.product(comm, &g, &clock);
        let b: Vec<f64> =
            (0..n).map(|i| if self.fixed[i] { g[i] } else { self.load[i] - ag[i] }).collect();
        let ax = self.product(comm, &x, &clock);
        let mut r: Vec<f64> =
            (0..n).map(|i| if self.fixed[i] { 0.0 } else { self.load[i] - ax[i] }).collect();
        let nc = self.coarse.as_ref().map_or(0, |c| c.fixed.len());

        // ‖b‖ and the first coarse solve.
        let mut part = vec![self.local_dot(&b, &b)];
        part.extend(self.restrict(&[&r]));
        let got = reduce_on_root(comm, part, &clock, |sums| {
            let mut out = vec![sums[0]];
            out.extend(self.coarse_solve(sums[1..].to_vec(), &clock));
            out
        });
        let b_norm = got[0].sqrt();
        let scale = if b_norm > 0.0 { b_norm } else { 1.0 };
        let target = (cg.rel_tol * b_norm).max(cg.abs_tol);
        let mut u = self.precondition(comm, &r, &got[1..], &clock);
        let mut w = self.masked_product(comm, &u, &clock);
        let (mut p, mut s) = (vec![0.0; n], vec![0.0; n]);
        // (γ, α) of the previous iteration; None before the first.
        let mut prev: Option<(f64, f64)> = None;
        let mut iterations = 0;
        let r_norm = loop {
            // [‖r‖², γ, δ, Pᵀr, Pᵀw, Pᵀs] → rank 0 → [‖r‖², γ, δ, V₀·Pᵀr_next].
            let mut part =
                vec![self.local_dot(&r, &r), self.local_dot(&r, &u), self.local_dot(&w, &u)];
            part.extend(self.restrict(&[&r, &w, &s]));
            let got = reduce_on_root(comm, part, &clock, |sums| {
                let mut out = sums[..3].to_vec();
                if nc > 0 {
                    let (alpha, beta) = cg_step(sums[1], sums[2], prev);
                    let (rc, rest) = sums[3..].split_at(nc);
                    let (wc, sc) = rest.split_at(nc);
                    let next: Vec<f64> =
                        (0..nc).map(|q| rc[q] - alpha * (wc[q] + beta * sc[q])).collect();
                    out.extend(self.coarse_solve(next, &clock));
                }
                out
            });
            let (r_norm, gamma, delta) = (got[0].sqrt(), got[1], got[2]);
            if iterations == 0 {
                self.initial_residual.set(r_norm / scale);
            }
            if r_norm <= target {
                break r_norm;
            }
            if iterations == cg.max_iterations {
                return Err(format!(
                    "the Laplace solve did not converge: relative residual {:e} after {} \
                     iterations",
                    r_norm / scale,
                    iterations
                ));
            }
            iterations += 1;
            let (alpha, beta) = cg_step(gamma, delta, prev);
            if !(alpha > 0.0 && alpha.is_finite()) {
                return Err(format!(
                    "CG breakdown in iteration {iterations}: γ = {gamma:e}, δ = {delta:e}, α = {alpha:e}"
                ));
            }
            prev = Some((gamma, alpha));
            for i in 0..n {
                p[i] = u[i] + beta * p[i];
                s[i] = w[i] + beta * s[i];
                x[i] += alpha * p[i];
                r[i] -= alpha * s[i];
            }
            u = self.precondition(comm, &r, &got[3..], &clock);
            w = self.masked_product(comm, &u, &clock);
        };
        if self.params.laplace.boundary == Boundary::Neumann {
            let total = self.layout.nodes().iter().product::<usize>() as f64;
            let local: f64 = x.iter().zip(&self.owned).filter(|(_, o)| **o).map(|(v, _)| v).sum();
            let mean = reduce_on_root(comm, vec![local], &clock, |s| s)[0] / total;
            x.iter_mut().for_each(|v| *v -= mean);
        }
        let info = LaplaceInfo {
            unknowns: self.layout.nodes().iter().product(),
            iterations,
            residual: r_norm / scale,
            levels: self.local.levels(),
            seconds: start.elapsed().as_secs_f64(),
            setup_seconds: self.setup_seconds,
            area_bottom: self.areas[0],
            area_top: self.areas[1],
        };
        if std::env::var_os("MYOMESH_SOLVE_LOG").is_some() {
            eprintln!(
                "solve rank {}: setup {:.3} s, {} iterations in {:.3} s: local V-cycles {:.3} s, \
                 coarse {:.3} s, products {:.3} s, exchanges {:.3} s, reductions {:.3} s",
                comm.rank(),
                self.setup_seconds,
                iterations,
                info.seconds,
                clock.get(Clock::LOCAL),
                clock.get(Clock::COARSE),
                clock.get(Clock::PRODUCT),
                clock.get(Clock::EXCHANGE),
                clock.get(Clock::REDUCE),
            );
        }
        Ok((x, info))
    }

    /// The own block grown by `ghost` elements laterally (not in z), positions and values from
    /// the ranks that hold them, as a potential on its block mesh and the block's global offset.
    /// Collective.
    pub fn ghosts(
        &self,
        comm: &dyn Comm,
        values: &[f64],
        ghost: usize,
        info: LaplaceInfo,
    ) -> (Potential, [usize; 3]) {
        let me = comm.rank();
        let halo = Halo::new(&self.layout, comm.size(), me, [ghost, ghost, 0], tags::FIELD);
        let own: Vec<f64> =
            self.mesh.nodes.iter().zip(values).flat_map(|(p, v)| [p.x, p.y, p.z, *v]).collect();
        let all = halo.gather(comm, &own, 4);
        let [nx, ny, nz] = dims(&halo.target);
        let mesh = HexMesh {
            nx,
            ny,
            nz,
            nodes: all.chunks_exact(4).map(|c| Point3::new(c[0], c[1], c[2])).collect(),
        };
        let values = all.chunks_exact(4).map(|c| c[3]).collect();
        let element: Element = self.params.laplace.element;
        let offset = halo.target.map(|r| r[0]);
        (Potential { mesh, element, values, info }, offset)
    }

    /// The local and the coarse V-cycles' grids (see [`BlockVCycle::shape`]).
    pub fn hierarchy(&self) -> String {
        let c = self.coarse.as_ref().map(|c| (c.stride, c.vcycle.as_ref().map(|v| v.shape())));
        format!("local {:?}, coarse {:?}", self.local.shape(), c)
    }

    /// The own block of the refined mesh.
    pub fn mesh(&self) -> &HexMesh {
        &self.mesh
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::comm::SingleRank;
    use crate::laplace;

    /// On one rank the distributed solve is the serial solver's V-cycle-preconditioned CG from
    /// another initial guess: the same potential to the solver tolerance.
    #[test]
    fn one_rank_agrees_with_the_serial_solver() {
        let mesh = laplace::distorted_box([8, 8, 12], [1.0, 1.0, 2.5], 0.1);
        let layout = Layout { level: 0, e: [8, 8, 12] };
        for boundary in [Boundary::Dirichlet, Boundary::Neumann] {
            let lp = LaplaceParams { boundary, ..LaplaceParams::default() };
            let want = laplace::solve(&mesh, &lp).unwrap();
            let params = SolveParams { laplace: lp, ..SolveParams::default() };
            let solver = setup(&SingleRank, layout, mesh.clone(), &params).unwrap();
            let (got, info) = solver.solve(&SingleRank).unwrap();
            let scale = want.values.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            let diff = got.iter().zip(&want.values).fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
            assert!(diff <= 1e-6 * scale, "{boundary:?}: {diff:e}");
            assert!(info.residual <= 1e-10 && info.iterations > 0);
            let (ghosted, offset) = solver.ghosts(&SingleRank, &got, 4, info);
            assert_eq!((offset, ghosted.values), ([0; 3], got));
        }
    }

    #[test]
    fn boxes_grow_and_clip() {
        let l = Layout { level: 1, e: [4, 4, 6] };
        assert_eq!(l.nodes(), [9, 9, 13]);
        assert_eq!(l.own(7), [[4, 8], [4, 8], [6, 12]]);
        assert_eq!(l.grown(0, [2, 2, 1]), [[0, 6], [0, 6], [0, 7]]);
        assert_eq!(intersect(&l.own(0), &l.own(7)), Some([[4, 4], [4, 4], [6, 6]]));
        assert_eq!(intersect(&[[0, 1], [0, 1], [0, 1]], &[[2, 3], [0, 1], [0, 1]]), None);
    }
}
