//! Repairs of a subdomain mesh at levels ≥ 1 that cannot make it worse (reference
//! untangling.md): a slice's folded quads with the muscle surface's own nodes free, then the
//! hexahedra that shear between valid slices.
//!
//! Why the subdomain slices fold (measured on the biceps, ℓ = 2, z ∈ [72, 220]): in 11 of the
//! 12 corner subdomains some slices keep one folded quad after the slice untangling with the
//! border fixed — in all but one case the quad at the muscle corner, where the grid corner
//! between the two surface faces sits on a straight or concave stretch of the cross-section
//! (its two edges are boundary edges, so no interior node can open it), and once a quad next
//! to a reflex surface point of a thin subdomain at the muscle's top end. The nodes of the
//! surface faces, apart from the face ends shared with a lateral neighbour, belong to this
//! subdomain alone; the slice they lie in may be shared with the z-neighbour, but both ranks
//! mesh it from the same border and section, and every step here depends on that slice only,
//! so the shared slice stays identical. Those nodes move off the surface into the
//! cross-section where that opens a quad (at a straight muscle corner: its two surface
//! neighbours step inwards).

// `!(x > y)` is deliberate: unlike `x <= y` it also counts NaN (a degenerate element) as bad.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use super::border::{self, Border};
use crate::geom::{Point2, Point3, Vector3, point_in_polygon};
use crate::improve::{self, UntangleParams};
use crate::stack::HexMesh;

/// Grid nodes (index j·n + i) on the muscle surface that no lateral neighbour shares: every
/// face the node lies on is a surface face (face ends between a surface and an inner face are
/// shared with the neighbour and stay).
pub fn own_surface_nodes(b: &Border) -> Vec<bool> {
    let n = b.n;
    let mut own = vec![false; n * n];
    for k in 0..4 * (n - 1) {
        let (i, j) = border::ring_node(n, k);
        let faces = [i == 0, i == n - 1, j == 0, j == n - 1];
        let on_surface = faces.iter().zip(&b.surface).all(|(&on, &s)| !on || s);
        own[j * n + i] = on_surface;
    }
    own
}

/// Untangles the folded quads of one slice grid (n × n, index j·n + i) with the interior
/// nodes and the nodes of `own` free, the latter only to positions strictly inside the
/// cross-section `section`. Every move is accepted only where its patch gets fewer folded
/// quads or a larger smallest corner Jacobian ([`improve::untangle::untangle_free`]).
/// Returns the quads still folded.
pub fn unfold_slice(
    points: &mut [Point2],
    n: usize,
    own: &[bool],
    section: &[Point2],
    params: &UntangleParams,
) -> usize {
    // Nearly flat quads too (the untangler's trigger): a corner sine of 1e-16 passes as valid
    // but makes a degenerate hexahedron.
    if improve::measure::grid_state(points, n).1 >= params.trigger_sine {
        return 0;
    }
    let allow = |_: usize, x: Point2| point_in_polygon(x, section);
    let free = improve::untangle::FreeNodes { free: own, allow: &allow };
    improve::untangle::untangle_free(points, n, &free, params);
    improve::count_invalid(points, n)
}

/// Tunables of [`untangle_hexes`].
#[derive(Debug, Clone, PartialEq)]
pub struct HexRepairParams {
    /// Sweeps over the nodes around the bad hexahedra at most (each sweep moves every active
    /// node once; the neighbourhood grows by one node when a sweep changes nothing).
    pub max_sweeps: usize,
    /// Largest neighbourhood (Chebyshev radius in nodes) around a bad hexahedron.
    pub max_radius: usize,
    /// Hexahedra with a smallest scaled Jacobian below this need work (sin 1°, the slice
    /// untangler's trigger); only those ≤ 0 make the repair fail.
    pub trigger: f64,
    /// A node's search stops once its hexahedra reach this smallest scaled Jacobian (a margin
    /// like the slice untangler's target sin 3°).
    pub target: f64,
    /// Compass search: the first step relative to the node's mean edge length, and the
    /// number of halvings.
    pub first_step: f64,
    pub halvings: usize,
}

impl Default for HexRepairParams {
    fn default() -> Self {
        HexRepairParams {
            max_sweeps: 40,
            max_radius: 3,
            trigger: 0.017_452_406_437_283_51,
            target: 0.052_335_956_242_943_83,
            first_step: 0.5,
            halvings: 10,
        }
    }
}

