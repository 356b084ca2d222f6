//! myomesh-client: typed calls to the myomesh HTTP service, for the `myomesh` CLI, for scripts
//! written in Rust and for the worker pools.
//!
//! [`Client`] holds a base URL and a bearer token; every method is one request of the API in
//! [`myomesh_proto::api`] and returns its wire type or a [`ClientError`] that carries the
//! server's [`ErrorBody`](myomesh_proto::api::ErrorBody) (code, message, fields) and the HTTP
//! status, or says that the server could not be reached ([`ClientError::is_retryable`] tells
//! a caller whether to back off and try again).
//!
//! ```no_run
//! # async fn demo() -> Result<(), myomesh_client::ClientError> {
//! use myomesh_client::Client;
//! use myomesh_proto::spec::JobSpec;
//! let client = Client::new("http://127.0.0.1:8080", "TOKEN")?;
//! let surface = client.upload_surface(std::path::Path::new("muscle.stl")).await?;
//! let job = client.submit_job(&JobSpec::new(surface.id), None).await?;
//! let mut events = client.events(&job.id, None);
//! while let Some(ev) = events.next().await {
//!     println!("{:?}", ev?.kind);
//! }
//! let job = client.get_job(&job.id).await?;
//! client.download_all(&job, std::path::Path::new("results")).await?;
//! # Ok(()) }
//! ```
//!
//! # User API
//! * [`Client::upload_surface`] (streams a file) / [`Client::upload_surface_bytes`] →
//!   `SurfaceInfo`; [`Client::get_surface`].
//! * [`Client::submit_job`] (optional `Idempotency-Key`) → `JobInfo`; [`Client::dry_run`] →
//!   `DryRun`.
//! * [`Client::get_job`], [`Client::list_jobs`] (one page), [`Client::list_all_jobs`] (all
//!   pages), [`Client::cancel_job`].
//! * [`Client::events`] → [`EventStream`]: SSE, reconnects with `Last-Event-ID`, no duplicates.
//! * [`Client::download_artifact`] → streams to a `.part` file next to the target, resumes a
//!   partial file with `Range`, checks the sha256 (`ETag`), renames into place;
//!   [`Client::download_all`] fetches every artifact of a job.
//! * [`Client::healthz`], [`Client::readyz`], [`Client::list_pools`] (admin).
//!
//! # Worker API (worker tokens; used by rank 0 of a pool)
//! ```text
//! async fn register_pool(&self, req: &PoolRegister) -> Result<PoolRegistered, ClientError>
//! async fn lease(&self, pool_id: &str, wait: Duration) -> Result<Option<Lease>, ClientError>
//! async fn lease_surface(&self, lease_id: &str) -> Result<Vec<u8>, ClientError>
//! async fn heartbeat(&self, lease_id: &str) -> Result<LeaseReply, ClientError>
//! async fn send_events(&self, lease_id: &str, events: &[EventKind]) -> Result<LeaseReply, ClientError>
//! async fn upload_artifact(&self, lease_id: &str, name: &str, path: &Path) -> Result<ArtifactInfo, ClientError>
//! async fn upload_artifact_bytes(&self, lease_id: &str, name: &str, bytes: Vec<u8>) -> Result<ArtifactInfo, ClientError>
//! async fn complete(&self, lease_id: &str, req: &Complete) -> Result<LeaseReply, ClientError>
//! async fn fail(&self, lease_id: &str, req: &Fail) -> Result<LeaseReply, ClientError>
//! ```
//! `lease` answers `Ok(None)` when no job came within `wait` (204). A 409 `lease_lost`
//! ([`ClientError::is_lease_lost`]) means: drop the job and lease anew. [`BlockingClient`]
//! offers the same calls for synchronous code (an MPI rank 0 loop), on its own small runtime.

mod error;
mod download;
mod worker;
mod blocking;
pub mod sse;

pub use blocking::BlockingClient;
pub use download::Downloaded;
pub use error::ClientError;
pub use sse::{EventStream, Reconnect};

use myomesh_proto::api::{DryRun, ErrorBody, JobInfo, JobList, JobState, PoolList, SurfaceInfo};
use myomesh_proto::spec::JobSpec;
use reqwest::header::{self, HeaderMap, HeaderValue};
use serde::de::DeserializeOwned;
use std::path::Path;
use std::time::Duration;

/// Connection settings of a [`Client`].
#[derive(Debug, Clone)]
pub struct Params {
    /// Time to establish a TCP connection.
    pub connect_timeout: Duration,
    /// Longest silence while reading an answer (the server's SSE keep-alives and long polls
    /// stay well below it).
    pub read_timeout: Duration,
    /// Idle connections kept per host.
    pub max_idle_per_host: usize,
}

