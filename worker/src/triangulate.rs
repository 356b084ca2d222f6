//! Stage `triangulate` [seed 1.4.2]. (Skeleton: being implemented.)

use crate::boundary::BoundaryRing;
use crate::geom::Point2;
pub use myomesh_proto::spec::Triangulation;

/// A vertex on the slice boundary and its boundary parameter t ∈ [0, n_ring): ring point k
/// has t = k, a vertex inserted at fraction α along the edge (k, k+1) has t = k + α.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoundaryVertex {
    pub vertex: u32,
    pub t: f64,
}

/// A triangulation of one slice.
#[derive(Debug, Clone, PartialEq)]
pub struct SliceTriangulation {
    /// Vertices: the ring's boundary points first (vertex k = boundary point k), then any
    /// vertices the method added (on the boundary or inside).
    pub points: Vec<Point2>,
    /// Triangles, counter-clockwise.
    pub triangles: Vec<[u32; 3]>,
    /// Every vertex that carries Dirichlet data, sorted by t.
    pub boundary: Vec<BoundaryVertex>,
    /// Number of ring boundary points (the first `n_ring` vertices).
    pub n_ring: usize,
}

/// Tunables of the triangulation methods.
#[derive(Debug, Clone, PartialEq)]
pub struct TriangulateParams {
    /// Minimum angle of the refined constrained Delaunay triangulation, degrees (seed 1.4.2: 20°).
    pub min_angle_deg: f64,
    /// Largest triangle area of the refinement = bounding-box area / this factor
    /// (the original's `maxAreaFactor`, C++ default 100).
    pub max_area_factor: f64,
    /// Budget of vertices the refinement may add; exceeding it is an error, not a silent stop.
    pub max_additional_vertices: usize,
}

impl Default for TriangulateParams {
    fn default() -> Self {
        TriangulateParams { min_angle_deg: 20.0, max_area_factor: 100.0, max_additional_vertices: 200_000 }
    }
}
