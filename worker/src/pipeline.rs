//! Stage `pipeline` (skeleton: being implemented).
