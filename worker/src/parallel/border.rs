//! Subdomain borders (reference §2.4 steps 01, 08, 12): per z level a closed counter-clockwise
//! ring of 4(n − 1) points from grid corner (0, 0) — face 1− (j = 0, i ascending), face 0+
//! (i = n − 1, j ascending), face 1+ (j = n − 1, i descending), face 0− (i = 0, j descending) —
//! the order of `quadrangulate::boundary_parameter`, so ring point b is grid boundary node b.

use crate::comm::{bytes_to_f64s, f64s_to_bytes};
use crate::geom::{Point2, Point3};

/// Faces in the order of [`Border::surface`]: 0− (i = 0), 0+ (i = n − 1), 1− (j = 0), 1+ (j = n − 1).
pub const FACES: [&str; 4] = ["0-", "0+", "1-", "1+"];

/// The border points of one subdomain.
#[derive(Debug, Clone, PartialEq)]
pub struct Border {
    /// Points per face (corners shared with the neighbouring faces).
    pub n: usize,
    /// Height of each level (every level is planar).
    pub z: Vec<f64>,
    /// Per level the 4(n − 1) ring points.
    pub rings: Vec<Vec<Point2>>,
    /// Whether face 0−, 0+, 1−, 1+ lies on the muscle surface.
    pub surface: [bool; 4],
}

/// Ring index of grid boundary node (i, j) of an n × n grid; `None` for interior nodes.
pub fn ring_index(n: usize, i: usize, j: usize) -> Option<usize> {
    let m = n - 1;
    if j == 0 {
        Some(i)
    } else if i == m {
        Some(m + j)
    } else if j == m {
        Some(2 * m + (m - i))
    } else if i == 0 {
        Some(3 * m + (m - j))
    } else {
        None
    }
}

/// The grid node of ring index b.
pub fn ring_node(n: usize, b: usize) -> (usize, usize) {
    let m = n - 1;
    match b / m {
        0 => (b, 0),
        1 => (m, b - m),
        2 => (m - (b - 2 * m), m),
        _ => (0, m - (b - 3 * m)),
    }
}

/// The face (index into [`FACES`]) of the ring segment from b to b + 1.
pub fn segment_face(n: usize, b: usize) -> usize {
    match b / (n - 1) {
        0 => 2,
        1 => 1,
        2 => 3,
        _ => 0,
    }
}

impl Border {
    /// Point of grid boundary node (i, j) at level k.
    pub fn node(&self, i: usize, j: usize, k: usize) -> Point3 {
        let b = ring_index(self.n, i, j).expect("a boundary node");
        let p = self.rings[k][b];
        Point3::new(p.x, p.y, self.z[k])
    }

    /// Point of boundary node (i, j) at the sample level s of the twice finer z sampling
    /// (2·levels − 1): level s/2, or the mean of levels s/2 and s/2 + 1 for odd s.
    pub fn node_at_sample(&self, i: usize, j: usize, s: usize) -> Point3 {
        let a = self.node(i, j, s / 2);
        if s % 2 == 0 {
            a
        } else {
            let b = self.node(i, j, s / 2 + 1);
            Point3::from((a.coords + b.coords) * 0.5)
        }
    }

    /// Step 01: the midpoint between consecutive ring points inserted (n → 2n − 1 per face);
    /// `project(face, z, p)` moves new points of surface faces onto the surface.
    pub fn refined(&self, project: &mut dyn FnMut(usize, f64, Point2) -> Point2) -> Border {
        self.refined_between(&mut |face, z, p, q| {
            project(face, z, Point2::from((p.coords + q.coords) * 0.5))
        })
    }

    /// [`Border::refined`] with the new surface points computed from both neighbours:
    /// `project(face, z, p, q)` for the point between ring points p and q of a surface face.
    pub fn refined_between(
        &self,
        project: &mut dyn FnMut(usize, f64, Point2, Point2) -> Point2,
    ) -> Border {
        let rings = self
            .rings
            .iter()
            .zip(&self.z)
            .map(|(ring, &z)| {
                let len = ring.len();
                let mut out = Vec::with_capacity(2 * len);
                for b in 0..len {
                    let (p, q) = (ring[b], ring[(b + 1) % len]);
                    out.push(p);
                    let face = segment_face(self.n, b);
                    out.push(if self.surface[face] {
                        project(face, z, p, q)
                    } else {
                        Point2::from((p.coords + q.coords) * 0.5)
                    });
                }
                out
            })
            .collect();
        Border { n: 2 * self.n - 1, z: self.z.clone(), rings, surface: self.surface }
    }

    /// Bytes for sending to another rank.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut v = vec![self.n as f64, self.z.len() as f64];
        v.extend(self.surface.iter().map(|&s| if s { 1.0 } else { 0.0 }));
        v.extend(&self.z);
        for r in &self.rings {
            v.extend(r.iter().flat_map(|p| [p.x, p.y]));
        }
        f64s_to_bytes(&v)
    }

    /// The inverse of [`Border::to_bytes`]; `None` for a malformed message.
    pub fn from_bytes(b: &[u8]) -> Option<Border> {
        let v = bytes_to_f64s(b);
        let (n, levels) = (*v.first()? as usize, *v.get(1)? as usize);
        let per = 4 * n.checked_sub(1)?;
        if n < 2 || v.len() != 6 + levels + levels * per * 2 {
            return None;
        }
        let surface = [v[2] == 1.0, v[3] == 1.0, v[4] == 1.0, v[5] == 1.0];
        let z = v[6..6 + levels].to_vec();
        let rings = (0..levels)
            .map(|k| {
                let o = 6 + levels + k * per * 2;
                (0..per).map(|q| Point2::new(v[o + 2 * q], v[o + 2 * q + 1])).collect()
            })
            .collect();
        Some(Border { n, z, rings, surface })
    }
}

