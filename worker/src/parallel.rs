//! The parallel recursive fiber algorithm (Alg. 3) [seed 1.5; reference §2.3–2.14] on the
//! ranks of a [`Comm`], one rank per subdomain.
//!
//! Level 0 runs on rank 0: rings at nBPZ heights → 4(nBPX − 1) border points per slice. Every
//! level ℓ runs on the first 8^ℓ ranks (rank = x + R·y + R²·z, R = 2^ℓ), grouped by step:
//! * [`border`] (step 01, 08, 12): border points per subdomain, midpoint refinement with the new
//!   points of surface faces projected onto the surface, the children's borders;
//! * [`level`] (step 02–04): each subdomain's slices meshed by Alg. 1 (`pipeline::mesh_slice`,
//!   fix and smooth), **one global Laplace solve** on all ranks of the level ([`solve`]: CG
//!   with a two-level additive Schwarz preconditioner made of the serial solver's multigrid
//!   V-cycles; `MYOMESH_LAPLACE_SOLVE=gathered` solves on rank 0 instead), and every rank's
//!   subdomain of the (refined) mesh and solution plus ghost layers of half a subdomain towards
//!   its lateral neighbours, exchanged with them;
//! * [`streams`] (step 05–10): streamlines from the subdomain's grid nodes (the plus sign, the
//!   faces and the corner lines at inner levels; all nodes at ℓ_max), traced as a pipeline across
//!   the z ranks from the vertical centre outwards, sampled at equidistant z, surface nodes from
//!   ring sections, and the four repair mechanisms (#1 neighbours' copies, #2 corners from the
//!   border, #3 interpolation along faces and centre lines, #4 key-fiber repair at ℓ_max);
//! * [`write`]: fine fibers, resampling to the fiber element length and positional writes of
//!   both files into one shared file each (rank 0 sizes them, every rank writes its fibers at
//!   the offsets of their structured indices, rank 0 renames them when complete).
//!
//! Failure handling: every step ends with [`crate::comm::agree`]; a failing rank's error
//! (rank, level, stage) is returned by every rank, nobody waits for a message that will not
//! come. Rank 0 polls [`Progress::cancelled`] at every step boundary and spreads it the same way.

pub mod border;
pub mod level;
pub mod repair;
pub mod solve;
pub mod streams;
pub mod warm;
pub mod write;

use crate::comm::{self, Comm};
use crate::geom::Point2;
use crate::job::{self, JobError, RankFailure};
use crate::progress::{Progress, Stage};
use crate::rings::{self, RingParams, ZIndex};
use crate::surface::Surface;
use border::Border;
use myomesh_proto::spec::{FiberSpec, JobSpec, MeshSpec};
use std::cell::RefCell;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Message tags, one per step.
pub(crate) mod tags {
    pub const MESH: u16 = 11;
    pub const FIELD: u16 = 12;
    pub const LATERAL_X: u16 = 13;
    pub const LATERAL_Y: u16 = 14;
    pub const SEEDS: u16 = 15;
    pub const BORDERS: u16 = 16;
    pub const SOLVE: u16 = 17;
    pub const WARM: u16 = 18;
}

/// Where this rank's subdomain sits at one level.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Place {
    pub level: usize,
    /// Subdomains per direction, 2^level.
    pub r: usize,
    pub rank: usize,
    pub x: usize,
    pub y: usize,
    pub z: usize,
}

impl Place {
    pub fn new(level: usize, rank: usize) -> Place {
        let r = 1usize << level;
        Place { level, r, rank, x: rank % r, y: (rank / r) % r, z: rank / (r * r) }
    }
    /// Rank of subdomain (x, y, z) at this level.
    pub fn rank_of(&self, x: usize, y: usize, z: usize) -> usize {
        x + self.r * (y + self.r * z)
    }
}

/// What every stage needs: the options, the surface and its cross-sections.
pub struct Context<'a> {
    pub spec: &'a FiberSpec,
    pub mesh: &'a MeshSpec,
    pub surface: &'a Surface,
    zindex: ZIndex,
    sections: RefCell<HashMap<u64, Vec<Point2>>>,
    /// Test hook: `MYOMESH_INJECT_FAILURE=rank:level:stage` makes that rank fail there.
    inject: Option<(usize, usize, String)>,
}

impl std::fmt::Debug for Context<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Context").field("spec", self.spec).finish_non_exhaustive()
    }
}

