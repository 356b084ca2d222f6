//! Tendon meshes Ω_T,i [seed 1.4.8 Fig. 1.19, 1.5.7; ref §4.4]: Alg. 1 on a tendon part of
//! the surface, one structured tube per head, optionally sharing the muscle's end slice.

use super::LayerError;
use super::section::{Side, SplitPlane};
use crate::boundary::{self, BoundaryParams, BoundaryRing};
use crate::geom::Point2;
use crate::harmonic;
use crate::improve::{self, ImproveParams};
use crate::pipeline::{MeshError, MeshParams, MeshResult, grid_corner_points};
use crate::quadrangulate;
use crate::quality::{self, ElementQuality};
use crate::rings::{self, Ring, RingParams};
use crate::stack::HexMesh;
use crate::surface::Surface;
use crate::triangulate;
use myomesh_proto::quality::MeshQuality;
use myomesh_proto::spec::{Domain, MeshSpec, Triangulation};
use std::time::Instant;

/// Where a tendon meets the muscle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Attach {
    /// Free: meshed on its own like the original's tendons.
    #[default]
    Free,
    /// The tendon's top slice is the muscle's bottom slice (the distal tendon).
    MuscleBottom,
    /// The tendon's bottom slice is the muscle's top slice (the proximal tendon).
    MuscleTop,
}

/// One tendon part and how to mesh it.
#[derive(Debug, Clone, PartialEq)]
pub struct TendonSpec {
    /// Name of the tendon (file stem); tubes of a split get `a` / `b` appended.
    pub name: String,
    /// Alg. 1 options; `z_range` is the tendon's z-range (the crop), `multiple_loops` applies
    /// to an unsplit tendon. Attached tendons need the muscle's `grid` and `points_per_ring`.
    pub mesh: MeshSpec,
    /// Split a two-headed end into the tubes on both sides of this plane (part a:
    /// [`Side::Below`], part b: [`Side::Above`]); `None`: one tube.
    pub split: Option<SplitPlane>,
    pub attach: Attach,
    /// Stage parameters of Alg. 1 (defaults as documented per stage).
    pub params: MeshParams,
    /// Return a mesh with inverted elements instead of [`LayerError::Inverted`]. Default false.
    pub allow_inverted: bool,
    /// Smoothing passes on every non-shared slice's boundary points (Laplacian, factor ½,
    /// see `smooth_boundary`). Default 20: on the biceps' tendons, sliced horizontally while
    /// they lean up to ~28°, the sections zigzag at the scale of the surface's triangles and
    /// unsmoothed boundaries give inverted quads; 20–40 passes remove them (measured, see
    /// the tests). 0 keeps the boundary points on the surface exactly (Alg. 1 as is).
    pub boundary_smoothing: usize,
}

impl Default for TendonSpec {
    fn default() -> Self {
        TendonSpec {
            name: "tendon".to_string(),
            mesh: MeshSpec::default(),
            split: None,
            attach: Attach::Free,
            params: MeshParams::default(),
            allow_inverted: false,
            boundary_smoothing: 20,
        }
    }
}

/// The shared slice of an attached tube.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Interface {
    /// Slice index in the tendon mesh.
    pub tendon_slice: usize,
    /// Slice index in the muscle mesh.
    pub muscle_slice: usize,
    /// max over the slice's nodes of ‖p_T − p_M‖ ([`interface_distance`]); 0 when conforming.
    pub max_distance: f64,
}

/// One structured tube of a tendon.
#[derive(Debug, Clone)]
pub struct TendonTube {
    pub name: String,
    /// The side of the split plane, for a split tendon.
    pub side: Option<Side>,
    pub mesh: HexMesh,
    pub quality: MeshQuality,
    pub elements: ElementQuality,
    /// The boundary points the slices were built on (bottom to top).
    pub boundary: Vec<BoundaryRing>,
    pub interface: Option<Interface>,
    pub warnings: Vec<String>,
    /// Wall time of the tube, seconds.
    pub seconds: f64,
}

