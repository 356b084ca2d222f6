//! Stage `quality` [seed 1.4.8; reference §3.11]: how good a structured hex mesh is.
//!
//! Three families of numbers, each with the definition its source uses:
//!
//! * **Seed 1.4.8** `rel_length_std`: in every slice, the lengths of all quad edges (each
//!   edge once: (i,j)–(i+1,j) and (i,j)–(i,j+1)) are divided by their mean; the population
//!   standard deviation of these relative lengths is taken per slice and averaged over the
//!   slices. 0 for a uniform grid.
//! * **Reference §3.11b** (the original's `mesh_evaluate_quality.py`), computed on the slices
//!   as z levels so the numbers compare with the original's published ones:
//!   `length_variance` = mean over slices of var(E)/mean(E)², where E holds, for every node
//!   (i, j), the edge to (i+1, j) if i < nx−1, *else* the edge to (i, j+1) if j < ny−1
//!   (the script's quirk: y-edges only in the last column; kept so the numbers compare);
//!   `angle_variance` = population variance [rad²] of all angles arccos(â·b̂) between the
//!   neighbour vectors (+x,+y), (+y,−x), (−x,−y), (−y,+x) at every node where both exist,
//!   pooled over all slices (the cosine is clamped to [−1, 1]; a zero vector counts as
//!   perpendicular, as the script's normalisation-if-non-zero gives).
//! * **Standard hex measures**: the scaled Jacobian at each corner of a hexahedron is
//!   det(d_i, d_j, d_k)/(|d_i||d_j||d_k|), d the element's edges in +i, +j, +k direction
//!   through that corner (the trilinear map's Jacobian columns there); an element is
//!   inverted if a corner value is ≤ 0. Aspect ratio = longest / shortest of its 12 edges.

use crate::geom::{Point2, Point3, Vector3, orient2d};
use crate::stack::HexMesh;
use myomesh_proto::quality::{MeshQuality, SliceQuality};

/// Number of histogram bins of the scaled Jacobian over [−1, 1].
pub const HISTOGRAM_BINS: usize = 20;

/// Per-element measures, in linear element order.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ElementQuality {
    /// Smallest corner scaled Jacobian of each hexahedron.
    pub scaled_jacobian: Vec<f64>,
    /// Longest over shortest edge of each hexahedron.
    pub aspect_ratio: Vec<f64>,
}

/// Evaluates the mesh: the report numbers and the per-element fields.
pub fn evaluate(mesh: &HexMesh) -> (MeshQuality, ElementQuality) {
    let elements = element_quality(mesh);
    let mut q = MeshQuality::default();
    let mut angles = Vec::new();
    let mut lvar = 0.0;
    let mut rel = 0.0;
    for k in 0..mesh.nz {
        let s = mesh.slice(k);
        let r = rel_length_std(&s, mesh.nx, mesh.ny);
        let inv = inverted_quads(&s, mesh.nx, mesh.ny);
        q.slices.push(SliceQuality {
            index: k,
            z: mesh.node(0, 0, k).z,
            rel_length_std: r,
            inverted_quads: inv,
        });
        q.inverted_quads += inv;
        rel += r;
        lvar += script_length_variance(&s, mesh.nx, mesh.ny);
        script_angles(&s, mesh.nx, mesh.ny, &mut angles);
    }
    q.rel_length_std = rel / mesh.nz as f64;
    q.length_variance = lvar / mesh.nz as f64;
    let (mean, var) = mean_variance(&angles);
    q.angle_variance = var;
    q.mean_angle_deg = mean.to_degrees();
    let sj = &elements.scaled_jacobian;
    q.min_scaled_jacobian = sj.iter().copied().fold(f64::INFINITY, f64::min);
    q.mean_scaled_jacobian = mean_variance(sj).0;
    q.inverted_elements = sj.iter().filter(|&&v| v <= 0.0).count();
    q.scaled_jacobian_histogram = histogram(sj);
    q.max_aspect_ratio = elements.aspect_ratio.iter().copied().fold(0.0, f64::max);
    q.mean_aspect_ratio = mean_variance(&elements.aspect_ratio).0;
    (q, elements)
}

