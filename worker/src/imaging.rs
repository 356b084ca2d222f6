//! Stage `imaging` (skeleton: being implemented).
