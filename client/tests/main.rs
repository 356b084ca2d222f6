//! Tests of the client library and the `myomesh` CLI (one test binary):
//! * `fake_server` — the library against a small in-process server that breaks streams off,
//!   serves partial content and corrupts bytes on purpose.

mod fake_server;
