//! The stacked pass of `--improve`: max-min optimisation of the hexahedra's scaled Jacobian.
//!
//! The slice passes ([`super::improve_on_ring`]) see only the quads. A hexahedron between
//! slices k and k+1 has at corner c the scaled Jacobian
//! SJ_c = det(d_i, d_j, d_k)/(|d_i||d_j||d_k|) = sin θ_c · Δz/|d_k| (d_i, d_j in the slice
//! plane, θ_c the quad's corner angle, d_k the node line's edge), so it also falls where a
//! node line is tilted: where a node moves in its slice from one slice to the next. This pass
//! moves every node of a hexahedron whose smallest corner SJ is below `target` (and, where
//! that does not suffice, their neighbours), in its slice plane, to raise the smallest SJ of
//! the up to eight hexahedra around it (the max-min optimisation of Freitag and Plassmann
//! 2000, with the hex SJ as the quality, Knupp 2001): interior nodes by a compass search that
//! also tries the node line's z-Laplacian (the mean of its positions in the slices below and
//! above, which removes the shear), boundary nodes by sliding along their slice's ring polygon
//! ([`Slider`]; exactly on the polygon, order kept), which lets a grid corner and its
//! neighbours move to where the ring turns. A move is accepted only if its hexahedra get no
//! more inverted ones and a larger smallest SJ: every other hexahedron is unchanged, so the
//! mesh's minimum SJ never drops and its inverted count never grows.

// `!(x > y)` is deliberate: unlike `x <= y` it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use super::slide::Slider;
use crate::boundary::BoundaryRing;
use crate::geom::{Point2, Vector2, cross2};
use crate::quadrangulate::Domain;

/// Tunables of the stacked pass.
#[derive(Debug, Clone, PartialEq)]
pub struct HexParams {
    /// Hexahedra whose smallest corner scaled Jacobian is below this are worked on (issue 9
    /// asks for ≥ 0.1 under `--improve`; 0.15 leaves a margin).
    pub target: f64,
    /// Upper bound of sweeps over the active nodes.
    pub max_sweeps: usize,
    /// Largest neighbourhood radius (in grid nodes, within a slice) around the hexahedra
    /// below the target.
    pub max_radius: usize,
    /// First compass step relative to the local edge length.
    pub first_step: f64,
    /// Step halvings of the compass search.
    pub halvings: usize,
    /// Samples of the boundary parameter per slide.
    pub slide_samples: usize,
    /// Smallest parameter gap between neighbouring boundary nodes (boundary-point units):
    /// half a spacing, so slides never bunch the boundary nodes (the edge-length spread).
    pub min_gap: f64,
}

impl Default for HexParams {
    fn default() -> Self {
        HexParams {
            target: 0.15,
            max_sweeps: 40,
            max_radius: 3,
            first_step: 0.25,
            halvings: 6,
            slide_samples: 24,
            min_gap: 0.5,
        }
    }
}

/// What the stacked pass did.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct HexInfo {
    /// Accepted node moves (interior and boundary).
    pub moves: usize,
    /// Accepted boundary slides among them.
    pub slides: usize,
    /// Smallest hexahedron scaled Jacobian before and after.
    pub min_before: f64,
    pub min_after: f64,
}

/// The stack being optimised: n × n grids at heights `zs`.
struct Stack<'a> {
    n: usize,
    grids: &'a mut [Vec<Point2>],
    zs: &'a [f64],
}

