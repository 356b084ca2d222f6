//! A compact bounding-volume hierarchy over the triangles of a [`Surface`]: median split on
//! the longest axis of the centroid box, nodes in one flat array in depth-first order (the
//! left child of node i is i + 1, the right child is stored), at most [`LEAF_SIZE`] triangles
//! per leaf. Two queries: "does this ray hit any triangle accepted by a predicate" (early
//! exit) and "nearest point on the surface".
//!
//! The build is deterministic: the split is a selection by (centroid coordinate, triangle
//! index), a total order, so equal centroids never depend on the sort's internals.

use crate::geom::{Point3, Vector3};
use crate::surface::Surface;
use std::cmp::Ordering;

/// At most this many triangles per leaf; 4 keeps leaves cache-friendly and the tree shallow.
pub const LEAF_SIZE: usize = 4;

/// One node: its box and either two children (`count == 0`, right child at `right`) or a
/// leaf's triangles `order[start .. start + count]`.
#[derive(Debug, Clone, Copy)]
struct Node {
    lo: [f64; 3],
    hi: [f64; 3],
    /// Leaf: first index into `order`; inner node: index of the right child.
    start_or_right: u32,
    /// Triangles in the leaf; 0 for inner nodes.
    count: u32,
}

/// The hierarchy: nodes, the triangle permutation the leaves point into, and the triangle
/// corners (copied, so queries touch one array).
#[derive(Debug, Clone)]
pub struct Bvh {
    nodes: Vec<Node>,
    order: Vec<u32>,
    corners: Vec<[Point3; 3]>,
}

/// The nearest point of a surface to a query point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Nearest {
    pub triangle: usize,
    pub point: Point3,
    pub distance: f64,
}

impl Bvh {
    /// Builds the tree over all triangles of `surface` (which must satisfy
    /// [`Surface::sanity_check`]; an empty surface gives an empty tree).
    pub fn new(surface: &Surface) -> Bvh {
        let corners: Vec<[Point3; 3]> =
            surface.triangles.iter().map(|t| t.map(|v| surface.vertices[v as usize])).collect();
        let centroids: Vec<[f64; 3]> = corners
            .iter()
            .map(|c| {
                let m = (c[0].coords + c[1].coords + c[2].coords) / 3.0;
                [m.x, m.y, m.z]
            })
            .collect();
        let mut order: Vec<u32> = (0..corners.len() as u32).collect();
        let mut nodes = Vec::with_capacity(2 * corners.len() / LEAF_SIZE + 1);
        if !corners.is_empty() {
            build(&corners, &centroids, &mut order, 0, &mut nodes);
        }
        Bvh { nodes, order, corners }
    }

    /// The three corners of triangle `t`.
    pub fn triangle(&self, t: usize) -> &[Point3; 3] {
        &self.corners[t]
    }

    /// Number of triangles.
    pub fn len(&self) -> usize {
        self.corners.len()
    }

    /// True if the tree holds no triangles.
    pub fn is_empty(&self) -> bool {
        self.corners.is_empty()
    }

    /// True if `hit(t)` holds for some triangle t whose box the ray `origin + s·dir`,
    /// `s ≥ 0`, passes through. `hit` does the exact test; it is called in a deterministic
    /// order and the search stops at the first `true`.
    pub fn any_hit(
        &self,
        origin: Point3,
        dir: Vector3,
        mut hit: impl FnMut(usize) -> bool,
    ) -> bool {
        if self.nodes.is_empty() {
            return false;
        }
        let inv = [1.0 / dir.x, 1.0 / dir.y, 1.0 / dir.z];
        let o = [origin.x, origin.y, origin.z];
        let mut stack: Vec<u32> = Vec::with_capacity(64);
        stack.push(0);
        while let Some(i) = stack.pop() {
            let node = &self.nodes[i as usize];
            if !ray_meets_box(o, inv, node) {
                continue;
            }
            if node.count > 0 {
                let s = node.start_or_right as usize;
                for &t in &self.order[s..s + node.count as usize] {
                    if hit(t as usize) {
                        return true;
                    }
                }
            } else {
                stack.push(node.start_or_right);
                stack.push(i + 1);
            }
        }
        false
    }

