//! Files of the layers, each written atomically by the proto writers.
//!
//! * Tendon tube `<name>.vts` / `<name>.bin`: as the muscle's `mesh.vts` / `mesh.bin`
//!   ([`crate::output`]): a structured grid with `scaled_jacobian` and `aspect_ratio`, and a
//!   version-2 fiber file whose "fiber" (i, j) is the vertical node line, index j·nx + i.
//! * Fat layer `<stem>.vts` / `<stem>.bin`: the (S+1) × (L+1) × nz grid of
//!   [`FatMesh::closed_grid`] (the periodic s direction with the seam node repeated at s = S,
//!   so the structured grid closes); the `.bin` has the fat file layout of the original
//!   (ref §4.5, §1.6): version-2 header with nx = S+1, ny = L+1, n_points = nz, "fiber"
//!   (i = s, j = l) at index j·nx + i, its nz points (z fastest) at byte
//!   72 + ((j·nx + i)·nz + k)·24.

use super::LayerError;
use super::fat::FatMesh;
use super::tendon::TendonMesh;
use crate::output;
use myomesh_proto::fibers::{FiberHeader, FiberWriter};
use myomesh_proto::vtk::{self, NamedField};
use std::path::{Path, PathBuf};

/// Writes every tube of `tendon` into `dir` as `<tube name>.vts` and `<tube name>.bin`;
/// returns the paths in the order written.
pub fn write_tendon(
    dir: &Path,
    tendon: &TendonMesh,
    timestamp: i32,
) -> Result<Vec<PathBuf>, LayerError> {
    let mut written = Vec::new();
    for tube in &tendon.tubes {
        let vts = dir.join(format!("{}.vts", tube.name));
        output::write_vts(&vts, &tube.mesh, &tube.elements).map_err(io(&vts))?;
        written.push(vts);
        let bin = dir.join(format!("{}.bin", tube.name));
        output::write_mesh_bin(&bin, &tube.mesh, timestamp).map_err(io(&bin))?;
        written.push(bin);
    }
    Ok(written)
}

/// Writes the fat layer into `dir` as `<stem>.vts` and `<stem>.bin` (see the module
/// documentation); returns the paths in the order written.
pub fn write_fat(
    dir: &Path,
    stem: &str,
    fat: &FatMesh,
    timestamp: i32,
) -> Result<Vec<PathBuf>, LayerError> {
    let grid = fat.closed_grid();
    let vts = dir.join(format!("{stem}.vts"));
    let points: Vec<[f64; 3]> = grid.nodes.iter().map(|p| [p.x, p.y, p.z]).collect();
    let layer: Vec<i32> = (0..grid.nodes.len()).map(|q| ((q / grid.nx) % grid.ny) as i32).collect();
    let aspect: Vec<f64> =
        fat.elements.aspect_ratio.iter().map(|&a| if a.is_finite() { a } else { -1.0 }).collect();
    vtk::write_structured_grid(
        &vts,
        [grid.nx, grid.ny, grid.nz],
        &points,
        &[NamedField::ints("layer", &layer)],
        &[
            NamedField::scalars("scaled_jacobian", &fat.elements.scaled_jacobian),
            NamedField::scalars("aspect_ratio", &aspect),
        ],
    )
    .map_err(io(&vts))?;
    let bin = dir.join(format!("{stem}.bin"));
    write_fat_bin(&bin, fat, timestamp).map_err(io(&bin))?;
    Ok(vec![vts, bin])
}

fn write_fat_bin(path: &Path, fat: &FatMesh, timestamp: i32) -> std::io::Result<()> {
    let header = FiberHeader::version2(fat.ns + 1, fat.nl, fat.nz, timestamp);
    let mut w = FiberWriter::create(path, header).map_err(std::io::Error::other)?;
    let mut fiber = Vec::with_capacity(fat.nz);
    for l in 0..fat.nl {
        for s in 0..=fat.ns {
            fiber.clear();
            fiber.extend((0..fat.nz).map(|k| {
                let p = fat.node(s, l, k);
                [p.x, p.y, p.z]
            }));
            w.write_fiber(&fiber).map_err(std::io::Error::other)?;
        }
    }
    w.finish().map_err(std::io::Error::other)
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> LayerError + '_ {
    move |error| LayerError::Io { path: path.to_path_buf(), error }
}
