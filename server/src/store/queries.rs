//! Typed queries: rows of the store as the proto types the API answers with. Functions take a
//! `&Connection` (a `Transaction` derefs to one), so the scheduler composes them into one
//! transaction per state change.

use myomesh_proto::api::{
    ArtifactInfo, EventKind, JobEvent, JobFailure, JobInfo, JobState, JobTimes, PoolInfo,
    SurfaceInfo,
};
use myomesh_proto::spec::JobSpec;
use rusqlite::{Connection, OptionalExtension, Row, params};

/// Unix seconds now.
pub fn now() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

pub fn parse_state(s: &str) -> Option<JobState> {
    [
        JobState::Queued,
        JobState::Assigned,
        JobState::Running,
        JobState::Succeeded,
        JobState::Failed,
        JobState::Cancelled,
    ]
    .into_iter()
    .find(|st| st.name() == s)
}

fn json_err(e: serde_json::Error) -> rusqlite::Error {
    rusqlite::Error::ToSqlConversionFailure(Box::new(e))
}

// ---- surfaces ----

pub fn insert_surface(conn: &Connection, owner: &str, s: &SurfaceInfo) -> rusqlite::Result<()> {
    conn.execute(
        "INSERT INTO surfaces (id, owner, sha256, bytes, triangles, bbox, closed, single_loop_z, created_at)
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9)",
        params![
            s.id,
            owner,
            s.sha256,
            s.bytes as i64,
            s.triangles as i64,
            serde_json::to_string(&s.bounding_box).map_err(json_err)?,
            s.closed,
            s.single_loop_z.map(|z| serde_json::to_string(&z).expect("f64 pair")),
            s.created_at
        ],
    )?;
    Ok(())
}

const SURFACE_COLUMNS: &str =
    "id, owner, sha256, bytes, triangles, bbox, closed, single_loop_z, created_at";

fn surface_from_row(r: &Row) -> rusqlite::Result<(String, SurfaceInfo)> {
    let bbox: String = r.get(5)?;
    let single: Option<String> = r.get(7)?;
    Ok((
        r.get(1)?,
        SurfaceInfo {
            id: r.get(0)?,
            sha256: r.get(2)?,
            bytes: r.get::<_, i64>(3)? as u64,
            triangles: r.get::<_, i64>(4)? as usize,
            bounding_box: serde_json::from_str(&bbox).map_err(json_err)?,
            closed: r.get(6)?,
            single_loop_z: single
                .map(|s| serde_json::from_str(&s))
                .transpose()
                .map_err(json_err)?,
            created_at: r.get(8)?,
        },
    ))
}

/// A surface and its owner.
pub fn surface(conn: &Connection, id: &str) -> rusqlite::Result<Option<(String, SurfaceInfo)>> {
    conn.query_row(
        &format!("SELECT {SURFACE_COLUMNS} FROM surfaces WHERE id = ?1"),
        [id],
        surface_from_row,
    )
    .optional()
}

/// The surface `owner` uploaded with these bytes, if any.
pub fn surface_by_sha(
    conn: &Connection,
    owner: &str,
    sha: &str,
) -> rusqlite::Result<Option<SurfaceInfo>> {
    conn.query_row(
        &format!("SELECT {SURFACE_COLUMNS} FROM surfaces WHERE owner = ?1 AND sha256 = ?2"),
        [owner, sha],
        surface_from_row,
    )
    .optional()
    .map(|o| o.map(|(_, s)| s))
}

// ---- jobs ----

/// A job with the scheduler's private columns.
#[derive(Debug, Clone)]
pub struct JobRow {
    pub info: JobInfo,
    pub seq: i64,
    pub lease_id: Option<String>,
    pub lease_expires: Option<f64>,
    pub cancel_pending: bool,
    pub last_event: u64,
}

const JOB_COLUMNS: &str = "id, owner, state, spec, ranks, stage, level, progress, created_at, \
    started_at, finished_at, attempts, max_attempts, error, artifacts_expired, pool, seq, \
    lease_id, lease_expires, cancel_pending, last_event";

