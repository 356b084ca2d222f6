//! Stage `boundary` [seed 1.4.1]: m equidistant points on every ring, start points aligned
//! from ring to ring. (Skeleton: being implemented.)

use crate::geom::Point2;

/// The boundary points of one slice: `points.len()` points equidistant in arc length along
/// the ring, counter-clockwise, `points[0]` the start point. Boundary point k has boundary
/// parameter t = k; a point at fraction α along the edge (k, k+1) has t = k + α.
#[derive(Debug, Clone, PartialEq)]
pub struct BoundaryRing {
    /// Slice index (0 = bottom).
    pub index: usize,
    /// Height of the slice plane.
    pub z: f64,
    pub points: Vec<Point2>,
}

impl BoundaryRing {
    /// The point on the boundary polygon at boundary parameter t (taken modulo the point
    /// count), by linear interpolation along the edge.
    pub fn at(&self, t: f64) -> Point2 {
        let n = self.points.len();
        let t = t.rem_euclid(n as f64);
        let k = (t.floor() as usize).min(n - 1);
        let a = t - k as f64;
        let p = self.points[k];
        if a == 0.0 {
            return p;
        }
        let q = self.points[(k + 1) % n];
        p + (q - p) * a
    }
}
