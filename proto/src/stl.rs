//! STL surfaces: reading and writing triangle soups in both STL encodings.
//!
//! Reading accepts ASCII files with any line endings (`\n`, `\r\n`, a lone `\r`), any
//! whitespace and keyword case, several `solid` blocks per file; and binary files, including
//! those whose 80-byte header starts with `solid` (many exporters write that). Every problem
//! is an [`StlError`] that says what is wrong, where (byte offset or 1-based line, triangle
//! index) and what to do about it. Coordinates are validated at the door: NaN and infinities
//! are rejected, zero-area triangles are rejected or, on request, dropped and counted.
//!
//! Format detection ([`read_stl`]): a file is binary iff it is at least 84 bytes long and its
//! length is exactly `84 + 50·n`, n = the u32 at byte 80. Otherwise it is ASCII if it starts,
//! after optional whitespace and a UTF-8 byte order mark, with `solid`. A file that is neither
//! but contains bytes that never occur in text is reported as a binary file of the wrong size.
//!
//! Writing recomputes facet normals from the vertex order (right-hand rule); stored normals are
//! never read.

use std::fmt;
use std::io::{self, Write};
use std::path::Path;

use crate::atomic::AtomicFile;

/// One triangle: three vertices in file order (coordinates widened to f64).
pub type Triangle = [[f64; 3]; 3];

/// A triangle is degenerate (zero area) when `|(b − a) × (c − a)| ≤ DEGENERATE_RELATIVE_AREA ·
/// ℓ²`, ℓ = its longest edge, i.e. when the sine of its largest angle is (up to a factor of
/// order one) below this value. 1e-12 is far below the ~1e-7 relative resolution of the f32
/// coordinates of binary STL, so only triangles whose vertices are collinear to within
/// rounding count as degenerate.
pub const DEGENERATE_RELATIVE_AREA: f64 = 1e-12;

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

impl StlMesh {
    /// The axis-aligned bounding box `(min, max)` of all vertices (`None` without triangles).
    pub fn bounding_box(&self) -> Option<([f64; 3], [f64; 3])> {
        bounding_box(&self.triangles)
    }
}

/// Where in a file a problem is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Location {
    /// Byte offset from the start of a binary file.
    Byte(u64),
    /// 1-based line of an ASCII file.
    Line(usize),
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Location::Byte(offset) => write!(f, "byte {offset}"),
            Location::Line(line) => write!(f, "line {line}"),
        }
    }
}

/// How strict the reader is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ReadOptions {
    /// Drop zero-area triangles (and count them) instead of failing.
    pub drop_degenerate: bool,
}

/// Why a file is not a usable STL surface. Triangle indices count from 0 in file order
/// (dropped triangles included).
#[derive(Debug, thiserror::Error)]
pub enum StlError {
    /// The file could not be read.
    #[error("cannot read {path}: {source}")]
    Io { path: String, source: std::io::Error },
    /// Neither an ASCII nor a binary STL file (`reason` says why, for a user).
    #[error("not an STL file ({size} bytes): {reason}")]
    NotStl { size: u64, reason: String },
    /// A binary file shorter than its triangle count requires; `offset` is the start of the
    /// first incomplete 50-byte record, `first_incomplete` its triangle index.
    #[error(
        "the binary STL file is truncated: the triangle count at byte 80 is {announced}, which \
         needs {expected} bytes, but the file has {actual} bytes; the first incomplete record \
         (triangle {first_incomplete}) starts at byte {offset}. Re-export or re-download the file"
    )]
    Truncated { announced: u32, expected: u64, actual: u64, first_incomplete: u64, offset: u64 },
    /// A binary file longer than its triangle count requires.
    #[error(
        "the binary STL file has the wrong size: the triangle count at byte 80 is {announced}, \
         which needs {expected} bytes, but the file has {actual} bytes ({} unexplained bytes \
         after byte {expected}). The count or the file is corrupt; re-export the file",
        actual - expected
    )]
    TrailingBytes { announced: u32, expected: u64, actual: u64 },
    /// A well-formed file without triangles.
    #[error("the file holds no triangles ({format:?} STL); export the surface again")]
    Empty { format: StlFormat },
    /// With `drop_degenerate`: every triangle had zero area.
    #[error(
        "all {dropped} triangles of the file have zero area, so no surface is left after \
         dropping them; check that this is the right file"
    )]
    AllDegenerate { dropped: usize },
    /// ASCII: a token other than the one the grammar requires (`found` is quoted).
    #[error("line {line}: expected {expected}, found {found}")]
    Syntax { line: usize, expected: String, found: String },
    /// ASCII: the file ends early; `line` is the last line holding a token.
    #[error(
        "the file ends after line {line}, where {expected} was expected; it is probably \
         truncated. Re-export the file"
    )]
    UnexpectedEnd { line: usize, expected: String },
    /// A NaN or infinite coordinate; `location` is the coordinate's byte offset (binary) or
    /// line (ASCII).
    #[error(
        "triangle {triangle}, vertex {vertex} ({location}) has a non-finite coordinate \
         (NaN or infinity); repair the surface in a mesh editor"
    )]
    NonFinite { triangle: usize, vertex: usize, location: Location },
    /// A zero-area triangle (see [`is_degenerate`]); `location` is the start of its binary
    /// record or the line of its `facet` keyword.
    #[error(
        "triangle {triangle} ({location}) has zero area (its vertices coincide or are \
         collinear); remove it, or skip such triangles (surface_options.drop_degenerate)"
    )]
    Degenerate { triangle: usize, location: Location },
}

