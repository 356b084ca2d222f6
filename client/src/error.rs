//! The one error type of the client library: what the server refused (with its [`ErrorBody`]
//! and HTTP status), what never reached it (connection errors, which a caller may retry), and
//! what went wrong on this side (files, checksums, answers that are not the API's).

use myomesh_proto::api::{ErrorBody, codes};
use std::path::PathBuf;

/// Everything a [`Client`](crate::Client) call can fail with.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// The server answered with an error status and its JSON [`ErrorBody`].
    #[error("{}", api_message(*status, body))]
    Api {
        /// The HTTP status (400, 401, 404, 409, 422, 429, 500, …).
        status: u16,
        body: ErrorBody,
        /// Seconds from the `Retry-After` header (429, 503), when the server sent one.
        retry_after: Option<u64>,
    },
    /// The server could not be reached or the connection broke (refused, reset, timed out).
    /// Nothing is known about whether the request took effect; retry with back-off.
    #[error("cannot reach the server at {url}: {source}")]
    Connection {
        url: String,
        #[source]
        source: reqwest::Error,
    },
    /// The server answered something that is not the API's (an unexpected status, a body
    /// that is not the documented JSON).
    #[error("unexpected answer from {url} (HTTP {status}): {message}")]
    Protocol { url: String, status: u16, message: String },
    /// A local file could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A download's bytes do not hash to the sha256 the server announced.
    #[error("{name}: sha256 {actual} differs from the announced {expected}")]
    Checksum { name: String, expected: String, actual: String },
    /// The client was set up wrongly (a base URL that is not http://, a token with newlines).
    #[error("{0}")]
    Config(String),
}

impl ClientError {
    /// The HTTP status of an API error.
    pub fn status(&self) -> Option<u16> {
        match self {
            ClientError::Api { status, .. } | ClientError::Protocol { status, .. } => Some(*status),
            _ => None,
        }
    }

    /// The stable error code of an API error (one of [`codes`]).
    pub fn code(&self) -> Option<&str> {
        match self {
            ClientError::Api { body, .. } => Some(&body.code),
            _ => None,
        }
    }

    /// The server's error body, for API errors.
    pub fn body(&self) -> Option<&ErrorBody> {
        match self {
            ClientError::Api { body, .. } => Some(body),
            _ => None,
        }
    }

    /// True for failures that may pass if the same request is sent again later: connection
    /// errors, 5xx answers, 429 and an Idempotency-Key still in progress.
    pub fn is_retryable(&self) -> bool {
        match self {
            ClientError::Connection { .. } => true,
            ClientError::Api { status, body, .. } => {
                *status >= 500
                    || *status == 429
                    || body.code == codes::IDEMPOTENCY_IN_PROGRESS
                    || body.code == codes::UNAVAILABLE
            }
            ClientError::Protocol { status, .. } => *status >= 500,
            _ => false,
        }
    }

    /// True when the server could not be reached at all (or broke the connection).
    pub fn is_connection(&self) -> bool {
        matches!(self, ClientError::Connection { .. })
    }

    /// True when a worker's lease is no longer valid (409 `lease_lost`): drop the job, lease anew.
    pub fn is_lease_lost(&self) -> bool {
        self.code() == Some(codes::LEASE_LOST)
    }

    /// True for 404 `not_found`.
    pub fn is_not_found(&self) -> bool {
        self.code() == Some(codes::NOT_FOUND)
    }
}

/// One line: `HTTP 422 invalid_spec: the message (mesh.grid = 2: an integer in [3, 2001]; …)`.
fn api_message(status: u16, body: &ErrorBody) -> String {
    let mut s = format!("HTTP {status} {}: {}", body.code, body.message);
    if !body.fields.is_empty() {
        let fields: Vec<String> = body.fields.iter().map(|f| f.to_string()).collect();
        s.push_str(&format!(" ({})", fields.join("; ")));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use myomesh_proto::spec::FieldError;

    #[test]
    fn api_errors_name_code_field_value_and_range() {
        let e = ClientError::Api {
            status: 422,
            body: ErrorBody {
                code: codes::INVALID_SPEC.into(),
                message: "the job spec is invalid".into(),
                fields: vec![FieldError {
                    field: "mesh.grid".into(),
                    value: "2".into(),
                    allowed: "an integer in [3, 2001]".into(),
                }],
                request_id: None,
            },
            retry_after: None,
        };
        assert_eq!(
            e.to_string(),
            "HTTP 422 invalid_spec: the job spec is invalid (mesh.grid = 2: an integer in [3, 2001])"
        );
        assert_eq!(e.code(), Some("invalid_spec"));
        assert!(!e.is_retryable());
    }
}