fn job_from_row(r: &Row) -> rusqlite::Result<JobRow> {
    let state: String = r.get(2)?;
    let spec: String = r.get(3)?;
    let error: Option<String> = r.get(13)?;
    let spec: JobSpec = serde_json::from_str(&spec).map_err(json_err)?;
    let error: Option<JobFailure> =
        error.map(|e| serde_json::from_str(&e)).transpose().map_err(json_err)?;
    Ok(JobRow {
        info: JobInfo {
            id: r.get(0)?,
            owner: r.get(1)?,
            state: parse_state(&state).unwrap_or(JobState::Failed),
            spec,
            ranks: r.get::<_, i64>(4)? as usize,
            stage: r.get(5)?,
            level: r.get::<_, Option<i64>>(6)?.map(|l| l as usize),
            progress: r.get(7)?,
            times: JobTimes {
                created_at: r.get(8)?,
                started_at: r.get(9)?,
                finished_at: r.get(10)?,
            },
            attempts: r.get(11)?,
            max_attempts: r.get(12)?,
            error,
            artifacts: Vec::new(),
            artifacts_expired: r.get(14)?,
            pool: r.get(15)?,
        },
        seq: r.get(16)?,
        lease_id: r.get(17)?,
        lease_expires: r.get(18)?,
        cancel_pending: r.get(19)?,
        last_event: r.get::<_, i64>(20)? as u64,
    })
}

fn with_artifacts(conn: &Connection, mut row: JobRow) -> rusqlite::Result<JobRow> {
    row.info.artifacts = artifacts(conn, &row.info.id)?;
    Ok(row)
}

pub fn job(conn: &Connection, id: &str) -> rusqlite::Result<Option<JobRow>> {
    let row = conn
        .query_row(&format!("SELECT {JOB_COLUMNS} FROM jobs WHERE id = ?1"), [id], job_from_row)
        .optional()?;
    row.map(|r| with_artifacts(conn, r)).transpose()
}

pub fn job_by_lease(conn: &Connection, lease: &str) -> rusqlite::Result<Option<JobRow>> {
    let row = conn
        .query_row(
            &format!("SELECT {JOB_COLUMNS} FROM jobs WHERE lease_id = ?1"),
            [lease],
            job_from_row,
        )
        .optional()?;
    row.map(|r| with_artifacts(conn, r)).transpose()
}

/// Jobs newest first, of `owner` (all with `None`), in `state`, with `seq < before`.
pub fn list_jobs(
    conn: &Connection,
    owner: Option<&str>,
    state: Option<JobState>,
    before: Option<i64>,
    limit: usize,
) -> rusqlite::Result<Vec<JobRow>> {
    let sql = format!(
        "SELECT {JOB_COLUMNS} FROM jobs WHERE (?1 IS NULL OR owner = ?1) AND (?2 IS NULL OR state = ?2)
         AND seq < ?3 ORDER BY seq DESC LIMIT ?4"
    );
    let mut stmt = conn.prepare_cached(&sql)?;
    let rows = stmt
        .query_map(
            params![owner, state.map(|s| s.name()), before.unwrap_or(i64::MAX), limit as i64],
            job_from_row,
        )?
        .collect::<rusqlite::Result<Vec<_>>>()?;
    rows.into_iter().map(|r| with_artifacts(conn, r)).collect()
}

/// Jobs whose id is in the state `state`, oldest first (for the scheduler's sweeps).
pub fn jobs_in(conn: &Connection, states: &[JobState]) -> rusqlite::Result<Vec<JobRow>> {
    let list: Vec<String> = states.iter().map(|s| format!("'{}'", s.name())).collect();
    let sql =
        format!("SELECT {JOB_COLUMNS} FROM jobs WHERE state IN ({}) ORDER BY seq", list.join(","));
    let mut stmt = conn.prepare(&sql)?;
    let rows = stmt.query_map([], job_from_row)?.collect::<rusqlite::Result<Vec<_>>>()?;
    Ok(rows)
}

pub fn count_queued(conn: &Connection, owner: &str) -> rusqlite::Result<usize> {
    conn.query_row(
        "SELECT COUNT(*) FROM jobs WHERE owner = ?1 AND state = 'queued'",
        [owner],
        |r| r.get::<_, i64>(0).map(|n| n as usize),
    )
}

pub fn insert_job(conn: &Connection, info: &JobInfo, surface: &str) -> rusqlite::Result<()> {
    conn.execute(
        "INSERT INTO jobs (id, owner, state, spec, surface, ranks, created_at, max_attempts)
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8)",
        params![
            info.id,
            info.owner,
            info.state.name(),
            serde_json::to_string(&info.spec).map_err(json_err)?,
            surface,
            info.ranks as i64,
            info.times.created_at,
            info.max_attempts
        ],
    )?;
    Ok(())
}

/// Appends an event to a job and returns its id (the job's previous last id + 1).
pub fn append_event(
    conn: &Connection,
    job: &str,
    kind: &EventKind,
    at: f64,
) -> rusqlite::Result<u64> {
    let id: i64 = conn.query_row(
        "UPDATE jobs SET last_event = last_event + 1 WHERE id = ?1 RETURNING last_event",
        [job],
        |r| r.get(0),
    )?;
    conn.execute(
        "INSERT INTO events (job_id, id, at, kind) VALUES (?1, ?2, ?3, ?4)",
        params![job, id, at, serde_json::to_string(kind).map_err(json_err)?],
    )?;
    Ok(id as u64)
}

