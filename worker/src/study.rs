//! Stage `study` (skeleton: being implemented).
