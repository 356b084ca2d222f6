//! `POST /v1/jobs` (create, `?dry_run=true`, `Idempotency-Key`), `GET /v1/jobs` (own jobs,
//! newest first, `state`, `limit`, `cursor`), `GET /v1/jobs/{id}`, `DELETE /v1/jobs/{id}`.
//!
//! A spec is parsed strictly (unknown fields and wrong types are 422 `invalid_spec` with the
//! field path), validated (`JobSpec::validate`, every field with its allowed range), resolved
//! (`output.timestamp` fixed to the creation time when unset, so that a requeued or rerun job
//! writes the same bytes) and estimated (`proto::estimate`): more ranks than `max_ranks`, more
//! output or memory than the limits is 422 `too_large`.

use std::collections::HashMap;
use std::sync::Arc;

use axum::Json;
use axum::extract::{Path, Query, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use myomesh_proto::api::{DryRun, ErrorBody, JobInfo, JobList, JobState, codes};
use myomesh_proto::estimate::{Estimate, estimate};
use myomesh_proto::spec::{
    FiberSpec, FieldError, JobSpec, LayersSpec, MeshSpec, OutputSpec, SplineSpec, SurfaceSpec,
};
use serde::de::DeserializeOwned;
use serde_json::Value;
use sha2::{Digest, Sha256};

use crate::app::{AppState, JsonBody};
use crate::auth::{Principal, UserAuth};
use crate::config::{Config, Role};
use crate::error::ApiError;
use crate::scheduler::{JobView, NewJob};
use crate::store::queries::{self as q, now, parse_state};

/// Most jobs on one page of `GET /v1/jobs`.
const MAX_PAGE: usize = 200;

#[utoipa::path(post, path = "/v1/jobs", tag = "jobs",
    params(("dry_run" = Option<bool>, Query, description = "answer the resolved spec and the estimate; create nothing"),
        ("Idempotency-Key" = Option<String>, Header, description = "same key + same body → the same job")),
    request_body(content = Object, content_type = "application/json", description = "a JobSpec whose `surface` is a surface id"),
    responses((status = 201, description = "queued", body = JobInfo), (status = 200, description = "idempotent replay, or the DryRun", body = DryRun),
        (status = 404, description = "no such surface", body = ErrorBody), (status = 409, description = "idempotency_in_progress", body = ErrorBody),
        (status = 422, description = "invalid_spec, too_large, idempotency_mismatch (with `fields`)", body = ErrorBody),
        (status = 429, description = "too many queued jobs (Retry-After)", body = ErrorBody), (status = 401, description = "no or unknown token", body = ErrorBody), (status = 403, description = "wrong kind of token", body = ErrorBody)), security(("bearer" = [])))]
pub async fn create(
    State(state): State<AppState>,
    UserAuth(who): UserAuth,
    Query(query): Query<HashMap<String, String>>,
    headers: HeaderMap,
    body: JsonBody,
) -> Result<Response, ApiError> {
    let created_at = now();
    let spec = parse_spec(&body.0)?;
    let spec = resolve(spec, created_at);
    let est = estimate(&spec);
    check_size(&spec, &est, &state.config)?;
    let dry_run = query.get("dry_run").is_some_and(|v| v == "true" || v == "1");
    if dry_run {
        check_surface(&state, &who, &spec.surface).await?;
        return Ok(Json(DryRun { spec, estimate: est }).into_response());
    }
    let key = headers
        .get("idempotency-key")
        .map(|v| v.to_str().map(str::to_string))
        .transpose()
        .map_err(|_| ApiError::bad_request("the Idempotency-Key header is not text"))?;
    let _guard = match &key {
        Some(k) => Some(InFlight::claim(&state, &who.name, k)?),
        None => None,
    };
    let body_sha = hex::encode(Sha256::digest(&body.0));
    let job = NewJob {
        owner: who.name.clone(),
        any_surface: who.role == Role::Admin,
        ranks: est.ranks,
        spec,
        created_at,
        idempotency: key.map(|k| (k, body_sha)),
    };
    let (info, new) = state.scheduler.create(job).await?;
    let status = if new { StatusCode::CREATED } else { StatusCode::OK };
    Ok((status, json_bytes(&info)).into_response())
}

