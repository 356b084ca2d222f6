//! `POST /v1/surfaces` (raw STL body or multipart field `file`; `?allow_open=true` accepts
//! surfaces that need repair) and `GET /v1/surfaces/{id}`.
//!
//! The body streams into `tmp/` with the size limit and its sha256; the same user uploading
//! the same bytes gets the existing surface (200). Otherwise the file is parsed and checked
//! on a blocking thread, renamed to `surfaces/SHA.stl`, and only then is the row inserted
//! (201). A refused upload leaves nothing on disk.

use std::collections::HashMap;

use axum::Json;
use axum::extract::{FromRequest, Multipart, Path, Query, Request, State};
use axum::http::{StatusCode, header};
use futures_util::TryStreamExt;
use myomesh_proto::api::{ErrorBody, SurfaceInfo};

use crate::app::AppState;
use crate::auth::UserAuth;
use crate::blobs::{Received, receive};
use crate::checks::check_stl;
use crate::error::ApiError;
use crate::store::queries::{self as q, now};

#[utoipa::path(post, path = "/v1/surfaces", tag = "surfaces",
    params(("allow_open" = Option<bool>, Query, description = "accept open surfaces (to be repaired by the job)")),
    request_body(content = String, content_type = "application/octet-stream", description = "the STL bytes (or multipart/form-data with field `file`)"),
    responses((status = 201, description = "stored", body = SurfaceInfo), (status = 200, description = "the same bytes were uploaded before", body = SurfaceInfo),
        (status = 400, description = "empty or not STL (`invalid_stl` says where)", body = ErrorBody), (status = 413, description = "too large", body = ErrorBody),
        (status = 422, description = "open or unsuitable surface", body = ErrorBody), (status = 401, description = "no or unknown token", body = ErrorBody), (status = 403, description = "wrong kind of token", body = ErrorBody)),
    security(("bearer" = [])))]
pub async fn upload(
    State(state): State<AppState>,
    UserAuth(who): UserAuth,
    Query(query): Query<HashMap<String, String>>,
    request: Request,
) -> Result<(StatusCode, Json<SurfaceInfo>), ApiError> {
    let allow_open = query.get("allow_open").is_some_and(|v| v == "true" || v == "1");
    let limit = state.config.max_upload_bytes;
    let multipart = request
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.starts_with("multipart/form-data"));
    let received = if multipart {
        receive_multipart(&state, request, limit).await?
    } else {
        receive(request.into_body().into_data_stream(), &state.dirs.tmp, "upload", limit).await?
    };
    let owner = who.name.clone();
    let sha = received.sha256.clone();
    let existing =
        state.scheduler.store().call(move |c| Ok(q::surface_by_sha(c, &owner, &sha)?)).await?;
    if let Some(s) = existing {
        return Ok((StatusCode::OK, Json(s)));
    }
    let max_triangles = state.config.max_triangles;
    let target = state.dirs.surface(&received.sha256);
    let Received { file, bytes, sha256 } = received;
    let checks = tokio::task::spawn_blocking(move || {
        let data = std::fs::read(file.path())?;
        let checks = check_stl(data, max_triangles, allow_open)?;
        if target.exists() {
            drop(file); // the same bytes are stored already (another user's upload)
        } else {
            file.persist(&target)?;
        }
        Ok::<_, ApiError>(checks)
    })
    .await??;
    let info = SurfaceInfo {
        id: uuid::Uuid::new_v4().to_string(),
        sha256,
        bytes,
        triangles: checks.triangles,
        bounding_box: checks.bounding_box,
        closed: checks.closed,
        single_loop_z: checks.single_loop_z,
        created_at: now(),
    };
    let owner = who.name;
    let row = info.clone();
    let stored = state
        .scheduler
        .store()
        .call(move |c| {
            let tx = c.transaction()?;
            // A concurrent upload of the same bytes may have won the race.
            if let Some(s) = q::surface_by_sha(&tx, &owner, &row.sha256)? {
                return Ok((StatusCode::OK, s));
            }
            q::insert_surface(&tx, &owner, &row)?;
            tx.commit()?;
            Ok((StatusCode::CREATED, row))
        })
        .await?;
    Ok((stored.0, Json(stored.1)))
}

/// The multipart field `file` (or the first field with a file name), streamed.
async fn receive_multipart(
    state: &AppState,
    request: Request,
    limit: u64,
) -> Result<Received, ApiError> {
    let mut form = Multipart::from_request(request, state)
        .await
        .map_err(|e| ApiError::bad_request(format!("invalid multipart body: {e}")))?;
    while let Some(field) =
        form.next_field().await.map_err(|e| ApiError::bad_request(e.to_string()))?
    {
        if field.name() == Some("file") || field.file_name().is_some() {
            let stream = field.map_err(|e| e.to_string());
            return receive(stream, &state.dirs.tmp, "upload", limit).await;
        }
    }
    Err(ApiError::bad_request("the multipart body has no field `file`"))
}

#[utoipa::path(get, path = "/v1/surfaces/{id}", tag = "surfaces", params(("id" = String, Path)),
    responses((status = 200, description = "the surface", body = SurfaceInfo), (status = 404, description = "no such surface", body = ErrorBody), (status = 401, description = "no or unknown token", body = ErrorBody), (status = 403, description = "wrong kind of token", body = ErrorBody)), security(("bearer" = [])))]
pub async fn get_surface(
    State(state): State<AppState>,
    UserAuth(who): UserAuth,
    Path(id): Path<String>,
) -> Result<Json<SurfaceInfo>, ApiError> {
    let found = state.scheduler.store().call(move |c| Ok(q::surface(c, &id)?)).await?;
    match found {
        Some((owner, s)) if who.may_see(&owner) => Ok(Json(s)),
        _ => Err(ApiError::not_found("surface")),
    }
}
