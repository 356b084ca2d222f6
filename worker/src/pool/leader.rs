//! Rank 0's side of a pool: registration, the lease loop, the surface download, and the end of
//! every job (artifacts, complete or fail). Every call is retried with back-off while the
//! server is away; nothing here touches MPI.

use super::backoff::Backoff;
use super::http::{CallError, WorkerApi};
use super::keeper::{self, Batch, JobFlags, KeeperParams, PoolProgress};
use super::{Assignment, PoolArgs, PoolError};
use crate::job::JobError;
use myomesh_proto::api::{
    Complete, Fail, FailureKind, JobFailure, Lease, PoolRegister, PoolRegistered,
};
use sha2::{Digest, Sha256};
use std::future::Future;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use tokio::runtime::Handle;
use tokio::sync::watch;

/// Rank 0's state between jobs.
#[derive(Debug)]
pub struct Leader {
    api: WorkerApi,
    rt: Handle,
    shutdown: Arc<AtomicBool>,
    register: PoolRegister,
    pool: Option<PoolRegistered>,
    poll: Duration,
    current: Option<Lease>,
}

/// A leased job with its surface, ready to be broadcast.
#[derive(Debug)]
pub struct LeasedJob {
    lease: Lease,
    surface: Vec<u8>,
}

impl LeasedJob {
    pub(super) fn assignment(self) -> (Assignment, Vec<u8>) {
        let a = Assignment {
            job_id: self.lease.job_id,
            attempt: self.lease.attempt,
            spec: self.lease.spec,
        };
        (a, self.surface)
    }
}

/// A job while it runs: what the pipeline reports to, and the keeper task that relays it.
#[derive(Debug)]
pub struct Running {
    lease_id: String,
    job_id: String,
    progress: PoolProgress,
    stop: watch::Sender<bool>,
    keeper: tokio::task::JoinHandle<()>,
    started: Instant,
}

impl Running {
    pub fn progress(&self) -> PoolProgress {
        self.progress.clone()
    }
}

impl Leader {
    pub(super) fn new(
        args: &PoolArgs,
        ranks: usize,
        rt: Handle,
        shutdown: Arc<AtomicBool>,
    ) -> Result<Leader, PoolError> {
        let token = std::fs::read_to_string(&args.token_file)
            .map_err(|source| PoolError::Token { path: args.token_file.clone(), source })?;
        let poll = Duration::from_secs(args.poll_seconds.clamp(1, 60));
        let api = WorkerApi::new(&args.server, &token, poll)?;
        let name = args.name.clone().unwrap_or_else(default_name);
        eprintln!("pool {name}: {ranks} ranks, server {}", args.server);
        Ok(Leader {
            api,
            rt,
            shutdown,
            register: PoolRegister { name, ranks, previous_id: None },
            pool: None,
            poll,
            current: None,
        })
    }

    pub fn log(&self, job: &str, msg: &str) {
        let pool = self.pool.as_ref().map_or("-", |p| p.pool_id.as_str());
        eprintln!("pool {pool} job {job}: {msg}");
    }

    /// The next job, waiting as long as it takes; `None` once SIGTERM came. Fails only when
    /// the server refuses the pool (a wrong token).
    pub fn next_job(&mut self) -> Result<Option<LeasedJob>, PoolError> {
        let mut backoff = Backoff::default();
        loop {
            if self.shutdown.load(Ordering::SeqCst) {
                return Ok(None);
            }
            let pool_id = match self.ensure_registered()? {
                Some(p) => p,
                None => return Ok(None),
            };
            let (api, poll) = (self.api.clone(), self.poll);
            let answer = self.block_on(async move { api.lease(&pool_id, poll).await });
            match answer {
                None => return Ok(None),
                Some(Ok(None)) => backoff.reset(),
                Some(Ok(Some(lease))) => {
                    backoff.reset();
                    self.log(&lease.job_id, &format!("leased (attempt {})", lease.attempt));
                    if let Some(surface) = self.fetch_surface(&lease) {
                        self.current = Some(lease.clone());
                        return Ok(Some(LeasedJob { lease, surface }));
                    }
                }
                Some(Err(CallError::UnknownPool)) => {
                    let old = self.pool.take().map(|p| p.pool_id);
                    eprintln!("pool {old:?}: the server lost the pool; registering again");
                    self.register.previous_id = old;
                }
                Some(Err(e @ CallError::Rejected { .. })) => return Err(e.into()),
                Some(Err(e)) => {
                    if backoff.failures() == 0 {
                        eprintln!("pool: lease: {e}; retrying");
                    }
                    let d = backoff.next_delay();
                    self.block_on(tokio::time::sleep(d));
                }
            }
        }
    }

