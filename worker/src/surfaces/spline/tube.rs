//! The fitted tubular B-spline surface [seed 1.3.4, eq. (1.1)]: evaluation with derivatives,
//! the seam measurement, closest points, and sampling to a closed triangle surface.
//!
//! S(u, v) = Σ_i Σ_j N_{i,p}(ũ) N_{j,q}(v) P_{i mod n_u, j}, where the public parameter
//! u ∈ [0, 1] maps affinely onto a window [a, b] of the u-knot domain, ũ = a + u (b − a),
//! so ∂S/∂u = (b − a) ∂S/∂ũ. For the plain and periodic fits the window is the whole domain
//! [0, 1]; for the triple-wrap fit it is one period [c, c + ⅓] of the three-times-wrapped
//! surface — the same surface the original obtains by splitting at u = 0.4 and 0.7333 and
//! renormalizing the knots, without the knot insertion. The index wrap i mod n_u only acts
//! for the periodic fit (there the basis count is n_u + p); otherwise the basis count is n_u.

use super::basis::KnotVector;
use super::{ClosestPointParams, FitMethod};
use crate::geom::{Point3, Vector3};
use crate::surface::Surface;

/// A tensor-product B-spline tube: u around (closed), v along (open).
#[derive(Debug, Clone, PartialEq)]
pub struct TubularSpline {
    method: FitMethod,
    u_knots: KnotVector,
    v_knots: KnotVector,
    n_u: usize,
    n_v: usize,
    /// Control points P_{i,j} at index i·n_v + j.
    control: Vec<Point3>,
    u_window: (f64, f64),
}

/// S and its partial derivatives up to second order at one (u, v).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Derivatives {
    pub point: Point3,
    pub su: Vector3,
    pub sv: Vector3,
    pub suu: Vector3,
    pub suv: Vector3,
    pub svv: Vector3,
}

/// How well the two sides of the seam u = 0 and u = 1 fit together, over v samples.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SeamReport {
    /// max_v |S(0, v) − S(1, v)|, surface units.
    pub max_position_gap: f64,
    /// max_v ∠(S_u(0, v), S_u(1, v)), degrees: the kink of the seam.
    pub max_tangent_angle_deg: f64,
    /// max_v |κ(0, v) − κ(1, v)| of the u-isocurve curvature κ = |S_u × S_uu| / |S_u|³,
    /// 1/surface units.
    pub max_curvature_jump: f64,
}

/// Distances of data points to the surface.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitError {
    pub max: f64,
    pub rms: f64,
}

impl TubularSpline {
    pub(super) fn new(
        method: FitMethod,
        u_knots: KnotVector,
        v_knots: KnotVector,
        n_u: usize,
        n_v: usize,
        control: Vec<Point3>,
        u_window: (f64, f64),
    ) -> TubularSpline {
        TubularSpline { method, u_knots, v_knots, n_u, n_v, control, u_window }
    }

    /// The fit that made this surface.
    pub fn method(&self) -> FitMethod {
        self.method
    }

    /// Distinct control points around × along.
    pub fn control_counts(&self) -> (usize, usize) {
        (self.n_u, self.n_v)
    }

    /// Control points, P_{i,j} at index i·n_v + j.
    pub fn control_points(&self) -> &[Point3] {
        &self.control
    }

    /// Degrees (p in u, q in v).
    pub fn degrees(&self) -> (usize, usize) {
        (self.u_knots.degree, self.v_knots.degree)
    }

    /// S(u, v); u outside [0, 1] wraps for the periodic fit and is clamped otherwise, v is
    /// clamped to [0, 1].
    pub fn eval(&self, u: f64, v: f64) -> Point3 {
        self.evaluate(u, v, 0).point
    }

    /// S, S_u, S_v, S_uu, S_uv, S_vv at (u, v) (parameters treated as in [`Self::eval`]).
    pub fn derivatives(&self, u: f64, v: f64) -> Derivatives {
        self.evaluate(u, v, 2)
    }

