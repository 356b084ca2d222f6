//! The checks an uploaded surface passes before it is accepted: it parses as STL (with the
//! `proto` reader, whose errors say where a file is broken), is not too large, is closed
//! after welding, and has a z-range whose horizontal cross-sections are single loops.
//!
//! This is CPU work: callers run it on a blocking thread.

use myomesh_proto::api::codes;
use myomesh_proto::spec::MultipleLoops;
use myomesh_proto::stl::{ReadOptions, read_stl};
use myomesh_worker::rings::{RingParams, ZIndex, slice_at};
use myomesh_worker::surface::{Surface, SurfaceParams, weld_triangles};

use crate::error::ApiError;

/// What the checks found.
#[derive(Debug, Clone, PartialEq)]
pub struct SurfaceChecks {
    pub triangles: usize,
    pub bounding_box: [[f64; 3]; 2],
    pub closed: bool,
    pub boundary_edges: usize,
    pub nonmanifold_edges: usize,
    pub single_loop_z: Option<[f64; 2]>,
}

/// Heights probed for single loops (then refined by bisection at both ends).
const PROBES: usize = 100;
/// Bisection steps per end of the single-loop range (2^-12 of a probe interval).
const BISECTIONS: usize = 12;

/// Parses and checks `bytes`. `allow_open` accepts open or non-manifold surfaces (to be
/// repaired by the job's `surface_options`) and surfaces without a single-loop range. The
/// bytes are dropped once parsed: the peak memory is the larger of the file and its
/// triangles, not their sum.
pub fn check_stl(
    bytes: Vec<u8>,
    max_triangles: usize,
    allow_open: bool,
) -> Result<SurfaceChecks, ApiError> {
    if bytes.is_empty() {
        return Err(ApiError::bad_request("the body is empty: send the STL file's bytes"));
    }
    if bytes.len() >= 84 {
        let n = u32::from_le_bytes([bytes[80], bytes[81], bytes[82], bytes[83]]) as usize;
        if bytes.len() as u64 == 84 + 50 * n as u64 && n > max_triangles {
            return Err(too_many(n, max_triangles));
        }
    }
    let mesh = read_stl(&bytes, ReadOptions::default())
        .map_err(|e| ApiError::new(codes::INVALID_STL, format!("{} ({})", e, e.code())))?;
    drop(bytes);
    if mesh.triangles.len() > max_triangles {
        return Err(too_many(mesh.triangles.len(), max_triangles));
    }
    let (lo, hi) = mesh.bounding_box().expect("a parsed STL has triangles");
    let (surface, _) = weld_triangles(&mesh.triangles, &SurfaceParams::default())
        .map_err(|e| ApiError::new(codes::UNSUITABLE_SURFACE, e.to_string()))?;
    let topo = surface.topology();
    let single_loop_z = if topo.closed { single_loop_range(&surface) } else { None };
    let checks = SurfaceChecks {
        triangles: mesh.triangles.len(),
        bounding_box: [lo, hi],
        closed: topo.closed,
        boundary_edges: topo.boundary_edges,
        nonmanifold_edges: topo.nonmanifold_edges,
        single_loop_z,
    };
    if !allow_open && !checks.closed {
        return Err(ApiError::new(
            codes::UNSUITABLE_SURFACE,
            format!(
                "the surface is not closed: {} boundary edges, {} edges shared by more than two \
                 triangles. Close it in a mesh editor, or upload with ?allow_open=true and repair \
                 it in the job (surface_options.remove_interior, surface_options.close_holes)",
                checks.boundary_edges, checks.nonmanifold_edges
            ),
        ));
    }
    if !allow_open && checks.single_loop_z.is_none() {
        return Err(ApiError::new(
            codes::UNSUITABLE_SURFACE,
            "no horizontal cross-section of the surface is a single closed loop: the muscle must \
             run along z (rotate it, or upload with ?allow_open=true and use surface_options.align_z)",
        ));
    }
    Ok(checks)
}

