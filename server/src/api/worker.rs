//! The worker API (worker and admin tokens): pool registration, the long-poll lease, the
//! job's surface, heartbeats, batched events, artifact uploads, complete and fail.
//!
//! Artifact uploads stream into `tmp/` with their sha256; a body whose hash differs from
//! `X-Sha256` is refused and removed. Only a verified file is renamed into
//! `artifacts/JOB/NAME`, and only after the rename does the scheduler add the row and the
//! `artifact` event.

use std::collections::HashMap;
use std::time::Duration;

use axum::Json;
use axum::body::Body;
use axum::extract::{Path, Query, State};
use axum::http::{HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use myomesh_proto::api::{
    ArtifactInfo, Complete, ErrorBody, Fail, Lease, LeaseReply, PoolRegister, PoolRegistered,
    WorkerEvents,
};

use crate::api::serve_file;
use crate::app::{AppState, JsonBody};
use crate::auth::WorkerAuth;
use crate::blobs::{receive, valid_artifact_name};
use crate::error::ApiError;

#[utoipa::path(post, path = "/v1/worker/pools", tag = "worker", request_body = PoolRegister,
    responses((status = 200, description = "registered", body = PoolRegistered), (status = 401, description = "no or unknown token", body = ErrorBody), (status = 403, description = "wrong kind of token", body = ErrorBody)), security(("bearer" = [])))]
pub async fn register(
    State(state): State<AppState>,
    WorkerAuth(who): WorkerAuth,
    body: JsonBody,
) -> Result<Json<PoolRegistered>, ApiError> {
    let reg: PoolRegister = body.parse()?;
    if reg.ranks == 0 {
        return Err(ApiError::bad_request("a pool has at least one rank"));
    }
    let name = if reg.name.is_empty() { who.name } else { reg.name };
    tracing::info!(%name, ranks = reg.ranks, "pool registers");
    let pool_id = state.scheduler.register(name, reg.ranks, reg.previous_id).await?;
    Ok(Json(PoolRegistered {
        pool_id,
        heartbeat_seconds: state.config.heartbeat_seconds,
        lease_seconds: state.config.lease_seconds,
    }))
}

/// Long poll: a lease as soon as a fitting job is queued, or 204 after `wait` seconds.
#[utoipa::path(post, path = "/v1/worker/pools/{pool}/lease", tag = "worker",
    params(("pool" = String, Path), ("wait" = Option<f64>, Query, description = "long-poll seconds")),
    responses((status = 200, description = "a job that fits the pool", body = Lease), (status = 204, description = "none within the wait"),
        (status = 404, description = "unknown pool: register again", body = ErrorBody), (status = 401, description = "no or unknown token", body = ErrorBody), (status = 403, description = "wrong kind of token", body = ErrorBody)), security(("bearer" = [])))]
pub async fn lease(
    State(state): State<AppState>,
    _who: WorkerAuth,
    Path(pool): Path<String>,
    Query(query): Query<HashMap<String, String>>,
) -> Result<Response, ApiError> {
    let wait = match query.get("wait") {
        Some(w) => w
            .parse::<f64>()
            .ok()
            .filter(|w| w.is_finite() && *w >= 0.0)
            .ok_or_else(|| ApiError::bad_request("wait must be a number of seconds ≥ 0"))?,
        None => 0.0,
    };
    let wait = wait.min(state.config.max_lease_wait_seconds);
    let deadline = tokio::time::Instant::now() + Duration::from_secs_f64(wait);
    let stop = state.shutdown_signal();
    tokio::pin!(stop);
    loop {
        // Registered before the attempt, so that a job queued during it wakes this poll.
        let notified = state.scheduler.queued.notified();
        tokio::pin!(notified);
        notified.as_mut().enable();
        if let Some(lease) = state.scheduler.try_lease(&pool).await? {
            tracing::info!(job = %lease.job_id, %pool, attempt = lease.attempt, "leased");
            return Ok(Json(lease).into_response());
        }
        tokio::select! {
            _ = &mut notified => {}
            _ = tokio::time::sleep_until(deadline) => return Ok(StatusCode::NO_CONTENT.into_response()),
            _ = &mut stop => return Ok(StatusCode::NO_CONTENT.into_response()),
        }
    }
}

/// The leased job's STL bytes.
#[utoipa::path(get, path = "/v1/worker/leases/{lease}/surface", tag = "worker", params(("lease" = String, Path)),
    responses((status = 200, description = "the STL bytes", content_type = "application/octet-stream"), (status = 409, description = "lease_lost: drop the job, lease anew", body = ErrorBody), (status = 401, description = "no or unknown token", body = ErrorBody), (status = 403, description = "wrong kind of token", body = ErrorBody)), security(("bearer" = [])))]
pub async fn surface(
    State(state): State<AppState>,
    _who: WorkerAuth,
    Path(lease): Path<String>,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    let job = state.scheduler.leased_job(&lease).await?;
    let id = job.info.spec.surface.clone();
    let found =
        state.scheduler.store().call(move |c| Ok(crate::store::queries::surface(c, &id)?)).await?;
    let (_, s) = found.ok_or_else(|| ApiError::internal("the leased job's surface is missing"))?;
    serve_file(&state.dirs.surface(&s.sha256), &s.sha256, "surface.stl", &headers).await
}

#[utoipa::path(post, path = "/v1/worker/leases/{lease}/heartbeat", tag = "worker", params(("lease" = String, Path)),
    responses((status = 200, description = "renewed", body = LeaseReply), (status = 409, description = "lease_lost: drop the job, lease anew", body = ErrorBody), (status = 401, description = "no or unknown token", body = ErrorBody), (status = 403, description = "wrong kind of token", body = ErrorBody)), security(("bearer" = [])))]