    /// The pool's id, registering (again) first if needed; `None` on shutdown.
    fn ensure_registered(&mut self) -> Result<Option<String>, PoolError> {
        if let Some(p) = &self.pool {
            return Ok(Some(p.pool_id.clone()));
        }
        let (api, body) = (self.api.clone(), self.register.clone());
        let flag = self.shutdown.clone();
        let r = self.rt.block_on(retry(&flag, "register", || api.register(&body)));
        match r {
            Ok(p) => {
                eprintln!(
                    "pool {}: registered as {:?} ({} ranks; heartbeat {} s, lease {} s)",
                    p.pool_id,
                    self.register.name,
                    self.register.ranks,
                    p.heartbeat_seconds,
                    p.lease_seconds
                );
                self.register.previous_id = Some(p.pool_id.clone());
                let id = p.pool_id.clone();
                self.pool = Some(p);
                Ok(Some(id))
            }
            Err(CallError::Unavailable(_)) => Ok(None),
            Err(e) => Err(e.into()),
        }
    }

    /// The lease's surface with its sha256 checked; `None` (job reported or dropped) if it
    /// cannot be had.
    fn fetch_surface(&mut self, lease: &Lease) -> Option<Vec<u8>> {
        for _ in 0..3 {
            let (api, id) = (self.api.clone(), lease.lease_id.clone());
            let flag = self.shutdown.clone();
            match self.rt.block_on(retry(&flag, "surface", || api.surface(&id))) {
                Ok(bytes) if hex::encode(Sha256::digest(&bytes)) == lease.surface_sha256 => {
                    return Some(bytes);
                }
                Ok(bytes) => self.log(
                    &lease.job_id,
                    &format!("surface download: sha256 mismatch ({} bytes); again", bytes.len()),
                ),
                Err(e) => {
                    self.log(&lease.job_id, &format!("surface download: {e}; dropping the job"));
                    return None;
                }
            }
        }
        let failure = JobFailure {
            kind: FailureKind::SystemError,
            code: "surface_checksum".into(),
            message: "the surface's bytes did not match their sha256 three times".into(),
        };
        self.report_failure(&lease.lease_id, &lease.job_id, failure);
        None
    }

