//! The worker API as typed calls (rank 0 only): one function per endpoint of
//! `myomesh_proto::api`, each answer sorted into what the pool does next (retry later, drop
//! the lease, register again, give up).

use myomesh_client::{Client, ClientError, Params};
use myomesh_proto::api::{
    ArtifactInfo, Complete, Fail, Lease, LeaseReply, PoolRegister, PoolRegistered, WorkerEvents,
};
use std::path::Path;
use std::time::Duration;

/// How a call failed, by what the pool does about it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CallError {
    /// No connection, a timeout, 5xx or 429: the server is away or busy; retry with back-off.
    #[error("server unavailable: {0}")]
    Unavailable(String),
    /// 409 `lease_lost`: the job is no longer ours (expired and requeued, cancelled, done).
    #[error("the lease was lost")]
    LeaseLost,
    /// 404 on a pool call: the server does not know the pool (lost its state); register again.
    #[error("the server does not know this pool")]
    UnknownPool,
    /// Any other refusal (wrong token, a request the server will never accept): not retried.
    #[error("server refused the request ({status} {code}): {message}")]
    Rejected { status: u16, code: String, message: String },
}

impl CallError {
    pub fn is_transient(&self) -> bool {
        matches!(self, CallError::Unavailable(_))
    }
}

/// A worker-token client of one server: the client library's worker calls, their errors
/// sorted into [`CallError`].
#[derive(Debug, Clone)]
pub struct WorkerApi {
    client: Client,
}

impl WorkerApi {
    /// `base` is the server URL (`http://127.0.0.1:8080`), `token` a worker token; `poll` the
    /// longest long poll the pool will ask for (reads wait a little longer than that).
    pub fn new(base: &str, token: &str, poll: Duration) -> Result<WorkerApi, CallError> {
        let params = Params {
            connect_timeout: Duration::from_secs(3),
            read_timeout: (poll + Duration::from_secs(10)).max(Duration::from_secs(30)),
            max_idle_per_host: 4,
        };
        let client = Client::with_params(base, token, &params).map_err(|e| sort(e, false))?;
        Ok(WorkerApi { client })
    }

    /// `POST /v1/worker/pools`.
    pub async fn register(&self, body: &PoolRegister) -> Result<PoolRegistered, CallError> {
        self.client.register_pool(body).await.map_err(|e| sort(e, true))
    }

    /// `POST /v1/worker/pools/{pool}/lease?wait=S`: a job, or `None` when none came.
    pub async fn lease(&self, pool: &str, wait: Duration) -> Result<Option<Lease>, CallError> {
        self.client.lease(pool, wait).await.map_err(|e| sort(e, true))
    }

    /// `GET /v1/worker/leases/{lease}/surface`: the STL bytes.
    pub async fn surface(&self, lease: &str) -> Result<Vec<u8>, CallError> {
        self.client.lease_surface(lease).await.map_err(|e| sort(e, false))
    }

    /// `POST /v1/worker/leases/{lease}/heartbeat`.
    pub async fn heartbeat(&self, lease: &str) -> Result<LeaseReply, CallError> {
        self.client.heartbeat(lease).await.map_err(|e| sort(e, false))
    }

    /// `POST /v1/worker/leases/{lease}/events`.
    pub async fn events(&self, lease: &str, body: &WorkerEvents) -> Result<LeaseReply, CallError> {
        self.client.send_events(lease, &body.events).await.map_err(|e| sort(e, false))
    }

    /// `PUT /v1/worker/leases/{lease}/artifacts/{name}`: the file streamed from disk, with
    /// its sha256 in `X-Sha256`.
    pub async fn upload(
        &self,
        lease: &str,
        name: &str,
        file: &Path,
    ) -> Result<ArtifactInfo, CallError> {
        self.client.upload_artifact(lease, name, file).await.map_err(|e| sort(e, false))
    }

    /// `POST /v1/worker/leases/{lease}/complete`.
    pub async fn complete(&self, lease: &str, body: &Complete) -> Result<LeaseReply, CallError> {
        self.client.complete(lease, body).await.map_err(|e| sort(e, false))
    }

    /// `POST /v1/worker/leases/{lease}/fail`.
    pub async fn fail(&self, lease: &str, body: &Fail) -> Result<LeaseReply, CallError> {
        self.client.fail(lease, body).await.map_err(|e| sort(e, false))
    }
}

/// What the pool does about a failed call. `pool_call`: a 404 means the server does not know
/// the pool (rather than the lease).
fn sort(e: ClientError, pool_call: bool) -> CallError {
    if e.is_lease_lost() {
        return CallError::LeaseLost;
    }
    if e.is_retryable() {
        return CallError::Unavailable(e.to_string());
    }
    match e.status() {
        // A lease the server does not know (after losing its state) is as lost as an expired
        // one.
        Some(404) if pool_call => CallError::UnknownPool,
        Some(404) => CallError::LeaseLost,
        status => CallError::Rejected {
            status: status.unwrap_or(0),
            code: e.code().unwrap_or("client").to_string(),
            message: e.to_string(),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn answers_are_sorted_by_what_the_pool_does() {
        use myomesh_proto::api::{ErrorBody, codes};
        let c = |status: u16, code: &str, pool| {
            let body = ErrorBody {
                code: code.into(),
                message: String::new(),
                fields: Vec::new(),
                request_id: None,
            };
            sort(ClientError::Api { status, body, retry_after: None }, pool)
        };
        assert!(c(503, codes::UNAVAILABLE, false).is_transient());
        assert!(c(500, codes::INTERNAL, false).is_transient());
        assert!(c(429, codes::TOO_MANY_JOBS, true).is_transient());
        assert_eq!(c(409, codes::LEASE_LOST, false), CallError::LeaseLost);
        assert_eq!(c(404, codes::NOT_FOUND, false), CallError::LeaseLost);
        assert_eq!(c(404, codes::NOT_FOUND, true), CallError::UnknownPool);
        assert!(matches!(c(409, codes::CONFLICT, false), CallError::Rejected { status: 409, .. }));
        assert!(matches!(c(401, codes::UNAUTHORIZED, true), CallError::Rejected { .. }));
    }

    #[test]
    fn a_closed_port_is_unavailable() {
        let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
        // Bind and drop: the port is (almost certainly) closed afterwards.
        let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
        let api = WorkerApi::new(&format!("http://127.0.0.1:{port}"), "t", Duration::from_secs(1))
            .unwrap();
        let r = rt.block_on(api.heartbeat("x"));
        assert!(matches!(r, Err(CallError::Unavailable(_))), "{r:?}");
    }
}