    fn evaluate(&self, u: f64, v: f64, order: usize) -> Derivatives {
        let u = if self.method == FitMethod::Periodic && !(0.0..=1.0).contains(&u) {
            u.rem_euclid(1.0)
        } else {
            u.clamp(0.0, 1.0)
        };
        let v = v.clamp(0.0, 1.0);
        let (a, b) = self.u_window;
        let scale = b - a;
        let (su, bu) = self.u_knots.basis_derivatives(a + u * scale, order);
        let (sv, bv) = self.v_knots.basis_derivatives(v, order);
        let (p, q) = (self.u_knots.degree, self.v_knots.degree);
        // Sum over the (p+1)(q+1) active control points of Nu^(ku) Nv^(kv) P.
        let mut acc = [[Vector3::zeros(); 3]; 3];
        for r in 0..=p {
            let i = (su - p + r) % self.n_u;
            let mut row = [Vector3::zeros(); 3];
            for s in 0..=q {
                let c = self.control[i * self.n_v + sv - q + s].coords;
                for (kv, rv) in row.iter_mut().enumerate().take(order + 1) {
                    *rv += c * bv[kv][s];
                }
            }
            for ku in 0..=order {
                for kv in 0..=order - ku {
                    acc[ku][kv] += row[kv] * bu[ku][r];
                }
            }
        }
        Derivatives {
            point: Point3::from(acc[0][0]),
            su: acc[1][0] * scale,
            sv: acc[0][1],
            suu: acc[2][0] * scale * scale,
            suv: acc[1][1] * scale,
            svv: acc[0][2],
        }
    }

    /// The seam kink over `samples` equidistant v ∈ [0, 1] (at least 2): position gap,
    /// tangent angle and curvature jump between u = 0 and u = 1 (each side evaluated from its
    /// own knot span, u = 1 as the left limit).
    pub fn seam_mismatch(&self, samples: usize) -> SeamReport {
        let n = samples.max(2);
        let mut rep = SeamReport {
            max_position_gap: 0.0,
            max_tangent_angle_deg: 0.0,
            max_curvature_jump: 0.0,
        };
        for j in 0..n {
            let v = j as f64 / (n - 1) as f64;
            let (a, b) = (self.derivatives(0.0, v), self.derivatives(1.0, v));
            rep.max_position_gap = rep.max_position_gap.max((a.point - b.point).norm());
            let cos = a.su.dot(&b.su) / (a.su.norm() * b.su.norm());
            // atan2 of |a × b| and a·b is accurate near 0, unlike acos.
            let angle = a.su.cross(&b.su).norm().atan2(a.su.dot(&b.su)).to_degrees();
            if cos.is_finite() {
                rep.max_tangent_angle_deg = rep.max_tangent_angle_deg.max(angle);
            }
            let jump = (curvature(&a) - curvature(&b)).abs();
            if jump.is_finite() {
                rep.max_curvature_jump = rep.max_curvature_jump.max(jump);
            }
        }
        rep
    }

    /// Distance of every data point to the surface: max and root mean square.
    pub fn fit_error(&self, data: &[Vec<Point3>], params: &ClosestPointParams) -> FitError {
        let (mut max, mut sum, mut count) = (0.0f64, 0.0, 0usize);
        for p in data.iter().flatten() {
            let (_, _, d) = self.closest_point(*p, params);
            max = max.max(d);
            sum += d * d;
            count += 1;
        }
        FitError { max, rms: if count == 0 { 0.0 } else { (sum / count as f64).sqrt() } }
    }

    /// The closest surface point to x: (u, v, distance). Start at the nearest point of a
    /// `grid_u` × `grid_v` parameter grid, then Newton on f(u, v) = ½ |S(u, v) − x|² with
    /// gradient (r·S_u, r·S_v), r = S − x, and Hessian
    /// [[S_u·S_u + r·S_uu, S_u·S_v + r·S_uv], [·, S_v·S_v + r·S_vv]] (Gauss–Newton where
    /// that is not positive definite), halving steps that do not decrease f.
    pub fn closest_point(&self, x: Point3, params: &ClosestPointParams) -> (f64, f64, f64) {
        let (gu, gv) = (params.grid_u.max(2), params.grid_v.max(2));
        let (mut u, mut v, mut best) = (0.0, 0.0, f64::INFINITY);
        for i in 0..gu {
            for j in 0..gv {
                let (uu, vv) = (i as f64 / gu as f64, j as f64 / (gv - 1) as f64);
                let d = (self.eval(uu, vv) - x).norm_squared();
                if d < best {
                    (u, v, best) = (uu, vv, d);
                }
            }
        }
        for _ in 0..params.max_iterations {
            let d = self.derivatives(u, v);
            let r = d.point - x;
            let g = [r.dot(&d.su), r.dot(&d.sv)];
            let mut h = [
                d.su.dot(&d.su) + r.dot(&d.suu),
                d.su.dot(&d.sv) + r.dot(&d.suv),
                d.sv.dot(&d.sv) + r.dot(&d.svv),
            ];
            if !(h[0] > 0.0 && h[0] * h[2] - h[1] * h[1] > 0.0) {
                h = [d.su.dot(&d.su), d.su.dot(&d.sv), d.sv.dot(&d.sv)];
            }
            let det = h[0] * h[2] - h[1] * h[1];
            if det.is_nan() || det <= 0.0 {
                break;
            }
            let du = -(h[2] * g[0] - h[1] * g[1]) / det;
            let dv = -(h[0] * g[1] - h[1] * g[0]) / det;
            let mut step = 1.0;
            let mut moved = false;
            for _ in 0..params.max_halvings {
                let (nu, nv) = (self.wrap_u(u + step * du), (v + step * dv).clamp(0.0, 1.0));
                let nd = (self.eval(nu, nv) - x).norm_squared();
                if nd <= best {
                    moved = (nu - u).abs() + (nv - v).abs() > params.step_tolerance;
                    (u, v, best) = (nu, nv, nd);
                    break;
                }
                step *= 0.5;
            }
            if !moved {
                break;
            }
        }
        (u, v, best.sqrt())
    }

