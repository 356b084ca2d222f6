//! Slurm auto-allocation (off by default): when queued jobs need more ranks than any live
//! pool has, submit the pool batch script for that many ranks, at most once per cooldown.
//!
//! A pool is live while it calls the server (every lease poll touches it) within
//! `max_lease_wait_seconds + lease_seconds`. The submission is
//! `COMMAND --ntasks=N SCRIPT` with `MYOMESH_SERVER` and `MYOMESH_TOKEN_FILE` in the
//! environment, which `deploy/slurm/myomesh-pool.sbatch` reads.

use std::time::Duration;

use myomesh_proto::api::PoolInfo;

use crate::app::AppState;
use crate::config::AutoscaleConfig;
use crate::store::queries::{self as q, now};

/// The ranks of the pool to start, if one is needed: the most ranks a queued job needs, when
/// no live pool has that many.
pub fn needed_ranks(queued: &[usize], pools: &[PoolInfo], live_after: f64) -> Option<usize> {
    let need = queued.iter().copied().max()?;
    let have =
        pools.iter().filter(|p| p.last_seen >= live_after).map(|p| p.ranks).max().unwrap_or(0);
    (need > have).then_some(need)
}

/// Checks every `sweep_seconds` and submits when needed, until shutdown.
pub fn spawn(state: AppState, cfg: AutoscaleConfig) -> tokio::task::JoinHandle<()> {
    tokio::spawn(async move {
        let period = Duration::from_secs_f64(state.config.sweep_seconds);
        let window = state.config.max_lease_wait_seconds + state.config.lease_seconds;
        let mut last_submit: Option<f64> = None;
        let stop = state.shutdown_signal();
        tokio::pin!(stop);
        loop {
            tokio::select! {
                _ = &mut stop => break,
                _ = tokio::time::sleep(period) => {}
            }
            let t = now();
            if last_submit.is_some_and(|l| t - l < cfg.cooldown_seconds) {
                continue;
            }
            let read = state
                .scheduler
                .store()
                .call(|c| {
                    let queued: Vec<usize> =
                        q::jobs_in(c, &[myomesh_proto::api::JobState::Queued])?
                            .iter()
                            .map(|r| r.info.ranks)
                            .collect();
                    Ok((queued, q::pools(c)?))
                })
                .await;
            let Ok((queued, pools)) = read else { continue };
            if let Some(ranks) = needed_ranks(&queued, &pools, t - window) {
                last_submit = Some(t);
                submit(&cfg, ranks).await;
            }
        }
    })
}

async fn submit(cfg: &AutoscaleConfig, ranks: usize) {
    let out = tokio::process::Command::new(&cfg.command)
        .arg(format!("--ntasks={ranks}"))
        .arg(&cfg.sbatch)
        .env("MYOMESH_SERVER", &cfg.server_url)
        .env("MYOMESH_TOKEN_FILE", &cfg.token_file)
        .stdin(std::process::Stdio::null())
        .output()
        .await;
    match out {
        Ok(o) if o.status.success() => {
            tracing::info!(ranks, output = %String::from_utf8_lossy(&o.stdout).trim(), "autoscale: submitted a pool")
        }
        Ok(o) => {
            tracing::error!(ranks, status = ?o.status, stderr = %String::from_utf8_lossy(&o.stderr).trim(), "autoscale: submission failed")
        }
        Err(e) => {
            tracing::error!(ranks, error = %e, command = %cfg.command, "autoscale: cannot run the submit command")
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pool(ranks: usize, last_seen: f64) -> PoolInfo {
        PoolInfo { id: "p".into(), name: "p".into(), ranks, last_seen, job: None }
    }

    #[test]
    fn a_pool_is_needed_when_no_live_pool_fits() {
        assert_eq!(needed_ranks(&[], &[], 0.0), None);
        assert_eq!(needed_ranks(&[1, 8], &[], 0.0), Some(8));
        assert_eq!(needed_ranks(&[1, 8], &[pool(8, 10.0)], 5.0), None);
        assert_eq!(
            needed_ranks(&[1, 8], &[pool(8, 1.0)], 5.0),
            Some(8),
            "a silent pool does not count"
        );
        assert_eq!(needed_ranks(&[64], &[pool(8, 10.0)], 5.0), Some(64));
    }
}
