//! Files of the data directory: uploads and artifacts land in `tmp/` while they stream in
//! (hashed on the way), are fsynced, and become visible only by a rename into `surfaces/` or
//! `artifacts/JOB/` followed by an fsync of the directory. Whatever is left in `tmp/` after a
//! crash is deleted at start.
//!
//! The bytes are written and hashed on a blocking thread; the async side only moves chunks.

use std::fs::{self, File, OpenOptions};
use std::io::{self, Write};
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};

use axum::body::Bytes;
use futures_util::{Stream, StreamExt};
use sha2::{Digest, Sha256};
use tokio::sync::mpsc;

use crate::error::ApiError;

/// The directories of a data dir.
#[derive(Debug, Clone)]
pub struct DataDirs {
    pub root: PathBuf,
    pub surfaces: PathBuf,
    pub artifacts: PathBuf,
    pub tmp: PathBuf,
}

impl DataDirs {
    /// Creates the layout under `root` and removes leftover temporary files.
    pub fn open(root: &Path) -> io::Result<DataDirs> {
        let dirs = DataDirs {
            root: root.to_path_buf(),
            surfaces: root.join("surfaces"),
            artifacts: root.join("artifacts"),
            tmp: root.join("tmp"),
        };
        for d in [&dirs.root, &dirs.surfaces, &dirs.artifacts, &dirs.tmp] {
            fs::create_dir_all(d)?;
        }
        let mut removed = 0;
        for entry in fs::read_dir(&dirs.tmp)? {
            let path = entry?.path();
            if path.is_dir() {
                fs::remove_dir_all(&path)?
            } else {
                fs::remove_file(&path)?
            }
            removed += 1;
        }
        if removed > 0 {
            tracing::info!(removed, "removed leftover temporary files");
        }
        Ok(dirs)
    }

    /// The stored bytes of a surface (content-addressed: the same bytes are one file).
    pub fn surface(&self, sha256: &str) -> PathBuf {
        self.surfaces.join(format!("{sha256}.stl"))
    }

    pub fn artifact_dir(&self, job: &str) -> PathBuf {
        self.artifacts.join(job)
    }

    pub fn artifact(&self, job: &str, name: &str) -> PathBuf {
        self.artifacts.join(job).join(name)
    }
}

/// A file in `tmp/` that is deleted when dropped, unless [`TempFile::persist`] moved it.
#[derive(Debug)]
pub struct TempFile {
    path: Option<PathBuf>,
}

impl TempFile {
    pub fn new(tmp: &Path, prefix: &str) -> TempFile {
        TempFile { path: Some(tmp.join(format!("{prefix}-{}", uuid::Uuid::new_v4()))) }
    }

    pub fn path(&self) -> &Path {
        self.path.as_deref().expect("path is present until persisted")
    }

    /// Renames the (fsynced) file to `target` and fsyncs the target's directory. An existing
    /// target is replaced.
    pub fn persist(mut self, target: &Path) -> io::Result<()> {
        let path = self.path.take().expect("path is present until persisted");
        if let Some(dir) = target.parent() {
            fs::create_dir_all(dir)?;
        }
        if let Err(e) = fs::rename(&path, target) {
            let _ = fs::remove_file(&path);
            return Err(e);
        }
        sync_dir(target)
    }
}

impl Drop for TempFile {
    fn drop(&mut self) {
        if let Some(p) = self.path.take() {
            let _ = fs::remove_file(p);
        }
    }
}

/// Fsyncs the directory holding `path`, so that a rename survives a crash.
pub fn sync_dir(path: &Path) -> io::Result<()> {
    match path.parent() {
        Some(dir) => File::open(dir)?.sync_all(),
        None => Ok(()),
    }
}

/// A body that has streamed into a temporary file.
#[derive(Debug)]
pub struct Received {
    pub file: TempFile,
    pub bytes: u64,
    pub sha256: String,
}

/// Streams `body` into a new file in `tmp`, hashing it, at most `limit` bytes (413 above).
/// The file is fsynced before this returns; on any error it is gone.
pub async fn receive<S, E>(
    body: S,
    tmp: &Path,
    prefix: &str,
    limit: u64,
) -> Result<Received, ApiError>
where
    S: Stream<Item = Result<Bytes, E>>,
    E: std::fmt::Display,
{
    let mut body = std::pin::pin!(body);
    let file = TempFile::new(tmp, prefix);
    let out = File::create(file.path())?;
    // `None` marks the end of a complete body; a closed channel without it is an abort.
    let (tx, mut rx) = mpsc::channel::<Option<Bytes>>(16);
    let writer = tokio::task::spawn_blocking(move || -> io::Result<(u64, String)> {
        let mut out = io::BufWriter::with_capacity(1 << 20, out);
        let mut hasher = Sha256::new();
        let mut n = 0u64;
        while let Some(msg) = rx.blocking_recv() {
            let Some(chunk) = msg else {
                let out = out.into_inner().map_err(|e| e.into_error())?;
                out.sync_all()?;
                return Ok((n, hex::encode(hasher.finalize())));
            };
            hasher.update(&chunk);
            out.write_all(&chunk)?;
            n += chunk.len() as u64;
        }
        Err(io::Error::new(io::ErrorKind::Interrupted, "upload aborted"))
    });
    let mut total = 0u64;
    let mut failure = None;
    while let Some(chunk) = body.next().await {
        let chunk = match chunk {
            Ok(c) => c,
            Err(e) => {
                failure = Some(ApiError::bad_request(format!("reading the body failed: {e}")));
                break;
            }
        };
        total += chunk.len() as u64;
        if total > limit {
            failure = Some(ApiError::payload_too_large(limit));
            break;
        }
        if tx.send(Some(chunk)).await.is_err() {
            break; // the writer failed; its error is reported below
        }
    }
    if let Some(e) = failure {
        drop(tx);
        let _ = writer.await;
        return Err(e);
    }
    let _ = tx.send(None).await;
    drop(tx);
    let (bytes, sha256) = writer.await??;
    Ok(Received { file, bytes, sha256 })
}

