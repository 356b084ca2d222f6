//! Estimates of what a job will cost — ranks, memory, output bytes, seconds — computed from the
//! spec alone, before any work, so that the server, the pool and the CLI can refuse what will
//! not fit and say what would.
//!
//! The model names the pipeline's largest allocations and prices each one by a coefficient
//! measured with `/usr/bin/time -f %M` (peak resident set) on the biceps
//! (`biceps_full.stl`, 2 cores) — the [`calibration`] constants say which run gave which
//! number. It is meant to lie at or a little above the measured peak (within 0.7–1.3× on the
//! runs listed there); `seconds` is a guide for the user, not a limit.
//!
//! * 3D mesh (Alg. 1): [`calibration::BYTES_PER_MESH_NODE`] per node (grid² · slices: the
//!   stacked nodes, the VTK point and cell arrays, the quality fields) plus the slice work,
//!   which grows with the square of the boundary points per ring
//!   ([`calibration::BYTES_PER_RING_POINT_SQUARED`]).
//! * Fibers (Alg. 2): the Laplace mesh of ((grid − 1)·r + 1)²·((slices − 1)·r + 1) unknowns
//!   ([`calibration::BYTES_PER_UNKNOWN`]), the traced streamlines held all at once (one point
//!   per step, 24 bytes, over 1.05× the z-length) and the key fiber grid; afterwards the key,
//!   fine and inner grids and the `.vtp` writer's buffer. The peak is the larger phase.
//! * Layers: the muscle mesh, one tendon mesh of the same size per tendon, the fat mesh.

use serde::{Deserialize, Serialize};

use crate::spec::{FiberSpec, Integrator, JobSpec, MeshSpec};

/// What a job is expected to need.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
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

/// The measured coefficients of the model. Each line: the run that gave it, its peak RSS and
/// wall time on the 2-core reference machine (release build).
pub mod calibration {
    /// Resident size of the binary with a small surface loaded: `mesh3d` default, 6.5 MB.
    pub const BASE_BYTES: u64 = 8 << 20;
    /// Per triangle of the input surface (indexed surface, z index, BVH): 200 bytes.
    pub const BYTES_PER_SURFACE_TRIANGLE: u64 = 200;
    /// `--grid 201 --points-per-ring 800` (1.74 M nodes): 183 MB; `--grid 401
    /// --points-per-ring 1600` (6.9 M): 713 MB; `--slices 20000` (2.4 M): 291 MB → 102–117 B.
    pub const BYTES_PER_MESH_NODE: u64 = 120;
    /// Boundary rings, the sampled start-point candidates and the slice work, per slice and
    /// ring point: `--points-per-ring 30000`: 47 MB, `60000`: 89 MB, `100000`: 136 MB over
    /// 43 slices → 30 B (linear since the point locator buckets by row spans; before, the
    /// fan's slivers filled p² buckets: 189 MB at 16000, 6.5 GB at 100000).
    pub const BYTES_PER_RING_POINT: u64 = 32;
    /// Laplace mesh, operator, multigrid hierarchy and potential: `fibers --fibers 9
    /// --refinement 4` (284 k unknowns): 99 MB; `--refinement 6` (941 k): 312 MB;
    /// `--fibers 3 --refinement 10` (4.29 M): 1.40 GB → 310–330 B per unknown.
    pub const BYTES_PER_UNKNOWN: u64 = 350;
    /// A streamline point (Point3 of f64) and a fiber point.
    pub const BYTES_PER_POINT: u64 = 24;
    /// Streamline length over the z-length (measured paths on the biceps: 1.01–1.04).
    pub const PATH_FACTOR: f64 = 1.05;
    /// `fibers.vtp` (ASCII VTK): 98.8 MB for 33² · 1481 points → 61 B per point.
    pub const VTP_BYTES_PER_POINT: u64 = 62;
    /// `mesh.vts` (ASCII VTK): 187.7 MB for 1.74 M nodes → 108 B per node.
    pub const VTS_BYTES_PER_NODE: u64 = 110;
    /// `quality.json` and other small files.
    pub const REPORT_BYTES: u64 = 64 << 10;
    /// Seconds per mesh node (`--grid 401`: 14.9 s for 6.9 M nodes).
    pub const SECONDS_PER_MESH_NODE: f64 = 2.5e-6;
    /// Seconds per slice (`--slices 20000`: 10.3 s) and per slice and ring point
    /// (CPU seconds: `--points-per-ring 60000`: 5.9 s, `100000`: 10.7 s over 43 slices →
    /// 2.3–2.5 µs; was 529 s with the p² locator).
    pub const SECONDS_PER_SLICE: f64 = 4e-4;
    pub const SECONDS_PER_SLICE_RING_POINT: f64 = 2.5e-6;
    /// Seconds per Laplace unknown (`--refinement 6`: 7.5 s for 941 k; `--fibers 3
    /// --refinement 10`: 48 s for 4.29 M).
    pub const SECONDS_PER_UNKNOWN: f64 = 1.1e-5;
    /// Seconds per RK4 step of one streamline on two cores (`--fibers 33`: 32 s for 961
    /// lines × 15 500 steps); Euler steps cost a third.
    pub const SECONDS_PER_RK4_STEP: f64 = 2e-6;
    /// Write rate of the output files, bytes per second.
    pub const WRITE_BYTES_PER_SECOND: f64 = 200e6;
    /// `synth --around 1000 --along 1000` (2 M triangles): 192 MB, 0.53 s → 96 B and 0.25 µs
    /// per triangle.
    pub const SYNTH_BYTES_PER_TRIANGLE: u64 = 100;
    pub const SYNTH_SECONDS_PER_TRIANGLE: f64 = 2.5e-7;
}

