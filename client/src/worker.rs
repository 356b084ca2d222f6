//! The worker API (worker tokens only): what rank 0 of a pool calls to register, lease a job,
//! fetch its surface, report progress, upload artifacts and finish.

use crate::download::sha256_file;
use crate::{Client, ClientError, file_body, seg};
use myomesh_proto::api::{
    ArtifactInfo, Complete, EventKind, Fail, Lease, LeaseReply, PoolRegister, PoolRegistered,
    WorkerEvents,
};
use reqwest::{Method, StatusCode, header};
use std::path::Path;
use std::time::Duration;

/// The longest long poll a lease asks for (the client's read timeout is well above it).
pub const MAX_LEASE_WAIT: Duration = Duration::from_secs(60);

impl Client {
    /// `POST /v1/worker/pools`.
    pub async fn register_pool(&self, req: &PoolRegister) -> Result<PoolRegistered, ClientError> {
        self.send_json(self.request(Method::POST, "v1/worker/pools").json(req)).await
    }

    /// `POST /v1/worker/pools/{pool}/lease?wait=S`: a job, or `None` when none came within
    /// `wait` (capped at [`MAX_LEASE_WAIT`]).
    pub async fn lease(&self, pool_id: &str, wait: Duration) -> Result<Option<Lease>, ClientError> {
        let wait = wait.min(MAX_LEASE_WAIT).as_secs();
        let path = format!("v1/worker/pools/{}/lease?wait={wait}", seg(pool_id));
        let resp = self.send(self.request(Method::POST, &path)).await?;
        if resp.status() == StatusCode::NO_CONTENT {
            return Ok(None);
        }
        crate::json_of(resp).await.map(Some)
    }

    /// `GET /v1/worker/leases/{lease}/surface`: the job's STL bytes.
    pub async fn lease_surface(&self, lease_id: &str) -> Result<Vec<u8>, ClientError> {
        let path = format!("v1/worker/leases/{}/surface", seg(lease_id));
        let resp = self.send(self.request(Method::GET, &path)).await?;
        let url = resp.url().to_string();
        let bytes = resp.bytes().await.map_err(|source| ClientError::Connection { url, source })?;
        Ok(bytes.to_vec())
    }

    /// `POST /v1/worker/leases/{lease}/heartbeat`.
    pub async fn heartbeat(&self, lease_id: &str) -> Result<LeaseReply, ClientError> {
        let path = format!("v1/worker/leases/{}/heartbeat", seg(lease_id));
        self.send_json(self.request(Method::POST, &path)).await
    }

    /// `POST /v1/worker/leases/{lease}/events`: a batch of progress events (also renews the
    /// lease).
    pub async fn send_events(
        &self,
        lease_id: &str,
        events: &[EventKind],
    ) -> Result<LeaseReply, ClientError> {
        let path = format!("v1/worker/leases/{}/events", seg(lease_id));
        let body = WorkerEvents { events: events.to_vec() };
        self.send_json(self.request(Method::POST, &path).json(&body)).await
    }

    /// `PUT /v1/worker/leases/{lease}/artifacts/{name}`: streams the file with its sha256 in
    /// `X-Sha256` (hashed first, in a separate read, so memory stays constant).
    pub async fn upload_artifact(
        &self,
        lease_id: &str,
        name: &str,
        path: &Path,
    ) -> Result<ArtifactInfo, ClientError> {
        let io = |source| ClientError::Io { path: path.to_path_buf(), source };
        let sha = sha256_file(path).await.map_err(io)?;
        let (body, len) = file_body(path).await?;
        let rb = self
            .request(Method::PUT, &artifact_path(lease_id, name))
            .header(header::CONTENT_TYPE, "application/octet-stream")
            .header(header::CONTENT_LENGTH, len)
            .header("X-Sha256", sha)
            .body(body);
        self.send_json(rb).await
    }

    /// [`Client::upload_artifact`] from memory.
    pub async fn upload_artifact_bytes(
        &self,
        lease_id: &str,
        name: &str,
        bytes: Vec<u8>,
    ) -> Result<ArtifactInfo, ClientError> {
        use sha2::Digest;
        let sha = hex::encode(sha2::Sha256::digest(&bytes));
        let rb = self
            .request(Method::PUT, &artifact_path(lease_id, name))
            .header(header::CONTENT_TYPE, "application/octet-stream")
            .header("X-Sha256", sha)
            .body(bytes);
        self.send_json(rb).await
    }

    /// `POST /v1/worker/leases/{lease}/complete`.
    pub async fn complete(
        &self,
        lease_id: &str,
        req: &Complete,
    ) -> Result<LeaseReply, ClientError> {
        let path = format!("v1/worker/leases/{}/complete", seg(lease_id));
        self.send_json(self.request(Method::POST, &path).json(req)).await
    }

    /// `POST /v1/worker/leases/{lease}/fail`.
    pub async fn fail(&self, lease_id: &str, req: &Fail) -> Result<LeaseReply, ClientError> {
        let path = format!("v1/worker/leases/{}/fail", seg(lease_id));
        self.send_json(self.request(Method::POST, &path).json(req)).await
    }
}

fn artifact_path(lease_id: &str, name: &str) -> String {
    format!("v1/worker/leases/{}/artifacts/{}", seg(lease_id), seg(name))
}
