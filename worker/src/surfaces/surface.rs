//! Stage `surface` [seed 1.3.3]: an STL triangle soup becomes an indexed, welded surface with
//! a topology report; scaling, translation and z-cropping.
//!
//! Welding merges corners closer than a tolerance relative to the bounding-box diagonal, using
//! a spatial hash whose cell is the tolerance (so only the 27 neighbouring cells are searched).
//! It is deterministic: corners are visited in file order and the first corner of a cluster is
//! its representative. Triangles that lose a corner to welding are dropped and counted.
//!
//! Invariants of every [`Surface`] built here: indices are in range, no triangle repeats an
//! index, coordinates are finite, and every vertex is used by some triangle. Triangles keep the
//! STL's vertex order (right-hand rule gives the normal). Interior-triangle removal and hole
//! filling are not done here.

use crate::geom::{Point3, Vector3};
use std::collections::{BTreeMap, HashMap};
use std::fmt;

/// One triangle of a soup: three corners in file order, coordinates as read.
pub type SoupTriangle = [[f64; 3]; 3];

/// An indexed triangle surface. Triangles keep the STL's vertex order.
#[derive(Debug, Clone, PartialEq)]
pub struct Surface {
    pub vertices: Vec<Point3>,
    pub triangles: Vec<[u32; 3]>,
}

/// How the surface is prepared.
#[derive(Debug, Clone, PartialEq)]
pub struct SurfaceParams {
    /// Vertices closer than this fraction of the bounding-box diagonal are merged (≥ 0;
    /// 0 merges only bit-identical coordinates). The default 1e-9 merges float32 copies of
    /// the same vertex and nothing else: the shared biceps files have minimum edge lengths of
    /// 0.14 mm on a 370 mm diagonal (ref §7), eight orders of magnitude above it.
    pub weld_tolerance: f64,
    /// Uniform scale factor, applied first (finite, non-zero; e.g. 0.1 for mm → cm). A
    /// negative factor is a point reflection; the vertex order is then reversed so that
    /// normals keep their sense.
    pub scale: f64,
    /// Translation, applied after scaling, in output units.
    pub translate: Vector3,
}

impl Default for SurfaceParams {
    fn default() -> Self {
        SurfaceParams { weld_tolerance: 1e-9, scale: 1.0, translate: Vector3::zeros() }
    }
}

/// Edge-use statistics of a surface.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Topology {
    /// Vertices used by at least one triangle.
    pub vertices: usize,
    pub triangles: usize,
    pub edges: usize,
    /// Edges used by one triangle.
    pub boundary_edges: usize,
    /// Edges used by three or more triangles.
    pub nonmanifold_edges: usize,
    /// Every edge used exactly twice (and there is at least one triangle).
    pub closed: bool,
    /// Every edge used twice runs in opposite directions in its two triangles.
    pub consistently_oriented: bool,
    /// V − E + F (2 for a closed surface of genus 0).
    pub euler_characteristic: i64,
}

/// What welding did to the soup.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct WeldStats {
    /// Triangles in the soup.
    pub input_triangles: usize,
    /// Corners in the soup (3 per triangle).
    pub input_corners: usize,
    /// Distinct vertices after welding (before unused ones are removed).
    pub welded_vertices: usize,
    /// Triangles dropped because welding made two of their corners equal.
    pub dropped_degenerate: usize,
}

/// Why a triangle soup cannot become a surface.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SurfaceError {
    #[error("the STL contains no triangles")]
    Empty,
    #[error(
        "triangle {triangle} corner {corner} has a non-finite coordinate ({}, {}, {})",
        point[0], point[1], point[2]
    )]
    NonFinite { triangle: usize, corner: usize, point: [f64; 3] },
    #[error(
        "all {triangles} triangles are degenerate after welding with tolerance {tolerance} \
         (absolute); is the weld tolerance too large?"
    )]
    AllDegenerate { triangles: usize, tolerance: f64 },
    #[error("{triangles} triangles are too many: vertex indices are 32-bit")]
    TooLarge { triangles: usize },
    #[error("surface parameter {field} = {value} is invalid: {reason}")]
    InvalidParams { field: &'static str, value: f64, reason: &'static str },
}

