//! Stage `rings` (skeleton: being implemented).
