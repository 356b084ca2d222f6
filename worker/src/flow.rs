//! Alg. 2, fibers from potential flow [seed 1.4.6–1.4.7, 1.5.5–1.5.6]: the Laplace problem on
//! the hex mesh ([`laplace`]), streamlines ([`trace`]), fiber grids ([`fibers`]);
//! [`fiber_pipeline`] chains them on one rank (Alg. 3 in `crate::parallel` reuses the stages).

pub mod laplace;
pub mod trace;
pub mod fibers;
pub mod fiber_pipeline;
