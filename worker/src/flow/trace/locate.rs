//! Point location that uses the mesh's structure [seed 1.4.7, reference §2.5]: Newton
//! inversion of an element's map x(ξ), searched in the current element, then its neighbour
//! in the direction of travel, then the other 26 neighbours by plausibility, and only then
//! over all elements (counted: the seed says this happens only for unsuited step widths).

use super::field::{ElementBasis, FieldError, Order, check_mesh, solve3};
use super::trilinear::Trilinear;
use crate::geom::{Point3, Vector3};
use crate::stack::HexMesh;

/// Tolerances of the Newton inversion x(ξ) = p.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NewtonParams {
    /// Iterations per element. Default 16, the original's (reference §2.5).
    pub max_iterations: usize,
    /// Convergence when |x(ξ) − p| ≤ `residual_tol` · (element bounding-box diagonal).
    /// Default 1e-10: the original uses an absolute 1e-4, which would cap the RK4
    /// integrator's accuracy at the location error; Newton converges quadratically, so the
    /// tighter tolerance costs about one more iteration.
    pub residual_tol: f64,
    /// A converged ξ is accepted if every component lies in [−xi_tol, 1 + xi_tol].
    /// Default 1e-4, the original's `xiTolerance` (reference §2.5).
    pub xi_tol: f64,
    /// Components within [−xi_snap, 1 + xi_snap] count as inside without question; a point
    /// accepted only within `xi_tol` is used if no neighbour holds it more squarely (the
    /// original's preference for the smallest "excessivity", reference §2.5). Default 1e-9,
    /// ten times the ξ accuracy that `residual_tol` gives.
    pub xi_snap: f64,
}

impl Default for NewtonParams {
    fn default() -> Self {
        NewtonParams { max_iterations: 16, residual_tol: 1e-10, xi_tol: 1e-4, xi_snap: 1e-9 }
    }
}

/// A point with the element that holds it and its reference coordinates there (clamped to
/// [0,1]³).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Located {
    pub x: Point3,
    pub cell: [usize; 3],
    pub xi: [f64; 3],
}

/// Where the searches found their points.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(crate) struct SearchStats {
    pub element_hits: u64,
    pub neighbour_hits: u64,
    pub tolerance_hits: u64,
    pub global_searches: u64,
}

/// Newton iterates are kept in this box: a point farther than one element away is not in
/// this element, and triquadratic maps extrapolate wildly beyond it.
const XI_BOX: (f64, f64) = (-1.0, 2.0);

/// Bounding boxes of triquadratic elements are widened by this fraction of their diagonal
/// for the global search: a quadratic Lagrange edge can bulge up to 1/8 of its node range
/// beyond its nodes, so 1/4 is safe for the tensor product. Trilinear elements lie in the
/// convex hull of their corners and need only `xi_tol`.
const Q2_BOX_MARGIN: f64 = 0.25;

/// The mesh as the tracer searches it: element grid, bounding boxes and sizes.
#[derive(Debug)]
pub(crate) struct Geometry<'m> {
    pub mesh: &'m HexMesh,
    pub order: Order,
    pub dims: [usize; 3],
    boxes: Vec<(Point3, Point3)>,
    /// Element bounding-box diagonals, the length scale of the Newton residual.
    size: Vec<f64>,
    /// Shortest element edge (corner to corner along the element's node line).
    pub min_edge: f64,
    /// Shortest edge of each element (index as `boxes`), the adaptive integrator's step cap.
    cell_edge: Vec<f64>,
    bounds: (Point3, Point3),
}

enum Fit {
    Inside,
    Tolerated,
    Outside,
}