impl<'a> Context<'a> {
    pub fn new(spec: &'a FiberSpec, mesh: &'a MeshSpec, surface: &'a Surface) -> Context<'a> {
        let inject = std::env::var("MYOMESH_INJECT_FAILURE").ok().and_then(|v| {
            let p: Vec<&str> = v.splitn(3, ':').collect();
            match p.as_slice() {
                [r, l, s] => Some((r.parse().ok()?, l.parse().ok()?, s.to_string())),
                _ => None,
            }
        });
        Context {
            spec,
            mesh,
            surface,
            zindex: ZIndex::new(surface),
            sections: RefCell::new(HashMap::new()),
            inject,
        }
    }

    /// The surface's cross-section at height z (counter-clockwise), cached.
    pub fn section(&self, z: f64) -> Result<Vec<Point2>, String> {
        if let Some(s) = self.sections.borrow().get(&z.to_bits()) {
            return Ok(s.clone());
        }
        let params = RingParams { multiple_loops: self.mesh.multiple_loops };
        let r = rings::slice_at(self.surface, &self.zindex, 0, z, &params)
            .map_err(|e| format!("cross-section at z = {z}: {e}"))?;
        let pts = r.ring.points;
        self.sections.borrow_mut().insert(z.to_bits(), pts.clone());
        Ok(pts)
    }

    /// The injected failure for (rank, level, stage), if the test hook asks for one
    /// (`MYOMESH_INJECT_FAILURE=rank:level:stage`; `…:stage:panic` panics instead, as a bug
    /// would).
    pub fn injected(&self, rank: usize, level: usize, stage: &str) -> Result<(), String> {
        match &self.inject {
            Some((r, l, s)) if *r == rank && *l == level && s == stage => {
                Err(format!("injected failure (MYOMESH_INJECT_FAILURE={r}:{l}:{s})"))
            }
            Some((r, l, s)) if *r == rank && *l == level && *s == format!("{stage}:panic") => {
                panic!("injected panic (MYOMESH_INJECT_FAILURE={r}:{l}:{s})")
            }
            _ => Ok(()),
        }
    }
}

/// Counters of one rank, summed over ranks for the report.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Counts {
    pub traced: f64,
    pub reached: f64,
    pub invalid: f64,
    /// Repairs by mechanism #1–#4.
    pub repaired: [f64; 4],
    pub unrepaired: f64,
    pub global_searches: f64,
}

impl Counts {
    fn to_vec(self) -> Vec<f64> {
        let mut v = vec![self.traced, self.reached, self.invalid];
        v.extend(self.repaired);
        v.extend([self.unrepaired, self.global_searches]);
        v
    }
    fn from_vec(v: &[f64]) -> Counts {
        Counts {
            traced: v[0],
            reached: v[1],
            invalid: v[2],
            repaired: [v[3], v[4], v[5], v[6]],
            unrepaired: v[7],
            global_searches: v[8],
        }
    }
    pub fn add(&mut self, o: &Counts) {
        self.traced += o.traced;
        self.reached += o.reached;
        self.invalid += o.invalid;
        for m in 0..4 {
            self.repaired[m] += o.repaired[m];
        }
        self.unrepaired += o.unrepaired;
        self.global_searches += o.global_searches;
    }
}

/// A rank's local work (no messages inside) with a panic turned into its error, so a bug on
/// one rank ends the job on every rank at the next [`checkpoint`] instead of leaving the others
/// waiting for it. (The panic hook has printed the panic as an internal error already.)
pub(crate) fn guarded<T>(work: impl FnOnce() -> Result<T, String>) -> Result<T, String> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(work)).unwrap_or_else(|payload| {
        let what = payload
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| payload.downcast_ref::<&str>().copied())
            .unwrap_or("a panic");
        Err(format!("internal error (a bug in myomesh-worker; please report it): {what}"))
    })
}

/// The steps' collective error handling: every rank of `comm` calls this at the same point;
/// rank 0 adds a cancellation. All ranks return the same `Err` if any rank failed.
pub(crate) fn checkpoint<T>(
    comm: &dyn Comm,
    progress: &dyn Progress,
    level: Option<usize>,
    stage: &str,
    local: Result<T, String>,
) -> Result<T, JobError> {
    let cancelled = comm.rank() == 0 && progress.cancelled();
    let failure = |message: String, user: bool| RankFailure {
        rank: comm.rank(),
        level,
        stage: stage.to_string(),
        message,
        user,
    };
    let mine = match &local {
        Err(e) => Err(failure(e.clone(), true).encode()),
        Ok(_) if cancelled => Err(failure("cancelled".into(), true).encode()),
        Ok(_) => Ok(()),
    };
    match comm::agree(comm, mine) {
        Ok(()) => Ok(local.expect("agreed on success")),
        Err(errors) => Err(job::rank_errors(errors)),
    }
}

/// The end of level `l` on all ranks of `comm`: the level's own ranks bring its outcome
/// (`failed`: the error they agreed on), the idle ones nothing. Every rank returns the same
/// `Err` if the level failed — each failing rank's own failure, so the job's error still names
/// the rank, level and stage where it happened — or if rank 0 saw a cancellation.
fn level_end(
    comm: &dyn Comm,
    progress: &dyn Progress,
    l: usize,
    failed: Option<JobError>,
) -> Result<(), JobError> {
    let me = comm.rank();
    let mine = match failed {
        None => return checkpoint(comm, progress, Some(l), "level end", Ok(())),
        // The level's ranks share one list; each brings its own entry (the others were fine
        // and only learnt of it).
        Some(JobError::Ranks(job::RankErrors(list))) => {
            match list.into_iter().find(|f| f.rank == me) {
                Some(f) => Err(f.encode()),
                None => Ok(()),
            }
        }
        Some(other) => Err(RankFailure {
            rank: me,
            level: Some(l),
            stage: "level".into(),
            user: other.is_user_error(),
            message: other.to_string(),
        }
        .encode()),
    };
    match comm::agree(comm, mine) {
        Ok(()) => checkpoint(comm, progress, Some(l), "level end", Ok(())),
        Err(errors) => Err(job::rank_errors(errors)),
    }
}

