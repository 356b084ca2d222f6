//! Mesh and VTK exports: the fiber grid as `.vts` (structured) or `.vtu` (hexahedra between
//! neighbouring fibers), and structured node grids (sampled 3D meshes, [`crate::stack::HexMesh`])
//! as [`VolumeMesh`]es for `.vtu`, Gmsh `.msh` 4.1 and Abaqus `.inp`.
//!
//! Orientation: a structured grid's cells are positively oriented only if its (i, j, k)
//! directions form a right-handed frame; fiber files are often mirrored (e.g. after
//! `reverse-x`). [`volume_mesh`] measures the majority orientation and, if it is negative,
//! mirrors the local a direction of every cell (node (a, b, c) ↦ (max − a, b, c)), which makes
//! the Jacobians positive without moving any point.

use super::ToolError;
use myomesh_proto::volume::{CellGroup, HexOrder, VTK_HEX27_LOCAL, VolumeMesh, min_corner_det};
use myomesh_proto::vtk;
use std::path::Path;

/// A structured grid of nodes, index (k·ny + j)·nx + i.
#[derive(Debug, Clone, Copy)]
pub struct Grid<'a> {
    pub dims: [usize; 3],
    pub nodes: &'a [[f64; 3]],
}

/// The hexahedra of a structured grid as a [`VolumeMesh`] of one group `name`: linear cells
/// between neighbouring nodes, or quadratic ones over 2 × 2 × 2 node intervals (odd node
/// counts needed). `skip(i, j)` leaves out every cell touching node column (i, j) (invalid
/// fibers). Cells are oriented positively by the majority rule of the module docs.
pub fn volume_mesh(
    grid: Grid,
    order: HexOrder,
    name: &str,
    skip: &dyn Fn(usize, usize) -> bool,
) -> Result<VolumeMesh, ToolError> {
    let [nx, ny, nz] = grid.dims;
    let span = if order == HexOrder::Quadratic { 2 } else { 1 };
    if dims_bad(grid.dims, span) {
        return Err(ToolError::Input(format!(
            "a {} mesh needs {} nodes per direction, the grid has {nx} × {ny} × {nz}",
            if span == 2 { "quadratic" } else { "linear" },
            if span == 2 { "an odd number ≥ 3 of" } else { "at least 2" }
        )));
    }
    let idx = |i: usize, j: usize, k: usize| ((k * ny + j) * nx + i) as u32;
    let nodes_per = order.nodes();
    let build = |flip: bool| {
        let mut cells = Vec::new();
        let mut dirs = Vec::new();
        for k in (0..nz - 1).step_by(span) {
            for j in (0..ny - 1).step_by(span) {
                for i in (0..nx - 1).step_by(span) {
                    if (0..=span).any(|b| (0..=span).any(|a| skip(i + a, j + b))) {
                        continue;
                    }
                    for l in &VTK_HEX27_LOCAL[..nodes_per] {
                        let l = l.map(|v| v as usize * span / 2);
                        let a = if flip { span - l[0] } else { l[0] };
                        cells.push(idx(i + a, j + l[1], k + l[2]));
                    }
                    dirs.push(direction(grid.nodes, i, j, k, span, &idx));
                }
            }
        }
        (cells, dirs)
    };
    let (cells, dirs) = build(false);
    let negative = cells.chunks(nodes_per).filter(|c| min_corner_det(grid.nodes, c) < 0.0).count();
    let (cells, fiber_direction) =
        if 2 * negative > cells.len() / nodes_per { build(true) } else { (cells, dirs) };
    let count = cells.len() / nodes_per;
    Ok(VolumeMesh {
        points: grid.nodes.to_vec(),
        order,
        cells,
        groups: vec![CellGroup { name: name.into(), first: 0, count }],
        fiber_direction,
    })
}

fn dims_bad(dims: [usize; 3], span: usize) -> bool {
    dims.iter().any(|&d| d < 2 || (span == 2 && (d < 3 || d % 2 == 0)))
}