impl<'m> Geometry<'m> {
    pub fn new(mesh: &'m HexMesh, order: Order) -> Result<Self, FieldError> {
        check_mesh(mesh, order)?;
        if let Some(index) = mesh.nodes.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
            return Err(FieldError::NonFinite { field: "mesh nodes", index });
        }
        let dims = order.cells(mesh);
        let m = order.nodes_per_edge();
        let mut boxes = Vec::with_capacity(dims.iter().product());
        for k in 0..dims[2] {
            for j in 0..dims[1] {
                for i in 0..dims[0] {
                    let mut lo = mesh.node(i * (m - 1), j * (m - 1), k * (m - 1));
                    let mut hi = lo;
                    for c in 0..m * m * m {
                        let p = mesh.node(
                            i * (m - 1) + c % m,
                            j * (m - 1) + (c / m) % m,
                            k * (m - 1) + c / (m * m),
                        );
                        lo = lo.inf(&p);
                        hi = hi.sup(&p);
                    }
                    boxes.push((lo, hi));
                }
            }
        }
        let size: Vec<f64> = boxes.iter().map(|(lo, hi)| (hi - lo).norm()).collect();
        let mut bounds = (mesh.nodes[0], mesh.nodes[0]);
        for p in &mesh.nodes {
            bounds = (bounds.0.inf(p), bounds.1.sup(p));
        }
        let pad = Vector3::repeat(size.iter().fold(0.0, |a: f64, &b| a.max(b)) * box_margin(order));
        let bounds = (bounds.0 - pad, bounds.1 + pad);
        let cell_edge = cell_min_edges(mesh, dims, m - 1);
        let min_edge = min_edge(mesh, m - 1);
        Ok(Geometry { mesh, order, dims, boxes, size, min_edge, cell_edge, bounds })
    }

    /// Lowest and highest node z: the default end planes.
    pub fn z_range(&self) -> (f64, f64) {
        let z = self.mesh.nodes.iter().map(|p| p.z);
        (z.clone().fold(f64::INFINITY, f64::min), z.fold(f64::NEG_INFINITY, f64::max))
    }

    /// The shortest edge of element `cell` (corner to corner along its node lines).
    pub fn cell_min_edge(&self, cell: [usize; 3]) -> f64 {
        self.cell_edge.get(self.flat(cell)).copied().unwrap_or(self.min_edge)
    }

    fn flat(&self, c: [usize; 3]) -> usize {
        (c[2] * self.dims[1] + c[1]) * self.dims[0] + c[0]
    }

    /// Newton's method for x(ξ) = p in `cell` from `guess`: ξ ← ξ − J(ξ)⁻¹ (x(ξ) − p),
    /// iterates kept in [`XI_BOX`]. Returns the last iterate and whether the residual fell
    /// below `residual_tol` · element size.
    fn newton(
        &self,
        cell: [usize; 3],
        p: Point3,
        guess: [f64; 3],
        np: &NewtonParams,
    ) -> ([f64; 3], bool) {
        let tol = np.residual_tol * self.size[self.flat(cell)];
        if self.order == Order::Q1 {
            return newton_q1(self.mesh, cell, p, guess, tol, np.max_iterations);
        }
        let mut xi = guess;
        for it in 0..=np.max_iterations {
            let Some(b) = ElementBasis::new(self.mesh, self.order, cell, xi) else {
                return (xi, false);
            };
            let r = b.point(self.mesh) - p;
            if r.norm() <= tol {
                return (xi, true);
            }
            if it == np.max_iterations {
                break;
            }
            let Some(d) = solve3(&b.jacobian(self.mesh), [-r.x, -r.y, -r.z]) else {
                return (xi, false);
            };
            xi = [0, 1, 2].map(|a| (xi[a] + d[a]).clamp(XI_BOX.0, XI_BOX.1));
        }
        (xi, false)
    }

    fn fit(xi: &[f64; 3], converged: bool, np: &NewtonParams) -> Fit {
        let within = |t: f64| xi.iter().all(|&v| v >= -t && v <= 1.0 + t);
        if !converged {
            Fit::Outside
        } else if within(np.xi_snap) {
            Fit::Inside
        } else if within(np.xi_tol) {
            Fit::Tolerated
        } else {
            Fit::Outside
        }
    }

    /// Locates `p`, starting in `hint` (element and a ξ guess), then the 26 neighbours of
    /// the hint ordered by plausibility, then all elements. `None`: `p` is outside the mesh.
    /// `near`: `p` is at most one shortest element edge from the hint element (a sane
    /// step), so a point that overshoots through the mesh surface and is in none of the 27
    /// elements is outside without a global search.
    pub fn locate(
        &self,
        p: Point3,
        hint: ([usize; 3], [f64; 3]),
        near: bool,
        np: &NewtonParams,
        stats: &mut SearchStats,
    ) -> Option<Located> {
        let (cell, guess) = hint;
        let found = |cell, xi: [f64; 3]| Located { x: p, cell, xi: xi.map(|v| v.clamp(0.0, 1.0)) };
        let (xi, conv) = self.newton(cell, p, guess, np);
        let mut tolerated = None;
        match Self::fit(&xi, conv, np) {
            Fit::Inside => {
                stats.element_hits += 1;
                return Some(found(cell, xi));
            }
            Fit::Tolerated => tolerated = Some(found(cell, xi)),
            Fit::Outside => {}
        }
        let mut try_neighbour = |off: [i64; 3], tolerated: &mut Option<Located>| {
            let nb = [0, 1, 2].map(|a| (cell[a] as i64 + off[a]) as usize);
            let g = [0, 1, 2].map(|a| (xi[a] - off[a] as f64).clamp(0.0, 1.0));
            let (nxi, nconv) = self.newton(nb, p, g, np);
            match Self::fit(&nxi, nconv, np) {
                Fit::Inside => {
                    stats.neighbour_hits += 1;
                    return Some(found(nb, nxi));
                }
                Fit::Tolerated if tolerated.is_none() => *tolerated = Some(found(nb, nxi)),
                _ => {}
            }
            None
        };
        // The neighbour the overshoot points to comes first in `neighbour_order`; it is
        // tried before the order is sorted, which it usually makes unnecessary.
        let toward = overshoot(xi, np.xi_snap);
        let first = (toward != [0; 3] && self.neighbour_exists(cell, toward)).then_some(toward);
        if let Some(off) = first {
            if let Some(hit) = try_neighbour(off, &mut tolerated) {
                return Some(hit);
            }
        }
        for off in self.neighbour_order(cell, xi, np.xi_snap).iter().flatten() {
            if Some(*off) == first {
                continue;
            }
            if let Some(hit) = try_neighbour(*off, &mut tolerated) {
                return Some(hit);
            }
        }
        if tolerated.is_some() {
            stats.tolerance_hits += 1;
            return tolerated;
        }
        if (near && self.exits_through_surface(cell, xi, np.xi_snap)) || !self.in_bounds(p) {
            return None;
        }
        stats.global_searches += 1;
        self.global(p, np)
    }

    /// `p` in the element of `hint` by extrapolating its map: Newton's ξ, unclamped, if it
    /// converged within `reach` of the element (ξ ∈ [−reach, 1 + reach]³). For Runge–Kutta
    /// stages just beyond an end plane, where the field continues smoothly.
    pub fn extrapolate(
        &self,
        p: Point3,
        hint: ([usize; 3], [f64; 3]),
        reach: f64,
        np: &NewtonParams,
    ) -> Option<Located> {
        let (xi, conv) = self.newton(hint.0, p, hint.1, np);
        let near = xi.iter().all(|&v| v >= -reach && v <= 1.0 + reach);
        (conv && near).then_some(Located { x: p, cell: hint.0, xi })
    }

    /// `p` in element `cell` itself (Newton from `guess`): located (ξ clamped) if ξ lies in
    /// [−xi_snap, 1 + xi_snap]³, else `Err` with the converged ξ outside (`None` if Newton did
    /// not converge). No neighbour is searched: for steps that must stay in one element.
    pub fn in_cell(
        &self,
        p: Point3,
        cell: [usize; 3],
        guess: [f64; 3],
        np: &NewtonParams,
    ) -> Result<Located, Option<[f64; 3]>> {
        let (xi, conv) = self.newton(cell, p, guess, np);
        match Self::fit(&xi, conv, np) {
            Fit::Inside => Ok(Located { x: p, cell, xi: xi.map(|v| v.clamp(0.0, 1.0)) }),
            _ => Err(conv.then_some(xi)),
        }
    }

    /// Whether the ξ overshoot from `cell` points through a boundary face of the element
    /// grid, i.e. towards a neighbour that does not exist. Then a point found in none of the
    /// 27 elements has left the mesh through its surface — with a step no longer than the
    /// shortest edge it cannot have skipped elements — and needs no global search.
    fn exits_through_surface(&self, cell: [usize; 3], xi: [f64; 3], snap: f64) -> bool {
        (0..3).any(|a| {
            (xi[a] < -snap && cell[a] == 0) || (xi[a] > 1.0 + snap && cell[a] + 1 == self.dims[a])
        })
    }

    fn in_bounds(&self, p: Point3) -> bool {
        let (lo, hi) = self.bounds;
        (0..3).all(|a| p[a] >= lo[a] && p[a] <= hi[a])
    }

    /// The existing neighbours of `cell` as offsets, best first: the neighbour the ξ
    /// overshoot points to (each component −1 if ξ < 0, +1 if ξ > 1), then the others by
    /// decreasing cosine between the offset and ξ − (½,½,½), ties in fixed (k, j, i) order.
    fn neighbour_exists(&self, cell: [usize; 3], off: [i64; 3]) -> bool {
        (0..3).all(|a| {
            let c = cell[a] as i64 + off[a];
            c >= 0 && (c as usize) < self.dims[a]
        })
    }

    fn neighbour_order(&self, cell: [usize; 3], xi: [f64; 3], snap: f64) -> [Option<[i64; 3]>; 26] {
        let toward = overshoot(xi, snap);
        let v = Vector3::new(xi[0] - 0.5, xi[1] - 0.5, xi[2] - 0.5);
        let mut cands: [(i32, f64, Option<[i64; 3]>); 26] = [(0, 0.0, None); 26];
        let mut n = 0;
        for q in 0..27 {
            let off = [q % 3 - 1, (q / 3) % 3 - 1, q / 9 - 1].map(|o| o as i64);
            let exists = (0..3).all(|a| {
                let c = cell[a] as i64 + off[a];
                c >= 0 && (c as usize) < self.dims[a]
            });
            if off == [0, 0, 0] || !exists {
                continue;
            }
            let o = Vector3::new(off[0] as f64, off[1] as f64, off[2] as f64);
            let cos = if v.norm() > 0.0 { o.dot(&v) / (o.norm() * v.norm()) } else { 0.0 };
            cands[n] = (i32::from(off != toward), -cos, Some(off));
            n += 1;
        }
        cands[..n].sort_by(|a, b| a.0.cmp(&b.0).then(a.1.total_cmp(&b.1)));
        cands.map(|c| c.2)
    }

    /// Global search: every element whose (widened) bounding box holds `p`, nearest box
    /// centre first, Newton from ξ = ½.
    fn global(&self, p: Point3, np: &NewtonParams) -> Option<Located> {
        let margin_frac = box_margin(self.order);
        let mut cands: Vec<(f64, usize)> = Vec::new();
        for (e, (lo, hi)) in self.boxes.iter().enumerate() {
            let pad = Vector3::repeat(self.size[e] * margin_frac);
            let (lo, hi) = (lo - pad, hi + pad);
            if (0..3).all(|a| p[a] >= lo[a] && p[a] <= hi[a]) {
                cands.push(((p - box_centre(lo, hi)).norm(), e));
            }
        }
        cands.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let mut tolerated = None;
        for &(_, e) in &cands {
            let cell = [
                e % self.dims[0],
                (e / self.dims[0]) % self.dims[1],
                e / (self.dims[0] * self.dims[1]),
            ];
            let (xi, conv) = self.newton(cell, p, [0.5; 3], np);
            let hit = Located { x: p, cell, xi: xi.map(|v| v.clamp(0.0, 1.0)) };
            match Self::fit(&xi, conv, np) {
                Fit::Inside => return Some(hit),
                Fit::Tolerated if tolerated.is_none() => tolerated = Some(hit),
                _ => {}
            }
        }
        tolerated
    }
}

