//! Stage `trace` [seed 1.4.6, 1.4.7; reference §2.5]: streamlines of ∇p through the hex
//! mesh, from seed points in both directions, joined bottom → top.
//!
//! ```text
//! (HexMesh, ∇p as a GradientField) + seeds ─trace─▶ Streamlines ─complete_from_neighbours─▶ Streamlines
//! ```
//!
//! * [`field`]: the [`GradientField`] trait and its implementations — the solution gradient
//!   ("s" variant, ∇p from nodal p), the interpolated nodal gradient ("g" variant), and
//!   [`AnalyticField`] for manufactured fields.
//! * [`locate`]: Newton inversion of the element maps and the structured element search
//!   (current element → neighbour in the direction of travel → the other 26 neighbours →
//!   global search, counted).
//! * [`integrate`]: Euler / RK4 on ∇p/|∇p| with step h, end detection at the bottom and top
//!   planes with the last step clipped onto the plane.
//! * [`adaptive`]: the Dormand–Prince 5(4) pair with error-controlled steps (at most one
//!   element edge long) and cubic Hermite dense output.
//! * [`hybrid`]: RK4's own steps where they straddle element faces, Dormand–Prince steps of
//!   several h inside elements — RK4's fibers at a fraction of the cost (the fiber default).
//! * [`complete`]: the seed's repair rule — a streamline that leaves the side shortly
//!   before an end is completed from up to four neighbouring streamlines.
//! * [`study`]: Euler vs RK4 error on a field with known (helical) streamlines.
//!
//! Invariants: every point of a streamline lies in the mesh (up to the ξ tolerance), except
//! points appended by completion; a branch that reached an end plane ends exactly on it.
//! Results do not depend on the thread count: seeds are located serially first, then each
//! streamline is traced from its own seed element only.

pub mod field;
mod trilinear;
pub mod locate;
mod integrate;
pub mod adaptive;
mod hybrid;
pub mod complete;
pub mod study;
#[cfg(test)]
mod tests;

pub use adaptive::AdaptiveParams;
pub use complete::{CompletionParams, complete_from_neighbours};
pub use field::{
    AnalyticField, FieldError, GradientField, NodalGradientField, Order, SolutionGradient,
};
pub use locate::NewtonParams;
pub use study::euler_rk4_study;

use crate::geom::Point3;
use crate::progress::{Progress, Stage};
use integrate::{Tracer, TracerStats};
use locate::{Geometry, Located, SearchStats};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// The time-stepping scheme along the normalized field d = ±∇p/|∇p| (arc length steps).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Integrator {
    /// x ← x + h d(x): the seed's explicit Euler [1.4.7] (and the original's).
    Euler,
    /// Classical fourth-order Runge–Kutta on d: local error O(h⁵), global O(h⁴).
    Rk4,
    /// The Dormand–Prince 5(4) embedded pair with error-controlled steps and dense output
    /// ([`adaptive`]): `step` is the first and the smallest step, the local error stays
    /// below [`AdaptiveParams::tolerance`].
    Rk45,
    /// RK4 at step h where a step meets an element face, the surface or an end plane, and
    /// error-controlled Dormand–Prince 5(4) steps of several h inside elements ([`hybrid`]):
    /// the fibers of [`Integrator::Rk4`] (within the tolerance) at a fraction of its cost.
    Hybrid,
}

/// The planes that end streamlines: z = `z_bottom` and z = `z_top`, `z_bottom < z_top`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EndPlanes {
    pub z_bottom: f64,
    pub z_top: f64,
}

