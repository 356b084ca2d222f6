//! The application: shared state, the router with every endpoint, and its layers (request
//! ids, request logs, error bodies with the request id, body limits, the timeout of
//! non-streaming routes). `fn app(state) -> Router` is the unit tests drive with `oneshot`.

use std::collections::HashSet;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use axum::Router;
use axum::extract::{DefaultBodyLimit, FromRequest, Request, State};
use axum::http::{HeaderName, StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post, put};
use myomesh_proto::api::ErrorBody;
use tokio::sync::watch;
use tower_http::request_id::{MakeRequestUuid, PropagateRequestIdLayer, SetRequestIdLayer};
use tower_http::timeout::TimeoutLayer;
use tower_http::trace::{DefaultOnResponse, TraceLayer};

use crate::api;
use crate::auth::Tokens;
use crate::blobs::DataDirs;
use crate::config::Config;
use crate::error::ApiError;
use crate::scheduler::{Scheduler, SchedulerParams};
use crate::store::Store;

/// Everything a handler may need; cheap to clone.
#[derive(Debug, Clone)]
pub struct AppState {
    pub config: Arc<Config>,
    pub tokens: Arc<Tokens>,
    pub dirs: Arc<DataDirs>,
    pub scheduler: Arc<Scheduler>,
    /// `(owner, Idempotency-Key)` of job creations in progress.
    pub creating: Arc<Mutex<HashSet<(String, String)>>>,
    shutdown: Arc<watch::Sender<bool>>,
}

impl AppState {
    /// Opens the data dir (removing leftover temp files) and the store, with these tokens.
    pub fn open(config: Config, tokens: Tokens) -> anyhow::Result<AppState> {
        let dirs = DataDirs::open(&config.data)?;
        let store = Store::open(&config.data)?;
        let params = SchedulerParams {
            lease_seconds: config.lease_seconds,
            max_attempts: config.max_attempts,
            retention_hours: config.retention_hours,
            max_queued_per_user: config.max_queued_per_user,
            retry_after_seconds: config.retry_after_seconds,
        };
        let scheduler = Scheduler::new(store, dirs.clone(), params)?;
        Ok(AppState {
            config: Arc::new(config),
            tokens: Arc::new(tokens),
            dirs: Arc::new(dirs),
            scheduler: Arc::new(scheduler),
            creating: Arc::new(Mutex::new(HashSet::new())),
            shutdown: Arc::new(watch::channel(false).0),
        })
    }

    /// Tells long polls and SSE streams to end, and `/readyz` to answer 503.
    pub fn begin_shutdown(&self) {
        self.shutdown.send_replace(true);
    }

    pub fn is_shutting_down(&self) -> bool {
        *self.shutdown.borrow()
    }

    /// Resolves when shutdown begins.
    pub fn shutdown_signal(&self) -> impl Future<Output = ()> + Send + 'static {
        let mut rx = self.shutdown.subscribe();
        async move {
            let _ = rx.wait_for(|s| *s).await;
        }
    }

    /// Runs the scheduler's sweep (lease expiry, retention) every `sweep_seconds` until
    /// shutdown.
    pub fn spawn_sweeper(&self) -> tokio::task::JoinHandle<()> {
        let state = self.clone();
        tokio::spawn(async move {
            let period = Duration::from_secs_f64(state.config.sweep_seconds);
            let stop = state.shutdown_signal();
            tokio::pin!(stop);
            loop {
                tokio::select! {
                    _ = &mut stop => break,
                    _ = tokio::time::sleep(period) => {}
                }
                if let Err(e) = state.scheduler.sweep().await {
                    tracing::error!(error = %e, "sweep failed");
                }
            }
        })
    }
}

const REQUEST_ID: HeaderName = HeaderName::from_static("x-request-id");

