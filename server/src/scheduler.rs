//! The scheduler: the one owner of job state transitions, leases, requeues and retention.
//!
//! ```text
//! queued ──lease──▶ assigned ──first heartbeat/events──▶ running ──complete──▶ succeeded
//!   ▲                  │                                   │  ├──fail(user_error)──▶ failed
//!   └──lease expired / fail(system_error), attempts left───┘  └──attempts exhausted─▶ failed
//! queued | assigned | running ──DELETE──▶ cancelled
//! ```
//!
//! Every transition is one SQLite transaction that changes the job row and appends the event
//! that says so, so that the event log (SSE) and the job view never disagree. After the commit
//! the scheduler refreshes its in-memory cache of job views (status GETs read it without
//! touching SQLite), wakes lease pollers when a job became queued and tells SSE streams which
//! job has new events. No event is appended after the one that makes a job final.
//!
//! A cancelled job that a pool holds keeps its lease id with `cancel_pending`: the pool's next
//! call answers `cancel: true` once and drops the lease; later calls are `lease_lost`. A job
//! is final the moment the user cancels it, whether or not the pool answers.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use myomesh_proto::api::codes;
use myomesh_proto::api::{
    ArtifactInfo, EventKind, FailureKind, JobFailure, JobInfo, JobState, Lease, LeaseReply,
};
use myomesh_proto::spec::JobSpec;
use rusqlite::{Connection, Transaction, params};
use tokio::sync::{Notify, broadcast};

use crate::blobs::DataDirs;
use crate::error::ApiError;
use crate::store::Store;
use crate::store::queries::{self as q, JobRow, now};

/// The scheduler's timing and limits (from the config).
#[derive(Debug, Clone)]
pub struct SchedulerParams {
    pub lease_seconds: f64,
    pub max_attempts: u32,
    pub retention_hours: f64,
    pub max_queued_per_user: usize,
    pub retry_after_seconds: u64,
}

/// A job to create (already parsed, resolved, validated and estimated).
#[derive(Debug, Clone)]
pub struct NewJob {
    pub owner: String,
    /// The owner may use every surface (admin).
    pub any_surface: bool,
    pub spec: JobSpec,
    pub ranks: usize,
    pub created_at: f64,
    /// `(Idempotency-Key, sha256 of the body)`.
    pub idempotency: Option<(String, String)>,
}

/// See the module doc.
#[derive(Debug)]
pub struct Scheduler {
    store: Store,
    dirs: DataDirs,
    params: SchedulerParams,
    /// Woken whenever a job becomes queued.
    pub queued: Notify,
    /// The id of every job that has new events.
    pub events: broadcast::Sender<String>,
    cache: Mutex<HashMap<String, Arc<JobView>>>,
}

/// A job as the API shows it, with its JSON serialized once per change: status GETs answer
/// these bytes without touching SQLite or serializing.
#[derive(Debug)]
pub struct JobView {
    pub info: JobInfo,
    pub json: axum::body::Bytes,
}

impl JobView {
    pub fn new(info: JobInfo) -> Arc<JobView> {
        let json = serde_json::to_vec(&info).expect("a job always serializes").into();
        Arc::new(JobView { info, json })
    }
}

/// Most job views kept in memory; beyond it the cache starts afresh.
const CACHE_LIMIT: usize = 100_000;

impl Scheduler {
    /// A scheduler over an open store. Leases that were live when the server stopped get a
    /// fresh `lease_seconds` of grace: their pools could not reach a stopped server, and a
    /// pool that keeps heart-beating re-attaches.
    pub fn new(
        store: Store,
        dirs: DataDirs,
        params: SchedulerParams,
    ) -> rusqlite::Result<Scheduler> {
        let deadline = now() + params.lease_seconds;
        store.lock().execute(
            "UPDATE jobs SET lease_expires = MAX(lease_expires, ?1) WHERE lease_id IS NOT NULL",
            [deadline],
        )?;
        let (events, _) = broadcast::channel(4096);
        Ok(Scheduler {
            store,
            dirs,
            params,
            queued: Notify::new(),
            events,
            cache: Mutex::new(HashMap::new()),
        })
    }

    pub fn store(&self) -> &Store {
        &self.store
    }

    pub fn params(&self) -> &SchedulerParams {
        &self.params
    }