    /// The nearest point of the surface to `p` (`None` for an empty tree). Ties between
    /// triangles at the same distance go to the one visited first, deterministically.
    pub fn nearest(&self, p: Point3) -> Option<Nearest> {
        if self.nodes.is_empty() {
            return None;
        }
        let q = [p.x, p.y, p.z];
        let mut best = Nearest { triangle: usize::MAX, point: p, distance: f64::INFINITY };
        let mut best2 = f64::INFINITY;
        let mut stack: Vec<(u32, f64)> = vec![(0, box_distance2(q, &self.nodes[0]))];
        while let Some((i, d2)) = stack.pop() {
            if d2 >= best2 {
                continue;
            }
            let node = &self.nodes[i as usize];
            if node.count > 0 {
                let s = node.start_or_right as usize;
                for &t in &self.order[s..s + node.count as usize] {
                    let [a, b, c] = self.corners[t as usize];
                    let x = closest_point_on_triangle(p, a, b, c);
                    let e2 = (x - p).norm_squared();
                    if e2 < best2 {
                        best2 = e2;
                        best = Nearest { triangle: t as usize, point: x, distance: e2.sqrt() };
                    }
                }
            } else {
                let (l, r) = (i + 1, node.start_or_right);
                let dl = box_distance2(q, &self.nodes[l as usize]);
                let dr = box_distance2(q, &self.nodes[r as usize]);
                // Push the farther child first so the nearer one is searched first.
                if dl <= dr {
                    stack.push((r, dr));
                    stack.push((l, dl));
                } else {
                    stack.push((l, dl));
                    stack.push((r, dr));
                }
            }
        }
        Some(best)
    }
}

/// Builds the subtree over `order[..]` (whose first element sits at `offset` in the whole
/// permutation) and returns its node index.
fn build(
    corners: &[[Point3; 3]],
    centroids: &[[f64; 3]],
    order: &mut [u32],
    offset: usize,
    nodes: &mut Vec<Node>,
) -> u32 {
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    let (mut clo, mut chi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for &t in order.iter() {
        for p in &corners[t as usize] {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        let c = centroids[t as usize];
        for k in 0..3 {
            clo[k] = clo[k].min(c[k]);
            chi[k] = chi[k].max(c[k]);
        }
    }
    let index = nodes.len() as u32;
    nodes.push(Node { lo, hi, start_or_right: offset as u32, count: order.len() as u32 });
    if order.len() <= LEAF_SIZE {
        return index;
    }
    let axis = (0..3)
        .max_by(|&a, &b| (chi[a] - clo[a]).total_cmp(&(chi[b] - clo[b])).then(b.cmp(&a)))
        .unwrap_or(0);
    let mid = order.len() / 2;
    let key = |t: &u32| (centroids[*t as usize][axis], *t);
    order.select_nth_unstable_by(mid, |a, b| {
        let (ka, kb) = (key(a), key(b));
        ka.0.total_cmp(&kb.0).then(ka.1.cmp(&kb.1))
    });
    let (left, right) = order.split_at_mut(mid);
    build(corners, centroids, left, offset, nodes);
    let r = build(corners, centroids, right, offset + mid, nodes);
    nodes[index as usize].start_or_right = r;
    nodes[index as usize].count = 0;
    index
}

/// Slab test: does the ray `o + s·d`, s ≥ 0, meet the closed box? `inv` = 1/d per axis
/// (±∞ for a zero component, which the min/max formulation handles; a NaN from 0·∞ means
/// the origin lies on a slab plane parallel to the ray and is treated as inside).
#[inline]
fn ray_meets_box(o: [f64; 3], inv: [f64; 3], node: &Node) -> bool {
    let (mut t0, mut t1) = (0.0_f64, f64::INFINITY);
    for k in 0..3 {
        let a = (node.lo[k] - o[k]) * inv[k];
        let b = (node.hi[k] - o[k]) * inv[k];
        let (near, far) = if a <= b { (a, b) } else { (b, a) };
        // `max`/`min` ignore a NaN operand, which keeps the interval unchanged.
        t0 = t0.max(near);
        t1 = t1.min(far);
    }
    // A small relative slack keeps rays that graze a box face (a triangle lying in the
    // face) from being culled by rounding.
    t0 <= t1 * (1.0 + 1e-12) + 1e-300
}

/// Squared distance from q to the box (0 inside).
#[inline]
fn box_distance2(q: [f64; 3], node: &Node) -> f64 {
    (0..3)
        .map(|k| {
            let d = (node.lo[k] - q[k]).max(q[k] - node.hi[k]).max(0.0);
            d * d
        })
        .sum()
}

/// The point of triangle (a, b, c) nearest to p, by the Voronoi-region case analysis of
/// Ericson, *Real-Time Collision Detection* §5.1.5 (works for degenerate triangles too: the
/// region tests fall through to an edge or vertex).
pub fn closest_point_on_triangle(p: Point3, a: Point3, b: Point3, c: Point3) -> Point3 {
    let (ab, ac, ap) = (b - a, c - a, p - a);
    let (d1, d2) = (ab.dot(&ap), ac.dot(&ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return a;
    }
    let bp = p - b;
    let (d3, d4) = (ab.dot(&bp), ac.dot(&bp));
    if d3 >= 0.0 && d4 <= d3 {
        return b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return a + ab * (d1 / (d1 - d3));
    }
    let cp = p - c;
    let (d5, d6) = (ab.dot(&cp), ac.dot(&cp));
    if d6 >= 0.0 && d5 <= d6 {
        return c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return a + ac * (d2 / (d2 - d6));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)));
    }
    let denom = va + vb + vc;
    if denom.partial_cmp(&0.0) != Some(Ordering::Greater) {
        // Degenerate (collinear) triangle that slipped through the region tests: the
        // nearest of the three edges' points is the answer.
        return [(a, b), (b, c), (c, a)]
            .into_iter()
            .map(|(u, v)| closest_on_segment(p, u, v))
            .min_by(|x, y| (x - p).norm_squared().total_cmp(&(y - p).norm_squared()))
            .unwrap_or(a);
    }
    let (v, w) = (vb / denom, vc / denom);
    a + ab * v + ac * w
}