/// Tunables of [`trace`].
#[derive(Debug, Clone, PartialEq)]
pub struct TraceParams {
    /// Default [`Integrator::Rk4`], the reference: at equal cost per length it is far more
    /// accurate than the seed's Euler (see [`euler_rk4_study`]); Euler is kept for
    /// comparison. The serial fiber jobs default to [`Integrator::Hybrid`] (~10× faster,
    /// within 0.5 % of the element length of RK4's fibers on the biceps; see its module).
    pub integrator: Integrator,
    /// Step width h in mesh units (arc length per step). Default 0.01, the seed's [1.4.6].
    pub step: f64,
    /// Steps per direction before giving up. Default 100 000, the original's order of
    /// magnitude (reference §2.5 / §3.10). The original discards such a streamline; we keep
    /// its points and report [`Termination::MaxSteps`].
    pub max_steps: usize,
    /// |∇p| below this ends a branch with [`Termination::Stagnation`] (units of p per mesh
    /// unit). Default 1e-12: p runs from 0 to 1 over the muscle, so |∇p| ~ 1/length; the
    /// original tests |g_x + g_y + g_z| < 1e-15 (a quirk, reference §2.5).
    pub stagnation_threshold: f64,
    pub newton: NewtonParams,
    /// End planes; `None` = the lowest and highest node z of the mesh (bottom and top
    /// slice of a stacked mesh).
    pub planes: Option<EndPlanes>,
    /// Seeds lie on an nx × ny grid (index j·nx + i): the first seed of a row starts its
    /// search in the element of the previous row's first seed [seed 1.4.7]. `None`: every
    /// seed starts in the previous seed's element.
    pub seed_grid: Option<(usize, usize)>,
    /// Allow `step` > shortest element edge, where tracing may skip elements (the seed:
    /// "unsuited choices of h"). Default false → [`TraceError::StepTooLarge`].
    pub allow_large_step: bool,
    /// Worker threads; 0 = `std::thread::available_parallelism`. Results do not depend on it.
    pub threads: usize,
    /// Regula falsi iterations for clipping the last step onto an end plane. Default 4
    /// (Euler needs 1; RK4's z(s) is nearly linear, 2–3 suffice).
    pub clip_iterations: usize,
    /// Clipping stops when |z − plane| ≤ `clip_tol`·h. Default 1e-12.
    pub clip_tol: f64,
    /// Tolerance, step limits and output spacing of [`Integrator::Rk45`] and of the long
    /// steps of [`Integrator::Hybrid`].
    pub adaptive: AdaptiveParams,
}

impl Default for TraceParams {
    fn default() -> Self {
        TraceParams {
            integrator: Integrator::Rk4,
            step: 0.01,
            max_steps: 100_000,
            stagnation_threshold: 1e-12,
            newton: NewtonParams::default(),
            planes: None,
            seed_grid: None,
            allow_large_step: false,
            threads: 0,
            clip_iterations: 4,
            clip_tol: 1e-12,
            adaptive: AdaptiveParams::default(),
        }
    }
}

/// Why one direction of a streamline stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Termination {
    /// Reached the end plane; the last point lies exactly on it.
    ReachedEnd,
    /// The next point is outside the mesh (not appended). Seeds outside the mesh get this
    /// in both directions and a streamline of the seed alone.
    LeftDomain,
    /// `max_steps` steps without reaching an end.
    MaxSteps,
    /// |∇p| fell below `stagnation_threshold`.
    Stagnation,
    /// The field returned a non-finite gradient (e.g. a degenerate element).
    InvalidGradient,
    /// Left the domain, then completed from neighbouring streamlines
    /// ([`complete_from_neighbours`]); the completed part is not traced.
    Completed,
}

/// One streamline, bottom → top.
#[derive(Debug, Clone, PartialEq)]
pub struct Streamline {
    /// The −∇p branch reversed, the seed, the +∇p branch.
    pub points: Vec<Point3>,
    pub seed_index: usize,
    /// Termination of the −∇p branch (towards the bottom).
    pub down: Termination,
    /// Termination of the +∇p branch (towards the top).
    pub up: Termination,
}

impl Streamline {
    /// Whether both branches reached their end planes (or were completed).
    pub fn is_complete(&self) -> bool {
        let ok = |t| matches!(t, Termination::ReachedEnd | Termination::Completed);
        ok(self.down) && ok(self.up)
    }
}

/// Counters of a [`trace`] run.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct TraceStats {
    /// Integration steps over all branches.
    pub steps: u64,
    /// Points found in the element of the previous point.
    pub element_hits: u64,
    /// Points found in one of the 26 neighbours.
    pub neighbour_hits: u64,
    /// Points accepted only within the ξ tolerance (on the mesh surface).
    pub tolerance_hits: u64,
    /// Global searches while tracing (0 for sane steps, seed 1.4.7).
    pub global_searches: u64,
    /// Global searches while locating seeds.
    pub seed_global_searches: u64,
    /// RK4 steps done as Euler steps because a stage left the mesh.
    pub euler_fallbacks: u64,
    /// [`Integrator::Rk45`]: steps rejected by the error control or because a stage left
    /// the mesh (not counted in `steps`).
    pub rejected_steps: u64,
    /// [`Integrator::Rk45`]: steps accepted at the smallest step above the tolerance.
    pub forced_steps: u64,
    /// [`Integrator::Rk45`]: Euler steps across element faces.
    pub face_crossings: u64,
    /// Seeds outside the mesh, ascending.
    pub seeds_outside: Vec<usize>,
}

/// The streamlines of [`trace`], in seed order.
#[derive(Debug, Clone, PartialEq)]
pub struct Streamlines {
    pub lines: Vec<Streamline>,
    pub stats: TraceStats,
}

