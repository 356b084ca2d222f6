//! myomesh-server: the HTTP service (placeholder until the service lands).