/// Welds a triangle soup into an indexed surface, drops triangles made degenerate by welding,
/// then applies `p ↦ scale·p + translate`.
///
/// The absolute weld distance is `weld_tolerance × ‖bbox max − bbox min‖` of the input;
/// two corners merge if they are closer than it (distance `<`, so 0 merges exact copies).
pub fn from_triangles(
    triangles: &[SoupTriangle],
    params: &SurfaceParams,
) -> Result<Surface, SurfaceError> {
    weld_triangles(triangles, params).map(|(surface, _)| surface)
}

/// [`from_triangles`], also returning what welding did.
pub fn weld_triangles(
    triangles: &[SoupTriangle],
    params: &SurfaceParams,
) -> Result<(Surface, WeldStats), SurfaceError> {
    check_params(params)?;
    if triangles.is_empty() {
        return Err(SurfaceError::Empty);
    }
    if triangles.len() > (u32::MAX / 3) as usize {
        return Err(SurfaceError::TooLarge { triangles: triangles.len() });
    }
    for (t, tri) in triangles.iter().enumerate() {
        for (c, p) in tri.iter().enumerate() {
            if !p.iter().all(|x| x.is_finite()) {
                return Err(SurfaceError::NonFinite { triangle: t, corner: c, point: *p });
            }
        }
    }
    let corners: Vec<Point3> =
        triangles.iter().flatten().map(|p| Point3::new(p[0], p[1], p[2])).collect();
    let (lo, hi) = bbox_of(&corners);
    let tolerance = params.weld_tolerance * (hi - lo).norm();
    let (vertices, corner_index) = weld(&corners, tolerance);

    let mut kept = Vec::with_capacity(triangles.len());
    for c in corner_index.chunks_exact(3) {
        if c[0] != c[1] && c[1] != c[2] && c[0] != c[2] {
            kept.push([c[0], c[1], c[2]]);
        }
    }
    if kept.is_empty() {
        return Err(SurfaceError::AllDegenerate { triangles: triangles.len(), tolerance });
    }
    let stats = WeldStats {
        input_triangles: triangles.len(),
        input_corners: corners.len(),
        welded_vertices: vertices.len(),
        dropped_degenerate: triangles.len() - kept.len(),
    };
    let surface = compact(&vertices, kept).transformed(params.scale, params.translate);
    Ok((surface, stats))
}

fn check_params(params: &SurfaceParams) -> Result<(), SurfaceError> {
    let bad = |field, value, reason| Err(SurfaceError::InvalidParams { field, value, reason });
    let w = params.weld_tolerance;
    if !(w.is_finite() && w >= 0.0) {
        return bad("weld_tolerance", w, "must be finite and ≥ 0");
    }
    if !(params.scale.is_finite() && params.scale != 0.0) {
        return bad("scale", params.scale, "must be finite and non-zero");
    }
    for (k, field) in ["translate.x", "translate.y", "translate.z"].into_iter().enumerate() {
        if !params.translate[k].is_finite() {
            return bad(field, params.translate[k], "must be finite");
        }
    }
    Ok(())
}

/// Merges points closer than `tolerance`; returns the representatives (first seen) and, for
/// each input point, its representative's index. Among several representatives within
/// reach the one seen first wins, which keeps the result independent of hashing order.
fn weld(points: &[Point3], tolerance: f64) -> (Vec<Point3>, Vec<u32>) {
    let mut reps: Vec<Point3> = Vec::new();
    let mut index = Vec::with_capacity(points.len());
    if !(tolerance > 0.0 && tolerance.is_finite()) {
        // Exact welding: bit patterns, with −0 and +0 identified.
        let mut seen: HashMap<[u64; 3], u32> = HashMap::new();
        for p in points {
            let key = [p.x, p.y, p.z].map(|x| (x + 0.0).to_bits());
            let next = reps.len() as u32;
            let i = *seen.entry(key).or_insert(next);
            if i == next {
                reps.push(*p);
            }
            index.push(i);
        }
        return (reps, index);
    }
    let cell = |p: &Point3| [p.x, p.y, p.z].map(|x| (x / tolerance).floor() as i64);
    let mut grid: HashMap<[i64; 3], Vec<u32>> = HashMap::new();
    let tol2 = tolerance * tolerance;
    for p in points {
        let c = cell(p);
        let mut best: Option<u32> = None;
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    let key =
                        [c[0].saturating_add(dx), c[1].saturating_add(dy), c[2].saturating_add(dz)];
                    for &r in grid.get(&key).into_iter().flatten() {
                        if (reps[r as usize] - p).norm_squared() < tol2
                            && best.is_none_or(|b| r < b)
                        {
                            best = Some(r);
                        }
                    }
                }
            }
        }
        let i = best.unwrap_or_else(|| {
            let r = reps.len() as u32;
            reps.push(*p);
            grid.entry(c).or_default().push(r);
            r
        });
        index.push(i);
    }
    (reps, index)
}