/// The tubes of one tendon (one, or two for a split end).
#[derive(Debug, Clone)]
pub struct TendonMesh {
    pub tubes: Vec<TendonTube>,
}

/// Meshes the tendon part `spec.mesh.z_range` of `surface` with Alg. 1 [seed 1.4; ref §4.4].
///
/// Per slice z_k (equidistant, both ends included) the cross-section is the surface's single
/// loop (or the largest under `MultipleLoops::Largest`), or, for a split tendon, the part of
/// the slice on the tube's side of the plane ([`SplitPlane::side_of_slice`]). Attached to the
/// muscle, the interface slice takes the muscle's boundary points and grid nodes unchanged
/// and the other slices' start points follow from it by plumb feet (seed 1.4.1's first
/// condition), outward from the interface; the interface is then checked node by node.
/// Every tube must have no inverted element (scaled Jacobian > 0) unless `allow_inverted`.
pub fn tendon(
    surface: &Surface,
    spec: &TendonSpec,
    muscle: Option<&MeshResult>,
) -> Result<TendonMesh, LayerError> {
    spec.mesh.validate().map_err(MeshError::from)?;
    let [bottom, top] = spec.mesh.z_range;
    let (zmin, zmax) = surface.z_range();
    if bottom < zmin || top > zmax {
        return Err(MeshError::ZRangeOutside { bottom, top, min: zmin, max: zmax }.into());
    }
    let attached = match (spec.attach, muscle) {
        (Attach::Free, _) => None,
        (_, None) => return Err(LayerError::MissingMuscle(spec.attach)),
        (_, Some(_)) if spec.split.is_some() => return Err(LayerError::SplitAttached),
        (a, Some(m)) => Some((a, m)),
    };
    let sides: Vec<Option<Side>> = match spec.split {
        None => vec![None],
        Some(_) => vec![Some(Side::Below), Some(Side::Above)],
    };
    let zs = rings::slice_heights(bottom, top, spec.mesh.slices);
    let mut tubes = Vec::with_capacity(sides.len());
    for side in sides {
        let start = Instant::now();
        let mut warnings = Vec::new();
        let ring_list = sections(surface, spec, &zs, side, &mut warnings)?;
        let name = match side {
            None => spec.name.clone(),
            Some(Side::Below) => format!("{}a", spec.name),
            Some(Side::Above) => format!("{}b", spec.name),
        };
        let mut tube = match attached {
            None => free_tube(&ring_list, spec, &zs)?,
            Some((a, m)) => attached_tube(&ring_list, spec, &zs, a, m)?,
        };
        tube.name = name;
        tube.side = side;
        tube.warnings.extend(warnings);
        if tube.quality.inverted_elements > 0 && !spec.allow_inverted {
            return Err(LayerError::Inverted {
                tube: tube.name,
                count: tube.quality.inverted_elements,
                min_scaled_jacobian: tube.quality.min_scaled_jacobian,
            });
        }
        tube.seconds = start.elapsed().as_secs_f64();
        tubes.push(tube);
    }
    Ok(TendonMesh { tubes })
}

/// max over (i, j) of ‖a(i, j, ka) − b(i, j, kb)‖: the distance between two slices that
/// should be the same nodes. Errors if the slice grids differ in size or a slice is missing.
pub fn interface_distance(
    a: &HexMesh,
    ka: usize,
    b: &HexMesh,
    kb: usize,
) -> Result<f64, LayerError> {
    if a.nx != b.nx || a.ny != b.ny || ka >= a.nz || kb >= b.nz {
        return Err(LayerError::InterfaceMismatch {
            what: "slice grids differ or a slice index is out of range",
            tendon: (a.nx * a.ny) as f64,
            muscle: (b.nx * b.ny) as f64,
        });
    }
    let mut d: f64 = 0.0;
    for j in 0..a.ny {
        for i in 0..a.nx {
            d = d.max((a.node(i, j, ka) - b.node(i, j, kb)).norm());
        }
    }
    Ok(d)
}

