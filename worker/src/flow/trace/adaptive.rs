//! The error-controlled integrator [`Integrator::Rk45`](super::Integrator::Rk45): the
//! Dormand–Prince 5(4) embedded pair (Dormand & Prince 1980; Hairer, Nørsett & Wanner,
//! *Solving ODEs I*, §II.4–II.5) on the unit direction d = ±∇p/|∇p|, with the standard
//! step-size controller and cubic Hermite dense output.
//!
//! One step of length h from x with stages k₁ … k₇ (k₁ = d(x), FSAL: k₇ = d(x₁)):
//! x₁ = x + h Σ bᵢ kᵢ (fifth order), local error estimate e = h Σ (bᵢ − b̂ᵢ) kᵢ against the
//! embedded fourth-order solution. The step is accepted if |e| ≤ tol, and the next step is
//! h' = h · min(5, max(0.2, 0.9 (tol/|e|)^{1/5})), capped by the largest step (Hairer et al.
//! Eq. II.4.13 with the usual safety factor 0.9 and limits 0.2 … 5). The gradient of a
//! Q1/Q2 solution jumps across element faces; the controller sees such a kink as a large
//! error and shortens the step there, so the result keeps the tolerance where the field is
//! smooth and pays a few rejected steps per face where it is not.
//!
//! Dense output: the accepted step's chord is filled with points at most
//! [`AdaptiveParams::output_spacing`] apart on the cubic Hermite interpolant through
//! (x, h k₁) and (x₁, h k₇), error O(h⁴) — the fiber stage interpolates linearly between
//! consecutive points, so their spacing, not the step, bounds its chord error.
//!
//! A stage outside the mesh (the streamline runs along the surface) halves the step; at the
//! smallest step the step is an Euler step, as in RK4's fallback.

use super::Termination;
use super::integrate::Tracer;
use super::locate::Located;
use crate::geom::{Point3, Vector3};

/// Tunables of the error-controlled integrators ([`Integrator::Rk45`](super::Integrator::Rk45)
/// and the long steps of [`Integrator::Hybrid`](super::Integrator::Hybrid)).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdaptiveParams {
    /// Largest accepted local error |e| per step (the embedded estimate), mesh units.
    /// Default 1e-4. The fiber stages set it from the fiber element length L
    /// ([`AdaptiveParams::for_element_length`]): 10⁻⁵ L per step, so that even a few hundred
    /// long steps per fiber, their errors added up, stay below 1 % of L (measured on the biceps
    /// 33 × 33: the hybrid fibers differ from RK4's at h = 0.01 by well under that, see the
    /// README).
    pub tolerance: f64,
    /// The same for the long steps of [`Integrator::Hybrid`](super::Integrator::Hybrid), which
    /// must land on RK4's points near the element faces: RK4's fixed step map is discontinuous
    /// there (a stage on the other side of a face changes the step by up to h·|Δd|/3), so a
    /// point off by δ flips a stage with a chance of about δ/h per face. Default 1e-10: with
    /// ~10⁵ face crossings per 33 × 33 job the expected number of flips stays far below one.
    pub hybrid_tolerance: f64,
    /// Largest step, mesh units; `None`: the shortest edge of the element the step starts in,
    /// so that a step never skips an element and point location stays local.
    pub max_step: Option<f64>,
    /// Largest long step of [`Integrator::Hybrid`](super::Integrator::Hybrid), mesh units, on
    /// top of `max_step`; `None`: no further limit. [`AdaptiveParams::for_element_length`]
    /// sets 3 L (L the fiber element length): a long step's points between its ends come from
    /// the cubic Hermite interpolant, whose O(H⁴) error the step control does not see. Measured
    /// on the biceps 33 × 33 (`bench --fibers 33`, `MYOMESH_HYBRID_TOLS=1e-9@H`, largest
    /// deviation from RK4's key fibers): unimproved mesh 0.359 % for H = 0.2 … 0.5 mm, 1.16 %
    /// for H = 1 mm and without a limit (steps up to the element edge, ~1.5 mm; near an end
    /// plane, where the fibers bend); improved mesh (the `fibers` default) 0.457 % for every H.
    pub hybrid_max_step: Option<f64>,
    /// Smallest step, mesh units; below it a step is taken as it is (the controller gives up
    /// on that step, counted in [`super::TraceStats::forced_steps`]). `None`: the trace
    /// step h (`TraceParams::step`, the seed's 0.01).
    pub min_step: Option<f64>,
    /// Largest distance between consecutive output points (dense output), mesh units.
    /// Default 0.05: half the biceps fiber element length (chord error ≤ s²/(8R) ≈ 1.6e-5 mm
    /// on the biceps' tightest fiber curvature radius R ≈ 20 mm).
    pub output_spacing: f64,
    /// Stop each step just before the next element face and cross the face with a tiny
    /// Euler step, so that no step straddles a jump of the field (the Q1/Q2 gradient is
    /// discontinuous across faces; the embedded error estimate does not see such a kink
    /// reliably). Default true; false: plain Dormand–Prince.
    pub element_faces: bool,
}

