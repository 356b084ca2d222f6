//! myomesh-worker: the meshing pipeline as pure stages, in data-flow order.
//!
//! Every stage is a function from its input type and a `Params` struct to its output type:
//!
//! ```text
//! StlMesh ─surface─▶ Surface ─rings─▶ Vec<Ring> ─boundary─▶ Vec<BoundaryRing>
//!   ─triangulate─▶ SliceTriangulation ─harmonic─▶ HarmonicMap ─quadrangulate─▶ QuadGrid
//!   ─improve─▶ QuadGrid ─stack─▶ HexMesh ─quality─▶ MeshQuality ─output─▶ files
//! ```
//!
//! Alg. 2 continues `HexMesh ─laplace─▶ Potential ─trace─▶ Streamlines ─fibers─▶ FiberGrid`
//! ([`fiber_pipeline`]); [`prepare`], [`imaging`] and [`spline`] make surfaces, [`layers`]
//! builds tendon and fat meshes around the muscle.
//!
//! The folders follow the algorithms: [`surfaces`] (surfaces in), [`mesh`] (Alg. 1),
//! [`flow`] (Alg. 2), [`parallel`] (Alg. 3 on a [`comm::Comm`]), [`layers`], [`pool`] (the
//! service's MPI worker pool), [`toolbox`] (fiber-file tools); the stages are re-exported at
//! the crate root under their short names.
//!
//! Stages do no network IO and never print; progress goes through [`progress::Progress`].
//! [`pipeline`] chains the stages; [`job`] runs a whole job spec from files to files
//! ([`job::run_job`] on a communicator); [`synth`] generates synthetic muscle surfaces for
//! tests, benchmarks and the demo.

pub mod geom;
pub mod progress;
pub mod comm;
pub mod linalg;
pub mod surfaces;
pub mod mesh;
pub mod flow;
pub mod parallel;
pub mod layers;
pub mod output;
// The stages keep their short paths (`crate::rings`, `myomesh_worker::trace`, …).
pub use flow::{fiber_pipeline, fibers, laplace, trace};
pub use mesh::{
    boundary, harmonic, improve, pipeline, quadrangulate, quality, rings, stack, triangulate,
};
pub use surfaces::{imaging, prepare, spline, surface};
pub mod guard;
pub mod job;
pub mod pool;
pub mod synth;
pub mod study;
pub mod studies;
pub mod bench;
pub mod toolbox;