    /// Runs `f` on a blocking thread with the scheduler and the connection.
    async fn run<T, F>(self: &Arc<Self>, f: F) -> Result<T, ApiError>
    where
        T: Send + 'static,
        F: FnOnce(&Scheduler, &mut Connection) -> Result<T, ApiError> + Send + 'static,
    {
        let me = self.clone();
        tokio::task::spawn_blocking(move || {
            let mut conn = me.store.lock();
            f(&me, &mut conn)
        })
        .await?
    }

    /// Commits `tx` and publishes the new views of `jobs`: cache, SSE, lease pollers.
    fn commit(&self, tx: Transaction, jobs: &[&str]) -> Result<Vec<Arc<JobView>>, ApiError> {
        let mut views = Vec::with_capacity(jobs.len());
        for id in jobs {
            let row =
                q::job(&tx, id)?.ok_or_else(|| ApiError::internal(format!("job {id} vanished")))?;
            views.push(JobView::new(row.info));
        }
        tx.commit()?;
        let mut cache = self.cache.lock().unwrap_or_else(|e| e.into_inner());
        if cache.len() > CACHE_LIMIT {
            cache.clear();
        }
        for v in &views {
            cache.insert(v.info.id.clone(), v.clone());
            let _ = self.events.send(v.info.id.clone());
            if v.info.state == JobState::Queued {
                self.queued.notify_waiters();
            }
        }
        Ok(views)
    }

    // ---- reads ----

    /// The job view (from the cache when possible).
    pub async fn job(self: &Arc<Self>, id: &str) -> Result<Option<Arc<JobView>>, ApiError> {
        if let Some(v) = self.cache.lock().unwrap_or_else(|e| e.into_inner()).get(id) {
            return Ok(Some(v.clone()));
        }
        let id = id.to_string();
        self.run(move |s, conn| {
            let Some(row) = q::job(conn, &id)? else { return Ok(None) };
            let v = JobView::new(row.info);
            // Under the connection lock: no transition can slip between the read and this.
            s.cache.lock().unwrap_or_else(|e| e.into_inner()).insert(id, v.clone());
            Ok(Some(v))
        })
        .await
    }

    // ---- the user side ----

    /// Creates a queued job. Returns the job and whether it is new (false: an idempotent
    /// replay of the same key and body).
    pub async fn create(self: &Arc<Self>, job: NewJob) -> Result<(Arc<JobView>, bool), ApiError> {
        self.run(move |s, conn| s.create_tx(conn, job)).await
    }

    fn create_tx(
        &self,
        conn: &mut Connection,
        job: NewJob,
    ) -> Result<(Arc<JobView>, bool), ApiError> {
        let tx = conn.transaction()?;
        if let Some((key, body)) = &job.idempotency {
            if let Some((stored, id)) = q::idempotency(&tx, &job.owner, key)? {
                if &stored != body {
                    return Err(ApiError::new(
                        codes::IDEMPOTENCY_MISMATCH,
                        format!("Idempotency-Key {key:?} was used with another body (job {id})"),
                    ));
                }
                let v = q::job(&tx, &id)?
                    .ok_or_else(|| ApiError::internal("idempotent job vanished"))?;
                return Ok((JobView::new(v.info), false));
            }
        }
        match q::surface(&tx, &job.spec.surface)? {
            Some((owner, _)) if job.any_surface || owner == job.owner => {}
            _ => {
                return Err(ApiError::not_found("surface").with_fields(vec![
                    myomesh_proto::spec::FieldError {
                        field: "surface".into(),
                        value: job.spec.surface.clone(),
                        allowed: "the id of a surface you uploaded (POST /v1/surfaces)".into(),
                    },
                ]));
            }
        }
        if q::count_queued(&tx, &job.owner)? >= self.params.max_queued_per_user {
            let mut e = ApiError::new(
                codes::TOO_MANY_JOBS,
                format!(
                    "you have {} queued jobs, the limit; retry when some have started",
                    self.params.max_queued_per_user
                ),
            );
            e.extra = Some(self.params.retry_after_seconds);
            return Err(e);
        }
        let id = uuid::Uuid::new_v4().to_string();
        let info = JobInfo {
            id: id.clone(),
            owner: job.owner.clone(),
            state: JobState::Queued,
            spec: job.spec.clone(),
            ranks: job.ranks,
            stage: None,
            level: None,
            progress: 0.0,
            times: myomesh_proto::api::JobTimes {
                created_at: job.created_at,
                started_at: None,
                finished_at: None,
            },
            attempts: 0,
            max_attempts: self.params.max_attempts,
            error: None,
            artifacts: Vec::new(),
            artifacts_expired: false,
            pool: None,
        };
        q::insert_job(&tx, &info, &job.spec.surface)?;
        q::append_event(
            &tx,
            &id,
            &EventKind::State { state: JobState::Queued, reason: None },
            job.created_at,
        )?;
        if let Some((key, body)) = &job.idempotency {
            q::insert_idempotency(&tx, &job.owner, key, body, &id, job.created_at)?;
        }
        let views = self.commit(tx, &[&id])?;
        Ok((views[0].clone(), true))
    }