impl StlError {
    /// A stable snake_case code for the kind of error (for APIs and logs).
    pub fn code(&self) -> &'static str {
        match self {
            StlError::Io { .. } => "stl_io",
            StlError::NotStl { .. } => "stl_not_stl",
            StlError::Truncated { .. } => "stl_truncated",
            StlError::TrailingBytes { .. } => "stl_trailing_bytes",
            StlError::Empty { .. } => "stl_empty",
            StlError::AllDegenerate { .. } => "stl_all_degenerate",
            StlError::Syntax { .. } => "stl_syntax",
            StlError::UnexpectedEnd { .. } => "stl_unexpected_end",
            StlError::NonFinite { .. } => "stl_non_finite",
            StlError::Degenerate { .. } => "stl_degenerate",
        }
    }

    /// Where in the file the problem is, when it is at one place.
    pub fn location(&self) -> Option<Location> {
        match self {
            StlError::Truncated { offset, .. } => Some(Location::Byte(*offset)),
            StlError::TrailingBytes { expected, .. } => Some(Location::Byte(*expected)),
            StlError::Syntax { line, .. } | StlError::UnexpectedEnd { line, .. } => {
                Some(Location::Line(*line))
            }
            StlError::NonFinite { location, .. } | StlError::Degenerate { location, .. } => {
                Some(*location)
            }
            StlError::Io { .. }
            | StlError::NotStl { .. }
            | StlError::Empty { .. }
            | StlError::AllDegenerate { .. } => None,
        }
    }
}

/// Reads an STL file from bytes (format detection: see the module doc).
pub fn read_stl(bytes: &[u8], options: ReadOptions) -> Result<StlMesh, StlError> {
    let size = bytes.len() as u64;
    if let Some(count) = binary_count(bytes) {
        if size == binary_size(count) {
            return read_binary(bytes, count, options);
        }
    }
    if starts_with_solid(bytes) && !contains_binary_bytes(bytes) {
        return read_ascii(bytes, options);
    }
    match binary_count(bytes) {
        Some(count) if contains_binary_bytes(bytes) => Err(binary_size_error(count, size)),
        _ => Err(StlError::NotStl { size, reason: not_stl_reason(bytes) }),
    }
}

/// Reads an STL file from disk.
pub fn read_stl_file(path: &Path, options: ReadOptions) -> Result<StlMesh, StlError> {
    let bytes = std::fs::read(path)
        .map_err(|source| StlError::Io { path: path.display().to_string(), source })?;
    read_stl(&bytes, options)
}

/// Writes binary STL (normals recomputed from the vertex order, coordinates rounded to f32).
/// The header is text that does not start with `solid`, so naive readers don't take the file
/// for ASCII. More than `u32::MAX` triangles is `InvalidInput`.
pub fn write_stl_binary(w: &mut dyn std::io::Write, triangles: &[Triangle]) -> std::io::Result<()> {
    let count = u32::try_from(triangles.len()).map_err(|_| {
        invalid_input(format!(
            "{} triangles do not fit a binary STL file (at most {})",
            triangles.len(),
            u32::MAX
        ))
    })?;
    let mut header = [b' '; 80];
    let text = b"binary STL written by myomesh";
    header[..text.len()].copy_from_slice(text);
    w.write_all(&header)?;
    w.write_all(&count.to_le_bytes())?;
    let mut record = [0u8; 50];
    for triangle in triangles {
        let normal = unit_normal(triangle);
        let values = normal.iter().chain(triangle.iter().flatten());
        for (chunk, &value) in record.chunks_exact_mut(4).zip(values) {
            chunk.copy_from_slice(&(value as f32).to_le_bytes());
        }
        // record[48..50] is the attribute byte count, always 0.
        w.write_all(&record)?;
    }
    Ok(())
}

