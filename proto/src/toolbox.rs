//! Reports of the fiber-file toolbox (`myomesh-worker examine`, `sample`, `sizes`), written
//! as JSON.

use serde::{Deserialize, Serialize};

/// One examined cross-section (z level) of a fiber file.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct LevelReport {
    /// `bottom`, `centre` or `top`.
    pub name: String,
    /// Point index along the fibers (0, n_points/2, n_points−1).
    pub index: usize,
    /// Mean z of the valid fibers' points at this index.
    pub z: f64,
    /// Quads with a corner turning against the grid's orientation (or degenerate).
    pub folded_quads: usize,
}

/// What `examine` finds in a fiber file (reference §1.7 `examine_bin_fibers.py`, quality by
/// reference §3.11b).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct ExamineReport {
    pub file: String,
    pub bytes: u64,
    /// The header's text field (trailing spaces removed).
    pub header_text: String,
    /// Whether the header is the "version 2" variant (nx, ny at bytes 44, 48).
    pub version2: bool,
    /// The ten i32 of the header (bytes 32..72).
    pub header_ints: Vec<i32>,
    pub nx: usize,
    pub ny: usize,
    pub n_points: usize,
    pub total_fibers: usize,
    pub valid_fibers: usize,
    pub invalid_fibers: usize,
    /// Bounding box of the valid fibers' points.
    pub bbox_min: [f64; 3],
    pub bbox_max: [f64; 3],
    /// Reference §3.11b: mean over levels of var(E)/mean(E)².
    pub length_variance: f64,
    /// Reference §3.11b: pooled variance of all quad corner angles [rad²].
    pub angle_variance: f64,
    pub mean_angle_deg: f64,
    pub min_angle_deg: f64,
    pub max_angle_deg: f64,
    /// Quads (over all levels) with a corner turning against the grid's orientation, or a
    /// degenerate corner.
    pub folded_quads: usize,
    /// Quads (over all levels) whose corners turn both ways (`fiber_angles.py`'s count).
    pub nonconvex_quads: usize,
    /// Quads examined (over all levels, both end corners valid).
    pub quads: usize,
    pub levels: Vec<LevelReport>,
    /// Pictures written (SVG and PNG).
    pub pictures: Vec<String>,
    /// Problems that did not stop the examination (e.g. a picture that could not be written).
    pub warnings: Vec<String>,
}

/// One row of Table 1.2 (`sizes`, reference §1.5).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct SizesRow {
    /// Maximum recursion level ℓ.
    pub level: usize,
    /// Fine fibers m between key fibers.
    pub fine: usize,
    /// Elements per subdomain in x and y (made even).
    pub elements_per_subdomain: usize,
    /// MPI ranks, 8^ℓ.
    pub ranks: usize,
    /// Fibers per direction with and without the boundary layer.
    pub fibers_with_boundary: usize,
    pub fibers_without_boundary: usize,
    pub points_per_fiber: usize,
    /// File sizes in bytes.
    pub bytes_with_boundary: u64,
    pub bytes_without_boundary: u64,
}

/// One subdomain of a partitioned sampled 3D mesh, as an OpenDiHu settings file takes it
/// (`meshes[...]` with `inputMeshIsGlobal = False`, reference §1.6).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct SubdomainMesh {
    /// Subdomain (rank) index, x fastest, then y, then z.
    pub rank: usize,
    /// Subdomain coordinates (cx, cy, cz).
    pub coordinates: [usize; 3],
    /// Elements of the linear mesh owned by this subdomain per direction.
    #[serde(rename = "nElements")]
    pub n_elements: [usize; 3],
    /// Elements of the quadratic mesh (half the linear ones), if requested.
    #[serde(rename = "nElementsQuadratic", skip_serializing_if = "Option::is_none")]
    pub n_elements_quadratic: Option<[usize; 3]>,
    /// Global fiber indices (x, y) and point indices (z) of the sampled nodes.
    pub indices: [Vec<usize>; 3],
    /// Node positions, x fastest, then y, then z.
    #[serde(rename = "nodePositions")]
    pub node_positions: Vec<[f64; 3]>,
}

/// The partitioned 3D meshes of `sample --subdomains`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct PartitionedMesh {
    pub file: String,
    pub subdomains: [usize; 3],
    pub strides: [usize; 3],
    pub quadratic: bool,
    pub distribute_nodes_equally: bool,
    pub meshes: Vec<SubdomainMesh>,
}

macro_rules! json {
    ($($t:ty),*) => {$(
        impl $t {
            /// Pretty JSON.
            pub fn to_json(&self) -> String {
                serde_json::to_string_pretty(self).expect("a report always serializes")
            }
        }
    )*};
}
json!(ExamineReport, SizesRow, PartitionedMesh);
