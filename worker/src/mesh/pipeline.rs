//! The serial mesher (Alg. 1) as one call: surface → rings → boundary points → per slice
//! (triangulate → harmonic map → quadrangulate → improve) → stack → quality.
//!
//! Slices are independent after the boundary points are placed, so they are meshed on all
//! available cores; results are collected in slice order, so the output does not depend on
//! the thread count.

use crate::boundary::{self, BoundaryParams, BoundaryRing};
use crate::geom::Point2;
use crate::harmonic::{self, HarmonicParams};
use crate::improve::{self, ImproveParams};
use crate::progress::{Progress, Stage};
use crate::quadrangulate::{self, QuadParams};
use crate::quality::{self, ElementQuality};
use crate::rings::{self, RingParams};
use crate::stack::{HexMesh, StackError};
use crate::surface::Surface;
use crate::triangulate::{self, TriangulateParams};
use myomesh_proto::quality::MeshQuality;
use myomesh_proto::spec::{Domain, MeshSpec, Triangulation};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

/// Everything that tunes the mesher beyond the job spec; defaults as documented per stage.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct MeshParams {
    pub triangulate: TriangulateParams,
    pub harmonic: HarmonicParams,
    pub fan_centre: harmonic::FanCentreParams,
    pub quadrangulate: QuadParams,
    pub improve: ImproveParams,
}

/// The mesher's result.
#[derive(Debug, Clone)]
pub struct MeshResult {
    pub mesh: HexMesh,
    pub quality: MeshQuality,
    pub elements: ElementQuality,
    /// The boundary points the slices were built on.
    pub boundary: Vec<BoundaryRing>,
    /// Wall time per stage, seconds.
    pub stage_seconds: Vec<(String, f64)>,
    /// Nodes moved by untangling, summed over slices.
    pub untangle_moves: usize,
    pub rejected_smoothing_moves: usize,
    /// Grid points projected onto the nearest triangle image.
    pub projected_grid_points: usize,
    pub warnings: Vec<String>,
}

