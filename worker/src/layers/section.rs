//! Cross-sections of a tendon: all loops of a plane slice, and the part of a slice on one
//! side of a split plane.
//!
//! [`crate::rings`] keeps one loop per slice ([`MultipleLoops`](myomesh_proto::spec::MultipleLoops)
//! `Error` or `Largest`); a two-headed tendon needs the loop of *one* head, which is neither.
//! [`all_loops`] returns every loop of a slice with the same exact topology as
//! [`crate::rings`] (a vertex on the plane counts as above it, on the surface's lowest plane as
//! below; cut points are keyed by the surface edge; two segments connect iff they share an
//! edge), and [`SplitPlane::side_of_slice`] keeps the part of the slice on the requested side
//! of the split plane: a loop entirely on that side as it is, a loop that straddles the plane
//! clipped by it (the cut is capped by the straight chord of the plane, so the tube stays
//! closed), loops on the other side dropped.

use super::LayerError;
use crate::geom::{Point2, Vector3, polygon_area};
use crate::prepare::Rotation;
use crate::rings::Ring;
use crate::surface::Surface;
use std::collections::HashMap;

/// Which side of a [`SplitPlane`] a tube lies on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side {
    /// x′ < x̂ in the rotated frame (the original's part "a", `-inf 12.23` in cm).
    Below,
    /// x′ > x̂ in the rotated frame (part "b").
    Above,
}

/// The plane that separates two heads, given as the original gives it (ref §4.4): rotate the
/// surface by `y_degrees` about the y axis through `center` (R = R_y(β), right-handed), then
/// split at x′ = `x`. In the input frame the plane is
///
/// f(p) = r₀ · (p − c) + c_x − x̂ = 0,
///
/// r₀ the first row of R; [`Side::Below`] is f < 0. It is not rotated back: every point is
/// classified in the input frame, so the meshes need no back-rotation.
#[derive(Debug, Clone, PartialEq)]
pub struct SplitPlane {
    /// Rotation centre c, surface units.
    pub center: [f64; 3],
    /// Rotation angle β about +y, degrees.
    pub y_degrees: f64,
    /// Split coordinate x̂ in the rotated frame, surface units.
    pub x: f64,
}

impl SplitPlane {
    /// The biceps' proximal split of the original (ref §4.4, cm × 10 → mm): β = −18° about
    /// (118.894, 183.692, 295.191) mm, x̂ = 122.3 mm.
    pub fn biceps_proximal() -> SplitPlane {
        SplitPlane {
            center: [118.894_202_2, 183.692_089_5, 295.191_357_8],
            y_degrees: -18.0,
            x: 122.3,
        }
    }

    /// (r₀, offset) with f(p) = r₀·p − offset; errors on non-finite input.
    fn linear(&self) -> Result<(Vector3, f64), LayerError> {
        let rot = Rotation::Euler { degrees: [0.0, self.y_degrees, 0.0], center: None };
        let m = rot
            .matrix()
            .filter(|_| self.center.iter().chain([&self.x]).all(|v| v.is_finite()))
            .ok_or(LayerError::InvalidParam {
                field: "split",
                value: self.y_degrees,
                allowed: "finite angle, centre and x",
            })?;
        let r0 = Vector3::new(m[0][0], m[0][1], m[0][2]);
        let c = Vector3::from(self.center);
        Ok((r0, r0.dot(&c) - c.x + self.x))
    }

    /// f restricted to the plane z = `z`: f(x, y) = a·x + b·y − d.
    pub fn line_at(&self, z: f64) -> Result<[f64; 3], LayerError> {
        let (r0, off) = self.linear()?;
        Ok([r0.x, r0.y, off - r0.z * z])
    }

    /// The part of the slice z on `side`: every loop of [`all_loops`] clipped by the plane,
    /// the largest non-empty piece kept. Also returns the areas of the other pieces.
    pub fn side_of_slice(
        &self,
        surface: &Surface,
        index: usize,
        z: f64,
        side: Side,
    ) -> Result<(Ring, Vec<f64>), LayerError> {
        let [a, b, d] = self.line_at(z)?;
        let sign = if side == Side::Below { 1.0 } else { -1.0 };
        // g ≤ 0 on the kept side.
        let g = |p: &Point2| sign * (a * p.x + b * p.y - d);
        let mut pieces = Vec::new();
        for l in all_loops(surface, index, z)? {
            let clipped = clip(&l, &g).map_err(|crossings| LayerError::ClipNotSimple {
                index,
                z,
                crossings,
            })?;
            if clipped.len() >= 3 && polygon_area(&clipped) > 0.0 {
                pieces.push(clipped);
            }
        }
        let mut areas: Vec<f64> = pieces.iter().map(|p| polygon_area(p)).collect();
        let best = (0..pieces.len())
            .max_by(|&p, &q| areas[p].total_cmp(&areas[q]))
            .ok_or(LayerError::EmptySide { index, z, side })?;
        let points = pieces.swap_remove(best);
        areas.swap_remove(best);
        Ok((Ring { index, z, points }, areas))
    }
}

