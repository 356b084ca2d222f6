//! Euler vs RK4 on a field with known streamlines: ∇p = (−y, x, c) has the helices
//! x² + y² = r², angle θ = θ₀ + (z − z₀)/c as streamlines.

use super::{AnalyticField, Integrator, TraceParams, trace};
use crate::geom::{Point2, Point3, Vector3};
use crate::stack::HexMesh;

/// Pitch parameter c of the study's helix field.
pub const HELIX_C: f64 = 1.0;

/// The box [−1,1]² × [0,4] with 11 × 11 × 21 nodes (element edges 0.2, so h ≤ 0.1 is sane).
pub fn helix_box() -> HexMesh {
    let n = 11;
    let g: Vec<Point2> = (0..n * n)
        .map(|q| Point2::new(-1.0 + 0.2 * (q % n) as f64, -1.0 + 0.2 * (q / n) as f64))
        .collect();
    let zs: Vec<f64> = (0..21).map(|k| 0.2 * k as f64).collect();
    HexMesh { nx: n, ny: n, nz: zs.len(), nodes: stack(&g, &zs) }
}

fn stack(g: &[Point2], zs: &[f64]) -> Vec<Point3> {
    zs.iter().flat_map(|&z| g.iter().map(move |p| Point3::new(p.x, p.y, z))).collect()
}

/// Distance at the top plane z = 4 between the traced streamline through (0.5, 0, 2) and
/// the exact helix point (0.5 cos(2/c), 0.5 sin(2/c), 4); NaN if tracing failed.
pub fn helix_error(integrator: Integrator, step: f64) -> f64 {
    helix_error_with(&TraceParams { integrator, step, threads: 1, ..TraceParams::default() })
}

/// [`helix_error`] with any tracer parameters.
pub fn helix_error_with(params: &TraceParams) -> f64 {
    helix_error_and_steps(params).0
}

/// [`helix_error_with`] and the number of accepted integration steps.
pub fn helix_error_and_steps(params: &TraceParams) -> (f64, u64) {
    let mesh = helix_box();
    let field = AnalyticField::new(&mesh, |x: Point3| Vector3::new(-x.y, x.x, HELIX_C));
    let seed = Point3::new(0.5, 0.0, 2.0);
    let Ok(r) = trace(&field, &[seed], params) else {
        return (f64::NAN, 0);
    };
    let top = r.lines[0].points.last().copied().unwrap_or(seed);
    let angle = (4.0 - seed.z) / HELIX_C;
    ((top - Point3::new(0.5 * angle.cos(), 0.5 * angle.sin(), 4.0)).norm(), r.stats.steps)
}

/// (h, Euler error, RK4 error) at the top plane for h = 0.1, 0.05, 0.02, 0.01 (mesh units;
/// the streamline runs 2√2 ≈ 2.83 units of arc from the seed to the top).
pub fn euler_rk4_study() -> Vec<(f64, f64, f64)> {
    [0.1, 0.05, 0.02, 0.01]
        .iter()
        .map(|&h| (h, helix_error(Integrator::Euler, h), helix_error(Integrator::Rk4, h)))
        .collect()
}
