//! `myomesh-worker pool`: one MPI world serving jobs of a myomesh server.
//!
//! Rank 0 does all network IO ([`leader`]): it registers the pool with its rank count,
//! long-polls for a lease, downloads the surface (sha256 checked), and broadcasts the job —
//! spec and surface bytes — to every rank. Every rank writes the bytes into its own temporary
//! directory and calls [`crate::job::run_job`], the collective dispatcher (ranks the job does
//! not need only take part in its agreement). Meanwhile a keeper task on rank 0
//! ([`keeper`]) sends progress in batches, renews the lease and raises the cancel flag the
//! pipeline polls. Then rank 0 uploads every file with its sha256 and completes the job, or
//! reports the failure as a user or system error; either way the pool leases the next job.
//!
//! A server that goes away does not end the pool: every call is retried with back-off
//! ([`backoff`]), the running job goes on, the pool registers again if the server forgot it,
//! and a lost lease only drops that job's result. SIGTERM abandons the running job (its lease
//! expires and the server requeues it) and ends the pool cleanly.
//!
//! The MPI calls stay on the main thread of every rank; rank 0's HTTP runs on its own tokio
//! runtime.

pub mod backoff;
pub mod http;
pub mod keeper;
pub mod leader;

use crate::comm::{self, Comm};
use crate::job::JobError;
use crate::progress::{Progress, Silent};
use myomesh_proto::spec::JobSpec;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::time::{Duration, Instant};

/// The `pool` subcommand's options.
#[derive(clap::Args, Debug, Clone)]
pub struct PoolArgs {
    /// The server, e.g. http://127.0.0.1:8080.
    #[arg(long)]
    pub server: String,
    /// A file holding a worker token.
    #[arg(long)]
    pub token_file: PathBuf,
    /// The pool's name in the server's list (default: host name and process id).
    #[arg(long)]
    pub name: Option<String>,
    /// Seconds one lease request waits for a job (long poll).
    #[arg(long, default_value_t = 20)]
    pub poll_seconds: u64,
    /// Where the per-job temporary directories go (default: the system's temp directory).
    /// Parallel jobs write rank 0's output files from every rank: on a cluster this must be a
    /// directory all the pool's hosts share.
    #[arg(long)]
    pub work_dir: Option<PathBuf>,
    /// Stop after this many jobs (for batch allocations and tests).
    #[arg(long)]
    pub max_jobs: Option<usize>,
}

/// Why a pool stopped.
#[derive(Debug, thiserror::Error)]
pub enum PoolError {
    #[error("cannot read the token file {path}: {source}")]
    Token { path: PathBuf, source: std::io::Error },
    #[error("MPI is already initialised in this process")]
    Mpi,
    #[error("cannot start the HTTP runtime: {0}")]
    Runtime(std::io::Error),
    #[error(transparent)]
    Call(#[from] http::CallError),
    #[error("rank {rank}: the job message from rank 0 does not parse: {message}")]
    Message { rank: usize, message: String },
}

/// What rank 0 tells every rank before each job.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct Assignment {
    job_id: String,
    attempt: u32,
    spec: JobSpec,
}

/// Runs the pool in this MPI world until SIGTERM, `--max-jobs` or a refusal by the server
/// (a wrong token). A world of one rank (started without mpirun) is a pool of one.
pub fn run(args: &PoolArgs) -> Result<(), PoolError> {
    let world = comm::mpi_world::world().ok_or(PoolError::Mpi)?;
    let comm: &dyn Comm = world.as_ref();
    let shutdown = Arc::new(AtomicBool::new(false));
    let rt = runtime(comm.rank())?;
    watch_sigterm(&rt, shutdown.clone());
    if comm.rank() == 0 {
        remove_stale_dirs(args.work_dir.as_deref());
    }
    if comm.rank() != 0 {
        return follow(comm, args, &shutdown);
    }
    let leader = match leader::Leader::new(args, comm.size(), rt.handle().clone(), shutdown) {
        Ok(l) => l,
        Err(e) => {
            tick(comm, Tick::Stop);
            return Err(e);
        }
    };
    let (to_main, from_control) = mpsc::channel();
    let (to_control, outcomes) = mpsc::channel();
    let (control_args, size) = (args.clone(), comm.size());
    let control = std::thread::Builder::new()
        .name("pool-control".into())
        .spawn(move || control(leader, &control_args, size, to_main, outcomes))
        .map_err(PoolError::Runtime)?;
    lead(comm, args, from_control, to_control);
    control.join().unwrap_or(Ok(()))
}

