//! Stage `spline` [seed 1.3.4–1.3.5, ref §5]: a smooth tubular B-spline surface fitted to
//! the muscle surface, to remove segmentation noise before meshing (optional in the
//! pipeline).
//!
//! ```text
//! Surface ─rings::slice─▶ 12 rings ─boundary::sample─▶ 12 × 9 points ─fit─▶ TubularSpline
//!   ─to_surface─▶ closed Surface (side + planar caps) ─▶ the mesher
//! ```
//!
//! The surface is the tensor product S(u, v) = Σ_i Σ_j N_{i,p}(u) N_{j,q}(v) P_{i,j}
//! (seed eq. 1.1; all weights 1, so NURBS and B-spline coincide), u around the muscle, v along
//! it, degrees (p, q) = (3, 2) as in the original. The fit is the least-squares approximation
//! of Piegl & Tiller (A9.7, normal equations NᵀN P = NᵀQ) with centripetal parameters, in one
//! of three ways ([`FitMethod`]):
//!
//! * `Plain` — the seed's first approach: 10 × 12 points (first point appended), open knots;
//!   closed in position, but with a kink along the seam (Fig. 1.10a).
//! * `TripleWrap` — the seed's remedy: 28 × 12 points wrapping three times, 25 × 9 control
//!   points, then the middle period u ∈ [0.4, 0.7333] is kept (Fig. 1.10b, ref §5 step 6).
//!   The seam nearly matches, but only approximately.
//! * `Periodic` (default) — what the seed lacked "an implementation of": a closed uniform
//!   periodic knot vector in u, so S is C² across the seam by construction (C^{p−1} for
//!   degree p), clamped in v.
//!
//! [`seam_study`] measures the seam of all three on one surface (see the tests for the
//! biceps numbers).

mod basis;
mod fit;
mod tube;

pub use basis::KnotVector;
pub use fit::fit_rings;
pub use tube::{Derivatives, FitError, SeamReport, TubularSpline};

use crate::boundary::{self, BoundaryError, BoundaryParams};
use crate::geom::Point3;
use crate::rings::{self, RingParams, SliceError};
use crate::surface::Surface;

/// How the tube is closed around the muscle [seed 1.3.5].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum FitMethod {
    /// The seed's first approach: each ring's first point appended, open knot vector in u.
    Plain,
    /// The seed's trick: three copies of each ring plus its first point, open knots, one
    /// period cut out of the middle.
    TripleWrap,
    /// Uniform periodic knot vector in u: C^{p−1} across the seam by construction.
    #[default]
    Periodic,
}

impl FitMethod {
    /// All methods, in the order of the seed's discussion.
    pub const ALL: [FitMethod; 3] = [FitMethod::Plain, FitMethod::TripleWrap, FitMethod::Periodic];

    /// Lower-case name (`plain`, `triple-wrap`, `periodic`).
    pub fn name(self) -> &'static str {
        match self {
            FitMethod::Plain => "plain",
            FitMethod::TripleWrap => "triple-wrap",
            FitMethod::Periodic => "periodic",
        }
    }
}

/// Data parameters t_j: the increments are |ΔQ|^e with e = ½ (centripetal) or e = 1 (chord
/// length), normalized per ring (per column along v) and averaged over rings (columns).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Parametrization {
    /// e = ½, the original's `centripetal=True` (ref §5 step 5).
    #[default]
    Centripetal,
    ChordLength,
}

/// Control point counts per method (u) and along the muscle (v).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ControlCounts {
    /// Plain fit, around: 9 (10 data points; the original's ratio 25 : 28 gives 8.9).
    pub plain: usize,
    /// Triple-wrap fit, around the three wraps: 25, the original's `ctrlpts_size_u`
    /// (≈ 8 per period).
    pub triple_wrap: usize,
    /// Periodic fit, distinct control points around: 8 (≈ one period of the triple wrap;
    /// with 9 data points per ring, one less than interpolation).
    pub periodic: usize,
    /// Along the muscle: 9, the original's `ctrlpts_size_v` (12 rings).
    pub v: usize,
}

impl Default for ControlCounts {
    fn default() -> Self {
        ControlCounts { plain: 9, triple_wrap: 25, periodic: 8, v: 9 }
    }
}

impl ControlCounts {
    /// The u count for `method`.
    pub fn for_method(&self, method: FitMethod) -> usize {
        match method {
            FitMethod::Plain => self.plain,
            FitMethod::TripleWrap => self.triple_wrap,
            FitMethod::Periodic => self.periodic,
        }
    }
}