impl Default for Params {
    fn default() -> Self {
        Params {
            connect_timeout: Duration::from_secs(10),
            read_timeout: Duration::from_secs(120),
            max_idle_per_host: 32,
        }
    }
}

/// A connection to one myomesh server with one token. Cheap to clone (the connection pool
/// is shared).
#[derive(Clone)]
pub struct Client {
    http: reqwest::Client,
    base: String,
    token: String,
}

impl std::fmt::Debug for Client {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // Never print the token.
        f.debug_struct("Client").field("base", &self.base).finish_non_exhaustive()
    }
}

impl Client {
    /// A client for `base_url` (e.g. `http://127.0.0.1:8080`) sending `token` as bearer.
    pub fn new(base_url: &str, token: &str) -> Result<Client, ClientError> {
        Client::with_params(base_url, token, &Params::default())
    }

    pub fn with_params(base_url: &str, token: &str, p: &Params) -> Result<Client, ClientError> {
        let base = base_url.trim().trim_end_matches('/').to_string();
        if !base.starts_with("http://") {
            return Err(ClientError::Config(format!(
                "server URL {base:?}: expected http://HOST:PORT (this build has no TLS)"
            )));
        }
        let token = token.trim().to_string();
        if token.chars().any(|c| c.is_control() || c == ' ') {
            return Err(ClientError::Config(
                "the token contains spaces or control characters".into(),
            ));
        }
        let http = reqwest::Client::builder()
            .connect_timeout(p.connect_timeout)
            .read_timeout(p.read_timeout)
            .pool_max_idle_per_host(p.max_idle_per_host)
            .tcp_nodelay(true)
            .user_agent(concat!("myomesh-client/", env!("CARGO_PKG_VERSION")))
            .build()
            .map_err(|e| ClientError::Config(format!("cannot set up HTTP: {e}")))?;
        Ok(Client { http, base, token })
    }

    /// The server's base URL, without a trailing slash.
    pub fn base_url(&self) -> &str {
        &self.base
    }

    pub(crate) fn url(&self, path: &str) -> String {
        format!("{}/{}", self.base, path.trim_start_matches('/'))
    }

    pub(crate) fn request(&self, method: reqwest::Method, path: &str) -> reqwest::RequestBuilder {
        self.http.request(method, self.url(path)).bearer_auth(&self.token)
    }

    /// Sends a request; a non-2xx answer becomes [`ClientError::Api`].
    pub(crate) async fn send(
        &self,
        rb: reqwest::RequestBuilder,
    ) -> Result<reqwest::Response, ClientError> {
        let (client, req) = rb.build_split();
        let req = req.map_err(|e| ClientError::Config(format!("bad request: {e}")))?;
        let url = req.url().to_string();
        let resp = client
            .execute(req)
            .await
            .map_err(|source| ClientError::Connection { url: url.clone(), source })?;
        if resp.status().is_success() {
            return Ok(resp);
        }
        Err(error_from(resp, &url).await)
    }

    pub(crate) async fn send_json<T: DeserializeOwned>(
        &self,
        rb: reqwest::RequestBuilder,
    ) -> Result<T, ClientError> {
        let resp = self.send(rb).await?;
        json_of(resp).await
    }

    // ---- probes ----

    /// `GET /healthz`: true when the server answers 2xx.
    pub async fn healthz(&self) -> Result<(), ClientError> {
        self.send(self.http.get(self.url("healthz"))).await.map(drop)
    }

    /// `GET /readyz`.
    pub async fn readyz(&self) -> Result<(), ClientError> {
        self.send(self.http.get(self.url("readyz"))).await.map(drop)
    }

    // ---- surfaces ----

    /// `POST /v1/surfaces`: streams the file (never held in memory whole).
    pub async fn upload_surface(&self, path: &Path) -> Result<SurfaceInfo, ClientError> {
        let (body, len) = file_body(path).await?;
        let rb = self
            .request(reqwest::Method::POST, "v1/surfaces")
            .header(header::CONTENT_TYPE, "application/octet-stream")
            .header(header::CONTENT_LENGTH, len)
            .body(body);
        self.send_json(rb).await
    }

    /// `POST /v1/surfaces` with the bytes in memory.
    pub async fn upload_surface_bytes(&self, bytes: Vec<u8>) -> Result<SurfaceInfo, ClientError> {
        let rb = self
            .request(reqwest::Method::POST, "v1/surfaces")
            .header(header::CONTENT_TYPE, "application/octet-stream")
            .body(bytes);
        self.send_json(rb).await
    }

    /// `GET /v1/surfaces/{id}`.
    pub async fn get_surface(&self, id: &str) -> Result<SurfaceInfo, ClientError> {
        self.send_json(self.request(reqwest::Method::GET, &format!("v1/surfaces/{}", seg(id))))
            .await
    }

    // ---- jobs ----

