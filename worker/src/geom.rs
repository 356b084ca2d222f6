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

/// A closed polygon prepared for many [`point_in_polygon`] queries: its edges bucketed by
/// the y-range they span, so a query tests only the edges of its bucket instead of all.
///
/// Exactly [`point_in_polygon`]'s answer: an edge changes the even-odd count at p only if it
/// straddles the line y = p.y (one end above, the other not), and every such edge is in p's
/// bucket — the bucket number ⌊(y − y₀)·B / (y₁ − y₀)⌋ is monotone in y, so a y between an
/// edge's end heights falls into a bucket between theirs. The straddling edges are tested
/// with the same expression, and the count's parity does not depend on their order.
#[derive(Debug, Clone)]
pub struct PolygonIndex<'a> {
    poly: &'a [Point2],
    y0: f64,
    scale: f64,
    /// Edge e runs from vertex e to vertex e + 1 (mod n).
    buckets: Vec<Vec<u32>>,
}

impl<'a> PolygonIndex<'a> {
    /// Indexes `poly` with about one bucket per two edges.
    pub fn new(poly: &'a [Point2]) -> PolygonIndex<'a> {
        let n = poly.len();
        let (mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY);
        for p in poly {
            y0 = y0.min(p.y);
            y1 = y1.max(p.y);
        }
        let count = (n / 2).max(1);
        let scale = if y1 > y0 { count as f64 / (y1 - y0) } else { 0.0 };
        let mut index = PolygonIndex { poly, y0, scale, buckets: vec![Vec::new(); count] };
        for e in 0..n {
            let (a, b) = (poly[e].y, poly[(e + 1) % n].y);
            let (lo, hi) = (index.bucket(a.min(b)), index.bucket(a.max(b)));
            for bucket in &mut index.buckets[lo..=hi] {
                bucket.push(e as u32);
            }
        }
        index
    }

    /// The bucket of height y (clamped to the polygon's range; NaN to the first).
    fn bucket(&self, y: f64) -> usize {
        let t = ((y - self.y0) * self.scale).floor();
        if t >= 1.0 { (t as usize).min(self.buckets.len() - 1) } else { 0 }
    }

    /// [`point_in_polygon`]`(p, poly)`.
    pub fn contains(&self, p: Point2) -> bool {
        let n = self.poly.len();
        if n == 0 {
            return false;
        }
        let mut inside = false;
        for &e in &self.buckets[self.bucket(p.y)] {
            let e = e as usize;
            let (a, b) = (self.poly[e], self.poly[if e + 1 == n { 0 } else { e + 1 }]);
            if (a.y > p.y) != (b.y > p.y) && p.x < a.x + (p.y - a.y) / (b.y - a.y) * (b.x - a.x) {
                inside = !inside;
            }
        }
        inside
    }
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

    /// The index answers as `point_in_polygon` does: on a wavy star-shaped polygon, at random
    /// points, at its vertices and at points level with them (where edges start and end).
    #[test]
    fn polygon_index_agrees_with_point_in_polygon() {
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut rand = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        for n in [3, 4, 17, 200] {
            let poly: Vec<Point2> = (0..n)
                .map(|k| {
                    let t = std::f64::consts::TAU * k as f64 / n as f64;
                    let r = 1.0 + 0.4 * (5.0 * t).sin() + 0.2 * rand();
                    Point2::new(r * t.cos(), r * t.sin())
                })
                .collect();
            let index = PolygonIndex::new(&poly);
            let mut queries: Vec<Point2> =
                (0..2000).map(|_| Point2::new(3.2 * rand() - 1.6, 3.2 * rand() - 1.6)).collect();
            for v in &poly {
                queries.push(*v);
                queries.push(Point2::new(v.x - 0.3, v.y));
                queries.push(Point2::new(0.0, v.y));
            }
            queries.push(Point2::new(0.0, f64::NAN));
            for q in queries {
                assert_eq!(index.contains(q), point_in_polygon(q, &poly), "{q:?} (n = {n})");
            }
        }
    }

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
