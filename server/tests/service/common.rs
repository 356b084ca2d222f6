use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use axum::body::{Body, Bytes};
use axum::http::{HeaderMap, Method, Request, StatusCode};
use myomesh_proto::api::{ErrorBody, JobInfo, Lease, LeaseReply, PoolRegistered, SurfaceInfo};
use myomesh_server::auth::Tokens;
use myomesh_server::config::{Config, Role, TokenConfig};
use myomesh_server::{AppState, app};
use myomesh_worker::synth::{MuscleShape, Resolution};
use serde::de::DeserializeOwned;
use tower::ServiceExt;

pub const ALICE: &str = "alice-token-0000000001";
pub const BOB: &str = "bob-token-000000000002";
pub const ADMIN: &str = "admin-token-0000000003";
pub const WORKER: &str = "worker-token-000000004";

/// A temporary directory removed at drop.
#[derive(Debug)]
pub struct TempDir(pub PathBuf);

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A service over a temporary data dir.
pub struct Harness {
    pub dir: Arc<TempDir>,
    pub config: Config,
    pub state: AppState,
}

pub fn test_config(dir: &Path) -> Config {
    let token = |name: &str, role, t: &str| TokenConfig {
        name: name.into(),
        role,
        sha256: None,
        token: Some(t.into()),
    };
    Config {
        data: dir.to_path_buf(),
        lease_seconds: 1.0,
        heartbeat_seconds: 0.3,
        sweep_seconds: 0.2,
        sse_keepalive_seconds: 1.0,
        tokens: vec![
            token("alice", Role::User, ALICE),
            token("bob", Role::User, BOB),
            token("root", Role::Admin, ADMIN),
            token("pool", Role::Worker, WORKER),
        ],
        ..Config::default()
    }
}

impl Harness {
    pub fn new() -> Harness {
        Harness::with(|_| {})
    }

    pub fn with(f: impl FnOnce(&mut Config)) -> Harness {
        let dir =
            std::env::temp_dir().join(format!("myomesh-server-test-{}", uuid::Uuid::new_v4()));
        let mut config = test_config(&dir);
        f(&mut config);
        let state = AppState::open(config.clone(), Tokens::from_config(&config.tokens)).unwrap();
        Harness { dir: Arc::new(TempDir(dir)), config, state }
    }

    /// A new server process on the same data dir (the old state is dropped first).
    pub fn reopen(self) -> Harness {
        let Harness { dir, config, state } = self;
        state.begin_shutdown();
        drop(state);
        let state = AppState::open(config.clone(), Tokens::from_config(&config.tokens)).unwrap();
        Harness { dir, config, state }
    }

    pub fn data(&self) -> &Path {
        &self.dir.0
    }

    pub async fn call(
        &self,
        method: Method,
        uri: &str,
        token: Option<&str>,
        headers: &[(&str, &str)],
        body: impl Into<Body>,
    ) -> Resp {
        let mut req = Request::builder().method(method).uri(uri);
        if let Some(t) = token {
            req = req.header("authorization", format!("Bearer {t}"));
        }
        for (k, v) in headers {
            req = req.header(*k, *v);
        }
        let response =
            app(self.state.clone()).oneshot(req.body(body.into()).unwrap()).await.unwrap();
        let status = response.status();
        let headers = response.headers().clone();
        let body = axum::body::to_bytes(response.into_body(), usize::MAX).await.unwrap();
        Resp { status, headers, body }
    }

    pub async fn get(&self, uri: &str, token: &str) -> Resp {
        self.call(Method::GET, uri, Some(token), &[], Body::empty()).await
    }

    pub async fn post_json(&self, uri: &str, token: &str, json: &serde_json::Value) -> Resp {
        self.call(
            Method::POST,
            uri,
            Some(token),
            &[("content-type", "application/json")],
            json.to_string(),
        )
        .await
    }

    /// Uploads the fixture tube as `token`.
    pub async fn surface(&self, token: &str) -> SurfaceInfo {
        let r = self.call(Method::POST, "/v1/surfaces", Some(token), &[], tube_stl()).await;
        assert!(r.status.is_success(), "{r:?}");
        r.json()
    }

    /// Submits a default mesh job on `surface`.
    pub async fn job(&self, token: &str, surface: &str) -> JobInfo {
        let r = self.post_json("/v1/jobs", token, &serde_json::json!({ "surface": surface })).await;
        assert_eq!(r.status, StatusCode::CREATED, "{r:?}");
        r.json()
    }

    pub async fn job_info(&self, id: &str) -> JobInfo {
        self.get(&format!("/v1/jobs/{id}"), ADMIN).await.json()
    }

    // ---- the fake pool ----

