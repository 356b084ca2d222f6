//! The fiber-file toolbox: tools that read an existing OpenDiHu fiber file (reference §1) and
//! write a new one or a mesh, the counterparts of the original's helper scripts (reference
//! §1.5–1.7, §2.11–2.13).
//!
//! Every tool streams: it keeps at most a few rows of fibers (`nx` fibers each) in memory,
//! never the file, and writes through [`FiberWriter`], so an output appears only when it is
//! complete (temporary file + rename). Both header variants are read; outputs keep the input's
//! variant where the original's tools do (see [`derived_header`]).
//!
//! * [`refine`] — m fine fibers between key fibers (ref §2.13).
//! * [`transform`] — translate, scale, reverse-x, reverse-y, swap-xy, resample (ref §1.7,
//!   §2.12).
//! * [`examine`] — header, bounding box, validity, quality (ref §3.11b), folded quads,
//!   cross-section pictures (ref §1.7 `examine_bin_fibers.py`).
//! * [`picture`] — small SVG and PNG drawings of quad grids and histograms.
//! * [`sample`] — structured 3D meshes sampled with strides, linear and quadratic, optionally
//!   partitioned exactly as `create_partitioned_meshes_for_settings.py` (ref §1.6).
//! * [`export`] — the fiber grid and sampled meshes as `.vts`/`.vtu`, Gmsh `.msh` 4.1 and
//!   Abaqus `.inp`.
//! * [`bench`] — the streamed refinement's write rate against `dd`, and its peak memory.
//! * [`sizes`] — Table 1.2: fibers and file sizes for any ℓ, m and elements per subdomain
//!   (ref §1.5).
//!
//! Differences from the original's tools (its bugs, fixed):
//! * Invalid fibers (all points (0, 0, 0)) are recognised by one rule everywhere
//!   ([`is_invalid`]: at least two points exactly at the origin, `examine_bin_fibers.py`'s
//!   rule), so a valid fiber through the origin (the centre fiber of `box0.bin`) stays valid;
//!   transforms keep invalid fibers invalid instead of translating or scaling the zeros.
//! * `refine` gives a fine fiber the weight-0 neighbours' validity no say, and interpolates z
//!   like x and y (exactly the level's z when the corners share it).
//! * `resample` refuses a z range outside a fiber instead of extrapolating silently, and
//!   interpolates at the fibers' actual z, not at assumed equidistant indices.
//! * The partitioning helper's sqrt-only header reading is replaced by the header's own nx, ny.

pub mod refine;
pub mod transform;
pub mod examine;
pub mod picture;
pub mod sample;
pub mod export;
pub mod vtk_stream;
pub mod sizes;
pub mod bench;