pub async fn heartbeat(
    State(state): State<AppState>,
    _who: WorkerAuth,
    Path(lease): Path<String>,
) -> Result<Json<LeaseReply>, ApiError> {
    Ok(Json(state.scheduler.report(&lease, Vec::new()).await?))
}

#[utoipa::path(post, path = "/v1/worker/leases/{lease}/events", tag = "worker", params(("lease" = String, Path)), request_body = WorkerEvents,
    responses((status = 200, description = "recorded (state and artifact events are the server's and are dropped)", body = LeaseReply), (status = 409, description = "lease_lost: drop the job, lease anew", body = ErrorBody), (status = 401, description = "no or unknown token", body = ErrorBody), (status = 403, description = "wrong kind of token", body = ErrorBody)), security(("bearer" = [])))]
pub async fn events(
    State(state): State<AppState>,
    _who: WorkerAuth,
    Path(lease): Path<String>,
    body: JsonBody,
) -> Result<Json<LeaseReply>, ApiError> {
    let batch: WorkerEvents = body.parse()?;
    Ok(Json(state.scheduler.report(&lease, batch.events).await?))
}

#[utoipa::path(put, path = "/v1/worker/leases/{lease}/artifacts/{name}", tag = "worker",
    params(("lease" = String, Path), ("name" = String, Path), ("X-Sha256" = String, Header, description = "hex sha256 of the body")),
    request_body(content = String, content_type = "application/octet-stream"),
    responses((status = 201, description = "verified and stored", body = ArtifactInfo), (status = 400, description = "bad name or sha256 mismatch", body = ErrorBody), (status = 409, description = "lease_lost: drop the job, lease anew", body = ErrorBody), (status = 401, description = "no or unknown token", body = ErrorBody), (status = 403, description = "wrong kind of token", body = ErrorBody)), security(("bearer" = [])))]
pub async fn upload_artifact(
    State(state): State<AppState>,
    _who: WorkerAuth,
    Path((lease, name)): Path<(String, String)>,
    headers: HeaderMap,
    body: Body,
) -> Result<(StatusCode, Json<ArtifactInfo>), ApiError> {
    if !valid_artifact_name(&name) {
        return Err(ApiError::bad_request(format!(
            "artifact name {name:?}: 1-128 characters of A-Z a-z 0-9 . _ -, not starting with a dot"
        )));
    }
    let expected = headers
        .get("x-sha256")
        .and_then(|v| v.to_str().ok())
        .map(|s| s.trim().to_ascii_lowercase())
        .filter(|s| s.len() == 64 && s.bytes().all(|b| b.is_ascii_hexdigit()))
        .ok_or_else(|| {
            ApiError::bad_request("header X-Sha256 with the body's hex sha256 is required")
        })?;
    let job = state.scheduler.leased_job(&lease).await?;
    let received = receive(
        body.into_data_stream(),
        &state.dirs.tmp,
        "artifact",
        state.config.max_artifact_bytes,
    )
    .await?;
    if received.sha256 != expected {
        return Err(ApiError::bad_request(format!(
            "the body's sha256 is {}, X-Sha256 says {expected}: the upload was corrupted; send it again",
            received.sha256
        )));
    }
    let info =
        ArtifactInfo { name: name.clone(), bytes: received.bytes, sha256: received.sha256.clone() };
    let target = state.dirs.artifact(&job.info.id, &name);
    let file = received.file;
    tokio::task::spawn_blocking(move || file.persist(&target)).await??;
    state.scheduler.add_artifact(&lease, info.clone()).await?;
    tracing::info!(job = %job.info.id, artifact = %name, bytes = info.bytes, "artifact stored");
    Ok((StatusCode::CREATED, Json(info)))
}

#[utoipa::path(post, path = "/v1/worker/leases/{lease}/complete", tag = "worker", params(("lease" = String, Path)), request_body = Complete,
    responses((status = 200, description = "succeeded (cancel: true if the user cancelled first)", body = LeaseReply), (status = 400, description = "a named artifact was not uploaded", body = ErrorBody), (status = 409, description = "lease_lost: drop the job, lease anew", body = ErrorBody), (status = 401, description = "no or unknown token", body = ErrorBody), (status = 403, description = "wrong kind of token", body = ErrorBody)), security(("bearer" = [])))]
pub async fn complete(
    State(state): State<AppState>,
    _who: WorkerAuth,
    Path(lease): Path<String>,
    body: JsonBody,
) -> Result<Json<LeaseReply>, ApiError> {
    let c: Complete = body.parse()?;
    Ok(Json(state.scheduler.complete(&lease, c.artifacts).await?))
}

#[utoipa::path(post, path = "/v1/worker/leases/{lease}/fail", tag = "worker", params(("lease" = String, Path)), request_body = Fail,
    responses((status = 200, description = "user_error: failed; system_error: requeued while attempts last", body = LeaseReply), (status = 409, description = "lease_lost: drop the job, lease anew", body = ErrorBody), (status = 401, description = "no or unknown token", body = ErrorBody), (status = 403, description = "wrong kind of token", body = ErrorBody)), security(("bearer" = [])))]
pub async fn fail(
    State(state): State<AppState>,
    _who: WorkerAuth,
    Path(lease): Path<String>,
    body: JsonBody,
) -> Result<Json<LeaseReply>, ApiError> {
    let f: Fail = body.parse()?;
    Ok(Json(state.scheduler.fail(&lease, f.failure).await?))
}
