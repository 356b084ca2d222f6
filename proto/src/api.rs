//! The service's wire types: what the HTTP server answers, what clients send and what worker
//! pools exchange with it. The server, the client library and the pool all speak these types;
//! nothing else crosses the HTTP boundary.
//!
//! # Endpoints (all JSON unless said; `Authorization: Bearer TOKEN` everywhere but the probes)
//!
//! User API (user and admin tokens):
//! * `POST /v1/surfaces` — raw STL body (or multipart, field `file`) → 201 [`SurfaceInfo`]
//!   (200 with the existing surface when the same user uploads the same bytes again).
//! * `GET /v1/surfaces/{id}` → [`SurfaceInfo`].
//! * `POST /v1/jobs` — a [`JobSpec`] whose `surface` is a surface id, header
//!   `Idempotency-Key` honoured → 201 [`JobInfo`]; `?dry_run=true` → 200 [`DryRun`].
//! * `GET /v1/jobs?state=S&limit=N&cursor=C` → [`JobList`] (own jobs; admin: all).
//! * `GET /v1/jobs/{id}` → [`JobInfo`]; `DELETE /v1/jobs/{id}` → [`JobInfo`] (cancelled).
//! * `GET /v1/jobs/{id}/events` — Server-Sent Events: every event has `id:` (the
//!   [`JobEvent::id`], increasing per job), `event:` (the [`EventKind`] tag) and `data:` (the
//!   [`JobEvent`] as JSON); `Last-Event-ID` replays what came after it; keep-alive comments;
//!   the stream ends after the event that puts the job in a final state.
//! * `GET /v1/jobs/{id}/artifacts/{name}` — the file, streamed; `Range`, `ETag` = sha256.
//! * `GET /v1/pools` (admin) → [`PoolList`].
//!
//! Worker API (worker tokens only; `LEASE` is [`Lease::lease_id`]):
//! * `POST /v1/worker/pools` [`PoolRegister`] → [`PoolRegistered`].
//! * `POST /v1/worker/pools/{pool_id}/lease?wait=SECONDS` → 200 [`Lease`] of a queued job whose
//!   ranks fit the pool, or 204 when none came within the wait (long poll).
//! * `GET /v1/worker/leases/{LEASE}/surface` — the job's STL bytes.
//! * `POST /v1/worker/leases/{LEASE}/heartbeat` → [`LeaseReply`].
//! * `POST /v1/worker/leases/{LEASE}/events` [`WorkerEvents`] → [`LeaseReply`].
//! * `PUT /v1/worker/leases/{LEASE}/artifacts/{name}` — raw body streamed, header
//!   `X-Sha256: HEX` checked before the file becomes visible → 201 [`ArtifactInfo`].
//! * `POST /v1/worker/leases/{LEASE}/complete` [`Complete`] → [`LeaseReply`].
//! * `POST /v1/worker/leases/{LEASE}/fail` [`Fail`] → [`LeaseReply`].
//!
//! A lease that is no longer valid (expired and requeued, cancelled and acknowledged, the job
//! finished) answers 409 with code `lease_lost`: the pool drops the job and leases anew.
//!
//! Probes: `GET /healthz`, `GET /readyz`; the description: `GET /v1/openapi.json`.
//!
//! Every error is an [`ErrorBody`] with a stable [`codes`] string.

use serde::{Deserialize, Serialize};

use crate::spec::{FieldError, JobSpec};

/// Stable error codes (snake_case). The server maps each to exactly one HTTP status.
pub mod codes {
    /// 400: the body is not what the endpoint takes (not JSON, not an STL, empty).
    pub const BAD_REQUEST: &str = "bad_request";
    /// 400: the STL bytes do not parse (the message says where).
    pub const INVALID_STL: &str = "invalid_stl";
    /// 422: the surface parses but cannot be meshed (open, no single-loop z-range).
    pub const UNSUITABLE_SURFACE: &str = "unsuitable_surface";
    /// 422: one or more spec fields are out of range or unknown (see `fields`).
    pub const INVALID_SPEC: &str = "invalid_spec";
    /// 422: the job needs more ranks, memory or output than any pool or limit allows.
    pub const TOO_LARGE: &str = "too_large";
    /// 422: an Idempotency-Key was reused with another body.
    pub const IDEMPOTENCY_MISMATCH: &str = "idempotency_mismatch";
    /// 409: a request with this Idempotency-Key is still being processed.
    pub const IDEMPOTENCY_IN_PROGRESS: &str = "idempotency_in_progress";
    /// 401: no token, or a token the server does not know.
    pub const UNAUTHORIZED: &str = "unauthorized";
    /// 403: a valid token of the wrong kind for this endpoint (a worker token on the user API).
    pub const FORBIDDEN: &str = "forbidden";
    /// 404: no such surface, job or artifact (or it belongs to another user).
    pub const NOT_FOUND: &str = "not_found";
    /// 410: the artifact existed but the retention period has deleted it.
    pub const GONE: &str = "gone";
    /// 409: the job is in a state that does not allow the request (cancel a finished job).
    pub const CONFLICT: &str = "conflict";
    /// 409: the worker's lease is no longer valid.
    pub const LEASE_LOST: &str = "lease_lost";
    /// 413: the body exceeds the configured size limit.
    pub const PAYLOAD_TOO_LARGE: &str = "payload_too_large";
    /// 416: a Range the artifact cannot satisfy.
    pub const RANGE_NOT_SATISFIABLE: &str = "range_not_satisfiable";
    /// 429: too many queued jobs for this user (`Retry-After` says when to try again).
    pub const TOO_MANY_JOBS: &str = "too_many_jobs";
    /// 507: the server's disk is full; nothing was stored.
    pub const INSUFFICIENT_STORAGE: &str = "insufficient_storage";
    /// 500: a bug or an unexpected system failure (details are in the server log).
    pub const INTERNAL: &str = "internal";
    /// 503: the server is shutting down or not ready.
    pub const UNAVAILABLE: &str = "unavailable";
}