/// Why tracing could not start.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TraceError {
    #[error(transparent)]
    Field(#[from] FieldError),
    #[error(
        "step {step} is larger than the shortest element edge {min_edge}: tracing would skip \
         elements; choose fibers.step ≤ {min_edge}"
    )]
    StepTooLarge { step: f64, min_edge: f64 },
    #[error("invalid parameter {name} = {value}: {why}")]
    InvalidParam { name: &'static str, value: f64, why: &'static str },
    #[error("seed {index} is not finite")]
    NonFiniteSeed { index: usize },
    /// The job was cancelled while tracing (`Progress::cancelled`).
    #[error("cancelled")]
    Cancelled,
    #[error("{lines} streamlines do not fill a {nx}×{ny} seed grid")]
    GridMismatch { lines: usize, nx: usize, ny: usize },
}

/// Traces the streamline of ∇p through every seed [seed 1.4.7].
///
/// From each seed x⁰ both branches are integrated, d = +∇p/|∇p| (up) and −∇p/|∇p|
/// (down), with step h = `params.step` until an end plane, the mesh surface, a vanishing
/// gradient or `max_steps`. Seeds outside the mesh are not an error: they yield a one-point
/// streamline with [`Termination::LeftDomain`] both ways and are listed in
/// [`TraceStats::seeds_outside`], so the fiber stage can repair them like any other failed
/// streamline.
pub fn trace(
    field: &dyn GradientField,
    seeds: &[Point3],
    params: &TraceParams,
) -> Result<Streamlines, TraceError> {
    trace_with_progress(field, seeds, params, &crate::progress::Silent)
}

/// Seconds between two progress reports of [`trace_with_progress`] (the service promises a
/// report at least every second for long stages).
const PROGRESS_INTERVAL: f64 = 0.25;

/// [`trace`] that reports [`Stage::Trace`] progress (streamlines done of all) at least every
/// [`PROGRESS_INTERVAL`] seconds while the worker threads run, and stops early with
/// [`TraceError::Cancelled`] once `progress.cancelled()` turns true.
pub fn trace_with_progress(
    field: &dyn GradientField,
    seeds: &[Point3],
    params: &TraceParams,
    progress: &dyn Progress,
) -> Result<Streamlines, TraceError> {
    validate(params)?;
    let geom = Geometry::new(field.mesh(), field.order())?;
    if !params.allow_large_step && params.step > geom.min_edge {
        return Err(TraceError::StepTooLarge { step: params.step, min_edge: geom.min_edge });
    }
    let planes = match params.planes {
        Some(p) => (p.z_bottom, p.z_top),
        None => geom.z_range(),
    };
    if !(planes.0.is_finite() && planes.1.is_finite() && planes.0 < planes.1) {
        let why = "z_bottom must be finite and below a finite z_top";
        return Err(TraceError::InvalidParam { name: "planes.z_bottom", value: planes.0, why });
    }
    if let Some(index) = seeds.iter().position(|s| !s.iter().all(|c| c.is_finite())) {
        return Err(TraceError::NonFiniteSeed { index });
    }
    let mut seed_stats = SearchStats::default();
    let located = locate_seeds(&geom, seeds, params, &mut seed_stats);
    let threads = match params.threads {
        0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
        t => t,
    };
    // The seeds are dealt one at a time to whichever thread is free (streamlines differ
    // much in cost: contiguous halves left one of two threads idle for a fifth of the stage
    // on the biceps); every streamline depends on its seed only, so the lines, put back in
    // seed order, do not depend on who traced them.
    let next = AtomicUsize::new(0);
    let cancel = AtomicBool::new(false);
    let (done_tx, done_rx) = mpsc::channel::<()>();
    let results: Vec<(Vec<(usize, Streamline)>, TracerStats)> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads.clamp(1, located.len().max(1)))
            .map(|_| {
                let (geom, cancel, next, located) = (&geom, &cancel, &next, &located);
                let done = done_tx.clone();
                s.spawn(move || {
                    let near = params.step <= geom.min_edge;
                    let stats = TracerStats::default();
                    let mut t = Tracer { geom, field, params, planes, near, stats };
                    let mut lines = Vec::new();
                    loop {
                        let index = next.fetch_add(1, Ordering::Relaxed);
                        if index >= located.len() || cancel.load(Ordering::Relaxed) {
                            break;
                        }
                        lines.push((
                            index,
                            match &located[index] {
                                Some(l) => t.streamline(l, index),
                                None => outside(seeds[index], index),
                            },
                        ));
                        // The receiver outlives the threads; a send cannot fail here.
                        let _ = done.send(());
                    }
                    (lines, t.stats)
                })
            })
            .collect();
        drop(done_tx);
        watch(&done_rx, located.len(), progress, &cancel);
        handles
            .into_iter()
            .map(|h| h.join().unwrap_or_else(|e| std::panic::resume_unwind(e)))
            .collect()
    });
    if cancel.load(Ordering::Relaxed) {
        return Err(TraceError::Cancelled);
    }
    let mut stats = TraceStats {
        seed_global_searches: seed_stats.global_searches,
        seeds_outside: (0..located.len()).filter(|&i| located[i].is_none()).collect(),
        ..TraceStats::default()
    };
    let mut slots: Vec<Option<Streamline>> = (0..located.len()).map(|_| None).collect();
    for (part, st) in results {
        for (index, line) in part {
            slots[index] = Some(line);
        }
        stats.steps += st.steps;
        stats.element_hits += st.search.element_hits;
        stats.neighbour_hits += st.search.neighbour_hits;
        stats.tolerance_hits += st.search.tolerance_hits;
        stats.global_searches += st.search.global_searches;
        stats.euler_fallbacks += st.euler_fallbacks;
        stats.rejected_steps += st.rejected_steps;
        stats.forced_steps += st.forced_steps;
        stats.face_crossings += st.face_crossings;
    }
    // Not cancelled: the threads took every index.
    let lines = slots.into_iter().map(|l| l.expect("every seed was traced")).collect();
    Ok(Streamlines { lines, stats })
}