use myomesh_proto::fibers::{FiberError, FiberHeader, FiberLayout, HEADER_LEN, POINT_LEN};
use std::fs::File;
use std::io::{self, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

/// Why a tool failed.
#[derive(Debug, thiserror::Error)]
pub enum ToolError {
    /// Reading or writing a fiber file failed, or it is malformed.
    #[error(transparent)]
    Fiber(#[from] FiberError),
    /// Reading or writing another file failed.
    #[error("cannot write {path}: {source}")]
    Io { path: PathBuf, source: io::Error },
    /// The request does not fit the file (a z range outside the fibers, too few fibers, …).
    #[error("{0}")]
    Input(String),
}

impl ToolError {
    /// An IO error on `path`.
    pub fn io(path: &Path, source: io::Error) -> ToolError {
        ToolError::Io { path: path.to_path_buf(), source }
    }
}

/// Whether a fiber is invalid by the format's convention: invalid fibers are written as
/// all-zero points. A fiber counts as invalid if at least two of its points are exactly
/// (0, 0, 0) (one, if it has a single point) — `examine_bin_fibers.py`'s rule, which keeps a
/// valid fiber that passes through the origin once valid (reference §1.2).
pub fn is_invalid(points: &[[f64; 3]]) -> bool {
    let zeros = points.iter().filter(|p| **p == [0.0; 3]).count();
    zeros >= 2.min(points.len().max(1))
}

/// The header of a tool's output of `nx × ny` fibers with `n_points` points, derived from the
/// input's as the original's tools do (reference §1.3): a version-2 input, or a non-square
/// output, gets a version-2 header; a square output of an original-variant input keeps the
/// input's parameters at bytes 44–64 with the text `opendihu fibers file` and the new counts.
pub fn derived_header(
    input: &FiberHeader,
    nx: usize,
    ny: usize,
    n_points: usize,
    timestamp: i32,
) -> FiberHeader {
    if input.is_version2() || nx != ny {
        let mut h = FiberHeader::version2(nx, ny, n_points, timestamp);
        if input.is_version2() {
            h.params[5..9].copy_from_slice(&input.params[5..9]);
        }
        return h;
    }
    let mut h = *input;
    let mut text = [b' '; 32];
    text[..20].copy_from_slice(b"opendihu fibers file");
    h.text = text;
    let n = (nx * ny) as i32;
    h.params[1] = n;
    h.params[2] = n_points as i32;
    h.params[8] = n;
    h.params[9] = timestamp;
    h
}

/// Random access to the fibers of a file: any fiber or row by position, through one buffer.
#[derive(Debug)]
pub struct RandomReader {
    file: File,
    path: PathBuf,
    header: FiberHeader,
    layout: FiberLayout,
    bytes: Vec<u8>,
}

impl RandomReader {
    /// Opens a file and checks its header and size.
    pub fn open(path: &Path) -> Result<RandomReader, ToolError> {
        let io_err = |source| FiberError::Io { path: path.display().to_string(), source };
        let mut file = File::open(path).map_err(io_err)?;
        let mut head = [0u8; HEADER_LEN];
        let size = file.metadata().map_err(io_err)?.len();
        if size < HEADER_LEN as u64 {
            return Err(FiberError::HeaderTooShort { actual: size }.into());
        }
        file.read_exact(&mut head).map_err(io_err)?;
        let header = FiberHeader::parse(&head)?;
        let layout = header.layout()?;
        if size != layout.file_len() {
            // The streaming reader words the size errors; reuse it.
            myomesh_proto::fibers::FiberReader::open(path)?;
        }
        Ok(RandomReader { file, path: path.to_path_buf(), header, layout, bytes: Vec::new() })
    }

    /// The file's header.
    pub fn header(&self) -> &FiberHeader {
        &self.header
    }

    /// The file's layout.
    pub fn layout(&self) -> FiberLayout {
        self.layout
    }

    /// Reads `count` consecutive fibers starting at linear index `first` into `out`
    /// (replacing its content; point k of the c-th fiber at `c·n_points + k`).
    pub fn read_fibers(
        &mut self,
        first: usize,
        count: usize,
        out: &mut Vec<[f64; 3]>,
    ) -> Result<(), ToolError> {
        let offset = HEADER_LEN as u64 + first as u64 * self.layout.fiber_len();
        let len = self.layout.fiber_len() as usize * count;
        self.read_at(offset, len, out, || format!("a fiber among {first}..{}", first + count))
    }

    /// Reads points `first..first + count` of fiber `f` (linear index) into `out`.
    pub fn read_points(
        &mut self,
        f: usize,
        first: usize,
        count: usize,
        out: &mut Vec<[f64; 3]>,
    ) -> Result<(), ToolError> {
        let offset =
            HEADER_LEN as u64 + f as u64 * self.layout.fiber_len() + first as u64 * POINT_LEN;
        self.read_at(offset, count * POINT_LEN as usize, out, || format!("fiber {f}"))
    }

    /// Reads `len` bytes at `offset` as points into `out` (replacing its content); a
    /// non-finite coordinate is an input error naming `whose()` points they are.
    fn read_at(
        &mut self,
        offset: u64,
        len: usize,
        out: &mut Vec<[f64; 3]>,
        whose: impl FnOnce() -> String,
    ) -> Result<(), ToolError> {
        self.bytes.resize(len, 0);
        let io_err = |source| FiberError::Io { path: self.path.display().to_string(), source };
        self.file.seek(SeekFrom::Start(offset)).map_err(io_err)?;
        self.file.read_exact(&mut self.bytes).map_err(io_err)?;
        out.clear();
        out.extend(self.bytes.chunks_exact(POINT_LEN as usize).map(decode_point));
        if out.iter().any(|p| !p.iter().all(|c| c.is_finite())) {
            return Err(ToolError::Input(format!(
                "{}: {} has a non-finite coordinate",
                self.path.display(),
                whose()
            )));
        }
        Ok(())
    }

    /// Reads row j (fibers (0, j) … (nx−1, j)) into `out`.
    pub fn read_row(&mut self, j: usize, out: &mut Vec<[f64; 3]>) -> Result<(), ToolError> {
        let nx = self.layout.nx;
        self.read_fibers(j * nx, nx, out)
    }

    /// Reads fiber (i, j) into `out`.
    pub fn read_fiber(
        &mut self,
        i: usize,
        j: usize,
        out: &mut Vec<[f64; 3]>,
    ) -> Result<(), ToolError> {
        let f = self.layout.fiber_index(i, j);
        self.read_fibers(f, 1, out)
    }
}

fn decode_point(bytes: &[u8]) -> [f64; 3] {
    let c = |d: usize| f64::from_le_bytes(bytes[8 * d..8 * d + 8].try_into().expect("8 bytes"));
    [c(0), c(1), c(2)]
}

#[cfg(test)]
pub(crate) mod test_files {
    //! Small fiber files for the toolbox's tests, in a per-test temporary directory.
    use myomesh_proto::fibers::{FiberFile, FiberHeader};
    use std::path::PathBuf;

    /// A temporary directory removed on drop.
    #[derive(Debug)]
    pub struct TempDir(pub PathBuf);

    impl TempDir {
        pub fn new(name: &str) -> TempDir {
            let dir =
                std::env::temp_dir().join(format!("myomesh-toolbox-{name}-{}", std::process::id()));
            let _ = std::fs::remove_dir_all(&dir);
            std::fs::create_dir_all(&dir).unwrap();
            TempDir(dir)
        }
        pub fn path(&self, name: &str) -> PathBuf {
            self.0.join(name)
        }
    }

    impl Drop for TempDir {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    /// A version-2 file of nx × ny fibers with n points: fiber (i, j) point k at
    /// f(i, j, k).
    pub fn write(
        path: &std::path::Path,
        nx: usize,
        ny: usize,
        n: usize,
        f: impl Fn(usize, usize, usize) -> [f64; 3],
    ) -> FiberFile {
        let mut points = Vec::new();
        for j in 0..ny {
            for i in 0..nx {
                points.extend((0..n).map(|k| f(i, j, k)));
            }
        }
        let file = FiberFile::new(FiberHeader::version2(nx, ny, n, 7), points).unwrap();
        file.write(path).unwrap();
        file
    }
}