use calibration as k;

/// Bytes of an OpenDiHu fiber file: 72-byte header + fibers · points · 3 doubles.
pub fn fiber_file_bytes(fibers_per_direction: usize, points: usize) -> u64 {
    (fibers_per_direction as u64)
        .saturating_pow(2)
        .saturating_mul(points as u64)
        .saturating_mul(24)
        .saturating_add(72)
}

/// Points per fiber for a z-range and an element length: (top − bottom)/length + 1, made odd
/// (the original's `2·(n//2)+1`: 1481 for 72..220 at 0.1).
pub fn points_per_fiber(z_range: [f64; 2], element_length: f64) -> usize {
    let n = ((z_range[1] - z_range[0]) / element_length).round().clamp(2.0, 1e15) as usize + 1;
    2 * (n / 2) + 1
}

/// The estimate of a (validated) spec, for a surface of typical size (the real surface adds
/// [`calibration::BYTES_PER_SURFACE_TRIANGLE`] per triangle; see [`with_surface`]).
pub fn estimate(spec: &JobSpec) -> Estimate {
    with_surface(spec, 0)
}

/// The estimate of a spec whose surface has `triangles` triangles.
pub fn with_surface(spec: &JobSpec, triangles: usize) -> Estimate {
    let surface = triangles as u64 * k::BYTES_PER_SURFACE_TRIANGLE;
    let mut e = match &spec.fibers {
        None => mesh_job(spec),
        Some(f) => fiber_job(spec, f),
    };
    e.memory_bytes = e.memory_bytes.saturating_add(surface);
    if let Some(sp) = &spec.spline {
        // The fit runs before the mesh, on rank 0, and its data is freed before meshing: its
        // time adds, its memory counts only where it exceeds the job's.
        let fit = spline(sp.rings, sp.points);
        e.seconds += fit.seconds;
        e.memory_bytes = e.memory_bytes.max(fit.memory_bytes.saturating_add(surface));
    }
    e
}

