//! MPI tests: each test re-runs this test binary (one test, selected by name) under
//! `mpirun --oversubscribe -n N`, or runs the worker binary under mpirun, and checks the
//! result. One MPI initialisation per process, so every MPI body runs in its own process.

mod support;
mod comm;
mod parallel;
mod laplace;