/// Writes a small private file (mode 0600) atomically.
pub fn write_private(path: &Path, bytes: &[u8]) -> io::Result<()> {
    let tmp = path.with_extension("tmp");
    let mut f =
        OpenOptions::new().write(true).create(true).truncate(true).mode(0o600).open(&tmp)?;
    f.write_all(bytes)?;
    f.sync_all()?;
    drop(f);
    fs::rename(&tmp, path)?;
    sync_dir(path)
}

/// Whether `name` is a safe artifact file name: 1–128 of `[A-Za-z0-9._-]`, not starting with
/// a dot.
pub fn valid_artifact_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= 128
        && !name.starts_with('.')
        && name.bytes().all(|b| b.is_ascii_alphanumeric() || b"._-".contains(&b))
}

/// The byte range `[start, end)` a `Range` header asks of a `len`-byte file: `Ok(None)` for no
/// or an unsupported (multi-range, non-bytes) header, which serves the whole file;
/// `Err(())` when unsatisfiable (416).
#[allow(clippy::result_unit_err)] // the caller only needs "unsatisfiable"
pub fn parse_range(header: Option<&str>, len: u64) -> Result<Option<(u64, u64)>, ()> {
    let Some(h) = header else { return Ok(None) };
    let Some(spec) = h.trim().strip_prefix("bytes=") else { return Ok(None) };
    if spec.contains(',') {
        return Ok(None);
    }
    let (a, b) = spec.split_once('-').ok_or(())?;
    let (a, b) = (a.trim(), b.trim());
    let range = if a.is_empty() {
        let n: u64 = b.parse().map_err(|_| ())?;
        if n == 0 || len == 0 {
            return Err(());
        }
        (len.saturating_sub(n), len)
    } else {
        let start: u64 = a.parse().map_err(|_| ())?;
        let end = if b.is_empty() {
            len
        } else {
            b.parse::<u64>().map_err(|_| ())?.saturating_add(1).min(len)
        };
        if start >= len || end <= start {
            return Err(());
        }
        (start, end)
    };
    Ok(Some(range))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges() {
        assert_eq!(parse_range(None, 10), Ok(None));
        assert_eq!(parse_range(Some("bytes=0-3"), 10), Ok(Some((0, 4))));
        assert_eq!(parse_range(Some("bytes=5-"), 10), Ok(Some((5, 10))));
        assert_eq!(parse_range(Some("bytes=-3"), 10), Ok(Some((7, 10))));
        assert_eq!(parse_range(Some("bytes=8-100"), 10), Ok(Some((8, 10))));
        assert_eq!(parse_range(Some("bytes=10-"), 10), Err(()));
        assert_eq!(parse_range(Some("bytes=4-2"), 10), Err(()));
        assert_eq!(parse_range(Some("bytes=0-1,4-5"), 10), Ok(None));
    }

    #[test]
    fn artifact_names() {
        assert!(valid_artifact_name("fibers.bin") && valid_artifact_name("mesh_2.vts"));
        for bad in ["", ".hidden", "../x", "a/b", "a b"] {
            assert!(!valid_artifact_name(bad), "{bad}");
        }
    }

    #[tokio::test]
    async fn receive_hashes_and_limits() {
        let dir = std::env::temp_dir().join(format!("myomesh-blobs-{}", uuid::Uuid::new_v4()));
        fs::create_dir_all(&dir).unwrap();
        let chunks =
            || futures_util::stream::iter(vec![Ok::<_, io::Error>(Bytes::from_static(b"abc"))]);
        let r = receive(chunks(), &dir, "t", 10).await.unwrap();
        assert_eq!(r.sha256, hex::encode(Sha256::digest(b"abc")));
        drop(r);
        assert!(receive(chunks(), &dir, "t", 2).await.is_err());
        assert_eq!(fs::read_dir(&dir).unwrap().count(), 0, "nothing left behind");
        fs::remove_dir_all(&dir).unwrap();
    }
}
