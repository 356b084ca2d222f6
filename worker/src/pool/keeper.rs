//! Rank 0's link to the server while a job runs: the [`Progress`] the pipeline reports to
//! (batched into `events` calls), and the keeper task that sends those batches, renews the
//! lease when there is nothing to say, and raises the cancel flag when the server says so or
//! the lease is lost.

use super::backoff::Backoff;
use super::http::{CallError, WorkerApi};
use crate::progress::{Progress, Stage};
use myomesh_proto::api::{EventKind, WorkerEvents};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::sync::watch;

/// What the keeper learned about the job, read by the pipeline and the pool loop.
#[derive(Debug, Default)]
pub struct JobFlags {
    /// Stop the job: the user cancelled it, the lease is lost or the pool shuts down.
    pub cancel: AtomicBool,
    /// The server no longer knows the lease as ours: drop the result.
    pub lost: AtomicBool,
    /// The server said `cancel: true` (as opposed to the pool shutting down).
    pub server_cancel: AtomicBool,
}

impl JobFlags {
    pub fn cancelled(&self) -> bool {
        self.cancel.load(Ordering::SeqCst)
    }
    pub fn lost(&self) -> bool {
        self.lost.load(Ordering::SeqCst)
    }
    pub fn server_cancel(&self) -> bool {
        self.server_cancel.load(Ordering::SeqCst)
    }
}

/// Events waiting to be sent, and what is needed to make them: the current stage and when it
/// began, the job's progress so far.
#[derive(Debug)]
pub struct Batch {
    state: Mutex<BatchState>,
}

#[derive(Debug)]
struct BatchState {
    pending: Vec<EventKind>,
    stage: Option<(Stage, Option<usize>, Instant)>,
    percent: f64,
    weights: &'static [(Stage, f64)],
    /// The parallel algorithm's current level and number of levels.
    level: Option<(usize, usize)>,
}

/// Share of a mesh job's time per stage, percent (measured on the biceps, 43 slices, 11×11).
const MESH_WEIGHTS: &[(Stage, f64)] = &[
    (Stage::Surface, 5.0),
    (Stage::Rings, 10.0),
    (Stage::Boundary, 5.0),
    (Stage::Slices, 45.0),
    (Stage::Stack, 5.0),
    (Stage::Quality, 5.0),
    (Stage::Output, 25.0),
];

/// Share of a fiber job's time per stage, percent (the flow solve and the tracing dominate).
const FIBER_WEIGHTS: &[(Stage, f64)] = &[
    (Stage::Surface, 2.0),
    (Stage::Rings, 2.0),
    (Stage::Boundary, 1.0),
    (Stage::Slices, 8.0),
    (Stage::Stack, 2.0),
    (Stage::Quality, 1.0),
    (Stage::Laplace, 30.0),
    (Stage::Trace, 40.0),
    (Stage::Fibers, 9.0),
    (Stage::Output, 5.0),
];