/// How often idle ranks meet (a [`Tick`] broadcast). Between ticks every rank sleeps, so an
/// idle pool — and every rank but 0 during a serial job — uses no CPU; a parallel job starts
/// at most this late.
const TICK: Duration = Duration::from_millis(100);

/// How long a rank other than 0 waits for rank 0's `Stop` after SIGTERM.
const ORPHAN_GRACE: Duration = Duration::from_secs(5);

/// What rank 0 broadcasts at every tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Tick {
    Idle = 0,
    /// A parallel job follows ([`broadcast_job`]); every rank takes part.
    Job = 1,
    Stop = 2,
}

fn tick(comm: &dyn Comm, t: Tick) -> Tick {
    let mut b = vec![t as u8];
    comm.broadcast(0, &mut b);
    match b.first() {
        Some(1) => Tick::Job,
        Some(2) => Tick::Stop,
        _ => Tick::Idle,
    }
}

/// What the control thread asks rank 0's main thread (the one that may call MPI) to do.
enum ToMain {
    Parallel(Box<ParallelJob>),
    Stop,
}

struct ParallelJob {
    job: Assignment,
    surface: Vec<u8>,
    progress: keeper::PoolProgress,
}

/// How a parallel job ended on rank 0.
enum Outcome {
    /// The result, and the directory holding its files (removed once they are uploaded).
    Ran(Result<Vec<PathBuf>, JobError>, JobDir),
    /// A rank could not set the job up (every rank's message).
    Setup(String),
}

/// Rank 0's main thread: ticks, and runs the parallel jobs the control thread hands over.
fn lead(comm: &dyn Comm, args: &PoolArgs, jobs: Receiver<ToMain>, outcomes: Sender<Outcome>) {
    loop {
        match jobs.recv_timeout(TICK) {
            Err(RecvTimeoutError::Timeout) => {
                tick(comm, Tick::Idle);
            }
            Ok(ToMain::Stop) | Err(RecvTimeoutError::Disconnected) => {
                tick(comm, Tick::Stop);
                return;
            }
            Ok(ToMain::Parallel(p)) => {
                let ParallelJob { job, surface, progress } = *p;
                tick(comm, Tick::Job);
                let _ = broadcast_job(comm, Some((job.clone(), surface.clone())));
                let outcome = run_parallel(comm, args, &job, &surface, &progress);
                let _ = outcomes.send(outcome);
            }
        }
    }
}

/// Every rank but 0: sleep between ticks, take part in the parallel jobs. The sleep adapts so
/// that a rank arrives just before rank 0's broadcast instead of spinning inside MPI.
fn follow(comm: &dyn Comm, args: &PoolArgs, shutdown: &AtomicBool) -> Result<(), PoolError> {
    let mut sleep = TICK;
    let mut term_since: Option<Instant> = None;
    loop {
        std::thread::sleep(sleep);
        // SIGTERM reaches every rank; rank 0 then sends `Stop`. Should it never come (rank 0
        // gone), leave anyway rather than linger as an orphan.
        if shutdown.load(Ordering::SeqCst)
            && term_since.get_or_insert_with(Instant::now).elapsed() > ORPHAN_GRACE
        {
            eprintln!("pool rank {}: SIGTERM and no word from rank 0; leaving", comm.rank());
            return Ok(());
        }
        let t0 = Instant::now();
        let t = tick(comm, Tick::Idle);
        let waited = t0.elapsed();
        // Early (waited inside MPI): sleep longer next time; late: a little shorter.
        sleep = if waited > Duration::from_millis(1) {
            sleep + waited / 2
        } else {
            sleep.saturating_sub(Duration::from_millis(2))
        }
        .clamp(TICK / 2, TICK * 3 / 2);
        match t {
            Tick::Idle => {}
            Tick::Stop => return Ok(()),
            Tick::Job => {
                let (job, surface) = broadcast_job(comm, None)
                    .map_err(|message| PoolError::Message { rank: comm.rank(), message })?
                    .ok_or_else(|| PoolError::Message {
                        rank: comm.rank(),
                        message: "an empty job message".into(),
                    })?;
                let _ = run_parallel(comm, args, &job, &surface, &Silent);
            }
        }
    }
}

