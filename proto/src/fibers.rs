//! OpenDiHu fiber `.bin` files (reference §1): a grid of `nx × ny` fibers, each a polyline of
//! `n_points` points, stored bottom to top.
//!
//! Layout (all little-endian): a 72-byte header — 32 bytes of text, then 10 × i32 — followed by
//! the points as 3 × f64. The point index runs fastest, then the fiber's x index, then its y
//! index:
//!
//! ```text
//! byte offset of point k of fiber (i, j) = 72 + ((j·nx + i)·n_points + k)·24
//! file size                              = 72 + nx·ny·n_points·24
//! ```
//!
//! The i32 at byte 32 is the length of the int block (40; data starts at `32 + 40`), byte 36
//! holds the number of fibers, byte 40 the points per fiber. Two header variants exist:
//! * **version 2** (the text contains `version 2`): `nx` = i32 at 44, `ny` = i32 at 48;
//! * **original** (the parallel fiber estimation's writer): `nx = ny = √(fibers)`, which must
//!   be a perfect square; bytes 44–68 hold that run's parameters.
//!
//! Invalid fibers are stored as all-zero points (see [`FiberFile::is_valid`]).
//!
//! Three ways in and out: [`FiberFile`] holds a whole file in memory and writes it back byte
//! for byte; [`FiberReader`] streams fibers from files too big for memory; [`FiberWriter`]
//! streams fibers to a file that only becomes visible once it is complete.

use std::fs::File;
use std::io::{self, BufReader, Read, Write};
use std::path::{Path, PathBuf};

use crate::atomic::AtomicFile;

/// Bytes of the header: text plus int block.
pub const HEADER_LEN: usize = 72;
/// Bytes of the header's text field.
pub const TEXT_LEN: usize = 32;
/// The value of the int at byte 32: the int block is 10 × 4 bytes.
pub const INT_BLOCK_LEN: i32 = 40;
/// Bytes per point (3 × f64).
pub const POINT_LEN: u64 = 24;
/// The text of version-2 headers (exactly 32 bytes).
pub const VERSION2_TEXT: &[u8; TEXT_LEN] = b"opendihu binary fibers version 2";
/// The text the parallel writer uses when no scenario name is set (space padded to 32).
pub const PARALLEL_DEFAULT_TEXT: &str = "opendihu binary fibers file";

/// The 72-byte header, kept verbatim so that a file is written back byte for byte.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FiberHeader {
    /// The 32-byte text field (space padded, no NUL, in files of the original).
    pub text: [u8; TEXT_LEN],
    /// `params[k]` is the i32 at byte `32 + 4k` (reference §1.1 table).
    pub params: [i32; 10],
}

/// The shape of the data a valid header describes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FiberLayout {
    /// Fibers in x (the faster fiber index).
    pub nx: usize,
    /// Fibers in y.
    pub ny: usize,
    /// Points per fiber.
    pub n_points: usize,
}

impl FiberLayout {
    /// Number of fibers, `nx · ny`.
    pub fn n_fibers(&self) -> usize {
        self.nx * self.ny
    }

    /// The linear (file order) index of fiber (i, j): `j · nx + i`.
    pub fn fiber_index(&self, i: usize, j: usize) -> usize {
        j * self.nx + i
    }

    /// The grid position (i, j) of the fiber with linear index `fiber` (`fiber < n_fibers`).
    pub fn fiber_position(&self, fiber: usize) -> (usize, usize) {
        (fiber % self.nx, fiber / self.nx)
    }

    /// Bytes of one fiber, `n_points · 24`.
    pub fn fiber_len(&self) -> u64 {
        self.n_points as u64 * POINT_LEN
    }

    /// Byte offset of point k of fiber (i, j): `72 + ((j·nx + i)·n_points + k)·24`.
    pub fn point_offset(&self, i: usize, j: usize, k: usize) -> u64 {
        HEADER_LEN as u64 + self.fiber_index(i, j) as u64 * self.fiber_len() + k as u64 * POINT_LEN
    }

    /// The size of the whole file, `72 + nx·ny·n_points·24` (the header validated that it
    /// fits a u64).
    pub fn file_len(&self) -> u64 {
        HEADER_LEN as u64 + self.n_fibers() as u64 * self.fiber_len()
    }
}

impl FiberHeader {
    /// A version-2 header as the Python tools write it: text `opendihu binary fibers version
    /// 2`, ints `(40, nx·ny, n_points, nx, ny, 0, 0, 0, 0, timestamp)`.
    ///
    /// # Panics
    /// If `nx·ny` or `n_points` exceeds `i32::MAX` (no fiber file can describe that).
    pub fn version2(nx: usize, ny: usize, n_points: usize, timestamp: i32) -> FiberHeader {
        let n_fibers = nx.checked_mul(ny).expect("nx·ny overflows");
        FiberHeader {
            text: *VERSION2_TEXT,
            params: [
                INT_BLOCK_LEN,
                int(n_fibers, "nx·ny"),
                int(n_points, "n_points"),
                int(nx, "nx"),
                int(ny, "ny"),
                0,
                0,
                0,
                0,
                timestamp,
            ],
        }
    }

