//! VTK XML writers for ParaView: structured grids (`.vts`), polylines (`.vtp`) and
//! unstructured hexahedral meshes (`.vtu`), written by hand in VTK's XML file format
//! (version 1.0, little-endian, `header_type="UInt64"`).
//!
//! Data arrays are written `format="ascii"`. Floating-point values use Rust's shortest
//! round-trip representation, so parsing them gives back the same f64 bits; non-finite values
//! are refused (`InvalidInput`) because VTK's ASCII parser cannot read `NaN`/`inf`. Every array
//! goes through one function (`XmlWriter::data_array`), the place where a binary-appended
//! encoding would be added.
//!
//! Inputs are checked before anything is written (array lengths, node indices, finiteness,
//! names) and files are written atomically: a file appears complete or not at all.

use std::io::{self, Write};
use std::path::Path;

use crate::atomic::AtomicFile;
use crate::volume::{HexOrder, VolumeMesh};

/// VTK cell type of a linear hexahedron.
pub const VTK_HEXAHEDRON: u8 = 12;

/// Values attached to points or cells: one tuple per point (or cell).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Field<'a> {
    /// One f64 per entity.
    Scalars(&'a [f64]),
    /// Three f64 per entity.
    Vectors(&'a [[f64; 3]]),
    /// One i32 per entity.
    Ints(&'a [i32]),
}

impl Field<'_> {
    /// The number of tuples (entities covered).
    pub fn len(&self) -> usize {
        match self {
            Field::Scalars(values) => values.len(),
            Field::Vectors(values) => values.len(),
            Field::Ints(values) => values.len(),
        }
    }

    /// Whether the field has no tuples.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// A field with the name ParaView shows for it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NamedField<'a> {
    pub name: &'a str,
    pub field: Field<'a>,
}

impl<'a> NamedField<'a> {
    /// A scalar field.
    pub fn scalars(name: &'a str, values: &'a [f64]) -> NamedField<'a> {
        NamedField { name, field: Field::Scalars(values) }
    }

    /// A vector field.
    pub fn vectors(name: &'a str, values: &'a [[f64; 3]]) -> NamedField<'a> {
        NamedField { name, field: Field::Vectors(values) }
    }

    /// An integer field.
    pub fn ints(name: &'a str, values: &'a [i32]) -> NamedField<'a> {
        NamedField { name, field: Field::Ints(values) }
    }
}