/// Reference points ξ ∈ [0, 1]³ at which a hexahedron must have det J > 0: its 8 corners
/// (the corner scaled Jacobian of `quality`) and the 2³ Gauss points of each of its r³
/// trilinear sub-elements (the Laplace solver's test on the mesh refined r times, which is
/// the element's own trilinear map restricted to each sub-cube).
pub fn sample_points(r: usize) -> Vec<[f64; 3]> {
    let r = r.max(1);
    let g = [0.5 - 0.5 / 3f64.sqrt(), 0.5 + 0.5 / 3f64.sqrt()];
    let axis: Vec<f64> = (0..r).flat_map(|a| g.map(|t| (a as f64 + t) / r as f64)).collect();
    let mut out = Vec::with_capacity(8 + axis.len().pow(3));
    for c in 0..8 {
        out.push([(c & 1) as f64, ((c >> 1) & 1) as f64, (c >> 2) as f64]);
    }
    for &z in &axis {
        for &y in &axis {
            for &x in &axis {
                out.push([x, y, z]);
            }
        }
    }
    out
}

/// Smallest scaled Jacobian det J / (|J₁|·|J₂|·|J₃|) of hexahedron (i, j, k) over `samples`
/// (J = ∂x/∂ξ of the trilinear map; −1 where a column vanishes). ≤ 0: inverted.
pub fn hex_min_sj(mesh: &HexMesh, i: usize, j: usize, k: usize, samples: &[[f64; 3]]) -> f64 {
    let x: [Vector3; 8] =
        std::array::from_fn(|c| mesh.node(i + (c & 1), j + ((c >> 1) & 1), k + (c >> 2)).coords);
    let mut min = f64::INFINITY;
    for xi in samples {
        let mut jac = [Vector3::zeros(); 3];
        for (c, p) in x.iter().enumerate() {
            let ab = [c & 1, (c >> 1) & 1, c >> 2];
            let w = |d: usize| if ab[d] == 1 { xi[d] } else { 1.0 - xi[d] };
            let s = |d: usize| if ab[d] == 1 { 1.0 } else { -1.0 };
            jac[0] += p * (s(0) * w(1) * w(2));
            jac[1] += p * (w(0) * s(1) * w(2));
            jac[2] += p * (w(0) * w(1) * s(2));
        }
        let l = jac[0].norm() * jac[1].norm() * jac[2].norm();
        let sj = if l > 0.0 { jac[0].cross(&jac[1]).dot(&jac[2]) / l } else { -1.0 };
        min = min.min(sj);
    }
    min
}

/// Hexahedra (i, j, k) of `mesh` with a non-positive scaled Jacobian at one of `samples`.
pub fn bad_hexes(mesh: &HexMesh, samples: &[[f64; 3]]) -> Vec<(usize, usize, usize)> {
    hexes_below(mesh, samples, 0.0)
}

/// Hexahedra (i, j, k) whose scaled Jacobian at one of `samples` is not above `limit`.
fn hexes_below(mesh: &HexMesh, samples: &[[f64; 3]], limit: f64) -> Vec<(usize, usize, usize)> {
    let [ex, ey, ez] = mesh.elements();
    let mut bad = Vec::new();
    for k in 0..ez {
        for j in 0..ey {
            for i in 0..ex {
                if !(hex_min_sj(mesh, i, j, k, samples) > limit) {
                    bad.push((i, j, k));
                }
            }
        }
    }
    bad
}

/// (inverted hexahedra, smallest scaled Jacobian) of the up to 8 hexahedra around node
/// (i, j, k).
fn patch(mesh: &HexMesh, i: usize, j: usize, k: usize, samples: &[[f64; 3]]) -> (usize, f64) {
    let [ex, ey, ez] = mesh.elements();
    let span = |c: usize, e: usize| c.saturating_sub(1)..=c.min(e - 1);
    let (mut bad, mut min) = (0, f64::INFINITY);
    for kk in span(k, ez) {
        for jj in span(j, ey) {
            for ii in span(i, ex) {
                let s = hex_min_sj(mesh, ii, jj, kk, samples);
                bad += !(s > 0.0) as usize;
                min = min.min(s);
            }
        }
    }
    (bad, min)
}

