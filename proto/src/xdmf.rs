//! XDMF writer for hexahedral [`VolumeMesh`]es with the heavy data in raw binary files
//! (`Format="Binary"`, little endian) beside the XML, so no HDF5 library is needed.
//!
//! `OUT.xdmf` names four files in its own folder: `OUT_points.bin` (float64, P × 3),
//! `OUT_cells.bin` (int32, N × 8 or N × 27, VTK node order — XDMF's `Hexahedron` and
//! `Hexahedron_27` use VTK's order), `OUT_fiber_direction.bin` (float64, N × 3, cell
//! attribute) and `OUT_group.bin` (int32, N, cell attribute: the index of the cell's group;
//! the names are listed in an XML comment and in the `groups` attribute of the grid's `Name`).
//! The paths are written relative (the XDMF convention: relative to the XML file; ParaView
//! and VTK's XDMF reader resolve them so; meshio resolves them against the working
//! directory, so run it from the file's folder).
//!
//! HDF5 is not written: the `hdf5` crate needs the C library (libhdf5) at build time, which
//! this project does not require (see docs/files.md).

use std::io::{self, Write};
use std::path::{Path, PathBuf};

use crate::atomic::AtomicFile;
use crate::volume::{HexOrder, VolumeMesh};

/// The binary files of `OUT.xdmf`: points, cells, fiber_direction, group.
pub fn data_files(path: &Path) -> [PathBuf; 4] {
    let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let dir = path.parent().unwrap_or(Path::new(""));
    ["points", "cells", "fiber_direction", "group"].map(|k| dir.join(format!("{stem}_{k}.bin")))
}

/// Writes `mesh` as `path` (XDMF) and its [`data_files`], each atomically (the XML last).
/// The mesh must pass [`VolumeMesh::check`].
pub fn write_xdmf(path: &Path, mesh: &VolumeMesh) -> io::Result<()> {
    mesh.check().map_err(|m| io::Error::new(io::ErrorKind::InvalidInput, m))?;
    let files = data_files(path);
    let n = mesh.n_cells();
    let mut group = vec![0i32; n];
    for (g, cells) in mesh.groups.iter().enumerate() {
        group[cells.first..cells.first + cells.count].fill(g as i32);
    }
    raw(&files[0], mesh.points.iter().flatten().flat_map(|v| v.to_le_bytes()))?;
    raw(&files[1], mesh.cells.iter().flat_map(|&v| (v as i32).to_le_bytes()))?;
    raw(&files[2], mesh.fiber_direction.iter().flatten().flat_map(|v| v.to_le_bytes()))?;
    raw(&files[3], group.iter().flat_map(|v| v.to_le_bytes()))?;
    let name = |p: &PathBuf| p.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap();
    let (topology, nodes) = match mesh.order {
        HexOrder::Linear => ("Hexahedron", 8),
        HexOrder::Quadratic => ("Hexahedron_27", 27),
    };
    let groups: Vec<&str> = mesh.groups.iter().map(|g| g.name.as_str()).collect();
    let item = |ty: &str, precision: usize, dims: String, file: &PathBuf| {
        format!(
            r#"<DataItem NumberType="{ty}" Precision="{precision}" Format="Binary" Endian="Little" Dimensions="{dims}">{}</DataItem>"#,
            name(file)
        )
    };
    let mut file = AtomicFile::create(path)?;
    let w = file.writer();
    writeln!(w, r#"<?xml version="1.0"?>"#)?;
    writeln!(w, r#"<Xdmf Version="3.0">"#)?;
    writeln!(w, "  <!-- groups (cell attribute \"group\" = index): {} -->", groups.join(" "))?;
    writeln!(w, "  <Domain>")?;
    writeln!(w, r#"    <Grid Name="{}" GridType="Uniform">"#, groups.join("+"))?;
    writeln!(w, r#"      <Topology TopologyType="{topology}" NumberOfElements="{n}">"#)?;
    writeln!(w, "        {}", item("Int", 4, format!("{n} {nodes}"), &files[1]))?;
    writeln!(w, "      </Topology>")?;
    writeln!(w, r#"      <Geometry GeometryType="XYZ">"#)?;
    writeln!(w, "        {}", item("Float", 8, format!("{} 3", mesh.points.len()), &files[0]))?;
    writeln!(w, "      </Geometry>")?;
    writeln!(
        w,
        r#"      <Attribute Name="fiber_direction" AttributeType="Vector" Center="Cell">"#
    )?;
    writeln!(w, "        {}", item("Float", 8, format!("{n} 3"), &files[2]))?;
    writeln!(w, "      </Attribute>")?;
    writeln!(w, r#"      <Attribute Name="group" AttributeType="Scalar" Center="Cell">"#)?;
    writeln!(w, "        {}", item("Int", 4, format!("{n}"), &files[3]))?;
    writeln!(w, "      </Attribute>\n    </Grid>\n  </Domain>\n</Xdmf>")?;
    file.commit()
}

fn raw(path: &Path, bytes: impl Iterator<Item = u8>) -> io::Result<()> {
    let mut file = AtomicFile::create(path)?;
    let w = file.writer();
    let mut buf = Vec::with_capacity(1 << 16);
    for b in bytes {
        buf.push(b);
        if buf.len() == buf.capacity() {
            w.write_all(&buf)?;
            buf.clear();
        }
    }
    w.write_all(&buf)?;
    file.commit()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::TempDir;
    use crate::volume::{CellGroup, VTK_HEX27_LOCAL};

    #[test]
    fn a_cube_writes_xml_and_raw_arrays_of_the_right_sizes() {
        let dir = TempDir::new("xdmf");
        let mesh = VolumeMesh {
            points: VTK_HEX27_LOCAL[..8].iter().map(|l| l.map(|v| f64::from(v) / 2.0)).collect(),
            order: HexOrder::Linear,
            cells: (0..8).collect(),
            groups: vec![CellGroup { name: "muscle".into(), first: 0, count: 1 }],
            fiber_direction: vec![[0.0, 0.0, 1.0]],
        };
        let path = dir.path().join("m.xdmf");
        write_xdmf(&path, &mesh).unwrap();
        let xml = std::fs::read_to_string(&path).unwrap();
        assert!(xml.contains(r#"TopologyType="Hexahedron" NumberOfElements="1""#), "{xml}");
        assert!(xml.contains(">m_points.bin<") && xml.contains("muscle"), "{xml}");
        let sizes: Vec<u64> =
            data_files(&path).iter().map(|f| std::fs::metadata(f).unwrap().len()).collect();
        assert_eq!(sizes, [8 * 24, 8 * 4, 24, 4]);
    }
}