/// The control thread on rank 0: lease, run serial jobs itself (no MPI), hand parallel jobs
/// to the main thread, report every end to the server.
fn control(
    mut leader: leader::Leader,
    args: &PoolArgs,
    world: usize,
    to_main: Sender<ToMain>,
    outcomes: Receiver<Outcome>,
) -> Result<(), PoolError> {
    let mut done = 0;
    let result = loop {
        if args.max_jobs.is_some_and(|m| done >= m) {
            break Ok(());
        }
        let job = match leader.next_job() {
            Ok(Some(j)) => j,
            Ok(None) => break Ok(()),
            Err(e) => break Err(e),
        };
        done += 1;
        let (a, surface) = job.assignment();
        let ranks = a.spec.fibers.as_ref().map_or(1, |f| f.ranks_needed());
        if ranks > world {
            let msg = format!("the job needs {ranks} ranks, this pool has {world}");
            leader.fail_setup(&a, "pool_too_small", &msg);
            continue;
        }
        let running = leader.start(&a);
        let outcome = if ranks <= 1 {
            run_serial(args, &a, &surface, &running.progress())
        } else {
            let msg = ToMain::Parallel(Box::new(ParallelJob {
                job: a.clone(),
                surface,
                progress: running.progress(),
            }));
            if to_main.send(msg).is_err() {
                break Ok(());
            }
            match outcomes.recv() {
                Ok(o) => o,
                Err(_) => break Ok(()),
            }
        };
        match outcome {
            Outcome::Ran(result, dir) => {
                leader.finish(running, result);
                drop(dir);
            }
            Outcome::Setup(msg) => leader.fail_running(running, "pool_setup", &msg),
        }
    };
    let _ = to_main.send(ToMain::Stop);
    result
}

/// A job that needs one rank, on the control thread of rank 0 with a single-rank
/// communicator (the other ranks keep sleeping).
fn run_serial(args: &PoolArgs, a: &Assignment, surface: &[u8], p: &dyn Progress) -> Outcome {
    let dir = match JobDir::with_surface(args.work_dir.as_deref(), &a.job_id, 0, surface) {
        Ok(d) => d,
        Err(e) => return Outcome::Setup(e),
    };
    let mut spec = a.spec.clone();
    spec.surface = JobDir::SURFACE.into();
    let result =
        crate::job::run_job(&spec, dir.path(), &dir.path().join("out"), p, &comm::SingleRank);
    Outcome::Ran(result, dir)
}

