//! Stage `rings` [seed 1.4.1]: horizontal plane slices of the surface as closed,
//! counter-clockwise loops.
//!
//! Slicing is exact in its topology: a vertex lying exactly on the plane counts as above it
//! (symbolic perturbation of the plane downwards; on the surface's lowest plane upwards), so every triangle is cut by either none or
//! exactly two of its edges, horizontal triangles in the plane are never cut, and the cut
//! points are keyed by the surface edge they lie on. Chaining segments therefore needs no
//! distance tolerance: two segments connect iff they share a surface edge. On a closed
//! 2-manifold every cut edge belongs to exactly two triangles and the segments form closed
//! loops; anything else is reported with the slice index and z.

use crate::geom::{Point2, polygon_area};
use crate::surface::Surface;
use myomesh_proto::spec::MultipleLoops;
use std::collections::HashMap;

/// One closed cross-section loop: a simple polygon in the plane z = `z`, counter-clockwise
/// seen from +z, without a repeated closing point.
#[derive(Debug, Clone, PartialEq)]
pub struct Ring {
    /// Slice index (0 = bottom).
    pub index: usize,
    pub z: f64,
    pub points: Vec<Point2>,
}

impl Ring {
    /// Signed enclosed area (positive: the ring is counter-clockwise).
    pub fn area(&self) -> f64 {
        polygon_area(&self.points)
    }

    /// Length of the closed polygon.
    pub fn length(&self) -> f64 {
        crate::geom::perimeter(&self.points)
    }
}

/// Options of the slicing stage.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RingParams {
    /// What to do when a plane cuts the surface in several loops.
    pub multiple_loops: MultipleLoops,
}

/// Why a slice could not be made into a single ring.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SliceError {
    #[error(
        "slice {index} at z = {z}: the plane does not cut the surface (the surface spans \
         z ∈ [{surface_min}, {surface_max}]); choose a z-range inside it"
    )]
    NoLoop { index: usize, z: f64, surface_min: f64, surface_max: f64 },
    #[error(
        "slice {index} at z = {z}: the plane cuts the surface in {} loops (enclosed areas {}); \
         the muscle splits here (e.g. into two heads). Lower the top of the z-range below this \
         z, or keep the largest loop (mesh.multiple_loops = largest)",
        areas.len(), format_areas(areas)
    )]
    MultipleLoops { index: usize, z: f64, areas: Vec<f64> },
    #[error(
        "slice {index} at z = {z}: the cut does not close (an open chain of {points} points \
         ends at ({x}, {y})); the surface has a hole there. Close the surface first \
         (myomesh-worker surface --close-holes) or move the z-range"
    )]
    Open { index: usize, z: f64, points: usize, x: f64, y: f64 },
    #[error(
        "slice {index} at z = {z}: a surface edge near ({x}, {y}) is shared by more than two \
         triangles (non-manifold surface, e.g. interior triangles); remove them first \
         (myomesh-worker surface --remove-interior)"
    )]
    NonManifold { index: usize, z: f64, x: f64, y: f64 },
    #[error(
        "slice {index} at z = {z}: the loop has only {points} distinct points or no area; the \
         plane only grazes the surface. Move the z-range inside the muscle"
    )]
    Degenerate { index: usize, z: f64, points: usize },
}

fn format_areas(areas: &[f64]) -> String {
    areas.iter().map(|a| format!("{a:.4}")).collect::<Vec<_>>().join(", ")
}

/// The loops of one slice and what was dropped to keep one.
#[derive(Debug, Clone, PartialEq)]
pub struct SliceResult {
    pub ring: Ring,
    /// Areas of loops dropped under [`MultipleLoops::Largest`].
    pub dropped_areas: Vec<f64>,
}

/// `n` equidistant heights from `bottom` to `top`, both included [seed 1.4.1].
pub fn slice_heights(bottom: f64, top: f64, n: usize) -> Vec<f64> {
    if n == 1 {
        return vec![bottom];
    }
    (0..n)
        .map(|k| if k + 1 == n { top } else { bottom + (top - bottom) * k as f64 / (n - 1) as f64 })
        .collect()
}