    /// A header as the original parallel writer lays it out (reference §1.1): `text` (its
    /// first 32 bytes, space padded; [`PARALLEL_DEFAULT_TEXT`] if empty), ints `(40, n², n_points,
    /// n_bpx_new, n_bpz_new, m, n_ranks, n_ranks_z, n², timestamp)`, n = `n_fibers_x`. The grid is
    /// square. The text must not contain `version 2`, or readers would take bytes 44/48 for nx/ny
    /// ([`FiberHeader::layout`] then reports the mismatch).
    ///
    /// # Panics
    /// If a count exceeds `i32::MAX`.
    pub fn parallel(
        text: &str,
        n_fibers_x: usize,
        n_points: usize,
        n_bpx_new: usize,
        n_bpz_new: usize,
        m: usize,
        n_ranks: usize,
        n_ranks_z: usize,
        timestamp: i32,
    ) -> FiberHeader {
        let text = if text.is_empty() { PARALLEL_DEFAULT_TEXT } else { text };
        let mut padded = [b' '; TEXT_LEN];
        let bytes = &text.as_bytes()[..text.len().min(TEXT_LEN)];
        padded[..bytes.len()].copy_from_slice(bytes);
        let n_fibers = int(n_fibers_x.checked_mul(n_fibers_x).expect("n² overflows"), "n²");
        FiberHeader {
            text: padded,
            params: [
                INT_BLOCK_LEN,
                n_fibers,
                int(n_points, "n_points"),
                int(n_bpx_new, "n_bpx_new"),
                int(n_bpz_new, "n_bpz_new"),
                int(m, "m"),
                int(n_ranks, "n_ranks"),
                int(n_ranks_z, "n_ranks_z"),
                n_fibers,
                timestamp,
            ],
        }
    }

    /// Whether the text contains `version 2` (nx, ny then come from bytes 44 and 48).
    pub fn is_version2(&self) -> bool {
        self.text.windows(9).any(|w| w == b"version 2")
    }

    /// Fibers in x. For a header that [`FiberHeader::layout`] rejects this is only a best
    /// guess (negative values read as 0, the original variant rounds √fibers as the original
    /// does).
    pub fn nx(&self) -> usize {
        if self.is_version2() { count(self.params[3]) } else { self.square_side() }
    }

    /// Fibers in y (see [`FiberHeader::nx`]).
    pub fn ny(&self) -> usize {
        if self.is_version2() { count(self.params[4]) } else { self.square_side() }
    }

    /// Points per fiber (int at byte 40).
    pub fn n_points(&self) -> usize {
        count(self.params[2])
    }

    /// Number of fibers (int at byte 36).
    pub fn n_fibers(&self) -> usize {
        count(self.params[1])
    }

    /// Creation time, Unix seconds truncated to i32 (int at byte 68).
    pub fn timestamp(&self) -> i32 {
        self.params[9]
    }

    /// The text field as a string, trailing spaces and NULs removed.
    pub fn text_lossy(&self) -> String {
        String::from_utf8_lossy(&self.text).trim_end_matches([' ', '\0']).to_string()
    }

    /// The header's 72 bytes.
    pub fn to_bytes(&self) -> [u8; HEADER_LEN] {
        let mut bytes = [0u8; HEADER_LEN];
        bytes[..TEXT_LEN].copy_from_slice(&self.text);
        for (chunk, value) in bytes[TEXT_LEN..].chunks_exact_mut(4).zip(self.params) {
            chunk.copy_from_slice(&value.to_le_bytes());
        }
        bytes
    }

    /// Parses and validates the header at the start of `bytes` (which may hold more, e.g. the
    /// whole file).
    pub fn parse(bytes: &[u8]) -> Result<FiberHeader, FiberError> {
        let Some(head) = bytes.get(..HEADER_LEN) else {
            return Err(FiberError::HeaderTooShort { actual: bytes.len() as u64 });
        };
        let mut header = FiberHeader { text: [0; TEXT_LEN], params: [0; 10] };
        header.text.copy_from_slice(&head[..TEXT_LEN]);
        for (value, chunk) in header.params.iter_mut().zip(head[TEXT_LEN..].chunks_exact(4)) {
            *value = i32::from_le_bytes(chunk.try_into().expect("4 bytes"));
        }
        header.layout()?;
        Ok(header)
    }

    /// The data layout the header describes, after checking it: int block length 40, no
    /// negative counts, a square fiber count (original variant) or `nx·ny` = fibers (version
    /// 2), and a file size that fits a u64.
    pub fn layout(&self) -> Result<FiberLayout, FiberError> {
        if self.params[0] != INT_BLOCK_LEN {
            return Err(FiberError::BadHeaderLength { found: self.params[0] });
        }
        let n_fibers = non_negative(self.params[1], "the number of fibers", 36)?;
        let n_points = non_negative(self.params[2], "the number of points per fiber", 40)?;
        let (nx, ny) = if self.is_version2() {
            let nx = non_negative(self.params[3], "nx", 44)?;
            let ny = non_negative(self.params[4], "ny", 48)?;
            if nx.checked_mul(ny) != Some(n_fibers) {
                return Err(FiberError::FiberCountMismatch { nx, ny, n_fibers });
            }
            (nx, ny)
        } else {
            let side = self.square_side();
            if side * side != n_fibers {
                return Err(FiberError::NotSquare { n_fibers });
            }
            (side, side)
        };
        let layout = FiberLayout { nx, ny, n_points };
        (n_fibers as u64)
            .checked_mul(layout.fiber_len())
            .and_then(|data| data.checked_add(HEADER_LEN as u64))
            .ok_or(FiberError::TooLarge { n_fibers, n_points })?;
        Ok(layout)
    }

    /// `round(√fibers)`, as the original computes nx = ny.
    fn square_side(&self) -> usize {
        (self.n_fibers() as f64).sqrt().round() as usize
    }
}

