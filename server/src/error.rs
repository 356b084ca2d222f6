//! The one error type of the HTTP layer and its one mapping to a status and an [`ErrorBody`].
//!
//! Every handler returns `Result<_, ApiError>`. The code (one of [`codes`]) decides the status
//! in [`status_of`], nowhere else. Internal failures are logged with their details and answer
//! a generic message. The request id is filled in by the middleware in `app.rs`, which finds
//! the body in the response extensions.

use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use myomesh_proto::api::{ErrorBody, codes};
use myomesh_proto::spec::FieldError;

/// An error answer: a stable code, a message for a person, the fields at fault.
#[derive(Debug, Clone)]
pub struct ApiError {
    pub code: &'static str,
    pub message: String,
    pub fields: Vec<FieldError>,
    /// `Retry-After` seconds (429) or the artifact length (416, for `Content-Range`).
    pub extra: Option<u64>,
}

/// The HTTP status of every error code.
pub fn status_of(code: &str) -> StatusCode {
    match code {
        codes::BAD_REQUEST | codes::INVALID_STL => StatusCode::BAD_REQUEST,
        codes::UNSUITABLE_SURFACE
        | codes::INVALID_SPEC
        | codes::TOO_LARGE
        | codes::IDEMPOTENCY_MISMATCH => StatusCode::UNPROCESSABLE_ENTITY,
        codes::IDEMPOTENCY_IN_PROGRESS | codes::CONFLICT | codes::LEASE_LOST => {
            StatusCode::CONFLICT
        }
        codes::UNAUTHORIZED => StatusCode::UNAUTHORIZED,
        codes::FORBIDDEN => StatusCode::FORBIDDEN,
        codes::NOT_FOUND => StatusCode::NOT_FOUND,
        codes::GONE => StatusCode::GONE,
        codes::PAYLOAD_TOO_LARGE => StatusCode::PAYLOAD_TOO_LARGE,
        codes::RANGE_NOT_SATISFIABLE => StatusCode::RANGE_NOT_SATISFIABLE,
        codes::TOO_MANY_JOBS => StatusCode::TOO_MANY_REQUESTS,
        codes::INSUFFICIENT_STORAGE => StatusCode::INSUFFICIENT_STORAGE,
        codes::UNAVAILABLE => StatusCode::SERVICE_UNAVAILABLE,
        _ => StatusCode::INTERNAL_SERVER_ERROR,
    }
}

impl ApiError {
    pub fn new(code: &'static str, message: impl Into<String>) -> ApiError {
        ApiError { code, message: message.into(), fields: Vec::new(), extra: None }
    }
    pub fn bad_request(m: impl Into<String>) -> ApiError {
        ApiError::new(codes::BAD_REQUEST, m)
    }
    pub fn not_found(what: &str) -> ApiError {
        ApiError::new(codes::NOT_FOUND, format!("no such {what}"))
    }
    pub fn conflict(m: impl Into<String>) -> ApiError {
        ApiError::new(codes::CONFLICT, m)
    }
    pub fn lease_lost() -> ApiError {
        ApiError::new(
            codes::LEASE_LOST,
            "the lease is no longer valid (expired, cancelled or finished): drop the job and lease anew",
        )
    }
    pub fn unauthorized(m: impl Into<String>) -> ApiError {
        ApiError::new(codes::UNAUTHORIZED, m)
    }
    pub fn forbidden(m: impl Into<String>) -> ApiError {
        ApiError::new(codes::FORBIDDEN, m)
    }
    pub fn payload_too_large(limit: u64) -> ApiError {
        ApiError::new(
            codes::PAYLOAD_TOO_LARGE,
            format!("the body exceeds the limit of {limit} bytes"),
        )
    }
    pub fn with_fields(mut self, fields: Vec<FieldError>) -> ApiError {
        self.fields = fields;
        self
    }
    pub fn unavailable() -> ApiError {
        ApiError::new(codes::UNAVAILABLE, "the server is shutting down; retry shortly")
    }

    /// A failure that is not the client's: logged with its details, answered generically.
    pub fn internal(err: impl std::fmt::Display) -> ApiError {
        tracing::error!(error = %err, "internal error");
        ApiError::new(codes::INTERNAL, "internal server error (details are in the server log)")
    }

    pub fn status(&self) -> StatusCode {
        status_of(self.code)
    }

    pub fn body(&self) -> ErrorBody {
        ErrorBody {
            code: self.code.to_string(),
            message: self.message.clone(),
            fields: self.fields.clone(),
            request_id: None,
        }
    }
}

impl std::fmt::Display for ApiError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.code, self.message)
    }
}

impl From<std::io::Error> for ApiError {
    fn from(e: std::io::Error) -> ApiError {
        if e.kind() == std::io::ErrorKind::StorageFull {
            tracing::error!(error = %e, "disk full");
            return ApiError::new(
                codes::INSUFFICIENT_STORAGE,
                "the server's disk is full; nothing was stored",
            );
        }
        ApiError::internal(e)
    }
}

impl From<rusqlite::Error> for ApiError {
    fn from(e: rusqlite::Error) -> ApiError {
        if let rusqlite::Error::SqliteFailure(f, _) = &e {
            if f.code == rusqlite::ErrorCode::DiskFull {
                return ApiError::new(codes::INSUFFICIENT_STORAGE, "the server's disk is full");
            }
        }
        ApiError::internal(e)
    }
}

impl From<tokio::task::JoinError> for ApiError {
    fn from(e: tokio::task::JoinError) -> ApiError {
        ApiError::internal(e)
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let status = self.status();
        let body = self.body();
        let json = serde_json::to_vec(&body).expect("an ErrorBody always serializes");
        let mut response =
            (status, [(header::CONTENT_TYPE, "application/json")], json).into_response();
        let headers = response.headers_mut();
        match (self.code, self.extra) {
            (codes::TOO_MANY_JOBS, Some(s)) => {
                headers.insert(header::RETRY_AFTER, HeaderValue::from(s));
            }
            (codes::RANGE_NOT_SATISFIABLE, Some(len)) => {
                if let Ok(v) = HeaderValue::from_str(&format!("bytes */{len}")) {
                    headers.insert(header::CONTENT_RANGE, v);
                }
            }
            (codes::UNAUTHORIZED, _) => {
                headers.insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
            }
            _ => {}
        }
        response.extensions_mut().insert(body);
        response
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_code_has_its_status() {
        let all = [
            (codes::BAD_REQUEST, 400),
            (codes::INVALID_STL, 400),
            (codes::UNSUITABLE_SURFACE, 422),
            (codes::INVALID_SPEC, 422),
            (codes::TOO_LARGE, 422),
            (codes::IDEMPOTENCY_MISMATCH, 422),
            (codes::IDEMPOTENCY_IN_PROGRESS, 409),
            (codes::UNAUTHORIZED, 401),
            (codes::FORBIDDEN, 403),
            (codes::NOT_FOUND, 404),
            (codes::GONE, 410),
            (codes::CONFLICT, 409),
            (codes::LEASE_LOST, 409),
            (codes::PAYLOAD_TOO_LARGE, 413),
            (codes::RANGE_NOT_SATISFIABLE, 416),
            (codes::TOO_MANY_JOBS, 429),
            (codes::INSUFFICIENT_STORAGE, 507),
            (codes::INTERNAL, 500),
            (codes::UNAVAILABLE, 503),
        ];
        for (code, status) in all {
            assert_eq!(status_of(code).as_u16(), status, "{code}");
        }
    }
}