/// The router with every endpoint (see `myomesh_proto::api` for the list).
pub fn app(state: AppState) -> Router {
    let timeout = Duration::from_secs_f64(state.config.request_timeout_seconds);
    let json_limit = state.config.max_json_bytes;
    // Requests that finish quickly: a timeout and the JSON body limit.
    let quick = Router::new()
        .route("/v1/surfaces/{id}", get(api::surfaces::get_surface))
        .route("/v1/jobs", post(api::jobs::create).get(api::jobs::list))
        .route("/v1/jobs/{id}", get(api::jobs::get_job).delete(api::jobs::cancel))
        .route("/v1/pools", get(api::pools::list))
        .route("/v1/worker/pools", post(api::worker::register))
        .route("/v1/worker/leases/{lease}/heartbeat", post(api::worker::heartbeat))
        .route("/v1/worker/leases/{lease}/events", post(api::worker::events))
        .route("/v1/worker/leases/{lease}/complete", post(api::worker::complete))
        .route("/v1/worker/leases/{lease}/fail", post(api::worker::fail))
        .layer(DefaultBodyLimit::max(json_limit))
        .layer(TimeoutLayer::with_status_code(StatusCode::REQUEST_TIMEOUT, timeout));
    // Streams and long polls: no timeout; uploads enforce their own size limits.
    let streaming = Router::new()
        .route("/v1/surfaces", post(api::surfaces::upload))
        .route("/v1/jobs/{id}/events", get(api::events::stream))
        .route("/v1/jobs/{id}/artifacts/{name}", get(api::artifacts::download))
        .route("/v1/worker/pools/{pool}/lease", post(api::worker::lease))
        .route("/v1/worker/leases/{lease}/surface", get(api::worker::surface))
        .route("/v1/worker/leases/{lease}/artifacts/{name}", put(api::worker::upload_artifact))
        .layer(DefaultBodyLimit::disable());
    let probes = Router::new()
        .route("/healthz", get(|| async { "ok" }))
        .route("/readyz", get(readyz))
        .route("/v1/openapi.json", get(crate::openapi::serve));
    Router::new()
        .merge(quick)
        .merge(streaming)
        .merge(probes)
        .fallback(|| async { ApiError::not_found("endpoint") })
        .method_not_allowed_fallback(|| async {
            ApiError::new(myomesh_proto::api::codes::BAD_REQUEST, "method not allowed on this endpoint")
        })
        .layer(middleware::from_fn(error_request_id))
        .layer(PropagateRequestIdLayer::new(REQUEST_ID))
        .layer(
            TraceLayer::new_for_http()
                .make_span_with(|req: &Request| {
                    let id = req.headers().get(&REQUEST_ID).and_then(|v| v.to_str().ok()).unwrap_or("");
                    tracing::info_span!("request", method = %req.method(), path = %req.uri().path(), request_id = %id)
                })
                .on_response(DefaultOnResponse::new().level(tracing::Level::INFO)),
        )
        .layer(SetRequestIdLayer::new(REQUEST_ID, MakeRequestUuid))
        .with_state(state)
}

async fn readyz(State(state): State<AppState>) -> Response {
    if state.is_shutting_down() {
        return ApiError::unavailable().into_response();
    }
    let ok = state
        .scheduler
        .store()
        .call(|c| Ok(c.query_row("SELECT 1", [], |r| r.get::<_, i64>(0))?))
        .await;
    match ok {
        Ok(_) => "ready".into_response(),
        Err(_) => ApiError::unavailable().into_response(),
    }
}

/// Puts the request id into every error body, and logs client errors.
async fn error_request_id(req: Request, next: Next) -> Response {
    let id = req.headers().get(&REQUEST_ID).and_then(|v| v.to_str().ok()).map(str::to_string);
    let response = next.run(req).await;
    let Some(body) = response.extensions().get::<ErrorBody>().cloned() else {
        return response;
    };
    let status = response.status();
    if status.is_server_error() {
        tracing::error!(%status, code = %body.code, message = %body.message, "request failed");
    } else {
        tracing::info!(%status, code = %body.code, message = %body.message, "request refused");
    }
    let (mut parts, _) = response.into_parts();
    let body = ErrorBody { request_id: id, ..body };
    let bytes = serde_json::to_vec(&body).expect("an ErrorBody always serializes");
    parts.headers.remove(header::CONTENT_LENGTH);
    Response::from_parts(parts, axum::body::Body::from(bytes))
}

/// A request body read whole (within the route's body limit), with the limit and read
/// errors as API errors.
#[derive(Debug)]
pub struct JsonBody(pub axum::body::Bytes);

impl<S: Send + Sync> FromRequest<S> for JsonBody {
    type Rejection = ApiError;
    async fn from_request(req: Request, state: &S) -> Result<Self, ApiError> {
        match axum::body::Bytes::from_request(req, state).await {
            Ok(b) => Ok(JsonBody(b)),
            Err(e) if e.status() == StatusCode::PAYLOAD_TOO_LARGE => {
                Err(ApiError::new(myomesh_proto::api::codes::PAYLOAD_TOO_LARGE, e.body_text()))
            }
            Err(e) => Err(ApiError::bad_request(e.body_text())),
        }
    }
}

impl JsonBody {
    /// Parses the body as `T` (400 with serde's message when it is not).
    pub fn parse<T: serde::de::DeserializeOwned>(&self) -> Result<T, ApiError> {
        serde_json::from_slice(&self.0)
            .map_err(|e| ApiError::bad_request(format!("invalid JSON body: {e}")))
    }
}