/// Why a fiber file cannot be read or written. Byte offsets count from the start of the file;
/// fiber indices are linear (`j·nx + i`) with (i, j) given where it helps.
#[derive(Debug, thiserror::Error)]
pub enum FiberError {
    /// Reading or writing the file failed.
    #[error("cannot access fiber file {path}: {source}")]
    Io { path: String, source: io::Error },
    /// Fewer bytes than a header.
    #[error(
        "the fiber file has {actual} bytes, fewer than the {HEADER_LEN}-byte header; it is \
         truncated or not a fiber file"
    )]
    HeaderTooShort { actual: u64 },
    /// The int at byte 32 is not 40.
    #[error(
        "byte 32: the header's int block length is {found}, expected {INT_BLOCK_LEN} (10 ints); \
         this is not an OpenDiHu fiber file, or a variant myomesh does not read"
    )]
    BadHeaderLength { found: i32 },
    /// A count in the header is negative.
    #[error("byte {offset}: {what} is {value}, which is negative; the header is corrupt")]
    NegativeCount { what: &'static str, offset: u64, value: i32 },
    /// Original variant: the fiber count is not a perfect square.
    #[error(
        "byte 36: the header says {n_fibers} fibers, which is not a square number, but a header \
         without 'version 2' in its text describes an n × n grid of fibers; the header is \
         corrupt (or should be a version 2 header with nx and ny at bytes 44 and 48)"
    )]
    NotSquare { n_fibers: usize },
    /// Version 2: `nx·ny` differs from the fiber count.
    #[error(
        "bytes 36-51: the version 2 header says {n_fibers} fibers but nx = {nx}, ny = {ny} \
         (nx·ny = {}); the header is corrupt",
        *nx as u64 * *ny as u64
    )]
    FiberCountMismatch { nx: usize, ny: usize, n_fibers: usize },
    /// The header describes more data than a file can hold.
    #[error("the header describes {n_fibers} fibers × {n_points} points, too large for a file")]
    TooLarge { n_fibers: usize, n_points: usize },
    /// The file is shorter than its header says.
    #[error(
        "the fiber file is truncated: its header describes {expected} bytes, but it has \
         {actual}; the first incomplete fiber ({fiber}, i = {i}, j = {j}) starts at byte \
         {offset}. Write the file again"
    )]
    Truncated { expected: u64, actual: u64, fiber: usize, i: usize, j: usize, offset: u64 },
    /// The file is longer than its header says.
    #[error(
        "the fiber file has {actual} bytes, but its header describes {expected}: {} unexplained \
         bytes after byte {expected}; the header or the file is corrupt",
        actual - expected
    )]
    TrailingData { expected: u64, actual: u64 },
    /// A NaN or infinite coordinate.
    #[error(
        "fiber {fiber} (i = {i}, j = {j}), point {point} (byte {offset}) has a non-finite \
         coordinate (NaN or infinity)"
    )]
    NonFinite { fiber: usize, i: usize, j: usize, point: usize, offset: u64 },
    /// [`FiberFile::new`]: the number of points does not match the header.
    #[error("the header describes {expected} points in all, but {found} were given")]
    PointCountMismatch { expected: usize, found: usize },
    /// [`FiberWriter::write_fiber`]: a fiber with the wrong number of points.
    #[error("fiber {fiber} has {found} points, but the header says {expected} per fiber")]
    WrongPointCount { fiber: usize, expected: usize, found: usize },
    /// [`FiberWriter::write_fiber`]: more fibers than the header announces.
    #[error("the header announces {expected} fibers, and all of them were written already")]
    TooManyFibers { expected: usize },
    /// [`FiberWriter::finish`]: fewer fibers than the header announces.
    #[error(
        "the header announces {expected} fibers, but only {written} were written; the file \
         was not created"
    )]
    MissingFibers { expected: usize, written: usize },
    /// [`FiberWriter`]: an earlier write failed, so the file cannot be completed.
    #[error("an earlier write to {path} failed; the file was not created")]
    WriterFailed { path: String },
}

impl FiberError {
    /// A stable snake_case code for the kind of error (for APIs and logs).
    pub fn code(&self) -> &'static str {
        match self {
            FiberError::Io { .. } => "fibers_io",
            FiberError::HeaderTooShort { .. } => "fibers_header_too_short",
            FiberError::BadHeaderLength { .. } => "fibers_bad_header_length",
            FiberError::NegativeCount { .. } => "fibers_negative_count",
            FiberError::NotSquare { .. } => "fibers_not_square",
            FiberError::FiberCountMismatch { .. } => "fibers_count_mismatch",
            FiberError::TooLarge { .. } => "fibers_too_large",
            FiberError::Truncated { .. } => "fibers_truncated",
            FiberError::TrailingData { .. } => "fibers_trailing_data",
            FiberError::NonFinite { .. } => "fibers_non_finite",
            FiberError::PointCountMismatch { .. } => "fibers_point_count_mismatch",
            FiberError::WrongPointCount { .. } => "fibers_wrong_point_count",
            FiberError::TooManyFibers { .. } => "fibers_too_many_fibers",
            FiberError::MissingFibers { .. } => "fibers_missing_fibers",
            FiberError::WriterFailed { .. } => "fibers_writer_failed",
        }
    }
}

