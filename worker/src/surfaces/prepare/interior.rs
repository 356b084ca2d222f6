//! Interior-triangle removal by the four-ray rule [seed 1.3.3; ref §4.1]: a triangle is inside
//! the volume iff each of four rays from its centroid hits some other triangle. The original
//! (`remove_inside_triangles.py`) tests every ray against every triangle (O(n²), about an
//! hour for the biceps); here a [`Bvh`] answers "any hit" queries, which gives the same
//! answer because the rule only asks whether a hit exists.

use super::bvh::Bvh;
use crate::geom::{Point3, Vector3};
use crate::surface::Surface;

/// The original's ray directions (ref §4.1): d₁ = normalize(0, 1, 0.3), −d₁,
/// d₂ = normalize(1, 0, 0.3), −d₂ (the default).
pub const ORIGINAL_DIRECTIONS: [[f64; 3]; 4] =
    [[0.0, 1.0, 0.3], [0.0, -1.0, -0.3], [1.0, 0.0, 0.3], [-1.0, 0.0, -0.3]];

/// The directions the seed's text gives [seed 1.3.3]: (±1, ±1, 1/3) — four rays all pointing
/// upwards, with x and y radial and z along the muscle. The implementation used
/// [`ORIGINAL_DIRECTIONS`]; this alternative is kept for comparison. On
/// `left_biceps_brachii.stl` it flags 2159 triangles instead of the original's 2124.
pub const SEED_DIRECTIONS: [[f64; 3]; 4] = [
    [1.0, 1.0, 1.0 / 3.0],
    [1.0, -1.0, 1.0 / 3.0],
    [-1.0, 1.0, 1.0 / 3.0],
    [-1.0, -1.0, 1.0 / 3.0],
];

/// Tolerances and directions of the four-ray rule. The original's tolerances are absolute
/// on the cm mesh; here they are relative (to the bounding-box diagonal D or to the
/// triangle), so scaling the surface never changes the result.
#[derive(Debug, Clone, PartialEq)]
pub struct InteriorParams {
    /// Ray directions (need not be unit; each must be finite and non-zero). Default
    /// [`ORIGINAL_DIRECTIONS`].
    pub directions: [[f64; 3]; 4],
    /// A ray (unit direction d) counts as parallel to a triangle, and misses it, when
    /// |d·(e₁ × e₂)| ≤ `parallel_tolerance`·‖e₁ × e₂‖, i.e. when the cosine between d and
    /// the triangle normal is at most this. The original rejects |det| ≤ 1e-6 cm², which
    /// for the biceps' typical 2·area ≈ 0.35 cm² is a cosine of ≈ 3e-6; 1e-6 is the same
    /// order and scale-free.
    pub parallel_tolerance: f64,
    /// Hits at ray parameter t ≤ `min_distance`·D are ignored (they are the ray's own
    /// plane, e.g. a coplanar overlapping face). Default 2.7e-8 = the original's
    /// t > 1e-6 cm on the biceps' 36.9 cm diagonal.
    pub min_distance: f64,
    /// Triangles whose centroid lies within `same_centroid`·D of the ray origin are
    /// skipped — the triangle itself and exact duplicates of it, as the original skips
    /// centroids equal within 1e-13 cm. Default 1e-12: far above rounding of
    /// the centroid (≈ 1e-16·D), far below any edge length (≥ 4e-4·D on the biceps).
    pub same_centroid: f64,
}

impl Default for InteriorParams {
    fn default() -> Self {
        InteriorParams {
            directions: ORIGINAL_DIRECTIONS,
            parallel_tolerance: 1e-6,
            min_distance: 2.7e-8,
            same_centroid: 1e-12,
        }
    }
}

impl InteriorParams {
    /// The first invalid field: (name, value, reason).
    pub fn check(&self) -> Result<(), (&'static str, f64, &'static str)> {
        for d in &self.directions {
            let n = Vector3::from(*d).norm();
            if !(n.is_finite() && n > 0.0) {
                return Err(("interior.directions", n, "each direction must be finite, non-zero"));
            }
        }
        let fields = [
            ("interior.parallel_tolerance", self.parallel_tolerance),
            ("interior.min_distance", self.min_distance),
            ("interior.same_centroid", self.same_centroid),
        ];
        for (name, v) in fields {
            if !(v.is_finite() && v >= 0.0) {
                return Err((name, v, "must be finite and ≥ 0"));
            }
        }
        Ok(())
    }
}