impl Stack<'_> {
    /// Smallest corner scaled Jacobian of hexahedron (qi, qj) between slices l and l + 1
    /// (the definition of [`crate::quality`]).
    fn hex_sj(&self, qi: usize, qj: usize, l: usize) -> f64 {
        let n = self.n;
        let dz = self.zs[l + 1] - self.zs[l];
        let mut min = f64::INFINITY;
        for c in 0..8 {
            let (a, b, z) = (c & 1, (c >> 1) & 1, c >> 2);
            let g = &self.grids[l + z];
            let at = |x: usize, y: usize| g[(qj + y) * n + qi + x];
            let di: Vector2 = at(1, b) - at(0, b);
            let dj: Vector2 = at(a, 1) - at(a, 0);
            let p = (qj + b) * n + qi + a;
            let dxy: Vector2 = self.grids[l + 1][p] - self.grids[l][p];
            let lk = (dxy.norm_squared() + dz * dz).sqrt();
            let denom = di.norm() * dj.norm() * lk;
            let sj = if denom > 0.0 { cross2(di, dj) * dz / denom } else { 0.0 };
            min = min.min(sj);
        }
        min
    }

    /// (inverted hexahedra, smallest SJ) of the up to eight hexahedra around node (i, j, k).
    fn patch(&self, i: usize, j: usize, k: usize) -> (u32, f64) {
        let (mut bad, mut min) = (0, f64::INFINITY);
        let layers = [k.checked_sub(1), (k + 1 < self.grids.len()).then_some(k)];
        for l in layers.into_iter().flatten() {
            for (qi, qj) in super::measure::quads_around(self.n, i, j) {
                let s = self.hex_sj(qi, qj, l);
                bad += (s <= 0.0) as u32;
                min = min.min(s);
            }
        }
        (bad, min)
    }

    /// The mean of node (i, j)'s positions in the slices below and above k (the one there is
    /// at the ends).
    fn z_mean(&self, i: usize, j: usize, k: usize) -> Option<Point2> {
        let p = j * self.n + i;
        let nb: Vec<Point2> = [k.checked_sub(1), (k + 1 < self.grids.len()).then_some(k + 1)]
            .into_iter()
            .flatten()
            .map(|s| self.grids[s][p])
            .collect();
        match nb.as_slice() {
            [a, b] => Some(Point2::from((a.coords + b.coords) * 0.5)),
            [a] => Some(Point2::from((a.coords + self.grids[k][p].coords) * 0.5)),
            _ => None,
        }
    }
}

/// Whether patch state `b` is better than `a`: fewer inverted hexahedra, or as many and a
/// larger smallest SJ.
fn better(b: (u32, f64), a: (u32, f64)) -> bool {
    const EPS: f64 = 1e-9;
    b.0 < a.0 || (b.0 == a.0 && b.1 > a.1 + EPS)
}

/// Runs the stacked pass on the grids in place (see the module documentation). `rings[k]`
/// is slice k's boundary polygon; boundary nodes of a slice slide when its grid's boundary
/// nodes lie on it (square and circle 2 schemes), else they stay.
pub fn optimise(
    grids: &mut [Vec<Point2>],
    zs: &[f64],
    rings: &[BoundaryRing],
    domain: Domain,
    n: usize,
    params: &HexParams,
) -> HexInfo {
    let mut info = HexInfo::default();
    if grids.len() < 2 || n < 2 || grids.iter().any(|g| g.len() != n * n) {
        return info;
    }
    let mut sliders: Vec<Option<Slider>> = rings
        .iter()
        .zip(grids.iter())
        .map(|(r, g)| Slider::located(r, domain, n, g, params.min_gap))
        .collect();
    sliders.resize_with(grids.len(), || None);
    let mut st = Stack { n, grids, zs };
    info.min_before = global_min(&st);
    let mut radius = 1;
    for _ in 0..params.max_sweeps {
        let active = active_nodes(&st, params.target, radius);
        if active.is_empty() {
            break;
        }
        let mut moved = false;
        for (i, j, k) in active {
            let interior = i > 0 && j > 0 && i + 1 < n && j + 1 < n;
            let ok = if interior {
                compass(&mut st, i, j, k, params)
            } else if let Some(s) = sliders[k].as_mut() {
                let ok = slide(&mut st, i, j, k, s, params);
                info.slides += ok as usize;
                ok
            } else {
                false
            };
            moved |= ok;
            info.moves += ok as usize;
        }
        if !moved {
            if radius >= params.max_radius {
                break;
            }
            radius += 1;
        }
    }
    info.min_after = global_min(&st);
    info
}