/// Memory and seconds of Alg. 1 on `m` (nodes, slice work).
pub fn mesh(m: &MeshSpec) -> (u64, f64) {
    let nodes = mesh_nodes(m);
    let p = m.points_per_ring as f64;
    let rings = (m.slices as u64)
        .saturating_mul(m.points_per_ring as u64)
        .saturating_mul(k::BYTES_PER_RING_POINT);
    let memory = k::BASE_BYTES
        .saturating_add(nodes.saturating_mul(k::BYTES_PER_MESH_NODE))
        .saturating_add(rings);
    let seconds = nodes as f64 * k::SECONDS_PER_MESH_NODE
        + m.slices as f64 * (k::SECONDS_PER_SLICE + k::SECONDS_PER_SLICE_RING_POINT * p);
    (memory, seconds)
}

fn mesh_nodes(m: &MeshSpec) -> u64 {
    (m.grid as u64).saturating_pow(2).saturating_mul(m.slices as u64)
}

/// Bytes of `mesh.vts` + `mesh.bin` + the report for a mesh of `nodes` nodes.
fn mesh_output(nodes: u64, vtk: bool) -> u64 {
    let vts = if vtk { nodes.saturating_mul(k::VTS_BYTES_PER_NODE) } else { 0 };
    (72 + nodes.saturating_mul(24)).saturating_add(vts).saturating_add(k::REPORT_BYTES)
}

fn mesh_job(spec: &JobSpec) -> Estimate {
    let m = &spec.mesh;
    let (mut memory, mut seconds) = mesh(m);
    let nodes = mesh_nodes(m);
    let mut output = mesh_output(nodes, spec.output.vtk);
    if let Some(l) = &spec.layers {
        // Each tendon is meshed with the muscle's grid and slice spacing over its own length
        // (the heads as two tubes); the fat mesh has 4·(grid − 1) × (layers + 1) nodes per
        // slice. All are held until the report is written.
        let per_slice = (m.grid as u64).saturating_pow(2);
        let tendon_nodes = |z: &Option<[f64; 2]>, tubes: u64| {
            z.and_then(|z| l.tendon_slices(m, z))
                .map_or(0, |n| (n as u64).saturating_mul(per_slice).saturating_mul(tubes))
        };
        let tendons = [l.distal, l.proximal, l.heads].iter().flatten().count() as u64;
        let heads = u64::from(l.heads.is_some());
        let fat =
            4 * (m.grid as u64).saturating_sub(1) * (l.fat_layers as u64 + 1) * m.slices as u64;
        let extra = tendon_nodes(&l.distal, 1)
            .saturating_add(tendon_nodes(&l.proximal, 1))
            .saturating_add(tendon_nodes(&l.heads, 2))
            .saturating_add(fat);
        memory = memory.saturating_add(extra.saturating_mul(k::BYTES_PER_MESH_NODE));
        output = output.saturating_add(mesh_output(extra, true));
        seconds *= 1.0 + (tendons + heads) as f64;
    }
    Estimate {
        ranks: 1,
        fibers_with_boundary: 0,
        fibers_without_boundary: 0,
        points_per_fiber: m.slices,
        output_bytes: output,
        memory_bytes: memory,
        seconds: seconds + output as f64 / k::WRITE_BYTES_PER_SECOND,
    }
}

/// Unknowns of the Laplace problem: ((grid − 1)·r + 1)² · ((slices − 1)·r + 1).
pub fn laplace_unknowns(m: &MeshSpec, f: &FiberSpec) -> u64 {
    let r = f.refinement as u64;
    let across = (m.grid as u64).saturating_sub(1).saturating_mul(r).saturating_add(1);
    let along = (m.slices as u64).saturating_sub(1).saturating_mul(r).saturating_add(1);
    across.saturating_pow(2).saturating_mul(along)
}