/// A claimed `(owner, Idempotency-Key)`: a second request with the same key while the first
/// is being created answers 409.
struct InFlight {
    state: AppState,
    key: (String, String),
}

impl InFlight {
    fn claim(state: &AppState, owner: &str, key: &str) -> Result<InFlight, ApiError> {
        let k = (owner.to_string(), key.to_string());
        let mut set = state.creating.lock().unwrap_or_else(|e| e.into_inner());
        if !set.insert(k.clone()) {
            return Err(ApiError::new(
                codes::IDEMPOTENCY_IN_PROGRESS,
                format!("a request with Idempotency-Key {key:?} is still being processed; retry"),
            ));
        }
        Ok(InFlight { state: state.clone(), key: k })
    }
}

impl Drop for InFlight {
    fn drop(&mut self) {
        self.state.creating.lock().unwrap_or_else(|e| e.into_inner()).remove(&self.key);
    }
}

async fn check_surface(state: &AppState, who: &Principal, id: &str) -> Result<(), ApiError> {
    let id = id.to_string();
    let found = state.scheduler.store().call(move |c| Ok(q::surface(c, &id)?)).await?;
    match found {
        Some((owner, _)) if who.may_see(&owner) => Ok(()),
        _ => Err(ApiError::not_found("surface")),
    }
}

/// Parses a spec strictly; every problem is a [`FieldError`] with its path.
pub fn parse_spec(body: &[u8]) -> Result<JobSpec, ApiError> {
    let value: Value = serde_json::from_slice(body)
        .map_err(|e| ApiError::bad_request(format!("the body is not JSON: {e}")))?;
    let spec: JobSpec = match serde_json::from_value(value.clone()) {
        Ok(s) => s,
        Err(e) => {
            let mut fields = spec_field_errors(&value);
            if fields.is_empty() {
                fields.push(FieldError {
                    field: String::new(),
                    value: short(&value),
                    allowed: e.to_string(),
                });
            }
            let names: Vec<&str> = fields.iter().map(|f| f.field.as_str()).collect();
            return Err(ApiError::new(
                codes::INVALID_SPEC,
                format!("invalid job spec: {}", names.join(", ")),
            )
            .with_fields(fields));
        }
    };
    spec.validate()
        .map_err(|e| ApiError::new(codes::INVALID_SPEC, e.to_string()).with_fields(e.errors))?;
    Ok(spec)
}

/// Finds which fields of a spec that does not deserialize are at fault: each section is
/// deserialized on its own, then key by key (every section field has a default).
fn spec_field_errors(value: &Value) -> Vec<FieldError> {
    let mut out = Vec::new();
    let Some(obj) = value.as_object() else {
        return vec![FieldError {
            field: String::new(),
            value: short(value),
            allowed: "a JSON object".into(),
        }];
    };
    if !obj.contains_key("surface") {
        out.push(FieldError {
            field: "surface".into(),
            value: "missing".into(),
            allowed: "the id of an uploaded surface".into(),
        });
    }
    for (k, v) in obj {
        match k.as_str() {
            "surface" => probe::<String>("surface", v, &mut out),
            "surface_options" => probe::<SurfaceSpec>(k, v, &mut out),
            "mesh" => probe::<MeshSpec>(k, v, &mut out),
            "output" => probe::<OutputSpec>(k, v, &mut out),
            "fibers" => probe::<Option<FiberSpec>>(k, v, &mut out),
            "spline" => probe::<Option<SplineSpec>>(k, v, &mut out),
            "layers" => probe::<Option<LayersSpec>>(k, v, &mut out),
            _ => out.push(FieldError {
                field: k.clone(),
                value: short(v),
                allowed: "unknown field; the spec has surface, surface_options, mesh, output, fibers, spline, layers".into(),
            }),
        }
    }
    out
}

