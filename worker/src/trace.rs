//! Stage `trace` (skeleton: being implemented).
