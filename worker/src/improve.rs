//! Stage `improve` (skeleton: being implemented).