/// Events of a job with ids after `after`, at most `limit`.
pub fn events_after(
    conn: &Connection,
    job: &str,
    after: u64,
    limit: usize,
) -> rusqlite::Result<Vec<JobEvent>> {
    let mut stmt = conn.prepare_cached(
        "SELECT id, at, kind FROM events WHERE job_id = ?1 AND id > ?2 ORDER BY id LIMIT ?3",
    )?;
    let rows = stmt.query_map(params![job, after as i64, limit as i64], |r| {
        let kind: String = r.get(2)?;
        Ok(JobEvent {
            id: r.get::<_, i64>(0)? as u64,
            job_id: job.to_string(),
            at: r.get(1)?,
            kind: serde_json::from_str(&kind).map_err(json_err)?,
        })
    })?;
    rows.collect()
}

// ---- artifacts ----

pub fn artifacts(conn: &Connection, job: &str) -> rusqlite::Result<Vec<ArtifactInfo>> {
    let mut stmt = conn.prepare_cached(
        "SELECT name, bytes, sha256 FROM artifacts WHERE job_id = ?1 ORDER BY name",
    )?;
    let rows = stmt.query_map([job], |r| {
        Ok(ArtifactInfo { name: r.get(0)?, bytes: r.get::<_, i64>(1)? as u64, sha256: r.get(2)? })
    })?;
    rows.collect()
}

pub fn upsert_artifact(conn: &Connection, job: &str, a: &ArtifactInfo) -> rusqlite::Result<()> {
    conn.execute(
        "INSERT OR REPLACE INTO artifacts (job_id, name, bytes, sha256) VALUES (?1, ?2, ?3, ?4)",
        params![job, a.name, a.bytes as i64, a.sha256],
    )?;
    Ok(())
}

// ---- idempotency ----

/// The job and body hash stored for `(owner, key)`.
pub fn idempotency(
    conn: &Connection,
    owner: &str,
    key: &str,
) -> rusqlite::Result<Option<(String, String)>> {
    conn.query_row(
        "SELECT body_sha256, job_id FROM idempotency WHERE owner = ?1 AND key = ?2",
        [owner, key],
        |r| Ok((r.get(0)?, r.get(1)?)),
    )
    .optional()
}

pub fn insert_idempotency(
    conn: &Connection,
    owner: &str,
    key: &str,
    body_sha: &str,
    job: &str,
    at: f64,
) -> rusqlite::Result<()> {
    conn.execute(
        "INSERT INTO idempotency (owner, key, body_sha256, job_id, created_at) VALUES (?1, ?2, ?3, ?4, ?5)",
        params![owner, key, body_sha, job, at],
    )?;
    Ok(())
}

// ---- pools ----

/// The pool's rank count, if it is registered.
pub fn pool_ranks(conn: &Connection, id: &str) -> rusqlite::Result<Option<usize>> {
    conn.query_row("SELECT ranks FROM pools WHERE id = ?1", [id], |r| r.get::<_, i64>(0))
        .optional()
        .map(|o| o.map(|n| n as usize))
}

pub fn upsert_pool(
    conn: &Connection,
    id: &str,
    name: &str,
    ranks: usize,
    at: f64,
) -> rusqlite::Result<()> {
    conn.execute(
        "INSERT INTO pools (id, name, ranks, registered_at, last_seen) VALUES (?1, ?2, ?3, ?4, ?4)
         ON CONFLICT (id) DO UPDATE SET name = ?2, ranks = ?3, last_seen = ?4",
        params![id, name, ranks as i64, at],
    )?;
    Ok(())
}

pub fn touch_pool(conn: &Connection, id: &str, at: f64) -> rusqlite::Result<()> {
    conn.execute("UPDATE pools SET last_seen = ?2 WHERE id = ?1", params![id, at])?;
    Ok(())
}

pub fn pools(conn: &Connection) -> rusqlite::Result<Vec<PoolInfo>> {
    let mut stmt = conn.prepare(
        "SELECT p.id, p.name, p.ranks, p.last_seen,
                (SELECT j.id FROM jobs j WHERE j.pool = p.id AND j.lease_id IS NOT NULL LIMIT 1)
         FROM pools p ORDER BY p.registered_at",
    )?;
    let rows = stmt.query_map([], |r| {
        Ok(PoolInfo {
            id: r.get(0)?,
            name: r.get(1)?,
            ranks: r.get::<_, i64>(2)? as usize,
            last_seen: r.get(3)?,
            job: r.get(4)?,
        })
    })?;
    rows.collect()
}
