//! Estimates of what a job will cost — ranks, memory, output bytes, seconds — computed from the
//! spec alone, before any work, so that the server, the pool and the CLI can refuse what will
//! not fit and say what would.
//!
//! The numbers are upper-bound style models of the pipeline's largest arrays, not
//! measurements; `seconds` is a rough guide for the user (calibrated on the 2-core reference
//! machine), never a limit.

use serde::{Deserialize, Serialize};

use crate::spec::JobSpec;

/// What a job is expected to need.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Estimate {
    /// MPI ranks the job needs (8^ℓ for the parallel algorithm, else 1).
    pub ranks: usize,
    /// Fibers per direction with the boundary layer (0 for a mesh-only job).
    pub fibers_with_boundary: usize,
    /// Fibers per direction without the boundary layer.
    pub fibers_without_boundary: usize,
    /// Points per written fiber (or node layers of the 3D mesh for a mesh-only job).
    pub points_per_fiber: usize,
    /// Bytes of all files the job writes.
    pub output_bytes: u64,
    /// Peak resident memory of the largest rank, bytes.
    pub memory_bytes: u64,
    /// Rough wall time on two cores, seconds.
    pub seconds: f64,
}

/// Bytes of an OpenDiHu fiber file: 72-byte header + fibers · points · 3 doubles.
pub fn fiber_file_bytes(fibers_per_direction: usize, points: usize) -> u64 {
    72 + (fibers_per_direction as u64).pow(2) * points as u64 * 24
}

/// Points per fiber for a z-range and an element length: (top − bottom)/length + 1, made odd
/// (the original's `2·(n//2)+1`: 1481 for 72..220 at 0.1).
pub fn points_per_fiber(z_range: [f64; 2], element_length: f64) -> usize {
    let n = ((z_range[1] - z_range[0]) / element_length).round().max(2.0) as usize + 1;
    2 * (n / 2) + 1
}

/// The estimate of a (validated) spec.
pub fn estimate(spec: &JobSpec) -> Estimate {
    let m = &spec.mesh;
    let grid_nodes = (m.grid * m.grid) as u64;
    let mesh_nodes = grid_nodes * m.slices as u64;
    // Per slice: triangulation, harmonic map and inverse map of ~points_per_ring² / 4 triangles
    // at most (cdt refinement), a few hundred bytes each; slices run two at a time.
    let slice_work = (m.points_per_ring as u64).pow(2) * 64 + grid_nodes * 200;
    let mesh_memory = mesh_nodes * 24 * 8 + 2 * slice_work;
    let mesh_output = 72 + mesh_nodes * 24 + mesh_nodes * 24 + 4096;
    let mesh_seconds = 1e-3 * m.slices as f64 * (1.0 + (m.points_per_ring as f64 / 40.0).powi(2));
    let Some(f) = &spec.fibers else {
        return Estimate {
            ranks: 1,
            fibers_with_boundary: 0,
            fibers_without_boundary: 0,
            points_per_fiber: m.slices,
            output_bytes: if spec.output.vtk { mesh_output } else { mesh_output / 2 },
            memory_bytes: mesh_memory,
            seconds: mesh_seconds,
        };
    };
    let n = f.fibers_with_boundary();
    let points = points_per_fiber(f.z_range, f.element_length);
    let with = fiber_file_bytes(n, points);
    let without = fiber_file_bytes(n.saturating_sub(2), points);
    let ranks = f.ranks_needed();
    // The Laplace mesh: (grid − 1)·r elements per direction; about 1 KiB per unknown for the
    // matrix-free operator, the multigrid hierarchy and the gradient field.
    let r = f.refinement as u64;
    let unknowns = ((m.grid as u64 - 1) * r + 1).pow(2) * ((m.slices as u64 - 1) * r + 1);
    let laplace_memory = unknowns * 1024 / ranks as u64;
    // Fibers are held once (key and fine) while the two files are written.
    let fiber_memory = with + without;
    let vtk = if spec.output.vtk { with + mesh_output } else { 0 };
    let traced = (n as u64).pow(2) / ((f.fine as u64 + 1).pow(2));
    let steps = ((f.z_range[1] - f.z_range[0]) / f.step).max(1.0);
    Estimate {
        ranks,
        fibers_with_boundary: n,
        fibers_without_boundary: n.saturating_sub(2),
        points_per_fiber: points,
        output_bytes: with + without + vtk + 4096,
        memory_bytes: mesh_memory + laplace_memory + fiber_memory / ranks as u64,
        seconds: mesh_seconds
            + unknowns as f64 * 2e-6
            + traced as f64 * steps * 1e-6 / ranks as f64
            + (with + without) as f64 / 500e6,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spec::{FiberAlgorithm, FiberSpec};

    #[test]
    fn fiber_file_sizes_match_table_1_2() {
        // Seed Table 1.2 / reference §1.5: 72 + N²·1481·24 bytes.
        assert_eq!(points_per_fiber([72.0, 220.0], 0.1), 1481);
        assert_eq!(fiber_file_bytes(17, 1481), 72 + 289 * 1481 * 24);
    }

    #[test]
    fn parallel_jobs_need_8_to_the_level_ranks() {
        let mut spec = JobSpec::new("s");
        spec.fibers = Some(FiberSpec {
            algorithm: FiberAlgorithm::Parallel,
            level: 2,
            ..FiberSpec::default()
        });
        let e = estimate(&spec);
        assert_eq!((e.ranks, e.fibers_with_boundary, e.fibers_without_boundary), (64, 33, 31));
    }
}
