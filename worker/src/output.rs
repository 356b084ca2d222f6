//! Stage `output`: the files of a `mesh3d` run, each written atomically.
//!
//! * `mesh.vts` — VTK structured grid of Ω_M with point data `slice` and cell data
//!   `scaled_jacobian`, `aspect_ratio` (ParaView).
//! * `mesh.bin` — the mesh as an OpenDiHu fiber file with a version-2 header: every vertical
//!   node line (i, j) is one "fiber" of nz points, fiber index j·nx + i (reference §1, as the
//!   original's serial `create_mesh.py` writes it).
//! * `quality.json` — the [`MeshReport`].

use crate::quality::ElementQuality;
use crate::stack::HexMesh;
use myomesh_proto::fibers::{FiberHeader, FiberWriter};
use myomesh_proto::quality::MeshReport;
use myomesh_proto::vtk::{self, Field, NamedField};
use std::io;
use std::path::{Path, PathBuf};

/// The files written, in the order written.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Written {
    pub files: Vec<PathBuf>,
}

/// The timestamp for `.bin` headers: the given one, else `SOURCE_DATE_EPOCH`, else now.
pub fn timestamp(given: Option<i64>) -> i32 {
    let t = given
        .or_else(|| std::env::var("SOURCE_DATE_EPOCH").ok().and_then(|s| s.trim().parse().ok()))
        .unwrap_or_else(|| {
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_secs() as i64)
        });
    t.clamp(0, i64::from(i32::MAX)) as i32
}

/// Writes the mesh as a VTK structured grid with its element quality.
pub fn write_vts(path: &Path, mesh: &HexMesh, elements: &ElementQuality) -> io::Result<()> {
    let points: Vec<[f64; 3]> = mesh.nodes.iter().map(|p| [p.x, p.y, p.z]).collect();
    let slice: Vec<i32> = (0..mesh.nodes.len()).map(|q| (q / (mesh.nx * mesh.ny)) as i32).collect();
    vtk::write_structured_grid(
        path,
        [mesh.nx, mesh.ny, mesh.nz],
        &points,
        &[NamedField { name: "slice", field: Field::Ints(&slice) }],
        &[
            NamedField {
                name: "scaled_jacobian",
                field: Field::Scalars(&elements.scaled_jacobian),
            },
            NamedField {
                name: "aspect_ratio",
                field: Field::Scalars(&finite(&elements.aspect_ratio)),
            },
        ],
    )
}

/// VTK readers choke on infinities: degenerate elements' aspect ratio is written as −1.
fn finite(v: &[f64]) -> Vec<f64> {
    v.iter().map(|&x| if x.is_finite() { x } else { -1.0 }).collect()
}

/// Writes the mesh's vertical node lines as a version-2 fiber file.
pub fn write_mesh_bin(path: &Path, mesh: &HexMesh, timestamp: i32) -> io::Result<()> {
    let header = FiberHeader::version2(mesh.nx, mesh.ny, mesh.nz, timestamp);
    let mut w = FiberWriter::create(path, header).map_err(io::Error::other)?;
    let mut fiber = Vec::with_capacity(mesh.nz);
    for j in 0..mesh.ny {
        for i in 0..mesh.nx {
            fiber.clear();
            fiber.extend((0..mesh.nz).map(|k| {
                let p = mesh.node(i, j, k);
                [p.x, p.y, p.z]
            }));
            w.write_fiber(&fiber).map_err(io::Error::other)?;
        }
    }
    w.finish().map_err(io::Error::other)
}

/// Writes `quality.json`.
pub fn write_report(path: &Path, report: &MeshReport) -> io::Result<()> {
    myomesh_proto::atomic::write_file(path, report.to_json().as_bytes())
}

/// Writes a fiber grid as an OpenDiHu `.bin` with a version-2 header (invalid fibers as
/// all-zero points, the format's convention).
pub fn write_fibers_bin(
    path: &Path,
    grid: &crate::fibers::FiberGrid,
    timestamp: i32,
) -> io::Result<()> {
    let header = FiberHeader::version2(grid.nx, grid.ny, grid.n_points, timestamp);
    let mut w = FiberWriter::create(path, header).map_err(io::Error::other)?;
    let mut buf = Vec::with_capacity(grid.n_points);
    for j in 0..grid.ny {
        for i in 0..grid.nx {
            buf.clear();
            buf.extend(grid.fiber(i, j).iter().map(|p| [p.x, p.y, p.z]));
            w.write_fiber(&buf).map_err(io::Error::other)?;
        }
    }
    w.finish().map_err(io::Error::other)
}

/// Code of a termination in `fibers.vtp`: 0 reached the end plane, 1 left the domain,
/// 2 max steps, 3 stagnation, 4 invalid gradient, 5 completed from neighbours, −1 not traced
/// (surface or interpolated fibers).
pub fn termination_code(t: crate::trace::Termination) -> i32 {
    use crate::trace::Termination::*;
    match t {
        ReachedEnd => 0,
        LeftDomain => 1,
        MaxSteps => 2,
        Stagnation => 3,
        InvalidGradient => 4,
        Completed => 5,
    }
}

/// Writes the fibers as VTK polylines with per-line data `fiber` (index j·nx + i), `valid`,
/// and `termination_down`/`termination_up` (see [`termination_code`]; `codes[f]` per fiber).
pub fn write_fibers_vtp(
    path: &Path,
    grid: &crate::fibers::FiberGrid,
    codes: &[(i32, i32)],
) -> io::Result<()> {
    let lines: Vec<Vec<[f64; 3]>> = (0..grid.nx * grid.ny)
        .map(|f| {
            grid.points[f * grid.n_points..(f + 1) * grid.n_points]
                .iter()
                .map(|p| [p.x, p.y, p.z])
                .collect()
        })
        .collect();
    let index: Vec<i32> = (0..lines.len() as i32).collect();
    let valid: Vec<i32> = grid.valid.iter().map(|&v| i32::from(v)).collect();
    let down: Vec<i32> = codes.iter().map(|c| c.0).collect();
    let up: Vec<i32> = codes.iter().map(|c| c.1).collect();
    vtk::write_polylines(
        path,
        &lines,
        &[
            NamedField { name: "fiber", field: Field::Ints(&index) },
            NamedField { name: "valid", field: Field::Ints(&valid) },
            NamedField { name: "termination_down", field: Field::Ints(&down) },
            NamedField { name: "termination_up", field: Field::Ints(&up) },
        ],
        &[],
    )
}
