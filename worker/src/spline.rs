//! Stage `spline` (skeleton: being implemented).