/// Per-level wall times and counters, gathered on rank 0 for the report.
#[derive(Debug, Clone, Default)]
pub struct LevelReport {
    pub level: usize,
    pub ranks: usize,
    pub stage_seconds: Vec<(String, f64)>,
    pub counts: Counts,
    pub min_scaled_jacobian: f64,
    pub inverted_elements: usize,
    pub laplace_unknowns: usize,
    pub laplace_iterations: usize,
    pub laplace_residual: f64,
    /// Whether the solve started from the previous level's potential ([`warm`]), and its
    /// initial relative residual ‖r₀‖/‖b‖ (NaN for the gathered solve).
    pub laplace_warm_start: bool,
    pub laplace_initial_residual: f64,
    /// Peak resident memory at the end of the level, MiB: [largest rank, sum over its ranks]
    /// (`None` where the system does not report it).
    pub peak_rss_mib: Option<[f64; 2]>,
}

/// This process's peak resident set (VmHWM of `/proc/self/status`), MiB.
pub(crate) fn peak_rss_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

/// Runs a parallel fiber job on all ranks of `comm` (exactly 8^ℓ ranks, every rank with the
/// same spec). Rank 0 returns the files written into `out`, the others an empty list.
pub fn run(
    spec: &JobSpec,
    base: &Path,
    out: &Path,
    progress: &dyn Progress,
    comm: &dyn Comm,
) -> Result<Vec<PathBuf>, JobError> {
    let start = Instant::now();
    spec.validate()?;
    let fspec = spec.fibers.clone().unwrap_or_default();
    if comm.size() != fspec.ranks_needed() {
        return Err(JobError::TooFewRanks {
            needed: fspec.ranks_needed(),
            available: comm.size(),
            level: fspec.level,
        });
    }
    let rank = comm.rank();
    if rank == 0 {
        progress.report(Stage::Surface, 0, 1);
    }
    let loaded = guarded(|| job::load_surface(spec, base).map_err(|e| e.to_string()));
    let (surface, mut warnings) = checkpoint(comm, progress, None, "surface", loaded)?;
    let t_surface = start.elapsed().as_secs_f64();
    if rank == 0 {
        progress.report(Stage::Surface, 1, 1);
    }
    let ctx = Context::new(&fspec, &spec.mesh, &surface);

    // Level 0 border on rank 0 (reference §2.3 step 2).
    let initial = (rank == 0).then(|| guarded(|| level::initial_border(&ctx)));
    let local = match &initial {
        Some(Err(e)) => Err(e.clone()),
        _ => Ok(()),
    };
    checkpoint(comm, progress, Some(0), "border points", local)?;
    let mut border: Option<Border> = initial.and_then(Result::ok);

    let mut reports = Vec::new();
    let mut finals = None;
    let mut failed = None;
    // This rank's potential of the previous level, the warm start of the next.
    let mut field = None;
    for l in 0..=fspec.level {
        if rank == 0 {
            progress.level(l, fspec.level + 1);
        }
        let active = comm.first(8usize.pow(l as u32));
        let mut children = None;
        if let (Some(sub), Some(b)) = (active.as_deref(), border.as_ref()) {
            let place = Place::new(l, sub.rank());
            let final_level = l == fspec.level;
            let parent_field = field.take();
            let outcome =
                level::run_level(&ctx, sub, progress, place, b, parent_field.as_ref(), final_level);
            drop(parent_field);
            match outcome {
                Ok(outcome) => {
                    field = outcome.field;
                    reports.push(outcome.report);
                    warnings.extend(outcome.warnings);
                    if final_level {
                        finals = Some((place, outcome.grid, outcome.border));
                    } else {
                        children = Some(outcome.children);
                    }
                }
                Err(e) => failed = Some(e),
            }
        }
        drop(active);
        // All ranks agree before the children's borders move (idle ranks wait here): a level
        // that failed on its ranks (which agreed among themselves) ends the job on all.
        level_end(comm, progress, l, failed.take())?;
        if l < fspec.level {
            let received = level::send_children(comm, l, children);
            border = checkpoint(comm, progress, Some(l + 1), "receive borders", received)?;
        }
    }
    let (place, grid, final_border) = finals.expect("every rank works at the last level");
    let finish = write::Finish {
        reports,
        warnings,
        t_surface,
        start,
        timestamp: spec.output.timestamp,
        vtk: spec.output.vtk,
    };
    write::write_all(&ctx, comm, progress, place, &grid, &final_border, out, finish)
}