/// A parallel job on every rank of the world (collective): each rank's own directory with the
/// surface, one output directory for all — rank 0's, as the parallel writer puts every rank's
/// fibers into the same files (so `--work-dir` must be shared by the ranks' hosts) — an
/// agreement that all could set up, then the dispatcher. Ranks the job does not need only take
/// part in its agreement.
fn run_parallel(
    comm: &dyn Comm,
    args: &PoolArgs,
    a: &Assignment,
    surface: &[u8],
    p: &dyn Progress,
) -> Outcome {
    let dir = JobDir::with_surface(args.work_dir.as_deref(), &a.job_id, comm.rank(), surface);
    let root_out = match (&dir, comm.rank()) {
        (Ok(d), 0) => {
            let out = d.path().join("out");
            std::fs::create_dir_all(&out).map(|_| out.to_string_lossy().into_owned())
        }
        _ => Ok(String::new()),
    };
    let out = PathBuf::from(comm::broadcast_string(comm, 0, root_out.as_deref().unwrap_or("")));
    let setup = match (&dir, root_out) {
        (Err(e), _) => Err(e.clone()),
        (Ok(_), Err(e)) => Err(format!("cannot create {}: {e}", out.display())),
        (Ok(_), Ok(_)) if out.as_os_str().is_empty() => {
            Err("rank 0 has no output directory".into())
        }
        (Ok(_), Ok(_)) if !out.is_dir() => {
            Err(format!("rank 0's output directory {} is not visible here", out.display()))
        }
        (Ok(_), Ok(_)) => Ok(()),
    };
    if let Err(errors) = comm::agree(comm, setup) {
        let msg = errors.iter().map(|(r, e)| format!("rank {r}: {e}")).collect::<Vec<_>>();
        return Outcome::Setup(msg.join("; "));
    }
    let Ok(dir) = dir else {
        return Outcome::Setup("unreachable: agreed on a failed setup".into());
    };
    let mut spec = a.spec.clone();
    spec.surface = JobDir::SURFACE.into();
    let result = crate::job::run_job(&spec, dir.path(), &out, p, comm);
    Outcome::Ran(result, dir)
}

/// Rank 0's job (or `None`: stop) on every rank, with the surface bytes. The message is the
/// JSON assignment's length (8 bytes, little endian), the JSON, then the surface.
fn broadcast_job(
    comm: &dyn Comm,
    job: Option<(Assignment, Vec<u8>)>,
) -> Result<Option<(Assignment, Vec<u8>)>, String> {
    let mut bytes = Vec::new();
    if let Some((a, surface)) = job {
        let json = serde_json::to_vec(&a).map_err(|e| e.to_string())?;
        bytes.extend_from_slice(&(json.len() as u64).to_le_bytes());
        bytes.extend_from_slice(&json);
        bytes.extend_from_slice(&surface);
    }
    comm.broadcast(0, &mut bytes);
    if bytes.is_empty() {
        return Ok(None);
    }
    let n = bytes
        .get(..8)
        .map(|b| u64::from_le_bytes(b.try_into().unwrap_or([0; 8])) as usize)
        .filter(|&n| 8 + n <= bytes.len())
        .ok_or_else(|| format!("{} bytes, no complete header", bytes.len()))?;
    let a: Assignment = serde_json::from_slice(&bytes[8..8 + n]).map_err(|e| e.to_string())?;
    Ok(Some((a, bytes[8 + n..].to_vec())))
}

/// Rank 0 needs a runtime for its HTTP calls; every rank needs one to catch SIGTERM (mpirun
/// forwards it to all ranks; a rank it killed would take the world down uncleanly).
fn runtime(rank: usize) -> Result<tokio::runtime::Runtime, PoolError> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(if rank == 0 { 2 } else { 1 })
        .thread_name("pool-http")
        .enable_all()
        .build()
        .map_err(PoolError::Runtime)
}

fn watch_sigterm(rt: &tokio::runtime::Runtime, flag: Arc<AtomicBool>) {
    rt.spawn(async move {
        use tokio::signal::unix::{SignalKind, signal};
        let (Ok(mut term), Ok(mut int)) =
            (signal(SignalKind::terminate()), signal(SignalKind::interrupt()))
        else {
            return;
        };
        loop {
            tokio::select! {
                _ = term.recv() => {}
                _ = int.recv() => {}
            }
            flag.store(true, Ordering::SeqCst);
        }
    });
}

/// The host name (`/etc/hostname`, else `$HOSTNAME`, else `localhost`).
pub(crate) fn host_name() -> String {
    std::fs::read_to_string("/etc/hostname")
        .ok()
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty())
        .or_else(|| std::env::var("HOSTNAME").ok())
        .unwrap_or_else(|| "localhost".into())
}

/// Job directories of this host start with this, then the process id.
fn dir_prefix() -> String {
    let host: String = host_name()
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() || c == '-' { c } else { '_' })
        .collect();
    format!("myomesh-pool-{host}-")
}

