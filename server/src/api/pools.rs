//! `GET /v1/pools` (admin): the registered pools and the job each holds.

use axum::Json;
use axum::extract::State;
use myomesh_proto::api::{ErrorBody, PoolList};

use crate::app::AppState;
use crate::auth::AdminAuth;
use crate::error::ApiError;
use crate::store::queries as q;

#[utoipa::path(get, path = "/v1/pools", tag = "admin", responses((status = 200, description = "registered pools", body = PoolList), (status = 401, description = "no or unknown token", body = ErrorBody), (status = 403, description = "wrong kind of token", body = ErrorBody)), security(("bearer" = [])))]
pub async fn list(
    State(state): State<AppState>,
    _admin: AdminAuth,
) -> Result<Json<PoolList>, ApiError> {
    let pools = state.scheduler.store().call(|c| Ok(q::pools(c)?)).await?;
    Ok(Json(PoolList { pools }))
}