/// Writes ASCII STL: one `solid name` block, normals recomputed from the vertex order,
/// coordinates written in Rust's shortest round-trip form, so reading the file back gives the
/// same f64 values. A name containing a line break is `InvalidInput`.
pub fn write_stl_ascii(w: &mut dyn Write, name: &str, triangles: &[Triangle]) -> io::Result<()> {
    if name.contains(['\n', '\r']) {
        return Err(invalid_input(format!("STL solid name {name:?} contains a line break")));
    }
    writeln!(w, "solid {name}")?;
    for triangle in triangles {
        let [nx, ny, nz] = unit_normal(triangle);
        writeln!(w, "facet normal {nx:e} {ny:e} {nz:e}")?;
        writeln!(w, "  outer loop")?;
        for [x, y, z] in triangle {
            writeln!(w, "    vertex {x} {y} {z}")?;
        }
        writeln!(w, "  endloop")?;
        writeln!(w, "endfacet")?;
    }
    writeln!(w, "endsolid {name}")
}

/// Writes an STL file atomically (it appears complete or not at all). The ASCII solid name is
/// the file stem.
pub fn write_stl_file(path: &Path, triangles: &[Triangle], format: StlFormat) -> io::Result<()> {
    let mut file = AtomicFile::create(path)?;
    match format {
        StlFormat::Binary => write_stl_binary(file.writer(), triangles)?,
        StlFormat::Ascii => {
            let name = path.file_stem().map(|s| s.to_string_lossy()).unwrap_or_default();
            let name = name.replace(['\n', '\r'], " ");
            write_stl_ascii(file.writer(), &name, triangles)?;
        }
    }
    file.commit()
}

/// Whether a triangle has zero area in the sense of [`DEGENERATE_RELATIVE_AREA`] (exactly
/// coincident vertices always count).
pub fn is_degenerate(triangle: &Triangle) -> bool {
    let [a, b, c] = *triangle;
    if a == b || b == c || c == a {
        return true;
    }
    let ab = sub(b, a);
    let ac = sub(c, a);
    let bc = sub(c, b);
    let longest_sq = dot(ab, ab).max(dot(ac, ac)).max(dot(bc, bc));
    norm(cross(ab, ac)) <= DEGENERATE_RELATIVE_AREA * longest_sq
}

/// The axis-aligned bounding box `(min, max)` of the triangles' vertices.
pub fn bounding_box(triangles: &[Triangle]) -> Option<([f64; 3], [f64; 3])> {
    let mut vertices = triangles.iter().flatten();
    let first = *vertices.next()?;
    Some(vertices.fold((first, first), |(mut lo, mut hi), v| {
        for d in 0..3 {
            lo[d] = lo[d].min(v[d]);
            hi[d] = hi[d].max(v[d]);
        }
        (lo, hi)
    }))
}

// ---------------------------------------------------------------------------------------------
// Format detection

/// Binary layout: 80-byte header, u32 LE triangle count, then 50 bytes per triangle.
const BINARY_HEADER: u64 = 84;
const BINARY_RECORD: u64 = 50;

/// How many leading bytes are checked for bytes that never occur in text.
const BINARY_SNIFF_LEN: usize = 4096;

fn binary_count(bytes: &[u8]) -> Option<u32> {
    let count = bytes.get(80..84)?;
    Some(u32::from_le_bytes(count.try_into().ok()?))
}

fn binary_size(count: u32) -> u64 {
    BINARY_HEADER + BINARY_RECORD * u64::from(count)
}

fn starts_with_solid(bytes: &[u8]) -> bool {
    let text = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(bytes);
    let start = text.iter().position(|b| !b.is_ascii_whitespace()).unwrap_or(text.len());
    text[start..].get(..5).is_some_and(|word| word.eq_ignore_ascii_case(b"solid"))
}

/// Control characters other than whitespace never occur in ASCII STL; binary STL nearly
/// always has them (the triangle count's high bytes are zero for fewer than 2²⁴ triangles).
fn contains_binary_bytes(bytes: &[u8]) -> bool {
    bytes[..bytes.len().min(BINARY_SNIFF_LEN)]
        .iter()
        .any(|&b| (b < 0x20 && !b.is_ascii_whitespace()) || b == 0x7F)
}

fn binary_size_error(announced: u32, actual: u64) -> StlError {
    let expected = binary_size(announced);
    if actual > expected {
        return StlError::TrailingBytes { announced, expected, actual };
    }
    let first_incomplete = (actual - BINARY_HEADER) / BINARY_RECORD;
    let offset = BINARY_HEADER + first_incomplete * BINARY_RECORD;
    StlError::Truncated { announced, expected, actual, first_incomplete, offset }
}

