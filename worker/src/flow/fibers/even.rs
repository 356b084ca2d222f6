//! Even fiber spacing along the whole muscle: the interior fibers re-chosen inside the traced
//! flow so that their cross-sections are as even as possible over all heights, not only at the
//! seed height.
//!
//! The traced fibers are streamlines from seeds that are evenly spaced at one height (the
//! parallel algorithm's vertical centre). Away from it the flow converges and spreads unevenly
//! — towards the tendons of the biceps the 15 × 15 grid's x-edges range over 0.6–1.3 of their
//! mean (length variance 0.027 at the bottom against 0.007 in the middle), and the mean over
//! all heights is what the quality measures. The fiber grid is a map from the index plane
//! (i, j) into the muscle; the seed's own fine fibers (reference §2.9) evaluate it between key
//! fibers by bilinear interpolation. [`even_out`] moves every interior fiber to a point
//! (i + a, j + b) of that map, the same (a, b) at every height (so fibers stay as smooth in z
//! as the traced ones, and stay bundles of the same flow), with |a|, |b| ≤
//! [`EvenParams::max_offset`], choosing the offsets that minimise
//!
//!   length variance of the inner grid + l_full · the full grid's
//!   + w_inner · the inner grid's angle variance + w_full · the full grid's
//!
//! (the reference §3.11b measures both files' reports give) over a sample of heights, by
//! pattern search: one node at a time, a step along ±a or ±b is kept if it lowers the
//! objective and keeps every quad around the node at every sampled height at least as far from
//! folding as [`EvenParams::min_sine`] (or as it was). Surface fibers slide along their side
//! of the grid only (a = 0 or b = 0 there; the four grid corners stay). The objective never
//! rises; the unsampled heights are checked by the caller's untangling. An evened fiber's
//! direction is a convex blend of its four neighbouring traced fibers' directions, at every
//! height: it runs with the flow as they do.

use super::FiberGrid;
use crate::geom::{Point2, Point3, cross2};

/// Tunables of [`even_out`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EvenParams {
    /// Heights sampled for the objective (evenly spaced, both ends included). Default 24
    /// (biceps, ℓ = 1, 15 × 15 length / angle variance with 16, 24, 48: 0.0072 / 0.090,
    /// 0.0072 / 0.086, 0.0073 / 0.088).
    pub levels: usize,
    /// Pattern-search sweeps over all interior nodes at most. Default 200.
    pub sweeps: usize,
    /// Weight of the inner grid's angle variance [rad²] beside its length variance.
    /// Default 0.02. Measured on the biceps, ℓ = 1, m = 0 (17 × 17 length / angle variance,
    /// 15 × 15 length / angle variance; traced: 0.027 / 0.179, 0.0137 / 0.110), for
    /// (w_inner, w_full, l_full) with sliding surface fibers: (0.02, 0.05, 0) → 0.048 / 0.133,
    /// 0.0072 / 0.081 (the boundary layer's thickness goes uneven); (0.02, 0.05, 0.5) →
    /// 0.019 / 0.187, 0.0076 / 0.124; (0.02, 0.05, 1) → 0.016 / 0.212, 0.0078 / 0.151;
    /// (0.02, 0.1, 0.25) → 0.028 / 0.136, 0.0081 / 0.085; the default (0.02, 0.08, 0.2) →
    /// 0.028 / 0.138, 0.0078 / 0.089 (the 17 × 17 length variance as traced, all else lower).
    pub w_inner: f64,
    /// Weight of the full grid's angle variance. Default 0.08.
    pub w_full: f64,
    /// Weight of the full grid's length variance beside the inner grid's. Default 0.2.
    pub l_full: f64,
    /// Whether surface fibers slide along the surface row or column they are on (between
    /// their neighbours, on the chords between them: on the section polygon where both lie
    /// on one of its edges, else inside it by the chord's sagitta). Default true (biceps,
    /// (0.02, 0.1, 0.25): fixed 0.029 / 0.149, 0.0083 / 0.091).
    pub slide: bool,
    /// Largest offset in index units (below 0.5: a fiber stays nearer to its own traced
    /// fiber than to any other).
    pub max_offset: f64,
    /// First step in index units; halved when no step along ±a, ±b helps, down to
    /// `min_step`.
    pub first_step: f64,
    pub min_step: f64,
    /// A move must keep every corner sine of the quads around the node at least this (or
    /// at least what it was, if it was below).
    pub min_sine: f64,
}