/// A whole fiber file in memory.
///
/// `header` is kept verbatim; the accessors take nx, ny and n_points from it, so changing its
/// counts after construction is a bug (only the text and the parameters at bytes 44–68 may be
/// changed freely, e.g. the timestamp).
#[derive(Debug, Clone, PartialEq)]
pub struct FiberFile {
    pub header: FiberHeader,
    points: Vec<[f64; 3]>,
}

impl FiberFile {
    /// A file from a header and all its points in file order (fiber after fiber, bottom to
    /// top), checking the count and that every coordinate is finite.
    pub fn new(header: FiberHeader, points: Vec<[f64; 3]>) -> Result<FiberFile, FiberError> {
        let layout = header.layout()?;
        let expected = layout.n_fibers() * layout.n_points;
        if points.len() != expected {
            return Err(FiberError::PointCountMismatch { expected, found: points.len() });
        }
        if let Some(at) = points.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
            return Err(non_finite(&layout, at));
        }
        Ok(FiberFile { header, points })
    }

    /// Reads a whole file (use [`FiberReader`] for files that don't fit in memory).
    pub fn read(path: &Path) -> Result<FiberFile, FiberError> {
        let bytes = std::fs::read(path).map_err(|source| io_error(path, source))?;
        FiberFile::from_bytes(&bytes)
    }

    /// Parses a whole file from its bytes.
    pub fn from_bytes(bytes: &[u8]) -> Result<FiberFile, FiberError> {
        let header = FiberHeader::parse(bytes)?;
        let layout = header.layout()?;
        check_size(&layout, bytes.len() as u64)?;
        let points =
            bytes[HEADER_LEN..].chunks_exact(POINT_LEN as usize).map(decode_point).collect();
        FiberFile::new(header, points)
    }

    /// Fibers in x.
    pub fn nx(&self) -> usize {
        self.header.nx()
    }

    /// Fibers in y.
    pub fn ny(&self) -> usize {
        self.header.ny()
    }

    /// Points per fiber.
    pub fn n_points(&self) -> usize {
        self.header.n_points()
    }

    /// Number of fibers.
    pub fn n_fibers(&self) -> usize {
        self.header.n_fibers()
    }

    /// All points in file order.
    pub fn points(&self) -> &[[f64; 3]] {
        &self.points
    }

    /// The points of fiber (i, j), bottom to top.
    ///
    /// # Panics
    /// If `i ≥ nx` or `j ≥ ny`.
    pub fn fiber(&self, i: usize, j: usize) -> &[[f64; 3]] {
        assert!(i < self.nx() && j < self.ny(), "fiber ({i}, {j}) outside the fiber grid");
        let n = self.n_points();
        let start = (j * self.nx() + i) * n;
        &self.points[start..start + n]
    }

    /// Point k of fiber (i, j).
    ///
    /// # Panics
    /// If an index is out of range.
    pub fn point(&self, i: usize, j: usize, k: usize) -> [f64; 3] {
        self.fiber(i, j)[k]
    }

    /// All fibers in file order with their grid positions (i, j).
    pub fn fibers(&self) -> impl Iterator<Item = ((usize, usize), &[[f64; 3]])> + '_ {
        let (nx, n) = (self.nx(), self.n_points());
        (0..self.n_fibers()).map(move |f| ((f % nx, f / nx), &self.points[f * n..(f + 1) * n]))
    }

    /// Whether fiber (i, j) is valid by the original's convention: invalid fibers are written
    /// as zeros, and a fiber counts as invalid if *any* of its points is exactly (0, 0, 0)
    /// (C++ `fixInvalidFibersInFile`, `bin_to_vtk.py`; reference §1.2).
    ///
    /// The convention is ambiguous: a valid fiber that passes exactly through the origin is
    /// misclassified — e.g. the centre fiber of `box0.bin`. Other tools of the original differ
    /// (`examine_bin_fibers.py` needs two zero points). Use this only to interpret files of
    /// the original; myomesh's own files should not rely on it.
    ///
    /// # Panics
    /// If `i ≥ nx` or `j ≥ ny`.
    pub fn is_valid(&self, i: usize, j: usize) -> bool {
        // `==` on f64: -0.0 counts as zero too, as in the original's comparisons.
        !self.fiber(i, j).contains(&[0.0; 3])
    }

    /// The file's bytes: the header verbatim and the points as f64 LE, so a file that was read
    /// is reproduced byte for byte.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut bytes = Vec::with_capacity(HEADER_LEN + self.points.len() * POINT_LEN as usize);
        bytes.extend_from_slice(&self.header.to_bytes());
        for point in &self.points {
            bytes.extend_from_slice(&encode_point(point));
        }
        bytes
    }

    /// Writes the file atomically (checking first that the header still matches the points).
    pub fn write(&self, path: &Path) -> Result<(), FiberError> {
        let mut writer = FiberWriter::create(path, self.header)?;
        for (_, fiber) in self.fibers() {
            writer.write_fiber(fiber)?;
        }
        writer.finish()
    }
}

/// Reads a fiber file one fiber at a time through a buffer, so memory use does not grow with
/// the file (which can be GiBs). The file size is checked against the header on opening.
///
/// As an iterator it yields every fiber in file order and stops after the first error.
#[derive(Debug)]
pub struct FiberReader {
    reader: BufReader<File>,
    path: PathBuf,
    header: FiberHeader,
    layout: FiberLayout,
    next: usize,
    buffer: Vec<u8>,
}