fn not_stl_reason(bytes: &[u8]) -> String {
    if bytes.is_empty() {
        "the file is empty".to_string()
    } else if bytes.len() < BINARY_HEADER as usize && contains_binary_bytes(bytes) {
        format!(
            "it is shorter than the {BINARY_HEADER}-byte header of a binary STL file and does \
             not start with 'solid'; the file is probably truncated"
        )
    } else {
        "it does not start with 'solid' (ASCII STL) and is not 84 + 50·n bytes long with n = \
         the triangle count at byte 80 (binary STL); check that this is the right file"
            .to_string()
    }
}

// ---------------------------------------------------------------------------------------------
// Binary

/// Reads a binary file whose size was checked to be `84 + 50·count`.
fn read_binary(bytes: &[u8], count: u32, options: ReadOptions) -> Result<StlMesh, StlError> {
    let mut soup = Soup::new(options, StlFormat::Binary);
    soup.triangles.reserve(count as usize);
    for (index, record) in bytes[BINARY_HEADER as usize..].chunks_exact(50).enumerate() {
        let record_offset = BINARY_HEADER + BINARY_RECORD * index as u64;
        let mut triangle = [[0.0; 3]; 3];
        for (vertex, point) in triangle.iter_mut().enumerate() {
            for (d, value) in point.iter_mut().enumerate() {
                // 12 bytes of normal, then 12 bytes per vertex.
                let at = 12 + 12 * vertex + 4 * d;
                let raw = f32::from_le_bytes(record[at..at + 4].try_into().expect("4 bytes"));
                if !raw.is_finite() {
                    let location = Location::Byte(record_offset + at as u64);
                    return Err(StlError::NonFinite { triangle: index, vertex, location });
                }
                *value = f64::from(raw);
            }
        }
        soup.push(triangle, Location::Byte(record_offset))?;
    }
    soup.finish()
}

// ---------------------------------------------------------------------------------------------
// ASCII

fn read_ascii(bytes: &[u8], options: ReadOptions) -> Result<StlMesh, StlError> {
    let mut tokens = Tokens::new(bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(bytes));
    let mut soup = Soup::new(options, StlFormat::Ascii);
    let mut solids = 0;
    loop {
        let expected = if solids == 0 { "'solid'" } else { "'solid' or the end of the file" };
        match tokens.next() {
            None if solids > 0 => break,
            None => return Err(tokens.end(expected)),
            Some(word) if keyword(word, "solid") => tokens.skip_rest_of_line(),
            Some(word) => return Err(tokens.syntax(expected, word)),
        }
        read_solid_body(&mut tokens, &mut soup)?;
        solids += 1;
    }
    soup.finish()
}

/// Reads facets up to and including `endsolid [name]`.
fn read_solid_body(tokens: &mut Tokens<'_>, soup: &mut Soup) -> Result<(), StlError> {
    loop {
        let expected = "'facet' or 'endsolid'";
        let word = tokens.expect_token(expected)?;
        if keyword(word, "endsolid") {
            tokens.skip_rest_of_line();
            return Ok(());
        }
        if !keyword(word, "facet") {
            return Err(tokens.syntax(expected, word));
        }
        let facet_line = tokens.line;
        let triangle = read_facet(tokens, soup.seen)?;
        soup.push(triangle, Location::Line(facet_line))?;
    }
}

/// Reads one facet after its `facet` keyword, up to and including `endfacet`. The normal is
/// skipped unread: it is recomputed whenever it is needed.
fn read_facet(tokens: &mut Tokens<'_>, index: usize) -> Result<Triangle, StlError> {
    tokens.expect_keyword("normal")?;
    for _ in 0..3 {
        tokens.expect_token("a normal component")?;
    }
    tokens.expect_keyword("outer")?;
    tokens.expect_keyword("loop")?;
    let mut triangle = [[0.0; 3]; 3];
    for (vertex, point) in triangle.iter_mut().enumerate() {
        tokens.expect_keyword("vertex")?;
        for value in point.iter_mut() {
            *value = tokens.expect_number()?;
            if !value.is_finite() {
                let location = Location::Line(tokens.line);
                return Err(StlError::NonFinite { triangle: index, vertex, location });
            }
        }
    }
    tokens.expect_keyword("endloop")?;
    tokens.expect_keyword("endfacet")?;
    Ok(triangle)
}

fn keyword(word: &[u8], expected: &str) -> bool {
    word.eq_ignore_ascii_case(expected.as_bytes())
}

/// Whitespace-separated tokens of an ASCII STL file with their 1-based line numbers; `\n`,
/// `\r\n` and a lone `\r` each end one line.
struct Tokens<'a> {
    bytes: &'a [u8],
    pos: usize,
    /// The line of the token returned last (1 before the first token).
    line: usize,
    /// The line of the read position.
    pos_line: usize,
}