/// Unit mean direction of the cell's edges along k.
fn direction(
    nodes: &[[f64; 3]],
    i: usize,
    j: usize,
    k: usize,
    span: usize,
    idx: &dyn Fn(usize, usize, usize) -> u32,
) -> [f64; 3] {
    let mut d = [0.0; 3];
    for b in [0, span] {
        for a in [0, span] {
            let (p, q) =
                (nodes[idx(i + a, j + b, k) as usize], nodes[idx(i + a, j + b, k + span) as usize]);
            for c in 0..3 {
                d[c] += q[c] - p[c];
            }
        }
    }
    let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    if n > 0.0 { d.map(|v| v / n) } else { [0.0, 0.0, 1.0] }
}

/// Writes the fibers of `input` as `.vts` (structured grid of nx × ny × points, point data
/// `fiber_no` = j·nx + i and `valid`), `.vtu` (linear hexahedra between neighbouring
/// fibers' points, cells touching invalid fibers left out, cell data `fiber_direction`,
/// point data as for `.vts`) or `.vtp` (one polyline per valid fiber), streamed with bounded
/// memory ([`super::vtk_stream`]). Returns (points, cells).
pub fn fibers_to_vtk(input: &Path, output: &Path) -> Result<(usize, usize), ToolError> {
    super::vtk_stream::to_vtk(input, output)
}

/// Writes a volume mesh by the output's extension: `.vtu`, `.msh` (Gmsh 4.1), `.inp` or
/// `.xdmf` (with raw binary data files, [`myomesh_proto::xdmf`]).
pub fn write_mesh(output: &Path, mesh: &VolumeMesh) -> Result<(), ToolError> {
    let io = |e| ToolError::io(output, e);
    match extension(output).as_str() {
        "vtu" => vtk::write_volume_vtu(output, mesh, &[]).map_err(io),
        "msh" => myomesh_proto::msh::write_msh(output, mesh).map_err(io),
        "inp" => myomesh_proto::inp::write_inp(output, mesh).map_err(io),
        "xdmf" => myomesh_proto::xdmf::write_xdmf(output, mesh).map_err(io),
        other => Err(ToolError::Input(format!(
            "mesh formats are .vtu, .msh, .inp and .xdmf, not {other:?} ({})",
            output.display()
        ))),
    }
}

/// What [`write_sampled`] wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SampledInfo {
    pub subdomains: usize,
    /// Nodes per direction (single subdomain), else zeros.
    pub dims: [usize; 3],
    pub cells: usize,
    /// Cells whose Jacobian is not positive somewhere (inverted input cells).
    pub non_positive: usize,
}

/// A further part of a sampled mesh: its group name (`tendon_distal`, `fat`, …) and its
/// structured grid in fiber-file layout — a tendon tube's or the fat layer's `.bin` written
/// by `layers` (node (i, j, k) = point k of "fiber" (i, j)), or any fiber file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PartFile {
    pub name: String,
    pub path: std::path::PathBuf,
}

/// Samples `input` ([`super::sample::sample`]) and writes `output`: `.json` (the
/// partitioned meshes for an OpenDiHu settings file) or, for one subdomain, a mesh format of
/// [`write_mesh`].
pub fn write_sampled(
    input: &Path,
    params: &super::sample::SampleParams,
    output: &Path,
) -> Result<SampledInfo, ToolError> {
    write_sampled_parts(input, params, &[], output)
}