    /// `POST /v1/jobs`; `spec.surface` is an uploaded surface id. With an `idempotency_key`,
    /// sending the same spec again returns the same job.
    pub async fn submit_job(
        &self,
        spec: &JobSpec,
        idempotency_key: Option<&str>,
    ) -> Result<JobInfo, ClientError> {
        let mut rb = self.request(reqwest::Method::POST, "v1/jobs").json(&minimal_spec(spec));
        if let Some(k) = idempotency_key {
            rb = rb.header("Idempotency-Key", k);
        }
        self.send_json(rb).await
    }

    /// `POST /v1/jobs?dry_run=true`: the resolved spec and the estimate, nothing stored.
    pub async fn dry_run(&self, spec: &JobSpec) -> Result<DryRun, ClientError> {
        let rb =
            self.request(reqwest::Method::POST, "v1/jobs?dry_run=true").json(&minimal_spec(spec));
        self.send_json(rb).await
    }

    /// `GET /v1/jobs/{id}`.
    pub async fn get_job(&self, id: &str) -> Result<JobInfo, ClientError> {
        self.send_json(self.request(reqwest::Method::GET, &format!("v1/jobs/{}", seg(id)))).await
    }

    /// `GET /v1/jobs?state=&limit=&cursor=`: one page, newest first.
    pub async fn list_jobs(
        &self,
        state: Option<JobState>,
        limit: Option<usize>,
        cursor: Option<&str>,
    ) -> Result<JobList, ClientError> {
        let mut q: Vec<(&str, String)> = Vec::new();
        if let Some(s) = state {
            q.push(("state", s.name().to_string()));
        }
        if let Some(l) = limit {
            q.push(("limit", l.to_string()));
        }
        if let Some(c) = cursor {
            q.push(("cursor", c.to_string()));
        }
        self.send_json(self.request(reqwest::Method::GET, "v1/jobs").query(&q)).await
    }

    /// Every page of [`Client::list_jobs`], at most `max` jobs.
    pub async fn list_all_jobs(
        &self,
        state: Option<JobState>,
        max: usize,
    ) -> Result<Vec<JobInfo>, ClientError> {
        let mut jobs = Vec::new();
        let mut cursor: Option<String> = None;
        loop {
            let page = self.list_jobs(state, Some(100), cursor.as_deref()).await?;
            jobs.extend(page.jobs);
            match page.next_cursor {
                Some(c) if jobs.len() < max && Some(&c) != cursor.as_ref() => cursor = Some(c),
                _ => break,
            }
        }
        jobs.truncate(max);
        Ok(jobs)
    }

    /// `DELETE /v1/jobs/{id}`: cancels a queued or running job.
    pub async fn cancel_job(&self, id: &str) -> Result<JobInfo, ClientError> {
        self.send_json(self.request(reqwest::Method::DELETE, &format!("v1/jobs/{}", seg(id)))).await
    }

    /// `GET /v1/jobs/{id}/events` as a stream that reconnects; `after` is a `Last-Event-ID`
    /// to start behind (`None`: from the first event).
    pub fn events(&self, job_id: &str, after: Option<u64>) -> EventStream {
        EventStream::new(self.clone(), job_id, after)
    }

    /// One connection of the event stream (what [`EventStream`] reconnects).
    pub(crate) async fn open_events(
        &self,
        job_id: &str,
        last_id: Option<u64>,
    ) -> Result<reqwest::Response, ClientError> {
        let mut rb = self
            .request(reqwest::Method::GET, &format!("v1/jobs/{}/events", seg(job_id)))
            .header(header::ACCEPT, "text/event-stream");
        if let Some(id) = last_id {
            rb = rb.header("Last-Event-ID", id.to_string());
        }
        self.send(rb).await
    }

    /// `GET /v1/pools` (admin tokens).
    pub async fn list_pools(&self) -> Result<PoolList, ClientError> {
        self.send_json(self.request(reqwest::Method::GET, "v1/pools")).await
    }
}

/// The spec as JSON with every field that equals its default left out (the optional
/// sections `fibers`, `spline`, `layers` stay, as `{}` when all defaults). The server fills
/// the defaults back in; a client built with a newer `proto` (a new field at its default)
/// still talks to an older server, whose specs refuse unknown fields.
pub fn minimal_spec(spec: &JobSpec) -> serde_json::Value {
    use myomesh_proto::spec::{FiberSpec, LayersSpec, SplineSpec};
    let mut full = JobSpec::new(spec.surface.clone());
    full.fibers = Some(FiberSpec::default());
    full.spline = Some(SplineSpec::default());
    full.layers = Some(LayersSpec::default());
    let v = serde_json::to_value(spec).expect("a spec serializes");
    let d = serde_json::to_value(&full).expect("a spec serializes");
    let mut out = prune(&v, &d);
    for section in ["fibers", "spline", "layers"] {
        if v.get(section).is_some_and(|x| !x.is_null()) && out.get(section).is_none() {
            out[section] = serde_json::json!({});
        }
    }
    out["surface"] = serde_json::Value::String(spec.surface.clone());
    out
}

