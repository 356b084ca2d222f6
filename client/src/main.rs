//! `myomesh` CLI (placeholder until the service lands).
fn main() {}
