//! Boundary nodes that slide along the ring polygon (reference: untangling.md, "Boundary
//! nodes that slide").
//!
//! The 4(n−1) index-boundary nodes of a Square1/Square2/Circle2 grid sit on the slice's
//! boundary polygon at boundary parameters t (t = k at boundary point k, linear along an
//! edge; [`BoundaryRing::at`]). A slot is one such node in counter-clockwise order from grid
//! node (0, 0) (the order of [`crate::quadrangulate::boundary_parameter`]). A slide changes
//! one slot's t inside the open interval between its neighbours' t (kept at least `min_gap`
//! apart), so the nodes stay exactly on the polygon and keep their order; grid corners are
//! slots too, so they can move to where the ring turns convexly.

use crate::boundary::BoundaryRing;
use crate::geom::Point2;
use crate::quadrangulate::{Domain, boundary_parameter};

/// The boundary nodes of one grid and their positions on the ring.
#[derive(Debug, Clone)]
pub struct Slider<'a> {
    ring: &'a BoundaryRing,
    /// Grid node index of each slot.
    nodes: Vec<usize>,
    /// Unwrapped boundary parameter of each slot: t[0] < t[1] < … < t[0] + m.
    t: Vec<f64>,
    /// Slot of each grid node (None: interior).
    slot: Vec<Option<usize>>,
    min_gap: f64,
}

impl<'a> Slider<'a> {
    /// The slider of an n × n grid of `domain` on `ring`, or `None` when the domain has no
    /// sliding boundary (the polar grid) or the grid's boundary nodes are not where the
    /// boundary parameters put them (more than 1e-9 of the ring's size away).
    pub fn new(
        ring: &'a BoundaryRing,
        domain: Domain,
        n: usize,
        points: &[Point2],
        min_gap: f64,
    ) -> Option<Slider<'a>> {
        Self::with_parameters(ring, domain, n, points, min_gap, |p, tb, tol| {
            ((ring.at(tb) - p).norm() <= tol).then_some(tb)
        })
    }

    /// Like [`Slider::new`], but for a grid whose boundary nodes have slid: each slot's
    /// parameter is found where its node lies on the polygon (within 1e-9 of the ring's
    /// size), the one nearest to the slot's unslid parameter, unwrapped so the parameters
    /// increase around the ring. `None` if a node is off the polygon or the order is broken.
    pub fn located(
        ring: &'a BoundaryRing,
        domain: Domain,
        n: usize,
        points: &[Point2],
        min_gap: f64,
    ) -> Option<Slider<'a>> {
        let mut s = Self::with_parameters(ring, domain, n, points, min_gap, |p, tb, tol| {
            locate(ring, p, tb, tol)
        })?;
        let (l, mf) = (s.t.len(), ring.points.len() as f64);
        if s.t[0] > 0.5 * mf {
            s.t[0] -= mf; // slid back past the start point
        }
        for b in 1..l {
            while s.t[b] <= s.t[b - 1] {
                s.t[b] += mf;
            }
        }
        if s.t[l - 1] >= s.t[0] + mf {
            return None;
        }
        Some(s)
    }

    /// The slider whose slot parameters are `param(node position, unslid parameter,
    /// tolerance)`; `None` where that is `None` or the grid does not fit (see [`Slider::new`]).
    fn with_parameters(
        ring: &'a BoundaryRing,
        domain: Domain,
        n: usize,
        points: &[Point2],
        min_gap: f64,
        param: impl Fn(Point2, f64, f64) -> Option<f64>,
    ) -> Option<Slider<'a>> {
        let m = ring.points.len();
        if domain == Domain::Circle1 || n < 3 || m < 3 || points.len() != n * n {
            return None;
        }
        let size = crate::geom::Aabb2::of(&ring.points).diagonal().max(f64::MIN_POSITIVE);
        let l = 4 * (n - 1);
        let (mut nodes, mut t) = (vec![0; l], vec![0.0; l]);
        let mut slot = vec![None; n * n];
        for j in 0..n {
            for i in 0..n {
                if let Some(tb) = boundary_parameter(domain, n, i, j, m) {
                    let b = (tb * (4 * (n - 1)) as f64 / m as f64).round() as usize;
                    if b >= l {
                        return None;
                    }
                    t[b] = param(points[j * n + i], tb, 1e-9 * size)?;
                    nodes[b] = j * n + i;
                    slot[j * n + i] = Some(b);
                }
            }
        }
        Some(Slider { ring, nodes, t, slot, min_gap })
    }

    /// Slot of grid node `k`, if it is a boundary node.
    pub fn slot(&self, k: usize) -> Option<usize> {
        self.slot[k]
    }

    /// Whether slot `s` is a grid corner: both its boundary edges belong to one quad, so its
    /// corner angle is the polygon's turn there, which is positive only at a polygon vertex
    /// (between vertices it is a straight angle). Corner slots only move to vertices.
    pub fn is_corner(&self, s: usize) -> bool {
        s % (self.t.len() / 4) == 0
    }

    /// Current boundary parameter of slot `s`.
    pub fn t(&self, s: usize) -> f64 {
        self.t[s]
    }

    /// The open interval of parameters slot `s` may take: between its neighbours, `min_gap`
    /// away from each. Empty (lo ≥ hi) when the neighbours are too close.
    pub fn range(&self, s: usize) -> (f64, f64) {
        let l = self.t.len();
        let m = self.ring.points.len() as f64;
        let prev = if s == 0 { self.t[l - 1] - m } else { self.t[s - 1] };
        let next = if s + 1 == l { self.t[0] + m } else { self.t[s + 1] };
        (prev + self.min_gap, next - self.min_gap)
    }

    /// The point of the ring at parameter t.
    pub fn at(&self, t: f64) -> Point2 {
        self.ring.at(t)
    }

    /// Integer parameters (ring vertices) strictly inside (lo, hi): where the polygon turns.
    pub fn vertices_in(&self, lo: f64, hi: f64) -> impl Iterator<Item = f64> {
        let first = lo.floor() as i64 + 1;
        let last = hi.ceil() as i64 - 1;
        (first..=last).map(|v| v as f64).filter(move |&v| v > lo && v < hi)
    }

    /// Moves slot `s` to parameter t (inside [`Slider::range`]) and its grid node with it.
    pub fn set(&mut self, s: usize, t: f64, points: &mut [Point2]) {
        self.t[s] = t;
        points[self.nodes[s]] = self.ring.at(t);
    }
}

/// The parameter t of the ring polygon with |ring.at(t) − q| ≤ tol nearest to `guess`
/// (measured around the ring), or `None` if q is off the polygon.
fn locate(ring: &BoundaryRing, q: Point2, guess: f64, tol: f64) -> Option<f64> {
    let m = ring.points.len();
    let mf = m as f64;
    let mut best: Option<(f64, f64)> = None; // (circular distance to the guess, t)
    for e in 0..m {
        let (a, b) = (ring.points[e], ring.points[(e + 1) % m]);
        let d = b - a;
        let l2 = d.norm_squared();
        let s = if l2 > 0.0 { ((q - a).dot(&d) / l2).clamp(0.0, 1.0) } else { 0.0 };
        if (a + d * s - q).norm() <= tol {
            let t = e as f64 + s;
            let c = (t - guess).rem_euclid(mf);
            let dist = c.min(mf - c);
            if best.is_none_or(|(bd, _)| dist < bd) {
                best = Some((dist, t));
            }
        }
    }
    best.map(|b| b.1)
}