fn global_min(st: &Stack) -> f64 {
    let n = st.n;
    let mut min = f64::INFINITY;
    for l in 0..st.grids.len() - 1 {
        for qj in 0..n - 1 {
            for qi in 0..n - 1 {
                min = min.min(st.hex_sj(qi, qj, l));
            }
        }
    }
    min
}

/// Nodes (i, j, k) within `radius` (in-slice Chebyshev) of a corner of a hexahedron below
/// `target`, in slice and then index order.
fn active_nodes(st: &Stack, target: f64, radius: usize) -> Vec<(usize, usize, usize)> {
    let n = st.n;
    let nz = st.grids.len();
    let mut mark = vec![false; n * n * nz];
    for l in 0..nz - 1 {
        for qj in 0..n - 1 {
            for qi in 0..n - 1 {
                if st.hex_sj(qi, qj, l) < target {
                    let (i0, j0) = (qi.saturating_sub(radius - 1), qj.saturating_sub(radius - 1));
                    let (i1, j1) = ((qi + radius).min(n - 1), (qj + radius).min(n - 1));
                    for k in [l, l + 1] {
                        for jj in j0..=j1 {
                            for ii in i0..=i1 {
                                mark[(k * n + jj) * n + ii] = true;
                            }
                        }
                    }
                }
            }
        }
    }
    (0..n * n * nz).filter(|&q| mark[q]).map(|q| (q % n, (q / n) % n, q / (n * n))).collect()
}

/// Mean length of the in-slice edges at node (i, j) of slice k.
fn local_size(st: &Stack, i: usize, j: usize, k: usize) -> f64 {
    let n = st.n;
    let g = &st.grids[k];
    let p = g[j * n + i];
    let mut s = 0.0;
    let mut c = 0;
    for (di, dj) in [(-1isize, 0isize), (1, 0), (0, -1), (0, 1)] {
        let (x, y) = (i as isize + di, j as isize + dj);
        if x >= 0 && y >= 0 && (x as usize) < n && (y as usize) < n {
            s += (g[y as usize * n + x as usize] - p).norm();
            c += 1;
        }
    }
    if c == 0 { 0.0 } else { s / c as f64 }
}

/// Compass search of interior node (i, j, k) on the patch's (inverted, min SJ); the first
/// candidate is the node line's z-Laplacian. Whether the node moved.
fn compass(st: &mut Stack, i: usize, j: usize, k: usize, params: &HexParams) -> bool {
    let p = j * st.n + i;
    let start = st.patch(i, j, k);
    let h = local_size(st, i, j, k);
    if !(h > 0.0) {
        return false;
    }
    let x0 = st.grids[k][p];
    let mut best = (x0, start);
    if let Some(zm) = st.z_mean(i, j, k) {
        st.grids[k][p] = zm;
        let s = st.patch(i, j, k);
        if better(s, best.1) {
            best = (zm, s);
        }
    }
    let d = std::f64::consts::FRAC_1_SQRT_2;
    let dirs =
        [(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0), (d, d), (-d, d), (d, -d), (-d, -d)];
    let mut step = params.first_step * h;
    for _ in 0..params.halvings {
        let mut improved = false;
        let c = best.0;
        for (dx, dy) in dirs {
            let x = c + Vector2::new(dx, dy) * step;
            st.grids[k][p] = x;
            let s = st.patch(i, j, k);
            if better(s, best.1) {
                best = (x, s);
                improved = true;
            }
        }
        if !improved {
            step *= 0.5;
        }
    }
    // Only as far towards the best position as the target needs (the zero set of Knupp's
    // untangling objective, with the target as β): keeps the mesh's spacing where it can.
    if best.0 != x0 && best.1.0 == start.0 {
        let goal = best.1.1.min(params.target);
        let (mut lo, mut hi) = (0.0, 1.0);
        for _ in 0..20 {
            let mid = 0.5 * (lo + hi);
            st.grids[k][p] = x0 + (best.0 - x0) * mid;
            let s = st.patch(i, j, k);
            if s.0 <= start.0 && s.1 >= goal { hi = mid } else { lo = mid }
        }
        let x = x0 + (best.0 - x0) * hi;
        st.grids[k][p] = x;
        let s = st.patch(i, j, k);
        if better(s, start) {
            best = (x, s);
        }
    }
    st.grids[k][p] = best.0;
    best.0 != x0
}