impl Default for EvenParams {
    fn default() -> Self {
        EvenParams {
            levels: 24,
            sweeps: 200,
            w_inner: 0.02,
            w_full: 0.08,
            l_full: 0.2,
            slide: true,
            max_offset: 0.45,
            first_step: 0.125,
            min_step: 1.0 / 512.0,
            min_sine: 0.05,
        }
    }
}

/// What [`even_out`] did.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EvenReport {
    /// Objective (over the sampled heights) before and after.
    pub before: f64,
    pub after: f64,
    /// Sweeps run.
    pub sweeps: usize,
    /// Largest |offset| of a fiber, index units (0: nothing moved).
    pub largest_offset: f64,
    /// Fibers moved.
    pub moved: usize,
}

/// The sampled heights' state: original and current positions, every quad's corner angles
/// and smallest corner sine, and the running sums of the objective.
struct Sampled {
    n: usize,
    /// Level k's original positions, node j·n + i.
    orig: Vec<Vec<Point2>>,
    cur: Vec<Vec<Point2>>,
    /// Orientation of each level's grid (±1).
    sign: Vec<f64>,
    /// Level k, quad qj·(n − 1) + qi: corner angles and smallest oriented corner sine.
    angles: Vec<Vec<([f64; 4], f64)>>,
    /// Per level: Σ E and Σ E² of the measured edges of the inner grid ([0]) and the full
    /// grid ([1]).
    s1: [Vec<f64>; 2],
    s2: [Vec<f64>; 2],
    /// Pooled corner angles of the inner and the full grid: Σ θ, Σ θ².
    inner: [f64; 2],
    full: [f64; 2],
    n_inner: f64,
    n_full: f64,
    n_edges: [f64; 2],
}

/// The measured edges at node (i, j) of the sub-grid lo..=hi (in both directions) of a grid
/// (reference §3.11b: for every node the x-edge to its right, the y-edge upwards only in the
/// last column): the other end of each edge that touches (i, j).
fn measured_edges(lo: usize, hi: usize, i: usize, j: usize) -> Vec<(usize, usize)> {
    let inside = |a: usize| (lo..=hi).contains(&a);
    if !(inside(i) && inside(j)) {
        return Vec::new();
    }
    let mut e = Vec::new();
    if i > lo {
        e.push((i - 1, j));
    }
    if i < hi {
        e.push((i + 1, j));
    }
    if i == hi {
        if j > lo {
            e.push((i, j - 1));
        }
        if j < hi {
            e.push((i, j + 1));
        }
    }
    e
}

/// The quads touching node (i, j) of an n × n grid: (lower-left corner, the node's corner
/// number in it).
fn quads_at(n: usize, i: usize, j: usize) -> impl Iterator<Item = ((usize, usize), usize)> {
    let w = usize::wrapping_sub;
    [((w(i, 1), w(j, 1)), 2), ((i, w(j, 1)), 3), ((w(i, 1), j), 1), ((i, j), 0)]
        .into_iter()
        .filter(move |&((a, b), _)| a < n - 1 && b < n - 1)
}

fn quad_pts(s: &[Point2], n: usize, qi: usize, qj: usize) -> [Point2; 4] {
    [s[qj * n + qi], s[qj * n + qi + 1], s[(qj + 1) * n + qi + 1], s[(qj + 1) * n + qi]]
}

/// Angle (the script's arccos of the normalised dot product) and oriented sine at corner c.
fn corner(q: &[Point2; 4], c: usize, sign: f64) -> (f64, f64) {
    let (a, b) = (q[(c + 3) % 4] - q[c], q[(c + 1) % 4] - q[c]);
    let l = a.norm() * b.norm();
    if l == 0.0 {
        return (0.0, f64::NEG_INFINITY);
    }
    ((a.dot(&b) / l).clamp(-1.0, 1.0).acos(), sign * cross2(b, a) / l)
}

