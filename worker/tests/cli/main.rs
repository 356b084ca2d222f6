//! Tests of the `myomesh-worker` binary as a user runs it: real files in, real files out,
//! exit codes and messages. One test binary; modules by command.

mod support;
mod mesh3d;
mod bad_input;
mod commands;
mod guards;
mod studies;
