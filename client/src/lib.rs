//! myomesh-client: the client library (placeholder until the service lands).
