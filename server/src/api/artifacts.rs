//! `GET /v1/jobs/{id}/artifacts/{name}`: a job's file, streamed from disk, with `Range`
//! (206/416), `ETag` = the sha256 in quotes and `If-None-Match` (304). After the retention
//! period it answers 410 `gone`.

use axum::extract::{Path, State};
use axum::http::HeaderMap;
use axum::response::Response;
use myomesh_proto::api::{ErrorBody, codes};

use crate::api::jobs::visible_job;
use crate::api::serve_file;
use crate::app::AppState;
use crate::auth::UserAuth;
use crate::error::ApiError;

#[utoipa::path(get, path = "/v1/jobs/{id}/artifacts/{name}", tag = "jobs",
    params(("id" = String, Path), ("name" = String, Path), ("Range" = Option<String>, Header), ("If-None-Match" = Option<String>, Header)),
    responses((status = 200, description = "the file; ETag = \"sha256\"", content_type = "application/octet-stream"), (status = 206, description = "the range"),
        (status = 304, description = "not modified"), (status = 404, description = "no such job or artifact", body = ErrorBody),
        (status = 410, description = "deleted by the retention period", body = ErrorBody), (status = 416, description = "unsatisfiable range", body = ErrorBody), (status = 401, description = "no or unknown token", body = ErrorBody), (status = 403, description = "wrong kind of token", body = ErrorBody)), security(("bearer" = [])))]
pub async fn download(
    State(state): State<AppState>,
    UserAuth(who): UserAuth,
    Path((id, name)): Path<(String, String)>,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    let view = visible_job(&state, &who, &id).await?;
    let job = &view.info;
    let artifact = job.artifacts.iter().find(|a| a.name == name);
    if job.artifacts_expired {
        return Err(ApiError::new(
            codes::GONE,
            format!(
                "the job's artifacts were deleted after the retention period of {} hours",
                state.config.retention_hours
            ),
        ));
    }
    let artifact = artifact.ok_or_else(|| ApiError::not_found("artifact"))?;
    serve_file(&state.dirs.artifact(&id, &name), &artifact.sha256, &name, &headers).await
}
