//! Stage `prepare` (skeleton: being implemented).
