//! `myomesh-server` binary (placeholder until the service lands).
fn main() {}
