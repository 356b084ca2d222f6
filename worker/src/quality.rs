//! Stage `quality` (skeleton: being implemented).