/// One fiber read by [`FiberReader`].
#[derive(Debug, Clone, PartialEq)]
pub struct Fiber {
    /// Position in x.
    pub i: usize,
    /// Position in y.
    pub j: usize,
    /// Points, bottom to top.
    pub points: Vec<[f64; 3]>,
}

impl FiberReader {
    /// Opens a file, reads and validates its header and checks the file size against it.
    pub fn open(path: &Path) -> Result<FiberReader, FiberError> {
        let file = File::open(path).map_err(|source| io_error(path, source))?;
        let size = file.metadata().map_err(|source| io_error(path, source))?.len();
        let mut reader = BufReader::with_capacity(1 << 20, file);
        let mut head = [0u8; HEADER_LEN];
        if size < HEADER_LEN as u64 {
            return Err(FiberError::HeaderTooShort { actual: size });
        }
        reader.read_exact(&mut head).map_err(|source| io_error(path, source))?;
        let header = FiberHeader::parse(&head)?;
        let layout = header.layout()?;
        check_size(&layout, size)?;
        let buffer = vec![0; layout.fiber_len() as usize];
        Ok(FiberReader { reader, path: path.to_path_buf(), header, layout, next: 0, buffer })
    }

    /// The file's header.
    pub fn header(&self) -> &FiberHeader {
        &self.header
    }

    /// The file's layout.
    pub fn layout(&self) -> FiberLayout {
        self.layout
    }

    /// Reads the next fiber into `points` (replacing its content) and returns its (i, j), or
    /// `None` after the last fiber. Reuses `points`' allocation.
    pub fn read_fiber_into(
        &mut self,
        points: &mut Vec<[f64; 3]>,
    ) -> Result<Option<(usize, usize)>, FiberError> {
        if self.next >= self.layout.n_fibers() {
            return Ok(None);
        }
        let fiber = self.next;
        // Stop the iteration on any error below.
        self.next = self.layout.n_fibers();
        self.reader.read_exact(&mut self.buffer).map_err(|source| io_error(&self.path, source))?;
        points.clear();
        points.extend(self.buffer.chunks_exact(POINT_LEN as usize).map(decode_point));
        if let Some(k) = points.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
            return Err(non_finite(&self.layout, fiber * self.layout.n_points + k));
        }
        self.next = fiber + 1;
        Ok(Some(self.layout.fiber_position(fiber)))
    }
}

impl Iterator for FiberReader {
    type Item = Result<Fiber, FiberError>;

    fn next(&mut self) -> Option<Self::Item> {
        let mut points = Vec::with_capacity(self.layout.n_points);
        match self.read_fiber_into(&mut points) {
            Ok(Some((i, j))) => Some(Ok(Fiber { i, j, points })),
            Ok(None) => None,
            Err(error) => Some(Err(error)),
        }
    }
}

/// Writes a fiber file fiber by fiber in file order (i fastest, then j). The header is
/// written on creation; [`FiberWriter::finish`] checks that every fiber was written and only
/// then makes the file visible (atomic rename). Dropping an unfinished writer leaves no file.
#[derive(Debug)]
pub struct FiberWriter {
    file: AtomicFile,
    path: PathBuf,
    layout: FiberLayout,
    written: usize,
    failed: bool,
    buffer: Vec<u8>,
}

impl FiberWriter {
    /// Validates the header and starts writing `path` (its directory must exist).
    pub fn create(path: &Path, header: FiberHeader) -> Result<FiberWriter, FiberError> {
        let layout = header.layout()?;
        let mut file = AtomicFile::create(path).map_err(|source| io_error(path, source))?;
        file.writer().write_all(&header.to_bytes()).map_err(|source| io_error(path, source))?;
        let buffer = Vec::with_capacity(layout.fiber_len() as usize);
        Ok(FiberWriter {
            file,
            path: path.to_path_buf(),
            layout,
            written: 0,
            failed: false,
            buffer,
        })
    }

    /// The layout being written.
    pub fn layout(&self) -> FiberLayout {
        self.layout
    }

    /// How many fibers were written so far; the next one is at
    /// `layout().fiber_position(fibers_written())`.
    pub fn fibers_written(&self) -> usize {
        self.written
    }

    /// Appends the next fiber in file order. A fiber with the wrong number of points, one too
    /// many, or a non-finite coordinate is refused and nothing is written.
    pub fn write_fiber(&mut self, points: &[[f64; 3]]) -> Result<(), FiberError> {
        if self.failed {
            return Err(FiberError::WriterFailed { path: self.path.display().to_string() });
        }
        let fiber = self.written;
        if fiber >= self.layout.n_fibers() {
            return Err(FiberError::TooManyFibers { expected: self.layout.n_fibers() });
        }
        if points.len() != self.layout.n_points {
            let expected = self.layout.n_points;
            return Err(FiberError::WrongPointCount { fiber, expected, found: points.len() });
        }
        if let Some(k) = points.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
            return Err(non_finite(&self.layout, fiber * self.layout.n_points + k));
        }
        self.buffer.clear();
        for point in points {
            self.buffer.extend_from_slice(&encode_point(point));
        }
        if let Err(source) = self.file.writer().write_all(&self.buffer) {
            self.failed = true;
            return Err(io_error(&self.path, source));
        }
        self.written += 1;
        Ok(())
    }

    /// Appends an invalid fiber: all points (0, 0, 0), the original's convention.
    pub fn write_invalid_fiber(&mut self) -> Result<(), FiberError> {
        let zeros = vec![[0.0; 3]; self.layout.n_points];
        self.write_fiber(&zeros)
    }

    /// Checks that every fiber was written, then flushes, fsyncs and makes the file visible.
    pub fn finish(self) -> Result<(), FiberError> {
        if self.failed {
            return Err(FiberError::WriterFailed { path: self.path.display().to_string() });
        }
        let expected = self.layout.n_fibers();
        if self.written != expected {
            return Err(FiberError::MissingFibers { expected, written: self.written });
        }
        let path = self.path;
        self.file.commit().map_err(|source| io_error(&path, source))
    }
}