fn probe<T: DeserializeOwned>(path: &str, v: &Value, out: &mut Vec<FieldError>) {
    let Err(whole) = serde_json::from_value::<T>(v.clone()) else { return };
    if let Some(obj) = v.as_object() {
        let before = out.len();
        for (k, item) in obj {
            let one = Value::Object([(k.clone(), item.clone())].into_iter().collect());
            if let Err(e) = serde_json::from_value::<T>(one) {
                out.push(FieldError {
                    field: format!("{path}.{k}"),
                    value: short(item),
                    allowed: e.to_string(),
                });
            }
        }
        if out.len() > before {
            return;
        }
    }
    out.push(FieldError { field: path.to_string(), value: short(v), allowed: whole.to_string() });
}

/// A value as the user wrote it, cut to a readable length.
fn short(v: &Value) -> String {
    let s = v.to_string();
    if s.chars().count() > 80 {
        format!("{}…", s.chars().take(80).collect::<String>())
    } else {
        s
    }
}

/// The spec as it will run: `output.timestamp` fixed at creation.
pub fn resolve(mut spec: JobSpec, created_at: f64) -> JobSpec {
    if spec.output.timestamp.is_none() {
        spec.output.timestamp = Some(created_at as i64);
    }
    spec
}

/// Refuses jobs larger than any pool or the limits allow, naming the field to change.
pub fn check_size(spec: &JobSpec, est: &Estimate, config: &Config) -> Result<(), ApiError> {
    let mut fields = Vec::new();
    if est.ranks > config.max_ranks {
        let level = spec.fibers.as_ref().map_or(0, |f| f.level);
        fields.push(FieldError {
            field: "fibers.level".into(),
            value: level.to_string(),
            allowed: format!(
                "a level whose 8^level ranks fit the largest pool ({} ranks): the job needs {}",
                config.max_ranks, est.ranks
            ),
        });
    }
    if est.output_bytes > config.max_output_bytes {
        fields.push(FieldError {
            field: "fibers.fibers".into(),
            value: format!("{} bytes of output", est.output_bytes),
            allowed: format!(
                "at most {} bytes of output (fewer fibers or a longer element_length)",
                config.max_output_bytes
            ),
        });
    }
    if est.memory_bytes > config.max_memory_bytes {
        fields.push(FieldError {
            field: "mesh".into(),
            value: format!("{} bytes of memory per rank", est.memory_bytes),
            allowed: format!(
                "at most {} bytes (a smaller grid, fewer slices or a lower refinement)",
                config.max_memory_bytes
            ),
        });
    }
    if fields.is_empty() {
        return Ok(());
    }
    Err(ApiError::new(codes::TOO_LARGE, "the job is larger than this service runs")
        .with_fields(fields))
}

#[utoipa::path(get, path = "/v1/jobs", tag = "jobs",
    params(("state" = Option<JobState>, Query), ("limit" = Option<usize>, Query, description = "1–200, default 50"), ("cursor" = Option<String>, Query, description = "next_cursor of the previous page")),
    responses((status = 200, description = "own jobs (admin: all), newest first", body = JobList), (status = 401, description = "no or unknown token", body = ErrorBody), (status = 403, description = "wrong kind of token", body = ErrorBody)), security(("bearer" = [])))]
pub async fn list(
    State(state): State<AppState>,
    UserAuth(who): UserAuth,
    Query(query): Query<HashMap<String, String>>,
) -> Result<Json<JobList>, ApiError> {
    let st = match query.get("state") {
        Some(s) => Some(parse_state(s).ok_or_else(|| {
            ApiError::bad_request(format!(
                "unknown state {s:?}: queued, assigned, running, succeeded, failed or cancelled"
            ))
        })?),
        None => None,
    };
    let limit = match query.get("limit") {
        Some(l) => {
            l.parse::<usize>().ok().filter(|&n| (1..=MAX_PAGE).contains(&n)).ok_or_else(|| {
                ApiError::bad_request(format!("limit must be an integer in [1, {MAX_PAGE}]"))
            })?
        }
        None => 50,
    };
    let cursor = match query.get("cursor") {
        Some(c) => Some(c.parse::<i64>().map_err(|_| ApiError::bad_request("invalid cursor"))?),
        None => None,
    };
    let owner = (who.role != Role::Admin).then_some(who.name);
    let rows = state
        .scheduler
        .store()
        .call(move |c| Ok(q::list_jobs(c, owner.as_deref(), st, cursor, limit)?))
        .await?;
    let next_cursor =
        (rows.len() == limit).then(|| rows.last().map(|r| r.seq.to_string())).flatten();
    Ok(Json(JobList { jobs: rows.into_iter().map(|r| r.info).collect(), next_cursor }))
}

