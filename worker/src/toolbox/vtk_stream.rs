//! `to-vtk` with bounded memory: the fibers of a fiber file as VTK XML (ASCII) written while
//! the file is read, never held whole.
//!
//! * `.vts` — structured grid nx × ny × points, point (i, j, k) at `i + nx·(j + ny·k)`, point
//!   data `fiber_no` = j·nx + i and `valid`;
//! * `.vtu` — linear hexahedra (`VTK_HEXAHEDRON`) between neighbouring fibers' points, cells
//!   touching an invalid fiber left out, oriented positively by the majority rule of
//!   [`super::export`] (mirror the local a direction if most cells are negative), cell data
//!   `fiber_direction` (unit mean of the four edges along the fibers) and `group` (0), point
//!   data as for `.vts`;
//! * `.vtp` — one polyline per valid fiber (points fiber after fiber), cell data `fiber_no`.
//!
//! The grid orderings put the points level after level (x fastest), while the file holds them
//! fiber after fiber; points are therefore read in chunks of consecutive levels: for every
//! fiber one read of the chunk's points. Memory: one chunk of at most [`CHUNK_POINTS`] points
//! (48 MiB), one validity flag per fiber, one text line; the file is read four times for
//! `.vtu` (validity, orientation, directions, points), twice for the others.

use super::{RandomReader, ToolError, is_invalid};
use myomesh_proto::atomic::AtomicFile;
use myomesh_proto::volume::min_corner_det;
use std::io::{self, Write};
use std::path::Path;

/// Points read at once (≥ two levels of all fibers are read regardless).
pub const CHUNK_POINTS: usize = 1 << 21;

/// What was written: points and cells (lines for `.vtp`).
pub type Written = (usize, usize);

/// Writes `input`'s fibers to `output` by its extension (see the module docs).
pub fn to_vtk(input: &Path, output: &Path) -> Result<Written, ToolError> {
    let mut r = RandomReader::open(input)?;
    let valid = validity(&mut r)?;
    let ext = super::export::extension(output);
    let mut file = AtomicFile::create(output).map_err(|e| ToolError::io(output, e))?;
    let w = file.writer();
    let written = match ext.as_str() {
        "vts" => vts(&mut r, &valid, w, output)?,
        "vtu" => vtu(&mut r, &valid, w, output)?,
        "vtp" => vtp(&mut r, &valid, w, output)?,
        other => {
            return Err(ToolError::Input(format!(
                "to-vtk writes .vts, .vtu or .vtp, not {other:?} ({})",
                output.display()
            )));
        }
    };
    file.commit().map_err(|e| ToolError::io(output, e))?;
    Ok(written)
}

fn validity(r: &mut RandomReader) -> Result<Vec<bool>, ToolError> {
    let l = r.layout();
    let mut fiber = Vec::new();
    let mut valid = Vec::with_capacity(l.nx * l.ny);
    for f in 0..l.nx * l.ny {
        r.read_fibers(f, 1, &mut fiber)?;
        valid.push(!is_invalid(&fiber));
    }
    Ok(valid)
}

/// What [`chunks`] calls per chunk: (first level k0, levels, points).
type ChunkFn<'a> = dyn FnMut(usize, usize, &[[f64; 3]]) -> Result<(), ToolError> + 'a;

/// Calls `each(k0, levels, points)` for consecutive chunks of levels, where
/// `points[(k − k0)·nx·ny + j·nx + i]` holds point k of fiber (i, j) for k in k0..k0 + levels;
/// with `overlap` the next chunk starts at the last level of this one (cells need both
/// their levels).
fn chunks(
    r: &mut RandomReader,
    chunk_points: usize,
    overlap: bool,
    each: &mut ChunkFn<'_>,
) -> Result<(), ToolError> {
    let l = r.layout();
    let (nf, np) = (l.nx * l.ny, l.n_points);
    let per = (chunk_points / nf.max(1)).clamp(2, np.max(2));
    let (mut k0, mut buf, mut seg) = (0, Vec::new(), Vec::new());
    while k0 < np {
        let levels = per.min(np - k0);
        buf.clear();
        buf.resize(levels * nf, [0.0; 3]);
        for f in 0..nf {
            r.read_points(f, k0, levels, &mut seg)?;
            for (k, p) in seg.iter().enumerate() {
                buf[k * nf + f] = *p;
            }
        }
        each(k0, levels, &buf)?;
        if k0 + levels >= np {
            break;
        }
        k0 += if overlap && levels > 1 { levels - 1 } else { levels };
    }
    Ok(())
}

