//! Tests of the `prepare` stage: synthetic cases and the shared biceps data (ref §7).

use super::*;
use crate::surface::{SoupTriangle, from_triangles};
use std::path::PathBuf;

fn shared(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data").join(name)
}

fn read(name: &str, params: &SurfaceParams) -> Surface {
    let soup = myomesh_proto::stl::read_stl_file(&shared(name), Default::default())
        .unwrap_or_else(|e| panic!("{name}: {e}"))
        .triangles;
    from_triangles(&soup, params).unwrap()
}

#[test]
fn explore_left_biceps() {
    let b =
        benchmark_left_biceps(&shared("left_biceps_brachii.stl"), Some(&shared("biceps_full.stl")))
            .unwrap();
    eprintln!("{b:#?}");
    let s = read("left_biceps_brachii.stl", &SurfaceParams::default());
    let flags = interior_flags(&s, &InteriorParams::default());
    let kept = remove_flagged(&s, &flags);
    eprintln!("{:?}", kept.topology());
    let (_, rep) = close_holes(&kept, &HoleParams::default());
    for h in &rep.holes {
        eprintln!("{} {:.3} {:.4} {:?}", h.edges, h.perimeter, h.max_plane_deviation, h.skipped);
    }
}