/// Mean length of the in-slice edges at node (i, j, k).
fn edge_scale(mesh: &HexMesh, i: usize, j: usize, k: usize) -> f64 {
    let p = mesh.node(i, j, k);
    let mut nb = Vec::with_capacity(4);
    if i > 0 {
        nb.push(mesh.node(i - 1, j, k));
    }
    if i + 1 < mesh.nx {
        nb.push(mesh.node(i + 1, j, k));
    }
    if j > 0 {
        nb.push(mesh.node(i, j - 1, k));
    }
    if j + 1 < mesh.ny {
        nb.push(mesh.node(i, j + 1, k));
    }
    nb.iter().map(|q| (q - p).norm()).sum::<f64>() / nb.len().max(1) as f64
}

/// Repairs the hexahedra of `mesh` that are inverted or nearly flat (below `params.trigger`)
/// at one of the `samples` points (shear between valid slices, or a fold): the nodes around them for which `movable(i, j, k)` holds
/// move in their slice (z fixed) by a compass search on the hexahedra around the node — a
/// move is kept only if they get fewer inverted hexahedra, or as many and a larger smallest
/// scaled Jacobian, and `allow(i, j, k, x)` accepts the new position — until none needs work
/// or nothing moves. So the mesh never gets worse. Returns the sweeps made, or the inverted
/// hexahedra left.
pub fn untangle_hexes(
    mesh: &mut HexMesh,
    samples: &[[f64; 3]],
    movable: &dyn Fn(usize, usize, usize) -> bool,
    allow: &dyn Fn(usize, usize, usize, Point2) -> bool,
    params: &HexRepairParams,
) -> Result<usize, Vec<(usize, usize, usize)>> {
    let mut radius = 1;
    for sweep in 0..params.max_sweeps {
        let bad = hexes_below(mesh, samples, params.trigger);
        if bad.is_empty() {
            return Ok(sweep);
        }
        let mut active: Vec<(usize, usize, usize)> = bad
            .iter()
            .flat_map(|&(i, j, k)| {
                let lo = |c: usize| c.saturating_sub(radius - 1);
                let hi = |c: usize, n: usize| (c + radius).min(n - 1);
                let (is, js, ks) =
                    (lo(i)..=hi(i, mesh.nx), lo(j)..=hi(j, mesh.ny), lo(k)..=hi(k, mesh.nz));
                ks.flat_map(move |kk| {
                    let is = is.clone();
                    js.clone().flat_map(move |jj| is.clone().map(move |ii| (ii, jj, kk)))
                })
            })
            .filter(|&(i, j, k)| movable(i, j, k))
            .collect();
        active.sort_unstable_by_key(|&(i, j, k)| (k, j, i));
        active.dedup();
        let mut moved = false;
        for (i, j, k) in active {
            moved |= compass(mesh, i, j, k, samples, allow, params);
        }
        if !moved {
            if radius >= params.max_radius {
                break;
            }
            radius += 1;
        }
    }
    let bad = bad_hexes(mesh, samples);
    if bad.is_empty() { Ok(params.max_sweeps) } else { Err(bad) }
}