/// Longest token quoted in an error message.
const QUOTE_LEN: usize = 40;

impl<'a> Tokens<'a> {
    fn new(bytes: &'a [u8]) -> Tokens<'a> {
        Tokens { bytes, pos: 0, line: 1, pos_line: 1 }
    }

    fn next(&mut self) -> Option<&'a [u8]> {
        self.skip_whitespace();
        let start = self.pos;
        while self.pos < self.bytes.len() && !self.bytes[self.pos].is_ascii_whitespace() {
            self.pos += 1;
        }
        if self.pos == start {
            return None;
        }
        self.line = self.pos_line;
        Some(&self.bytes[start..self.pos])
    }

    fn skip_whitespace(&mut self) {
        while let Some(&b) = self.bytes.get(self.pos) {
            match b {
                b'\n' => self.pos_line += 1,
                b'\r' => {
                    self.pos_line += 1;
                    if self.bytes.get(self.pos + 1) == Some(&b'\n') {
                        self.pos += 1;
                    }
                }
                b if b.is_ascii_whitespace() => {}
                _ => return,
            }
            self.pos += 1;
        }
    }

    /// Skips to the end of the current line (a solid's name).
    fn skip_rest_of_line(&mut self) {
        while self.bytes.get(self.pos).is_some_and(|&b| b != b'\n' && b != b'\r') {
            self.pos += 1;
        }
    }

    fn expect_token(&mut self, expected: &str) -> Result<&'a [u8], StlError> {
        self.next().ok_or_else(|| self.end(expected))
    }

    fn expect_keyword(&mut self, expected: &str) -> Result<(), StlError> {
        let quoted = format!("'{expected}'");
        let word = self.expect_token(&quoted)?;
        if keyword(word, expected) { Ok(()) } else { Err(self.syntax(&quoted, word)) }
    }

    fn expect_number(&mut self) -> Result<f64, StlError> {
        let expected = "a number";
        let word = self.expect_token(expected)?;
        std::str::from_utf8(word)
            .ok()
            .and_then(|text| text.parse::<f64>().ok())
            .ok_or_else(|| self.syntax(expected, word))
    }

    fn syntax(&self, expected: &str, found: &[u8]) -> StlError {
        let text = String::from_utf8_lossy(found);
        let found = if text.chars().count() > QUOTE_LEN {
            format!("'{}…'", text.chars().take(QUOTE_LEN).collect::<String>())
        } else {
            format!("'{text}'")
        };
        StlError::Syntax { line: self.line, expected: expected.to_string(), found }
    }

    fn end(&self, expected: &str) -> StlError {
        StlError::UnexpectedEnd { line: self.line, expected: expected.to_string() }
    }
}

// ---------------------------------------------------------------------------------------------
// Shared

/// Collects triangles, rejecting or dropping degenerate ones.
struct Soup {
    options: ReadOptions,
    format: StlFormat,
    triangles: Vec<Triangle>,
    /// Triangles read so far, dropped ones included (the next triangle's index).
    seen: usize,
    dropped: usize,
}

impl Soup {
    fn new(options: ReadOptions, format: StlFormat) -> Soup {
        Soup { options, format, triangles: Vec::new(), seen: 0, dropped: 0 }
    }

    fn push(&mut self, triangle: Triangle, location: Location) -> Result<(), StlError> {
        let index = self.seen;
        self.seen += 1;
        if !is_degenerate(&triangle) {
            self.triangles.push(triangle);
        } else if self.options.drop_degenerate {
            self.dropped += 1;
        } else {
            return Err(StlError::Degenerate { triangle: index, location });
        }
        Ok(())
    }

    fn finish(self) -> Result<StlMesh, StlError> {
        if self.triangles.is_empty() {
            return Err(match self.dropped {
                0 => StlError::Empty { format: self.format },
                dropped => StlError::AllDegenerate { dropped },
            });
        }
        Ok(StlMesh {
            triangles: self.triangles,
            format: self.format,
            dropped_degenerate: self.dropped,
        })
    }
}

