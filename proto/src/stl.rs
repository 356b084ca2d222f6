//! STL surfaces: reading (ASCII with any line endings, binary, binary whose header starts with
//! "solid") with typed errors that say where a file is broken, and writing.
//! (API skeleton: the implementation is being written.)

use std::path::Path;

/// One triangle: three vertices in file order (coordinates widened to f64).
pub type Triangle = [[f64; 3]; 3];

/// Which STL encoding a file used.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StlFormat {
    Ascii,
    Binary,
}

/// A triangle soup as read from an STL file.
#[derive(Debug, Clone, PartialEq)]
pub struct StlMesh {
    pub triangles: Vec<Triangle>,
    pub format: StlFormat,
    /// Triangles dropped because they had zero area (only with `ReadOptions::drop_degenerate`).
    pub dropped_degenerate: usize,
}

/// Where in a file a problem is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Location {
    /// Byte offset from the start of a binary file.
    Byte(u64),
    /// 1-based line of an ASCII file.
    Line(usize),
}

/// How strict the reader is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ReadOptions {
    /// Drop zero-area triangles (and count them) instead of failing.
    pub drop_degenerate: bool,
}

/// Why a file is not a usable STL surface.
#[derive(Debug, thiserror::Error)]
pub enum StlError {
    #[error("cannot read {path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("placeholder")]
    Placeholder,
}

/// Reads an STL file from bytes.
pub fn read_stl(_bytes: &[u8], _options: ReadOptions) -> Result<StlMesh, StlError> {
    unimplemented!()
}

/// Reads an STL file from disk.
pub fn read_stl_file(_path: &Path, _options: ReadOptions) -> Result<StlMesh, StlError> {
    unimplemented!()
}

/// Writes binary STL (normals recomputed from the vertex order).
pub fn write_stl_binary(_w: &mut dyn std::io::Write, _triangles: &[Triangle]) -> std::io::Result<()> {
    unimplemented!()
}