    /// Heights of the planar caps of [`Self::to_surface`] with `n_u` samples around: the mean
    /// z of S(u_i, 0) and of S(u_i, 1). Between them every horizontal plane cuts the side.
    pub fn cap_heights(&self, n_u: usize) -> (f64, f64) {
        let nu = n_u.max(3);
        let mean =
            |v: f64| (0..nu).map(|i| self.eval(i as f64 / nu as f64, v).z).sum::<f64>() / nu as f64;
        (mean(0.0), mean(1.0))
    }

    fn wrap_u(&self, u: f64) -> f64 {
        if self.method == FitMethod::Periodic { u.rem_euclid(1.0) } else { u.clamp(0.0, 1.0) }
    }

    /// Samples the tube at u_i = i/n_u (i < n_u, the column u = 1 is identified with u = 0)
    /// and v_j = j/(n_v − 1), and triangulates it, normals outward for counter-clockwise
    /// rings; vertex (i, j) has index j·n_u + i. With `caps`, the bottom and top sample
    /// rings are closed by fans to their vertex means (two extra vertices, bottom then top)
    /// and the result is a closed genus-0 2-manifold.
    ///
    /// The caps are planar: the end curves S(u, 0), S(u, 1) of a fit with interpolated end
    /// rings lie in the end rings' planes (see the `fit` module), so the end sample rings are
    /// snapped to their mean z (a rounding-level change) and each cap is exactly the plane
    /// z = z(v = 0) resp. z(v = 1). Slices of the result are complete for z strictly between
    /// the caps ([`Self::cap_heights`]), as long as the isocurves between are not tilted past
    /// them. Counts are raised to n_u ≥ 3, n_v ≥ 2.
    pub fn to_surface(&self, n_u: usize, n_v: usize, caps: bool) -> Surface {
        let (nu, nv) = (n_u.max(3), n_v.max(2));
        let mut vertices = Vec::with_capacity(nu * nv + 2);
        for j in 0..nv {
            let v = j as f64 / (nv - 1) as f64;
            let start = vertices.len();
            vertices.extend((0..nu).map(|i| self.eval(i as f64 / nu as f64, v)));
            if caps && (j == 0 || j + 1 == nv) {
                let z = vertices[start..].iter().map(|p| p.z).sum::<f64>() / nu as f64;
                vertices[start..].iter_mut().for_each(|p| p.z = z);
            }
        }
        let id = |i: usize, j: usize| (j * nu + i % nu) as u32;
        let mut triangles = Vec::with_capacity(2 * nu * nv);
        for j in 0..nv - 1 {
            for i in 0..nu {
                let (a, b, c, d) = (id(i, j), id(i + 1, j), id(i + 1, j + 1), id(i, j + 1));
                triangles.push([a, b, c]);
                triangles.push([a, c, d]);
            }
        }
        if caps {
            for (j, top) in [(0, false), (nv - 1, true)] {
                let ring = &vertices[j * nu..(j + 1) * nu];
                let centre =
                    Point3::from(ring.iter().map(|p| p.coords).sum::<Vector3>() / nu as f64);
                let c = vertices.len() as u32;
                vertices.push(centre);
                for i in 0..nu {
                    let (a, b) = (id(i, j), id(i + 1, j));
                    triangles.push(if top { [c, a, b] } else { [c, b, a] });
                }
            }
        }
        Surface { vertices, triangles }
    }
}

/// Curvature of the u-isocurve, |S_u × S_uu| / |S_u|³.
fn curvature(d: &Derivatives) -> f64 {
    d.su.cross(&d.suu).norm() / d.su.norm().powi(3)
}
