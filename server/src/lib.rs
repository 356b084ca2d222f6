//! myomesh-server: the HTTP service through which a lab uses myomesh — upload a surface,
//! submit a job, follow its progress, download the fiber and mesh files — with the work done
//! by MPI worker pools that lease jobs over the worker API.
//!
//! # Map
//! * [`app`] — `fn app(state) -> Router`, the state, the layers.
//! * [`api`] — handlers: surfaces, jobs, events (SSE), artifacts, worker, pools. They
//!   validate and hand over; they never change job state themselves.
//! * [`scheduler`] — the one owner of job state transitions (each one SQLite transaction that
//!   also appends its event), leases, requeue, retention, the cache of job views.
//! * [`store`] — SQLite (WAL, `synchronous = FULL`, versioned migrations, typed queries).
//! * [`blobs`] — the data dir's files: streamed uploads, temp + fsync + rename.
//! * [`checks`] — the STL checks of an upload (on a blocking thread).
//! * [`auth`] — bearer tokens (sha256-hashed), roles user / worker / admin.
//! * [`error`] — the one `ApiError` → status + `ErrorBody` mapping.
//! * [`config`] — the TOML config and its defaults; [`local_pool`] — the embedded pool;
//!   [`autoscale`] — optional Slurm auto-allocation.
//!
//! # Invariants
//! * Every job state change goes through the scheduler and is one transaction with its event:
//!   SSE replay and `GET /v1/jobs/{id}` never disagree; event ids increase by one per job; no
//!   event follows the one that makes a job final.
//! * A surface or artifact row exists only after its file was renamed into place (and, for an
//!   artifact, its sha256 checked against `X-Sha256`).
//! * Everything acknowledged is on disk: SQLite commits with `synchronous = FULL`, files are
//!   fsynced before their rename and their directory after it.
//! * CPU work (STL parsing, surface checks) runs under `spawn_blocking`; so does every SQLite
//!   call, through one connection.
//!
//! # Operating it
//! `myomesh-server --listen 127.0.0.1:PORT --data DIR [--config FILE] [--local-pool N]`.
//! Without a config it listens on 127.0.0.1:8080, keeps its data in `./myomesh-data`, and —
//! with no tokens configured — writes a generated admin token to `DIR/admin.token` (0600).
//! `--local-pool N` writes a worker token to `DIR/worker.token` and runs
//! `mpirun --oversubscribe -n N myomesh-worker pool --server … --token-file DIR/worker.token`,
//! restarting it with back-off. See [`config`] for every key (`deploy/myomesh.example.toml`).
//!
//! The data dir holds `myomesh.sqlite` (+ `-wal`, `-shm`), `surfaces/SHA256.stl`,
//! `artifacts/JOB/NAME`, `tmp/` (emptied at start), `admin.token`, `worker.token`.
//!
//! After a restart (also after SIGKILL), leases that were live get `lease_seconds` of grace:
//! a pool that keeps heart-beating re-attaches; one that does not is requeued when the lease
//! expires. Expired leases requeue the job with `attempts + 1`; after `max_attempts` it fails
//! as `system_error` / `attempts_exhausted`. Artifacts of jobs finished more than
//! `retention_hours` ago are deleted; the job then says `artifacts_expired` and downloads
//! answer 410.
//!
//! Behaviour worth knowing (the endpoint list is in `myomesh_proto::api`):
//! * Uploads: `?allow_open=true` accepts open / non-manifold surfaces (to be repaired with the
//!   job's `surface_options`); without it they are 422 `unsuitable_surface`.
//! * `POST /v1/jobs` answers 201 for a new job, 200 for an idempotent replay (same key, same
//!   body) and for `?dry_run=true`.
//! * Cancelling a running job makes it final at once; the pool's next lease call answers
//!   `cancel: true` once, later calls 409 `lease_lost`.
//! * Pool events of kind `state` and `artifact` are dropped: the server announces those.
//! * A SIGKILLed server leaves its local pool's mpirun running (its own process group); the
//!   pool re-attaches to the restarted server, which also starts a new local pool.
//! * `--local-pool` honours `MYOMESH_WORKER_BIN` and `MYOMESH_MPIRUN`; logs are plain text, or
//!   JSON with `MYOMESH_LOG=json`; `RUST_LOG` filters (default `info`).

pub mod config;
pub mod error;
pub mod auth;
pub mod blobs;
pub mod checks;
pub mod store;
pub mod scheduler;
pub mod api;
pub mod openapi;
pub mod app;
pub mod local_pool;
pub mod autoscale;

pub use app::{AppState, app};
pub use config::Config;
