//! Stage `synth` (skeleton: being implemented).
