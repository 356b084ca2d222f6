//! The STL reader and the surface builder on mutated binary and ASCII files.

use crate::mutate::fuzz;
use myomesh_proto::stl::{self, ReadOptions};
use std::time::Duration;

/// A closed octahedron as triangles.
fn octahedron() -> Vec<[[f64; 3]; 3]> {
    let p = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]];
    let (top, bottom) = ([0.0, 0.0, 1.0], [0.0, 0.0, -1.0]);
    let mut t = Vec::new();
    for i in 0..4 {
        let (a, b) = (p[i], p[(i + 1) % 4]);
        t.push([a, b, top]);
        t.push([b, a, bottom]);
    }
    t
}

fn seeds() -> Vec<Vec<u8>> {
    let tris = octahedron();
    let mut binary = Vec::new();
    stl::write_stl_binary(&mut binary, &tris).unwrap();
    let mut ascii = Vec::new();
    stl::write_stl_ascii(&mut ascii, "octahedron", &tris).unwrap();
    // A binary file whose header starts with "solid" (the ambiguous case).
    let mut solid = binary.clone();
    solid[..5].copy_from_slice(b"solid");
    vec![binary, ascii, solid]
}

/// Reads `bytes` as an STL and, if that succeeds, builds the indexed surface and its
/// topology: errors are fine, panics are not.
pub fn read_and_build(bytes: &[u8]) {
    for drop_degenerate in [false, true] {
        if let Ok(mesh) = stl::read_stl(bytes, ReadOptions { drop_degenerate }) {
            if let Ok(s) =
                myomesh_worker::surface::from_triangles(&mesh.triangles, &Default::default())
            {
                let _ = s.topology();
                let _ = s.z_range();
            }
        }
    }
}

#[test]
fn stl_reader_never_panics() {
    let (cases, found) =
        fuzz(&seeds(), 2_000_000, Duration::from_millis(2500), 9, None, &read_and_build);
    if let Some((input, msg)) = found {
        panic!("the STL reader panicked after {cases} cases: {msg}\ninput: {input:?}");
    }
    assert!(cases > 1000, "only {cases} cases ran");
}
