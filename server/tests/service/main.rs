//! Integration tests of the service, one binary. Most drive `app(state)` with
//! `tower::ServiceExt::oneshot` (no socket); `sse` and `restart` run a real server on
//! 127.0.0.1:0. The worker side is a fake pool driven by plain HTTP calls from the tests.

/// Harness: a data dir, tokens, requests, fixtures, the fake pool's calls.
mod common;
/// Surface uploads: good, repeated, multipart, garbage, empty, truncated, oversized, open.
mod upload;
/// Job creation: spec errors with field paths, dry runs, limits, idempotency, listing.
mod jobs;
/// Who sees what: missing, wrong, worker, other user's and admin tokens.
mod auth;
/// The worker API: lease, heartbeat, events, complete, fail, expiry, requeue, cancel.
mod worker;
/// Artifacts: upload verification, Range, ETag, retention.
mod artifacts;
/// Server-Sent Events on a real socket: live, replay from Last-Event-ID, end of stream.
mod sse;
/// Restarting on the same data dir: nothing acknowledged is lost, pools re-attach.
mod restart;
/// The `myomesh-server` binary: generated admin token, SIGKILL and restart, SIGTERM.
mod binary;
/// A bounded loopback load check (ignored: run it with `--ignored --nocapture`).
mod load;