fn header(w: &mut dyn Write, kind: &str) -> io::Result<()> {
    writeln!(w, r#"<?xml version="1.0"?>"#)?;
    writeln!(
        w,
        r#"<VTKFile type="{kind}" version="1.0" byte_order="LittleEndian" header_type="UInt64">"#
    )
}

fn array_open(w: &mut dyn Write, ty: &str, name: &str, comps: usize) -> io::Result<()> {
    writeln!(
        w,
        r#"        <DataArray type="{ty}" Name="{name}" NumberOfComponents="{comps}" format="ascii">"#
    )
}

fn array_close(w: &mut dyn Write) -> io::Result<()> {
    writeln!(w, "        </DataArray>")
}

/// Integers, six per line.
fn ints(w: &mut dyn Write, values: impl Iterator<Item = i64>) -> io::Result<()> {
    let mut line = String::new();
    for (n, v) in values.enumerate() {
        if n % 6 == 0 && n > 0 {
            line.push('\n');
            w.write_all(line.as_bytes())?;
            line.clear();
        }
        if n % 6 == 0 {
            line.push_str("          ");
        } else {
            line.push(' ');
        }
        line.push_str(&v.to_string());
    }
    if !line.is_empty() {
        line.push('\n');
        w.write_all(line.as_bytes())?;
    }
    Ok(())
}

/// One 3-vector per line, shortest round-trip (exponent form outside 1e-5..1e16).
fn vector(w: &mut dyn Write, p: [f64; 3]) -> io::Result<()> {
    let f = |v: f64| {
        if v == 0.0 || (1e-5..1e16).contains(&v.abs()) { format!("{v}") } else { format!("{v:e}") }
    };
    writeln!(w, "          {} {} {}", f(p[0]), f(p[1]), f(p[2]))
}

fn point_data(
    w: &mut dyn Write,
    nx: usize,
    nf: usize,
    np: usize,
    valid: &[bool],
) -> io::Result<()> {
    writeln!(w, "      <PointData>")?;
    array_open(w, "Int32", "fiber_no", 1)?;
    ints(w, (0..np * nf).map(|q| (q % nf) as i64))?;
    array_close(w)?;
    array_open(w, "Int32", "valid", 1)?;
    ints(w, (0..np * nf).map(|q| i64::from(valid[q % nf])))?;
    array_close(w)?;
    let _ = nx;
    writeln!(w, "      </PointData>")
}

fn points(r: &mut RandomReader, w: &mut dyn Write) -> Result<(), ToolError> {
    let io = io_err(r);
    writeln!(w, "      <Points>").map_err(&io)?;
    array_open(w, "Float64", "Points", 3).map_err(&io)?;
    chunks(r, CHUNK_POINTS, false, &mut |_, _, pts| {
        pts.iter().try_for_each(|&p| vector(w, p)).map_err(&io)
    })?;
    array_close(w).map_err(&io)?;
    writeln!(w, "      </Points>").map_err(&io)
}

fn io_err(r: &RandomReader) -> impl Fn(io::Error) -> ToolError + use<> {
    let l = r.layout();
    let name = format!("the VTK output of {} × {} fibers", l.nx, l.ny);
    move |e| ToolError::io(Path::new(&name), e)
}

fn vts(
    r: &mut RandomReader,
    valid: &[bool],
    w: &mut dyn Write,
    out: &Path,
) -> Result<Written, ToolError> {
    let l = r.layout();
    let (nx, ny, np) = (l.nx, l.ny, l.n_points);
    let io = |e| ToolError::io(out, e);
    let extent = format!("0 {} 0 {} 0 {}", nx - 1, ny - 1, np - 1);
    header(w, "StructuredGrid").map_err(io)?;
    writeln!(w, r#"  <StructuredGrid WholeExtent="{extent}">"#).map_err(io)?;
    writeln!(w, r#"    <Piece Extent="{extent}">"#).map_err(io)?;
    point_data(w, nx, nx * ny, np, valid).map_err(io)?;
    points(r, w)?;
    writeln!(w, "    </Piece>\n  </StructuredGrid>\n</VTKFile>").map_err(io)?;
    Ok((nx * ny * np, (nx - 1).max(1) * (ny - 1).max(1) * (np - 1).max(1)))
}

/// The cells (i, j) of one level whose four fibers are valid, in (j, i) order.
fn level_cells(nx: usize, ny: usize, valid: &[bool]) -> Vec<(usize, usize)> {
    let ok = |i: usize, j: usize| valid[j * nx + i];
    let mut cells = Vec::new();
    for j in 0..ny.saturating_sub(1) {
        for i in 0..nx.saturating_sub(1) {
            if ok(i, j) && ok(i + 1, j) && ok(i, j + 1) && ok(i + 1, j + 1) {
                cells.push((i, j));
            }
        }
    }
    cells
}

/// VTK corner order (a, b, c) of a linear hexahedron; `flip` mirrors a.
fn corners(flip: bool) -> [[usize; 3]; 8] {
    let mut c = [[0; 3]; 8];
    for (v, l) in myomesh_proto::volume::VTK_HEX27_LOCAL[..8].iter().enumerate() {
        let a = usize::from(l[0] / 2);
        c[v] = [if flip { 1 - a } else { a }, usize::from(l[1] / 2), usize::from(l[2] / 2)];
    }
    c
}

fn vtu(
    r: &mut RandomReader,
    valid: &[bool],
    w: &mut dyn Write,
    out: &Path,
) -> Result<Written, ToolError> {
    let l = r.layout();
    let (nx, ny, np) = (l.nx, l.ny, l.n_points);
    let nf = nx * ny;
    if nx < 2 || ny < 2 || np < 2 {
        return Err(ToolError::Input(format!(
            "hexahedra need at least 2 × 2 fibers of 2 points, the file has {nx} × {ny} × {np}"
        )));
    }
    let cells = level_cells(nx, ny, valid);
    let n_cells = cells.len() * (np - 1);
    // Majority orientation, then the fiber directions, both a chunk of levels at a time.
    let straight = corners(false);
    let mut negative = 0usize;
    let mut dirs: Vec<[f64; 3]> = Vec::new();
    let count_and_direct = |k0: usize,
                            levels: usize,
                            pts: &[[f64; 3]],
                            dirs: &mut Vec<[f64; 3]>,
                            negative: &mut usize| {
        let at = |i: usize, j: usize, k: usize| pts[(k - k0) * nf + j * nx + i];
        for k in k0..k0 + levels - 1 {
            for &(i, j) in &cells {
                let nodes: Vec<[f64; 3]> =
                    straight.iter().map(|c| at(i + c[0], j + c[1], k + c[2])).collect();
                let idx: Vec<u32> = (0..8).collect();
                if min_corner_det(&nodes, &idx) < 0.0 {
                    *negative += 1;
                }
                dirs.push(direction(&nodes));
            }
        }
    };
    let io = |e| ToolError::io(out, e);
    header(w, "UnstructuredGrid").map_err(io)?;
    writeln!(w, "  <UnstructuredGrid>").map_err(io)?;
    writeln!(w, r#"    <Piece NumberOfPoints="{}" NumberOfCells="{n_cells}">"#, nf * np)
        .map_err(io)?;
    point_data(w, nx, nf, np, valid).map_err(io)?;
    writeln!(w, "      <CellData>").map_err(io)?;
    array_open(w, "Float64", "fiber_direction", 3).map_err(io)?;
    chunks(r, CHUNK_POINTS, true, &mut |k0, levels, pts| {
        dirs.clear();
        count_and_direct(k0, levels, pts, &mut dirs, &mut negative);
        dirs.iter().try_for_each(|&d| vector(w, d)).map_err(io)
    })?;
    array_close(w).map_err(io)?;
    array_open(w, "Int32", "group", 1).map_err(io)?;
    ints(w, std::iter::repeat_n(0, n_cells)).map_err(io)?;
    array_close(w).map_err(io)?;
    writeln!(w, "      </CellData>").map_err(io)?;
    points(r, w)?;
    let order = corners(2 * negative > n_cells);
    writeln!(w, "      <Cells>").map_err(io)?;
    array_open(w, "Int64", "connectivity", 1).map_err(io)?;
    for k in 0..np - 1 {
        for &(i, j) in &cells {
            let mut line = String::from("          ");
            for (v, c) in order.iter().enumerate() {
                if v > 0 {
                    line.push(' ');
                }
                line.push_str(&((k + c[2]) * nf + (j + c[1]) * nx + i + c[0]).to_string());
            }
            line.push('\n');
            w.write_all(line.as_bytes()).map_err(io)?;
        }
    }
    array_close(w).map_err(io)?;
    array_open(w, "Int64", "offsets", 1).map_err(io)?;
    ints(w, (1..=n_cells as i64).map(|c| 8 * c)).map_err(io)?;
    array_close(w).map_err(io)?;
    array_open(w, "UInt8", "types", 1).map_err(io)?;
    ints(w, std::iter::repeat_n(i64::from(myomesh_proto::vtk::VTK_HEXAHEDRON), n_cells))
        .map_err(io)?;
    array_close(w).map_err(io)?;
    writeln!(w, "      </Cells>\n    </Piece>\n  </UnstructuredGrid>\n</VTKFile>").map_err(io)?;
    Ok((nf * np, n_cells))
}

/// Unit mean of the four edges along c of a cell's corners (VTK order, unflipped).
fn direction(p: &[[f64; 3]]) -> [f64; 3] {
    let mut d = [0.0; 3];
    for (lo, hi) in [(0, 4), (1, 5), (2, 6), (3, 7)] {
        for c in 0..3 {
            d[c] += p[hi][c] - p[lo][c];
        }
    }
    let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    if n > 0.0 { d.map(|v| v / n) } else { [0.0, 0.0, 1.0] }
}

fn vtp(
    r: &mut RandomReader,
    valid: &[bool],
    w: &mut dyn Write,
    out: &Path,
) -> Result<Written, ToolError> {
    let l = r.layout();
    let np = l.n_points;
    let lines: Vec<usize> = (0..valid.len()).filter(|&f| valid[f]).collect();
    let io = |e| ToolError::io(out, e);
    header(w, "PolyData").map_err(io)?;
    writeln!(w, "  <PolyData>").map_err(io)?;
    writeln!(
        w,
        r#"    <Piece NumberOfPoints="{}" NumberOfVerts="0" NumberOfLines="{}" NumberOfStrips="0" NumberOfPolys="0">"#,
        lines.len() * np,
        lines.len()
    )
    .map_err(io)?;
    writeln!(w, "      <CellData>").map_err(io)?;
    array_open(w, "Int32", "fiber_no", 1).map_err(io)?;
    ints(w, lines.iter().map(|&f| f as i64)).map_err(io)?;
    array_close(w).map_err(io)?;
    writeln!(w, "      </CellData>\n      <Points>").map_err(io)?;
    array_open(w, "Float64", "Points", 3).map_err(io)?;
    let mut fiber = Vec::new();
    for &f in &lines {
        r.read_fibers(f, 1, &mut fiber)?;
        fiber.iter().try_for_each(|&p| vector(w, p)).map_err(io)?;
    }
    array_close(w).map_err(io)?;
    writeln!(w, "      </Points>\n      <Lines>").map_err(io)?;
    array_open(w, "Int64", "connectivity", 1).map_err(io)?;
    ints(w, 0..(lines.len() * np) as i64).map_err(io)?;
    array_close(w).map_err(io)?;
    array_open(w, "Int64", "offsets", 1).map_err(io)?;
    ints(w, (1..=lines.len() as i64).map(|c| c * np as i64)).map_err(io)?;
    array_close(w).map_err(io)?;
    writeln!(w, "      </Lines>\n    </Piece>\n  </PolyData>\n</VTKFile>").map_err(io)?;
    Ok((lines.len() * np, lines.len()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::toolbox::test_files;

    #[test]
    fn chunked_levels_equal_the_whole_file() {
        let dir = test_files::TempDir::new("vtk-stream");
        let path = dir.path("g.bin");
        let f = |i: usize, j: usize, k: usize| [i as f64, j as f64 + 0.5, k as f64 * 2.0];
        test_files::write(&path, 5, 4, 7, f);
        for (chunk, overlap) in [(40, true), (40, false), (1 << 20, true)] {
            let mut r = RandomReader::open(&path).unwrap();
            let mut seen = [0usize; 7];
            chunks(&mut r, chunk, overlap, &mut |k0, levels, pts| {
                for k in k0..k0 + levels {
                    seen[k] += 1;
                    for j in 0..4 {
                        for i in 0..5 {
                            assert_eq!(pts[(k - k0) * 20 + j * 5 + i], f(i, j, k));
                        }
                    }
                }
                Ok(())
            })
            .unwrap();
            // Two levels per 40-point chunk: with overlap every inner chunk border is seen twice.
            let want: [usize; 7] = match (chunk, overlap) {
                (40, true) => [1, 2, 2, 2, 2, 2, 1],
                _ => [1; 7],
            };
            assert_eq!(seen, want);
        }
    }
}