/// The body of every error answer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct ErrorBody {
    /// One of [`codes`].
    pub code: String,
    /// What was wrong and what to do, for a person.
    pub message: String,
    /// For `invalid_spec` / `too_large`: every field at fault with its value and allowed range.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    #[cfg_attr(feature = "openapi", schema(value_type = Vec<Object>))]
    pub fields: Vec<FieldError>,
    /// The request id (also in the `x-request-id` header and the server log).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub request_id: Option<String>,
}

/// An uploaded surface, as checked by the server.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct SurfaceInfo {
    pub id: String,
    /// Hex sha256 of the uploaded bytes.
    pub sha256: String,
    pub bytes: u64,
    pub triangles: usize,
    /// Axis-aligned bounding box, `[min, max]`.
    pub bounding_box: [[f64; 3]; 2],
    /// Every edge shared by exactly two triangles.
    pub closed: bool,
    /// The z-range (inside the bounding box) in which every horizontal cross-section is one
    /// closed loop; `None` when there is none.
    pub single_loop_z: Option<[f64; 2]>,
    /// Unix seconds.
    pub created_at: f64,
}

/// Where a job is in its life.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum JobState {
    Queued,
    Assigned,
    Running,
    Succeeded,
    Failed,
    Cancelled,
}

impl JobState {
    /// Succeeded, failed and cancelled jobs never change again.
    pub fn is_final(self) -> bool {
        matches!(self, JobState::Succeeded | JobState::Failed | JobState::Cancelled)
    }

    pub fn name(self) -> &'static str {
        match self {
            JobState::Queued => "queued",
            JobState::Assigned => "assigned",
            JobState::Running => "running",
            JobState::Succeeded => "succeeded",
            JobState::Failed => "failed",
            JobState::Cancelled => "cancelled",
        }
    }
}

/// Whose fault a failed job is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum FailureKind {
    /// The input or the options (a surface that cannot be meshed, a spec the pipeline refuses).
    UserError,
    /// The system (a pool that died too often, a disk that filled, a bug).
    SystemError,
}

/// Why a job failed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct JobFailure {
    pub kind: FailureKind,
    /// A stable snake_case code (the pipeline's error class, or `attempts_exhausted`).
    pub code: String,
    pub message: String,
}

/// A file a job produced.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct ArtifactInfo {
    pub name: String,
    pub bytes: u64,
    pub sha256: String,
}

/// Timings of a job, Unix seconds.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct JobTimes {
    pub created_at: f64,
    pub started_at: Option<f64>,
    pub finished_at: Option<f64>,
}

/// A job as `GET /v1/jobs/{id}` shows it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct JobInfo {
    pub id: String,
    pub owner: String,
    pub state: JobState,
    /// The resolved spec (defaults filled in, `output.timestamp` fixed at submission so that a
    /// requeued job writes the same bytes).
    #[cfg_attr(feature = "openapi", schema(value_type = Object))]
    pub spec: JobSpec,
    /// MPI ranks the job needs (8^ℓ for the parallel algorithm, else 1).
    pub ranks: usize,
    /// The pipeline stage last reported, e.g. `trace`.
    pub stage: Option<String>,
    /// The recursion level last reported (parallel algorithm).
    pub level: Option<usize>,
    /// 0–100.
    pub progress: f64,
    pub times: JobTimes,
    /// How many times a pool has leased the job.
    pub attempts: u32,
    pub max_attempts: u32,
    pub error: Option<JobFailure>,
    pub artifacts: Vec<ArtifactInfo>,
    /// True once the retention period has deleted the artifacts.
    pub artifacts_expired: bool,
    /// The pool working on it, while assigned or running.
    pub pool: Option<String>,
}

