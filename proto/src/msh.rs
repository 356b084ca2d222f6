//! Gmsh MSH 4.1 (ASCII) writer for hexahedral [`VolumeMesh`]es: one volume entity and one
//! physical group per cell group (muscle, tendons, fat), the fiber direction as
//! `$ElementData` "fiber_direction" (3 components per element).
//!
//! Node order (Gmsh's, <https://gmsh.info/doc/texinfo/gmsh.html#Node-ordering>): element type
//! 5 (8-node hexahedron) has VTK's corner order; type 12 (27-node hexahedron) has the corners,
//! then the edges (0,1) (0,3) (0,4) (1,2) (1,5) (2,3) (2,6) (3,7) (4,5) (4,7) (5,6) (6,7),
//! the faces (0,3,2,1) (0,1,5,4) (0,4,7,3) (1,2,6,5) (2,3,7,6) (4,5,6,7) and the centre —
//! [`GMSH_FROM_VTK27`] maps VTK positions to Gmsh positions. Node and element tags are
//! 1-based: node tag = index + 1, element tag = cell index + 1.

use std::io::{self, Write};
use std::path::Path;

use crate::atomic::AtomicFile;
use crate::volume::{HexOrder, VolumeMesh};

/// `GMSH_FROM_VTK27[v]` is the Gmsh position of the node at VTK position v of a 27-node
/// hexahedron.
pub const GMSH_FROM_VTK27: [usize; 27] = [
    0, 1, 2, 3, 4, 5, 6, 7, 8, 11, 13, 9, 16, 18, 19, 17, 10, 12, 14, 15, 22, 23, 21, 24, 20, 25,
    26,
];

/// Gmsh element type of an order.
pub fn element_type(order: HexOrder) -> u32 {
    match order {
        HexOrder::Linear => 5,
        HexOrder::Quadratic => 12,
    }
}

/// Writes `mesh` as MSH 4.1 ASCII (atomically). The mesh must pass [`VolumeMesh::check`].
pub fn write_msh(path: &Path, mesh: &VolumeMesh) -> io::Result<()> {
    mesh.check().map_err(|m| io::Error::new(io::ErrorKind::InvalidInput, m))?;
    let mut file = AtomicFile::create(path)?;
    write_body(file.writer(), mesh)?;
    file.commit()
}

fn write_body(w: &mut dyn Write, mesh: &VolumeMesh) -> io::Result<()> {
    writeln!(w, "$MeshFormat\n4.1 0 8\n$EndMeshFormat")?;
    writeln!(w, "$PhysicalNames\n{}", mesh.groups.len())?;
    for (g, group) in mesh.groups.iter().enumerate() {
        writeln!(w, "3 {} \"{}\"", g + 1, group.name)?;
    }
    writeln!(w, "$EndPhysicalNames")?;
    // Entities: one volume per group, tagged g + 1 with physical group g + 1.
    let (lo, hi) = bounds(&mesh.points);
    writeln!(w, "$Entities\n0 0 0 {}", mesh.groups.len())?;
    for g in 0..mesh.groups.len() {
        writeln!(
            w,
            "{} {} {} {} {} {} {} 1 {} 0",
            g + 1,
            num(lo[0]),
            num(lo[1]),
            num(lo[2]),
            num(hi[0]),
            num(hi[1]),
            num(hi[2]),
            g + 1
        )?;
    }
    writeln!(w, "$EndEntities")?;
    // All nodes in one block on the first volume (elements of other volumes may use them).
    let n = mesh.points.len();
    writeln!(w, "$Nodes\n1 {n} 1 {n}\n3 1 0 {n}")?;
    for t in 1..=n {
        writeln!(w, "{t}")?;
    }
    for p in &mesh.points {
        writeln!(w, "{} {} {}", num(p[0]), num(p[1]), num(p[2]))?;
    }
    writeln!(w, "$EndNodes")?;
    let cells = mesh.n_cells();
    let ty = element_type(mesh.order);
    writeln!(w, "$Elements\n{} {cells} 1 {cells}", mesh.groups.len())?;
    let mut gmsh = vec![0u32; mesh.order.nodes()];
    for (g, group) in mesh.groups.iter().enumerate() {
        writeln!(w, "3 {} {ty} {}", g + 1, group.count)?;
        for c in group.first..group.first + group.count {
            let vtk = mesh.cell(c);
            match mesh.order {
                HexOrder::Linear => gmsh.copy_from_slice(vtk),
                HexOrder::Quadratic => {
                    for (v, &node) in vtk.iter().enumerate() {
                        gmsh[GMSH_FROM_VTK27[v]] = node;
                    }
                }
            }
            write!(w, "{}", c + 1)?;
            for node in &gmsh {
                write!(w, " {}", node + 1)?;
            }
            writeln!(w)?;
        }
    }
    writeln!(w, "$EndElements")?;
    writeln!(w, "$ElementData\n1\n\"fiber_direction\"\n1\n0.0\n3\n0\n3\n{cells}")?;
    for (c, d) in mesh.fiber_direction.iter().enumerate() {
        writeln!(w, "{} {} {} {}", c + 1, num(d[0]), num(d[1]), num(d[2]))?;
    }
    writeln!(w, "$EndElementData")
}

/// Shortest round-trip representation (Rust's `{:?}` of an f64 is that, e.g. `1.0`, `1e-7`).
pub(crate) fn num(v: f64) -> String {
    format!("{v:?}")
}

pub(crate) fn bounds(points: &[[f64; 3]]) -> ([f64; 3], [f64; 3]) {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in points {
        for d in 0..3 {
            lo[d] = lo[d].min(p[d]);
            hi[d] = hi[d].max(p[d]);
        }
    }
    if points.is_empty() {
        return ([0.0; 3], [0.0; 3]);
    }
    (lo, hi)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gmsh_positions_are_a_permutation_keeping_corners_and_centre() {
        let mut seen = [false; 27];
        for &g in &GMSH_FROM_VTK27 {
            assert!(!seen[g]);
            seen[g] = true;
        }
        assert_eq!(GMSH_FROM_VTK27[..8], [0, 1, 2, 3, 4, 5, 6, 7]);
        // VTK edge 11 is (3,0) = Gmsh edge 9 (0,3); VTK face 24 (c = 0) is Gmsh face 20.
        assert_eq!((GMSH_FROM_VTK27[11], GMSH_FROM_VTK27[24]), (9, 20));
    }
}