    /// Cancels a queued or running job for `who` (the job must be visible to them).
    pub async fn cancel(self: &Arc<Self>, id: &str, who: String) -> Result<Arc<JobView>, ApiError> {
        let id = id.to_string();
        self.run(move |s, conn| {
            let tx = conn.transaction()?;
            let row = q::job(&tx, &id)?.ok_or_else(|| ApiError::not_found("job"))?;
            if row.info.state.is_final() {
                return Err(ApiError::conflict(format!("the job is already {}", row.info.state.name())));
            }
            let t = now();
            let leased = row.lease_id.is_some();
            tx.execute(
                "UPDATE jobs SET state = 'cancelled', finished_at = ?2, cancel_pending = ?3 WHERE id = ?1",
                params![id, t, leased],
            )?;
            let reason = format!("cancelled by {who}");
            q::append_event(&tx, &id, &EventKind::State { state: JobState::Cancelled, reason: Some(reason) }, t)?;
            Ok(s.commit(tx, &[&id])?[0].clone())
        })
        .await
    }

    // ---- the worker side ----

    /// Registers a pool (or re-registers `previous` after a restart of either side).
    pub async fn register(
        self: &Arc<Self>,
        name: String,
        ranks: usize,
        previous: Option<String>,
    ) -> Result<String, ApiError> {
        self.run(move |_, conn| {
            let id = match previous {
                Some(p) if q::pool_ranks(conn, &p)?.is_some() => p,
                _ => uuid::Uuid::new_v4().to_string(),
            };
            q::upsert_pool(conn, &id, &name, ranks, now())?;
            Ok(id)
        })
        .await
    }

    /// Leases the oldest queued job that fits the pool, if any.
    pub async fn try_lease(self: &Arc<Self>, pool: &str) -> Result<Option<Lease>, ApiError> {
        let pool = pool.to_string();
        self.run(move |s, conn| s.lease_tx(conn, &pool)).await
    }

    fn lease_tx(&self, conn: &mut Connection, pool: &str) -> Result<Option<Lease>, ApiError> {
        let tx = conn.transaction()?;
        let ranks = q::pool_ranks(&tx, pool)?
            .ok_or_else(|| ApiError::not_found("pool (register again)"))?;
        let t = now();
        q::touch_pool(&tx, pool, t)?;
        let id: Option<String> = {
            let mut stmt = tx.prepare_cached(
                "SELECT id FROM jobs WHERE state = 'queued' AND ranks <= ?1 ORDER BY seq LIMIT 1",
            )?;
            let mut rows = stmt.query([ranks as i64])?;
            rows.next()?.map(|r| r.get(0)).transpose()?
        };
        let Some(id) = id else {
            tx.commit()?;
            return Ok(None);
        };
        let lease_id = uuid::Uuid::new_v4().to_string();
        tx.execute(
            "UPDATE jobs SET state = 'assigned', attempts = attempts + 1, pool = ?2, lease_id = ?3,
             lease_expires = ?4, cancel_pending = 0, stage = NULL, level = NULL, progress = 0 WHERE id = ?1",
            params![id, pool, lease_id, t + self.params.lease_seconds],
        )?;
        // A new attempt writes its own artifacts.
        tx.execute("DELETE FROM artifacts WHERE job_id = ?1", [&id])?;
        let row = q::job(&tx, &id)?.ok_or_else(|| ApiError::internal("leased job vanished"))?;
        let reason = format!("leased by pool {pool} (attempt {})", row.info.attempts);
        q::append_event(
            &tx,
            &id,
            &EventKind::State { state: JobState::Assigned, reason: Some(reason) },
            t,
        )?;
        let (_, surface) = q::surface(&tx, &row.info.spec.surface)?
            .ok_or_else(|| ApiError::internal("the job's surface vanished"))?;
        self.commit(tx, &[&id])?;
        let _ = std::fs::remove_dir_all(self.dirs.artifact_dir(&id));
        Ok(Some(Lease {
            lease_id,
            job_id: id,
            attempt: row.info.attempts,
            spec: row.info.spec,
            ranks: row.info.ranks,
            surface_sha256: surface.sha256,
            surface_bytes: surface.bytes,
        }))
    }