fn check_size(layout: &FiberLayout, actual: u64) -> Result<(), FiberError> {
    let expected = layout.file_len();
    if actual > expected {
        return Err(FiberError::TrailingData { expected, actual });
    }
    if actual < expected {
        // n_points > 0 here: without points the file is exactly the header.
        let fiber = ((actual - HEADER_LEN as u64) / layout.fiber_len()) as usize;
        let (i, j) = layout.fiber_position(fiber);
        let offset = HEADER_LEN as u64 + fiber as u64 * layout.fiber_len();
        return Err(FiberError::Truncated { expected, actual, fiber, i, j, offset });
    }
    Ok(())
}

/// The error for the non-finite point with linear index `at` (over the whole file).
fn non_finite(layout: &FiberLayout, at: usize) -> FiberError {
    let (fiber, point) = (at / layout.n_points, at % layout.n_points);
    let (i, j) = layout.fiber_position(fiber);
    let offset = layout.point_offset(i, j, point);
    FiberError::NonFinite { fiber, i, j, point, offset }
}

fn decode_point(bytes: &[u8]) -> [f64; 3] {
    let coordinate = |d: usize| {
        f64::from_le_bytes(bytes[8 * d..8 * d + 8].try_into().expect("8 bytes of a coordinate"))
    };
    [coordinate(0), coordinate(1), coordinate(2)]
}

fn encode_point(point: &[f64; 3]) -> [u8; POINT_LEN as usize] {
    let mut bytes = [0u8; POINT_LEN as usize];
    for (chunk, value) in bytes.chunks_exact_mut(8).zip(point) {
        chunk.copy_from_slice(&value.to_le_bytes());
    }
    bytes
}

fn io_error(path: &Path, source: io::Error) -> FiberError {
    FiberError::Io { path: path.display().to_string(), source }
}

fn non_negative(value: i32, what: &'static str, offset: u64) -> Result<usize, FiberError> {
    usize::try_from(value).map_err(|_| FiberError::NegativeCount { what, offset, value })
}

/// A count read from the header; negative values (rejected by `layout`) read as 0.
fn count(value: i32) -> usize {
    usize::try_from(value).unwrap_or(0)
}

