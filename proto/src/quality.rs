//! The quality report of a 3D mesh, written as `quality.json`.
//!
//! The definitions of the numbers are those of the seed [1.4.8] and of the original's
//! evaluation script (reference §3.11b); the worker's `quality` module computes them and
//! documents each formula.

use serde::{Deserialize, Serialize};

/// Quality of a structured hexahedral mesh built from horizontal slices.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct MeshQuality {
    /// Seed 1.4.8: per slice, the quad edge lengths normalised to mean 1; their (population)
    /// standard deviation; averaged over the slices.
    pub rel_length_std: f64,
    /// Reference §3.11b "variance element lengths": per slice var(E)/mean(E)² of the
    /// script's edge list, averaged over slices.
    pub length_variance: f64,
    /// Reference §3.11b "variance of element angles" (rad²): variance of all angles between
    /// neighbour pairs (+x,+y), (+y,−x), (−x,−y), (−y,+x) at every node, pooled over slices.
    pub angle_variance: f64,
    /// Mean of those angles, in degrees (90 for a perfect grid).
    pub mean_angle_deg: f64,
    /// Smallest scaled Jacobian over all corners of all hexahedra (1 for a cube, ≤ 0 inverted).
    pub min_scaled_jacobian: f64,
    /// Mean over hexahedra of each one's smallest corner scaled Jacobian.
    pub mean_scaled_jacobian: f64,
    /// Hexahedra with a corner scaled Jacobian ≤ 0.
    pub inverted_elements: usize,
    /// Slice quadrilaterals with a corner of non-positive orientation (not strictly convex).
    pub inverted_quads: usize,
    /// Largest ratio of longest to shortest edge of a hexahedron.
    pub max_aspect_ratio: f64,
    /// Mean of that ratio.
    pub mean_aspect_ratio: f64,
    /// Counts of hexahedra by smallest corner scaled Jacobian: bins of width 0.1 from
    /// (−∞, −0.9] … (0.9, 1.0]; 20 bins, bin k covers (−1 + 0.1k, −0.9 + 0.1k].
    pub scaled_jacobian_histogram: Vec<usize>,
    /// Per slice: index, z and its relative edge-length standard deviation.
    pub slices: Vec<SliceQuality>,
}

/// Quality figures of one slice.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct SliceQuality {
    pub index: usize,
    pub z: f64,
    pub rel_length_std: f64,
    pub inverted_quads: usize,
}

/// Everything `quality.json` holds for a `mesh3d` run.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct MeshReport {
    /// The headline numbers of [`MeshQuality`] are flattened to the top level so that scripts
    /// find `rel_length_std`, `min_scaled_jacobian`, … directly.
    #[serde(flatten)]
    pub quality: MeshQuality,
    /// Wall time of the whole run (surface read to files written), seconds.
    pub seconds: f64,
    /// Wall time per stage, seconds, in pipeline order.
    pub stage_seconds: Vec<(String, f64)>,
    /// Nodes per direction (x, y, z).
    pub nodes: [usize; 3],
    /// Linear hexahedra per direction.
    pub elements: [usize; 3],
    /// Grid nodes moved by the untangling step (0 without `improve`).
    pub untangled_nodes: usize,
    /// Smoothing moves rejected because they would have made a quad non-convex.
    pub rejected_smoothing_moves: usize,
    /// Grid points whose parameter position lay in no triangle image and were projected to
    /// the nearest one.
    pub projected_grid_points: usize,
    /// Tendon and fat-layer meshes built with the muscle (job spec `layers`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub layers: Vec<LayerMeshReport>,
    /// Free-form notes: what was repaired, dropped or clamped.
    pub warnings: Vec<String>,
}

impl MeshReport {
    /// The report as pretty JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("a report always serializes")
    }

    /// Parses a report (for tests and tools that read results back).
    pub fn from_json(text: &str) -> Result<MeshReport, serde_json::Error> {
        serde_json::from_str(text)
    }
}

/// What surface preparation did (`myomesh-worker surface`), written beside the output STL as
/// `<name>.json`: enough to map results back to the input's coordinates.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct SurfaceReport {
    pub input_triangles: usize,
    pub output_triangles: usize,
    pub removed_interior_triangles: usize,
    pub holes_closed: usize,
    pub triangles_added: usize,
    /// Every edge used exactly twice, consistently oriented.
    pub closed: bool,
    pub euler_characteristic: i64,
    pub volume: f64,
    /// The affine map from input to output coordinates: x' = linear·x + translation.
    pub linear: [[f64; 3]; 3],
    pub translation: [f64; 3],
    pub seconds: f64,
}

impl SurfaceReport {
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("a report always serializes")
    }
}

/// Quality of one fiber file (reference §3.11b over all its fibers).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct FiberFileQuality {
    pub file: String,
    pub total_fibers: usize,
    pub valid_fibers: usize,
    pub points_per_fiber: usize,
    pub length_variance: f64,
    pub angle_variance: f64,
    /// Quads of the cross-sections (over all levels) whose corners turn both ways.
    #[serde(default)]
    pub folded_quads: usize,
    /// Quads with a zero-length edge or exactly collinear corner edges (the original's
    /// script gives NaN angles there).
    #[serde(default)]
    pub degenerate_quads: usize,
    /// Smallest corner angle of any cross-section quad, degrees (by arccos, as the angle
    /// variance).
    #[serde(default)]
    pub min_corner_angle_deg: f64,
}