/// A closed tube of `n` rings × `m` vertices: `vertices` holds the rings (ring k, vertex j at
/// k·m + j, counter-clockwise seen from +z, rings bottom to top) followed by the bottom and top
/// cap centres; the caps are fans to them. Triangles are outward-oriented.
pub fn closed_tube(vertices: Vec<Point3>, m: usize, n: usize) -> Surface {
    let (bottom, top) = ((m * n) as u32, (m * n + 1) as u32);
    let v = |k: usize, j: usize| (k * m + j % m) as u32;
    let mut triangles = Vec::with_capacity(2 * m * n);
    for j in 0..m {
        triangles.push([bottom, v(0, j + 1), v(0, j)]);
    }
    for k in 0..n - 1 {
        for j in 0..m {
            triangles.push([v(k, j), v(k, j + 1), v(k + 1, j + 1)]);
            triangles.push([v(k, j), v(k + 1, j + 1), v(k + 1, j)]);
        }
    }
    for j in 0..m {
        triangles.push([top, v(n - 1, j), v(n - 1, j + 1)]);
    }
    Surface { vertices, triangles }
}

/// Keeps only the vertices the triangles use (in their original order) and re-indexes.
pub(crate) fn compact(vertices: &[Point3], triangles: Vec<[u32; 3]>) -> Surface {
    let mut new_index = vec![u32::MAX; vertices.len()];
    for t in &triangles {
        for &v in t {
            new_index[v as usize] = 0;
        }
    }
    let mut kept = Vec::new();
    for (i, slot) in new_index.iter_mut().enumerate() {
        if *slot == 0 {
            *slot = kept.len() as u32;
            kept.push(vertices[i]);
        }
    }
    let triangles = triangles.into_iter().map(|t| t.map(|v| new_index[v as usize])).collect();
    Surface { vertices: kept, triangles }
}

/// Axis-aligned box of points; the origin twice for no points.
fn bbox_of(points: &[Point3]) -> (Point3, Point3) {
    let Some(first) = points.first() else {
        return (Point3::origin(), Point3::origin());
    };
    let (mut lo, mut hi) = (*first, *first);
    for p in points {
        lo = lo.inf(p);
        hi = hi.sup(p);
    }
    (lo, hi)
}

impl Surface {
    /// Edge-use statistics: each undirected edge is counted with the number of triangles
    /// using it; χ = V − E + F with V the vertices used by some triangle.
    pub fn topology(&self) -> Topology {
        let e = self.edge_stats();
        let two = e.histogram.get(&2).copied().unwrap_or(0);
        let boundary_edges = e.histogram.get(&1).copied().unwrap_or(0);
        let nonmanifold_edges = e.edges - two - boundary_edges;
        Topology {
            vertices: e.used_vertices,
            triangles: self.triangles.len(),
            edges: e.edges,
            boundary_edges,
            nonmanifold_edges,
            closed: !self.triangles.is_empty() && two == e.edges,
            consistently_oriented: e.misoriented == 0,
            euler_characteristic: e.used_vertices as i64 - e.edges as i64
                + self.triangles.len() as i64,
        }
    }

