//! Hole closing: the boundary of an oriented surface (edges used by one triangle) is chained
//! into simple loops, and each small, nearly planar loop is filled by the triangulation of
//! least total area (dynamic programming over the loop polygon, O(n³), the classic
//! hole-filling weight of Barequet & Sharir / Liepa without the dihedral term).
//!
//! Orientation: a boundary edge a → b of its one triangle must appear as b → a in the patch,
//! so the loops are chained along the *reversed* boundary edges, and every patch triangle
//! (lᵢ, lₖ, lⱼ) with i < k < j keeps the loop's direction. The filled surface is therefore
//! consistently oriented wherever the input was.

use crate::geom::{Point3, Vector3};
use crate::surface::Surface;
use std::collections::{BTreeMap, BTreeSet};

/// Which holes are closed.
#[derive(Debug, Clone, PartialEq)]
pub struct HoleParams {
    /// Loops with more edges than this are left open (reported). Default 32: the biceps'
    /// holes have 3–6 edges (measured); a muscle's open ends would have ≈ 80.
    pub max_edges: usize,
    /// A loop is closed only if its vertices deviate from their least-squares plane by at
    /// most `planarity`·(loop perimeter). Default 0.1; measured on the biceps: the 3-edge
    /// holes are planar, the 6-edge hole deviates 0.034 mm on a 23.7 mm perimeter (0.0015).
    pub planarity: f64,
    /// If the result is closed and consistently oriented but encloses a negative volume
    /// (normals inward), reverse every triangle. Default true: `left_biceps_brachii.stl`'s
    /// hull is inward-oriented (its kept set encloses −320 360 mm³), while the later stages
    /// and `biceps_full.stl` use outward normals.
    pub orient_outward: bool,
}

impl Default for HoleParams {
    fn default() -> Self {
        HoleParams { max_edges: 32, planarity: 0.1, orient_outward: true }
    }
}

/// One boundary loop and what was done with it.
#[derive(Debug, Clone, PartialEq)]
pub struct Hole {
    /// Loop vertices in patch order (reversed boundary direction), indices of the surface.
    pub vertices: Vec<u32>,
    /// Number of edges (= vertices).
    pub edges: usize,
    /// Sum of edge lengths, surface units.
    pub perimeter: f64,
    /// Largest distance of a loop vertex from the loop's least-squares plane.
    pub max_plane_deviation: f64,
    /// Triangles added (edges − 2 when closed, 0 otherwise).
    pub triangles_added: usize,
    /// Why the loop was left open; `None` if it was closed.
    pub skipped: Option<SkipReason>,
}

/// Why a boundary loop was left open.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SkipReason {
    /// More edges than [`HoleParams::max_edges`].
    TooLarge,
    /// Deviation from the plane above [`HoleParams::planarity`]·perimeter.
    NotPlanar,
    /// Every triangulation would reuse an existing surface edge (making it non-manifold).
    NoValidTriangulation,
}

/// What hole closing found and did.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct HoleReport {
    /// Every boundary loop, in the order found (by smallest boundary edge).
    pub holes: Vec<Hole>,
    /// Boundary edges that could not be chained into a closed loop (a boundary path that
    /// ends, which happens only next to non-manifold or misoriented edges).
    pub open_chain_edges: usize,
    /// True if every triangle was reversed to make the closed result outward-oriented
    /// ([`HoleParams::orient_outward`]).
    pub reoriented: bool,
}