/// Removes the job directories a pool of this host left behind when it was killed (its
/// process is gone); directories of other hosts sharing `base` are left alone.
fn remove_stale_dirs(base: Option<&Path>) {
    let base = base.map(Path::to_path_buf).unwrap_or_else(std::env::temp_dir);
    let prefix = dir_prefix();
    let Ok(entries) = std::fs::read_dir(&base) else { return };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let Some(pid) = name.strip_prefix(&prefix).and_then(|r| r.split('-').next()) else {
            continue;
        };
        let alive = pid.parse::<u32>().is_ok_and(|p| Path::new(&format!("/proc/{p}")).exists());
        if !alive && pid.parse::<u32>().is_ok() {
            let _ = std::fs::remove_dir_all(e.path());
        }
    }
}

/// A job's temporary directory on one rank, removed when the job is over.
#[derive(Debug)]
struct JobDir(PathBuf);

impl JobDir {
    /// The surface's file name inside the directory (the spec's `surface` points there).
    const SURFACE: &'static str = "surface.stl";

    /// A fresh directory holding the surface bytes; the error says which rank failed how.
    fn with_surface(
        base: Option<&Path>,
        job_id: &str,
        rank: usize,
        surface: &[u8],
    ) -> Result<JobDir, String> {
        let dir = JobDir::create(base, job_id, rank).map_err(|e| format!("job directory: {e}"))?;
        std::fs::write(dir.path().join(JobDir::SURFACE), surface)
            .map_err(|e| format!("cannot write the surface into {}: {e}", dir.path().display()))?;
        Ok(dir)
    }

    fn create(base: Option<&Path>, job_id: &str, rank: usize) -> std::io::Result<JobDir> {
        let base = base.map(Path::to_path_buf).unwrap_or_else(std::env::temp_dir);
        let safe: String = job_id
            .chars()
            .map(|c| if c.is_ascii_alphanumeric() || c == '-' { c } else { '_' })
            .collect();
        let dir = base.join(format!("{}{}-r{rank}-{safe}", dir_prefix(), std::process::id()));
        if dir.exists() {
            std::fs::remove_dir_all(&dir)?;
        }
        std::fs::create_dir_all(&dir)?;
        Ok(JobDir(dir))
    }
    fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for JobDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_job_message_round_trips_through_a_single_rank_broadcast() {
        let a = Assignment { job_id: "j1".into(), attempt: 2, spec: JobSpec::new("s1") };
        let got = broadcast_job(&comm::SingleRank, Some((a, b"solid x".to_vec()))).unwrap();
        let (b, bytes) = got.unwrap();
        assert_eq!((b.job_id.as_str(), b.attempt, b.spec.surface.as_str()), ("j1", 2, "s1"));
        assert_eq!(bytes, b"solid x");
        assert!(broadcast_job(&comm::SingleRank, None).unwrap().is_none());
    }

    #[test]
    fn stale_job_dirs_of_dead_pools_are_removed() {
        let base = std::env::temp_dir().join(format!("myomesh-pool-stale-{}", std::process::id()));
        std::fs::create_dir_all(&base).unwrap();
        // No process has pid 4000000000 (above the kernel's pid_max).
        let dead = base.join(format!("{}4000000000-r0-job", dir_prefix()));
        let live = base.join(format!("{}{}-r0-job", dir_prefix(), std::process::id()));
        let other = base.join("myomesh-pool-otherhost-4000000000-r0-job");
        for d in [&dead, &live, &other] {
            std::fs::create_dir_all(d).unwrap();
        }
        remove_stale_dirs(Some(&base));
        let left = (dead.exists(), live.exists(), other.exists());
        std::fs::remove_dir_all(&base).unwrap();
        assert_eq!(left, (false, true, true));
    }

    #[test]
    fn job_dirs_are_removed() {
        let d = JobDir::create(None, "a/b", 3).unwrap();
        let p = d.path().to_path_buf();
        assert!(p.is_dir() && !p.to_string_lossy().contains("a/b"));
        drop(d);
        assert!(!p.exists());
    }
}