/// Population mean and variance; (NaN, NaN) for no values.
fn mean_variance(v: &[f64]) -> (f64, f64) {
    if v.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n;
    (mean, var)
}

/// Seed 1.4.8: standard deviation of the slice's quad edge lengths divided by their mean.
pub fn rel_length_std(s: &[Point2], nx: usize, ny: usize) -> f64 {
    let mut e = Vec::with_capacity(2 * nx * ny);
    for j in 0..ny {
        for i in 0..nx {
            let p = s[j * nx + i];
            if i + 1 < nx {
                e.push((s[j * nx + i + 1] - p).norm());
            }
            if j + 1 < ny {
                e.push((s[(j + 1) * nx + i] - p).norm());
            }
        }
    }
    let (mean, var) = mean_variance(&e);
    var.sqrt() / mean
}

/// Reference §3.11b: var(E)/mean(E)² with the script's edge list.
pub fn script_length_variance(s: &[Point2], nx: usize, ny: usize) -> f64 {
    let mut e = Vec::with_capacity(nx * ny);
    for j in 0..ny {
        for i in 0..nx {
            let p = s[j * nx + i];
            if i + 1 < nx {
                e.push((s[j * nx + i + 1] - p).norm());
            } else if j + 1 < ny {
                e.push((s[(j + 1) * nx + i] - p).norm());
            }
        }
    }
    let (mean, var) = mean_variance(&e);
    var / (mean * mean)
}

/// Reference §3.11b: the four neighbour-pair angles at every node, appended to `out`.
pub fn script_angles(s: &[Point2], nx: usize, ny: usize, out: &mut Vec<f64>) {
    let unit = |v: crate::geom::Vector2| {
        let n = v.norm();
        if n > 0.0 { v / n } else { v }
    };
    for j in 0..ny {
        for i in 0..nx {
            let p = s[j * nx + i];
            let px = (i + 1 < nx).then(|| unit(s[j * nx + i + 1] - p));
            let mx = (i > 0).then(|| unit(s[j * nx + i - 1] - p));
            let py = (j + 1 < ny).then(|| unit(s[(j + 1) * nx + i] - p));
            let my = (j > 0).then(|| unit(s[(j - 1) * nx + i] - p));
            for (a, b) in [(px, py), (py, mx), (mx, my), (my, px)] {
                if let (Some(a), Some(b)) = (a, b) {
                    out.push(a.dot(&b).clamp(-1.0, 1.0).acos());
                }
            }
        }
    }
}

/// Quads of the slice with a corner of non-positive orientation.
pub fn inverted_quads(s: &[Point2], nx: usize, ny: usize) -> usize {
    let mut bad = 0;
    for j in 0..ny - 1 {
        for i in 0..nx - 1 {
            let c =
                [s[j * nx + i], s[j * nx + i + 1], s[(j + 1) * nx + i + 1], s[(j + 1) * nx + i]];
            if (0..4).any(|k| orient2d(c[k], c[(k + 1) % 4], c[(k + 2) % 4]) <= 0.0) {
                bad += 1;
            }
        }
    }
    bad
}

/// Smallest corner scaled Jacobian and the aspect ratio of every linear hexahedron.
pub fn element_quality(mesh: &HexMesh) -> ElementQuality {
    let [ex, ey, ez] = mesh.elements();
    let mut out = ElementQuality {
        scaled_jacobian: Vec::with_capacity(ex * ey * ez),
        aspect_ratio: Vec::with_capacity(ex * ey * ez),
    };
    for k in 0..ez {
        for j in 0..ey {
            for i in 0..ex {
                let x = |a: usize, b: usize, c: usize| mesh.node(i + a, j + b, k + c);
                let (sj, ar) = hex_quality(&x);
                out.scaled_jacobian.push(sj);
                out.aspect_ratio.push(ar);
            }
        }
    }
    out
}