    pub async fn register(&self, ranks: usize) -> String {
        let r = self
            .post_json(
                "/v1/worker/pools",
                WORKER,
                &serde_json::json!({ "name": "fake", "ranks": ranks }),
            )
            .await;
        assert_eq!(r.status, StatusCode::OK, "{r:?}");
        r.json::<PoolRegistered>().pool_id
    }

    pub async fn lease(&self, pool: &str, wait: f64) -> Option<Lease> {
        let r = self
            .call(
                Method::POST,
                &format!("/v1/worker/pools/{pool}/lease?wait={wait}"),
                Some(WORKER),
                &[],
                Body::empty(),
            )
            .await;
        match r.status {
            StatusCode::OK => Some(r.json()),
            StatusCode::NO_CONTENT => None,
            s => panic!("lease: {s} {r:?}"),
        }
    }

    pub async fn heartbeat(&self, lease: &str) -> Resp {
        self.call(
            Method::POST,
            &format!("/v1/worker/leases/{lease}/heartbeat"),
            Some(WORKER),
            &[],
            Body::empty(),
        )
        .await
    }

    pub async fn heartbeat_ok(&self, lease: &str) -> LeaseReply {
        let r = self.heartbeat(lease).await;
        assert_eq!(r.status, StatusCode::OK, "{r:?}");
        r.json()
    }

    pub async fn put_artifact(&self, lease: &str, name: &str, bytes: &[u8], sha: &str) -> Resp {
        self.call(
            Method::PUT,
            &format!("/v1/worker/leases/{lease}/artifacts/{name}"),
            Some(WORKER),
            &[("x-sha256", sha)],
            bytes.to_vec(),
        )
        .await
    }

    /// Files under `tmp/` (must be none between requests).
    pub fn temp_files(&self) -> usize {
        std::fs::read_dir(self.data().join("tmp")).unwrap().count()
    }
}

pub fn sha(bytes: &[u8]) -> String {
    use sha2::Digest;
    hex::encode(sha2::Sha256::digest(bytes))
}

#[derive(Debug)]
pub struct Resp {
    pub status: StatusCode,
    pub headers: HeaderMap,
    pub body: Bytes,
}

impl Resp {
    pub fn json<T: DeserializeOwned>(&self) -> T {
        serde_json::from_slice(&self.body).unwrap_or_else(|e| {
            panic!("{e}: {} {}", self.status, String::from_utf8_lossy(&self.body))
        })
    }

    /// The error body, checked to carry the request id of the response.
    pub fn error(&self) -> ErrorBody {
        let e: ErrorBody = self.json();
        let id = self.headers.get("x-request-id").and_then(|v| v.to_str().ok());
        assert!(id.is_some() && e.request_id.as_deref() == id, "request id: {self:?}");
        e
    }

    pub fn code(&self) -> String {
        self.error().code
    }
}

/// A small closed muscle-like tube (binary STL).
pub fn tube_stl() -> Vec<u8> {
    tube_with(Resolution { around: 16, along: 9 })
}

pub fn tube_with(res: Resolution) -> Vec<u8> {
    let tris = MuscleShape::fusiform().triangles(res);
    let mut out = Vec::new();
    myomesh_proto::stl::write_stl_binary(&mut out, &tris).unwrap();
    out
}

/// Serves the harness's app on 127.0.0.1:0; the server stops at the state's shutdown.
pub async fn serve(state: &AppState) -> (SocketAddr, tokio::task::JoinHandle<()>) {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let stop = state.shutdown_signal();
    let router = app(state.clone());
    let handle = tokio::spawn(async move {
        axum::serve(listener, router).with_graceful_shutdown(stop).await.unwrap();
    });
    (addr, handle)
}

/// Requests to a server on a real socket as one token's holder.
pub struct Remote {
    pub client: reqwest::Client,
    pub url: String,
    pub token: String,
}

impl Remote {
    pub fn new(url: &str, token: &str) -> Remote {
        Remote { client: reqwest::Client::new(), url: url.into(), token: token.into() }
    }

    pub fn get(&self, path: &str) -> reqwest::RequestBuilder {
        self.client.get(format!("{}{path}", self.url)).bearer_auth(&self.token)
    }

    pub fn post(&self, path: &str) -> reqwest::RequestBuilder {
        self.client.post(format!("{}{path}", self.url)).bearer_auth(&self.token)
    }

    pub fn put(&self, path: &str) -> reqwest::RequestBuilder {
        self.client.put(format!("{}{path}", self.url)).bearer_auth(&self.token)
    }

    /// `request` sent, its JSON answer decoded (panics on a transport or decoding error).
    pub async fn json<T: DeserializeOwned>(request: reqwest::RequestBuilder) -> T {
        request.send().await.unwrap().json().await.unwrap()
    }
}