    /// Sorts the directed edges by their undirected key and counts runs; sorting instead of
    /// hashing keeps this cheap and obviously deterministic.
    fn edge_stats(&self) -> EdgeStats {
        let mut directed: Vec<(u32, u32, bool)> = Vec::with_capacity(3 * self.triangles.len());
        for t in &self.triangles {
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                directed.push((a.min(b), a.max(b), a < b));
            }
        }
        directed.sort_unstable();
        let mut stats = EdgeStats::default();
        let mut used = vec![false; self.vertices.len()];
        let mut i = 0;
        while i < directed.len() {
            let (a, b, _) = directed[i];
            let mut j = i;
            while j < directed.len() && directed[j].0 == a && directed[j].1 == b {
                j += 1;
            }
            let forward = directed[i..j].iter().filter(|e| e.2).count();
            *stats.histogram.entry(j - i).or_default() += 1;
            if j - i == 2 && forward != 1 {
                stats.misoriented += 1;
            }
            stats.edges += 1;
            for v in [a, b] {
                if let Some(u) = used.get_mut(v as usize) {
                    *u = true;
                }
            }
            i = j;
        }
        stats.used_vertices = used.iter().filter(|&&u| u).count();
        stats
    }

    /// Axis-aligned bounding box (min corner, max corner); the origin twice if empty.
    pub fn bbox(&self) -> (Point3, Point3) {
        bbox_of(&self.vertices)
    }

    /// Enclosed volume by the divergence theorem, V = Σ_T (a − o)·((b − o) × (c − o)) / 6,
    /// positive when the normals (right-hand rule of the vertex order) point outward.
    /// The reference point o is the bbox centre, for accuracy; on a closed surface the result
    /// does not depend on o, on an open one it does and means little.
    pub fn signed_volume(&self) -> f64 {
        let (lo, hi) = self.bbox();
        let o = Point3::from((lo.coords + hi.coords) * 0.5);
        let six_v: f64 = self
            .triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|v| self.vertices[v as usize] - o);
                a.dot(&b.cross(&c))
            })
            .sum();
        six_v / 6.0
    }

    /// (min z, max z) of the vertices.
    pub fn z_range(&self) -> (f64, f64) {
        let (lo, hi) = self.bbox();
        (lo.z, hi.z)
    }

    /// The triangles that overlap the slab `bottom ≤ z ≤ top` (a triangle is kept if its own
    /// z range meets the slab; nothing is clipped), re-indexed to the vertices they use.
    /// The result is empty if `bottom > top` or nothing overlaps.
    pub fn crop_z(&self, bottom: f64, top: f64) -> Surface {
        let kept: Vec<[u32; 3]> = self
            .triangles
            .iter()
            .filter(|t| {
                let z = t.map(|v| self.vertices[v as usize].z);
                let (zmin, zmax) = (z[0].min(z[1]).min(z[2]), z[0].max(z[1]).max(z[2]));
                zmax >= bottom && zmin <= top
            })
            .copied()
            .collect();
        compact(&self.vertices, kept)
    }

    /// The triangle soup, corners in triangle vertex order.
    pub fn to_triangles(&self) -> Vec<SoupTriangle> {
        self.triangles
            .iter()
            .map(|t| t.map(|v| self.vertices[v as usize]).map(|p| [p.x, p.y, p.z]))
            .collect()
    }

    /// The surface under `p ↦ scale·p + translate`. For `scale < 0` (a point reflection,
    /// which reverses orientation) each triangle's vertex order is reversed so outward
    /// normals stay outward. `scale` should be finite and non-zero; a zero scale collapses
    /// every triangle and [`Surface::sanity_check`] will not complain about it, so callers
    /// taking user input validate first (as [`from_triangles`] does).
    pub fn transformed(&self, scale: f64, translate: Vector3) -> Surface {
        let vertices = self.vertices.iter().map(|p| Point3::from(p.coords * scale + translate));
        let triangles =
            self.triangles.iter().map(|&[a, b, c]| if scale < 0.0 { [a, c, b] } else { [a, b, c] });
        Surface { vertices: vertices.collect(), triangles: triangles.collect() }
    }

    /// Checks the invariants: indices in range, no repeated index in a triangle, finite
    /// coordinates. Returns the first violation found.
    pub fn sanity_check(&self) -> Result<(), String> {
        let n = self.vertices.len();
        for (i, p) in self.vertices.iter().enumerate() {
            if !p.coords.iter().all(|x| x.is_finite()) {
                return Err(format!("vertex {i} has a non-finite coordinate {p:?}"));
            }
        }
        for (i, t) in self.triangles.iter().enumerate() {
            if let Some(v) = t.iter().find(|&&v| v as usize >= n) {
                return Err(format!("triangle {i} {t:?}: index {v} ≥ vertex count {n}"));
            }
            if t[0] == t[1] || t[1] == t[2] || t[0] == t[2] {
                return Err(format!("triangle {i} {t:?} repeats a vertex"));
            }
        }
        Ok(())
    }

    /// Topology, bounding box and volume in one value, with a human summary as `Display`.
    /// The weld statistics are unknown here; add them with [`SurfaceReport::with_weld`].
    pub fn report(&self) -> SurfaceReport {
        let e = self.edge_stats();
        SurfaceReport {
            topology: self.topology(),
            bbox: self.bbox(),
            volume: self.signed_volume(),
            edge_use_histogram: e.histogram,
            misoriented_edges: e.misoriented,
            weld: None,
        }
    }
}

