//! Artifact downloads: streamed to `.NAME.part` beside the target, hashed on the way, resumed
//! with `Range` (and `If-Range`, so a changed file starts over), checked against the sha256
//! the server announced, fsynced and renamed into place. A file that is visible under its
//! name is complete and correct.

use crate::{Client, ClientError, seg};
use myomesh_proto::api::JobInfo;
use reqwest::StatusCode;
use reqwest::header;
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

/// A finished download.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Downloaded {
    pub name: String,
    pub path: PathBuf,
    pub bytes: u64,
    pub sha256: String,
    /// Bytes that were already on disk from an earlier, interrupted download.
    pub resumed_from: u64,
}

/// Attempts per download when the connection breaks mid-file (each resumes where it stopped).
const ATTEMPTS: u32 = 5;

impl Client {
    /// `GET /v1/jobs/{job}/artifacts/{name}` into `dest` (a file path). `expected_sha256`
    /// (e.g. from [`JobInfo::artifacts`]) is checked; without it, the `ETag` is.
    pub async fn download_artifact(
        &self,
        job_id: &str,
        name: &str,
        dest: &Path,
        expected_sha256: Option<&str>,
    ) -> Result<Downloaded, ClientError> {
        let part = part_path(dest, name);
        let mut last_err = None;
        for attempt in 0..ATTEMPTS {
            if attempt > 0 {
                tokio::time::sleep(std::time::Duration::from_millis(250 << attempt)).await;
            }
            match self.download_once(job_id, name, dest, &part, expected_sha256).await {
                Ok(d) => return Ok(d),
                Err(e) if e.is_connection() => last_err = Some(e),
                Err(e) => return Err(e),
            }
        }
        Err(last_err.expect("at least one attempt"))
    }

    /// Every artifact of `job` into `dir` (created if missing), under its own name.
    pub async fn download_all(
        &self,
        job: &JobInfo,
        dir: &Path,
    ) -> Result<Vec<Downloaded>, ClientError> {
        tokio::fs::create_dir_all(dir)
            .await
            .map_err(|source| ClientError::Io { path: dir.to_path_buf(), source })?;
        let mut out = Vec::new();
        for a in &job.artifacts {
            let dest = dir.join(safe_name(&a.name)?);
            out.push(self.download_artifact(&job.id, &a.name, &dest, Some(&a.sha256)).await?);
        }
        Ok(out)
    }

    async fn download_once(
        &self,
        job_id: &str,
        name: &str,
        dest: &Path,
        part: &Path,
        expected: Option<&str>,
    ) -> Result<Downloaded, ClientError> {
        let io = |p: &Path| {
            let p = p.to_path_buf();
            move |source| ClientError::Io { path: p, source }
        };
        let have = tokio::fs::metadata(part).await.map(|m| m.len()).unwrap_or(0);
        let path = format!("v1/jobs/{}/artifacts/{}", seg(job_id), seg(name));
        let mut rb = self.request(reqwest::Method::GET, &path);
        if have > 0 {
            rb = rb.header(header::RANGE, format!("bytes={have}-"));
            if let Some(sha) = expected {
                rb = rb.header(header::IF_RANGE, format!("\"{sha}\""));
            }
        }
        let mut resp = match self.send(rb).await {
            Err(e) if e.status() == Some(416) && have > 0 => {
                // The partial file is not a prefix of this artifact: start over.
                tokio::fs::remove_file(part).await.map_err(io(part))?;
                self.send(self.request(reqwest::Method::GET, &path)).await?
            }
            r => r?,
        };
        let etag = resp
            .headers()
            .get(header::ETAG)
            .and_then(|v| v.to_str().ok())
            .map(|s| s.trim().trim_start_matches("W/").trim_matches('"').to_string());
        let resumed = resp.status() == StatusCode::PARTIAL_CONTENT && have > 0;
        let mut hasher = Sha256::new();
        let mut file = if resumed {
            hash_prefix(part, &mut hasher).await.map_err(io(part))?;
            tokio::fs::OpenOptions::new().append(true).open(part).await.map_err(io(part))?
        } else {
            tokio::fs::File::create(part).await.map_err(io(part))?
        };
        let mut bytes = if resumed { have } else { 0 };
        let url = self.url(&path);
        while let Some(chunk) = resp
            .chunk()
            .await
            .map_err(|source| ClientError::Connection { url: url.clone(), source })?
        {
            hasher.update(&chunk);
            file.write_all(&chunk).await.map_err(io(part))?;
            bytes += chunk.len() as u64;
        }
        file.sync_all().await.map_err(io(part))?;
        drop(file);
        let sha256 = hex::encode(hasher.finalize());
        if let Some(want) = expected.map(str::to_string).or(etag) {
            if !want.eq_ignore_ascii_case(&sha256) {
                let _ = tokio::fs::remove_file(part).await;
                return Err(ClientError::Checksum {
                    name: name.to_string(),
                    expected: want,
                    actual: sha256,
                });
            }
        }
        tokio::fs::rename(part, dest).await.map_err(io(dest))?;
        Ok(Downloaded {
            name: name.to_string(),
            path: dest.to_path_buf(),
            bytes,
            sha256,
            resumed_from: if resumed { have } else { 0 },
        })
    }
}

/// `DIR/.NAME.part` for `DIR/NAME`.
pub(crate) fn part_path(dest: &Path, name: &str) -> PathBuf {
    let file = dest.file_name().map(|f| f.to_string_lossy().into_owned()).unwrap_or(name.into());
    dest.with_file_name(format!(".{file}.part"))
}

/// An artifact name that is safe as a file name in the output directory.
fn safe_name(name: &str) -> Result<&str, ClientError> {
    if name.is_empty() || name.starts_with('.') || name.contains(['/', '\\', '\0']) {
        return Err(ClientError::Config(format!(
            "the server named an artifact {name:?}, which is not a plain file name"
        )));
    }
    Ok(name)
}

async fn hash_prefix(path: &Path, hasher: &mut Sha256) -> std::io::Result<()> {
    let mut f = tokio::fs::File::open(path).await?;
    let mut buf = vec![0u8; 256 * 1024];
    loop {
        let n = f.read(&mut buf).await?;
        if n == 0 {
            return Ok(());
        }
        hasher.update(&buf[..n]);
    }
}

/// Hex sha256 of a file, read in pieces.
pub(crate) async fn sha256_file(path: &Path) -> std::io::Result<String> {
    let mut h = Sha256::new();
    hash_prefix(path, &mut h).await?;
    Ok(hex::encode(h.finalize()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn part_files_sit_beside_the_target() {
        assert_eq!(
            part_path(Path::new("out/mesh.vts"), "mesh.vts"),
            Path::new("out/.mesh.vts.part")
        );
        assert!(safe_name("../x").is_err() && safe_name(".hidden").is_err());
        assert_eq!(safe_name("9x9fibers.bin").unwrap(), "9x9fibers.bin");
    }
}
