//! Stage `quadrangulate` (skeleton: being implemented).