/// The neighbour offset the ξ overshoot points to: per component −1 if ξ < −snap, +1 if
/// ξ > 1 + snap, else 0.
fn overshoot(xi: [f64; 3], snap: f64) -> [i64; 3] {
    xi.map(|v| {
        if v < -snap {
            -1
        } else if v > 1.0 + snap {
            1
        } else {
            0
        }
    })
}

/// [`Geometry::newton`] on a trilinear cell through the [`Trilinear`] kernel (corners
/// gathered once for all iterations).
fn newton_q1(
    mesh: &HexMesh,
    cell: [usize; 3],
    p: Point3,
    guess: [f64; 3],
    tol: f64,
    max_iterations: usize,
) -> ([f64; 3], bool) {
    let mut xi = guess;
    let Some(e) = Trilinear::new(mesh, cell) else {
        return (xi, false);
    };
    for it in 0..=max_iterations {
        let (x, j) = e.point_and_jacobian(xi);
        let r = x - p;
        if r.norm() <= tol {
            return (xi, true);
        }
        if it == max_iterations {
            break;
        }
        let Some(d) = solve3(&j, [-r.x, -r.y, -r.z]) else {
            return (xi, false);
        };
        xi = [0, 1, 2].map(|a| (xi[a] + d[a]).clamp(XI_BOX.0, XI_BOX.1));
    }
    (xi, false)
}