/// The cross-section of every slice.
fn sections(
    surface: &Surface,
    spec: &TendonSpec,
    zs: &[f64],
    side: Option<Side>,
    warnings: &mut Vec<String>,
) -> Result<Vec<Ring>, LayerError> {
    match (side, &spec.split) {
        (Some(side), Some(plane)) => zs
            .iter()
            .enumerate()
            .map(|(k, &z)| {
                let (ring, dropped) = plane.side_of_slice(surface, k, z, side)?;
                if !dropped.is_empty() {
                    warnings.push(format!(
                        "slice {k} at z = {z}: kept the largest piece on the {side:?} side, \
                         dropped areas {dropped:?}"
                    ));
                }
                Ok(ring)
            })
            .collect(),
        _ => {
            let p = RingParams { multiple_loops: spec.mesh.multiple_loops };
            let sliced = rings::slice(surface, zs, &p).map_err(MeshError::from)?;
            for s in &sliced {
                if !s.dropped_areas.is_empty() {
                    warnings.push(format!(
                        "slice {} at z = {}: kept the largest loop, dropped areas {:?}",
                        s.ring.index, s.ring.z, s.dropped_areas
                    ));
                }
            }
            Ok(sliced.into_iter().map(|s| s.ring).collect())
        }
    }
}

/// A free tube: boundary points as Alg. 1 places them, every slice meshed.
fn free_tube(rings: &[Ring], spec: &TendonSpec, zs: &[f64]) -> Result<TendonTube, LayerError> {
    let m = &spec.mesh;
    let bparams = BoundaryParams {
        points_per_ring: m.points_per_ring,
        start_x: m.start_x,
        grid_corners: grid_corner_points(m.domain, m.grid, m.points_per_ring),
    };
    let mut boundary = boundary::sample(rings, &bparams).map_err(MeshError::from)?;
    for b in &mut boundary {
        smooth_boundary(&mut b.points, spec.boundary_smoothing);
    }
    let grids = boundary.iter().map(|b| mesh_slice(b, spec)).collect::<Result<Vec<_>, _>>()?;
    finish(spec, zs, boundary, grids, None)
}

/// An attached tube: the interface slice is the muscle's, the others start from it.
fn attached_tube(
    rings: &[Ring],
    spec: &TendonSpec,
    zs: &[f64],
    attach: Attach,
    muscle: &MeshResult,
) -> Result<TendonTube, LayerError> {
    let mm = &muscle.mesh;
    let (kt, km) = match attach {
        Attach::MuscleBottom => (zs.len() - 1, 0),
        _ => (0, mm.nz.saturating_sub(1)),
    };
    let mismatch =
        |what, tendon: f64, muscle: f64| LayerError::InterfaceMismatch { what, tendon, muscle };
    let Some(shared) = muscle.boundary.get(km).filter(|_| muscle.boundary.len() == mm.nz) else {
        return Err(mismatch("boundary rings per slice", zs.len() as f64, mm.nz as f64));
    };
    if spec.mesh.grid != mm.nx || mm.nx != mm.ny {
        return Err(mismatch("grid", spec.mesh.grid as f64, mm.nx as f64));
    }
    if spec.mesh.points_per_ring != shared.points.len() {
        let ppr = spec.mesh.points_per_ring as f64;
        return Err(mismatch("points_per_ring", ppr, shared.points.len() as f64));
    }
    // Exact: both meshes put their end slices exactly on the z-range ends.
    if zs[kt] != shared.z || mm.node(0, 0, km).z != zs[kt] {
        return Err(mismatch("interface z", zs[kt], shared.z));
    }
    let mut boundary: Vec<Option<BoundaryRing>> = vec![None; zs.len()];
    boundary[kt] = Some(BoundaryRing { index: kt, z: zs[kt], points: shared.points.clone() });
    let order: Vec<usize> = if kt == 0 { (1..zs.len()).collect() } else { (0..kt).rev().collect() };
    let mut prev = shared.points[0];
    for &k in &order {
        let mut points =
            boundary::equidistant_from(&rings[k].points, prev, spec.mesh.points_per_ring);
        prev = points[0];
        smooth_boundary(&mut points, spec.boundary_smoothing);
        boundary[k] = Some(BoundaryRing { index: k, z: zs[k], points });
    }
    let boundary: Vec<BoundaryRing> = boundary.into_iter().flatten().collect();
    let mut grids = Vec::with_capacity(zs.len());
    for (k, b) in boundary.iter().enumerate() {
        grids.push(if k == kt { mm.slice(km) } else { mesh_slice(b, spec)? });
    }
    let mut tube = finish(spec, zs, boundary, grids, None)?;
    let max_distance = interface_distance(&tube.mesh, kt, mm, km)?;
    tube.interface = Some(Interface { tendon_slice: kt, muscle_slice: km, max_distance });
    Ok(tube)
}