/// Slices `surface` at every height of `zs`; ring k belongs to `zs[k]`.
pub fn slice(
    surface: &Surface,
    zs: &[f64],
    params: &RingParams,
) -> Result<Vec<SliceResult>, SliceError> {
    let index = ZIndex::new(surface);
    let mut out: Vec<SliceResult> = Vec::with_capacity(zs.len());
    for (k, &z) in zs.iter().enumerate() {
        let prev = out.last().map(|r| &r.ring);
        let r = slice_following(surface, &index, k, z, params, prev)?;
        out.push(r);
    }
    Ok(out)
}

/// Triangles sorted by their lowest z, to find the ones a plane can cut without a full scan.
#[derive(Debug)]
pub struct ZIndex {
    /// (min z, max z, triangle) sorted by min z.
    spans: Vec<(f64, f64, u32)>,
    max_span: f64,
    z_min: f64,
    z_max: f64,
}

impl ZIndex {
    pub fn new(surface: &Surface) -> ZIndex {
        let mut spans: Vec<(f64, f64, u32)> = surface
            .triangles
            .iter()
            .enumerate()
            .map(|(t, tri)| {
                let zs = tri.map(|v| surface.vertices[v as usize].z);
                (zs[0].min(zs[1]).min(zs[2]), zs[0].max(zs[1]).max(zs[2]), t as u32)
            })
            .collect();
        spans.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.2.cmp(&b.2)));
        let max_span = spans.iter().map(|s| s.1 - s.0).fold(0.0, f64::max);
        let z_min = spans.iter().map(|s| s.0).fold(f64::INFINITY, f64::min);
        let z_max = spans.iter().map(|s| s.1).fold(f64::NEG_INFINITY, f64::max);
        ZIndex { spans, max_span, z_min, z_max }
    }

    /// Triangles whose z-span contains `z`, in triangle order.
    fn candidates(&self, z: f64) -> Vec<u32> {
        // Every candidate has min z in [z − max_span, z].
        let lo = self.spans.partition_point(|s| s.0 < z - self.max_span);
        let hi = self.spans.partition_point(|s| s.0 <= z);
        let mut c: Vec<u32> = self.spans[lo..hi].iter().filter(|s| s.1 >= z).map(|s| s.2).collect();
        c.sort_unstable();
        c
    }
}

/// Slices the surface at one height.
pub fn slice_at(
    surface: &Surface,
    zindex: &ZIndex,
    index: usize,
    z: f64,
    params: &RingParams,
) -> Result<SliceResult, SliceError> {
    slice_following(surface, zindex, index, z, params, None)
}

/// [`slice_at`], continuing `prev` (the ring kept on the slice below): under
/// [`MultipleLoops::Largest`] the kept loop is the one that overlaps `prev` most (most of its
/// points inside), so one head is followed continuously; the largest only without `prev` or
/// when no loop overlaps it (issue 9: the largest loop switched between the biceps' heads
/// above z ≈ 287 and the hexahedra bridged the gap).
pub fn slice_following(
    surface: &Surface,
    zindex: &ZIndex,
    index: usize,
    z: f64,
    params: &RingParams,
    prev: Option<&Ring>,
) -> Result<SliceResult, SliceError> {
    // On-plane vertices count as above, except on the surface's lowest plane, where they
    // count as below: the plane then sits just above the bottom instead of just below it.
    let at_bottom = z <= zindex.z_min;
    let above = |v: u32| {
        let vz = surface.vertices[v as usize].z;
        if at_bottom { vz > z } else { vz >= z }
    };
    // Node = a cut surface edge (ordered vertex pair); links = triangles joining two nodes.
    let mut node_of: HashMap<(u32, u32), u32> = HashMap::new();
    let mut nodes: Vec<(u32, u32)> = Vec::new();
    let mut links: Vec<[u32; 2]> = Vec::new(); // per node: up to two neighbours
    let mut degree: Vec<u8> = Vec::new();
    for t in zindex.candidates(z) {
        let tri = surface.triangles[t as usize];
        let mut cut = [(0u32, 0u32); 2];
        let mut n_cut = 0;
        for e in 0..3 {
            let (a, b) = (tri[e], tri[(e + 1) % 3]);
            if above(a) != above(b) {
                if n_cut < 2 {
                    cut[n_cut] = (a.min(b), a.max(b));
                }
                n_cut += 1;
            }
        }
        if n_cut != 2 {
            continue; // 0 by construction; 2 is the only other possibility
        }
        let mut ids = [0u32; 2];
        for (s, key) in cut.iter().enumerate() {
            ids[s] = *node_of.entry(*key).or_insert_with(|| {
                nodes.push(*key);
                links.push([u32::MAX; 2]);
                degree.push(0);
                (nodes.len() - 1) as u32
            });
        }
        for (s, o) in [(0, 1), (1, 0)] {
            let id = ids[s] as usize;
            if degree[id] >= 2 {
                let p = cut_point(surface, nodes[id], z);
                return Err(SliceError::NonManifold { index, z, x: p.x, y: p.y });
            }
            links[id][degree[id] as usize] = ids[o];
            degree[id] += 1;
        }
    }
    if nodes.is_empty() {
        return Err(SliceError::NoLoop {
            index,
            z,
            surface_min: zindex.z_min,
            surface_max: zindex.z_max,
        });
    }
    let loops = chain_loops(surface, &nodes, &links, &degree, index, z)?;
    pick_loop(loops, index, z, params, prev)
}