    /// The job a valid lease holds (for the surface download and before an artifact upload).
    pub async fn leased_job(self: &Arc<Self>, lease: &str) -> Result<JobRow, ApiError> {
        let lease = lease.to_string();
        self.run(move |_, conn| {
            let row = q::job_by_lease(conn, &lease)?.ok_or_else(ApiError::lease_lost)?;
            if row.cancel_pending || row.info.state.is_final() {
                return Err(ApiError::lease_lost());
            }
            Ok(row)
        })
        .await
    }

    /// Checks a lease inside a transaction. `Ok(Err(job))`: the job was cancelled and the
    /// pool is told now (the lease is dropped in `tx`; the caller commits it with `job`).
    fn check_lease(
        &self,
        tx: &Transaction,
        lease: &str,
        t: f64,
    ) -> Result<Result<JobRow, String>, ApiError> {
        let row = q::job_by_lease(tx, lease)?.ok_or_else(ApiError::lease_lost)?;
        if row.cancel_pending {
            tx.execute(
                "UPDATE jobs SET lease_id = NULL, lease_expires = NULL, cancel_pending = 0, pool = NULL WHERE id = ?1",
                [&row.info.id],
            )?;
            return Ok(Err(row.info.id));
        }
        if !matches!(row.info.state, JobState::Assigned | JobState::Running) {
            return Err(ApiError::lease_lost());
        }
        if row.lease_expires.is_some_and(|e| e < t) {
            return Err(ApiError::lease_lost());
        }
        Ok(Ok(row))
    }

    /// Heartbeat and progress: renews the lease, moves assigned → running, appends events.
    pub async fn report(
        self: &Arc<Self>,
        lease: &str,
        events: Vec<EventKind>,
    ) -> Result<LeaseReply, ApiError> {
        let lease = lease.to_string();
        self.run(move |s, conn| s.report_tx(conn, &lease, events)).await
    }

    fn report_tx(
        &self,
        conn: &mut Connection,
        lease: &str,
        events: Vec<EventKind>,
    ) -> Result<LeaseReply, ApiError> {
        let tx = conn.transaction()?;
        let t = now();
        let row = match self.check_lease(&tx, lease, t) {
            Ok(Ok(row)) => row,
            Ok(Err(job)) => {
                self.commit(tx, &[&job])?;
                return Ok(LeaseReply { cancel: true });
            }
            Err(e) => {
                if e.code == codes::LEASE_LOST {
                    self.expire_if_due(tx, lease, t)?;
                }
                return Err(e);
            }
        };
        let id = row.info.id.as_str();
        tx.execute(
            "UPDATE jobs SET lease_expires = ?2 WHERE id = ?1",
            params![id, t + self.params.lease_seconds],
        )?;
        if let Some(pool) = &row.info.pool {
            q::touch_pool(&tx, pool, t)?;
        }
        if row.info.state == JobState::Assigned {
            tx.execute("UPDATE jobs SET state = 'running', started_at = COALESCE(started_at, ?2) WHERE id = ?1", params![id, t])?;
            q::append_event(
                &tx,
                id,
                &EventKind::State { state: JobState::Running, reason: None },
                t,
            )?;
        }
        for e in &events {
            match e {
                // The server owns states and announces artifacts itself.
                EventKind::State { .. } | EventKind::Artifact { .. } => continue,
                EventKind::StageStart { stage, level } => {
                    tx.execute(
                        "UPDATE jobs SET stage = ?2, level = ?3 WHERE id = ?1",
                        params![id, stage, level.map(|l| l as i64)],
                    )?;
                }
                EventKind::Progress { stage, level, percent, .. } => {
                    let p = if percent.is_finite() { percent.clamp(0.0, 100.0) } else { 0.0 };
                    tx.execute(
                        "UPDATE jobs SET stage = ?2, level = ?3, progress = MAX(progress, ?4) WHERE id = ?1",
                        params![id, stage, level.map(|l| l as i64), p],
                    )?;
                }
                EventKind::StageEnd { .. } | EventKind::Warning { .. } => {}
            }
            q::append_event(&tx, id, e, t)?;
        }
        let changed = row.info.state == JobState::Assigned
            || events
                .iter()
                .any(|e| !matches!(e, EventKind::State { .. } | EventKind::Artifact { .. }));
        if changed {
            let id = id.to_string();
            self.commit(tx, &[&id])?;
        } else {
            // A bare heartbeat changes nothing a reader sees: no view refresh, no SSE wake-up.
            tx.commit()?;
        }
        Ok(LeaseReply { cancel: false })
    }

