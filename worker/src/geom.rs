//! Geometry vocabulary: the only module that names nalgebra. Points and vectors are f64.

pub type Point2 = nalgebra::Point2<f64>;
pub type Point3 = nalgebra::Point3<f64>;
pub type Vector2 = nalgebra::Vector2<f64>;
pub type Vector3 = nalgebra::Vector3<f64>;

/// z component of the cross product of two plane vectors, `a.x·b.y − a.y·b.x`.
#[inline]
pub fn cross2(a: Vector2, b: Vector2) -> f64 {
    a.x * b.y - a.y * b.x
}

/// Twice the signed area of triangle (a, b, c): positive iff counter-clockwise.
/// This is the seed's oriented area A₀₁₂ [1.5.2].
#[inline]
pub fn orient2d(a: Point2, b: Point2, c: Point2) -> f64 {
    cross2(b - a, c - a)
}

/// Signed area of a closed polygon (last point connects to the first); positive iff the
/// polygon runs counter-clockwise.
pub fn polygon_area(points: &[Point2]) -> f64 {
    let n = points.len();
    let mut a = 0.0;
    for i in 0..n {
        let p = points[i];
        let q = points[(i + 1) % n];
        a += p.x * q.y - q.x * p.y;
    }
    0.5 * a
}

/// Area centroid of a closed polygon; the vertex mean if the area vanishes.
pub fn polygon_centroid(points: &[Point2]) -> Point2 {
    let n = points.len();
    let (mut cx, mut cy, mut a) = (0.0, 0.0, 0.0);
    // Relative to the first point, for accuracy far from the origin.
    let o = points[0];
    for i in 0..n {
        let p = points[i] - o;
        let q = points[(i + 1) % n] - o;
        let w = p.x * q.y - q.x * p.y;
        a += w;
        cx += (p.x + q.x) * w;
        cy += (p.y + q.y) * w;
    }
    if a.abs() <= f64::EPSILON * perimeter(points).powi(2) {
        return vertex_mean(points);
    }
    Point2::new(o.x + cx / (3.0 * a), o.y + cy / (3.0 * a))
}

/// Mean of the points.
pub fn vertex_mean(points: &[Point2]) -> Point2 {
    let mut s = Vector2::zeros();
    for p in points {
        s += p.coords;
    }
    Point2::from(s / points.len() as f64)
}

/// Length of a closed polygon.
pub fn perimeter(points: &[Point2]) -> f64 {
    let n = points.len();
    (0..n).map(|i| (points[(i + 1) % n] - points[i]).norm()).sum()
}

/// Whether p lies inside the closed polygon (even-odd rule; boundary points either way).
pub fn point_in_polygon(p: Point2, poly: &[Point2]) -> bool {
    let mut inside = false;
    let n = poly.len();
    for e in 0..n {
        let (a, b) = (poly[e], poly[(e + 1) % n]);
        if (a.y > p.y) != (b.y > p.y) && p.x < a.x + (p.y - a.y) / (b.y - a.y) * (b.x - a.x) {
            inside = !inside;
        }
    }
    inside
}

/// Axis-aligned bounding box of plane points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aabb2 {
    pub min: Point2,
    pub max: Point2,
}

impl Aabb2 {
    /// The box of `points` (which must not be empty).
    pub fn of(points: &[Point2]) -> Aabb2 {
        let mut b = Aabb2 { min: points[0], max: points[0] };
        for p in points {
            b.min.x = b.min.x.min(p.x);
            b.min.y = b.min.y.min(p.y);
            b.max.x = b.max.x.max(p.x);
            b.max.y = b.max.y.max(p.y);
        }
        b
    }
    pub fn width(&self) -> f64 {
        self.max.x - self.min.x
    }
    pub fn height(&self) -> f64 {
        self.max.y - self.min.y
    }
    pub fn diagonal(&self) -> f64 {
        (self.max - self.min).norm()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn square_area_centroid_orientation() {
        let sq = [
            Point2::new(1.0, 1.0),
            Point2::new(3.0, 1.0),
            Point2::new(3.0, 3.0),
            Point2::new(1.0, 3.0),
        ];
        assert_eq!(polygon_area(&sq), 4.0);
        assert_eq!(polygon_centroid(&sq), Point2::new(2.0, 2.0));
        assert!(orient2d(sq[0], sq[1], sq[2]) > 0.0);
        assert_eq!(perimeter(&sq), 8.0);
    }
}
