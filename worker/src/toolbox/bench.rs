//! `bench-files`: the streamed refinement 33 × 33 → 513 × 513 (m = 15, 1481 points, 8.7 GiB)
//! against the disk's sequential write bandwidth measured in the same run with `dd`
//! (`bs=1M conv=fsync`, the same number of bytes), and the process' peak resident memory
//! (`VmHWM` of `/proc/self/status`). Both outputs are fsynced before their clocks stop and
//! deleted afterwards.

use super::{ToolError, refine};
use myomesh_proto::fibers::{FiberHeader, FiberWriter};
use std::path::Path;
use std::process::Command;
use std::time::Instant;

/// The measured figures.
#[derive(Debug, Clone, PartialEq)]
pub struct FilesBench {
    pub key_fibers: usize,
    pub fine: usize,
    pub points: usize,
    pub fine_fibers: usize,
    pub bytes: u64,
    pub refine_seconds: f64,
    pub dd_seconds: f64,
    /// Peak resident memory of this process (bytes), if `/proc` tells.
    pub peak_rss: Option<u64>,
}

impl FilesBench {
    /// Bytes per second of the refinement.
    pub fn refine_rate(&self) -> f64 {
        self.bytes as f64 / self.refine_seconds.max(1e-9)
    }
    /// Bytes per second of dd.
    pub fn dd_rate(&self) -> f64 {
        self.bytes as f64 / self.dd_seconds.max(1e-9)
    }
}

/// Writes an n × n key file of `points` points (a gently curved box) to `path`.
pub fn key_file(path: &Path, n: usize, points: usize) -> Result<(), ToolError> {
    let mut w = FiberWriter::create(path, FiberHeader::version2(n, n, points, 0))?;
    let mut f = vec![[0.0; 3]; points];
    for j in 0..n {
        for i in 0..n {
            for (k, p) in f.iter_mut().enumerate() {
                let z = 72.0 + 0.1 * k as f64;
                let s = 1.0 + 0.2 * (z / 40.0).sin();
                *p = [s * (i as f64 - n as f64 / 2.0), s * (j as f64 - n as f64 / 2.0), z];
            }
            w.write_fiber(&f)?;
        }
    }
    Ok(w.finish()?)
}

/// Runs the benchmark in `dir` (which needs about twice the output size free... once at a
/// time: dd's file is deleted before the refinement starts).
pub fn run(dir: &Path, n: usize, m: usize, points: usize) -> Result<FilesBench, ToolError> {
    let key = dir.join("bench-key.bin");
    let out = dir.join("bench-fine.bin");
    let dd_file = dir.join("bench-dd.tmp");
    key_file(&key, n, points)?;
    let fine_fibers = (n - 1) * (m + 1) + 1;
    let bytes = myomesh_proto::estimate::fiber_file_bytes(fine_fibers, points);
    let mib = bytes.div_ceil(1 << 20);
    let start = Instant::now();
    let status = Command::new("dd")
        .arg("if=/dev/zero")
        .arg(format!("of={}", dd_file.display()))
        .args(["bs=1M", &format!("count={mib}"), "conv=fsync", "status=none"])
        .status()
        .map_err(|e| ToolError::io(&dd_file, e))?;
    let dd_seconds = start.elapsed().as_secs_f64() * bytes as f64 / (mib << 20) as f64;
    let _ = std::fs::remove_file(&dd_file);
    if !status.success() {
        return Err(ToolError::Input(format!("dd failed ({status}); is there enough space?")));
    }
    let start = Instant::now();
    let result = refine::refine(&key, m, &out, 0);
    let refine_seconds = start.elapsed().as_secs_f64();
    let _ = std::fs::remove_file(&out);
    let _ = std::fs::remove_file(&key);
    let info = result?;
    Ok(FilesBench {
        key_fibers: n,
        fine: m,
        points,
        fine_fibers: info.nx,
        bytes: info.bytes,
        refine_seconds,
        dd_seconds,
        peak_rss: peak_rss(),
    })
}

/// `VmHWM` of `/proc/self/status` in bytes.
pub fn peak_rss() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// The figures as the README quotes them.
pub fn table(b: &FilesBench) -> String {
    format!(
        "refine {k}×{k} → {f}×{f} (m = {m}, {p} points): {:.2} GiB in {:.1} s = {:.0} MB/s; \
         dd (bs=1M, conv=fsync, same bytes): {:.1} s = {:.0} MB/s; refine/dd = {:.0} %; \
         peak RSS {}",
        b.bytes as f64 / (1u64 << 30) as f64,
        b.refine_seconds,
        b.refine_rate() / 1e6,
        b.dd_seconds,
        b.dd_rate() / 1e6,
        100.0 * b.refine_rate() / b.dd_rate(),
        b.peak_rss
            .map_or("unknown".into(), |r| format!("{:.1} MiB", r as f64 / (1u64 << 20) as f64)),
        k = b.key_fibers,
        f = b.fine_fibers,
        m = b.fine,
        p = b.points,
    )
}

#[cfg(test)]
mod tests {
    use super::super::test_files::TempDir;
    use super::*;

    #[test]
    fn a_small_run_measures_both() {
        let dir = TempDir::new("bench-files");
        let b = run(&dir.0, 5, 3, 11).unwrap();
        assert_eq!(b.fine_fibers, 17);
        assert!(b.refine_seconds > 0.0 && b.dd_seconds > 0.0);
        assert!(table(&b).contains("17×17"));
        assert_eq!(std::fs::read_dir(&dir.0).unwrap().count(), 0, "files left behind");
    }
}