/// Sutherland–Hodgman clip of a simple ccw polygon to g ≤ 0. A polygon whose boundary
/// crosses the line more than twice would come back with overlapping bridge edges, so that
/// is refused (`Err(crossings)`).
fn clip(poly: &[Point2], g: &dyn Fn(&Point2) -> f64) -> Result<Vec<Point2>, usize> {
    let n = poly.len();
    let v: Vec<f64> = poly.iter().map(g).collect();
    let crossings = (0..n).filter(|&e| (v[e] <= 0.0) != (v[(e + 1) % n] <= 0.0)).count();
    if crossings == 0 {
        return Ok(if v[0] <= 0.0 { poly.to_vec() } else { Vec::new() });
    }
    if crossings > 2 {
        return Err(crossings);
    }
    let mut out = Vec::with_capacity(n + 2);
    for e in 0..n {
        let f = (e + 1) % n;
        if v[e] <= 0.0 {
            out.push(poly[e]);
        }
        if (v[e] <= 0.0) != (v[f] <= 0.0) {
            let t = v[e] / (v[e] - v[f]);
            out.push(poly[e] + (poly[f] - poly[e]) * t);
        }
    }
    // A vertex on the line comes back as a crossing point too; keep each point once.
    out.dedup();
    while out.len() > 1 && out.first() == out.last() {
        out.pop();
    }
    Ok(out)
}

/// Every loop of the slice z, each counter-clockwise, in the order of their first surface
/// edge. Loops without area (the plane grazing a vertex or an edge) are dropped.
pub fn all_loops(surface: &Surface, index: usize, z: f64) -> Result<Vec<Vec<Point2>>, LayerError> {
    let (zmin, zmax) = surface.z_range();
    let at_bottom = z <= zmin;
    let above = |v: u32| {
        let vz = surface.vertices[v as usize].z;
        if at_bottom { vz > z } else { vz >= z }
    };
    let mut node_of: HashMap<(u32, u32), usize> = HashMap::new();
    let mut nodes: Vec<(u32, u32)> = Vec::new();
    let mut links: Vec<Vec<usize>> = Vec::new();
    for tri in &surface.triangles {
        let cut: Vec<(u32, u32)> = (0..3)
            .map(|e| (tri[e], tri[(e + 1) % 3]))
            .filter(|&(a, b)| above(a) != above(b))
            .map(|(a, b)| (a.min(b), a.max(b)))
            .collect();
        if cut.len() != 2 {
            continue;
        }
        let ids: Vec<usize> = cut
            .iter()
            .map(|key| {
                *node_of.entry(*key).or_insert_with(|| {
                    nodes.push(*key);
                    links.push(Vec::new());
                    nodes.len() - 1
                })
            })
            .collect();
        links[ids[0]].push(ids[1]);
        links[ids[1]].push(ids[0]);
    }
    if nodes.is_empty() {
        return Err(LayerError::NoSection { index, z, min: zmin, max: zmax });
    }
    if let Some(bad) = links.iter().position(|l| l.len() != 2) {
        let p = cut_point(surface, nodes[bad], z);
        return Err(LayerError::OpenSection { index, z, x: p.x, y: p.y, degree: links[bad].len() });
    }
    let mut visited = vec![false; nodes.len()];
    let mut loops = Vec::new();
    for start in 0..nodes.len() {
        if visited[start] {
            continue;
        }
        let (mut prev, mut cur) = (usize::MAX, start);
        let mut pts = Vec::new();
        while !visited[cur] {
            visited[cur] = true;
            pts.push(cut_point(surface, nodes[cur], z));
            let next = if links[cur][0] != prev { links[cur][0] } else { links[cur][1] };
            prev = cur;
            cur = next;
        }
        let area = polygon_area(&pts);
        if pts.len() >= 3 && area != 0.0 {
            if area < 0.0 {
                pts.reverse();
            }
            loops.push(pts);
        }
    }
    Ok(loops)
}

use crate::rings::cut_point;

#[cfg(test)]
mod tests {
    use super::*;

    fn square() -> Vec<Point2> {
        vec![Point2::new(0., 0.), Point2::new(2., 0.), Point2::new(2., 2.), Point2::new(0., 2.)]
    }

    #[test]
    fn clipping_a_square_keeps_the_left_half_and_caps_it() {
        let c = clip(&square(), &|p: &Point2| p.x - 1.0).unwrap();
        assert_eq!(c.len(), 4);
        assert!((polygon_area(&c) - 2.0).abs() < 1e-12);
        assert!(c.iter().all(|p| p.x <= 1.0));
    }

    #[test]
    fn clipping_through_a_vertex_does_not_repeat_it() {
        let c = clip(&square(), &|p: &Point2| p.x + p.y - 2.0).unwrap();
        assert_eq!(c.len(), 3, "{c:?}");
        assert!((polygon_area(&c) - 2.0).abs() < 1e-12);
    }

    #[test]
    fn a_polygon_crossing_four_times_is_refused() {
        // A U shape opening upwards, cut by y = 1.5 across both arms.
        let u = vec![
            Point2::new(0., 0.),
            Point2::new(3., 0.),
            Point2::new(3., 3.),
            Point2::new(2., 3.),
            Point2::new(2., 1.),
            Point2::new(1., 1.),
            Point2::new(1., 3.),
            Point2::new(0., 3.),
        ];
        assert_eq!(clip(&u, &|p: &Point2| 1.5 - p.y), Err(4));
    }

    #[test]
    fn the_split_plane_is_vertical_without_rotation() {
        let s = SplitPlane { center: [1.0, 2.0, 3.0], y_degrees: 0.0, x: 5.0 };
        let [a, b, d] = s.line_at(7.0).unwrap();
        assert!((a - 1.0).abs() < 1e-15 && b.abs() < 1e-15 && (d - 5.0).abs() < 1e-12);
    }
}