impl Default for AdaptiveParams {
    fn default() -> Self {
        AdaptiveParams {
            tolerance: 1e-4,
            hybrid_tolerance: 1e-10,
            max_step: None,
            hybrid_max_step: None,
            min_step: None,
            output_spacing: 0.05,
            element_faces: true,
        }
    }
}

impl AdaptiveParams {
    /// Tolerance 1e-5 · `length`, hybrid tolerance [`HYBRID_RELATIVE_TOLERANCE`] · `length`,
    /// the hybrid's long steps at most 3 · `length`, and output spacing `length`/2 for fibers of
    /// element length `length`.
    pub fn for_element_length(length: f64) -> AdaptiveParams {
        AdaptiveParams {
            tolerance: 1e-5 * length,
            hybrid_tolerance: HYBRID_RELATIVE_TOLERANCE * length,
            hybrid_max_step: Some(3.0 * length),
            output_spacing: 0.5 * length,
            ..AdaptiveParams::default()
        }
    }
}

/// [`AdaptiveParams::hybrid_tolerance`] per fiber element length: 1e-9, i.e. 1e-10 mm for the
/// biceps' 0.1 mm (see the field's docs for why it is this tight; measured on the biceps
/// 33 × 33, see the README).
pub const HYBRID_RELATIVE_TOLERANCE: f64 = 1e-9;

/// Rows a₂ … a₇ of the Dormand–Prince matrix (nodes c = 1/5, 3/10, 4/5, 8/9, 1, 1 are the
/// row sums); row 7 is b, the fifth-order weights (FSAL).
pub(super) const A: [[f64; 6]; 6] = [
    [1.0 / 5.0, 0.0, 0.0, 0.0, 0.0, 0.0],
    [3.0 / 40.0, 9.0 / 40.0, 0.0, 0.0, 0.0, 0.0],
    [44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0, 0.0, 0.0, 0.0],
    [19372.0 / 6561.0, -25360.0 / 2187.0, 64448.0 / 6561.0, -212.0 / 729.0, 0.0, 0.0],
    [9017.0 / 3168.0, -355.0 / 33.0, 46732.0 / 5247.0, 49.0 / 176.0, -5103.0 / 18656.0, 0.0],
    [35.0 / 384.0, 0.0, 500.0 / 1113.0, 125.0 / 192.0, -2187.0 / 6784.0, 11.0 / 84.0],
];

/// The Butcher-tableau sum Σ_q a_{s,q}·k_q of Dormand–Prince stage `s` (1…6), without `h`.
pub(super) fn stage_increment(k: &[Vector3; 7], s: usize) -> Vector3 {
    let mut incr = Vector3::zeros();
    for (q, &a) in A[s - 1].iter().enumerate().take(s) {
        if a != 0.0 {
            incr += k[q] * a;
        }
    }
    incr
}

/// b − b̂: the error weights of k₁ … k₇.
pub(super) const E: [f64; 7] = [
    71.0 / 57600.0,
    0.0,
    -71.0 / 16695.0,
    71.0 / 1920.0,
    -17253.0 / 339200.0,
    22.0 / 525.0,
    -1.0 / 40.0,
];

/// How far beyond its element (in ξ) a stage past an end plane may extrapolate the field.
/// A step is at most one element edge long, so its stages stay within one element of the
/// step's start.
const EXTRAPOLATION_REACH: f64 = 1.0;

