//! Distance between two surfaces: a sampled symmetric Hausdorff distance. Each triangle is
//! sampled on the barycentric lattice (i/k, j/k), i + j ≤ k, and each sample's distance to the
//! other surface is the exact point–triangle distance of its nearest triangle (via [`Bvh`]).

use super::bvh::Bvh;
use crate::geom::Point3;
use crate::surface::Surface;

/// Sampling density of [`hausdorff`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HausdorffParams {
    /// Lattice subdivisions k per triangle edge: (k + 1)(k + 2)/2 samples per triangle.
    /// Default 4 (15 samples; on the biceps the samples are ≈ 1.5 mm apart).
    pub subdivisions: usize,
}

impl Default for HausdorffParams {
    fn default() -> Self {
        HausdorffParams { subdivisions: 4 }
    }
}

/// Distances from the samples of one surface to the other.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct OneSided {
    pub max: f64,
    pub mean: f64,
    pub samples: usize,
}

/// The symmetric sampled Hausdorff distance h = max(h(A→B), h(B→A)) and both sides.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Hausdorff {
    pub distance: f64,
    pub a_to_b: OneSided,
    pub b_to_a: OneSided,
}

/// The sampled symmetric Hausdorff distance between `a` and `b` (0 sides for empty input).
pub fn hausdorff(a: &Surface, b: &Surface, params: &HausdorffParams) -> Hausdorff {
    let (ta, tb) = (Bvh::new(a), Bvh::new(b));
    let a_to_b = one_sided(&ta, &tb, params.subdivisions.max(1));
    let b_to_a = one_sided(&tb, &ta, params.subdivisions.max(1));
    Hausdorff { distance: a_to_b.max.max(b_to_a.max), a_to_b, b_to_a }
}

fn one_sided(from: &Bvh, to: &Bvh, k: usize) -> OneSided {
    let mut out = OneSided::default();
    let mut sum = 0.0;
    for t in 0..from.len() {
        let [p, q, r] = *from.triangle(t);
        for i in 0..=k {
            for j in 0..=k - i {
                let (u, v) = (i as f64 / k as f64, j as f64 / k as f64);
                let x = Point3::from(p.coords * (1.0 - u - v) + q.coords * u + r.coords * v);
                if let Some(n) = to.nearest(x) {
                    out.max = out.max.max(n.distance);
                    sum += n.distance;
                    out.samples += 1;
                }
            }
        }
    }
    if out.samples > 0 {
        out.mean = sum / out.samples as f64;
    }
    out
}
