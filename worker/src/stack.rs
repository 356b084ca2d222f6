//! Stage `stack` (skeleton: being implemented).
