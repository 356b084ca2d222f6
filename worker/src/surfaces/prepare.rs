//! Stage `prepare` [seed 1.3.3; ref §4.1–4.2]: repair and place a raw muscle surface before
//! slicing — remove the interior element faces that cmgui exports (four-ray rule), close the
//! small holes that removal leaves, scale, translate, rotate and align the long axis with z.
//!
//! [`prepare`] runs the requested operations in this fixed order:
//!
//! 1. **remove interior** triangles ([`interior`]), in the input frame: the ray directions
//!    are defined with z along the muscle, as in the original; the tolerances are relative,
//!    so doing this before scaling gives the same result as the original's run on the cm mesh;
//! 2. **close holes** ([`holes`]): small, nearly planar boundary loops get a least-area patch;
//! 3. **scale, then translate**: p ↦ s·p + t (as `SurfaceParams`, and the CLI's
//!    `--scale`/`--translate`);
//! 4. **rotate** ([`Rotation`]) about its centre (default: the vertex centroid at this point);
//! 5. **align z** ([`align_z`]): the principal axis onto +z about the area centroid.
//!
//! The affine map from input to output coordinates (steps 3–5 composed) is reported, so the
//! output can be mapped back. On `left_biceps_brachii.stl` steps 1–2 reproduce the original's
//! 2124 removed / 3828 kept triangles and give a closed genus-0 surface (see the tests).

mod bvh;
mod compare;
mod holes;
mod interior;
mod transform;

pub use bvh::{Bvh, Nearest, closest_point_on_triangle};
pub use compare::{Hausdorff, HausdorffParams, OneSided, hausdorff};
pub use holes::{Hole, HoleParams, HoleReport, SkipReason, boundary_loops, close_holes};
pub use interior::{
    InteriorParams, ORIGINAL_DIRECTIONS, SEED_DIRECTIONS, interior_flags, ray_hits, removable,
    remove_flagged,
};
pub use transform::{
    AlignError, Alignment, CropMode, Rotation, Transform, align_z, crop_box, vertex_centroid,
};

use crate::surface::{Surface, SurfaceParams, Topology, compact};
use std::path::Path;
use std::time::Instant;

/// What [`prepare`] does; every operation is off or neutral by default.
#[derive(Debug, Clone, PartialEq)]
pub struct PrepareParams {
    /// Uniform scale factor s (finite, non-zero; 0.1 for mm → cm). Default 1.
    pub scale: f64,
    /// Translation t after scaling, output units. Default 0.
    pub translate: [f64; 3],
    /// Rotation after scaling and translation; `None` for none.
    pub rotate: Option<Rotation>,
    /// Remove interior triangles by the four-ray rule (step 1).
    pub remove_interior: bool,
    /// Close small boundary loops (step 2).
    pub close_holes: bool,
    /// Rotate the principal axis onto +z (step 5).
    pub align_z: bool,
    pub interior: InteriorParams,
    pub holes: HoleParams,
}

impl Default for PrepareParams {
    fn default() -> Self {
        PrepareParams {
            scale: 1.0,
            translate: [0.0; 3],
            rotate: None,
            remove_interior: false,
            close_holes: false,
            align_z: false,
            interior: InteriorParams::default(),
            holes: HoleParams::default(),
        }
    }
}

/// What [`prepare`] did.
#[derive(Debug, Clone, PartialEq)]
pub struct PrepareReport {
    /// Topology of the input.
    pub before: Topology,
    /// Triangles removed by the four-ray rule (0 if not requested).
    pub removed_triangles: usize,
    /// Topology right after removal (`None` if not requested): its `boundary_edges` are the
    /// holes, its `nonmanifold_edges` what removal could not resolve.
    pub after_removal: Option<Topology>,
    /// Boundary loops found and closed (`None` if not requested).
    pub holes: Option<HoleReport>,
    /// The map from input to output coordinates (steps 3–5).
    pub transform: Transform,
    /// The alignment (`None` if not requested).
    pub alignment: Option<Alignment>,
    /// Topology of the output.
    pub after: Topology,
    pub timings: Timings,
}

/// Wall-clock seconds per step (not deterministic; everything else in the report is).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Timings {
    pub remove_interior: f64,
    pub close_holes: f64,
    pub transform: f64,
    pub total: f64,
}