/// Closest-point search on the spline ([`TubularSpline::closest_point`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClosestPointParams {
    /// Start grid around (64) and along (24): finer than the control net (≤ 25 × 9), so the
    /// start lies in the closest point's basin.
    pub grid_u: usize,
    pub grid_v: usize,
    /// Newton iterations (30; it converges in < 10 on the biceps).
    pub max_iterations: usize,
    /// Step halvings before giving up on a direction (30).
    pub max_halvings: usize,
    /// Stop when |Δu| + |Δv| falls below this (1e-13, near rounding of parameters in [0, 1]).
    pub step_tolerance: f64,
}

impl Default for ClosestPointParams {
    fn default() -> Self {
        ClosestPointParams {
            grid_u: 64,
            grid_v: 24,
            max_iterations: 30,
            max_halvings: 30,
            step_tolerance: 1e-13,
        }
    }
}

/// Everything that tunes the fit; defaults are the original's (ref §5) unless said.
#[derive(Debug, Clone, PartialEq)]
pub struct SplineParams {
    pub method: FitMethod,
    /// Rings at equidistant z, bottom and top included: 12 [seed 1.3.5].
    pub rings: usize,
    /// Equidistant points per ring, start points aligned: 9 [seed 1.3.5].
    pub points: usize,
    /// Degree around (3) and along (2) [seed 1.3.5]; at most 5.
    pub degree_u: usize,
    pub degree_v: usize,
    pub control: ControlCounts,
    pub parametrization: Parametrization,
    /// Start c of the kept period u ∈ [c, c + ⅓] of the triple-wrap fit: 0.4, the
    /// original's `split_surface_u(…, 0.4)`. The original's end 0.4 + 0.6 · 0.5555 = 0.73333
    /// is one period up to its rounded 0.5555; here the period is exactly ⅓, since the three
    /// copies have identical parameter increments. Must lie in [0, ⅔].
    pub triple_wrap_cut: f64,
    pub closest: ClosestPointParams,
    /// Relative pivot below which the normal equations count as singular (1e-12 · max
    /// diagonal; well above rounding, far below any pivot of a well-posed fit).
    pub singular_pivot: f64,
    /// v samples of the seam report in [`fit_surface`] (101).
    pub seam_samples: usize,
}

impl Default for SplineParams {
    fn default() -> Self {
        SplineParams {
            method: FitMethod::Periodic,
            rings: 12,
            points: 9,
            degree_u: 3,
            degree_v: 2,
            control: ControlCounts::default(),
            parametrization: Parametrization::Centripetal,
            triple_wrap_cut: 0.4,
            closest: ClosestPointParams::default(),
            singular_pivot: 1e-12,
            seam_samples: 101,
        }
    }
}

impl SplineParams {
    /// Checks the numbers that do not depend on the data.
    pub fn validate(&self) -> Result<(), SplineError> {
        for (field, d) in [("degree_u", self.degree_u), ("degree_v", self.degree_v)] {
            if !(1..=5).contains(&d) {
                return Err(SplineError::Param { field, value: d as f64, allowed: "1 ..= 5" });
            }
        }
        if !(0.0..=2.0 / 3.0).contains(&self.triple_wrap_cut) {
            return Err(SplineError::Param {
                field: "triple_wrap_cut",
                value: self.triple_wrap_cut,
                allowed: "[0, 2/3]",
            });
        }
        if !(self.singular_pivot >= 0.0 && self.singular_pivot < 1.0) {
            return Err(SplineError::Param {
                field: "singular_pivot",
                value: self.singular_pivot,
                allowed: "[0, 1)",
            });
        }
        Ok(())
    }
}