/// Widening of element bounding boxes, as a fraction of their diagonal, that surely holds
/// the element: trilinear elements lie in their corners' convex hull (the margin only covers
/// the ξ tolerance, 1e-4 = `NewtonParams::xi_tol`'s default and far above it); see
/// [`Q2_BOX_MARGIN`] for triquadratic ones.
fn box_margin(order: Order) -> f64 {
    match order {
        Order::Q1 => 1e-3,
        Order::Q2 => Q2_BOX_MARGIN,
    }
}

fn box_centre(lo: Point3, hi: Point3) -> Point3 {
    Point3::from((lo.coords + hi.coords) * 0.5)
}

/// The shortest of the 12 edges of every element, in element order (x fastest); an edge of
/// a Q2 element is the polyline through its 3 nodes.
fn cell_min_edges(mesh: &HexMesh, dims: [usize; 3], span: usize) -> Vec<f64> {
    let mut out = Vec::with_capacity(dims.iter().product());
    for k in 0..dims[2] {
        for j in 0..dims[1] {
            for i in 0..dims[0] {
                let base = [i * span, j * span, k * span];
                let mut best = f64::INFINITY;
                for axis in 0..3 {
                    let (a, b) = ((axis + 1) % 3, (axis + 2) % 3);
                    for corner in 0..4 {
                        let mut c = base;
                        c[a] += (corner % 2) * span;
                        c[b] += (corner / 2) * span;
                        let mut len = 0.0;
                        let mut prev = mesh.node(c[0], c[1], c[2]);
                        for _ in 0..span {
                            c[axis] += 1;
                            let q = mesh.node(c[0], c[1], c[2]);
                            len += (q - prev).norm();
                            prev = q;
                        }
                        best = best.min(len);
                    }
                }
                out.push(best);
            }
        }
    }
    out
}

/// Shortest element edge: along every node line of the mesh, the length of each run of
/// `span` segments (1 for Q1, 2 for Q2) that forms one element edge.
fn min_edge(mesh: &HexMesh, span: usize) -> f64 {
    let n = [mesh.nx, mesh.ny, mesh.nz];
    let mut best = f64::INFINITY;
    for axis in 0..3 {
        for k in 0..n[2] {
            for j in 0..n[1] {
                for i in 0..n[0] {
                    let c = [i, j, k];
                    if c[axis] % span != 0 || c[axis] + span >= n[axis] {
                        continue;
                    }
                    let mut len = 0.0;
                    let mut prev = mesh.node(i, j, k);
                    for s in 1..=span {
                        let mut d = c;
                        d[axis] += s;
                        let q = mesh.node(d[0], d[1], d[2]);
                        len += (q - prev).norm();
                        prev = q;
                    }
                    best = best.min(len);
                }
            }
        }
    }
    best
}
