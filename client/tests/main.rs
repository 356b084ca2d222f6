//! Tests of the client library and the `myomesh` CLI (one test binary):
//! * `fake_server` — the library against a small in-process server that breaks streams off,
//!   serves partial content and corrupts bytes on purpose.
//! * `cli` — the `myomesh` binary against the real `myomesh-server` (and a local pool).
//! * `reconnect` — `myomesh watch` across a SIGKILL and restart of the real server.
//! * `deploy` — the systemd units and the Slurm batch script.

mod fake_server;
mod cli;
mod reconnect;
mod deploy;