/// The job if `who` may see it (others' jobs are 404).
pub async fn visible_job(
    state: &AppState,
    who: &Principal,
    id: &str,
) -> Result<Arc<JobView>, ApiError> {
    match state.scheduler.job(id).await? {
        Some(j) if who.may_see(&j.info.owner) => Ok(j),
        _ => Err(ApiError::not_found("job")),
    }
}

#[utoipa::path(get, path = "/v1/jobs/{id}", tag = "jobs", params(("id" = String, Path)),
    responses((status = 200, description = "the job", body = JobInfo), (status = 404, description = "no such job", body = ErrorBody), (status = 401, description = "no or unknown token", body = ErrorBody), (status = 403, description = "wrong kind of token", body = ErrorBody)), security(("bearer" = [])))]
pub async fn get_job(
    State(state): State<AppState>,
    UserAuth(who): UserAuth,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    Ok(json_bytes(&*visible_job(&state, &who, &id).await?))
}

#[utoipa::path(delete, path = "/v1/jobs/{id}", tag = "jobs", params(("id" = String, Path)),
    responses((status = 200, description = "cancelled", body = JobInfo), (status = 409, description = "already final", body = ErrorBody), (status = 404, description = "no such job", body = ErrorBody), (status = 401, description = "no or unknown token", body = ErrorBody), (status = 403, description = "wrong kind of token", body = ErrorBody)), security(("bearer" = [])))]
pub async fn cancel(
    State(state): State<AppState>,
    UserAuth(who): UserAuth,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    visible_job(&state, &who, &id).await?;
    Ok(json_bytes(&*state.scheduler.cancel(&id, who.name).await?))
}

/// The view's cached JSON as a response.
fn json_bytes(view: &JobView) -> Response {
    ([(header::CONTENT_TYPE, "application/json")], view.json.clone()).into_response()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fields(body: &str) -> Vec<String> {
        parse_spec(body.as_bytes()).unwrap_err().fields.into_iter().map(|f| f.field).collect()
    }

    #[test]
    fn spec_errors_name_their_fields() {
        assert_eq!(fields(r#"{"surface": "s", "mesh": {"gird": 7}}"#), ["mesh.gird"]);
        assert_eq!(
            fields(r#"{"surface": "s", "mesh": {"grid": "x", "slices": 5}}"#),
            ["mesh.grid"]
        );
        assert_eq!(fields(r#"{"surface": "s", "colour": 1}"#), ["colour"]);
        assert_eq!(fields(r#"{"mesh": {}}"#), ["surface"]);
        assert_eq!(fields(r#"{"surface": "s", "mesh": {"grid": 2}}"#), ["mesh.grid"]);
        assert_eq!(fields(r#"{"surface": "s", "fibers": {"fibers": 4}}"#), ["fibers.fibers"]);
        assert_eq!(parse_spec(b"{").unwrap_err().code, codes::BAD_REQUEST);
    }

    #[test]
    fn resolving_fixes_the_timestamp() {
        let spec = resolve(JobSpec::new("s"), 1234.7);
        assert_eq!(spec.output.timestamp, Some(1234));
        let mut set = JobSpec::new("s");
        set.output.timestamp = Some(5);
        assert_eq!(resolve(set, 1234.0).output.timestamp, Some(5));
    }
}