/// Counts finished streamlines as the worker threads announce them and reports the count
/// every [`PROGRESS_INTERVAL`] seconds and at the end; raises `cancel` when the job is
/// cancelled. Returns when every worker has finished (all senders dropped).
fn watch(done: &mpsc::Receiver<()>, total: usize, progress: &dyn Progress, cancel: &AtomicBool) {
    let interval = Duration::from_secs_f64(PROGRESS_INTERVAL);
    let mut count = 0;
    let mut next = Instant::now() + interval;
    progress.report(Stage::Trace, 0, total);
    loop {
        let wait = next.saturating_duration_since(Instant::now());
        match done.recv_timeout(wait) {
            Ok(()) => count += 1,
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        }
        if Instant::now() >= next {
            progress.report(Stage::Trace, count, total);
            if progress.cancelled() {
                cancel.store(true, Ordering::Relaxed);
            }
            next = Instant::now() + interval;
        }
    }
    progress.report(Stage::Trace, count, total);
}

fn validate(p: &TraceParams) -> Result<(), TraceError> {
    let bad = |name, value, why| Err(TraceError::InvalidParam { name, value, why });
    let positive = "must be finite and positive";
    if !(p.step > 0.0 && p.step.is_finite()) {
        return bad("step", p.step, positive);
    }
    if p.max_steps == 0 {
        return bad("max_steps", 0.0, "must be at least 1");
    }
    if p.stagnation_threshold.is_nan() || p.stagnation_threshold < 0.0 {
        return bad("stagnation_threshold", p.stagnation_threshold, "must be ≥ 0");
    }
    if p.clip_tol.is_nan() || p.clip_tol < 0.0 {
        return bad("clip_tol", p.clip_tol, "must be ≥ 0");
    }
    let a = &p.adaptive;
    for (name, value) in [
        ("adaptive.tolerance", a.tolerance),
        ("adaptive.output_spacing", a.output_spacing),
        ("adaptive.max_step", a.max_step.unwrap_or(1.0)),
        ("adaptive.min_step", a.min_step.unwrap_or(1.0)),
    ] {
        if !(value > 0.0 && value.is_finite()) {
            return bad(name, value, positive);
        }
    }
    let n = &p.newton;
    for (name, value) in [
        ("newton.residual_tol", n.residual_tol),
        ("newton.xi_tol", n.xi_tol),
        ("newton.xi_snap", n.xi_snap),
    ] {
        if !(value > 0.0 && value.is_finite()) {
            return bad(name, value, positive);
        }
    }
    Ok(())
}

/// Locates the seeds in order, each search starting in the element of the previous seed,
/// or — for the first seed of a grid row — of the previous row's first seed [seed 1.4.7];
/// the very first search starts in element (0, 0, 0), "the element with the lowest index".
fn locate_seeds(
    geom: &Geometry,
    seeds: &[Point3],
    params: &TraceParams,
    stats: &mut SearchStats,
) -> Vec<Option<Located>> {
    let mut out: Vec<Option<Located>> = Vec::with_capacity(seeds.len());
    let mut last = ([0usize; 3], [0.5; 3]);
    for (s, &x) in seeds.iter().enumerate() {
        let row_start = match params.seed_grid {
            Some((nx, _)) if nx > 0 && s >= nx && s % nx == 0 => out[s - nx],
            _ => None,
        };
        let hint = row_start.map_or(last, |l| (l.cell, l.xi));
        let loc = geom.locate(x, hint, false, &params.newton, stats);
        if let Some(l) = loc {
            last = (l.cell, l.xi);
        }
        out.push(loc);
    }
    out
}

fn outside(seed: Point3, seed_index: usize) -> Streamline {
    Streamline {
        points: vec![seed],
        seed_index,
        down: Termination::LeftDomain,
        up: Termination::LeftDomain,
    }
}
