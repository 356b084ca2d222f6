//! Tests of the client library and the `myomesh` CLI (one test binary):
//! * `fake_server` — the library against a small in-process server that breaks streams off,
//!   serves partial content and corrupts bytes on purpose.
//! * `cli` — the `myomesh` binary against the real `myomesh-server` (and a local pool).
//! * `deploy` — the systemd units, the Slurm batch script and the quickstart's pieces.

mod fake_server;
mod cli;
mod deploy;