/// Why no spline could be fitted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SplineError {
    #[error("spline parameter {field} = {value} is outside {allowed}")]
    Param { field: &'static str, value: f64, allowed: &'static str },
    #[error(
        "the z-range [{bottom}, {top}] is not an increasing range inside the surface, which \
         spans z ∈ [{}, {}]",
        *min as f32,
        *max as f32
    )]
    ZRange { bottom: f64, top: f64, min: f64, max: f64 },
    #[error("need at least 2 rings to fit a tube, got {0}")]
    TooFewRings(usize),
    #[error("need at least 3 points per ring, got {0}")]
    TooFewPoints(usize),
    #[error(
        "ring {ring} has {points} points, the first ring {expected}; all rings need the same count"
    )]
    RingSize { ring: usize, points: usize, expected: usize },
    #[error("ring {ring}, point {point}: non-finite coordinate")]
    NonFinite { ring: usize, point: usize },
    #[error(
        "ring {ring} has two coincident consecutive points; the parametrization needs distinct points"
    )]
    Coincident { ring: usize },
    #[error("rings {ring} and {} share a point; the rings must be at distinct heights", ring + 1)]
    CoincidentRings { ring: usize },
    #[error(
        "{control} control points in {direction} with degree {degree} for {data} data points: \
         need degree + 1 ≤ control points ≤ data points"
    )]
    ControlCount { direction: &'static str, control: usize, data: usize, degree: usize },
    #[error(
        "the least-squares system in {direction} is singular at row {row}: the data do not \
         determine the control points (too many control points for the data)"
    )]
    Singular { direction: &'static str, row: usize },
    #[error(transparent)]
    Slice(#[from] SliceError),
    #[error(transparent)]
    Boundary(#[from] BoundaryError),
}

/// What [`fit_surface`] measured.
#[derive(Debug, Clone, PartialEq)]
pub struct SplineReport {
    /// The data grid: `rings` rings × `points` points (z = the slice height).
    pub data: Vec<Vec<Point3>>,
    /// Distance of the data points to the surface, surface units.
    pub fit: FitError,
    pub seam: SeamReport,
}

/// Slices `surface` at `params.rings` equidistant heights in `z_range` (both ends included),
/// places `params.points` equidistant points with aligned start points on every ring
/// ([`boundary::sample`], start plane through the first ring's centroid) and fits
/// ([`fit_rings`]).
pub fn fit_surface(
    surface: &Surface,
    z_range: (f64, f64),
    params: &SplineParams,
) -> Result<(TubularSpline, SplineReport), SplineError> {
    params.validate()?;
    let data = ring_grid(surface, z_range, params)?;
    let spline = fit_rings(&data, params)?;
    let fit = spline.fit_error(&data, &params.closest);
    let seam = spline.seam_mismatch(params.seam_samples);
    Ok((spline, SplineReport { data, fit, seam }))
}

/// The data grid of [`fit_surface`]: rings × points on the surface.
pub fn ring_grid(
    surface: &Surface,
    (bottom, top): (f64, f64),
    params: &SplineParams,
) -> Result<Vec<Vec<Point3>>, SplineError> {
    if surface.vertices.is_empty() {
        return Err(SplineError::ZRange { bottom, top, min: f64::NAN, max: f64::NAN });
    }
    let (min, max) = surface.z_range();
    if !(bottom < top && bottom >= min && top <= max) {
        return Err(SplineError::ZRange { bottom, top, min, max });
    }
    if params.rings < 2 {
        return Err(SplineError::TooFewRings(params.rings));
    }
    let zs = rings::slice_heights(bottom, top, params.rings);
    let sliced = rings::slice(surface, &zs, &RingParams::default())?;
    let ring_list: Vec<_> = sliced.into_iter().map(|s| s.ring).collect();
    let bparams =
        BoundaryParams { points_per_ring: params.points, start_x: None, grid_corners: vec![] };
    let sampled = boundary::sample(&ring_list, &bparams)?;
    Ok(sampled
        .iter()
        .map(|b| b.points.iter().map(|p| Point3::new(p.x, p.y, b.z)).collect())
        .collect())
}

/// One row of [`seam_study`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SeamStudyRow {
    pub method: FitMethod,
    pub seam: SeamReport,
    /// Max and rms distance of the data points to the surface, surface units.
    pub fit_max: f64,
    pub fit_rms: f64,
}

/// Fits all three [`FitMethod`]s to the same data grid of `surface` in `z_range` (otherwise
/// `params`) and reports each one's seam and fit error — the comparison of seed Fig. 1.10.
pub fn seam_study(
    surface: &Surface,
    z_range: (f64, f64),
    params: &SplineParams,
) -> Result<Vec<SeamStudyRow>, SplineError> {
    params.validate()?;
    let data = ring_grid(surface, z_range, params)?;
    FitMethod::ALL
        .iter()
        .map(|&method| {
            let p = SplineParams { method, ..params.clone() };
            let spline = fit_rings(&data, &p)?;
            let fit = spline.fit_error(&data, &p.closest);
            Ok(SeamStudyRow {
                method,
                seam: spline.seam_mismatch(p.seam_samples),
                fit_max: fit.max,
                fit_rms: fit.rms,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests;