fn is_inner_quad(n: usize, qi: usize, qj: usize) -> bool {
    qi >= 1 && qj >= 1 && qi + 3 <= n && qj + 3 <= n
}

/// Bilinear point of level positions `at` at index-plane point (u, v) of an n × n grid.
fn bilinear<T>(n: usize, u: f64, v: f64, at: impl Fn(usize) -> T) -> T
where
    T: std::ops::Mul<f64, Output = T> + std::ops::Add<Output = T>,
{
    let i0 = (u.floor().max(0.0) as usize).min(n - 2);
    let j0 = (v.floor().max(0.0) as usize).min(n - 2);
    let (a, b) = (u - i0 as f64, v - j0 as f64);
    at(j0 * n + i0) * ((1.0 - a) * (1.0 - b))
        + at(j0 * n + i0 + 1) * (a * (1.0 - b))
        + at((j0 + 1) * n + i0) * ((1.0 - a) * b)
        + at((j0 + 1) * n + i0 + 1) * (a * b)
}

fn variance(sums: [f64; 2], count: f64) -> f64 {
    let m = sums[0] / count;
    sums[1] / count - m * m
}

/// A move's change of the sums, and the new angles of the quads around the node.
struct Delta {
    ds1: [Vec<f64>; 2],
    ds2: [Vec<f64>; 2],
    inner: [f64; 2],
    full: [f64; 2],
    /// (level, quad index, new angles and sine).
    quads: Vec<(usize, usize, ([f64; 4], f64))>,
}

impl Sampled {
    fn new(orig: Vec<Vec<Point2>>, n: usize) -> Sampled {
        let kk = orig.len();
        let sign = orig
            .iter()
            .map(|s| if super::fold::orientation(s, n, n) < 0.0 { -1.0 } else { 1.0 })
            .collect();
        let mut st = Sampled {
            n,
            cur: orig.clone(),
            orig,
            sign,
            angles: Vec::with_capacity(kk),
            s1: [vec![0.0; kk], vec![0.0; kk]],
            s2: [vec![0.0; kk], vec![0.0; kk]],
            inner: [0.0; 2],
            full: [0.0; 2],
            n_inner: 0.0,
            n_full: 0.0,
            n_edges: [0.0; 2],
        };
        for k in 0..kk {
            let s = &st.cur[k];
            for (g, (lo, hi)) in [(1, n - 2), (0, n - 1)].into_iter().enumerate() {
                let mut edges = 0.0;
                for j in lo..=hi {
                    for i in lo..=hi {
                        // Each edge once, from its lower end.
                        for (a, b) in
                            measured_edges(lo, hi, i, j).into_iter().filter(|&e| e > (i, j))
                        {
                            let e = (s[b * n + a] - s[j * n + i]).norm();
                            st.s1[g][k] += e;
                            st.s2[g][k] += e * e;
                            edges += 1.0;
                        }
                    }
                }
                st.n_edges[g] = edges;
            }
            let mut level = Vec::with_capacity((n - 1) * (n - 1));
            for qj in 0..n - 1 {
                for qi in 0..n - 1 {
                    let q = quad_pts(s, n, qi, qj);
                    let mut ang = [0.0; 4];
                    let mut sine = f64::INFINITY;
                    for c in 0..4 {
                        let (t, si) = corner(&q, c, st.sign[k]);
                        ang[c] = t;
                        sine = sine.min(si);
                        st.full[0] += t;
                        st.full[1] += t * t;
                        st.n_full += 1.0;
                        if is_inner_quad(n, qi, qj) {
                            st.inner[0] += t;
                            st.inner[1] += t * t;
                            st.n_inner += 1.0;
                        }
                    }
                    level.push((ang, sine));
                }
            }
            st.angles.push(level);
        }
        st
    }

