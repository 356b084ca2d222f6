//! Stage `harmonic` (skeleton: being implemented).
