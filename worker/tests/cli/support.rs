//! Running the binary and locating the shared data.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

pub use myomesh_proto::test_support::data_file as data;

/// A fresh, empty directory under the target dir, removed when dropped.
pub struct Scratch(pub PathBuf);

impl Scratch {
    pub fn new(label: &str) -> Scratch {
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR"))
            .join(format!("cli-{label}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Scratch(dir)
    }
    pub fn path(&self, name: &str) -> PathBuf {
        self.0.join(name)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Runs the worker binary with `args`.
pub fn worker(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_myomesh-worker")).args(args).output().expect("the binary runs")
}

/// Runs the worker binary with `args` and extra environment variables.
pub fn worker_env(args: &[&str], env: &[(&str, &str)]) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_myomesh-worker"));
    c.args(args);
    for (k, v) in env {
        c.env(k, v);
    }
    c.output().expect("the binary runs")
}

/// The exit code (the documented scheme: 0 ok, 1 bad input or refused, 2 usage, 3 internal,
/// 4 output, 5 partly failed); a signal is a test failure.
pub fn code(o: &Output) -> i32 {
    o.status.code().unwrap_or_else(|| panic!("killed by a signal: {:?}", o.status))
}

/// Asserts a refusal with exit code `want` and no panic; returns stderr.
pub fn fails_with(o: &Output, want: i32) -> String {
    let err = fails(o);
    assert_eq!(code(o), want, "exit code; stderr:\n{err}");
    assert!(!err.contains("internal error"), "a bug surfaced:\n{err}");
    err
}

/// stderr as text.
pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Asserts a clean failure: non-zero exit, an `error:` line, no panic; returns stderr.
pub fn fails(o: &Output) -> String {
    let err = stderr(o);
    assert!(!o.status.success(), "expected failure, got success; stderr:\n{err}");
    assert!(!err.contains("panicked"), "the binary panicked:\n{err}");
    assert!(err.contains("error"), "no error message:\n{err}");
    err
}

/// A number from a flat JSON object, by key (the report's top-level numbers).
pub fn json_number(text: &str, key: &str) -> f64 {
    let pat = format!("\"{key}\":");
    let at = text.find(&pat).unwrap_or_else(|| panic!("no key {key} in {text}")) + pat.len();
    let rest = text[at..].trim_start();
    let end = rest.find([',', '\n', '}']).unwrap();
    rest[..end]
        .trim()
        .parse()
        .unwrap_or_else(|_| panic!("{key}: {:?} is not a number", &rest[..end]))
}
