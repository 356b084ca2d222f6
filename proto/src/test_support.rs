//! Test-only helpers shared by the format modules' unit tests: where the real data files are,
//! and a temporary directory that cleans up after itself.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

/// The path of a real input file from the shared data folder (`../shared/data` beside the
/// workspace, or `$MYOMESH_DATA`). Fails the test, with a message saying where it looked, if
/// the file is missing: a missing data file must not silently skip a test.
pub fn data_file(name: &str) -> PathBuf {
    let dir = std::env::var_os("MYOMESH_DATA").map(PathBuf::from).unwrap_or_else(|| {
        PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data"))
    });
    let path = dir.join(name);
    assert!(
        path.is_file(),
        "test data file {} is missing; put the shared data folder at ../shared/data beside the \
         workspace or set MYOMESH_DATA to the folder that holds {name}",
        path.display()
    );
    path
}

/// A fresh, empty directory under the system temp directory, removed (with its content) on
/// drop.
#[derive(Debug)]
pub struct TempDir(PathBuf);

impl TempDir {
    /// Creates a directory whose name contains `label`, the process id and a counter, so that
    /// tests running in parallel never share one.
    pub fn new(label: &str) -> TempDir {
        static COUNTER: AtomicUsize = AtomicUsize::new(0);
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let path =
            std::env::temp_dir().join(format!("myomesh-proto-{label}-{}-{n}", std::process::id()));
        let _ = std::fs::remove_dir_all(&path);
        std::fs::create_dir_all(&path).expect("create a temporary test directory");
        TempDir(path)
    }

    /// The directory.
    pub fn path(&self) -> &Path {
        &self.0
    }

    /// The names of the entries in the directory, sorted (to check that nothing, not even a
    /// temporary file, was left behind).
    pub fn entries(&self) -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(&self.0)
            .expect("list the temporary test directory")
            .map(|e| e.expect("read a directory entry").file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        names
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}