/// Writes a structured grid (`.vts`) of `dims = [nx, ny, nz]` points, ordered i fastest, then
/// j, then k (index `i + nx·(j + ny·k)`), `WholeExtent="0 nx-1 0 ny-1 0 nz-1"`.
///
/// `point_data` fields need `nx·ny·nz` tuples, `cell_data` fields one per cell: VTK counts
/// `(nx−1)(ny−1)(nz−1)` cells, where a dimension of 1 counts as 1 instead of 0 (a flat grid
/// has quads). Wrong lengths, zero dimensions and non-finite values are `InvalidInput`.
pub fn write_structured_grid(
    path: &Path,
    dims: [usize; 3],
    points: &[[f64; 3]],
    point_data: &[NamedField],
    cell_data: &[NamedField],
) -> io::Result<()> {
    if dims.contains(&0) {
        return Err(invalid(format!("structured grid dimensions {dims:?} contain a zero")));
    }
    let n_points = dims.iter().try_fold(1usize, |n, &d| n.checked_mul(d));
    if n_points != Some(points.len()) {
        return Err(invalid(format!(
            "a {}×{}×{} structured grid needs {} points, got {}",
            dims[0],
            dims[1],
            dims[2],
            dims.map(|d| d as u128).iter().product::<u128>(),
            points.len()
        )));
    }
    let n_cells: usize = dims.iter().map(|&d| (d - 1).max(1)).product();
    check_points(points)?;
    check_fields(point_data, points.len(), "point")?;
    check_fields(cell_data, n_cells, "cell")?;

    let extent = format!("0 {} 0 {} 0 {}", dims[0] - 1, dims[1] - 1, dims[2] - 1);
    write_atomically(path, |xml| {
        xml.open("StructuredGrid")?;
        xml.line(1, &format!(r#"<StructuredGrid WholeExtent="{extent}">"#))?;
        xml.line(2, &format!(r#"<Piece Extent="{extent}">"#))?;
        xml.fields("PointData", point_data)?;
        xml.fields("CellData", cell_data)?;
        xml.points(points)?;
        xml.line(2, "</Piece>")?;
        xml.line(1, "</StructuredGrid>")?;
        xml.close()
    })
}

/// Writes polylines (`.vtp` PolyData with `Lines`): line `l` is one cell through its points in
/// order. Points are numbered line after line. `line_data` fields need one tuple per line,
/// `point_data` fields one per point (all lines' points, in that order). An empty line, wrong
/// lengths and non-finite values are `InvalidInput`.
pub fn write_polylines(
    path: &Path,
    lines: &[Vec<[f64; 3]>],
    line_data: &[NamedField],
    point_data: &[NamedField],
) -> io::Result<()> {
    if let Some(empty) = lines.iter().position(Vec::is_empty) {
        return Err(invalid(format!("polyline {empty} has no points; leave it out")));
    }
    let points: Vec<[f64; 3]> = lines.iter().flatten().copied().collect();
    check_points(&points)?;
    check_fields(line_data, lines.len(), "line")?;
    check_fields(point_data, points.len(), "point")?;
    let connectivity: Vec<i64> = (0..points.len() as i64).collect();
    let offsets: Vec<i64> = lines
        .iter()
        .scan(0i64, |end, line| {
            *end += line.len() as i64;
            Some(*end)
        })
        .collect();

    write_atomically(path, |xml| {
        xml.open("PolyData")?;
        xml.line(1, "<PolyData>")?;
        xml.line(
            2,
            &format!(
                r#"<Piece NumberOfPoints="{}" NumberOfVerts="0" NumberOfLines="{}" NumberOfStrips="0" NumberOfPolys="0">"#,
                points.len(),
                lines.len()
            ),
        )?;
        xml.fields("PointData", point_data)?;
        xml.fields("CellData", line_data)?;
        xml.points(&points)?;
        xml.line(3, "<Lines>")?;
        xml.data_array(4, &DataArray::new("connectivity", 1, Values::I64(&connectivity)))?;
        xml.data_array(4, &DataArray::new("offsets", 1, Values::I64(&offsets)))?;
        xml.line(3, "</Lines>")?;
        xml.line(2, "</Piece>")?;
        xml.line(1, "</PolyData>")?;
        xml.close()
    })
}

/// Writes an unstructured mesh of linear hexahedra (`.vtu`, cell type [`VTK_HEXAHEDRON`]).
///
/// Each cell lists its 8 point indices in **VTK order**: the bottom face counter-clockwise
/// seen from above, then the top face the same way — in local coordinates (0,0,0), (1,0,0),
/// (1,1,0), (0,1,0), (0,0,1), (1,0,1), (1,1,1), (0,1,1). Cells of a structured grid are
/// naturally in lexicographic order (x fastest); convert them with [`hex_from_lexicographic`].
/// `cell_data` fields need one tuple per cell. An index ≥ `points.len()`, wrong lengths and
/// non-finite values are `InvalidInput`.
pub fn write_unstructured_hexes(
    path: &Path,
    points: &[[f64; 3]],
    cells: &[[u32; 8]],
    cell_data: &[NamedField],
) -> io::Result<()> {
    check_points(points)?;
    for (c, cell) in cells.iter().enumerate() {
        if let Some(&node) = cell.iter().find(|&&node| node as usize >= points.len()) {
            return Err(invalid(format!(
                "hexahedron {c} refers to point {node}, but there are only {} points",
                points.len()
            )));
        }
    }
    check_fields(cell_data, cells.len(), "cell")?;
    let connectivity: Vec<i64> = cells.as_flattened().iter().map(|&n| i64::from(n)).collect();
    write_vtu(path, points, (8, VTK_HEXAHEDRON), &connectivity, &[], cell_data)
}

/// Reorders a hexahedron's nodes from lexicographic order (node `x + 2y + 4z` at local
/// corner (x, y, z), x fastest) to VTK order (see [`write_unstructured_hexes`]): the two
/// faces' corners 2 and 3 swap.
pub fn hex_from_lexicographic(nodes: [u32; 8]) -> [u32; 8] {
    let [n0, n1, n2, n3, n4, n5, n6, n7] = nodes;
    [n0, n1, n3, n2, n4, n5, n7, n6]
}

/// VTK cell type of a triquadratic (27-node) hexahedron.
pub const VTK_TRIQUADRATIC_HEXAHEDRON: u8 = 29;

/// Writes a [`VolumeMesh`] as an unstructured grid (`.vtu`): linear hexahedra
/// ([`VTK_HEXAHEDRON`]) or triquadratic ones ([`VTK_TRIQUADRATIC_HEXAHEDRON`]), nodes in VTK
/// order (see [`crate::volume`]); cell data `fiber_direction` (vectors) and `group` (the
/// index of the cell's group in `mesh.groups`), plus `point_data`. meshio, ParaView and the
/// `vtk` package read it. The mesh must pass [`VolumeMesh::check`] (`InvalidInput` otherwise).
pub fn write_volume_vtu(
    path: &Path,
    mesh: &VolumeMesh,
    point_data: &[NamedField],
) -> io::Result<()> {
    mesh.check().map_err(invalid)?;
    check_fields(point_data, mesh.points.len(), "point")?;
    let n = mesh.order.nodes();
    let cell_type = match mesh.order {
        HexOrder::Linear => VTK_HEXAHEDRON,
        HexOrder::Quadratic => VTK_TRIQUADRATIC_HEXAHEDRON,
    };
    let connectivity: Vec<i64> = mesh.cells.iter().map(|&v| i64::from(v)).collect();
    let mut group = vec![0i32; mesh.n_cells()];
    for (g, cells) in mesh.groups.iter().enumerate() {
        group[cells.first..cells.first + cells.count].fill(g as i32);
    }
    let cell_data = [
        NamedField::vectors("fiber_direction", &mesh.fiber_direction),
        NamedField::ints("group", &group),
    ];
    write_vtu(path, &mesh.points, (n, cell_type), &connectivity, point_data, &cell_data)
}

/// The `.vtu` body shared by the writers above: cells of one type with `nodes` points each
/// (`shape` = (nodes, VTK cell type)), connectivity flattened in VTK order; fields checked.
fn write_vtu(
    path: &Path,
    points: &[[f64; 3]],
    shape: (usize, u8),
    connectivity: &[i64],
    point_data: &[NamedField],
    cell_data: &[NamedField],
) -> io::Result<()> {
    let (nodes, cell_type) = shape;
    let n_cells = connectivity.len() / nodes;
    let offsets: Vec<i64> = (1..=n_cells as i64).map(|c| nodes as i64 * c).collect();
    let types = vec![cell_type; n_cells];
    write_atomically(path, |xml| {
        xml.open("UnstructuredGrid")?;
        xml.line(1, "<UnstructuredGrid>")?;
        xml.line(
            2,
            &format!(r#"<Piece NumberOfPoints="{}" NumberOfCells="{n_cells}">"#, points.len()),
        )?;
        xml.fields("PointData", point_data)?;
        xml.fields("CellData", cell_data)?;
        xml.points(points)?;
        xml.line(3, "<Cells>")?;
        xml.data_array(4, &DataArray::new("connectivity", 1, Values::I64(connectivity)))?;
        xml.data_array(4, &DataArray::new("offsets", 1, Values::I64(&offsets)))?;
        xml.data_array(4, &DataArray::new("types", 1, Values::U8(&types)))?;
        xml.line(3, "</Cells>")?;
        xml.line(2, "</Piece>")?;
        xml.line(1, "</UnstructuredGrid>")?;
        xml.close()
    })
}

// ---------------------------------------------------------------------------------------------
// Validation

fn check_points(points: &[[f64; 3]]) -> io::Result<()> {
    check_finite("Points", points.as_flattened(), 3)
}

fn check_fields(fields: &[NamedField], expected: usize, entity: &str) -> io::Result<()> {
    for (n, field) in fields.iter().enumerate() {
        if field.name.is_empty() || field.name.chars().any(char::is_control) {
            return Err(invalid(format!(
                "{entity} field {n} has an unusable name {:?}",
                field.name
            )));
        }
        if fields[..n].iter().any(|other| other.name == field.name) {
            return Err(invalid(format!("two {entity} fields are named {:?}", field.name)));
        }
        if field.field.len() != expected {
            return Err(invalid(format!(
                "{entity} field {:?} has {} values, but there are {expected} {entity}s",
                field.name,
                field.field.len()
            )));
        }
        match field.field {
            Field::Scalars(values) => check_finite(field.name, values, 1)?,
            Field::Vectors(values) => check_finite(field.name, values.as_flattened(), 3)?,
            Field::Ints(_) => {}
        }
    }
    Ok(())
}

fn check_finite(name: &str, values: &[f64], components: usize) -> io::Result<()> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(at) => Err(invalid(format!(
            "{name:?}: tuple {} has a non-finite value ({}); VTK ASCII files cannot hold it",
            at / components,
            values[at]
        ))),
    }
}

fn invalid(message: String) -> io::Error {
    io::Error::new(io::ErrorKind::InvalidInput, message)
}

// ---------------------------------------------------------------------------------------------
// XML output

fn write_atomically(
    path: &Path,
    body: impl FnOnce(&mut XmlWriter<'_>) -> io::Result<()>,
) -> io::Result<()> {
    let mut file = AtomicFile::create(path)?;
    body(&mut XmlWriter { w: file.writer() })?;
    file.commit()
}

/// The values of one data array.
#[derive(Debug, Clone, Copy)]
enum Values<'a> {
    F64(&'a [f64]),
    I32(&'a [i32]),
    I64(&'a [i64]),
    U8(&'a [u8]),
}

impl Values<'_> {
    fn vtk_type(&self) -> &'static str {
        match self {
            Values::F64(_) => "Float64",
            Values::I32(_) => "Int32",
            Values::I64(_) => "Int64",
            Values::U8(_) => "UInt8",
        }
    }
}

/// One `<DataArray>`: a name, the components per tuple and the values, tuple after tuple.
#[derive(Debug, Clone, Copy)]
struct DataArray<'a> {
    name: &'a str,
    components: usize,
    values: Values<'a>,
}

impl<'a> DataArray<'a> {
    fn new(name: &'a str, components: usize, values: Values<'a>) -> DataArray<'a> {
        DataArray { name, components, values }
    }

    fn of_field(field: &NamedField<'a>) -> DataArray<'a> {
        match field.field {
            Field::Scalars(values) => DataArray::new(field.name, 1, Values::F64(values)),
            Field::Vectors(values) => {
                DataArray::new(field.name, 3, Values::F64(values.as_flattened()))
            }
            Field::Ints(values) => DataArray::new(field.name, 1, Values::I32(values)),
        }
    }
}

/// Values per text line for arrays of single components.
const SCALARS_PER_LINE: usize = 6;

/// Writes the XML of one VTK file.
struct XmlWriter<'w> {
    w: &'w mut dyn Write,
}

impl XmlWriter<'_> {
    fn line(&mut self, indent: usize, text: &str) -> io::Result<()> {
        writeln!(self.w, "{:width$}{text}", "", width = 2 * indent)
    }

    fn open(&mut self, kind: &str) -> io::Result<()> {
        self.line(0, r#"<?xml version="1.0"?>"#)?;
        self.line(
            0,
            &format!(
                r#"<VTKFile type="{kind}" version="1.0" byte_order="LittleEndian" header_type="UInt64">"#
            ),
        )
    }

    fn close(&mut self) -> io::Result<()> {
        self.line(0, "</VTKFile>")
    }

    fn points(&mut self, points: &[[f64; 3]]) -> io::Result<()> {
        self.line(3, "<Points>")?;
        self.data_array(4, &DataArray::new("Points", 3, Values::F64(points.as_flattened())))?;
        self.line(3, "</Points>")
    }

    /// A `<PointData>` or `<CellData>` section (omitted when there are no fields).
    fn fields(&mut self, section: &str, fields: &[NamedField]) -> io::Result<()> {
        if fields.is_empty() {
            return Ok(());
        }
        self.line(3, &format!("<{section}>"))?;
        for field in fields {
            self.data_array(4, &DataArray::of_field(field))?;
        }
        self.line(3, &format!("</{section}>"))
    }

    /// Writes one data array, ASCII-encoded: one tuple per text line (six values per line for
    /// single components).
    fn data_array(&mut self, indent: usize, array: &DataArray) -> io::Result<()> {
        self.line(
            indent,
            &format!(
                r#"<DataArray type="{}" Name="{}" NumberOfComponents="{}" format="ascii">"#,
                array.values.vtk_type(),
                escape(array.name),
                array.components
            ),
        )?;
        let per_line = if array.components == 1 { SCALARS_PER_LINE } else { array.components };
        let mut text = String::new();
        let pad = 2 * (indent + 1);
        match array.values {
            Values::F64(values) => self.rows(values, per_line, pad, &mut text, push_f64)?,
            Values::I32(values) => self.rows(values, per_line, pad, &mut text, push_int)?,
            Values::I64(values) => self.rows(values, per_line, pad, &mut text, push_int)?,
            Values::U8(values) => self.rows(values, per_line, pad, &mut text, push_int)?,
        }
        self.line(indent, "</DataArray>")
    }

    /// The values as text, `per_line` to a line. Large arrays are formatted in blocks of
    /// [`ROWS_PER_BLOCK`] lines on all cores (number formatting is most of a big file's
    /// time) and written in order: the same bytes as one line after the other.
    fn rows<T: Copy + Sync>(
        &mut self,
        values: &[T],
        per_line: usize,
        pad: usize,
        text: &mut String,
        push: fn(&mut String, T),
    ) -> io::Result<()> {
        let block = ROWS_PER_BLOCK * per_line;
        let threads = std::thread::available_parallelism().map_or(1, |t| t.get());
        if threads < 2 || values.len() < 2 * block {
            text.clear();
            format_rows(values, per_line, pad, text, push);
            return self.w.write_all(text.as_bytes());
        }
        let mut texts = vec![String::new(); threads];
        for round in values.chunks(threads * block) {
            std::thread::scope(|scope| {
                for (part, text) in round.chunks(block).zip(texts.iter_mut()) {
                    scope.spawn(move || {
                        text.clear();
                        format_rows(part, per_line, pad, text, push);
                    });
                }
            });
            for (text, _) in texts.iter().zip(round.chunks(block)) {
                self.w.write_all(text.as_bytes())?;
            }
        }
        Ok(())
    }
}

/// Lines per block of parallel formatting (about 2 MB of text for points).
const ROWS_PER_BLOCK: usize = 1 << 15;

/// Appends the values to `text`, `per_line` to a line, each line indented by `pad` spaces.
fn format_rows<T: Copy>(
    values: &[T],
    per_line: usize,
    pad: usize,
    text: &mut String,
    push: fn(&mut String, T),
) {
    for row in values.chunks(per_line) {
        text.extend(std::iter::repeat_n(' ', pad));
        for (n, &value) in row.iter().enumerate() {
            if n > 0 {
                text.push(' ');
            }
            push(text, value);
        }
        text.push('\n');
    }
}

/// Appends `value` in Rust's shortest round-trip form: plain for moderate magnitudes,
/// exponent form (`1.5e-7`) otherwise, so a number is never hundreds of digits long.
///
/// Most values take the fast path ([`ryu_is_fmt`]): the digits come from Ryū (U. Adams, "Ryū:
/// fast float-to-string conversion", PLDI 2018; the `ryu` crate), about three times faster
/// than `core::fmt` — the same bytes as `{}`, checked against it on millions of values by a
/// test.
fn push_f64(text: &mut String, value: f64) {
    use std::fmt::Write as _;
    let magnitude = value.abs();
    if ryu_is_fmt(value) {
        let mut buffer = ryu::Buffer::new();
        let s = buffer.format_finite(value);
        text.push_str(s.strip_suffix(".0").unwrap_or(s));
    } else if value == 0.0 || (1e-5..1e16).contains(&magnitude) {
        let _ = write!(text, "{value}");
    } else {
        let _ = write!(text, "{value:e}");
    }
}

/// Whether Ryū's text of `value` (`.0` of whole numbers removed) is `{}`'s.
///
/// Both print the shortest digit string that parses back to the same f64, and of those the
/// one nearest the value; between 1e-4 and 1e15 Ryū writes it in `{}`'s plain notation
/// (`12.34`, `0.00123`; whole numbers with a `.0`). They may differ only where two shortest
/// strings are equally near (Ryū takes the even last digit, `core::fmt` the upper one:
/// 941948666172826.25 is `…826.2` and `…826.3`). Such a tie needs the value's exact decimal
/// expansion to be one digit longer than the shortest string, at most 18 significant digits.
/// A value m·2^q with m odd and q < 0 has exactly −q decimals, so at least −q − 4 significant
/// digits above 1e-4: with q ≤ −23 there is no tie. That is about every value below 10⁸
/// computed in double precision; whole numbers and values read from single precision take
/// `core::fmt`.
fn ryu_is_fmt(value: f64) -> bool {
    if !(1e-4..1e15).contains(&value.abs()) {
        return false;
    }
    let bits = value.to_bits();
    let exponent = ((bits >> 52) & 0x7ff) as i64;
    // value = (2^52 + fraction)·2^(exponent − 1075); normal here.
    let mantissa = (bits & ((1u64 << 52) - 1)) | (1u64 << 52);
    exponent - 1075 + i64::from(mantissa.trailing_zeros()) <= -23
}

/// Appends an integer in decimal (`itoa`: the digits of `{}` without the formatting
/// machinery).
fn push_int<T: itoa::Integer>(text: &mut String, value: T) {
    text.push_str(itoa::Buffer::new().format(value));
}

/// Escapes a string for an XML attribute value.
fn escape(text: &str) -> String {
    let mut escaped = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => escaped.push_str("&amp;"),
            '<' => escaped.push_str("&lt;"),
            '>' => escaped.push_str("&gt;"),
            '"' => escaped.push_str("&quot;"),
            '\'' => escaped.push_str("&apos;"),
            c => escaped.push(c),
        }
    }
    escaped
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::TempDir;

    /// A minimal XML scan: the value of `attribute` in the first `<tag ...>` element.
    fn attribute(xml: &str, tag: &str, attribute: &str) -> String {
        let start = xml.find(&format!("<{tag} ")).unwrap_or_else(|| panic!("no <{tag}>"));
        let element = &xml[start..start + xml[start..].find('>').unwrap()];
        let key = format!(" {attribute}=\"");
        let at = element.find(&key).unwrap_or_else(|| panic!("<{tag}> has no {attribute}"));
        let value = &element[at + key.len()..];
        value[..value.find('"').unwrap()].to_string()
    }

    /// The attributes and the whitespace-separated content of the DataArray named `name`
    /// inside the section `<section>…</section>`.
    fn array(xml: &str, section: &str, name: &str) -> (String, Vec<String>) {
        let start = xml.find(&format!("<{section}>")).unwrap_or_else(|| panic!("no {section}"));
        let end = xml.find(&format!("</{section}>")).unwrap();
        let body = &xml[start..end];
        let key = format!("Name=\"{name}\"");
        let at = body.find(&key).unwrap_or_else(|| panic!("no array {name} in {section}"));
        let open = body[..at].rfind("<DataArray").unwrap();
        let content_start = at + body[at..].find('>').unwrap() + 1;
        let content_end = content_start + body[content_start..].find("</DataArray>").unwrap();
        let tag = body[open..content_start].to_string();
        (tag, body[content_start..content_end].split_whitespace().map(str::to_string).collect())
    }

    fn floats(values: &[String]) -> Vec<f64> {
        values.iter().map(|v| v.parse().unwrap()).collect()
    }

    fn ints(values: &[String]) -> Vec<i64> {
        values.iter().map(|v| v.parse().unwrap()).collect()
    }

    /// Awkward values: thirds, tiny and huge magnitudes, negative zero.
    fn awkward(n: usize) -> f64 {
        let x = (n as f64 + 1.0) / 3.0;
        match n % 4 {
            0 => x,
            1 => -x * 1e-9,
            2 => x * 1e20,
            _ => -0.0,
        }
    }

    #[test]
    fn structured_grid_round_trips() {
        let dims = [3, 2, 4];
        let mut points = Vec::new();
        for k in 0..4 {
            for j in 0..2 {
                for i in 0..3 {
                    points.push([i as f64 + awkward(i + j), j as f64 / 7.0, k as f64 * 0.1]);
                }
            }
        }
        let scalars: Vec<f64> = (0..24).map(awkward).collect();
        let vectors: Vec<[f64; 3]> = (0..24).map(|n| [awkward(n), 1.0, awkward(n + 1)]).collect();
        let cell_ids: Vec<i32> = (0..6).map(|c| c - 3).collect();
        let dir = TempDir::new("vtk-vts");
        let path = dir.path().join("grid.vts");
        let point_data =
            [NamedField::scalars("phi <&>", &scalars), NamedField::vectors("dir", &vectors)];
        write_structured_grid(
            &path,
            dims,
            &points,
            &point_data,
            &[NamedField::ints("id", &cell_ids)],
        )
        .unwrap();
        assert_eq!(dir.entries(), ["grid.vts"]);

        let xml = std::fs::read_to_string(&path).unwrap();
        assert!(xml.starts_with("<?xml version=\"1.0\"?>\n<VTKFile type=\"StructuredGrid\""));
        assert!(xml.trim_end().ends_with("</VTKFile>"));
        assert_eq!(attribute(&xml, "StructuredGrid", "WholeExtent"), "0 2 0 1 0 3");
        assert_eq!(attribute(&xml, "Piece", "Extent"), "0 2 0 1 0 3");
        let (tag, values) = array(&xml, "Points", "Points");
        assert!(tag.contains(r#"NumberOfComponents="3""#) && tag.contains("Float64"), "{tag}");
        assert_eq!(floats(&values), points.as_flattened());
        let (_, values) = array(&xml, "PointData", "phi &lt;&amp;&gt;");
        let parsed = floats(&values);
        assert_eq!(parsed, scalars);
        assert!(parsed.iter().zip(&scalars).all(|(a, b)| a.to_bits() == b.to_bits()));
        let (_, values) = array(&xml, "PointData", "dir");
        assert_eq!(floats(&values), vectors.as_flattened());
        let (tag, values) = array(&xml, "CellData", "id");
        assert!(tag.contains("Int32"), "{tag}");
        assert_eq!(ints(&values), cell_ids.iter().map(|&c| i64::from(c)).collect::<Vec<_>>());
    }

    #[test]
    fn structured_grid_checks_lengths() {
        let dir = TempDir::new("vtk-vts-bad");
        let path = dir.path().join("bad.vts");
        let points = vec![[0.0; 3]; 8];
        let error = write_structured_grid(&path, [2, 2, 3], &points, &[], &[]).unwrap_err();
        assert_eq!(error.kind(), io::ErrorKind::InvalidInput);
        assert!(error.to_string().contains("needs 12 points, got 8"), "{error}");
        let two = [1.0, 2.0];
        let bad_cells = [NamedField::scalars("q", &two)];
        let error = write_structured_grid(&path, [2, 2, 2], &points, &[], &bad_cells).unwrap_err();
        assert!(error.to_string().contains("there are 1 cells"), "{error}");
        let bad_points = [NamedField::scalars("q", &two)];
        let error = write_structured_grid(&path, [2, 2, 2], &points, &bad_points, &[]).unwrap_err();
        assert_eq!(error.kind(), io::ErrorKind::InvalidInput);
        let error = write_structured_grid(&path, [0, 2, 2], &[], &[], &[]).unwrap_err();
        assert_eq!(error.kind(), io::ErrorKind::InvalidInput);
        let mut nan = points.clone();
        nan[5][1] = f64::NAN;
        let error = write_structured_grid(&path, [2, 2, 2], &nan, &[], &[]).unwrap_err();
        assert!(error.to_string().contains("tuple 5"), "{error}");
        assert!(dir.entries().is_empty(), "nothing is written on invalid input");
    }

    #[test]
    fn flat_structured_grid_counts_quads() {
        let dir = TempDir::new("vtk-vts-flat");
        let path = dir.path().join("flat.vts");
        let points = vec![[1.0; 3]; 9];
        let quads = [0.5; 4];
        write_structured_grid(&path, [3, 3, 1], &points, &[], &[NamedField::scalars("a", &quads)])
            .unwrap();
        let xml = std::fs::read_to_string(&path).unwrap();
        assert_eq!(attribute(&xml, "StructuredGrid", "WholeExtent"), "0 2 0 2 0 0");
    }

    #[test]
    fn polylines_round_trip() {
        let lines = vec![
            vec![[0.0, 0.0, 0.0], [0.0, 0.0, 1.0 / 3.0]],
            vec![[1.0, 0.0, 0.0], [1.0, 0.5, 1.0], [1.0, 1e-300, 2.0]],
            vec![[2.0, 2.0, 2.0]],
        ];
        let fiber_no = [0, 1, 2];
        let z: Vec<f64> = lines.iter().flatten().map(|p| p[2]).collect();
        let dir = TempDir::new("vtk-vtp");
        let path = dir.path().join("fibers.vtp");
        write_polylines(
            &path,
            &lines,
            &[NamedField::ints("fiber_no", &fiber_no)],
            &[NamedField::scalars("z", &z)],
        )
        .unwrap();
        let xml = std::fs::read_to_string(&path).unwrap();
        assert_eq!(attribute(&xml, "VTKFile", "type"), "PolyData");
        assert_eq!(attribute(&xml, "Piece", "NumberOfPoints"), "6");
        assert_eq!(attribute(&xml, "Piece", "NumberOfLines"), "3");
        let (_, values) = array(&xml, "Points", "Points");
        let all: Vec<[f64; 3]> = lines.concat();
        assert_eq!(floats(&values), all.as_flattened());
        assert_eq!(ints(&array(&xml, "Lines", "connectivity").1), [0, 1, 2, 3, 4, 5]);
        assert_eq!(ints(&array(&xml, "Lines", "offsets").1), [2, 5, 6]);
        assert_eq!(ints(&array(&xml, "CellData", "fiber_no").1), [0, 1, 2]);
        assert_eq!(floats(&array(&xml, "PointData", "z").1), z);

        let error =
            write_polylines(&path, &lines, &[NamedField::ints("n", &[1])], &[]).unwrap_err();
        assert!(error.to_string().contains("there are 3 lines"), "{error}");
        let error = write_polylines(&path, &[vec![]], &[], &[]).unwrap_err();
        assert!(error.to_string().contains("polyline 0 has no points"), "{error}");
    }

    #[test]
    fn unstructured_hexes_round_trip() {
        // Two unit cubes side by side in x: a 3×2×2 structured grid of points.
        let mut points = Vec::new();
        for k in 0..2 {
            for j in 0..2 {
                for i in 0..3 {
                    points.push([i as f64, j as f64, k as f64]);
                }
            }
        }
        let node = |i: u32, j: u32, k: u32| i + 3 * (j + 2 * k);
        let cells: Vec<[u32; 8]> = (0..2)
            .map(|i| {
                let mut lexicographic = [0; 8];
                for (n, slot) in lexicographic.iter_mut().enumerate() {
                    let n = n as u32;
                    *slot = node(i + (n & 1), (n >> 1) & 1, n >> 2);
                }
                hex_from_lexicographic(lexicographic)
            })
            .collect();
        // VTK order: bottom counter-clockwise, then top.
        assert_eq!(cells[0], [0, 1, 4, 3, 6, 7, 10, 9]);
        let quality = [0.25, 1.0 / 3.0];
        let dir = TempDir::new("vtk-vtu");
        let path = dir.path().join("mesh.vtu");
        write_unstructured_hexes(
            &path,
            &points,
            &cells,
            &[NamedField::scalars("quality", &quality)],
        )
        .unwrap();
        let xml = std::fs::read_to_string(&path).unwrap();
        assert_eq!(attribute(&xml, "VTKFile", "type"), "UnstructuredGrid");
        assert_eq!(attribute(&xml, "Piece", "NumberOfPoints"), "12");
        assert_eq!(attribute(&xml, "Piece", "NumberOfCells"), "2");
        assert_eq!(floats(&array(&xml, "Points", "Points").1), points.as_flattened());
        let connectivity = ints(&array(&xml, "Cells", "connectivity").1);
        let expected: Vec<i64> = cells.as_flattened().iter().map(|&n| i64::from(n)).collect();
        assert_eq!(connectivity, expected);
        assert_eq!(ints(&array(&xml, "Cells", "offsets").1), [8, 16]);
        let (tag, types) = array(&xml, "Cells", "types");
        assert!(tag.contains("UInt8"), "{tag}");
        assert_eq!(ints(&types), [12, 12]);
        assert_eq!(floats(&array(&xml, "CellData", "quality").1), quality);

        let bad = [[0, 1, 4, 3, 6, 7, 10, 12]];
        let error = write_unstructured_hexes(&path, &points, &bad, &[]).unwrap_err();
        assert!(error.to_string().contains("refers to point 12"), "{error}");
    }

    #[test]
    fn duplicate_and_empty_field_names_are_refused() {
        let dir = TempDir::new("vtk-names");
        let path = dir.path().join("x.vtp");
        let lines = vec![vec![[0.0; 3], [1.0; 3]]];
        let a = [1.0];
        let twice = [NamedField::scalars("a", &a), NamedField::scalars("a", &a)];
        assert!(write_polylines(&path, &lines, &twice, &[]).is_err());
        assert!(write_polylines(&path, &lines, &[NamedField::scalars("", &a)], &[]).is_err());
        assert!(dir.entries().is_empty());
    }

    /// Arrays large enough for the parallel formatting give the bytes of the serial one.
    #[test]
    fn blocks_formatted_in_parallel_are_the_serial_text() {
        let values: Vec<f64> =
            (0..3 * (5 * ROWS_PER_BLOCK + 17)).map(|k| awkward(k) * (k as f64).sin()).collect();
        let mut bytes = Vec::new();
        let mut text = String::new();
        XmlWriter { w: &mut bytes }.rows(&values, 3, 8, &mut text, push_f64).unwrap();
        let mut serial = String::new();
        format_rows(&values, 3, 8, &mut serial, push_f64);
        assert_eq!(bytes, serial.as_bytes());
        assert_eq!(serial.lines().count(), 5 * ROWS_PER_BLOCK + 17);
    }

    #[test]
    fn numbers_use_the_shortest_round_trip_form() {
        let mut text = String::new();
        for value in [0.0, -0.0, 1.0, 36.4137, 1.0 / 3.0, 1e-300, -2.5e20, 1e16, 9e-6] {
            text.clear();
            push_f64(&mut text, value);
            assert_eq!(text.parse::<f64>().unwrap().to_bits(), value.to_bits(), "{text}");
            assert!(text.len() <= 24, "{text}");
        }
        text.clear();
        push_f64(&mut text, 36.4137);
        assert_eq!(text, "36.4137");
    }

    /// The Ryū fast path gives the bytes of `{}` / `{:e}` (what the writer printed before it):
    /// on random bit patterns, random values in and around the fast path's range, its bounds'
    /// neighbours, whole numbers and short decimals. `MYOMESH_FLOAT_CHECKS` sets the number
    /// of random values (default 300 000 of each kind).
    #[test]
    fn fast_float_text_is_the_core_fmt_text() {
        let reference = |value: f64| {
            let magnitude = value.abs();
            if value == 0.0 || (1e-5..1e16).contains(&magnitude) {
                format!("{value}")
            } else {
                format!("{value:e}")
            }
        };
        let mut text = String::new();
        let mut check = |value: f64| {
            if !value.is_finite() {
                return;
            }
            text.clear();
            push_f64(&mut text, value);
            assert_eq!(text, reference(value), "{:#x}", value.to_bits());
        };
        let n: u64 = std::env::var("MYOMESH_FLOAT_CHECKS")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(300_000);
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = move || {
            // xorshift64*
            state ^= state >> 12;
            state ^= state << 25;
            state ^= state >> 27;
            state.wrapping_mul(0x2545_f491_4f6c_dd1d)
        };
        for _ in 0..n {
            let r = next();
            check(f64::from_bits(r));
            // Uniform mantissa, exponent across 1e-6 … 1e17.
            let e = (r >> 52) as f64 / 4096.0 * 23.0 - 6.0;
            let m = (next() >> 11) as f64 / (1u64 << 53) as f64;
            check((1.0 + 9.0 * m) * 10f64.powf(e.floor()));
            check(-(m * 400.0 - 200.0));
            check(((next() % 2_000_000) as f64 - 1e6) / 1000.0);
            check((next() % 100_000_000_000) as f64);
        }
        // Ties (941948666172826.25 and 100 + 2⁻¹⁵), and whole numbers and single-precision
        // values (which take `core::fmt`).
        let tie = f64::from_bits(0x430a_c594_1d26_acd2);
        for value in [tie, 100.0 + 2f64.powi(-15), 1234.0, f64::from(72.123f32)] {
            assert!(!ryu_is_fmt(value));
            check(value);
        }
        assert!(ryu_is_fmt(36.4137) && ryu_is_fmt(-0.00123) && ryu_is_fmt(123456.789));
        for bound in [1e-5, 1e-4, 1e15, 1e16] {
            let mut up = bound;
            let mut down = bound;
            for _ in 0..1000 {
                check(up);
                check(-down);
                up = f64::from_bits(up.to_bits() + 1);
                down = f64::from_bits(down.to_bits() - 1);
            }
        }
    }
}