fn fiber_job(spec: &JobSpec, f: &FiberSpec) -> Estimate {
    let m = MeshSpec { z_range: f.z_range, ..spec.mesh.clone() };
    let (mesh_memory, mesh_seconds) = mesh(&m);
    let n = f.fibers_with_boundary();
    let points = points_per_fiber(f.z_range, f.element_length) as u64;
    let with = fiber_file_bytes(n, points as usize);
    let without = fiber_file_bytes(n.saturating_sub(2), points as usize);
    let ranks = f.ranks_needed().max(1) as u64;
    let unknowns = laplace_unknowns(&m, f);
    let laplace = unknowns.saturating_mul(k::BYTES_PER_UNKNOWN) / ranks;
    // Key fibers: traced every (fine + 1)-th fiber; the interior ones are streamlines.
    let key = (n.saturating_sub(1) / f.fine.saturating_add(1) + 1) as u64;
    let key_grid = key.saturating_pow(2).saturating_mul(points * k::BYTES_PER_POINT);
    let length = (f.z_range[1] - f.z_range[0]).abs() * k::PATH_FACTOR;
    let steps = (length / f.step).clamp(1.0, f.max_steps.max(1) as f64 * 2.0);
    let traced = key.saturating_sub(2).saturating_pow(2);
    let lines =
        (traced as f64 * steps * k::BYTES_PER_POINT as f64).min(u64::MAX as f64 / 2.0) as u64;
    let trace_phase = laplace.saturating_add(lines / ranks).saturating_add(key_grid / ranks);
    let vtp = if spec.output.vtk {
        (n as u64).saturating_pow(2).saturating_mul(points).saturating_mul(k::VTP_BYTES_PER_POINT)
    } else {
        0
    };
    // The writer builds the .vtp text of the N² fibers in memory; the key, fine and inner
    // grids are alive together.
    let write_phase =
        key_grid.saturating_add(with).saturating_add(without).saturating_add(vtp) / ranks;
    let memory = mesh_memory.saturating_add(trace_phase.max(write_phase));
    let output = with
        .saturating_add(without)
        .saturating_add(vtp)
        .saturating_add(mesh_output(mesh_nodes(&m), spec.output.vtk));
    // Adaptive and higher-order integrators are priced like RK4 per (nominal) step.
    let step_cost = match f.integrator {
        Integrator::Euler => k::SECONDS_PER_RK4_STEP / 3.0,
        _ => k::SECONDS_PER_RK4_STEP,
    };
    Estimate {
        ranks: ranks as usize,
        fibers_with_boundary: n,
        fibers_without_boundary: n.saturating_sub(2),
        points_per_fiber: points as usize,
        output_bytes: output,
        memory_bytes: memory,
        seconds: mesh_seconds
            + unknowns as f64 * k::SECONDS_PER_UNKNOWN / ranks as f64
            + traced as f64 * steps * step_cost / ranks as f64
            + output as f64 / k::WRITE_BYTES_PER_SECOND,
    }
}

/// Triangles of a generated muscle surface with `around` × `along` ring points (two per
/// quad of the tube and a fan at each end).
pub fn synth_triangles(around: usize, along: usize) -> u64 {
    2 * around as u64 * (along as u64).saturating_sub(1) + 2 * around as u64
}

/// The `synth` command: a tube of [`synth_triangles`] written as binary STL.
pub fn synth(around: usize, along: usize) -> Estimate {
    let t = synth_triangles(around, along);
    Estimate {
        ranks: 1,
        output_bytes: 84 + t.saturating_mul(50),
        memory_bytes: k::BASE_BYTES.saturating_add(t.saturating_mul(k::SYNTH_BYTES_PER_TRIANGLE)),
        seconds: t as f64 * k::SYNTH_SECONDS_PER_TRIANGLE,
        ..Estimate::default()
    }
}

/// Surface preparation of an STL of `triangles` triangles (read, weld, BVH, repair, write).
pub fn surface(triangles: u64) -> Estimate {
    Estimate {
        ranks: 1,
        output_bytes: 84 + triangles.saturating_mul(50) + k::REPORT_BYTES,
        memory_bytes: k::BASE_BYTES
            .saturating_add(triangles.saturating_mul(k::BYTES_PER_SURFACE_TRIANGLE * 2)),
        seconds: triangles as f64 * 1e-6,
        ..Estimate::default()
    }
}