/// Why a surface cannot be prepared.
#[derive(Debug, thiserror::Error)]
pub enum PrepareError {
    #[error("prepare parameter {field} = {value} is invalid: {reason}")]
    InvalidParams { field: &'static str, value: f64, reason: &'static str },
    #[error("the input surface is invalid: {0}")]
    InvalidSurface(String),
    #[error("the four-ray rule flags all {triangles} triangles as interior")]
    AllRemoved { triangles: usize },
    #[error("align z: {0}")]
    Align(#[from] AlignError),
    #[error(transparent)]
    Read(#[from] myomesh_proto::stl::StlError),
    #[error(transparent)]
    Surface(#[from] crate::surface::SurfaceError),
}

/// Runs the requested operations in the order of the module documentation and returns the
/// new surface with a report. The output satisfies [`Surface::sanity_check`]; whether it is
/// closed is in `report.after` (holes that exceed [`HoleParams`] stay open).
pub fn prepare(
    surface: &Surface,
    params: &PrepareParams,
) -> Result<(Surface, PrepareReport), PrepareError> {
    let start = Instant::now();
    check_params(params)?;
    surface.sanity_check().map_err(PrepareError::InvalidSurface)?;
    if surface.triangles.is_empty() {
        return Err(PrepareError::InvalidSurface("no triangles".into()));
    }
    let before = surface.topology();
    let mut timings = Timings::default();
    let mut s = surface.clone();

    let (mut removed_triangles, mut after_removal) = (0, None);
    if params.remove_interior {
        let t = Instant::now();
        let flags = removable(&s, &interior_flags(&s, &params.interior));
        removed_triangles = flags.iter().filter(|&&f| f).count();
        if removed_triangles == s.triangles.len() {
            return Err(PrepareError::AllRemoved { triangles: removed_triangles });
        }
        s = remove_flagged(&s, &flags);
        after_removal = Some(s.topology());
        timings.remove_interior = t.elapsed().as_secs_f64();
    }

    let mut holes = None;
    if params.close_holes {
        let t = Instant::now();
        let (closed, report) = close_holes(&s, &params.holes);
        s = closed;
        holes = Some(report);
        timings.close_holes = t.elapsed().as_secs_f64();
    }

    let t = Instant::now();
    let mut transform = Transform::scale_translate(params.scale, params.translate);
    s = transform.apply_surface(&s);
    if let Some(rotation) = &params.rotate {
        // `check_params` has verified that the matrix exists.
        let m = rotation.matrix().unwrap_or(Transform::identity().linear);
        let c = rotation.center().unwrap_or_else(|| vertex_centroid(&s));
        let r = Transform::rotation_about(&m, c);
        s = r.apply_surface(&s);
        transform = transform.then(&r);
    }
    let mut alignment = None;
    if params.align_z {
        let (aligned, a) = align_z(&s)?;
        s = aligned;
        transform = transform.then(&a.transform);
        alignment = Some(a);
    }
    timings.transform = t.elapsed().as_secs_f64();
    let after = s.topology();
    timings.total = start.elapsed().as_secs_f64();
    let report = PrepareReport {
        before,
        removed_triangles,
        after_removal,
        holes,
        transform,
        alignment,
        after,
        timings,
    };
    Ok((s, report))
}

fn check_params(p: &PrepareParams) -> Result<(), PrepareError> {
    let bad = |field, value, reason| Err(PrepareError::InvalidParams { field, value, reason });
    if !(p.scale.is_finite() && p.scale != 0.0) {
        return bad("scale", p.scale, "must be finite and non-zero");
    }
    for (k, field) in ["translate.x", "translate.y", "translate.z"].into_iter().enumerate() {
        if !p.translate[k].is_finite() {
            return bad(field, p.translate[k], "must be finite");
        }
    }
    if let Some(r) = &p.rotate {
        if r.matrix().is_none() {
            return bad("rotate", f64::NAN, "angles must be finite and the axis non-zero");
        }
        if let Some(c) = r.center().filter(|c| !c.iter().all(|x| x.is_finite())) {
            return bad("rotate.center", c[0], "must be finite");
        }
    }
    if let Err((field, value, reason)) = p.interior.check() {
        return bad(field, value, reason);
    }
    if !(p.holes.planarity.is_finite() && p.holes.planarity >= 0.0) {
        return bad("holes.planarity", p.holes.planarity, "must be finite and ≥ 0");
    }
    Ok(())
}

/// Figures of [`benchmark_left_biceps`]: counts and wall-clock seconds.
#[derive(Debug, Clone, PartialEq)]
pub struct BicepsBenchmark {
    pub input_triangles: usize,
    pub removed: usize,
    pub kept: usize,
    pub holes: usize,
    pub triangles_added: usize,
    pub closed: bool,
    pub euler_characteristic: i64,
    /// Enclosed volume of the result, mm³ (biceps_full: 320 360).
    pub volume: f64,
    /// Sampled symmetric Hausdorff distance to `biceps_full.stl` shifted by −635 mm in z
    /// (`None` without that file).
    pub hausdorff_to_full: Option<Hausdorff>,
    pub read_seconds: f64,
    pub removal_seconds: f64,
    pub closing_seconds: f64,
}

/// Reads `left_biceps_brachii.stl`, removes the interior triangles and closes the holes with
/// default parameters, timing each step; with `full` (`biceps_full.stl`) also measures the
/// Hausdorff distance to it after shifting it by −635 mm in z (ref §7). For a `bench` command.
pub fn benchmark_left_biceps(
    left: &Path,
    full: Option<&Path>,
) -> Result<BicepsBenchmark, PrepareError> {
    let t = Instant::now();
    let soup = myomesh_proto::stl::read_stl_file(left, Default::default())?.triangles;
    let surface = crate::surface::from_triangles(&soup, &SurfaceParams::default())?;
    let read_seconds = t.elapsed().as_secs_f64();
    let params = PrepareParams { remove_interior: true, close_holes: true, ..Default::default() };
    let (out, report) = prepare(&surface, &params)?;
    let hausdorff_to_full = match full {
        Some(path) => {
            let soup = myomesh_proto::stl::read_stl_file(path, Default::default())?.triangles;
            let shift =
                SurfaceParams { translate: [0.0, 0.0, -635.0].into(), ..Default::default() };
            let reference = crate::surface::from_triangles(&soup, &shift)?;
            Some(hausdorff(&out, &reference, &HausdorffParams::default()))
        }
        None => None,
    };
    let holes = report.holes.as_ref();
    Ok(BicepsBenchmark {
        input_triangles: surface.triangles.len(),
        removed: report.removed_triangles,
        kept: surface.triangles.len() - report.removed_triangles,
        holes: holes.map_or(0, |h| h.holes.len()),
        triangles_added: holes.map_or(0, |h| h.holes.iter().map(|x| x.triangles_added).sum()),
        closed: report.after.closed,
        euler_characteristic: report.after.euler_characteristic,
        volume: out.signed_volume(),
        hausdorff_to_full,
        read_seconds,
        removal_seconds: report.timings.remove_interior,
        closing_seconds: report.timings.close_holes,
    })
}

#[cfg(test)]
mod tests;
