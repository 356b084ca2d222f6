//! Stage `layers` [seed 1.1, 1.4.8 (Fig. 1.19), 1.5.7; ref §4.4–4.5, §1.6]: the meshes
//! around the muscle belly Ω_M — the tendons Ω_T,i at its ends and the fat and skin layer Ω_B
//! on its lateral surface.
//!
//! * [`tendon`]: a tendon part of the surface (a z-range, optionally one side of a split
//!   plane that separates two heads) meshed with Alg. 1. A tendon attached to the muscle
//!   *shares* the muscle's end slice: its slice at the interface z is the muscle's slice node
//!   for node, and its other slices start their boundary points at the plumb foot of the
//!   muscle's start point, so the hexahedra on both sides of the interface face each other
//!   (a conforming interface; the original meshes tendons independently, ref §4.4).
//! * [`fat_layer`]: a structured hexahedral shell of given thickness on the whole lateral
//!   surface of the muscle (all four sides of the slice grids; the original covers two,
//!   ref §4.5), its innermost layer the muscle's boundary nodes.
//! * [`write_tendon`], [`write_fat`]: VTK structured grids and version-2 fiber files.
//!
//! Conformity is checked node by node ([`interface_distance`], [`fat_interface_distance`]:
//! max ‖p_T − p_M‖ over the shared nodes, 0 by construction), validity by the scaled
//! Jacobian of [`crate::quality::evaluate`].

mod fat;
mod section;
mod tendon;
mod write;

#[cfg(test)]
mod tests;

pub use fat::{FatMesh, FatParams, fat_interface_distance, fat_layer, ring_indices};
pub use section::{Side, SplitPlane, all_loops};
pub use tendon::{Attach, TendonMesh, TendonSpec, TendonTube, interface_distance, tendon};
pub use write::{write_fat, write_tendon};

/// Why a tendon or fat mesh could not be built or written.
#[derive(Debug, thiserror::Error)]
pub enum LayerError {
    #[error("invalid parameter {field} = {value}; allowed: {allowed}")]
    InvalidParam { field: &'static str, value: f64, allowed: &'static str },
    #[error(
        "slice {index} at z = {z}: the plane does not cut the surface (z ∈ [{min}, {max}]); \
         choose a tendon z-range inside it"
    )]
    NoSection { index: usize, z: f64, min: f64, max: f64 },
    #[error(
        "slice {index} at z = {z}: the cut near ({x}, {y}) does not close (a surface edge in \
         {degree} cut triangles); the surface is open or non-manifold there"
    )]
    OpenSection { index: usize, z: f64, x: f64, y: f64, degree: usize },
    #[error(
        "slice {index} at z = {z}: a loop crosses the split plane {crossings} times (more than \
         twice), so clipping it would not give one simple polygon; move the plane or the z-range"
    )]
    ClipNotSimple { index: usize, z: f64, crossings: usize },
    #[error(
        "slice {index} at z = {z}: no part of the slice lies on the {side:?} side of the split plane"
    )]
    EmptySide { index: usize, z: f64, side: Side },
    #[error(
        "the tendon cannot attach to the muscle: {what} (tendon {tendon}, muscle {muscle}); the \
         shared slice needs the same z and the same grid and boundary point counts"
    )]
    InterfaceMismatch { what: &'static str, tendon: f64, muscle: f64 },
    #[error("attach = {0:?} needs the muscle mesh; pass it or use Attach::Free")]
    MissingMuscle(Attach),
    #[error("a split tendon has two tubes and cannot share the muscle's single end slice")]
    SplitAttached,
    #[error(
        "tube {tube}: {count} inverted element(s), min scaled Jacobian {min_scaled_jacobian}; \
         refine the slices or change the z-range"
    )]
    Inverted { tube: String, count: usize, min_scaled_jacobian: f64 },
    #[error("the muscle mesh cannot carry a fat layer: {reason}")]
    InvalidMuscle { reason: String },
    #[error(
        "fat layer slice {slice}: {problem} after {passes} normal smoothing passes \
         (thickness {thickness}); lower the thickness or raise max_smoothing_passes"
    )]
    FatInvalid { slice: usize, problem: String, passes: usize, thickness: f64 },
    #[error(transparent)]
    Mesh(#[from] crate::pipeline::MeshError),
    #[error("writing {path}: {error}")]
    Io { path: std::path::PathBuf, error: std::io::Error },
}