/// Why a mesh could not be built. Every variant names the slice (index and z) where it has one.
#[derive(Debug, thiserror::Error)]
pub enum MeshError {
    #[error(transparent)]
    Spec(#[from] myomesh_proto::spec::SpecError),
    #[error(
        "the z-range [{bottom}, {top}] is not inside the surface, which spans z ∈ [{}, {}]; \
         choose a range inside it",
        *min as f32,
        *max as f32
    )]
    ZRangeOutside { bottom: f64, top: f64, min: f64, max: f64 },
    #[error(transparent)]
    Slice(#[from] rings::SliceError),
    #[error(transparent)]
    Boundary(#[from] boundary::BoundaryError),
    /// The triangulation error names the slice itself.
    #[error("{error}")]
    Triangulate { index: usize, z: f64, error: triangulate::TriangulateError },
    #[error("slice {index} at z = {z}: {error}")]
    Harmonic { index: usize, z: f64, error: harmonic::HarmonicError },
    #[error("slice {index} at z = {z}: {error}")]
    Quadrangulate { index: usize, z: f64, error: quadrangulate::QuadError },
    #[error(transparent)]
    Stack(#[from] StackError),
}

/// Runs Alg. 1 on a prepared surface.
pub fn mesh3d(
    surface: &Surface,
    spec: &MeshSpec,
    params: &MeshParams,
    progress: &dyn Progress,
) -> Result<MeshResult, MeshError> {
    spec.validate()?;
    let mut timer = StageTimer::new();
    let [bottom, top] = spec.z_range;
    let (zmin, zmax) = surface.z_range();
    if bottom < zmin || top > zmax {
        return Err(MeshError::ZRangeOutside { bottom, top, min: zmin, max: zmax });
    }
    let zs = rings::slice_heights(bottom, top, spec.slices);
    progress.report(Stage::Rings, 0, zs.len());
    let ring_params = RingParams { multiple_loops: spec.multiple_loops };
    let sliced = rings::slice(surface, &zs, &ring_params)?;
    let mut warnings = Vec::new();
    for s in &sliced {
        if !s.dropped_areas.is_empty() {
            warnings.push(format!(
                "slice {} at z = {}: kept the loop continuing the slice below (the largest on the first), dropped {} other(s) of area {}",
                s.ring.index,
                s.ring.z,
                s.dropped_areas.len(),
                s.dropped_areas.iter().map(|a| format!("{a:.3}")).collect::<Vec<_>>().join(", ")
            ));
        }
    }
    let ring_list: Vec<_> = sliced.into_iter().map(|s| s.ring).collect();
    progress.report(Stage::Rings, zs.len(), zs.len());
    timer.lap("rings");

    let bparams = BoundaryParams {
        points_per_ring: spec.points_per_ring,
        start_x: spec.start_x,
        grid_corners: grid_corner_points(spec.domain, spec.grid, spec.points_per_ring),
    };
    let boundary = boundary::sample(&ring_list, &bparams)?;
    timer.lap("boundary");

    if spec.improve && spec.domain == Domain::Circle1 {
        warnings.push(
            "improvement skipped: the polar grid (circle1) has a collapsed centre and a seam \
             column, which the index-space improvement would tangle"
                .to_string(),
        );
    }
    let slice_params = SliceParams::new(spec, params);
    let (boundary, built) = if let SliceImprove::Improve(ip) = &slice_params.improve {
        improve_mesh(&ring_list, &bparams, boundary, &zs, &slice_params, ip, progress)?
    } else {
        let slices = mesh_slices(&boundary, &slice_params, progress)?;
        let grids: Vec<Vec<Point2>> = slices.iter().map(|s| s.points.clone()).collect();
        let mesh = HexMesh::from_slices(spec.grid, &grids, &zs)?;
        let (quality, elements) = quality::evaluate(&mesh);
        (boundary, Built { mesh, quality, elements, slices, reverted: 0, hex_moves: 0 })
    };
    let Built { mesh, quality, elements, slices, reverted, hex_moves } = built;
    timer.lap("slices");
    timer.lap("stack");
    progress.report(Stage::Quality, 0, 1);
    if reverted > 0 {
        warnings.push(format!(
            "--improve: {reverted} slice(s) kept without the quality pass, where it would \
             have lowered the hexahedra's minimum scaled Jacobian"
        ));
    }
    if quality.inverted_elements > 0 {
        let bad: Vec<String> = quality
            .slices
            .iter()
            .filter(|s| s.inverted_quads > 0)
            .take(10)
            .map(|s| format!("{} (z = {:.3})", s.index, s.z))
            .collect();
        warnings.push(format!(
            "{} inverted element(s) remain (min scaled Jacobian {:.4}); slices with inverted \
             quads: {}{}",
            quality.inverted_elements,
            quality.min_scaled_jacobian,
            bad.join(", "),
            if quality.slices.iter().filter(|s| s.inverted_quads > 0).count() > 10 {
                ", …"
            } else {
                ""
            }
        ));
    }
    timer.lap("quality");
    Ok(MeshResult {
        mesh,
        quality,
        elements,
        boundary,
        stage_seconds: timer.laps,
        untangle_moves: slices.iter().map(|s| s.untangle_moves).sum::<usize>() + hex_moves,
        rejected_smoothing_moves: slices.iter().map(|s| s.rejected).sum(),
        projected_grid_points: slices.iter().map(|s| s.projected).sum(),
        warnings,
    })
}

/// Boundary parameters of the slice grid's corners: for the square schemes and circle 2 the
/// grid corners (0,0), (n−1,0), (n−1,n−1), (0,n−1) (fractional when they fall between
/// boundary points); none for the polar scheme, whose boundary column has no corners.
pub fn grid_corner_points(domain: Domain, n: usize, n_ring: usize) -> Vec<f64> {
    if domain == Domain::Circle1 {
        return Vec::new();
    }
    [(0, 0), (n - 1, 0), (n - 1, n - 1), (0, n - 1)]
        .into_iter()
        .filter_map(|(i, j)| quadrangulate::boundary_parameter(domain, n, i, j, n_ring))
        .collect()
}

/// Wall-clock laps of the pipeline's stages.
#[derive(Debug)]
pub struct StageTimer {
    last: Instant,
    pub laps: Vec<(String, f64)>,
}

impl StageTimer {
    pub fn new() -> StageTimer {
        StageTimer { last: Instant::now(), laps: Vec::new() }
    }
    /// Records the time since the previous lap under `name`.
    pub fn lap(&mut self, name: &str) {
        let now = Instant::now();
        self.laps.push((name.to_string(), (now - self.last).as_secs_f64()));
        self.last = now;
    }
}

impl Default for StageTimer {
    fn default() -> Self {
        StageTimer::new()
    }
}

/// What to do after the pull-back of a slice's grid.
#[derive(Debug, Clone, PartialEq)]
pub enum SliceImprove {
    /// The seed's untouched pull-back (`--no-untangle`, or the polar grid).
    None,
    /// The default: untangle invalid and nearly flat quads ([`improve::untangle_on_ring`]).
    Untangle(ImproveParams),
    /// `--improve`: untangle and smooth ([`improve::improve_on_ring`]).
    Improve(ImproveParams),
}

/// The per-slice options of Alg. 1, from a job spec and the tunables.
#[derive(Debug, Clone)]
pub struct SliceParams<'a> {
    pub method: Triangulation,
    pub domain: Domain,
    pub n: usize,
    pub improve: SliceImprove,
    pub params: &'a MeshParams,
}

impl<'a> SliceParams<'a> {
    /// The per-slice options of `spec`: the polar grid (circle1) is never improved, its
    /// collapsed centre and seam column would be tangled by the index-space optimiser.
    pub fn new(spec: &MeshSpec, params: &'a MeshParams) -> SliceParams<'a> {
        let ip = ImproveParams { seed: spec.seed, ..params.improve.clone() };
        let improve = if spec.domain == Domain::Circle1 {
            SliceImprove::None
        } else if spec.improve {
            SliceImprove::Improve(ip)
        } else if spec.untangle {
            SliceImprove::Untangle(ip)
        } else {
            SliceImprove::None
        };
        SliceParams {
            method: spec.triangulation,
            domain: spec.domain,
            n: spec.grid,
            improve,
            params,
        }
    }
}

/// One meshed slice.
#[derive(Debug, Clone)]
pub struct SliceGrid {
    /// Grid nodes, index j·n + i.
    pub points: Vec<Point2>,
    pub untangle_moves: usize,
    pub rejected: usize,
    pub projected: usize,
    /// Quads left with a non-positive corner.
    pub remaining_invalid: usize,
    /// Under `--improve`: the grid after untangling alone, the fallback if the quality pass
    /// makes the stacked hexahedra worse.
    pub base: Option<Vec<Point2>>,
}

/// A stacked mesh and what built it.
struct Built {
    mesh: HexMesh,
    quality: MeshQuality,
    elements: ElementQuality,
    slices: Vec<SliceGrid>,
    /// Slices reverted to their untangled grids by [`keep_never_worse`].
    reverted: usize,
    /// Accepted moves of the stacked pass.
    hex_moves: usize,
}

/// Whether quality `a` is worse than `b` in inverted elements or minimum scaled Jacobian.
fn worse(a: &MeshQuality, b: &MeshQuality) -> bool {
    a.inverted_elements > b.inverted_elements
        || (a.inverted_elements == b.inverted_elements
            && a.min_scaled_jacobian < b.min_scaled_jacobian)
}

/// `--improve` on the whole mesh. First on boundary points whose grid corners turn by at
/// least sin 15° where a drift of the start point allows it
/// ([`boundary::IMPROVE_CORNER_TURN_TARGET`]: a corner on a flat stretch of the ring caps its
/// quads' corner sine, which no node move fixes); the slices are improved, then the stacked
/// pass ([`improve::hex`]) raises the hexahedra's smallest scaled Jacobian. If that mesh is
/// worse than the default one (inverted count, then minimum scaled Jacobian), the same is
/// done on the default boundary points, where every step is never worse than the default
/// mesh. Returns the boundary points used and the mesh.
fn improve_mesh(
    rings: &[rings::Ring],
    bparams: &BoundaryParams,
    default_boundary: Vec<BoundaryRing>,
    zs: &[f64],
    p: &SliceParams,
    ip: &ImproveParams,
    progress: &dyn Progress,
) -> Result<(Vec<BoundaryRing>, Built), MeshError> {
    let turned = boundary::corners::sample_turned(rings, bparams, &ip.corners)?;
    if turned != default_boundary {
        let first = improve_on(&turned, zs, p, ip, progress)?;
        let untangle = SliceParams { improve: SliceImprove::Untangle(ip.clone()), ..p.clone() };
        let default_slices = mesh_slices(&default_boundary, &untangle, progress)?;
        let grids: Vec<Vec<Point2>> = default_slices.iter().map(|s| s.points.clone()).collect();
        let (q0, _) = quality::evaluate(&HexMesh::from_slices(p.n, &grids, zs)?);
        if !worse(&first.quality, &q0) {
            return Ok((turned, first));
        }
    }
    let built = improve_on(&default_boundary, zs, p, ip, progress)?;
    Ok((default_boundary, built))
}

/// The slices of `boundary` improved, stacked, kept never worse than their untangled grids
/// ([`keep_never_worse`]), then the stacked pass.
fn improve_on(
    boundary: &[BoundaryRing],
    zs: &[f64],
    p: &SliceParams,
    ip: &ImproveParams,
    progress: &dyn Progress,
) -> Result<Built, MeshError> {
    let n = p.n;
    let mut slices = mesh_slices(boundary, p, progress)?;
    let grids: Vec<Vec<Point2>> = slices.iter().map(|s| s.points.clone()).collect();
    let mut mesh = HexMesh::from_slices(n, &grids, zs)?;
    let (mut quality, mut elements) = quality::evaluate(&mesh);
    let reverted = keep_never_worse(&mut mesh, &slices, zs, &mut quality, &mut elements)?;
    let mut grids: Vec<Vec<Point2>> = (0..mesh.nz).map(|k| mesh.slice(k)).collect();
    let mut hex_moves = 0;
    let info = improve::hex::optimise(&mut grids, zs, boundary, p.domain, n, &ip.hex);
    let stacked = HexMesh::from_slices(n, &grids, zs)?;
    let (q, e) = quality::evaluate(&stacked);
    if info.moves > 0 && !worse(&q, &quality) {
        for (s, g) in slices.iter_mut().zip(grids) {
            s.points = g;
        }
        (mesh, quality, elements) = (stacked, q, e);
        hex_moves = info.moves;
    }
    Ok(Built { mesh, quality, elements, slices, reverted, hex_moves })
}

/// The `--improve` guarantee on the stacked mesh: the quality pass works slice by slice and
/// never worsens a slice's quads, but a hexahedron's scaled Jacobian also has the factor
/// Δz/|d_k| of its node lines' tilt, which moves in neighbouring slices change. While the
/// improved mesh has more inverted elements or a lower minimum scaled Jacobian than the
/// untangled one, the two slices of its worst element go back to their untangled grids.
/// Returns the number of reverted slices.
fn keep_never_worse(
    mesh: &mut HexMesh,
    slices: &[SliceGrid],
    zs: &[f64],
    quality: &mut MeshQuality,
    elements: &mut ElementQuality,
) -> Result<usize, MeshError> {
    let n = mesh.nx;
    let base: Vec<Vec<Point2>> =
        slices.iter().map(|s| s.base.clone().unwrap_or_else(|| s.points.clone())).collect();
    let (bq, _) = quality::evaluate(&HexMesh::from_slices(n, &base, zs)?);
    let mut grids: Vec<Vec<Point2>> = slices.iter().map(|s| s.points.clone()).collect();
    let mut is_base = vec![false; grids.len()];
    let mut reverted = 0;
    while quality.inverted_elements > bq.inverted_elements
        || quality.min_scaled_jacobian < bq.min_scaled_jacobian
    {
        let worst = (0..elements.scaled_jacobian.len())
            .min_by(|&a, &b| elements.scaled_jacobian[a].total_cmp(&elements.scaled_jacobian[b]))
            .unwrap_or(0);
        let k = worst / ((n - 1) * (mesh.ny - 1));
        let mut changed = false;
        for s in [k, k + 1] {
            if !is_base[s] {
                grids[s] = base[s].clone();
                is_base[s] = true;
                reverted += 1;
                changed = true;
            }
        }
        if !changed {
            break; // both slices are the untangled ones: this element is the base's
        }
        *mesh = HexMesh::from_slices(n, &grids, zs)?;
        (*quality, *elements) = quality::evaluate(mesh);
    }
    Ok(reverted)
}

/// Meshes every slice, in parallel over the available cores; results in slice order.
fn mesh_slices(
    rings: &[BoundaryRing],
    p: &SliceParams,
    progress: &dyn Progress,
) -> Result<Vec<SliceGrid>, MeshError> {
    let threads =
        std::thread::available_parallelism().map_or(1, |n| n.get()).min(rings.len()).max(1);
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let mut results: Vec<Option<Result<SliceGrid, MeshError>>> =
        (0..rings.len()).map(|_| None).collect();
    let total = rings.len();
    std::thread::scope(|scope| {
        let handles: Vec<_> = (0..threads)
            .map(|_| {
                scope.spawn(|| {
                    let mut mine = Vec::new();
                    loop {
                        let k = next.fetch_add(1, Ordering::Relaxed);
                        if k >= total {
                            break;
                        }
                        mine.push((k, mesh_slice(&rings[k], p)));
                        done.fetch_add(1, Ordering::Relaxed);
                    }
                    mine
                })
            })
            .collect();
        // Progress is reported from the calling thread: `Progress` need not be `Sync`.
        while handles.iter().any(|h| !h.is_finished()) {
            progress.report(Stage::Slices, done.load(Ordering::Relaxed), total);
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        for h in handles {
            for (k, r) in h.join().expect("slice worker panicked") {
                results[k] = Some(r);
            }
        }
    });
    progress.report(Stage::Slices, total, total);
    results.into_iter().map(|r| r.expect("every slice was meshed")).collect()
}

/// Alg. 1 on one slice: triangulate → harmonic map → quadrangulate → untangle / improve.
pub fn mesh_slice(ring: &BoundaryRing, p: &SliceParams) -> Result<SliceGrid, MeshError> {
    let (index, z) = (ring.index, ring.z);
    let tri = triangulate::triangulate(ring, p.method, &p.params.triangulate)
        .map_err(|error| MeshError::Triangulate { index, z, error })?;
    let map = if p.method == Triangulation::Fan {
        harmonic::solve_centred_fan(&tri, p.domain, &p.params.harmonic, &p.params.fan_centre)
            .map(|(_, m)| m)
    } else {
        harmonic::solve(&tri, p.domain, &p.params.harmonic)
    }
    .map_err(|error| MeshError::Harmonic { index, z, error })?;
    let (grid, info) =
        quadrangulate::quadrangulate(ring, &map, p.domain, p.n, &p.params.quadrangulate)
            .map_err(|error| MeshError::Quadrangulate { index, z, error })?;
    let mut points = grid.points;
    let mut out = SliceGrid {
        points: Vec::new(),
        untangle_moves: 0,
        rejected: 0,
        projected: info.projected,
        remaining_invalid: 0,
        base: None,
    };
    let seeded = |ip: &ImproveParams| ImproveParams {
        seed: ip.seed.wrapping_add(index as u64),
        ..ip.clone()
    };
    let r = match &p.improve {
        SliceImprove::None => None,
        SliceImprove::Untangle(ip) => {
            Some(improve::untangle_on_ring(&mut points, p.n, Some(ring), p.domain, &seeded(ip)))
        }
        SliceImprove::Improve(ip) => {
            let ip = seeded(ip);
            let u = improve::untangle_on_ring(&mut points, p.n, Some(ring), p.domain, &ip);
            out.base = Some(points.clone());
            let mut r = improve::improve_on_ring(&mut points, p.n, Some(ring), p.domain, &ip);
            r.untangle_moves += u.untangle_moves;
            Some(r)
        }
    };
    if let Some(r) = r {
        out.untangle_moves = r.untangle_moves;
        out.rejected = r.rejected_smoothing_moves;
    }
    out.remaining_invalid = crate::quality::inverted_quads(&points, p.n, p.n);
    out.points = points;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::progress::Silent;
    use crate::synth::{HARD_NAMES, MuscleShape, Resolution};

    fn spec(shape: &MuscleShape, t: Triangulation, improve: bool) -> MeshSpec {
        MeshSpec {
            z_range: [0.05 * shape.length, 0.95 * shape.length],
            slices: 21,
            triangulation: t,
            improve,
            ..MeshSpec::default()
        }
    }

    #[test]
    fn hard_shapes_mesh_without_inverted_elements() {
        // Issue 9: the generated hard muscles (kidney with a horn and a notch, deep groove,
        // strong bend, waist, turning section), coarse: 0 inverted with the defaults and with
        // --improve, and --improve never worse than the default.
        for name in HARD_NAMES {
            let shape = MuscleShape::named(name).unwrap();
            let surface = shape.surface(Resolution { around: 64, along: 61 });
            for t in [Triangulation::Fan, Triangulation::Cdt] {
                let p = MeshParams::default();
                let base = mesh3d(&surface, &spec(&shape, t, false), &p, &Silent).unwrap();
                let imp = mesh3d(&surface, &spec(&shape, t, true), &p, &Silent).unwrap();
                let (b, q) = (&base.quality, &imp.quality);
                assert_eq!(b.inverted_elements, 0, "{name} + {t}: {:?}", base.warnings);
                assert_eq!(q.inverted_elements, 0, "{name} + {t} --improve");
                assert!(q.min_scaled_jacobian >= b.min_scaled_jacobian, "{name} + {t}");
                assert!(base.warnings.iter().all(|w| !w.contains("inverted")));
            }
        }
    }

    #[test]
    fn improve_is_never_worse_on_random_shapes_and_options() {
        // Issue 9's property, seeded and bounded (8 cases, coarse): on a generated muscle with
        // random concavity, groove, twist, bend and tilt, meshed with random triangulation,
        // domain, grid, points per ring and slices, `--improve` never has more inverted
        // elements nor a lower minimum scaled Jacobian than the default.
        let mut state: u64 = 0x9e37_79b9_7f4a_7c15;
        let mut next = move || {
            // SplitMix64: reproducible without a dependency.
            state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
            let mut z = state;
            z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
            ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
        };
        for case in 0..8 {
            let base_name = crate::synth::ALL_NAMES[(next() * 10.0) as usize % 10];
            let mut shape = MuscleShape::named(base_name).unwrap();
            shape.concavity = (shape.concavity + 0.3 * next()).min(0.6);
            shape.twist += 0.8 * (next() - 0.5);
            shape.tilt = [0.2 * (next() - 0.5), 0.2 * (next() - 0.5)];
            shape.bend = [shape.bend[0] + 6.0 * (next() - 0.5), shape.bend[1]];
            let surface = shape.surface(Resolution { around: 48, along: 41 });
            let t = if next() < 0.5 { Triangulation::Fan } else { Triangulation::Cdt };
            let domain = [Domain::Circle2, Domain::Square1, Domain::Square2][case % 3];
            let grid = 5 + 2 * (next() * 4.0) as usize;
            let mut s = spec(&shape, t, false);
            s.domain = domain;
            s.grid = grid;
            s.points_per_ring = 4 * (grid - 1) + (next() * 9.0) as usize;
            s.slices = 6 + (next() * 10.0) as usize;
            let p = MeshParams::default();
            let what = format!("case {case}: {base_name} {shape:?} {t} {domain:?} {s:?}");
            let Ok(base) = mesh3d(&surface, &s, &p, &Silent) else { continue };
            s.improve = true;
            let imp = mesh3d(&surface, &s, &p, &Silent).expect(&what);
            let (b, q) = (&base.quality, &imp.quality);
            assert!(q.inverted_elements <= b.inverted_elements, "{what}: {b:?} -> {q:?}");
            assert!(q.min_scaled_jacobian >= b.min_scaled_jacobian, "{what}: {b:?} -> {q:?}");
        }
    }

    #[test]
    fn the_seed_pull_back_is_kept_without_untangling() {
        // --no-untangle: the grids are the pull-back; a concave shape then has inverted
        // elements and a warning that says so, which the default removes.
        let shape = MuscleShape::named("deep-groove").unwrap();
        let surface = shape.surface(Resolution { around: 64, along: 61 });
        let mut s = spec(&shape, Triangulation::Cdt, false);
        s.untangle = false;
        let raw = mesh3d(&surface, &s, &MeshParams::default(), &Silent).unwrap();
        assert!(raw.quality.inverted_elements > 0, "{:?}", raw.quality.inverted_elements);
        assert!(raw.warnings.iter().any(|w| w.contains("inverted element")), "{:?}", raw.warnings);
        assert_eq!(raw.untangle_moves, 0);
    }
}
