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
//! Stages do no network IO and never print; progress goes through [`progress::Progress`].
//! [`pipeline`] chains the stages; [`job`] runs a whole job spec from files to files; [`synth`] generates synthetic muscle surfaces
//! for tests, benchmarks and the demo.

pub mod geom;
pub mod progress;
pub mod comm;
pub mod linalg;
pub mod surface;
pub mod prepare;
pub mod imaging;
pub mod spline;
pub mod rings;
pub mod boundary;
pub mod triangulate;
pub mod harmonic;
pub mod quadrangulate;
pub mod improve;
pub mod stack;
pub mod laplace;
pub mod trace;
pub mod fibers;
pub mod layers;
pub mod quality;
pub mod output;
pub mod pipeline;
pub mod fiber_pipeline;
pub mod parallel;
pub mod guard;
pub mod job;
pub mod pool;
pub mod synth;
pub mod study;
pub mod bench;
pub mod toolbox;