fn unit_normal(triangle: &Triangle) -> [f64; 3] {
    let [a, b, c] = *triangle;
    let n = cross(sub(b, a), sub(c, a));
    let length = norm(n);
    if length > 0.0 { [n[0] / length, n[1] / length, n[2] / length] } else { [0.0; 3] }
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

fn norm(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}

fn invalid_input(message: String) -> io::Error {
    io::Error::new(io::ErrorKind::InvalidInput, message)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::{TempDir, data_file};

    const STRICT: ReadOptions = ReadOptions { drop_degenerate: false };
    const LENIENT: ReadOptions = ReadOptions { drop_degenerate: true };

    fn tetrahedron() -> Vec<Triangle> {
        let [o, x, y, z] = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        vec![[o, y, x], [o, x, z], [o, z, y], [x, y, z]]
    }

    fn binary(triangles: &[Triangle]) -> Vec<u8> {
        let mut bytes = Vec::new();
        write_stl_binary(&mut bytes, triangles).unwrap();
        bytes
    }

    fn ascii(triangles: &[Triangle]) -> String {
        let mut bytes = Vec::new();
        write_stl_ascii(&mut bytes, "test", triangles).unwrap();
        String::from_utf8(bytes).unwrap()
    }

    fn assert_close(actual: [f64; 3], expected: [f64; 3], tolerance: f64) {
        for d in 0..3 {
            assert!((actual[d] - expected[d]).abs() <= tolerance, "{actual:?} vs {expected:?}");
        }
    }

    #[test]
    fn reads_real_binary_file() {
        let mesh = read_stl_file(&data_file("biceps_full.stl"), STRICT).unwrap();
        assert_eq!(mesh.format, StlFormat::Binary);
        assert_eq!(mesh.triangles.len(), 3840);
        assert_eq!(mesh.dropped_degenerate, 0);
        let (lo, hi) = mesh.bounding_box().unwrap();
        assert_close(lo, [36.4137, 120.4760, 0.0], 1e-4);
        assert_close(hi, [140.9817, 204.3520, 344.0640], 1e-4);
    }

    #[test]
    fn reads_real_ascii_crlf_file() {
        let path = data_file("left_biceps_brachii.stl");
        let bytes = std::fs::read(&path).unwrap();
        assert!(bytes.windows(2).any(|w| w == b"\r\n"), "the test file should use CRLF");
        let mesh = read_stl(&bytes, STRICT).unwrap();
        assert_eq!(mesh.format, StlFormat::Ascii);
        assert_eq!(mesh.triangles.len(), 5952);
        let (lo, hi) = mesh.bounding_box().unwrap();
        assert_eq!(lo[2], -635.0);
        assert!((hi[2] - -290.94).abs() < 0.01, "{hi:?}");
    }

    #[test]
    fn binary_wins_over_a_header_starting_with_solid() {
        let mut bytes = binary(&tetrahedron());
        bytes[..20].copy_from_slice(b"solid exported part ");
        let mesh = read_stl(&bytes, STRICT).unwrap();
        assert_eq!(mesh.format, StlFormat::Binary);
        assert_eq!(mesh.triangles, tetrahedron());
    }

    #[test]
    fn truncated_binary_with_solid_header_is_reported_as_truncated() {
        let mut bytes = binary(&tetrahedron());
        bytes[..5].copy_from_slice(b"solid");
        bytes.truncate(84 + 50 * 2 + 7);
        let error = read_stl(&bytes, STRICT).unwrap_err();
        assert!(matches!(error, StlError::Truncated { offset: 184, .. }), "{error}");
    }

    #[test]
    fn truncated_binary_names_sizes_and_offset() {
        let bytes = binary(&tetrahedron());
        let error = read_stl(&bytes[..bytes.len() - 10], STRICT).unwrap_err();
        match &error {
            StlError::Truncated { announced, expected, actual, first_incomplete, offset } => {
                assert_eq!((*announced, *expected, *actual), (4, 284, 274));
                assert_eq!((*first_incomplete, *offset), (3, 234));
            }
            other => panic!("expected Truncated, got {other:?}"),
        }
        let message = error.to_string();
        assert!(message.contains("284 bytes") && message.contains("274 bytes"), "{message}");
        assert!(message.contains("byte 234"), "{message}");
        assert_eq!(error.location(), Some(Location::Byte(234)));
    }

    #[test]
    fn binary_with_trailing_bytes_is_a_size_error() {
        let mut bytes = binary(&tetrahedron());
        bytes.extend_from_slice(&[0; 3]);
        let error = read_stl(&bytes, STRICT).unwrap_err();
        assert!(matches!(error, StlError::TrailingBytes { expected: 284, actual: 287, .. }));
    }

    #[test]
    fn binary_without_triangles_is_empty() {
        let bytes = binary(&[]);
        assert_eq!(bytes.len(), 84);
        let error = read_stl(&bytes, STRICT).unwrap_err();
        assert!(matches!(error, StlError::Empty { format: StlFormat::Binary }), "{error}");
        assert!(error.to_string().contains("the file holds no triangles"));
    }

    #[test]
    fn ascii_with_lone_cr_line_endings_and_odd_formatting() {
        let text = "  SOLID cube part\r\tFacet NORMAL 0 0 0\r  outer   loop\r\
                    vertex 0 0 0\rVERTEX 1 0 0\r vertex 0 1 0\rENDLOOP\rendfacet\rendsolid\r\
                    solid second\n facet normal nan nan nan outer loop vertex 0 0 1e0 \
                    vertex 1 0 1 vertex 0 1 1 endloop endfacet endsolid second";
        let mesh = read_stl(text.as_bytes(), STRICT).unwrap();
        assert_eq!(mesh.format, StlFormat::Ascii);
        assert_eq!(mesh.triangles.len(), 2);
        assert_eq!(mesh.triangles[1][0], [0.0, 0.0, 1.0]);
    }

    #[test]
    fn ascii_with_byte_order_mark_and_blank_lines() {
        let text = format!("\u{feff}\n\n{}", ascii(&tetrahedron()));
        let mesh = read_stl(text.as_bytes(), STRICT).unwrap();
        assert_eq!(mesh.triangles, tetrahedron());
    }

    #[test]
    fn ascii_syntax_error_names_line_expected_and_found() {
        let mut text = ascii(&tetrahedron()).replace("\n", "\r\n");
        // Line 12 is the second facet's first vertex.
        text = text.replacen("vertex 0 0 0", "vertx 0 0 0", 2).replacen("vertx", "vertex", 1);
        let error = read_stl(text.as_bytes(), STRICT).unwrap_err();
        assert_eq!(error.to_string(), "line 11: expected 'vertex', found 'vertx'");
        assert_eq!(error.location(), Some(Location::Line(11)));
    }

    #[test]
    fn ascii_bad_number_is_a_syntax_error() {
        let text = ascii(&tetrahedron()).replacen("vertex 0 0 0", "vertex 0 zero 0", 1);
        let error = read_stl(text.as_bytes(), STRICT).unwrap_err();
        assert_eq!(error.to_string(), "line 4: expected a number, found 'zero'");
    }

    #[test]
    fn truncated_ascii_names_the_line() {
        let text = ascii(&tetrahedron());
        let cut = text.find("endloop").unwrap();
        let error = read_stl(&text.as_bytes()[..cut], STRICT).unwrap_err();
        match &error {
            StlError::UnexpectedEnd { line, expected } => {
                assert_eq!((*line, expected.as_str()), (6, "'endloop'"));
            }
            other => panic!("expected UnexpectedEnd, got {other:?}"),
        }
        assert!(error.to_string().contains("truncated"), "{error}");
        let cut = text.find("endsolid").unwrap();
        let error = read_stl(&text.as_bytes()[..cut], STRICT).unwrap_err();
        assert!(matches!(error, StlError::UnexpectedEnd { .. }), "{error}");
    }

    #[test]
    fn ascii_without_facets_is_empty() {
        let error = read_stl(b"solid nothing\nendsolid nothing\n", STRICT).unwrap_err();
        assert!(matches!(error, StlError::Empty { format: StlFormat::Ascii }), "{error}");
    }

    #[test]
    fn garbage_and_empty_input_are_not_stl() {
        for bytes in [&b""[..], b"hello world", &[0xAB; 40]] {
            let error = read_stl(bytes, STRICT).unwrap_err();
            assert!(matches!(error, StlError::NotStl { .. }), "{error}");
        }
        let error = read_stl(b"", STRICT).unwrap_err();
        assert!(error.to_string().contains("empty"), "{error}");
        let text = "this is a text file, long enough to have a binary header, but not STL at all\n";
        let error = read_stl(text.repeat(3).as_bytes(), STRICT).unwrap_err();
        assert!(matches!(error, StlError::NotStl { .. }), "{error}");
        // Long binary garbage looks like a binary STL file of the wrong size.
        let garbage: Vec<u8> = (0..1000u32).map(|i| (i * 7919 % 251) as u8).collect();
        let error = read_stl(&garbage, STRICT).unwrap_err();
        assert!(matches!(error, StlError::Truncated { .. } | StlError::TrailingBytes { .. }));
    }

    #[test]
    fn non_finite_coordinates_are_rejected_in_binary() {
        for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
            let mut bytes = binary(&tetrahedron());
            // Triangle 2, vertex 1, y.
            let at = 84 + 50 * 2 + 12 + 12 + 4;
            bytes[at..at + 4].copy_from_slice(&bad.to_le_bytes());
            let error = read_stl(&bytes, STRICT).unwrap_err();
            match error {
                StlError::NonFinite { triangle: 2, vertex: 1, location } => {
                    assert_eq!(location, Location::Byte(at as u64));
                }
                other => panic!("expected NonFinite, got {other:?}"),
            }
        }
    }

    #[test]
    fn non_finite_coordinates_are_rejected_in_ascii() {
        for bad in ["nan", "inf", "-Infinity", "1e999"] {
            let text =
                ascii(&tetrahedron()).replacen("vertex 1 0 0", &format!("vertex 1 {bad} 0"), 1);
            let error = read_stl(text.as_bytes(), STRICT).unwrap_err();
            match error {
                StlError::NonFinite { triangle: 0, vertex: 2, location: Location::Line(6) } => {}
                other => panic!("{bad}: expected NonFinite, got {other:?}"),
            }
        }
    }

    #[test]
    fn degenerate_triangles_fail_or_are_dropped() {
        let mut triangles = tetrahedron();
        triangles.insert(1, [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [2.0, 2.0, 2.0]]);
        triangles.push([[5.0, 5.0, 5.0]; 3]);
        for bytes in [binary(&triangles), ascii(&triangles).into_bytes()] {
            let error = read_stl(&bytes, STRICT).unwrap_err();
            assert!(matches!(error, StlError::Degenerate { triangle: 1, .. }), "{error}");
            assert!(error.to_string().contains("drop_degenerate"), "{error}");
            let mesh = read_stl(&bytes, LENIENT).unwrap();
            assert_eq!(mesh.dropped_degenerate, 2);
            assert_eq!(mesh.triangles, tetrahedron());
        }
        let only_degenerate = binary(&[[[1.0, 2.0, 3.0]; 3]]);
        let error = read_stl(&only_degenerate, LENIENT).unwrap_err();
        assert!(matches!(error, StlError::AllDegenerate { dropped: 1 }), "{error}");
    }

    #[test]
    fn degeneracy_is_relative_to_the_size() {
        let tiny = [[0.0, 0.0, 0.0], [1e-9, 0.0, 0.0], [0.0, 1e-9, 0.0]];
        assert!(!is_degenerate(&tiny));
        let sliver = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.5, 1e-14, 0.0]];
        assert!(is_degenerate(&sliver));
    }

    #[test]
    fn binary_round_trip_is_exact_in_f32() {
        let triangles: Vec<Triangle> = (0..50)
            .map(|i| {
                let t = f64::from(i) * 0.37;
                [[t.sin(), t.cos(), 0.1 * t], [t.cos() + 2.0, -t, 1.0 / 3.0], [t, 7.0, t * t]]
            })
            .collect();
        let dir = TempDir::new("stl-binary");
        let path = dir.path().join("surface.stl");
        write_stl_file(&path, &triangles, StlFormat::Binary).unwrap();
        assert_eq!(dir.entries(), ["surface.stl"]);
        let mesh = read_stl_file(&path, STRICT).unwrap();
        assert_eq!(mesh.format, StlFormat::Binary);
        let rounded: Vec<Triangle> =
            triangles.iter().map(|t| t.map(|v| v.map(|x| f64::from(x as f32)))).collect();
        assert_eq!(mesh.triangles, rounded);
        // Written normals are the right-hand unit normals.
        let bytes = std::fs::read(&path).unwrap();
        let normal_z = f32::from_le_bytes(bytes[84 + 8..84 + 12].try_into().unwrap());
        assert!((f64::from(normal_z) - unit_normal(&rounded[0])[2]).abs() < 1e-6);
        assert!(!bytes.starts_with(b"solid"));
    }

    #[test]
    fn ascii_round_trip_is_exact_in_f64() {
        let triangles: Vec<Triangle> = (1..30)
            .map(|i| {
                let t = f64::from(i) * 0.731;
                [[t.sin() * 1e-7, t.cos(), 1.0 / t], [t.exp(), -t, 1e5 / t], [t, 7.0, -t * t]]
            })
            .collect();
        let dir = TempDir::new("stl-ascii");
        let path = dir.path().join("surface.stl");
        write_stl_file(&path, &triangles, StlFormat::Ascii).unwrap();
        let mesh = read_stl_file(&path, STRICT).unwrap();
        assert_eq!(mesh.format, StlFormat::Ascii);
        assert_eq!(mesh.triangles, triangles);
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.starts_with("solid surface\n") && text.ends_with("endsolid surface\n"));
    }

    #[test]
    fn ascii_name_with_line_break_is_refused() {
        let error = write_stl_ascii(&mut Vec::new(), "a\nb", &tetrahedron()).unwrap_err();
        assert_eq!(error.kind(), io::ErrorKind::InvalidInput);
    }

    #[test]
    fn missing_file_is_an_io_error_with_the_path() {
        let error = read_stl_file(Path::new("/nonexistent/x.stl"), STRICT).unwrap_err();
        assert!(matches!(error, StlError::Io { .. }));
        assert!(error.to_string().contains("/nonexistent/x.stl"), "{error}");
    }
}