/// The cut point of surface edge (a, b) with the plane z: exact at a vertex on the plane.
pub(crate) fn cut_point(surface: &Surface, (a, b): (u32, u32), z: f64) -> Point2 {
    let (pa, pb) = (surface.vertices[a as usize], surface.vertices[b as usize]);
    // Interpolate from the endpoint below towards the one above (at or above the plane).
    let (lo, hi) = if pa.z < z { (pa, pb) } else { (pb, pa) };
    if hi.z == z {
        return Point2::new(hi.x, hi.y);
    }
    let t = (z - lo.z) / (hi.z - lo.z);
    Point2::new(lo.x + t * (hi.x - lo.x), lo.y + t * (hi.y - lo.y))
}

fn chain_loops(
    surface: &Surface,
    nodes: &[(u32, u32)],
    links: &[[u32; 2]],
    degree: &[u8],
    index: usize,
    z: f64,
) -> Result<Vec<Vec<Point2>>, SliceError> {
    if let Some(open) = degree.iter().position(|&d| d < 2) {
        let mut points = 1;
        // Walk the open chain to report its length.
        let (mut prev, mut cur) = (u32::MAX, open as u32);
        loop {
            let next = links[cur as usize].into_iter().find(|&n| n != u32::MAX && n != prev);
            match next {
                Some(n) if points <= nodes.len() => {
                    prev = cur;
                    cur = n;
                    points += 1;
                }
                _ => break,
            }
        }
        let p = cut_point(surface, nodes[open], z);
        return Err(SliceError::Open { index, z, points, x: p.x, y: p.y });
    }
    let mut visited = vec![false; nodes.len()];
    let mut loops = Vec::new();
    for start in 0..nodes.len() {
        if visited[start] {
            continue;
        }
        let mut ring = Vec::new();
        let (mut prev, mut cur) = (u32::MAX, start as u32);
        while !visited[cur as usize] {
            visited[cur as usize] = true;
            let p = cut_point(surface, nodes[cur as usize], z);
            // Several cut edges meet at a vertex on the plane: keep the point once.
            if ring.last() != Some(&p) {
                ring.push(p);
            }
            let [a, b] = links[cur as usize];
            let next = if a != prev { a } else { b };
            prev = cur;
            cur = next;
        }
        while ring.len() > 1 && ring.first() == ring.last() {
            ring.pop();
        }
        loops.push(ring);
    }
    Ok(loops)
}

