//! Alg. 1, the serial harmonic-map mesher [seed 1.4, 1.5.2], stage by stage in data-flow order:
//! rings → boundary points → slice triangulation → harmonic map → quadrangulation → untangling
//! and smoothing → stacked hexahedra → quality; [`pipeline`] chains them.

pub mod rings;
pub mod boundary;
pub mod triangulate;
pub mod harmonic;
pub mod quadrangulate;
pub mod improve;
pub mod stack;
pub mod quality;
pub mod pipeline;
