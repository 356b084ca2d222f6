//! Bounded, deterministic fuzzing of the two parsers a user's bytes reach first: the STL
//! reader (with the surface builder behind it) and the job-spec parser (with the validator and
//! the resource estimate behind it). A seeded mutation fuzzer runs each for a fixed budget of
//! cases within a time cap, asserting that nothing panics; every crash it ever found is kept
//! as a named regression test in [`regressions`].
//!
//! `MYOMESH_FUZZ_SECONDS` raises the time cap (and the case budget with it) for a longer run.

mod mutate;
mod stl;
mod spec;
mod regressions;
