//! Stage `linalg` (skeleton: being implemented).
