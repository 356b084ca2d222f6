//! Abaqus `.inp` writer for hexahedral [`VolumeMesh`]es: `*NODE`, `*ELEMENT` blocks with one
//! `ELSET` per cell group (upper-cased names: `MUSCLE`, `TENDON_DISTAL`, `FAT`, …) and the
//! fiber direction as a local material orientation per element (`*DISTRIBUTION` of the
//! local 1-axis = fiber direction and a 2-axis perpendicular to it, referenced by
//! `*ORIENTATION, NAME=FIBERS`).
//!
//! Element types and node order (Abaqus' conventions = VTK's for these): `C3D8` for linear
//! hexahedra (corners as in [`crate::volume`]); quadratic meshes are written as `C3D20`
//! (the 8 corners and 12 edge midpoints, VTK positions 0..20 — Abaqus' C3D27 has no reader
//! outside Abaqus, meshio included; the face and centre nodes are left out and unused nodes
//! stay in `*NODE`). Node and element numbers are 1-based (index + 1).

use std::io::{self, Write};
use std::path::Path;

use crate::atomic::AtomicFile;
use crate::msh::num;
use crate::volume::{HexOrder, VolumeMesh};

/// Writes `mesh` as Abaqus input (atomically). The mesh must pass [`VolumeMesh::check`].
pub fn write_inp(path: &Path, mesh: &VolumeMesh) -> io::Result<()> {
    mesh.check().map_err(|m| io::Error::new(io::ErrorKind::InvalidInput, m))?;
    let mut file = AtomicFile::create(path)?;
    write_body(file.writer(), mesh)?;
    file.commit()
}

fn write_body(w: &mut dyn Write, mesh: &VolumeMesh) -> io::Result<()> {
    writeln!(w, "*HEADING\nmyomesh hexahedral mesh\n*NODE")?;
    for (n, p) in mesh.points.iter().enumerate() {
        writeln!(w, "{}, {}, {}, {}", n + 1, num(p[0]), num(p[1]), num(p[2]))?;
    }
    let (ty, used) = match mesh.order {
        HexOrder::Linear => ("C3D8", 8),
        HexOrder::Quadratic => ("C3D20", 20),
    };
    for group in &mesh.groups {
        writeln!(w, "*ELEMENT, TYPE={ty}, ELSET={}", group.name.to_uppercase())?;
        for c in group.first..group.first + group.count {
            let nodes = &mesh.cell(c)[..used];
            // At most 16 entries per line: continue after the 15th node.
            write!(w, "{}", c + 1)?;
            for (k, node) in nodes.iter().enumerate() {
                let sep = if k == 15 { ",\n" } else { ", " };
                write!(w, "{sep}{}", node + 1)?;
            }
            writeln!(w)?;
        }
    }
    writeln!(w, "*DISTRIBUTION TABLE, NAME=FIBER_AXES\nCOORD3D, COORD3D")?;
    writeln!(w, "*DISTRIBUTION, NAME=FIBER_DIRECTION, LOCATION=ELEMENT, TABLE=FIBER_AXES")?;
    writeln!(w, ", 0., 0., 1., 1., 0., 0.")?;
    for (c, d) in mesh.fiber_direction.iter().enumerate() {
        let b = perpendicular(*d);
        writeln!(
            w,
            "{}, {}, {}, {}, {}, {}, {}",
            c + 1,
            num(d[0]),
            num(d[1]),
            num(d[2]),
            num(b[0]),
            num(b[1]),
            num(b[2])
        )?;
    }
    writeln!(w, "*ORIENTATION, NAME=FIBERS\nFIBER_DIRECTION")
}

/// A unit vector perpendicular to `d` (the local 2-axis): d × e, e the coordinate axis least
/// aligned with d.
fn perpendicular(d: [f64; 3]) -> [f64; 3] {
    let axis = (0..3).min_by(|&a, &b| d[a].abs().total_cmp(&d[b].abs())).unwrap_or(0);
    let mut e = [0.0; 3];
    e[axis] = 1.0;
    let c = [d[1] * e[2] - d[2] * e[1], d[2] * e[0] - d[0] * e[2], d[0] * e[1] - d[1] * e[0]];
    let n = (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt();
    if n > 0.0 { c.map(|v| v / n) } else { [1.0, 0.0, 0.0] }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn perpendicular_is_unit_and_orthogonal() {
        for d in [[0.0, 0.0, 1.0], [0.6, 0.8, 0.0], [0.0, 1.0, 0.0]] {
            let b = perpendicular(d);
            let dot: f64 = (0..3).map(|k| b[k] * d[k]).sum();
            let n: f64 = b.iter().map(|v| v * v).sum();
            assert!(dot.abs() < 1e-15 && (n - 1.0).abs() < 1e-15);
        }
    }
}
