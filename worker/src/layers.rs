//! Stage `layers` (skeleton: being implemented).