    /// The objective with the sums changed by `d` (none: as they are).
    fn objective(&self, p: &EvenParams, d: Option<&Delta>) -> f64 {
        let kk = self.s1[0].len();
        let ds = |v: &[f64], k: usize| v.get(k).copied().unwrap_or(0.0);
        let lv = |g: usize| {
            let (e1, e2): (&[f64], &[f64]) = d.map_or((&[], &[]), |d| (&d.ds1[g], &d.ds2[g]));
            (0..kk)
                .map(|k| {
                    let (a, b) = (self.s1[g][k] + ds(e1, k), self.s2[g][k] + ds(e2, k));
                    self.n_edges[g] * b / (a * a) - 1.0
                })
                .sum::<f64>()
                / kk as f64
        };
        let lv = lv(0) + p.l_full * lv(1);
        let (di, df) = d.map_or(([0.0; 2], [0.0; 2]), |d| (d.inner, d.full));
        let inner = variance([self.inner[0] + di[0], self.inner[1] + di[1]], self.n_inner);
        let full = variance([self.full[0] + df[0], self.full[1] + df[1]], self.n_full);
        lv + p.w_inner * inner + p.w_full * full
    }

    /// The change if node (i, j) moved to `trial` (one point per sampled level), if that
    /// lowers the objective and keeps the quads around it valid.
    fn try_move(
        &self,
        p: &EvenParams,
        (i, j): (usize, usize),
        edges: &[Vec<(usize, usize)>; 2],
        trial: &[Point2],
    ) -> Option<Delta> {
        let n = self.n;
        let kk = self.cur.len();
        let f = j * n + i;
        let mut d = Delta {
            ds1: [vec![0.0; kk], vec![0.0; kk]],
            ds2: [vec![0.0; kk], vec![0.0; kk]],
            inner: [0.0; 2],
            full: [0.0; 2],
            quads: Vec::with_capacity(4 * kk),
        };
        for k in 0..kk {
            let s = &self.cur[k];
            for g in 0..2 {
                for &(a, b) in &edges[g] {
                    let o = s[b * n + a];
                    let (e0, e1) = ((s[f] - o).norm(), (trial[k] - o).norm());
                    d.ds1[g][k] += e1 - e0;
                    d.ds2[g][k] += e1 * e1 - e0 * e0;
                }
            }
            for ((qi, qj), c) in quads_at(n, i, j) {
                let qx = qj * (n - 1) + qi;
                let (old, old_sine) = self.angles[k][qx];
                let mut q = quad_pts(s, n, qi, qj);
                q[c] = trial[k];
                // The corner opposite the node keeps its angle; its sine is part of the old
                // smallest one, so the new smallest is taken over the three that change and it.
                let opp = (c + 2) % 4;
                let (_, opp_sine) = corner(&q, opp, self.sign[k]);
                let mut new = old;
                let mut sine = opp_sine;
                for cc in [(c + 3) % 4, c, (c + 1) % 4] {
                    let (t, si) = corner(&q, cc, self.sign[k]);
                    new[cc] = t;
                    sine = sine.min(si);
                }
                if sine < p.min_sine.min(old_sine) {
                    return None;
                }
                let inner = is_inner_quad(n, qi, qj);
                for cc in 0..4 {
                    let (t0, t1) = (old[cc], new[cc]);
                    d.full[0] += t1 - t0;
                    d.full[1] += t1 * t1 - t0 * t0;
                    if inner {
                        d.inner[0] += t1 - t0;
                        d.inner[1] += t1 * t1 - t0 * t0;
                    }
                }
                d.quads.push((k, qx, (new, sine)));
            }
        }
        (self.objective(p, None) - self.objective(p, Some(&d)) > 1e-15).then_some(d)
    }

    fn apply(&mut self, d: Delta, f: usize, trial: &[Point2]) {
        for k in 0..self.cur.len() {
            for g in 0..2 {
                self.s1[g][k] += d.ds1[g][k];
                self.s2[g][k] += d.ds2[g][k];
            }
            self.cur[k][f] = trial[k];
        }
        for c in 0..2 {
            self.inner[c] += d.inner[c];
            self.full[c] += d.full[c];
        }
        for (k, qx, a) in d.quads {
            self.angles[k][qx] = a;
        }
    }
}

