//! Typed progress reports: stages say where they are, the binary decides how to show it.

/// A pipeline stage, in data-flow order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    Surface,
    Rings,
    Boundary,
    Slices,
    Stack,
    Quality,
    Laplace,
    Trace,
    Fibers,
    Output,
}

impl Stage {
    pub fn name(self) -> &'static str {
        match self {
            Stage::Surface => "surface",
            Stage::Rings => "rings",
            Stage::Boundary => "boundary",
            Stage::Slices => "slices",
            Stage::Stack => "stack",
            Stage::Quality => "quality",
            Stage::Laplace => "laplace",
            Stage::Trace => "trace",
            Stage::Fibers => "fibers",
            Stage::Output => "output",
        }
    }
}

/// Receives progress: `done` of `total` units of `stage`.
pub trait Progress {
    fn report(&self, stage: Stage, done: usize, total: usize);

    /// The parallel algorithm enters level `level` of `levels` (ℓ_max + 1); the reports
    /// that follow belong to it (the pool tags its events with it; a terminal shows it).
    fn level(&self, _level: usize, _levels: usize) {}

    /// Something the user should know that is not an error (repaired streamlines, clamped
    /// points); the pool relays it as a `warning` event.
    fn warn(&self, _message: &str) {}

    /// Long stages poll this between units of work and stop with a `Cancelled` error as soon
    /// as it turns true (a pool whose job was cancelled sets it).
    fn cancelled(&self) -> bool {
        false
    }
}

/// Discards all progress.
#[derive(Debug, Clone, Copy, Default)]
pub struct Silent;

impl Progress for Silent {
    fn report(&self, _stage: Stage, _done: usize, _total: usize) {}
}
