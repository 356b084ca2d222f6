//! Stage `laplace` (skeleton: being implemented).