/// Compass search of node (i, j, k) in its slice (see [`untangle_hexes`]); whether it moved.
fn compass(
    mesh: &mut HexMesh,
    i: usize,
    j: usize,
    k: usize,
    samples: &[[f64; 3]],
    allow: &dyn Fn(usize, usize, usize, Point2) -> bool,
    params: &HexRepairParams,
) -> bool {
    let idx = mesh.index(i, j, k);
    let start = mesh.nodes[idx];
    let mut best = patch(mesh, i, j, k, samples);
    let done = |b: (usize, f64)| b.0 == 0 && b.1 >= params.target;
    if done(best) {
        return false;
    }
    let better = |b: (usize, f64), a: (usize, f64)| b.0 < a.0 || (b.0 == a.0 && b.1 > a.1 + 1e-12);
    let mut step = params.first_step * edge_scale(mesh, i, j, k);
    let dirs: [(f64, f64); 8] = std::array::from_fn(|d| {
        let a = d as f64 * std::f64::consts::FRAC_PI_4;
        (a.cos(), a.sin())
    });
    let mut halvings = 0;
    while halvings <= params.halvings && !done(best) {
        let here = mesh.nodes[idx];
        let mut found = None;
        for &(dx, dy) in &dirs {
            let q = Point3::new(here.x + step * dx, here.y + step * dy, here.z);
            if !allow(i, j, k, Point2::new(q.x, q.y)) {
                continue;
            }
            mesh.nodes[idx] = q;
            let s = patch(mesh, i, j, k, samples);
            if better(s, found.map_or(best, |f: (Point3, (usize, f64))| f.1)) {
                found = Some((q, s));
            }
        }
        match found {
            Some((q, s)) => {
                mesh.nodes[idx] = q;
                best = s;
            }
            None => {
                mesh.nodes[idx] = here;
                step *= 0.5;
                halvings += 1;
            }
        }
    }
    mesh.nodes[idx] != start
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square_border(n: usize, surface: [bool; 4]) -> Border {
        let ring = (0..4 * (n - 1))
            .map(|b| {
                let (i, j) = border::ring_node(n, b);
                Point2::new(i as f64, j as f64)
            })
            .collect();
        Border { n, z: vec![0.0], rings: vec![ring], surface }
    }

    #[test]
    fn own_surface_nodes_exclude_shared_face_ends() {
        let b = square_border(5, [true, false, true, false]);
        let own = own_surface_nodes(&b);
        let at = |i: usize, j: usize| own[j * 5 + i];
        assert!(at(0, 0), "the muscle corner");
        assert!(at(0, 2) && at(2, 0), "surface face nodes");
        assert!(!at(4, 0) && !at(0, 4), "face ends shared with a neighbour");
        assert!(!at(4, 2) && !at(2, 4), "inner faces");
        assert!(!at(2, 2), "interior nodes are not boundary nodes");
    }

    /// A muscle corner on a straight stretch of the surface folds its quad whatever the
    /// interior nodes do; its surface neighbours move into the section and open it.
    #[test]
    fn a_straight_muscle_corner_opens() {
        let n = 3;
        // Corner (0, 0) halfway along the straight bottom edge of the section.
        let mut p = vec![
            Point2::new(0.0, 0.0),
            Point2::new(1.0, 0.0),
            Point2::new(2.0, 0.0),
            Point2::new(-1.0, 0.0),
            Point2::new(0.5, 1.0),
            Point2::new(2.0, 1.0),
            Point2::new(-2.0, 0.0),
            Point2::new(0.0, 2.0),
            Point2::new(2.0, 2.0),
        ];
        let section = [
            Point2::new(-3.0, 0.0),
            Point2::new(3.0, 0.0),
            Point2::new(3.0, 3.0),
            Point2::new(-3.0, 3.0),
        ];
        let b = square_border(n, [true, false, true, false]);
        assert!(improve::count_invalid(&p, n) > 0);
        let left = unfold_slice(&mut p, n, &own_surface_nodes(&b), &section, &Default::default());
        assert_eq!(left, 0);
        assert!(p.iter().all(|&q| q.y >= 0.0), "nothing leaves the section");
        assert_eq!(p[2], Point2::new(2.0, 0.0), "the shared face end stays");
    }

    /// A node line that jumps sideways between two slices inverts the hexahedra around it;
    /// the repair moves the node back, the shared end slices and the boundary stay.
    #[test]
    fn a_sheared_node_line_is_repaired() {
        let (n, nz) = (3, 3);
        let mut nodes = Vec::new();
        for k in 0..nz {
            for j in 0..n {
                for i in 0..n {
                    nodes.push(Point3::new(i as f64, j as f64, 0.5 * k as f64));
                }
            }
        }
        let mut mesh = HexMesh { nx: n, ny: n, nz, nodes };
        let centre = mesh.index(1, 1, 1);
        mesh.nodes[centre].x += 1.4;
        let samples = sample_points(2);
        assert!(!bad_hexes(&mesh, &samples).is_empty());
        let before = mesh.clone();
        let movable = |i: usize, j: usize, k: usize| k == 1 && i == 1 && j == 1;
        let r =
            untangle_hexes(&mut mesh, &samples, &movable, &|_, _, _, _| true, &Default::default());
        assert!(r.is_ok(), "{r:?}");
        assert!(bad_hexes(&mesh, &samples).is_empty());
        for (q, (a, b)) in mesh.nodes.iter().zip(&before.nodes).enumerate() {
            if q != centre {
                assert_eq!(a, b);
            }
        }
        assert!((0..4).all(|h| hex_min_sj(&mesh, h % 2, h / 2, 0, &samples) > 0.0));
    }
}