/// For every triangle: true iff all four rays from its centroid c hit another triangle,
/// i.e. for each direction d there is a triangle T (centroid farther than `same_centroid`·D
/// from c) with a Möller–Trumbore hit c + t·d, t > `min_distance`·D, barycentrics
/// u ∈ [0, 1], v ≥ 0, u + v ≤ 1 (edges and corners count, as in the original).
pub fn interior_flags(surface: &Surface, params: &InteriorParams) -> Vec<bool> {
    let bvh = Bvh::new(surface);
    let (lo, hi) = surface.bbox();
    let diag = (hi - lo).norm();
    let t_min = params.min_distance * diag;
    let same2 = (params.same_centroid * diag).powi(2);
    let dirs = params.directions.map(|d| Vector3::from(d).normalize());
    let centroid = |t: usize| {
        let [a, b, c] = *bvh.triangle(t);
        Point3::from((a.coords + b.coords + c.coords) / 3.0)
    };
    let centroids: Vec<Point3> = (0..bvh.len()).map(centroid).collect();
    (0..bvh.len())
        .map(|i| {
            let o = centroids[i];
            dirs.iter().all(|&d| {
                bvh.any_hit(o, d, |t| {
                    (centroids[t] - o).norm_squared() > same2
                        && ray_hits(o, d, bvh.triangle(t), params.parallel_tolerance, t_min)
                })
            })
        })
        .collect()
}

/// Möller–Trumbore ray/triangle test (Möller & Trumbore 1997) with the original's inclusive
/// barycentric bounds; `d` is a unit vector.
#[inline]
pub fn ray_hits(o: Point3, d: Vector3, tri: &[Point3; 3], parallel_tol: f64, t_min: f64) -> bool {
    let [p0, p1, p2] = *tri;
    let (e1, e2) = (p1 - p0, p2 - p0);
    let h = d.cross(&e2);
    let det = e1.dot(&h);
    if det.abs() <= parallel_tol * e1.cross(&e2).norm() || det == 0.0 {
        return false;
    }
    let f = 1.0 / det;
    let s = o - p0;
    let u = f * s.dot(&h);
    if !(0.0..=1.0).contains(&u) {
        return false;
    }
    let q = s.cross(&e1);
    let v = f * d.dot(&q);
    if v < 0.0 || u + v > 1.0 {
        return false;
    }
    f * e2.dot(&q) > t_min
}

/// The flags that may really be removed: none if the surface is a closed 2-manifold (every
/// edge shared by exactly two triangles), else all of them. Interior faces of an element-mesh
/// export always meet the outer surface in non-manifold edges, so a closed 2-manifold has
/// nothing to remove; but in its deep folds the four rays from a real surface triangle can
/// all hit the surface (issue 9: the rule alone flagged 13 triangles of the closed
/// `biceps_full.stl`, and removing them opened it, χ = −9).
pub fn removable(surface: &Surface, flags: &[bool]) -> Vec<bool> {
    use std::collections::HashMap;
    let key = |a: u32, b: u32| if a < b { (a, b) } else { (b, a) };
    let mut edges: HashMap<(u32, u32), u32> = HashMap::new();
    for tri in &surface.triangles {
        for k in 0..3 {
            *edges.entry(key(tri[k], tri[(k + 1) % 3])).or_default() += 1;
        }
    }
    if edges.values().all(|&c| c == 2) {
        return vec![false; flags.len()];
    }
    flags.to_vec()
}

/// The triangles not flagged interior, vertices compacted (first-use order kept).
pub fn remove_flagged(surface: &Surface, flags: &[bool]) -> Surface {
    let kept: Vec<[u32; 3]> = surface
        .triangles
        .iter()
        .zip(flags)
        .filter(|(_, inside)| !**inside)
        .map(|(t, _)| *t)
        .collect();
    super::compact(&surface.vertices, kept)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ray_hits_inclusive_edges_and_min_distance() {
        let tri =
            [Point3::new(0.0, 0.0, 0.0), Point3::new(1.0, 0.0, 0.0), Point3::new(0.0, 1.0, 0.0)];
        let down = Vector3::new(0.0, 0.0, -1.0);
        assert!(ray_hits(Point3::new(0.25, 0.25, 1.0), down, &tri, 1e-6, 0.0));
        // On the hypotenuse u + v = 1 exactly: counts, as in the original.
        assert!(ray_hits(Point3::new(0.5, 0.5, 1.0), down, &tri, 1e-6, 0.0));
        assert!(!ray_hits(Point3::new(0.75, 0.75, 1.0), down, &tri, 1e-6, 0.0));
        assert!(!ray_hits(Point3::new(0.25, 0.25, 1.0), -down, &tri, 1e-6, 0.0));
        // The origin in the plane: t = 0 is not a hit.
        assert!(!ray_hits(Point3::new(0.25, 0.25, 0.0), down, &tri, 1e-6, 1e-9));
        // Parallel ray.
        assert!(!ray_hits(Point3::new(0.25, 0.25, 1.0), Vector3::x(), &tri, 1e-6, 0.0));
    }
}