fn finish(
    spec: &TendonSpec,
    zs: &[f64],
    boundary: Vec<BoundaryRing>,
    grids: Vec<Vec<Point2>>,
    interface: Option<Interface>,
) -> Result<TendonTube, LayerError> {
    let mesh = HexMesh::from_slices(spec.mesh.grid, &grids, zs).map_err(MeshError::from)?;
    let (quality, elements) = quality::evaluate(&mesh);
    Ok(TendonTube {
        name: String::new(),
        side: None,
        mesh,
        quality,
        elements,
        boundary,
        interface,
        warnings: Vec::new(),
        seconds: 0.0,
    })
}

/// One slice of Alg. 1 (the stages of `pipeline::mesh_slice`): triangulate → harmonic map →
/// quadrangulate → improve.
fn mesh_slice(ring: &BoundaryRing, spec: &TendonSpec) -> Result<Vec<Point2>, LayerError> {
    let (m, p) = (&spec.mesh, &spec.params);
    let (index, z) = (ring.index, ring.z);
    let tri = triangulate::triangulate(ring, m.triangulation, &p.triangulate)
        .map_err(|error| MeshError::Triangulate { index, z, error })?;
    let map = if m.triangulation == Triangulation::Fan {
        harmonic::solve_centred_fan(&tri, m.domain, &p.harmonic, &p.fan_centre).map(|(_, h)| h)
    } else {
        harmonic::solve(&tri, m.domain, &p.harmonic)
    }
    .map_err(|error| MeshError::Harmonic { index, z, error })?;
    let (grid, _) = quadrangulate::quadrangulate(ring, &map, m.domain, m.grid, &p.quadrangulate)
        .map_err(|error| MeshError::Quadrangulate { index, z, error })?;
    let mut points = grid.points;
    if m.improve && m.domain != Domain::Circle1 {
        let ip = ImproveParams { seed: m.seed.wrapping_add(index as u64), ..p.improve.clone() };
        improve::improve(&mut points, m.grid, &ip);
    }
    Ok(points)
}

/// `passes` Jacobi passes p_s ← p_s + ½((p_{s−1} + p_{s+1})/2 − p_s) on the closed ring of
/// boundary points (Laplacian smoothing with factor ½): removes the zigzag that slicing a thin,
/// tilted tendon surface leaves at the scale of its triangles. The points leave the surface
/// by at most the zigzag's amplitude.
fn smooth_boundary(points: &mut [Point2], passes: usize) {
    let n = points.len();
    for _ in 0..passes {
        let old = points.to_vec();
        for s in 0..n {
            let mid = Point2::from((old[(s + n - 1) % n].coords + old[(s + 1) % n].coords) / 2.0);
            points[s] = old[s] + (mid - old[s]) * 0.5;
        }
    }
}