/// A page of jobs, newest first.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct JobList {
    pub jobs: Vec<JobInfo>,
    /// Pass as `cursor` for the next page; `None` on the last page.
    pub next_cursor: Option<String>,
}

/// What `POST /v1/jobs?dry_run=true` answers: the job as it would run, without running it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct DryRun {
    #[cfg_attr(feature = "openapi", schema(value_type = Object))]
    pub spec: JobSpec,
    #[cfg_attr(feature = "openapi", schema(value_type = Object))]
    pub estimate: crate::estimate::Estimate,
}

/// One thing that happened to a job. `id` increases by one per job, from 1.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct JobEvent {
    pub id: u64,
    pub job_id: String,
    /// Unix seconds.
    pub at: f64,
    #[serde(flatten)]
    pub kind: EventKind,
}

/// What an event says. Serialized with a `type` tag (`state`, `stage_start`, …), which is also
/// the SSE `event:` name.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum EventKind {
    /// The job changed state (`reason` says why: requeued after a lost pool, cancelled by …).
    State {
        state: JobState,
        reason: Option<String>,
    },
    StageStart {
        stage: String,
        level: Option<usize>,
    },
    StageEnd {
        stage: String,
        level: Option<usize>,
        seconds: f64,
    },
    /// `done` of `total` units of a stage; `percent` is the whole job's progress, 0–100.
    Progress {
        stage: String,
        level: Option<usize>,
        done: u64,
        total: u64,
        percent: f64,
    },
    /// Something the user should know (repaired streamlines, clamped points, …).
    Warning {
        message: String,
    },
    /// A file is ready for download.
    Artifact {
        name: String,
        bytes: u64,
        sha256: String,
    },
}

impl EventKind {
    /// The SSE `event:` name, equal to the serialized `type` tag.
    pub fn name(&self) -> &'static str {
        match self {
            EventKind::State { .. } => "state",
            EventKind::StageStart { .. } => "stage_start",
            EventKind::StageEnd { .. } => "stage_end",
            EventKind::Progress { .. } => "progress",
            EventKind::Warning { .. } => "warning",
            EventKind::Artifact { .. } => "artifact",
        }
    }
}

/// A pool introduces itself.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct PoolRegister {
    /// A name for logs and `GET /v1/pools` (e.g. host and Slurm job id).
    pub name: String,
    /// The size of the pool's MPI world.
    pub ranks: usize,
    /// A pool that re-registers after a server restart names the id it had.
    #[serde(default)]
    pub previous_id: Option<String>,
}

/// The server's answer to [`PoolRegister`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct PoolRegistered {
    pub pool_id: String,
    /// Send a heartbeat (or events) at least this often.
    pub heartbeat_seconds: f64,
    /// A lease not renewed for this long expires and the job is requeued.
    pub lease_seconds: f64,
}

/// A registered pool, as the admin sees it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct PoolInfo {
    pub id: String,
    pub name: String,
    pub ranks: usize,
    /// Unix seconds of the last request from the pool.
    pub last_seen: f64,
    /// The job it holds, if any.
    pub job: Option<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct PoolList {
    pub pools: Vec<PoolInfo>,
}

/// A job handed to a pool.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Lease {
    pub lease_id: String,
    pub job_id: String,
    /// 1 for the first attempt.
    pub attempt: u32,
    /// The resolved spec; `surface` is the surface id.
    #[cfg_attr(feature = "openapi", schema(value_type = Object))]
    pub spec: JobSpec,
    pub ranks: usize,
    pub surface_sha256: String,
    pub surface_bytes: u64,
}

/// The server's answer to every lease call.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct LeaseReply {
    /// The user cancelled the job: stop, then call `fail` or simply lease anew.
    pub cancel: bool,
}

/// Progress a pool reports, batched; the server assigns the event ids.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct WorkerEvents {
    pub events: Vec<EventKind>,
}

/// The job ended well; every artifact has been uploaded.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Complete {
    /// The artifact names, so that the server can check none is missing.
    pub artifacts: Vec<String>,
}

/// The job ended with an error.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Fail {
    pub failure: JobFailure,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn events_carry_their_type_tag() {
        let e = JobEvent {
            id: 3,
            job_id: "j".into(),
            at: 1.5,
            kind: EventKind::Progress {
                stage: "trace".into(),
                level: Some(1),
                done: 4,
                total: 8,
                percent: 50.0,
            },
        };
        let json = serde_json::to_string(&e).unwrap();
        assert!(json.contains("\"type\":\"progress\""), "{json}");
        assert_eq!(serde_json::from_str::<JobEvent>(&json).unwrap(), e);
        assert_eq!(e.kind.name(), "progress");
    }

    #[test]
    fn states_are_snake_case() {
        assert_eq!(serde_json::to_string(&JobState::Succeeded).unwrap(), "\"succeeded\"");
        assert!(JobState::Cancelled.is_final() && !JobState::Running.is_final());
    }
}
