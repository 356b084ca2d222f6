//! myomesh-proto: the types that cross a process boundary and the file formats myomesh reads
//! and writes.
//!
//! * [`stl`] — STL surfaces (ASCII and binary), read with typed errors that say where a file
//!   is broken (byte offset or line).
//! * [`fibers`] — the OpenDiHu fiber `.bin` format (72-byte header, both header variants),
//!   a reader and a streaming writer that only makes a file visible once it is complete.
//! * [`vtk`] — VTK XML writers for ParaView (structured grids, later polylines).
//! * [`spec`] — the job spec: what a user asks for, with validation of every field.
//! * [`quality`] — the quality report written as `quality.json`.
//! * [`estimate`] — ranks, memory, output bytes and time of a job, from its spec alone.
//! * [`volume`], [`msh`], [`inp`], [`xdmf`] — hexahedral volume meshes and their writers
//!   (VTK `.vtu` in [`vtk`], Gmsh MSH 4.1, Abaqus `.inp`, XDMF with raw binary data).
//! * [`api`] — the HTTP service's wire types (server, client and worker pools).
//! * [`args`] — command-line value syntax (ranges, vectors) shared by worker and client.
//!
//! This is the only crate of the workspace that serializes (serde); the pipeline in
//! `myomesh-worker` fills these types and never formats bytes itself.

pub mod stl;
pub mod fibers;
pub mod vtk;
pub mod spec;
pub mod quality;
pub mod atomic;
pub mod estimate;
pub mod toolbox;
pub mod volume;
pub mod msh;
pub mod inp;
pub mod xdmf;
pub mod api;
pub mod args;
/// Fixtures for the tests of every crate: the shared data folder and self-cleaning temp dirs.
#[doc(hidden)]
pub mod test_support;