/// Closest point to `p` on the closed polygon `poly`, and its arc-length position.
pub fn project_on_polygon(poly: &[Point2], p: Point2) -> (Point2, f64) {
    let mut best = (poly[0], 0.0, f64::INFINITY);
    let mut s = 0.0;
    for a in 0..poly.len() {
        let (u, v) = (poly[a], poly[(a + 1) % poly.len()]);
        let d = v - u;
        let len2 = d.norm_squared();
        let t = if len2 > 0.0 { ((p - u).dot(&d) / len2).clamp(0.0, 1.0) } else { 0.0 };
        let q = u + d * t;
        let dist = (q - p).norm_squared();
        if dist < best.2 {
            best = (q, s + t * len2.sqrt(), dist);
        }
        s += len2.sqrt();
    }
    (best.0, best.1)
}

/// The point of the closed polygon `poly` halfway in arc length between the points nearest
/// to `a` and to `b`, along the shorter of the two arcs between them.
pub fn arc_midpoint(poly: &[Point2], a: Point2, b: Point2) -> Point2 {
    let total = crate::geom::perimeter(poly);
    let (_, sa) = project_on_polygon(poly, a);
    let (_, sb) = project_on_polygon(poly, b);
    let ccw = (sb - sa).rem_euclid(total);
    let (start, end) = if ccw <= 0.5 * total { (a, b) } else { (b, a) };
    ring_section(poly, start, end, 3)[1]
}

/// `count` points equidistant in arc length along the closed counter-clockwise polygon from
/// the point nearest to `start` to the point nearest to `end`, counter-clockwise (the ring
/// section of reference §3.3, oriented like the subdomain ring).
pub fn ring_section(poly: &[Point2], start: Point2, end: Point2, count: usize) -> Vec<Point2> {
    let cum: Vec<f64> = std::iter::once(0.0)
        .chain(poly.iter().enumerate().scan(0.0, |s, (a, u)| {
            *s += (poly[(a + 1) % poly.len()] - u).norm();
            Some(*s)
        }))
        .collect();
    let total = cum[poly.len()];
    let (_, s0) = project_on_polygon(poly, start);
    let (_, mut s1) = project_on_polygon(poly, end);
    if s1 < s0 {
        s1 += total;
    }
    let at = |s: f64| {
        let s = s.rem_euclid(total);
        let a = cum.partition_point(|&c| c <= s).saturating_sub(1).min(poly.len() - 1);
        let len = cum[a + 1] - cum[a];
        let t = if len > 0.0 { (s - cum[a]) / len } else { 0.0 };
        poly[a] + (poly[(a + 1) % poly.len()] - poly[a]) * t
    };
    (0..count).map(|q| at(s0 + (s1 - s0) * q as f64 / (count - 1).max(1) as f64)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ring_indices_round_trip() {
        let n = 5;
        for b in 0..4 * (n - 1) {
            let (i, j) = ring_node(n, b);
            assert_eq!(ring_index(n, i, j), Some(b));
        }
        assert_eq!(ring_index(n, 2, 2), None);
        assert_eq!(segment_face(n, 0), 2);
        assert_eq!(segment_face(n, 4), 1);
        assert_eq!(segment_face(n, 8), 3);
        assert_eq!(segment_face(n, 15), 0);
    }

    #[test]
    fn refine_and_bytes() {
        let square: Vec<Point2> = (0..8)
            .map(|b| {
                let (i, j) = ring_node(3, b);
                Point2::new(i as f64, j as f64)
            })
            .collect();
        let b = Border {
            n: 3,
            z: vec![0.0, 1.0],
            rings: vec![square.clone(), square],
            surface: [true, false, true, false],
        };
        let r = b.refined(&mut |_, _, p| p);
        assert_eq!(r.n, 5);
        assert_eq!(r.rings[0].len(), 16);
        assert_eq!(r.node(1, 0, 0), Point3::new(0.5, 0.0, 0.0));
        assert_eq!(Border::from_bytes(&r.to_bytes()), Some(r));
    }

    #[test]
    fn ring_section_on_a_square() {
        let poly = [
            Point2::new(0.0, 0.0),
            Point2::new(2.0, 0.0),
            Point2::new(2.0, 2.0),
            Point2::new(0.0, 2.0),
        ];
        let s = ring_section(&poly, Point2::new(1.0, -0.5), Point2::new(2.5, 1.0), 3);
        assert!((s[0] - Point2::new(1.0, 0.0)).norm() < 1e-12);
        assert!((s[1] - Point2::new(2.0, 0.0)).norm() < 1e-12);
        assert!((s[2] - Point2::new(2.0, 1.0)).norm() < 1e-12);
    }
}