fn prune(v: &serde_json::Value, d: &serde_json::Value) -> serde_json::Value {
    let (Some(vm), Some(dm)) = (v.as_object(), d.as_object()) else { return v.clone() };
    let mut out = serde_json::Map::new();
    for (k, x) in vm {
        match dm.get(k) {
            Some(y) if x == y => {}
            Some(y) if x.is_object() && y.is_object() => {
                out.insert(k.clone(), prune(x, y));
            }
            _ => {
                out.insert(k.clone(), x.clone());
            }
        }
    }
    serde_json::Value::Object(out)
}

/// Percent-encodes a path segment (ids and artifact names are plain, but never trust that).
pub(crate) fn seg(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for b in s.bytes() {
        if b.is_ascii_alphanumeric() || b"-._~".contains(&b) {
            out.push(b as char);
        } else {
            out.push_str(&format!("%{b:02X}"));
        }
    }
    out
}

/// A file as a streamed request body (256 KiB chunks, never held whole) and its length.
pub(crate) async fn file_body(path: &Path) -> Result<(reqwest::Body, u64), ClientError> {
    let io = |source| ClientError::Io { path: path.to_path_buf(), source };
    let file = tokio::fs::File::open(path).await.map_err(io)?;
    let len = file.metadata().await.map_err(io)?.len();
    let stream = tokio_util::io::ReaderStream::with_capacity(file, 256 * 1024);
    Ok((reqwest::Body::wrap_stream(stream), len))
}

async fn json_of<T: DeserializeOwned>(resp: reqwest::Response) -> Result<T, ClientError> {
    let url = resp.url().to_string();
    let status = resp.status().as_u16();
    let bytes = resp
        .bytes()
        .await
        .map_err(|source| ClientError::Connection { url: url.clone(), source })?;
    serde_json::from_slice(&bytes).map_err(|e| ClientError::Protocol {
        url,
        status,
        message: format!("the body is not the expected JSON ({e}): {}", snippet(&bytes)),
    })
}

/// The error answer of a non-2xx response.
async fn error_from(resp: reqwest::Response, url: &str) -> ClientError {
    let status = resp.status().as_u16();
    let retry_after = retry_after(resp.headers());
    let bytes = match resp.bytes().await {
        Ok(b) => b,
        Err(source) => return ClientError::Connection { url: url.to_string(), source },
    };
    match serde_json::from_slice::<ErrorBody>(&bytes) {
        Ok(body) => ClientError::Api { status, body, retry_after },
        Err(_) => ClientError::Protocol {
            url: url.to_string(),
            status,
            message: format!("no JSON error body: {}", snippet(&bytes)),
        },
    }
}

fn retry_after(h: &HeaderMap) -> Option<u64> {
    h.get(header::RETRY_AFTER).and_then(|v: &HeaderValue| v.to_str().ok()?.trim().parse().ok())
}

fn snippet(bytes: &[u8]) -> String {
    let s = String::from_utf8_lossy(&bytes[..bytes.len().min(200)]);
    if s.trim().is_empty() { "(empty)".into() } else { s.trim().to_string() }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn urls_and_segments() {
        let c = Client::new("http://127.0.0.1:9/", " tok\n").unwrap();
        assert_eq!(c.url("/v1/jobs"), "http://127.0.0.1:9/v1/jobs");
        assert_eq!(seg("a b/../c"), "a%20b%2F..%2Fc");
        assert!(Client::new("https://x", "t").is_err());
        assert!(Client::new("http://x", "a b").is_err());
        assert!(!format!("{c:?}").contains("tok"));
    }

    #[test]
    fn minimal_specs_keep_only_what_differs() {
        let mut spec = JobSpec::new("s1");
        assert_eq!(minimal_spec(&spec), serde_json::json!({ "surface": "s1" }));
        spec.mesh.grid = 7;
        spec.fibers = Some(myomesh_proto::spec::FiberSpec::default());
        let m = minimal_spec(&spec);
        assert_eq!(m, serde_json::json!({ "surface": "s1", "mesh": { "grid": 7 }, "fibers": {} }));
        // The server reads it back to the same spec.
        assert_eq!(JobSpec::from_json(&m.to_string()).unwrap(), spec);
        spec.fibers.as_mut().unwrap().level = 2;
        let m = minimal_spec(&spec);
        assert_eq!(m["fibers"], serde_json::json!({ "level": 2 }));
        assert_eq!(JobSpec::from_json(&m.to_string()).unwrap(), spec);
    }
}