/// A spline fit (`spline`, and `images` after its contours) of `rings` × `points` data points:
/// the fit's closest-point parametrisation dominates. CPU seconds measured on the biceps:
/// 100 × 100: 1.71 s, 200 × 200: 6.70 s, 400 × 100: 6.70 s, 100 × 400: 6.63 s → 1.7e-4 s per
/// data point; peak 11–13 MB.
pub fn spline(rings: usize, points: usize) -> Estimate {
    let data = (rings as u64).saturating_mul(points as u64);
    Estimate {
        ranks: 1,
        // The sampled STL (a fixed resolution) and its report.
        output_bytes: 2 << 20,
        memory_bytes: k::BASE_BYTES.saturating_add(data.saturating_mul(SPLINE_BYTES_PER_POINT)),
        seconds: data as f64 * SPLINE_SECONDS_PER_POINT,
        ..Estimate::default()
    }
}

/// Per data point of a spline fit, seconds (see [`spline`]).
pub const SPLINE_SECONDS_PER_POINT: f64 = 1.7e-4;
/// Per data point of a spline fit, bytes (the data, parameters and distances; generous).
pub const SPLINE_BYTES_PER_POINT: u64 = 256;

/// `phantom` with `slices` images: every image is held until written. Measured: 200 slices
/// 20.7 MB / 0.62 s, 1000 slices 73.9 MB / 3.2 s, 2000 slices 137 MB → 66 kB and 3.2 ms per
/// slice; PNGs of about 4 kB each.
pub fn phantom(slices: usize) -> Estimate {
    let n = slices as u64;
    Estimate {
        ranks: 1,
        output_bytes: n.saturating_mul(8 << 10),
        memory_bytes: k::BASE_BYTES.saturating_add(n.saturating_mul(70 << 10)),
        seconds: slices as f64 * 3.2e-3,
        ..Estimate::default()
    }
}