fn closest_on_segment(p: Point3, u: Point3, v: Point3) -> Point3 {
    let d = v - u;
    let l2 = d.norm_squared();
    if l2 <= 0.0 {
        return u;
    }
    u + d * ((p - u).dot(&d) / l2).clamp(0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid_surface(n: usize) -> Surface {
        // An n×n grid of unit squares in the plane z = 0, two triangles each.
        let mut vertices = Vec::new();
        for j in 0..=n {
            for i in 0..=n {
                vertices.push(Point3::new(i as f64, j as f64, 0.0));
            }
        }
        let id = |i: usize, j: usize| (j * (n + 1) + i) as u32;
        let mut triangles = Vec::new();
        for j in 0..n {
            for i in 0..n {
                triangles.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
                triangles.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
            }
        }
        Surface { vertices, triangles }
    }

    #[test]
    fn nearest_matches_brute_force() {
        let s = grid_surface(7);
        let bvh = Bvh::new(&s);
        for k in 0..50 {
            let x = (k as f64 * 0.37) % 9.0 - 1.0;
            let y = (k as f64 * 0.61) % 9.0 - 1.0;
            let p = Point3::new(x, y, (k as f64 * 0.13) % 2.0 - 1.0);
            let got = bvh.nearest(p).unwrap();
            let brute = (0..bvh.len())
                .map(|t| {
                    let [a, b, c] = *bvh.triangle(t);
                    (closest_point_on_triangle(p, a, b, c) - p).norm()
                })
                .fold(f64::INFINITY, f64::min);
            assert!((got.distance - brute).abs() < 1e-12, "{p:?}: {} vs {brute}", got.distance);
        }
    }

    #[test]
    fn any_hit_finds_the_plane_and_misses_beside_it() {
        let s = grid_surface(4);
        let bvh = Bvh::new(&s);
        let down = Vector3::new(0.1, 0.2, -1.0);
        assert!(bvh.any_hit(Point3::new(2.0, 2.0, 1.0), down, |_| true));
        assert!(!bvh.any_hit(Point3::new(2.0, 2.0, 1.0), -down, |_| true));
        assert!(!bvh.any_hit(Point3::new(9.0, 2.0, 1.0), down, |_| true));
        assert!(!Bvh::new(&Surface { vertices: vec![], triangles: vec![] }).any_hit(
            Point3::origin(),
            down,
            |_| true
        ));
    }
}