/// As [`write_sampled`] for one subdomain, the muscle (group `muscle`) followed by `parts`,
/// each sampled with the same strides and order and oriented on its own, one group each
/// (physical groups in `.msh`, `ELSET`s in `.inp`, cell data `group` in `.vtu`/`.xdmf`).
/// The parts keep their own nodes (the meshes are not merged where they touch).
pub fn write_sampled_parts(
    input: &Path,
    params: &super::sample::SampleParams,
    parts: &[PartFile],
    output: &Path,
) -> Result<SampledInfo, ToolError> {
    let meshes = super::sample::sample(input, params)?;
    let n = meshes.meshes.len();
    if extension(output) == "json" {
        if !parts.is_empty() {
            return Err(ToolError::Input(
                "tendon and fat parts go into .vtu, .msh, .inp or .xdmf, not the partitioned .json"
                    .into(),
            ));
        }
        myomesh_proto::atomic::write_file(output, meshes.to_json().as_bytes())
            .map_err(|e| ToolError::io(output, e))?;
        return Ok(SampledInfo { subdomains: n, dims: [0; 3], cells: 0, non_positive: 0 });
    }
    if n != 1 {
        return Err(ToolError::Input(format!(
            "{n} subdomains are written as .json (one entry per subdomain), not {}",
            output.display()
        )));
    }
    let m = &meshes.meshes[0];
    let dims = [m.indices[0].len(), m.indices[1].len(), m.indices[2].len()];
    let order = if params.quadratic { HexOrder::Quadratic } else { HexOrder::Linear };
    let mut mesh =
        volume_mesh(Grid { dims, nodes: &m.node_positions }, order, "muscle", &|_, _| false)?;
    let single = super::sample::SampleParams { subdomains: [1, 1, 1], ..*params };
    for part in parts {
        let context = |e: ToolError| {
            ToolError::Input(format!("part {} ({}): {e}", part.name, part.path.display()))
        };
        let p = super::sample::sample(&part.path, &single).map_err(context)?;
        let pm = &p.meshes[0];
        let pd = [pm.indices[0].len(), pm.indices[1].len(), pm.indices[2].len()];
        let grid = Grid { dims: pd, nodes: &pm.node_positions };
        let part_mesh = volume_mesh(grid, order, &part.name, &|_, _| false).map_err(context)?;
        mesh.append(part_mesh).map_err(ToolError::Input)?;
    }
    write_mesh(output, &mesh)?;
    Ok(SampledInfo {
        subdomains: 1,
        dims,
        cells: mesh.n_cells(),
        non_positive: mesh.non_positive_cells(),
    })
}

/// The lower-case extension of a path ("" if none).
pub fn extension(path: &Path) -> String {
    path.extension().map(|e| e.to_string_lossy().to_lowercase()).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(n: [usize; 3], mirror: bool) -> Vec<[f64; 3]> {
        let mut v = Vec::new();
        for k in 0..n[2] {
            for j in 0..n[1] {
                for i in 0..n[0] {
                    let x = if mirror { -(i as f64) } else { i as f64 };
                    v.push([x + 0.1 * j as f64, j as f64, 0.5 * k as f64 + 0.01 * i as f64]);
                }
            }
        }
        v
    }

    #[test]
    fn mirrored_grids_get_positive_cells_of_both_orders() {
        for mirror in [false, true] {
            let nodes = grid([5, 3, 7], mirror);
            for order in [HexOrder::Linear, HexOrder::Quadratic] {
                let g = Grid { dims: [5, 3, 7], nodes: &nodes };
                let m = volume_mesh(g, order, "muscle", &|_, _| false).unwrap();
                m.check().unwrap();
                assert_eq!(m.non_positive_cells(), 0);
                let cells = if order == HexOrder::Linear { 4 * 2 * 6 } else { 2 * 3 };
                assert_eq!(m.n_cells(), cells);
                assert!(m.fiber_direction.iter().all(|d| d[2] > 0.99));
            }
        }
    }

    #[test]
    fn quadratic_nodes_sit_where_vtk_expects_them() {
        let nodes = grid([3, 3, 3], false);
        let g = Grid { dims: [3, 3, 3], nodes: &nodes };
        let m = volume_mesh(g, HexOrder::Quadratic, "muscle", &|_, _| false).unwrap();
        // Edge node 8 is the midpoint of corners 0 and 1 on this affine grid; 26 the centre.
        let p = |v: usize| m.points[m.cell(0)[v] as usize];
        for d in 0..3 {
            assert!((p(8)[d] - 0.5 * (p(0)[d] + p(1)[d])).abs() < 1e-12);
            assert!((p(26)[d] - 0.5 * (p(0)[d] + p(6)[d])).abs() < 1e-12);
            assert!((p(20)[d] - 0.5 * (p(0)[d] + p(7)[d])).abs() < 1e-12);
        }
    }
}
