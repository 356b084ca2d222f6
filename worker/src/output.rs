//! Stage `output` (skeleton: being implemented).
