//! Stage `surface`: an STL triangle soup becomes an indexed, welded surface with a topology
//! report; scaling, translation and z-cropping. (Skeleton: being implemented.)

use crate::geom::{Point3, Vector3};

/// An indexed triangle surface. Triangles keep the STL's vertex order.
#[derive(Debug, Clone, PartialEq)]
pub struct Surface {
    pub vertices: Vec<Point3>,
    pub triangles: Vec<[u32; 3]>,
}

/// How the surface is prepared.
#[derive(Debug, Clone, PartialEq)]
pub struct SurfaceParams {
    /// Vertices closer than this fraction of the bounding-box diagonal are merged.
    pub weld_tolerance: f64,
    /// Uniform scale factor, applied first.
    pub scale: f64,
    /// Translation, applied after scaling.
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
    pub vertices: usize,
    pub triangles: usize,
    pub edges: usize,
    /// Edges used by one triangle.
    pub boundary_edges: usize,
    /// Edges used by three or more triangles.
    pub nonmanifold_edges: usize,
    /// Every edge used exactly twice.
    pub closed: bool,
    /// Every edge used twice runs in opposite directions in its two triangles.
    pub consistently_oriented: bool,
    /// V − E + F.
    pub euler_characteristic: i64,
}