/// Slide of boundary node (i, j, k) along its ring: samples between its neighbours, the ring
/// vertices there and the parameter nearest to the node line's z-Laplacian, then halving
/// steps around the best. Whether the node moved.
fn slide(st: &mut Stack, i: usize, j: usize, k: usize, s: &mut Slider, params: &HexParams) -> bool {
    let p = j * st.n + i;
    let Some(slot) = s.slot(p) else { return false };
    let (lo, hi) = s.range(slot);
    if !(hi > lo) {
        return false;
    }
    let t0 = s.t(slot);
    let x0 = st.grids[k][p];
    let start = st.patch(i, j, k);
    let mut best = (t0, start);
    let steps = params.slide_samples.max(2);
    let mut cands: Vec<f64> =
        (1..steps).map(|q| lo + (hi - lo) * q as f64 / steps as f64).collect();
    cands.extend(s.vertices_in(lo, hi));
    if let Some(zm) = st.z_mean(i, j, k) {
        // The parameter in (lo, hi) nearest to the z-Laplacian, on a fine sampling.
        let fine = 4 * steps;
        let t = (1..fine)
            .map(|q| lo + (hi - lo) * q as f64 / fine as f64)
            .min_by(|a, b| (s.at(*a) - zm).norm().total_cmp(&(s.at(*b) - zm).norm()));
        cands.extend(t);
    }
    let mut seen = Vec::new();
    for t in cands {
        st.grids[k][p] = s.at(t);
        let sc = st.patch(i, j, k);
        seen.push((t, sc));
        if better(sc, best.1) {
            best = (t, sc);
        }
    }
    let mut step = (hi - lo) / steps as f64;
    for _ in 0..params.halvings + 4 {
        step *= 0.5;
        for t in [best.0 - step, best.0 + step] {
            if t > lo && t < hi {
                st.grids[k][p] = s.at(t);
                let sc = st.patch(i, j, k);
                seen.push((t, sc));
                if better(sc, best.1) {
                    best = (t, sc);
                }
            }
        }
    }
    // The smallest slide that reaches the target (or the best value, if lower).
    let goal = best.1.1.min(params.target);
    if let Some(&(t, sc)) = seen
        .iter()
        .filter(|(_, sc)| sc.0 <= best.1.0 && sc.1 >= goal && better(*sc, start))
        .min_by(|a, b| (a.0 - t0).abs().total_cmp(&(b.0 - t0).abs()))
    {
        best = (t, sc);
    }
    st.grids[k][p] = x0;
    if best.0 != t0 {
        s.set(slot, best.0, st.grids[k].as_mut_slice());
        true
    } else {
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(n: usize, f: impl Fn(f64, f64) -> Point2) -> Vec<Point2> {
        (0..n * n).map(|q| f((q % n) as f64, (q / n) as f64)).collect()
    }

    #[test]
    fn a_sheared_node_line_is_straightened() {
        // Three slices of a regular grid; the middle slice's centre node is pushed sideways
        // by more than Δz: its hexahedra are badly skewed, and the pass straightens them.
        let n = 5;
        let g = grid(n, Point2::new);
        let mut grids = vec![g.clone(), g.clone(), g];
        grids[1][2 * n + 2] += Vector2::new(0.45, 0.3);
        let zs = [0.0, 0.3, 0.6];
        // The default target (0.15) is below this skew's 0.23: ask for more.
        let params = HexParams { target: 0.95, ..HexParams::default() };
        let info = optimise(&mut grids, &zs, &[], Domain::Square1, n, &params);
        assert!(info.min_after > info.min_before, "{info:?}");
        // Slice 0 and 2's nodes are visited first and lean towards the shear (a local
        // optimum of the max-min): 0.83, not the 1.0 of moving the node back.
        assert!(info.min_after > 0.8, "{info:?}");
        assert!(info.moves > 0);
    }
}
