//! The HTTP handlers. They authenticate, validate and hand over to the scheduler; they never
//! change a job's state themselves and never run CPU-heavy work on the async threads.

pub mod surfaces;
pub mod jobs;
pub mod events;
pub mod artifacts;
pub mod worker;
pub mod pools;

use std::path::Path;

use axum::body::Body;
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use myomesh_proto::api::codes;
use tokio::io::{AsyncReadExt, AsyncSeekExt};
use tokio_util::io::ReaderStream;

use crate::blobs::parse_range;
use crate::error::ApiError;

/// Streams a file from disk: `Range` (206, 416), `ETag` = `"sha256"`, `If-None-Match` (304).
pub async fn serve_file(
    path: &Path,
    sha256: &str,
    name: &str,
    request: &HeaderMap,
) -> Result<Response, ApiError> {
    let etag = format!("\"{sha256}\"");
    let etag_value = HeaderValue::from_str(&etag).map_err(ApiError::internal)?;
    if let Some(inm) = request.get(header::IF_NONE_MATCH).and_then(|v| v.to_str().ok()) {
        if inm.split(',').any(|t| {
            let t = t.trim().trim_start_matches("W/");
            t == etag || t == "*"
        }) {
            return Ok((StatusCode::NOT_MODIFIED, [(header::ETAG, etag_value)]).into_response());
        }
    }
    let mut file = match tokio::fs::File::open(path).await {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(ApiError::new(codes::GONE, format!("{name} is no longer stored")));
        }
        Err(e) => return Err(e.into()),
    };
    let len = file.metadata().await?.len();
    let range = request.get(header::RANGE).and_then(|v| v.to_str().ok());
    let range = parse_range(range, len).map_err(|()| {
        let mut e =
            ApiError::new(codes::RANGE_NOT_SATISFIABLE, format!("the file has {len} bytes"));
        e.extra = Some(len);
        e
    })?;
    let (status, start, end) = match range {
        Some((a, b)) => (StatusCode::PARTIAL_CONTENT, a, b),
        None => (StatusCode::OK, 0, len),
    };
    if start > 0 {
        file.seek(std::io::SeekFrom::Start(start)).await?;
    }
    let body = Body::from_stream(ReaderStream::with_capacity(file.take(end - start), 256 << 10));
    let mut response = Response::new(body);
    *response.status_mut() = status;
    let h = response.headers_mut();
    h.insert(header::CONTENT_TYPE, HeaderValue::from_static("application/octet-stream"));
    h.insert(header::CONTENT_LENGTH, HeaderValue::from(end - start));
    h.insert(header::ACCEPT_RANGES, HeaderValue::from_static("bytes"));
    h.insert(header::ETAG, etag_value);
    if let Ok(v) = HeaderValue::from_str(&format!("attachment; filename=\"{name}\"")) {
        h.insert(header::CONTENT_DISPOSITION, v);
    }
    if status == StatusCode::PARTIAL_CONTENT {
        let v = format!("bytes {}-{}/{len}", start, end - 1);
        h.insert(header::CONTENT_RANGE, HeaderValue::from_str(&v).map_err(ApiError::internal)?);
    }
    Ok(response)
}
