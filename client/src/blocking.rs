//! [`BlockingClient`]: the worker calls (and a few user calls) for synchronous code, such as
//! the MPI loop on rank 0 of a pool. It owns a one-thread tokio runtime; it may be shared
//! between threads (a heartbeat thread beside the pipeline), and every call blocks the
//! calling thread only.

use crate::{Client, ClientError, Params};
use myomesh_proto::api::{
    ArtifactInfo, Complete, EventKind, Fail, JobInfo, Lease, LeaseReply, PoolRegister,
    PoolRegistered,
};
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

/// A synchronous [`Client`]. Must not be called from inside an async runtime.
#[derive(Debug, Clone)]
pub struct BlockingClient {
    inner: Client,
    rt: Arc<tokio::runtime::Runtime>,
}

impl BlockingClient {
    pub fn new(base_url: &str, token: &str) -> Result<BlockingClient, ClientError> {
        BlockingClient::with_params(base_url, token, &Params::default())
    }

    pub fn with_params(
        base_url: &str,
        token: &str,
        p: &Params,
    ) -> Result<BlockingClient, ClientError> {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .thread_name("myomesh-client")
            .enable_all()
            .build()
            .map_err(|e| ClientError::Config(format!("cannot start the client runtime: {e}")))?;
        // reqwest's connection pool must be created inside the runtime that drives it.
        let inner = rt.block_on(async { Client::with_params(base_url, token, p) })?;
        Ok(BlockingClient { inner, rt: Arc::new(rt) })
    }

    /// The async client underneath (for calls not wrapped here; run them with your own
    /// runtime or with [`BlockingClient::block_on`]).
    pub fn client(&self) -> &Client {
        &self.inner
    }

    /// Runs any future on this client's runtime.
    pub fn block_on<F: std::future::Future>(&self, f: F) -> F::Output {
        self.rt.block_on(f)
    }

    pub fn register_pool(&self, req: &PoolRegister) -> Result<PoolRegistered, ClientError> {
        self.rt.block_on(self.inner.register_pool(req))
    }

    pub fn lease(&self, pool_id: &str, wait: Duration) -> Result<Option<Lease>, ClientError> {
        self.rt.block_on(self.inner.lease(pool_id, wait))
    }

    pub fn lease_surface(&self, lease_id: &str) -> Result<Vec<u8>, ClientError> {
        self.rt.block_on(self.inner.lease_surface(lease_id))
    }

    pub fn heartbeat(&self, lease_id: &str) -> Result<LeaseReply, ClientError> {
        self.rt.block_on(self.inner.heartbeat(lease_id))
    }

    pub fn send_events(
        &self,
        lease_id: &str,
        events: &[EventKind],
    ) -> Result<LeaseReply, ClientError> {
        self.rt.block_on(self.inner.send_events(lease_id, events))
    }

    pub fn upload_artifact(
        &self,
        lease_id: &str,
        name: &str,
        path: &Path,
    ) -> Result<ArtifactInfo, ClientError> {
        self.rt.block_on(self.inner.upload_artifact(lease_id, name, path))
    }

    pub fn upload_artifact_bytes(
        &self,
        lease_id: &str,
        name: &str,
        bytes: Vec<u8>,
    ) -> Result<ArtifactInfo, ClientError> {
        self.rt.block_on(self.inner.upload_artifact_bytes(lease_id, name, bytes))
    }

    pub fn complete(&self, lease_id: &str, req: &Complete) -> Result<LeaseReply, ClientError> {
        self.rt.block_on(self.inner.complete(lease_id, req))
    }

    pub fn fail(&self, lease_id: &str, req: &Fail) -> Result<LeaseReply, ClientError> {
        self.rt.block_on(self.inner.fail(lease_id, req))
    }

    pub fn healthz(&self) -> Result<(), ClientError> {
        self.rt.block_on(self.inner.healthz())
    }

    pub fn get_job(&self, id: &str) -> Result<JobInfo, ClientError> {
        self.rt.block_on(self.inner.get_job(id))
    }
}