/// `images` on a stack of `slices` PNG files of `stack_bytes` in all, fitted with `points`
/// per ring (see [`spline`]; `no_spline` builds the tube directly). The decoded images are
/// held at once: measured 200 slices 25.5 MB with 24 points / 1.07 s, 30 MB with 1000
/// points / 33 s.
pub fn images(slices: usize, stack_bytes: u64, points: usize, no_spline: bool) -> Estimate {
    let fit = if no_spline { Estimate::default() } else { spline(slices, points) };
    let decoded = (slices as u64).saturating_mul(70 << 10).max(stack_bytes.saturating_mul(16));
    Estimate {
        ranks: 1,
        output_bytes: 2 << 20,
        memory_bytes: k::BASE_BYTES
            .saturating_add(decoded)
            .saturating_add(fit.memory_bytes.saturating_sub(k::BASE_BYTES)),
        seconds: slices as f64 * 5e-3 + fit.seconds,
        ..Estimate::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spec::{FiberAlgorithm, FiberSpec};

    fn fibers(n: usize) -> JobSpec {
        let mut spec = JobSpec::new("s");
        spec.fibers = Some(FiberSpec { fibers: n, ..FiberSpec::default() });
        spec
    }

    #[test]
    fn fiber_file_sizes_match_table_1_2() {
        // Seed Table 1.2 / reference §1.5: 72 + N²·1481·24 bytes.
        assert_eq!(points_per_fiber([72.0, 220.0], 0.1), 1481);
        assert_eq!(fiber_file_bytes(17, 1481), 72 + 289 * 1481 * 24);
    }

    /// A job meshing a spline fit takes the fit's time too (a 1000 × 1000 fit: minutes).
    #[test]
    fn a_spline_fit_adds_its_time() {
        let plain = with_surface(&fibers(33), 3840);
        let mut spec = fibers(33);
        spec.spline =
            Some(crate::spec::SplineSpec { rings: 1000, points: 1000, ..Default::default() });
        let fitted = with_surface(&spec, 3840);
        let fit = spline(1000, 1000);
        assert!((fitted.seconds - plain.seconds - fit.seconds).abs() < 1e-9);
        assert!(fitted.memory_bytes >= plain.memory_bytes && fit.seconds > 60.0);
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

    /// The model against the measured peaks it was calibrated on (see [`calibration`]):
    /// within 0.9–1.4× of the measurement, never below 0.9×.
    #[test]
    fn the_model_brackets_the_measured_peaks() {
        let mb = |e: &Estimate| e.memory_bytes as f64 / 1e6;
        let mut cases: Vec<(JobSpec, f64)> =
            vec![(fibers(9), 37.6), (fibers(17), 101.4), (fibers(33), 405.9)];
        let mut r6 = fibers(9);
        r6.fibers.as_mut().unwrap().refinement = 6;
        cases.push((r6, 312.5));
        let mut r10 = fibers(3);
        r10.fibers.as_mut().unwrap().refinement = 10;
        cases.push((r10, 1401.6));
        let mut g401 = JobSpec::new("s");
        g401.mesh.grid = 401;
        g401.mesh.points_per_ring = 1600;
        cases.push((g401, 712.8));
        let mut p60 = JobSpec::new("s");
        p60.mesh.points_per_ring = 60000;
        cases.push((p60, 89.3));
        let mut p100 = JobSpec::new("s");
        p100.mesh.points_per_ring = 100_000;
        cases.push((p100, 136.0));
        let mut s20 = JobSpec::new("s");
        s20.mesh.slices = 20000;
        cases.push((s20, 290.6));
        for (spec, measured) in cases {
            let ratio = mb(&estimate(&spec)) / measured;
            assert!((0.9..1.4).contains(&ratio), "{ratio:.2}× for {measured} MB: {spec:?}");
        }
        let s = synth(1000, 1000);
        assert!((0.9..1.4).contains(&(s.memory_bytes as f64 / 192e6)));
        let p = phantom(1000);
        assert!((0.9..1.4).contains(&(p.memory_bytes as f64 / 73.9e6)));
        // Seconds, CPU time of the measured runs (the guide the notes and
        // MYOMESH_MAX_SECONDS use).
        for (e, measured) in [(spline(200, 200), 6.7), (images(200, 0, 1000, false), 33.4)] {
            let ratio = e.seconds / measured;
            assert!((0.8..1.3).contains(&ratio), "{ratio:.2}× of {measured} s");
        }
    }

    /// The accepted-but-aborting values of issue 9 are priced far above a 24 GiB machine.
    #[test]
    fn the_runaway_values_are_priced_out() {
        assert!(estimate(&fibers(1025)).memory_bytes > 37_000_000_000);
        assert!(estimate(&fibers(4097)).memory_bytes > 596_000_000_000);
        assert!(synth(100_000, 100_000).memory_bytes > 240_000_000_000);
        let mut g = JobSpec::new("s");
        g.mesh.grid = 2001;
        g.mesh.points_per_ring = 8000;
        assert!(estimate(&g).memory_bytes > 20_000_000_000);
        // All mesher maxima at once (each alone now fits or is bounded).
        let mut p = JobSpec::new("s");
        p.mesh.points_per_ring = 100_000;
        p.mesh.slices = 100_000;
        assert!(estimate(&p).memory_bytes > 100_000_000_000);
    }

    #[test]
    fn output_bytes_of_a_fiber_job_match_the_files() {
        // fibers --fibers 33 on 72:220 wrote 38 707 488 + 34 157 856 + 98 812 372 + 530 738
        // + 1 132 bytes.
        let e = estimate(&fibers(33));
        let written = 38_707_488.0 + 34_157_856.0 + 98_812_372.0 + 530_738.0 + 1_132.0;
        let ratio = e.output_bytes as f64 / written;
        assert!((0.95..1.1).contains(&ratio), "{ratio}");
    }

    #[test]
    fn the_largest_values_do_not_overflow() {
        let mut spec = fibers(4097);
        spec.mesh.grid = 2001;
        spec.mesh.slices = 100_000;
        spec.mesh.points_per_ring = 100_000;
        let f = spec.fibers.as_mut().unwrap();
        f.refinement = 16;
        f.step = 1e-300;
        f.element_length = 1e-300;
        let e = estimate(&spec);
        assert!(e.memory_bytes > 1 << 50 && e.seconds.is_finite());
    }
}
