//! Fixtures for myomesh's end-to-end tests: where the shared data is, scratch directories,
//! and the independent Python reader.

use std::path::{Path, PathBuf};
use std::process::Command;

pub use myomesh_proto::test_support::data_file as data;

/// A fresh directory, removed when dropped.
#[derive(Debug)]
pub struct Scratch(PathBuf);

impl Scratch {
    pub fn new(label: &str) -> Scratch {
        let dir = std::env::temp_dir().join(format!("myomesh-e2e-{label}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("scratch directory");
        Scratch(dir)
    }
    pub fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Runs `tests/tools/read_back.py` on the given files and returns its JSON summary.
/// Panics (failing the test) if Python is missing or the reader rejects the files.
pub fn read_back(files: &[&Path]) -> String {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tools/read_back.py");
    let out = Command::new("python3")
        .arg(&script)
        .args(files)
        .output()
        .expect("python3 is needed for the independent read-back test");
    assert!(
        out.status.success(),
        "independent reader rejected {files:?}:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("utf-8 summary")
}