/// Everything `quality.json` holds for a `fibers` run. The top-level numbers describe the file
/// with the boundary layer; `no_boundary` the other.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct FiberReport {
    #[serde(flatten)]
    pub with_boundary: FiberFileQuality,
    pub no_boundary: FiberFileQuality,
    /// Smallest scaled Jacobian of the 3D mesh the fibers were traced in.
    pub min_scaled_jacobian: f64,
    pub inverted_elements: usize,
    /// Streamlines traced (interior key fibers).
    pub traced: usize,
    /// Streamlines that reached both end planes.
    pub reached_both_ends: usize,
    /// Completed from neighbouring streamlines after leaving the side shortly before an end.
    pub completed: usize,
    /// Interpolated from valid neighbours (repair mechanism #4).
    pub repaired: usize,
    /// Interior fiber points moved onto the surface's cross-section because they lay outside
    /// it (where the mesh's straight edges cut inside a concave surface).
    pub clamped_points: usize,
    /// Point-location fallbacks to a search over all elements.
    pub global_searches: usize,
    pub laplace_unknowns: usize,
    pub laplace_iterations: usize,
    pub laplace_residual: f64,
    pub seconds: f64,
    pub stage_seconds: Vec<(String, f64)>,
    pub warnings: Vec<String>,
    /// Parallel algorithm (Alg. 3): the MPI ranks that worked on the job.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ranks: Option<usize>,
    /// Parallel algorithm: one entry per recursion level.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub levels: Vec<ParallelLevelReport>,
    /// Parallel algorithm: what evening out the fiber spacing did (absent when switched off).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub even_spacing: Option<EvenSpacingReport>,
}

/// The parallel algorithm's even spacing of the interior fibers in `quality.json`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct EvenSpacingReport {
    /// Interior fibers re-chosen, and the largest offset of one in grid spacings (< 0.5).
    pub moved_fibers: usize,
    pub largest_offset: f64,
    /// The objective (length variance of the inner grid + weighted angle variances) over
    /// the sampled heights, before and after.
    pub objective_before: f64,
    pub objective_after: f64,
    pub seconds: f64,
}

/// One level of the parallel algorithm in `quality.json`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct ParallelLevelReport {
    pub level: usize,
    pub ranks: usize,
    /// Wall time per stage on rank 0 (mesh, laplace, ghost layers, trace), seconds.
    pub stage_seconds: Vec<(String, f64)>,
    /// Streamlines traced over all ranks, those sampled at every level, those invalid.
    pub streamlines_traced: usize,
    pub streamlines_valid: usize,
    pub streamlines_invalid: usize,
    /// Repairs by mechanism: #1 copies from the neighbouring rank, #2 corners from the border,
    /// #3 interpolation along faces and centre lines, #4 key-fiber repair (last level).
    pub repaired: [usize; 4],
    pub min_scaled_jacobian: f64,
    pub inverted_elements: usize,
    pub laplace_unknowns: usize,
    pub laplace_iterations: usize,
    pub laplace_residual: f64,
    /// Whether the level's solve started from the previous level's potential interpolated onto
    /// its nodes (the warm start), and the initial relative residual ‖r₀‖/‖b‖ of its CG.
    #[serde(default)]
    pub laplace_warm_start: bool,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub laplace_initial_residual: Option<f64>,
    /// Peak resident memory (VmHWM) at the end of the level, MiB: the largest of the level's
    /// ranks and their sum.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub peak_rss_mib_max: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub peak_rss_mib_total: Option<f64>,
}

impl FiberReport {
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("a report always serializes")
    }
    pub fn from_json(text: &str) -> Result<FiberReport, serde_json::Error> {
        serde_json::from_str(text)
    }
}

/// Quality of one mesh of a `layers` run (muscle, tendon tube or fat layer).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct LayerMeshReport {
    pub name: String,
    pub nodes: [usize; 3],
    pub min_scaled_jacobian: f64,
    pub inverted_elements: usize,
    /// Largest node-to-node distance on the interface shared with the muscle (0: conforming);
    /// `None` for meshes that do not touch the muscle.
    pub interface_distance: Option<f64>,
    pub files: Vec<String>,
}

/// `layers.json`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct LayersReport {
    pub meshes: Vec<LayerMeshReport>,
    pub seconds: f64,
    pub warnings: Vec<String>,
}

/// A spline fit (`spline` and `images` commands), written beside the output STL.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct SplineFitReport {
    pub method: String,
    pub rings: usize,
    pub points_per_ring: usize,
    /// Largest gap between the two sides of the seam.
    pub seam_position_gap: f64,
    /// Largest angle between the tangents across the seam, degrees (the seed's kink).
    pub seam_tangent_angle_deg: f64,
    pub seam_curvature_jump: f64,
    /// Distance of the data points to the fitted surface.
    pub fit_max: f64,
    pub fit_rms: f64,
    pub output_triangles: usize,
    pub closed: bool,
    pub seconds: f64,
    pub warnings: Vec<String>,
}

macro_rules! json_io {
    ($($t:ty),*) => {$(
        impl $t {
            /// As pretty JSON.
            pub fn to_json(&self) -> String {
                serde_json::to_string_pretty(self).expect("a report always serializes")
            }
        }
    )*};
}
json_io!(LayersReport, SplineFitReport);