fn pick_loop(
    mut loops: Vec<Vec<Point2>>,
    index: usize,
    z: f64,
    params: &RingParams,
    prev: Option<&Ring>,
) -> Result<SliceResult, SliceError> {
    // Loops that enclose no area (a plane touching a vertex or an edge) are not cross-sections.
    loops.retain(|l| l.len() >= 3 && polygon_area(l) != 0.0);
    if loops.is_empty() {
        return Err(SliceError::Degenerate { index, z, points: 0 });
    }
    let mut areas: Vec<f64> = loops.iter().map(|l| polygon_area(l).abs()).collect();
    let largest = (0..loops.len()).max_by(|&a, &b| areas[a].total_cmp(&areas[b])).unwrap_or(0);
    let overlap = |l: &[Point2]| {
        prev.map_or(0, |r| {
            r.points.iter().filter(|&&q| crate::geom::point_in_polygon(q, l)).count()
        })
    };
    let scores: Vec<usize> = loops.iter().map(|l| overlap(l)).collect();
    let best = if loops.len() > 1 && scores.iter().any(|&c| c > 0) {
        (0..loops.len())
            .max_by(|&a, &b| scores[a].cmp(&scores[b]).then(areas[a].total_cmp(&areas[b])))
            .unwrap_or(largest)
    } else {
        largest
    };
    if loops.len() > 1 && params.multiple_loops == MultipleLoops::Error {
        areas.sort_by(|a, b| b.total_cmp(a));
        return Err(SliceError::MultipleLoops { index, z, areas });
    }
    let mut points = loops.swap_remove(best);
    let area = areas.swap_remove(best);
    if polygon_area(&points) < 0.0 {
        points.reverse();
    }
    if points.len() < 3 || area <= 0.0 {
        return Err(SliceError::Degenerate { index, z, points: points.len() });
    }
    Ok(SliceResult { ring: Ring { index, z, points }, dropped_areas: areas })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::Point3;

    /// An axis-aligned box [0,1]×[0,2]×[0,3] as 12 outward triangles.
    fn boxed() -> Surface {
        let v = |x: f64, y: f64, z: f64| Point3::new(x, 2.0 * y, 3.0 * z);
        let vertices = vec![
            v(0., 0., 0.),
            v(1., 0., 0.),
            v(1., 1., 0.),
            v(0., 1., 0.),
            v(0., 0., 1.),
            v(1., 0., 1.),
            v(1., 1., 1.),
            v(0., 1., 1.),
        ];
        let triangles = vec![
            [0, 2, 1],
            [0, 3, 2],
            [4, 5, 6],
            [4, 6, 7],
            [0, 1, 5],
            [0, 5, 4],
            [1, 2, 6],
            [1, 6, 5],
            [2, 3, 7],
            [2, 7, 6],
            [3, 0, 4],
            [3, 4, 7],
        ];
        Surface { vertices, triangles }
    }

    fn one(surface: &Surface, z: f64) -> Result<SliceResult, SliceError> {
        slice_at(surface, &ZIndex::new(surface), 0, z, &RingParams::default())
    }

    #[test]
    fn box_slice_is_its_rectangle_counter_clockwise() {
        let s = boxed();
        let r = one(&s, 1.3).unwrap().ring;
        assert!((r.area() - 2.0).abs() < 1e-12, "{}", r.area());
        assert!((r.length() - 6.0).abs() < 1e-12);
    }

    #[test]
    fn plane_through_vertices_and_horizontal_faces() {
        // z = 0 and z = 3 contain the horizontal caps; z = 0 also contains 4 vertices.
        let s = boxed();
        for z in [0.0, 3.0] {
            match one(&s, z) {
                Ok(r) => assert!((r.ring.area() - 2.0).abs() < 1e-12, "z={z}"),
                Err(e) => panic!("z={z}: {e}"),
            }
        }
        assert!(matches!(one(&s, 3.0001), Err(SliceError::NoLoop { .. })));
    }

    #[test]
    fn open_surface_is_reported() {
        let mut s = boxed();
        s.triangles.remove(4);
        let e = one(&s, 1.0).unwrap_err();
        assert!(matches!(e, SliceError::Open { .. }), "{e}");
        assert!(e.to_string().contains("hole"), "{e}");
    }

    #[test]
    fn two_boxes_give_two_loops() {
        let a = boxed();
        let mut s = a.clone();
        let off = s.vertices.len() as u32;
        s.vertices.extend(a.vertices.iter().map(|p| Point3::new(p.x + 5.0, p.y, p.z)));
        s.triangles.extend(a.triangles.iter().map(|t| t.map(|v| v + off)));
        let e = one(&s, 1.0).unwrap_err();
        assert!(
            matches!(e, SliceError::MultipleLoops { ref areas, .. } if areas.len() == 2),
            "{e}"
        );
        let params = RingParams { multiple_loops: MultipleLoops::Largest };
        let r = slice_at(&s, &ZIndex::new(&s), 0, 1.0, &params).unwrap();
        assert_eq!(r.dropped_areas.len(), 1);
    }

    #[test]
    fn heights_include_both_ends() {
        let z = slice_heights(40.0, 260.0, 43);
        assert_eq!(z.len(), 43);
        assert_eq!(z[0], 40.0);
        assert_eq!(z[42], 260.0);
        assert!((z[1] - 40.0 - 220.0 / 42.0).abs() < 1e-12);
    }
}
