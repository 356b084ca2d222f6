//! The embedded local pool: `mpirun --oversubscribe -n N myomesh-worker pool --server URL
//! --token-file DATA/worker.token`, restarted with back-off when it exits, stopped on shutdown
//! (SIGTERM to its process group, SIGKILL after a grace period).
//!
//! The worker binary is `$MYOMESH_WORKER_BIN`, else `myomesh-worker` beside the server's own
//! executable; mpirun is `$MYOMESH_MPIRUN`, else `mpirun` from `PATH`.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use tokio::process::{Child, Command};

/// What to start.
#[derive(Debug, Clone)]
pub struct LocalPoolParams {
    pub ranks: usize,
    /// The server's URL as the pool reaches it.
    pub server: String,
    pub token_file: PathBuf,
}

/// Restart delays grow from this to [`MAX_BACKOFF`] and reset after [`HEALTHY_RUN`].
const MIN_BACKOFF: Duration = Duration::from_secs(1);
const MAX_BACKOFF: Duration = Duration::from_secs(30);
const HEALTHY_RUN: Duration = Duration::from_secs(60);
/// Time between SIGTERM and SIGKILL at shutdown.
const STOP_GRACE: Duration = Duration::from_secs(5);

/// The worker binary the pool runs.
pub fn worker_binary() -> PathBuf {
    if let Some(p) = std::env::var_os("MYOMESH_WORKER_BIN") {
        return PathBuf::from(p);
    }
    let dir = std::env::current_exe().ok().and_then(|e| e.parent().map(|d| d.to_path_buf()));
    dir.unwrap_or_default().join("myomesh-worker")
}

fn command(p: &LocalPoolParams) -> Command {
    let mpirun = std::env::var_os("MYOMESH_MPIRUN").unwrap_or_else(|| "mpirun".into());
    let mut cmd = Command::new(mpirun);
    cmd.arg("--oversubscribe")
        .arg("-n")
        .arg(p.ranks.to_string())
        .arg(worker_binary())
        .arg("pool")
        .arg("--server")
        .arg(&p.server)
        .arg("--token-file")
        .arg(&p.token_file)
        .env("OMPI_ALLOW_RUN_AS_ROOT", "1")
        .env("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1")
        .env("OMPI_MCA_rmaps_base_oversubscribe", "1")
        .stdin(std::process::Stdio::null())
        .process_group(0);
    cmd
}

/// Supervises the pool until `stop` resolves, then stops it.
pub async fn supervise(p: LocalPoolParams, stop: impl Future<Output = ()>) {
    tokio::pin!(stop);
    let mut backoff = MIN_BACKOFF;
    loop {
        let started = Instant::now();
        match command(&p).spawn() {
            Ok(mut child) => {
                tracing::info!(ranks = p.ranks, pid = child.id(), "local pool started");
                tokio::select! {
                    status = child.wait() => {
                        tracing::warn!(?status, "local pool exited; restarting");
                    }
                    _ = &mut stop => {
                        terminate(&mut child).await;
                        return;
                    }
                }
            }
            Err(e) => tracing::error!(error = %e, "cannot start the local pool (mpirun)"),
        }
        if started.elapsed() > HEALTHY_RUN {
            backoff = MIN_BACKOFF;
        }
        tokio::select! {
            _ = tokio::time::sleep(backoff) => {}
            _ = &mut stop => return,
        }
        backoff = (backoff * 2).min(MAX_BACKOFF);
    }
}

/// SIGTERM to the process group, SIGKILL after the grace period.
async fn terminate(child: &mut Child) {
    let Some(pid) = child.id() else { return };
    signal_group(pid, "TERM");
    if tokio::time::timeout(STOP_GRACE, child.wait()).await.is_err() {
        signal_group(pid, "KILL");
        let _ = child.wait().await;
    }
    tracing::info!("local pool stopped");
}

/// `kill -SIG -- -PGID`: the crate forbids unsafe code, so no libc call.
fn signal_group(pgid: u32, signal: &str) {
    let status = std::process::Command::new("kill")
        .arg(format!("-{signal}"))
        .arg("--")
        .arg(format!("-{pgid}"))
        .status();
    if let Err(e) = status {
        tracing::error!(error = %e, "cannot signal the local pool");
    }
}