#[derive(Debug, Default)]
struct EdgeStats {
    edges: usize,
    used_vertices: usize,
    /// Number of triangles using an edge → number of such edges.
    histogram: BTreeMap<usize, usize>,
    /// Edges used twice, both times in the same direction.
    misoriented: usize,
}

/// A surface's diagnosis: what the mesher needs to know before it starts.
#[derive(Debug, Clone, PartialEq)]
pub struct SurfaceReport {
    pub topology: Topology,
    /// (min corner, max corner), in surface units.
    pub bbox: (Point3, Point3),
    /// [`Surface::signed_volume`], surface units³ (meaningful only if closed).
    pub volume: f64,
    /// Number of triangles using an edge → number of such edges (`{2: 5760}` if closed).
    pub edge_use_histogram: BTreeMap<usize, usize>,
    /// Edges used by two triangles in the same direction (orientation flips).
    pub misoriented_edges: usize,
    /// What welding did, when the surface came from a soup.
    pub weld: Option<WeldStats>,
}

impl SurfaceReport {
    /// The report with the weld statistics of [`weld_triangles`] attached.
    pub fn with_weld(mut self, weld: WeldStats) -> Self {
        self.weld = Some(weld);
        self
    }
}

impl fmt::Display for SurfaceReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let t = &self.topology;
        let (lo, hi) = self.bbox;
        if t.closed && t.consistently_oriented {
            write!(f, "closed 2-manifold, consistently oriented")?;
        } else if t.closed {
            write!(f, "closed 2-manifold")?;
        } else {
            write!(f, "not a closed 2-manifold")?;
        }
        write!(
            f,
            ", {} triangles, {} vertices, {} edges, Euler characteristic {}",
            t.triangles, t.vertices, t.edges, t.euler_characteristic
        )?;
        write!(
            f,
            "; bbox ({:.3}, {:.3}, {:.3})–({:.3}, {:.3}, {:.3})",
            lo.x, lo.y, lo.z, hi.x, hi.y, hi.z
        )?;
        if t.closed {
            write!(f, "; enclosed volume {:.1} units³", self.volume)?;
            if self.volume < 0.0 && t.consistently_oriented {
                write!(f, " (negative: normals point inward; flip the vertex order)")?;
            }
        }
        if t.boundary_edges > 0 {
            write!(
                f,
                "; open: {} boundary edges (holes; close them before slicing, or crop the \
                 z range to avoid them)",
                t.boundary_edges
            )?;
        }
        if t.nonmanifold_edges > 0 {
            let uses: Vec<String> = self
                .edge_use_histogram
                .iter()
                .filter(|(k, _)| **k >= 3)
                .map(|(k, n)| format!("{n} ×{k}"))
                .collect();
            write!(
                f,
                "; non-manifold: {} edges used 3+ times ({}), typically interior faces between \
                 stacked layers; remove interior triangles (4-ray rule) and close the holes left",
                t.nonmanifold_edges,
                uses.join(", ")
            )?;
        }
        if self.misoriented_edges > 0 {
            write!(
                f,
                "; {} edges are used twice in the same direction: orient the triangles \
                 consistently",
                self.misoriented_edges
            )?;
        }
        if let Some(w) = &self.weld {
            write!(
                f,
                "; welding merged {} corners into {} vertices and dropped {} degenerate triangles",
                w.input_corners, w.welded_vertices, w.dropped_degenerate
            )?;
        }
        write!(f, ".")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Reads one of the shared real-data STL files (`../shared/data`, ref §7).
    fn read_shared_stl(name: &str) -> Vec<SoupTriangle> {
        let path = myomesh_proto::test_support::data_file(name);
        let mesh = myomesh_proto::stl::read_stl_file(&path, Default::default())
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        mesh.triangles
    }

    /// The unit cube [0,1]³, 12 triangles, outward.
    fn cube() -> Vec<SoupTriangle> {
        let v = |i: usize| [(i & 1) as f64, ((i >> 1) & 1) as f64, ((i >> 2) & 1) as f64];
        // Quads as corner index lists, counter-clockwise seen from outside.
        let quads = [
            [0, 2, 3, 1], // z = 0
            [4, 5, 7, 6], // z = 1
            [0, 1, 5, 4], // y = 0
            [2, 6, 7, 3], // y = 1
            [0, 4, 6, 2], // x = 0
            [1, 3, 7, 5], // x = 1
        ];
        quads
            .iter()
            .flat_map(|q| [[v(q[0]), v(q[1]), v(q[2])], [v(q[0]), v(q[2]), v(q[3])]])
            .collect()
    }

    fn build(tris: &[SoupTriangle]) -> Surface {
        let s = from_triangles(tris, &SurfaceParams::default()).unwrap();
        s.sanity_check().unwrap();
        s
    }

    #[test]
    fn biceps_full_is_a_closed_genus_0_surface() {
        let soup = read_shared_stl("biceps_full.stl");
        assert_eq!(soup.len(), 3840);
        let (s, weld) = weld_triangles(&soup, &SurfaceParams::default()).unwrap();
        s.sanity_check().unwrap();
        let t = s.topology();
        assert_eq!(
            t,
            Topology {
                vertices: 1922,
                triangles: 3840,
                edges: 5760,
                boundary_edges: 0,
                nonmanifold_edges: 0,
                closed: true,
                consistently_oriented: true,
                euler_characteristic: 2,
            }
        );
        assert_eq!(weld.dropped_degenerate, 0);
        let v = s.signed_volume();
        assert!((v / 320_360.0 - 1.0).abs() < 1e-3, "volume {v}");
        let (z0, z1) = s.z_range();
        assert!(z0.abs() < 1e-9 && (z1 - 344.064).abs() < 1e-3, "z range {z0}..{z1}");
        let text = s.report().with_weld(weld).to_string();
        assert!(text.starts_with("closed 2-manifold, consistently oriented, 3840 triangles"));
    }

    #[test]
    fn left_biceps_is_non_manifold() {
        let soup = read_shared_stl("left_biceps_brachii.stl");
        assert_eq!(soup.len(), 5952);
        let s = build(&soup);
        let r = s.report();
        let t = &r.topology;
        assert_eq!((t.vertices, t.triangles, t.edges), (2591, 5952, 8500));
        assert_eq!(r.edge_use_histogram, BTreeMap::from([(2, 7752), (3, 644), (4, 100), (5, 4)]));
        assert_eq!((t.boundary_edges, t.nonmanifold_edges), (0, 748));
        assert!(!t.closed);
        assert_eq!(t.euler_characteristic, 43);
        let text = r.to_string();
        assert!(text.contains("non-manifold: 748 edges used 3+ times (644 ×3, 100 ×4, 4 ×5)"));
    }

    #[test]
    fn unit_cube() {
        let s = build(&cube());
        let t = s.topology();
        assert_eq!((t.vertices, t.triangles, t.edges, t.euler_characteristic), (8, 12, 18, 2));
        assert!(t.closed && t.consistently_oriented);
        assert!((s.signed_volume() - 1.0).abs() < 1e-15);
        assert_eq!(s.bbox(), (Point3::origin(), Point3::new(1.0, 1.0, 1.0)));
        // Reversed vertex order: still closed and consistent, volume negative.
        let flipped: Vec<SoupTriangle> = cube().iter().map(|&[a, b, c]| [a, c, b]).collect();
        assert!((build(&flipped).signed_volume() + 1.0).abs() < 1e-15);
    }

    #[test]
    fn cube_with_a_hole_is_open() {
        let mut soup = cube();
        soup.remove(5);
        let s = build(&soup);
        let t = s.topology();
        assert_eq!((t.boundary_edges, t.nonmanifold_edges, t.edges), (3, 0, 18));
        assert!(!t.closed && t.consistently_oriented);
        assert_eq!(t.euler_characteristic, 1);
        assert!(s.report().to_string().contains("open: 3 boundary edges"));
    }

    #[test]
    fn flipped_triangle_breaks_orientation() {
        let mut soup = cube();
        soup[0].swap(1, 2);
        let r = build(&soup).report();
        assert!(r.topology.closed && !r.topology.consistently_oriented);
        assert_eq!(r.misoriented_edges, 3);
    }

    #[test]
    fn welding_merges_near_copies_and_drops_collapsed_triangles() {
        let mut soup = cube();
        // Jitter far below 1e-9 × √3 and a sliver that collapses onto an edge.
        soup[3][0][0] += 1e-12;
        soup.push([[0.0, 0.0, 0.0], [1e-12, 0.0, 0.0], [0.0, 1.0, 0.0]]);
        let (s, w) = weld_triangles(&soup, &SurfaceParams::default()).unwrap();
        assert_eq!((w.input_triangles, w.input_corners, w.welded_vertices), (13, 39, 8));
        assert_eq!(w.dropped_degenerate, 1);
        assert_eq!(s.topology().euler_characteristic, 2);
        // With tolerance 0 only bit-identical corners merge: the jittered corner stays apart.
        let exact = SurfaceParams { weld_tolerance: 0.0, ..SurfaceParams::default() };
        let (_, w0) = weld_triangles(&soup, &exact).unwrap();
        assert_eq!((w0.welded_vertices, w0.dropped_degenerate), (10, 0));
    }

    #[test]
    fn welding_is_order_deterministic() {
        let soup = cube();
        let a = build(&soup);
        let b = build(&soup);
        assert_eq!(a, b);
        // The first corner seen is the representative.
        assert_eq!(a.vertices[0], Point3::origin());
        assert_eq!(a.triangles[0], [0, 1, 2]);
    }

    #[test]
    fn bad_input_is_an_error() {
        let p = SurfaceParams::default();
        assert_eq!(from_triangles(&[], &p), Err(SurfaceError::Empty));
        let mut soup = cube();
        soup[4][2][1] = f64::NAN;
        assert!(matches!(
            from_triangles(&soup, &p),
            Err(SurfaceError::NonFinite { triangle: 4, corner: 2, .. })
        ));
        let flat = [[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]]];
        assert!(matches!(
            from_triangles(&flat, &p),
            Err(SurfaceError::AllDegenerate { triangles: 1, .. })
        ));
        for bad in [
            SurfaceParams { scale: 0.0, ..p.clone() },
            SurfaceParams { weld_tolerance: -1.0, ..p.clone() },
            SurfaceParams { translate: Vector3::new(0.0, f64::INFINITY, 0.0), ..p.clone() },
        ] {
            assert!(matches!(
                from_triangles(&cube(), &bad),
                Err(SurfaceError::InvalidParams { .. })
            ));
        }
    }

    #[test]
    fn scale_then_translate() {
        let params = SurfaceParams {
            scale: 10.0,
            translate: Vector3::new(1.0, 2.0, -3.0),
            ..SurfaceParams::default()
        };
        let s = from_triangles(&cube(), &params).unwrap();
        assert_eq!(s.bbox(), (Point3::new(1.0, 2.0, -3.0), Point3::new(11.0, 12.0, 7.0)));
        assert!((s.signed_volume() - 1000.0).abs() < 1e-9);
        // A point reflection keeps normals outward.
        let m = s.transformed(-0.5, Vector3::zeros());
        assert!((m.signed_volume() - 125.0).abs() < 1e-9);
        assert!(m.topology().closed && m.topology().consistently_oriented);
        assert_eq!(m.z_range(), (-3.5, 1.5));
    }

    #[test]
    fn crop_keeps_overlapping_triangles() {
        let s = build(&cube());
        // The slab 0.2 ≤ z ≤ 0.8 meets only the 8 side triangles, which use all 8 vertices.
        let side = s.crop_z(0.2, 0.8);
        side.sanity_check().unwrap();
        let t = side.topology();
        assert_eq!((t.triangles, t.vertices, t.boundary_edges), (8, 8, 8));
        // Touching the bottom plane keeps the bottom cap as well.
        assert_eq!(s.crop_z(-1.0, 0.0).triangles.len(), 10);
        assert_eq!(s.crop_z(2.0, 3.0), Surface { vertices: vec![], triangles: vec![] });
        assert_eq!(s.crop_z(-1.0, 2.0), s);
    }

    #[test]
    fn round_trip_through_triangles() {
        let s = build(&cube());
        assert_eq!(build(&s.to_triangles()), s);
    }

    #[test]
    fn biceps_crop_to_the_default_clip() {
        let s = build(&read_shared_stl("biceps_full.stl"));
        let c = s.crop_z(72.0, 220.0);
        c.sanity_check().unwrap();
        let t = c.topology();
        // A tube without caps: two boundary loops, χ = 0.
        assert!(t.boundary_edges > 0 && t.nonmanifold_edges == 0 && t.consistently_oriented);
        assert_eq!(t.euler_characteristic, 0);
        let (z0, z1) = c.z_range();
        assert!(z0 < 72.0 && z0 > 50.0 && z1 > 220.0 && z1 < 240.0, "{z0}..{z1}");
    }
}