    /// A lease found expired by a pool's call is expired right away (same as the sweep).
    fn expire_if_due(&self, tx: Transaction, lease: &str, t: f64) -> Result<(), ApiError> {
        let Some(row) = q::job_by_lease(&tx, lease)? else { return Ok(()) };
        if matches!(row.info.state, JobState::Assigned | JobState::Running)
            && row.lease_expires.is_some_and(|e| e < t)
        {
            self.expire(&tx, &row, t)?;
            self.commit(tx, &[&row.info.id])?;
        }
        Ok(())
    }

    /// Requeues (or fails, attempts exhausted) a job whose lease expired, in `tx`.
    fn expire(&self, tx: &Transaction, row: &JobRow, t: f64) -> Result<(), ApiError> {
        let pool = row.info.pool.clone().unwrap_or_default();
        let why = format!(
            "pool {pool} stopped heart-beating (lease expired, attempt {})",
            row.info.attempts
        );
        self.retry_or_fail(tx, row, t, why)
    }

    fn retry_or_fail(
        &self,
        tx: &Transaction,
        row: &JobRow,
        t: f64,
        why: String,
    ) -> Result<(), ApiError> {
        let id = &row.info.id;
        if row.info.attempts >= row.info.max_attempts {
            let failure = JobFailure {
                kind: FailureKind::SystemError,
                code: "attempts_exhausted".into(),
                message: format!("{} attempts failed; the last: {why}", row.info.attempts),
            };
            self.finish_failed(tx, id, &failure, t)?;
        } else {
            tx.execute(
                "UPDATE jobs SET state = 'queued', lease_id = NULL, lease_expires = NULL, pool = NULL WHERE id = ?1",
                [id],
            )?;
            q::append_event(
                tx,
                id,
                &EventKind::State {
                    state: JobState::Queued,
                    reason: Some(format!("requeued: {why}")),
                },
                t,
            )?;
        }
        Ok(())
    }

    fn finish_failed(
        &self,
        tx: &Transaction,
        id: &str,
        failure: &JobFailure,
        t: f64,
    ) -> Result<(), ApiError> {
        tx.execute(
            "UPDATE jobs SET state = 'failed', error = ?2, finished_at = ?3, lease_id = NULL,
             lease_expires = NULL, pool = NULL WHERE id = ?1",
            params![id, serde_json::to_string(failure).map_err(ApiError::internal)?, t],
        )?;
        let kind = match failure.kind {
            FailureKind::UserError => "user error",
            FailureKind::SystemError => "system error",
        };
        let reason = format!("{kind}: {}: {}", failure.code, failure.message);
        q::append_event(
            tx,
            id,
            &EventKind::State { state: JobState::Failed, reason: Some(reason) },
            t,
        )?;
        Ok(())
    }

    /// Records an uploaded artifact whose file is already in place.
    pub async fn add_artifact(
        self: &Arc<Self>,
        lease: &str,
        a: ArtifactInfo,
    ) -> Result<(), ApiError> {
        let lease = lease.to_string();
        self.run(move |s, conn| {
            let tx = conn.transaction()?;
            let t = now();
            let Ok(row) = s.check_lease(&tx, &lease, t)? else {
                return Err(ApiError::lease_lost());
            };
            q::upsert_artifact(&tx, &row.info.id, &a)?;
            let kind = EventKind::Artifact {
                name: a.name.clone(),
                bytes: a.bytes,
                sha256: a.sha256.clone(),
            };
            q::append_event(&tx, &row.info.id, &kind, t)?;
            tx.execute(
                "UPDATE jobs SET lease_expires = ?2 WHERE id = ?1",
                params![row.info.id, t + s.params.lease_seconds],
            )?;
            s.commit(tx, &[&row.info.id])?;
            Ok(())
        })
        .await
    }

