//! End-to-end tests: whole jobs on real and generated data, results read back independently.

mod mesh_pipeline;
mod fibers;
mod surfaces;
mod service;
mod files;