    /// The job begins: the keeper starts heart-beating and relaying progress.
    pub(super) fn start(&mut self, a: &Assignment) -> Running {
        let lease_id = self.current.as_ref().map(|l| l.lease_id.clone()).unwrap_or_default();
        let batch = Arc::new(Batch::new(a.spec.fibers.is_some()));
        let flags = Arc::new(JobFlags::default());
        let (stop, stop_rx) = watch::channel(false);
        let params = self.keeper_params();
        let log = format!(
            "pool {} job {}",
            self.pool.as_ref().map_or("-", |p| p.pool_id.as_str()),
            a.job_id
        );
        let keeper = self.rt.spawn(keeper::keep(
            self.api.clone(),
            lease_id.clone(),
            batch.clone(),
            flags.clone(),
            params,
            stop_rx,
            log,
        ));
        // SIGTERM reaches the pipeline through the same flag as a cancellation.
        let (shutdown, f) = (self.shutdown.clone(), flags.clone());
        self.rt.spawn(async move {
            while !f.cancelled() {
                if shutdown.load(Ordering::SeqCst) {
                    f.cancel.store(true, Ordering::SeqCst);
                }
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
        });
        self.log(&a.job_id, &format!("running ({} ranks needed)", job_ranks(a)));
        Running {
            lease_id,
            job_id: a.job_id.clone(),
            progress: PoolProgress { batch, flags },
            stop,
            keeper,
            started: Instant::now(),
        }
    }

    fn keeper_params(&self) -> KeeperParams {
        let (hb, lease) =
            self.pool.as_ref().map_or((5.0, 30.0), |p| (p.heartbeat_seconds, p.lease_seconds));
        let heartbeat = hb.min(lease / 3.0).clamp(0.2, 60.0);
        KeeperParams {
            flush: Duration::from_millis(250),
            heartbeat: Duration::from_secs_f64(heartbeat),
        }
    }

    /// The job is over on all ranks: upload and complete, or report the failure; a lost or
    /// cancelled lease only ends the keeper.
    pub(super) fn finish(&mut self, run: Running, result: Result<Vec<PathBuf>, JobError>) {
        self.current = None;
        let seconds = run.started.elapsed().as_secs_f64();
        let flags = run.progress.flags.clone();
        run.progress.batch.finish();
        // On SIGTERM a job that still finished is delivered (the pipeline's stages may not
        // stop early); one that stopped is abandoned and the server requeues it.
        let shutting = self.shutdown.load(Ordering::SeqCst);
        let finished_anyway = shutting && !flags.lost() && !flags.server_cancel() && result.is_ok();
        if flags.cancelled() && !finished_anyway {
            self.stop_keeper(run.stop, run.keeper);
            let why = if flags.lost() {
                "the lease was lost; result dropped"
            } else if self.shutdown.load(Ordering::SeqCst) {
                "abandoned on SIGTERM; the server requeues it when the lease expires"
            } else {
                "cancelled"
            };
            self.log(&run.job_id, &format!("{why} after {seconds:.2} s"));
            return;
        }
        match result {
            Ok(files) => {
                // The last stage events go out before the artifacts appear (SSE order).
                let t0 = Instant::now();
                while !run.progress.batch.is_empty() && t0.elapsed() < Duration::from_secs(2) {
                    std::thread::sleep(Duration::from_millis(20));
                }
                let uploaded = self.upload_all(&run.lease_id, &run.job_id, &files);
                self.stop_keeper(run.stop, run.keeper);
                let names = match uploaded {
                    Uploaded::All(names) => names,
                    Uploaded::Dropped => return,
                    Uploaded::Refused(failure) => {
                        self.log(&run.job_id, &format!("upload refused: {}", failure.message));
                        return self.report_failure(&run.lease_id, &run.job_id, failure);
                    }
                };
                let (api, id) = (self.api.clone(), run.lease_id.clone());
                let body = Complete { artifacts: names.clone() };
                let flag = self.shutdown.clone();
                match self.rt.block_on(retry(&flag, "complete", || api.complete(&id, &body))) {
                    Ok(_) => self.log(
                        &run.job_id,
                        &format!("succeeded in {seconds:.2} s, {} artifacts", names.len()),
                    ),
                    Err(e) => self.log(&run.job_id, &format!("complete: {e}")),
                }
            }
            Err(e) => {
                self.stop_keeper(run.stop, run.keeper);
                let failure = JobFailure {
                    kind: if e.is_user_error() {
                        FailureKind::UserError
                    } else {
                        FailureKind::SystemError
                    },
                    code: failure_code(&e).into(),
                    message: e.to_string(),
                };
                self.log(&run.job_id, &format!("failed after {seconds:.2} s: {e}"));
                self.report_failure(&run.lease_id, &run.job_id, failure);
            }
        }
    }

    /// The pool cannot run the job at all (too few ranks): the machine's fault.
    pub(super) fn fail_setup(&mut self, a: &Assignment, code: &str, message: &str) {
        let lease_id = self.current.take().map(|l| l.lease_id).unwrap_or_default();
        self.log(&a.job_id, &format!("cannot run: {message}"));
        let failure = JobFailure {
            kind: FailureKind::SystemError,
            code: code.into(),
            message: message.into(),
        };
        self.report_failure(&lease_id, &a.job_id, failure);
    }

    /// A rank could not set the running job up (its disk): the machine's fault.
    pub(super) fn fail_running(&mut self, run: Running, code: &str, message: &str) {
        self.current = None;
        self.stop_keeper(run.stop, run.keeper);
        self.log(&run.job_id, &format!("setup failed: {message}"));
        let failure = JobFailure {
            kind: FailureKind::SystemError,
            code: code.into(),
            message: message.into(),
        };
        self.report_failure(&run.lease_id, &run.job_id, failure);
    }

    fn report_failure(&mut self, lease_id: &str, job_id: &str, failure: JobFailure) {
        let (api, id, body) = (self.api.clone(), lease_id.to_string(), Fail { failure });
        let flag = self.shutdown.clone();
        if let Err(e) = self.rt.block_on(retry(&flag, "fail", || api.fail(&id, &body))) {
            self.log(job_id, &format!("fail: {e}"));
        }
    }

    /// Every file as an artifact named by its file name (in order, once per name).
    fn upload_all(&self, lease_id: &str, job_id: &str, files: &[PathBuf]) -> Uploaded {
        let mut names = Vec::new();
        for f in files {
            let Some(name) = f.file_name().map(|n| n.to_string_lossy().into_owned()) else {
                continue;
            };
            if names.contains(&name) {
                continue;
            }
            let (api, id, n, p) = (self.api.clone(), lease_id.to_string(), name.clone(), f.clone());
            let flag = self.shutdown.clone();
            let r = self.rt.block_on(retry(&flag, "upload", || api.upload(&id, &n, &p)));
            match r {
                Ok(info) => names.push(info.name),
                Err(e @ CallError::Rejected { .. }) => {
                    return Uploaded::Refused(JobFailure {
                        kind: FailureKind::SystemError,
                        code: "artifact_rejected".into(),
                        message: format!("{name}: {e}"),
                    });
                }
                Err(e) => {
                    self.log(job_id, &format!("upload of {name}: {e}; result dropped"));
                    return Uploaded::Dropped;
                }
            }
        }
        Uploaded::All(names)
    }

    /// Asks the keeper to send what is left and waits for it (a shutdown cuts this short).
    fn stop_keeper(&self, stop: watch::Sender<bool>, mut keeper: tokio::task::JoinHandle<()>) {
        let _ = stop.send(true);
        let flag = self.shutdown.clone();
        self.rt.block_on(async move {
            tokio::select! {
                _ = &mut keeper => {}
                _ = until(&flag) => keeper.abort(),
            }
        });
    }

    /// Runs `fut` unless SIGTERM comes first (`None`).
    fn block_on<T>(&self, fut: impl Future<Output = T>) -> Option<T> {
        let flag = self.shutdown.clone();
        self.rt.block_on(async move {
            tokio::select! {
                v = fut => Some(v),
                _ = until(&flag) => None,
            }
        })
    }
}

/// How the uploads of a job's files went.
#[derive(Debug)]
enum Uploaded {
    /// Every file, by artifact name.
    All(Vec<String>),
    /// The lease was lost or the pool shuts down: nothing to report.
    Dropped,
    /// The server refused a file: the job fails.
    Refused(JobFailure),
}

/// Retries `call` while the server is unavailable, with back-off; a shutdown ends the
/// retries (the last error is returned).
async fn retry<T, F, Fut>(shutdown: &AtomicBool, what: &str, mut call: F) -> Result<T, CallError>
where
    F: FnMut() -> Fut,
    Fut: Future<Output = Result<T, CallError>>,
{
    let mut backoff = Backoff::default();
    loop {
        match call().await {
            Err(e) if e.is_transient() && !shutdown.load(Ordering::SeqCst) => {
                if backoff.failures() % 20 == 0 {
                    eprintln!("pool: {what}: {e}; retrying");
                }
                let d = backoff.next_delay();
                tokio::select! {
                    _ = tokio::time::sleep(d) => {}
                    _ = until(shutdown) => {}
                }
            }
            r => return r,
        }
    }
}

/// Resolves once `flag` is set.
async fn until(flag: &AtomicBool) {
    while !flag.load(Ordering::SeqCst) {
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// Ranks the job needs, for the log.
fn job_ranks(a: &Assignment) -> usize {
    a.spec.fibers.as_ref().map_or(1, |f| f.ranks_needed())
}

/// A stable snake_case code for a failed job: the pipeline's error class.
pub fn failure_code(e: &JobError) -> &'static str {
    match e {
        JobError::Spec(_) => "invalid_spec",
        JobError::Stl(_) => "invalid_stl",
        JobError::Surface(_) => "surface",
        JobError::Mesh(_) => "mesh",
        JobError::Fibers(_) => "fibers",
        JobError::Prepare(_) => "prepare",
        JobError::Spline(_) => "spline",
        JobError::Layers(_) | JobError::TendonOverlap { .. } => "layers",
        JobError::Write { .. } => "write",
        JobError::TooFewRanks { .. } => "too_few_ranks",
        JobError::Ranks(_) => "rank_failure",
    }
}

/// Host name, Slurm job (if any) and process id.
fn default_name() -> String {
    let host = super::host_name();
    match std::env::var("SLURM_JOB_ID") {
        Ok(j) => format!("{host}-slurm{j}-{}", std::process::id()),
        Err(_) => format!("{host}-{}", std::process::id()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn retry_gives_up_on_refusals_and_on_shutdown() {
        let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
        let flag = AtomicBool::new(false);
        let mut n = 0;
        let r: Result<(), _> = rt.block_on(retry(&flag, "t", || {
            n += 1;
            let k = n;
            async move {
                if k < 3 {
                    Err(CallError::Unavailable("down".into()))
                } else {
                    Err(CallError::LeaseLost)
                }
            }
        }));
        assert_eq!((r, n), (Err(CallError::LeaseLost), 3));
        flag.store(true, Ordering::SeqCst);
        let r: Result<(), _> =
            rt.block_on(retry(&flag, "t", || async { Err(CallError::Unavailable("x".into())) }));
        assert!(matches!(r, Err(CallError::Unavailable(_))));
    }
}