/// A count written to the header.
fn int(value: usize, what: &str) -> i32 {
    i32::try_from(value).unwrap_or_else(|_| panic!("{what} = {value} does not fit the i32 header"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::{TempDir, data_file};

    /// A small non-square version-2 file whose point (i, j, k) is (i, 10 j, 0.5 k).
    fn grid_file(nx: usize, ny: usize, n_points: usize) -> FiberFile {
        let header = FiberHeader::version2(nx, ny, n_points, 1_700_000_000);
        let mut points = Vec::new();
        for j in 0..ny {
            for i in 0..nx {
                points.extend((0..n_points).map(|k| [i as f64, 10.0 * j as f64, 0.5 * k as f64]));
            }
        }
        FiberFile::new(header, points).unwrap()
    }

    fn write_through_writer(file: &FiberFile, path: &Path) {
        let mut writer = FiberWriter::create(path, file.header).unwrap();
        for (_, fiber) in file.fibers() {
            writer.write_fiber(fiber).unwrap();
        }
        writer.finish().unwrap();
    }

    #[test]
    fn reads_box0() {
        let file = FiberFile::read(&data_file("box0.bin")).unwrap();
        assert_eq!(&file.header.text, b"opendihu binary fibers version 2");
        assert_eq!(file.header.params, [40, 9, 5, 3, 3, 0, 1, 1, 1, 1605019232]);
        assert!(file.header.is_version2());
        assert_eq!((file.nx(), file.ny(), file.n_points(), file.n_fibers()), (3, 3, 5, 9));
        assert_eq!(file.header.timestamp(), 1605019232);
        let first: Vec<[f64; 3]> = [-2.0, 0.0, 2.0, 4.0, 6.0].map(|z| [-1.0, -1.0, z]).to_vec();
        assert_eq!(file.fiber(0, 0), first);
        assert_eq!(file.point(1, 0, 0), [0.0, -1.0, -2.0]);
        // The centre fiber passes through the origin: the original's convention calls it
        // invalid (the ambiguity documented on is_valid).
        assert!(file.is_valid(0, 0));
        assert!(!file.is_valid(1, 1));
    }

    #[test]
    fn reads_box1() {
        let file = FiberFile::read(&data_file("box1.bin")).unwrap();
        assert_eq!(file.header.params, [40, 25, 13, 5, 5, 0, 1, 1, 1, 1605019200]);
        assert_eq!((file.nx(), file.ny(), file.n_points()), (5, 5, 13));
        assert_eq!(file.point(0, 0, 0), [-2.0, -2.0, -6.0]);
        assert_eq!(file.point(0, 0, 1), [-2.0, -2.0, -5.4]);
    }

    #[test]
    fn real_files_round_trip_byte_for_byte() {
        let dir = TempDir::new("fibers-real");
        for name in ["box0.bin", "box1.bin"] {
            let bytes = std::fs::read(data_file(name)).unwrap();
            let file = FiberFile::from_bytes(&bytes).unwrap();
            assert!(file.to_bytes() == bytes, "{name}: FiberFile::to_bytes differs");
            let path = dir.path().join(name);
            write_through_writer(&file, &path);
            assert!(std::fs::read(&path).unwrap() == bytes, "{name}: FiberWriter output differs");
            let copy = dir.path().join(format!("copy-{name}"));
            file.write(&copy).unwrap();
            assert!(std::fs::read(&copy).unwrap() == bytes, "{name}: FiberFile::write differs");
        }
        assert_eq!(dir.entries(), ["box0.bin", "box1.bin", "copy-box0.bin", "copy-box1.bin"]);
    }

    #[test]
    fn streaming_reader_matches_the_in_memory_reader() {
        let path = data_file("box1.bin");
        let file = FiberFile::read(&path).unwrap();
        let reader = FiberReader::open(&path).unwrap();
        assert_eq!(*reader.header(), file.header);
        assert_eq!(reader.layout(), FiberLayout { nx: 5, ny: 5, n_points: 13 });
        let fibers: Vec<Fiber> = reader.collect::<Result<_, _>>().unwrap();
        assert_eq!(fibers.len(), 25);
        for ((position, expected), fiber) in file.fibers().zip(&fibers) {
            assert_eq!(position, (fiber.i, fiber.j));
            assert_eq!(fiber.points, expected);
        }
    }

    #[test]
    fn original_header_variant_round_trips() {
        let header =
            FiberHeader::parallel("l0_m0_n4_lD2ssplines_i", 3, 4, 9, 9, 0, 1, 1, 1_600_000_000);
        assert_eq!(&header.text, b"l0_m0_n4_lD2ssplines_i          ");
        assert_eq!(header.params, [40, 9, 4, 9, 9, 0, 1, 1, 9, 1_600_000_000]);
        assert!(!header.is_version2());
        assert_eq!((header.nx(), header.ny(), header.n_points()), (3, 3, 4));
        let default = FiberHeader::parallel("", 2, 2, 3, 3, 0, 1, 1, 0);
        assert_eq!(&default.text, b"opendihu binary fibers file     ");
        let long = FiberHeader::parallel(&"x".repeat(40), 2, 2, 3, 3, 0, 1, 1, 0);
        assert_eq!(long.text, [b'x'; 32]);

        let points: Vec<[f64; 3]> = (0..36).map(|n| [n as f64, -0.0, 1.0 / 3.0]).collect();
        let file = FiberFile::new(header, points).unwrap();
        let bytes = file.to_bytes();
        assert_eq!(bytes.len(), 72 + 9 * 4 * 24);
        assert_eq!(FiberHeader::parse(&bytes).unwrap(), header);
        let back = FiberFile::from_bytes(&bytes).unwrap();
        assert_eq!(back.to_bytes(), bytes);
        assert_eq!(back.point(2, 1, 3), [(5 * 4 + 3) as f64, 0.0, 1.0 / 3.0]);
        assert!(back.point(0, 0, 0)[1].is_sign_negative());
    }

    #[test]
    fn layout_offsets_follow_the_reference_formula() {
        let layout = FiberHeader::version2(4, 2, 7, 0).layout().unwrap();
        assert_eq!(layout.point_offset(3, 1, 5), 72 + ((4 + 3) * 7 + 5) * 24);
        assert_eq!(layout.file_len(), 72 + 8 * 7 * 24);
        assert_eq!(layout.fiber_position(layout.fiber_index(3, 1)), (3, 1));
        let file = grid_file(4, 2, 7);
        let bytes = file.to_bytes();
        let at = layout.point_offset(3, 1, 5) as usize;
        assert_eq!(f64::from_le_bytes(bytes[at + 8..at + 16].try_into().unwrap()), 10.0);
    }

    #[test]
    fn header_errors() {
        let good = FiberHeader::version2(2, 3, 4, 0);
        assert!(matches!(
            FiberHeader::parse(&good.to_bytes()[..71]),
            Err(FiberError::HeaderTooShort { actual: 71 })
        ));
        let mut bad = good;
        bad.params[0] = 44;
        assert!(matches!(bad.layout(), Err(FiberError::BadHeaderLength { found: 44 })));
        let mut bad = good;
        bad.params[4] = 4;
        let error = bad.layout().unwrap_err();
        assert!(matches!(error, FiberError::FiberCountMismatch { nx: 2, ny: 4, n_fibers: 6 }));
        assert!(error.to_string().contains("nx·ny = 8"), "{error}");
        let mut bad = good;
        bad.params[2] = -1;
        assert!(matches!(bad.layout(), Err(FiberError::NegativeCount { offset: 40, .. })));
        let not_square = FiberHeader::parallel("run", 3, 4, 9, 9, 0, 1, 1, 0);
        let mut bad = not_square;
        bad.params[1] = 10;
        let error = FiberHeader::parse(&bad.to_bytes()).unwrap_err();
        assert!(matches!(error, FiberError::NotSquare { n_fibers: 10 }), "{error}");
        let mut huge = good;
        huge.params[1..5].copy_from_slice(&[i32::MAX, i32::MAX, i32::MAX, 1]);
        assert!(matches!(huge.layout(), Err(FiberError::TooLarge { .. })));
    }

    #[test]
    fn truncated_and_oversized_files_are_rejected() {
        let bytes = grid_file(3, 2, 5).to_bytes();
        let cut = 72 + 4 * 5 * 24 + 30;
        let error = FiberFile::from_bytes(&bytes[..cut]).unwrap_err();
        match &error {
            FiberError::Truncated { expected, actual, fiber, i, j, offset } => {
                assert_eq!((*expected, *actual), (bytes.len() as u64, cut as u64));
                assert_eq!((*fiber, *i, *j, *offset), (4, 1, 1, 72 + 4 * 5 * 24));
            }
            other => panic!("expected Truncated, got {other:?}"),
        }
        assert!(error.to_string().contains(&format!("{} bytes", bytes.len())), "{error}");

        let dir = TempDir::new("fibers-truncated");
        let path = dir.path().join("cut.bin");
        std::fs::write(&path, &bytes[..cut]).unwrap();
        assert!(matches!(FiberReader::open(&path), Err(FiberError::Truncated { .. })));
        assert!(matches!(FiberFile::read(&path), Err(FiberError::Truncated { .. })));

        let mut long = bytes.clone();
        long.push(0);
        assert!(matches!(FiberFile::from_bytes(&long), Err(FiberError::TrailingData { .. })));
    }

    #[test]
    fn non_finite_coordinates_are_rejected() {
        let file = grid_file(2, 2, 3);
        let layout = file.header.layout().unwrap();
        let mut bytes = file.to_bytes();
        let at = layout.point_offset(1, 1, 2) as usize + 16;
        bytes[at..at + 8].copy_from_slice(&f64::NAN.to_le_bytes());
        let error = FiberFile::from_bytes(&bytes).unwrap_err();
        match error {
            FiberError::NonFinite { fiber: 3, i: 1, j: 1, point: 2, offset } => {
                assert_eq!(offset, layout.point_offset(1, 1, 2));
            }
            other => panic!("expected NonFinite, got {other:?}"),
        }
        let dir = TempDir::new("fibers-nan");
        let path = dir.path().join("nan.bin");
        std::fs::write(&path, &bytes).unwrap();
        let results: Vec<_> = FiberReader::open(&path).unwrap().collect();
        assert_eq!(results.len(), 4, "the reader stops after the error");
        assert!(matches!(results[3], Err(FiberError::NonFinite { fiber: 3, .. })));

        let mut writer = FiberWriter::create(&dir.path().join("w.bin"), file.header).unwrap();
        let error = writer.write_fiber(&[[0.0; 3], [f64::INFINITY, 0.0, 0.0], [0.0; 3]]);
        assert!(matches!(error, Err(FiberError::NonFinite { fiber: 0, point: 1, .. })));
    }

    #[test]
    fn streaming_writer_refuses_wrong_counts_and_leaves_no_file_unfinished() {
        let dir = TempDir::new("fibers-writer");
        let path = dir.path().join("fibers.bin");
        let header = FiberHeader::version2(2, 1, 3, 0);
        let mut writer = FiberWriter::create(&path, header).unwrap();
        let fiber = [[1.0, 2.0, 3.0]; 3];
        let error = writer.write_fiber(&fiber[..2]).unwrap_err();
        assert!(matches!(error, FiberError::WrongPointCount { fiber: 0, expected: 3, found: 2 }));
        writer.write_fiber(&fiber).unwrap();
        assert!(!path.exists(), "an unfinished file must not be visible");
        let error = writer.finish().unwrap_err();
        assert!(matches!(error, FiberError::MissingFibers { expected: 2, written: 1 }));
        assert!(dir.entries().is_empty(), "{:?}", dir.entries());

        let mut writer = FiberWriter::create(&path, header).unwrap();
        writer.write_fiber(&fiber).unwrap();
        drop(writer);
        assert!(dir.entries().is_empty(), "{:?}", dir.entries());

        let mut writer = FiberWriter::create(&path, header).unwrap();
        writer.write_fiber(&fiber).unwrap();
        writer.write_invalid_fiber().unwrap();
        assert_eq!(writer.fibers_written(), 2);
        let error = writer.write_fiber(&fiber).unwrap_err();
        assert!(matches!(error, FiberError::TooManyFibers { expected: 2 }));
        writer.finish().unwrap();
        assert_eq!(dir.entries(), ["fibers.bin"]);
        let file = FiberFile::read(&path).unwrap();
        assert!(file.is_valid(0, 0) && !file.is_valid(1, 0));
    }

    #[test]
    fn writer_refuses_an_invalid_header_before_creating_anything() {
        let dir = TempDir::new("fibers-bad-header");
        let mut header = FiberHeader::version2(2, 2, 3, 0);
        header.params[1] = 5;
        let error = FiberWriter::create(&dir.path().join("x.bin"), header).unwrap_err();
        assert!(matches!(error, FiberError::FiberCountMismatch { .. }));
        assert!(dir.entries().is_empty());
    }

    #[test]
    fn new_checks_the_point_count() {
        let header = FiberHeader::version2(2, 2, 3, 0);
        let error = FiberFile::new(header, vec![[0.0; 3]; 11]).unwrap_err();
        assert!(matches!(error, FiberError::PointCountMismatch { expected: 12, found: 11 }));
    }

    #[test]
    fn empty_grid_is_just_a_header() {
        let file = FiberFile::new(FiberHeader::version2(0, 0, 5, 0), Vec::new()).unwrap();
        assert_eq!(file.to_bytes().len(), HEADER_LEN);
        assert_eq!(FiberFile::from_bytes(&file.to_bytes()).unwrap(), file);
    }
}