/// A step whose chord leaves its element within this fraction of its length crosses the
/// face with a tiny step.
const FACE_CROSS_FRACTION: f64 = 0.01;

/// The step towards a face stops this fraction of the way short of it.
const FACE_MARGIN: f64 = 1e-3;

/// The step across a face goes this fraction of the attempted step beyond it.
const FACE_OVERSHOOT: f64 = 1e-6;

/// Consecutive face crossings without a regular step before the face logic gives up for
/// one step (a point on an edge or corner of several elements).
const MAX_CROSSINGS: usize = 4;

/// One attempted step.
enum Attempt {
    /// The fifth-order end point, located, its direction k₇ and the error estimate.
    Done { end: Located, k7: Vector3, err: f64 },
    /// A stage (or the end point) lies outside the mesh.
    Outside,
}

impl Tracer<'_> {
    /// One branch along `sign`·∇p with the Dormand–Prince pair (see the module docs).
    pub(super) fn branch_adaptive(
        &mut self,
        seed: &Located,
        sign: f64,
    ) -> (Vec<Point3>, Termination) {
        let ap = self.params.adaptive;
        let h_min = ap.min_step.unwrap_or(self.params.step);
        let mut cur = *seed;
        let mut pts = Vec::new();
        let mut k1 = match self.direction(&cur, sign) {
            Ok(d) => d,
            Err(t) => return (pts, t),
        };
        let mut h = self.params.step.max(h_min);
        // Length of the step that ends just before the next element face, once found.
        let mut face_cap: Option<f64> = None;
        let mut crossings = 0;
        let mut attempts = 0;
        while attempts < self.params.max_steps {
            attempts += 1;
            let h_max = ap.max_step.unwrap_or_else(|| self.geom.cell_min_edge(cur.cell));
            let mut hs = h.min(h_max).max(h_min.min(h_max));
            if let Some(c) = face_cap {
                hs = hs.min(c);
            }
            let forced = hs <= h_min;
            let (end, k7, err) = match self.dopri_step(&cur, k1, hs, sign) {
                Ok(Attempt::Done { end, k7, err }) => (end, k7, err),
                Ok(Attempt::Outside) if !forced => {
                    self.stats.rejected_steps += 1;
                    h = 0.5 * hs;
                    face_cap = None;
                    continue;
                }
                Ok(Attempt::Outside) => match self.euler_step(&cur, k1, hs, sign, &mut pts) {
                    Ok((loc, d)) => {
                        (cur, k1) = (loc, d);
                        continue;
                    }
                    Err(t) => return (pts, t),
                },
                Err(t) => return (pts, t),
            };
            // A step into another element crosses the face where the field may jump: step
            // to just before the face, then across it with a tiny step.
            let beyond = self.crossed_plane(cur.x, end.x).is_some();
            if ap.element_faces && (end.cell != cur.cell || beyond) && crossings < MAX_CROSSINGS {
                if let Some(t) = self.face_fraction(&cur, end.x) {
                    if t <= FACE_CROSS_FRACTION && beyond {
                        // At the last face before the end plane: the step is clipped below.
                    } else if t <= FACE_CROSS_FRACTION {
                        // The face from a chord a few times its distance, where ξ is linear.
                        let probe = 3.0 * t * hs + FACE_OVERSHOOT * hs;
                        let t2 = self.face_fraction(&cur, cur.x + k1 * probe).unwrap_or(1.0 / 3.0);
                        let len = t2 * probe * (1.0 + FACE_MARGIN) + FACE_OVERSHOOT * hs;
                        // A Dormand–Prince step this short straddles the jump only by
                        // O(len · |Δd|), and is fifth order on either side.
                        if let Ok(Attempt::Done { end, k7, .. }) =
                            self.dopri_step(&cur, k1, len, sign)
                        {
                            self.stats.face_crossings += 1;
                            crossings += 1;
                            pts.push(end.x);
                            (cur, k1, face_cap) = (end, k7, None);
                            continue;
                        }
                    } else {
                        face_cap = Some(t * hs * (1.0 - FACE_MARGIN));
                        continue;
                    }
                }
            }
            if err > ap.tolerance && !forced {
                self.stats.rejected_steps += 1;
                h = hs * (0.9 * (ap.tolerance / err).powf(0.2)).clamp(0.2, 1.0);
                continue;
            }
            if err > ap.tolerance {
                self.stats.forced_steps += 1;
            }
            self.stats.steps += 1;
            crossings = 0;
            let len = hs;
            if face_cap.take().is_none() {
                let grow = if err > 0.0 { 0.9 * (ap.tolerance / err).powf(0.2) } else { 5.0 };
                h = hs * grow.clamp(0.2, 5.0);
            }
            let hermite = Hermite { x0: cur.x, x1: end.x, t0: k1 * len, t1: k7 * len };
            if let Some(plane) = self.crossed_plane(cur.x, end.x) {
                let tol = self.params.clip_tol * len;
                let s = hermite.crossing(plane, self.params.clip_iterations, tol);
                hermite.fill(&mut pts, s, len, ap.output_spacing);
                let mut last =
                    self.clip_step(&cur, k1, sign, s * len, plane).unwrap_or(hermite.at(s));
                last.z = plane;
                if last != cur.x {
                    pts.push(last);
                }
                return (pts, Termination::ReachedEnd);
            }
            hermite.fill(&mut pts, 1.0, len, ap.output_spacing);
            pts.push(end.x);
            (cur, k1) = (end, k7);
        }
        (pts, Termination::MaxSteps)
    }

    /// An Euler step of length `h` (the fallback where a stage of the smallest step leaves
    /// the mesh, as RK4's): the new point and direction, or why the branch ends (the point
    /// on the end plane is appended then).
    fn euler_step(
        &mut self,
        cur: &Located,
        k1: Vector3,
        h: f64,
        sign: f64,
        pts: &mut Vec<Point3>,
    ) -> Result<(Located, Vector3), Termination> {
        self.stats.euler_fallbacks += 1;
        let next = cur.x + k1 * h;
        if let Some(plane) = self.crossed_plane(cur.x, next) {
            let s = (plane - cur.x.z) / (next.z - cur.x.z);
            let mut end = cur.x + k1 * (h * s.clamp(0.0, 1.0));
            end.z = plane;
            if end != cur.x {
                pts.push(end);
            }
            return Err(Termination::ReachedEnd);
        }
        let loc = self.locate_from(cur, next).ok_or(Termination::LeftDomain)?;
        self.stats.steps += 1;
        pts.push(next);
        let d = self.direction(&loc, sign)?;
        Ok((loc, d))
    }

    /// The fraction t ∈ [0, 1] of the chord from `cur` to `x` at which it leaves `cur`'s
    /// element, from ξ(x) extrapolated in that element (linear in ξ between the two ends);
    /// `None` if ξ(x) cannot be found or the chord stays inside.
    fn face_fraction(&self, cur: &Located, x: Point3) -> Option<f64> {
        let hint = (cur.cell, cur.xi);
        let far = self.geom.extrapolate(x, hint, EXTRAPOLATION_REACH, &self.params.newton)?;
        let (a, b) = (cur.xi, far.xi);
        let mut t = f64::INFINITY;
        for q in 0..3 {
            if b[q] > 1.0 && b[q] > a[q] {
                t = t.min((1.0 - a[q]) / (b[q] - a[q]));
            } else if b[q] < 0.0 && b[q] < a[q] {
                t = t.min(a[q] / (a[q] - b[q]));
            }
        }
        t.is_finite().then(|| t.clamp(0.0, 1.0))
    }

    /// The end of a step from `cur` that ends on `plane`: a Dormand–Prince step of length
    /// `s` (the dense output's crossing, fourth order) corrected by Newton steps
    /// s ← s + (plane − z(s))/d_z, each a fifth-order step from `cur`; `None` if a step fails.
    fn clip_step(
        &mut self,
        cur: &Located,
        k1: Vector3,
        sign: f64,
        mut s: f64,
        plane: f64,
    ) -> Option<Point3> {
        let mut best = None;
        for _ in 0..self.params.clip_iterations.clamp(1, 3) {
            let Ok(Attempt::Done { end, k7, .. }) = self.dopri_step(cur, k1, s, sign) else {
                return best;
            };
            best = Some(end.x);
            let dz = plane - end.x.z;
            if dz.abs() <= self.params.clip_tol * s.max(self.params.step) || k7.z == 0.0 {
                break;
            }
            s += dz / k7.z;
            if s.is_nan() || s <= 0.0 {
                break;
            }
        }
        best
    }

    /// The seven Dormand–Prince stages from `cur` with step `h`.
    fn dopri_step(
        &mut self,
        cur: &Located,
        k1: Vector3,
        h: f64,
        sign: f64,
    ) -> Result<Attempt, Termination> {
        let mut k = [k1; 7];
        let mut at = *cur;
        for s in 1..7 {
            let x = cur.x + stage_increment(&k, s) * h;
            // Stages are located from the previous stage's element: they lie within one
            // step of each other. A stage beyond an end plane (the mesh ends there) sees
            // the field of the last element extrapolated; the step is clipped onto the
            // plane afterwards.
            let beyond = self.crossed_plane(cur.x, x).is_some();
            let loc = match self.locate_from(&at, x) {
                Some(l) => l,
                None if beyond => {
                    let hint = (at.cell, at.xi);
                    match self.geom.extrapolate(x, hint, EXTRAPOLATION_REACH, &self.params.newton) {
                        Some(l) => l,
                        None => return Ok(Attempt::Outside),
                    }
                }
                None => return Ok(Attempt::Outside),
            };
            k[s] = self.direction(&loc, sign)?;
            at = loc;
        }
        let mut e = Vector3::zeros();
        for (q, &w) in E.iter().enumerate() {
            e += k[q] * w;
        }
        Ok(Attempt::Done { end: at, k7: k[6], err: (e * h).norm() })
    }

    /// Locates `x` starting in the element of `from`.
    pub(super) fn locate_from(&mut self, from: &Located, x: Point3) -> Option<Located> {
        let hint = (from.cell, from.xi);
        self.geom.locate(x, hint, self.near, &self.params.newton, &mut self.stats.search)
    }
}