/// Closes the boundary loops of `surface` that `params` allows; returns the new surface
/// (the input's vertices, input triangles followed by the patches, all reversed if
/// [`HoleParams::orient_outward`] applies) and the report.
pub fn close_holes(surface: &Surface, params: &HoleParams) -> (Surface, HoleReport) {
    let (loops, open_chain_edges) = boundary_loops(surface);
    let existing = edge_set(surface);
    let mut triangles = surface.triangles.clone();
    let mut holes = Vec::with_capacity(loops.len());
    for lp in loops {
        let pts: Vec<Point3> = lp.iter().map(|&v| surface.vertices[v as usize]).collect();
        let perimeter = (0..pts.len()).map(|i| (pts[(i + 1) % pts.len()] - pts[i]).norm()).sum();
        let max_plane_deviation = plane_deviation(&pts);
        let mut hole = Hole {
            edges: lp.len(),
            vertices: lp,
            perimeter,
            max_plane_deviation,
            triangles_added: 0,
            skipped: None,
        };
        if hole.edges > params.max_edges {
            hole.skipped = Some(SkipReason::TooLarge);
        } else if max_plane_deviation > params.planarity * perimeter {
            hole.skipped = Some(SkipReason::NotPlanar);
        } else {
            match min_area_triangulation(&hole.vertices, &pts, &existing) {
                Some(patch) => {
                    hole.triangles_added = patch.len();
                    triangles.extend(patch);
                }
                None => hole.skipped = Some(SkipReason::NoValidTriangulation),
            }
        }
        holes.push(hole);
    }
    let mut out = Surface { vertices: surface.vertices.clone(), triangles };
    let mut reoriented = false;
    if params.orient_outward {
        let topo = out.topology();
        if topo.closed && topo.consistently_oriented && out.signed_volume() < 0.0 {
            for t in &mut out.triangles {
                t.swap(1, 2);
            }
            reoriented = true;
        }
    }
    (out, HoleReport { holes, open_chain_edges, reoriented })
}

/// Undirected edges (min, max) of the surface.
fn edge_set(surface: &Surface) -> BTreeSet<(u32, u32)> {
    let mut set = BTreeSet::new();
    for t in &surface.triangles {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            set.insert((a.min(b), a.max(b)));
        }
    }
    set
}

/// The reversed boundary edges chained into simple loops, plus the number of boundary edges
/// left in open chains. At a vertex where several loops touch, the outgoing edge with the
/// smallest end vertex is taken; whenever the walk returns to a vertex already on its path,
/// the cycle from there is cut off as a loop, so touching loops come out separately.
pub fn boundary_loops(surface: &Surface) -> (Vec<Vec<u32>>, usize) {
    let mut uses: BTreeMap<(u32, u32), (usize, (u32, u32))> = BTreeMap::new();
    for t in &surface.triangles {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            let e = uses.entry((a.min(b), a.max(b))).or_insert((0, (a, b)));
            e.0 += 1;
        }
    }
    // Outgoing reversed boundary edges per vertex, sorted (BTreeMap/BTreeSet: deterministic).
    let mut out: BTreeMap<u32, BTreeSet<u32>> = BTreeMap::new();
    for (count, (a, b)) in uses.values() {
        if *count == 1 {
            out.entry(*b).or_default().insert(*a);
        }
    }
    let mut loops = Vec::new();
    let mut open = 0;
    while let Some((&start, _)) = out.iter().find(|(_, s)| !s.is_empty()) {
        let mut path = vec![start];
        loop {
            let v = path[path.len() - 1];
            let Some(next) = out.get_mut(&v).and_then(|s| s.pop_first()) else {
                // Dead end: the rest of the path is an open chain.
                open += path.len() - 1;
                break;
            };
            if let Some(k) = path.iter().position(|&p| p == next) {
                loops.push(path.split_off(k));
                path.push(next);
                if path.len() == 1 && out.get(&next).is_none_or(|s| s.is_empty()) {
                    break;
                }
            } else {
                path.push(next);
            }
        }
    }
    (loops, open)
}

/// Largest distance of the points from their least-squares plane (through the mean, normal =
/// eigenvector of the smallest eigenvalue of the scatter matrix).
fn plane_deviation(pts: &[Point3]) -> f64 {
    let n = pts.len() as f64;
    let mean = pts.iter().fold(Vector3::zeros(), |s, p| s + p.coords) / n;
    let mut m = nalgebra::Matrix3::<f64>::zeros();
    for p in pts {
        let d = p.coords - mean;
        m += d * d.transpose();
    }
    let eig = nalgebra::SymmetricEigen::new(m);
    let k = eig.eigenvalues.imin();
    let normal: Vector3 = eig.eigenvectors.column(k).into_owned();
    pts.iter().map(|p| (p.coords - mean).dot(&normal).abs()).fold(0.0, f64::max)
}