/// Re-chooses the interior fibers of `grid` for even spacing over its whole length (module
/// docs). Needs every fiber valid, at least 5 × 5 fibers and 2 points; otherwise, or if no
/// move helps, the grid is unchanged (`moved == 0`).
pub fn even_out(grid: &mut FiberGrid, p: &EvenParams) -> EvenReport {
    let n = grid.nx;
    let np = grid.n_points;
    if grid.ny != n || n < 5 || np < 2 || grid.valid.iter().any(|v| !v) {
        return EvenReport::default();
    }
    let kk = p.levels.clamp(2, np);
    let ks: Vec<usize> = (0..kk).map(|q| (q * (np - 1) + (kk - 1) / 2) / (kk - 1)).collect();
    let level = |k: usize| -> Vec<Point2> {
        (0..n * n)
            .map(|f| {
                let x = grid.points[f * np + k];
                Point2::new(x.x, x.y)
            })
            .collect()
    };
    let mut st = Sampled::new(ks.iter().map(|&k| level(k)).collect(), n);
    let before = st.objective(p, None);
    let mut off = vec![[0.0f64; 2]; n * n];
    let mut step = vec![p.first_step; n * n];
    // The direction that helped last, tried first.
    let mut last = vec![0usize; n * n];
    let dirs = [(0, 1.0), (0, -1.0), (1, 1.0), (1, -1.0)];
    // Interior nodes move in both directions; with `p.slide`, surface nodes (not the four grid
    // corners) along the surface row or column they are on.
    let on_edge = |a: usize| a == 0 || a == n - 1;
    let nodes: Vec<(usize, usize)> = (0..n)
        .flat_map(|j| (0..n).map(move |i| (i, j)))
        .filter(|&(i, j)| {
            let b = on_edge(i) as u8 + on_edge(j) as u8;
            b == 0 || (b == 1 && p.slide)
        })
        .collect();
    let edges: Vec<[Vec<(usize, usize)>; 2]> = nodes
        .iter()
        .map(|&(i, j)| [measured_edges(1, n - 2, i, j), measured_edges(0, n - 1, i, j)])
        .collect();
    let mut trial = vec![Point2::origin(); kk];
    let mut sweeps = 0;
    while sweeps < p.sweeps {
        sweeps += 1;
        let mut active = false;
        for (q, &(i, j)) in nodes.iter().enumerate() {
            let f = j * n + i;
            if step[f] < p.min_step {
                continue;
            }
            active = true;
            let mut improved = false;
            for t in 0..4 {
                let dir = (last[f] + t) % 4;
                let (axis, sgn) = dirs[dir];
                if (axis == 0 && on_edge(i)) || (axis == 1 && on_edge(j)) {
                    continue;
                }
                let mut o = off[f];
                o[axis] = (o[axis] + sgn * step[f]).clamp(-p.max_offset, p.max_offset);
                if o == off[f] {
                    continue;
                }
                let (u, v) = (i as f64 + o[0], j as f64 + o[1]);
                for (k, x) in trial.iter_mut().enumerate() {
                    let g = &st.orig[k];
                    *x = Point2::from(bilinear(n, u, v, |y| g[y].coords));
                }
                if let Some(d) = st.try_move(p, (i, j), &edges[q], &trial) {
                    st.apply(d, f, &trial);
                    off[f] = o;
                    last[f] = dir;
                    improved = true;
                    break;
                }
            }
            if !improved {
                step[f] *= 0.5;
            }
        }
        if !active {
            break;
        }
    }
    let after = st.objective(p, None);
    let moved: Vec<usize> = (0..n * n).filter(|&f| off[f] != [0.0, 0.0]).collect();
    if moved.is_empty() || after >= before {
        return EvenReport { before, after: before, sweeps, ..EvenReport::default() };
    }
    let old = grid.points.clone();
    for &f in &moved {
        let (u, v) = ((f % n) as f64 + off[f][0], (f / n) as f64 + off[f][1]);
        for k in 0..np {
            let x = bilinear(n, u, v, |g| old[g * np + k].coords);
            // Every fiber's point k is at the same height; keep it exact.
            grid.points[f * np + k] = Point3::new(x.x, x.y, old[f * np + k].z);
        }
    }
    let largest = moved.iter().map(|&f| off[f][0].abs().max(off[f][1].abs())).fold(0.0, f64::max);
    EvenReport { before, after, sweeps, largest_offset: largest, moved: moved.len() }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// n × n fibers over z ∈ [0, 10] whose x-positions are graded at the bottom
    /// (x = X(i)^(1 + g·(1 − z/10)), X(i) = i/(n − 1)) and even at the top; y even.
    fn graded(n: usize, g: f64) -> FiberGrid {
        let np = 11;
        let mut grid = FiberGrid::new(n, n, np);
        for j in 0..n {
            for i in 0..n {
                let f: Vec<Point3> = (0..np)
                    .map(|k| {
                        let z = k as f64;
                        let x = (i as f64 / (n - 1) as f64).powf(1.0 + g * (1.0 - z / 10.0));
                        Point3::new(x, j as f64 / (n - 1) as f64, z)
                    })
                    .collect();
                grid.set(i, j, &f);
            }
        }
        grid
    }

    fn level_quality(grid: &FiberGrid) -> (f64, usize) {
        let q = crate::fibers::quality(&grid.without_boundary());
        (q.length_variance, q.sections.folded_quads + q.sections.degenerate_quads)
    }

    /// A grid spaced unevenly at one end gets more even without folding, its corner fibers and
    /// every point's z stay, surface fibers stay on their side, and no fiber moves half a
    /// spacing or more.
    #[test]
    fn evening_out_lowers_the_length_variance_and_keeps_the_boundary() {
        let mut grid = graded(9, 1.0);
        let old = grid.clone();
        let (lv0, bad0) = level_quality(&grid);
        let p = EvenParams { levels: 11, ..EvenParams::default() };
        let r = even_out(&mut grid, &p);
        let (lv1, bad1) = level_quality(&grid);
        assert!(r.moved > 0 && r.after < r.before, "{r:?}");
        assert!(lv1 < 0.5 * lv0, "length variance {lv0} → {lv1}");
        assert_eq!((bad0, bad1), (0, 0));
        assert!(r.largest_offset <= p.max_offset);
        for j in 0..9 {
            for i in 0..9 {
                let (a, b) = (old.fiber(i, j), grid.fiber(i, j));
                let (ei, ej) = (i == 0 || i == 8, j == 0 || j == 8);
                if ei && ej {
                    assert_eq!(a, b, "grid corner ({i}, {j}) moved");
                }
                // Surface fibers slide along their side of the square only.
                for (pa, pb) in a.iter().zip(b) {
                    assert!(!ei || pa.x == pb.x, "({i}, {j}) left its side");
                    assert!(!ej || pa.y == pb.y, "({i}, {j}) left its side");
                }
                for (k, (pa, pb)) in a.iter().zip(b).enumerate() {
                    assert_eq!(pa.z, pb.z);
                    // Less than half a spacing: between its old neighbours' midpoints.
                    if (1..8).contains(&i) {
                        let mid = |d: usize| 0.5 * (pa.x + old.fiber(d, j)[k].x);
                        assert!(mid(i - 1) <= pb.x && pb.x <= mid(i + 1), "({i}, {j}) at {k}");
                    }
                }
            }
        }
    }

    /// An even grid stays as it is, and so does a grid with an invalid fiber.
    #[test]
    fn even_or_incomplete_grids_are_left_alone() {
        let mut grid = graded(7, 0.0);
        let old = grid.clone();
        assert_eq!(even_out(&mut grid, &EvenParams::default()).moved, 0);
        assert_eq!(grid.points, old.points);
        let mut grid = graded(7, 1.0);
        grid.valid[10] = false;
        let old = grid.clone();
        assert_eq!(even_out(&mut grid, &EvenParams::default()).moved, 0);
        assert_eq!(grid.points, old.points);
    }
}