    /// Runs `f` on the job of a live `lease` in one transaction and commits it. A job cancelled
    /// meanwhile has its lease released instead, and the pool is told to stop.
    async fn on_live_lease<F>(self: &Arc<Self>, lease: &str, f: F) -> Result<LeaseReply, ApiError>
    where
        F: FnOnce(&Scheduler, &Transaction, &JobRow, f64) -> Result<(), ApiError> + Send + 'static,
    {
        let lease = lease.to_string();
        self.run(move |s, conn| {
            let tx = conn.transaction()?;
            let t = now();
            match s.check_lease(&tx, &lease, t)? {
                Ok(row) => {
                    f(s, &tx, &row, t)?;
                    s.commit(tx, &[&row.info.id])?;
                    Ok(LeaseReply { cancel: false })
                }
                Err(job) => {
                    s.commit(tx, &[&job])?;
                    Ok(LeaseReply { cancel: true })
                }
            }
        })
        .await
    }

    /// The job succeeded; every named artifact must have been uploaded.
    pub async fn complete(
        self: &Arc<Self>,
        lease: &str,
        names: Vec<String>,
    ) -> Result<LeaseReply, ApiError> {
        self.on_live_lease(lease, move |_, tx, row, t| {
            let have: Vec<&str> = row.info.artifacts.iter().map(|a| a.name.as_str()).collect();
            let missing: Vec<&str> =
                names.iter().map(String::as_str).filter(|n| !have.contains(n)).collect();
            if !missing.is_empty() {
                return Err(ApiError::bad_request(format!(
                    "artifacts not uploaded: {}; upload them (PUT .../artifacts/NAME) before completing",
                    missing.join(", ")
                )));
            }
            let id = row.info.id.as_str();
            tx.execute(
                "UPDATE jobs SET state = 'succeeded', progress = 100, finished_at = ?2, lease_id = NULL,
                 lease_expires = NULL, pool = NULL, started_at = COALESCE(started_at, ?2) WHERE id = ?1",
                params![id, t],
            )?;
            q::append_event(tx, id, &EventKind::State { state: JobState::Succeeded, reason: None }, t)?;
            Ok(())
        })
        .await
    }

    /// The job failed: a user error is final, a system error is retried while attempts last.
    pub async fn fail(
        self: &Arc<Self>,
        lease: &str,
        failure: JobFailure,
    ) -> Result<LeaseReply, ApiError> {
        self.on_live_lease(lease, move |s, tx, row, t| match failure.kind {
            FailureKind::UserError => s.finish_failed(tx, &row.info.id, &failure, t),
            FailureKind::SystemError => {
                let why = format!(
                    "attempt {} failed: {}: {}",
                    row.info.attempts, failure.code, failure.message
                );
                s.retry_or_fail(tx, row, t, why)
            }
        })
        .await
    }

    // ---- background work ----

    /// Expires due leases and applies the retention period; returns how many jobs changed.
    pub async fn sweep(self: &Arc<Self>) -> Result<usize, ApiError> {
        self.run(|s, conn| s.sweep_tx(conn, now())).await
    }

    fn sweep_tx(&self, conn: &mut Connection, t: f64) -> Result<usize, ApiError> {
        let tx = conn.transaction()?;
        let live = q::jobs_in(&tx, &[JobState::Assigned, JobState::Running])?;
        let mut changed: Vec<String> = Vec::new();
        for row in live.iter().filter(|r| r.lease_expires.is_some_and(|e| e < t)) {
            tracing::warn!(job = %row.info.id, pool = ?row.info.pool, "lease expired");
            self.expire(&tx, row, t)?;
            changed.push(row.info.id.clone());
        }
        // Cancelled jobs whose pool never came back to hear it.
        tx.execute(
            "UPDATE jobs SET lease_id = NULL, lease_expires = NULL, cancel_pending = 0, pool = NULL
             WHERE cancel_pending = 1 AND lease_expires < ?1",
            [t],
        )?;
        let cutoff = t - self.params.retention_hours * 3600.0;
        let expired: Vec<String> = {
            let mut stmt = tx.prepare(
                "SELECT id FROM jobs WHERE state IN ('succeeded', 'failed', 'cancelled')
                 AND artifacts_expired = 0 AND finished_at < ?1",
            )?;
            stmt.query_map([cutoff], |r| r.get(0))?.collect::<rusqlite::Result<_>>()?
        };
        for id in &expired {
            tx.execute("UPDATE jobs SET artifacts_expired = 1 WHERE id = ?1", [id])?;
            changed.push(id.clone());
        }
        let refs: Vec<&str> = changed.iter().map(String::as_str).collect();
        self.commit(tx, &refs)?;
        // The flag is committed first: a crash in between leaves files nobody can download.
        for id in &expired {
            let _ = std::fs::remove_dir_all(self.dirs.artifact_dir(id));
        }
        Ok(changed.len())
    }
}