/// The triangulation of the closed polygon `ids`/`pts` (n ≥ 3) with the least total area
/// whose diagonals are not edges of the surface already; `None` if there is none. The DP
/// table c[i][j] is the best cost of the sub-polygon i..j (Klincsek's recurrence);
/// ties go to the smallest k, so the result is deterministic.
fn min_area_triangulation(
    ids: &[u32],
    pts: &[Point3],
    existing: &BTreeSet<(u32, u32)>,
) -> Option<Vec<[u32; 3]>> {
    let n = ids.len();
    if n < 3 {
        return None;
    }
    let allowed = |i: usize, j: usize| {
        j == i + 1 || (i == 0 && j == n - 1) || {
            let (a, b) = (ids[i], ids[j]);
            !existing.contains(&(a.min(b), a.max(b)))
        }
    };
    let area =
        |i: usize, k: usize, j: usize| 0.5 * (pts[k] - pts[i]).cross(&(pts[j] - pts[i])).norm();
    let mut cost = vec![vec![0.0_f64; n]; n];
    let mut split = vec![vec![usize::MAX; n]; n];
    for len in 2..n {
        for i in 0..n - len {
            let j = i + len;
            cost[i][j] = f64::INFINITY;
            if !allowed(i, j) {
                continue;
            }
            for k in i + 1..j {
                let c = cost[i][k] + cost[k][j] + area(i, k, j);
                if c < cost[i][j] {
                    cost[i][j] = c;
                    split[i][j] = k;
                }
            }
        }
    }
    if !cost[0][n - 1].is_finite() {
        return None;
    }
    let mut tris = Vec::with_capacity(n - 2);
    let mut stack = vec![(0, n - 1)];
    while let Some((i, j)) = stack.pop() {
        if j < i + 2 {
            continue;
        }
        let k = split[i][j];
        tris.push([ids[i], ids[k], ids[j]]);
        stack.push((i, k));
        stack.push((k, j));
    }
    Some(tris)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The unit cube's 12 outward triangles on vertices i ↦ (i&1, i>>1&1, i>>2&1).
    fn cube() -> Surface {
        let vertices = (0..8)
            .map(|i| Point3::new((i & 1) as f64, ((i >> 1) & 1) as f64, ((i >> 2) & 1) as f64))
            .collect();
        let quads =
            [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]];
        let triangles =
            quads.iter().flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]).collect();
        Surface { vertices, triangles }
    }

    #[test]
    fn a_missing_face_is_closed_consistently() {
        let mut s = cube();
        s.triangles.drain(2..4); // the top face z = 1
        let (loops, open) = boundary_loops(&s);
        assert_eq!((loops.len(), loops[0].len(), open), (1, 4, 0));
        let (closed, report) = close_holes(&s, &HoleParams::default());
        let topo = closed.topology();
        assert!(topo.closed && topo.consistently_oriented, "{topo:?}");
        assert_eq!(topo.euler_characteristic, 2);
        assert_eq!(report.holes[0].triangles_added, 2);
        assert!((closed.signed_volume() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn two_holes_touching_at_a_vertex_come_out_separately() {
        let mut s = cube();
        // Remove one triangle of the top face and one of the x = 1 face; both use vertex 7? The
        // top face triangles are [4,5,7] and [4,7,6]; the x=1 ones [1,3,7] and [1,7,5].
        s.triangles.retain(|t| *t != [4, 7, 6] && *t != [1, 3, 7]);
        let (loops, open) = boundary_loops(&s);
        assert_eq!(open, 0);
        assert_eq!(loops.iter().map(Vec::len).collect::<Vec<_>>(), vec![3, 3]);
        let (closed, _) = close_holes(&s, &HoleParams::default());
        let topo = closed.topology();
        assert!(topo.closed && topo.consistently_oriented && topo.euler_characteristic == 2);
    }

    #[test]
    fn limits_leave_holes_open() {
        let mut s = cube();
        s.triangles.drain(2..4);
        let p = HoleParams { max_edges: 3, ..HoleParams::default() };
        let (out, report) = close_holes(&s, &p);
        assert_eq!(out.triangles.len(), 10);
        assert_eq!(report.holes[0].skipped, Some(SkipReason::TooLarge));
    }
}