impl Batch {
    /// `fibers`: the job runs Alg. 2 (weights the stages for the progress percentage).
    pub fn new(fibers: bool) -> Batch {
        Batch {
            state: Mutex::new(BatchState {
                pending: Vec::new(),
                stage: None,
                percent: 0.0,
                weights: if fibers { FIBER_WEIGHTS } else { MESH_WEIGHTS },
                level: None,
            }),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, BatchState> {
        // A panic while holding the lock leaves plain data behind: keep using it.
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// `done` of `total` of `stage`: a `stage_start` (and the previous stage's `stage_end`)
    /// when the stage changes, and one `progress` event per stage and batch (later reports
    /// replace earlier ones that were not sent yet).
    pub fn report(&self, stage: Stage, done: usize, total: usize) {
        let mut s = self.lock();
        let level = s.level.map(|(l, _)| l);
        if s.stage.map(|(st, l, _)| (st, l)) != Some((stage, level)) {
            s.end_stage();
            s.stage = Some((stage, level, Instant::now()));
            s.pending.push(EventKind::StageStart { stage: stage.name().into(), level });
        }
        let percent = s.percent_at(stage, done, total);
        s.percent = s.percent.max(percent);
        let event = EventKind::Progress {
            stage: stage.name().into(),
            level,
            done: done as u64,
            total: total as u64,
            percent: s.percent,
        };
        match s.pending.last_mut() {
            Some(last @ EventKind::Progress { .. }) => *last = event,
            _ => s.pending.push(event),
        }
    }

    pub fn warn(&self, message: &str) {
        self.lock().pending.push(EventKind::Warning { message: message.into() });
    }

    /// The parallel algorithm's level `level` of `levels` begins: later events carry it, and
    /// the percentage gives level ℓ a share ∝ 8^ℓ (its ranks' work).
    pub fn level(&self, level: usize, levels: usize) {
        self.lock().level = Some((level, levels.max(level + 1)));
    }

    /// The job is over: close the last stage.
    pub fn finish(&self) {
        self.lock().end_stage();
    }

    /// Everything not sent yet, oldest first.
    pub fn take(&self) -> Vec<EventKind> {
        std::mem::take(&mut self.lock().pending)
    }

    /// Nothing is waiting to be sent.
    pub fn is_empty(&self) -> bool {
        self.lock().pending.is_empty()
    }

    /// A batch that could not be sent goes back in front of what came since.
    pub fn put_back(&self, mut events: Vec<EventKind>) {
        let mut s = self.lock();
        events.append(&mut s.pending);
        s.pending = events;
    }
}

impl BatchState {
    fn end_stage(&mut self) {
        if let Some((stage, level, start)) = self.stage.take() {
            self.pending.push(EventKind::StageEnd {
                stage: stage.name().into(),
                level,
                seconds: start.elapsed().as_secs_f64(),
            });
        }
    }

    /// The job's progress, percent: the weights of the stages before `stage` plus its share.
    /// Below 100 until the server marks the job done.
    fn percent_at(&self, stage: Stage, done: usize, total: usize) -> f64 {
        let sum: f64 = self.weights.iter().map(|w| w.1).sum();
        let Some(k) = self.weights.iter().position(|w| w.0 == stage) else {
            return self.percent;
        };
        let before: f64 = self.weights[..k].iter().map(|w| w.1).sum();
        let frac = if total == 0 { 1.0 } else { (done as f64 / total as f64).clamp(0.0, 1.0) };
        let within = (before + self.weights[k].1 * frac) / sum;
        let Some((level, levels)) = self.level else {
            return (100.0 * within).min(99.0);
        };
        // Level ℓ runs on 8^ℓ ranks with the same work each: its share of the job ∝ 8^ℓ.
        let share = |l: usize| 8f64.powi(l as i32);
        let all: f64 = (0..levels).map(share).sum();
        let done_levels: f64 = (0..level).map(share).sum();
        (100.0 * (done_levels + share(level) * within) / all).min(99.0)
    }
}

/// The pipeline's view of rank 0's link: reports go into the batch, `cancelled` reads the
/// flags the keeper sets.
#[derive(Debug, Clone)]
pub struct PoolProgress {
    pub batch: Arc<Batch>,
    pub flags: Arc<JobFlags>,
}

impl Progress for PoolProgress {
    fn report(&self, stage: Stage, done: usize, total: usize) {
        self.batch.report(stage, done, total);
    }
    fn warn(&self, message: &str) {
        self.batch.warn(message);
    }
    fn level(&self, level: usize, levels: usize) {
        self.batch.level(level, levels);
    }
    fn cancelled(&self) -> bool {
        self.flags.cancelled()
    }
}

/// How often the keeper talks to the server.
#[derive(Debug, Clone)]
pub struct KeeperParams {
    /// Events are sent at most this often (default 250 ms: live bars without flooding).
    pub flush: Duration,
    /// A heartbeat goes out when nothing was sent for this long (the server's
    /// `heartbeat_seconds`, at most a third of its `lease_seconds`).
    pub heartbeat: Duration,
}

/// Runs until `stop` turns true, then sends what is left (retrying while the server is away,
/// unless the lease is lost) and returns. Never fails: trouble ends up in the flags or the log.
pub async fn keep(
    api: WorkerApi,
    lease: String,
    batch: Arc<Batch>,
    flags: Arc<JobFlags>,
    params: KeeperParams,
    mut stop: watch::Receiver<bool>,
    log: String,
) {
    let mut backoff = Backoff::default();
    let mut last_contact = Instant::now();
    let mut wait = params.flush;
    loop {
        let stopping = *stop.borrow();
        if !stopping {
            tokio::select! {
                _ = tokio::time::sleep(wait) => {}
                _ = stop.changed() => {}
            }
        }
        let stopping = *stop.borrow();
        let events = batch.take();
        if events.is_empty() && stopping {
            return;
        }
        if events.is_empty() && last_contact.elapsed() < params.heartbeat {
            wait = params.flush;
            continue;
        }
        let reply = if events.is_empty() {
            api.heartbeat(&lease).await
        } else {
            api.events(&lease, &WorkerEvents { events: events.clone() }).await
        };
        match reply {
            Ok(r) => {
                if backoff.failures() > 0 {
                    eprintln!("{log}: the server answers again");
                }
                backoff.reset();
                last_contact = Instant::now();
                wait = params.flush;
                if r.cancel && !flags.server_cancel() {
                    eprintln!("{log}: cancelled by the server");
                    flags.server_cancel.store(true, Ordering::SeqCst);
                    flags.cancel.store(true, Ordering::SeqCst);
                }
            }
            Err(CallError::LeaseLost) => {
                eprintln!("{log}: the lease was lost; stopping the job");
                flags.lost.store(true, Ordering::SeqCst);
                flags.cancel.store(true, Ordering::SeqCst);
                return;
            }
            Err(e @ CallError::Unavailable(_)) => {
                if backoff.failures() == 0 {
                    eprintln!("{log}: {e}; the job goes on, retrying");
                }
                batch.put_back(events);
                wait = backoff.next_delay();
            }
            Err(e) => {
                // The server refuses these events for good: drop them, keep heart-beating.
                eprintln!("{log}: events refused: {e}");
                wait = params.flush;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reports_become_stage_and_coalesced_progress_events() {
        let b = Batch::new(false);
        b.report(Stage::Surface, 0, 1);
        b.report(Stage::Surface, 1, 1);
        b.report(Stage::Rings, 1, 43);
        b.report(Stage::Rings, 2, 43);
        b.warn("repaired 2 streamlines");
        b.report(Stage::Rings, 43, 43);
        b.finish();
        let names: Vec<&str> = b.take().iter().map(|e| e.name()).collect();
        assert_eq!(
            names,
            [
                "stage_start",
                "progress",
                "stage_end",
                "stage_start",
                "progress",
                "warning",
                "progress",
                "stage_end"
            ]
        );
        assert!(b.take().is_empty());
    }

    #[test]
    fn percent_rises_and_stays_below_100() {
        let b = Batch::new(true);
        let mut last = 0.0;
        for (stage, done, total) in [
            (Stage::Surface, 1, 1),
            (Stage::Slices, 5, 10),
            (Stage::Laplace, 1, 1),
            (Stage::Quality, 1, 1), // reported out of order: must not go back
            (Stage::Trace, 50, 100),
            (Stage::Output, 1, 1),
        ] {
            b.report(stage, done, total);
            let events = b.take();
            let p = events
                .iter()
                .find_map(|e| match e {
                    EventKind::Progress { percent, .. } => Some(*percent),
                    _ => None,
                })
                .unwrap();
            assert!(p >= last && p <= 99.0, "{p} after {last}");
            last = p;
        }
        assert_eq!(last, 99.0);
    }

    /// The parallel algorithm's levels tag the events, every level starts its stages anew,
    /// and level ℓ takes a share ∝ 8^ℓ of the percentage (ℓ_max = 1: level 0 ends at 1/9).
    #[test]
    fn parallel_levels_tag_the_events_and_share_the_percentage() {
        let b = Batch::new(true);
        b.report(Stage::Surface, 1, 1);
        b.take();
        let mut seen = Vec::new();
        for level in 0..2 {
            b.level(level, 2);
            for stage in [Stage::Slices, Stage::Laplace, Stage::Trace] {
                b.report(stage, 0, 1);
                b.report(stage, 1, 1);
            }
            for e in b.take() {
                match e {
                    EventKind::StageStart { level: l, .. } => assert_eq!(l, Some(level)),
                    EventKind::Progress { level: l, percent, .. } => {
                        if l.is_some() {
                            assert_eq!(l, Some(level));
                        }
                        seen.push(percent);
                    }
                    _ => {}
                }
            }
        }
        assert!(seen.windows(2).all(|w| w[1] >= w[0]), "{seen:?}");
        // Level 0's trace ends at 86 % (the fiber weights up to it) of its 1/9 share.
        let end0 = 100.0 * 0.86 / 9.0;
        assert!(seen.iter().any(|&p| (p - end0).abs() < 1e-9), "{seen:?}");
        assert!(*seen.last().unwrap() > 80.0 && *seen.last().unwrap() <= 99.0, "{seen:?}");
    }

    #[test]
    fn unsent_events_go_back_in_order() {
        let b = Batch::new(false);
        b.warn("a");
        let first = b.take();
        b.warn("b");
        b.put_back(first);
        let msgs: Vec<String> = b
            .take()
            .into_iter()
            .map(|e| match e {
                EventKind::Warning { message } => message,
                other => panic!("{other:?}"),
            })
            .collect();
        assert_eq!(msgs, ["a", "b"]);
    }
}