/// The cubic Hermite interpolant x(σ), σ ∈ [0, 1], with x(0) = x0, x(1) = x1, x'(0) = t0,
/// x'(1) = t1 (tangents already scaled by the step).
pub(super) struct Hermite {
    pub x0: Point3,
    pub x1: Point3,
    pub t0: Vector3,
    pub t1: Vector3,
}

impl Hermite {
    fn at(&self, s: f64) -> Point3 {
        let (s2, s3) = (s * s, s * s * s);
        let h00 = 2.0 * s3 - 3.0 * s2 + 1.0;
        let h10 = s3 - 2.0 * s2 + s;
        let h01 = -2.0 * s3 + 3.0 * s2;
        let h11 = s3 - s2;
        Point3::from(self.x0.coords * h00 + self.t0 * h10 + self.x1.coords * h01 + self.t1 * h11)
    }

    /// Appends the interior points σ = j/m, 0 < j/m < `upto`, with m = ⌈h/spacing⌉.
    pub(super) fn fill(&self, pts: &mut Vec<Point3>, upto: f64, h: f64, spacing: f64) {
        let m = (h / spacing).ceil().max(1.0) as usize;
        for j in 1..m {
            let s = j as f64 / m as f64;
            if s >= upto {
                break;
            }
            pts.push(self.at(s));
        }
    }

    /// σ ∈ [0, 1] where z(σ) = `plane` (the step crossed it), by regula falsi from the
    /// linear crossing.
    fn crossing(&self, plane: f64, iterations: usize, tol: f64) -> f64 {
        let (mut lo, mut f_lo) = (0.0, self.x0.z - plane);
        let (mut hi, mut f_hi) = (1.0, self.x1.z - plane);
        let mut s = 1.0;
        for _ in 0..iterations.max(1) {
            if f_lo == f_hi {
                break;
            }
            s = (lo + (hi - lo) * f_lo / (f_lo - f_hi)).clamp(lo, hi);
            let f = self.at(s).z - plane;
            if f.abs() <= tol {
                break;
            }
            if (f < 0.0) == (f_lo < 0.0) {
                (lo, f_lo) = (s, f);
            } else {
                (hi, f_hi) = (s, f);
            }
        }
        s
    }
}