/// (min corner scaled Jacobian, aspect ratio) of the hexahedron with corners x(a, b, c).
fn hex_quality(x: &dyn Fn(usize, usize, usize) -> Point3) -> (f64, f64) {
    let mut min_sj = f64::INFINITY;
    let (mut lmin, mut lmax) = (f64::INFINITY, 0.0f64);
    for c in 0..8 {
        let (a, b, z) = (c & 1, (c >> 1) & 1, c >> 2);
        let di: Vector3 = x(1, b, z) - x(0, b, z);
        let dj: Vector3 = x(a, 1, z) - x(a, 0, z);
        let dk: Vector3 = x(a, b, 1) - x(a, b, 0);
        let (li, lj, lk) = (di.norm(), dj.norm(), dk.norm());
        let denom = li * lj * lk;
        let sj = if denom > 0.0 { di.cross(&dj).dot(&dk) / denom } else { 0.0 };
        min_sj = min_sj.min(sj);
        // Each edge is seen from both its ends; min/max are unaffected.
        for l in [li, lj, lk] {
            lmin = lmin.min(l);
            lmax = lmax.max(l);
        }
    }
    let ar = if lmin > 0.0 { lmax / lmin } else { f64::INFINITY };
    (min_sj, ar)
}

/// Counts of values per bin of width 0.1 over [−1, 1]; bin k = (−1 + 0.1k, −0.9 + 0.1k],
/// values ≤ −0.9 in bin 0.
fn histogram(values: &[f64]) -> Vec<usize> {
    let mut h = vec![0; HISTOGRAM_BINS];
    for &v in values {
        let b = ((v + 1.0) * 10.0).ceil() as isize - 1;
        h[b.clamp(0, HISTOGRAM_BINS as isize - 1) as usize] += 1;
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(n: usize, f: impl Fn(f64, f64) -> Point2) -> Vec<Point2> {
        (0..n * n).map(|q| f((q % n) as f64, (q / n) as f64)).collect()
    }

    fn mesh(n: usize, g: Vec<Point2>) -> HexMesh {
        HexMesh::from_slices(n, &[g.clone(), g], &[0.0, 1.0]).unwrap()
    }

    #[test]
    fn unit_cubes_are_perfect() {
        let (q, e) = evaluate(&mesh(4, grid(4, Point2::new)));
        assert!(q.rel_length_std.abs() < 1e-15);
        assert!(q.length_variance.abs() < 1e-15);
        assert!(q.angle_variance.abs() < 1e-15);
        assert!((q.mean_angle_deg - 90.0).abs() < 1e-12);
        assert_eq!(q.min_scaled_jacobian, 1.0);
        assert_eq!(q.inverted_elements, 0);
        assert_eq!(e.aspect_ratio, vec![1.0; 9]);
        assert_eq!(q.scaled_jacobian_histogram[19], 9);
    }

    #[test]
    fn a_sheared_grid_has_the_expected_numbers() {
        // Shear x += 0.5 y: horizontal edges 1, vertical edges √1.25; corner angles
        // arccos(±0.5/√1.25).
        let (q, _) = evaluate(&mesh(3, grid(3, |x, y| Point2::new(x + 0.5 * y, y))));
        let v = 1.25f64.sqrt();
        let e = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, v, v, v, v, v, v];
        let m = e.iter().sum::<f64>() / 12.0;
        let sd = (e.iter().map(|x| (x / m - 1.0).powi(2)).sum::<f64>() / 12.0).sqrt();
        assert!((q.rel_length_std - sd).abs() < 1e-12);
        assert!((q.min_scaled_jacobian - 1.0 / v).abs() < 1e-12);
    }

    #[test]
    fn a_folded_quad_is_inverted() {
        let mut g = grid(3, Point2::new);
        g[4] = Point2::new(2.5, 1.0); // centre node pushed past its right neighbour
        let (q, _) = evaluate(&mesh(3, g));
        assert!(q.inverted_quads >= 2);
        assert!(q.inverted_elements >= 2);
        assert!(q.min_scaled_jacobian < 0.0);
    }
}