fn too_many(n: usize, max: usize) -> ApiError {
    ApiError::new(
        codes::PAYLOAD_TOO_LARGE,
        format!("the surface has {n} triangles; the limit is {max}"),
    )
}

/// The longest z-interval in which every cross-section is one closed loop.
fn single_loop_range(surface: &Surface) -> Option<[f64; 2]> {
    let index = ZIndex::new(surface);
    let (z0, z1) = surface.z_range();
    if z1 <= z0 || z1.is_nan() || z0.is_nan() {
        return None;
    }
    let params = RingParams { multiple_loops: MultipleLoops::Error };
    let ok = |z: f64| slice_at(surface, &index, 0, z, &params).is_ok();
    let h = (z1 - z0) / PROBES as f64;
    let zs: Vec<f64> = (0..PROBES).map(|k| z0 + h * (k as f64 + 0.5)).collect();
    let good: Vec<bool> = zs.iter().map(|&z| ok(z)).collect();
    let (mut best, mut start) = (None::<(usize, usize)>, None);
    for k in 0..=PROBES {
        match (good.get(k).copied().unwrap_or(false), start) {
            (true, None) => start = Some(k),
            (false, Some(s)) => {
                if best.is_none_or(|(a, b)| b - a < k - 1 - s) {
                    best = Some((s, k - 1));
                }
                start = None;
            }
            _ => {}
        }
    }
    let (a, b) = best?;
    // Refine each end between the last good probe and the next bad one (or the surface end).
    let refine = |mut good_z: f64, mut bad_z: f64| {
        for _ in 0..BISECTIONS {
            let mid = 0.5 * (good_z + bad_z);
            if ok(mid) { good_z = mid } else { bad_z = mid }
        }
        good_z
    };
    let lo = if a == 0 { refine(zs[0], z0) } else { refine(zs[a], zs[a - 1]) };
    let hi = if b + 1 == PROBES { refine(zs[b], z1) } else { refine(zs[b], zs[b + 1]) };
    Some([lo, hi])
}

#[cfg(test)]
mod tests {
    use super::*;
    use myomesh_worker::synth::{MuscleShape, Resolution};

    fn tube_stl() -> Vec<u8> {
        let tris = MuscleShape::fusiform().triangles(Resolution { around: 16, along: 9 });
        let mut out = Vec::new();
        myomesh_proto::stl::write_stl_binary(&mut out, &tris).unwrap();
        out
    }

    #[test]
    fn a_closed_tube_passes_with_a_single_loop_range() {
        let c = check_stl(tube_stl(), 1000, false).unwrap();
        assert!(c.closed);
        let [lo, hi] = c.single_loop_z.unwrap();
        let [bmin, bmax] = c.bounding_box;
        assert!(lo >= bmin[2] && hi <= bmax[2] && hi - lo > 0.9 * (bmax[2] - bmin[2]), "{lo} {hi}");
    }

    #[test]
    fn open_garbage_and_big_surfaces_are_refused() {
        let mut stl = tube_stl();
        assert_eq!(check_stl(stl.clone(), 10, false).unwrap_err().code, codes::PAYLOAD_TOO_LARGE);
        // Drop the last triangle: the count must match, so rewrite it.
        let n = u32::from_le_bytes(stl[80..84].try_into().unwrap()) - 1;
        stl.truncate(stl.len() - 50);
        stl[80..84].copy_from_slice(&n.to_le_bytes());
        assert_eq!(
            check_stl(stl.clone(), 1000, false).unwrap_err().code,
            codes::UNSUITABLE_SURFACE
        );
        assert!(!check_stl(stl, 1000, true).unwrap().closed);
        assert_eq!(
            check_stl(b"hello world".to_vec(), 1000, false).unwrap_err().code,
            codes::INVALID_STL
        );
        assert_eq!(check_stl(Vec::new(), 1000, false).unwrap_err().code, codes::BAD_REQUEST);
    }
}
