//! The fast integrator of the fiber jobs, [`Integrator::Hybrid`](super::Integrator::Hybrid):
//! the seed's RK4 at step h wherever its fixed steps see the field's kinks, and one
//! error-controlled Dormand–Prince 5(4) step in place of many RK4 steps where they would not.
//!
//! The "s" gradient of a Q1/Q2 solution is smooth inside an element and jumps across its
//! faces. RK4 at h = 0.01 is accurate to ~10⁻¹⁰ inside an element, but a step that straddles
//! a face blends the two sides' directions with RK4's stage weights instead of the fraction
//! of the step spent on each side: an O(h·|Δd|) error per crossing. Measured on the biceps
//! 33 × 33 this makes RK4 at h = 0.01 first order, 3.7 % of the fiber element length from
//! RK4 at h = 0.0025 at its worst point (1.0 % at h = 0.005) — so no more accurate method can
//! stay within 1 % of today's fibers everywhere. This one reproduces them instead:
//!
//! * The branch advances on RK4's own grid of arc lengths n·h from the seed. From a grid
//!   point it tries one Dormand–Prince step of m·h (2 ≤ m, m·h ≤ the element's shortest
//!   edge) whose seven stages must all lie in the current element (each located by Newton in
//!   that element only) and below the end planes, with the embedded error estimate below
//!   [`AdaptiveParams::tolerance`](super::AdaptiveParams::tolerance). Inside one element
//!   the field is smooth, so the m RK4 steps it replaces would have given the same point up
//!   to both methods' (tiny) errors.
//! * A step whose stage leaves the element is shortened to the face (m ← ⌊m·t⌋ with t the
//!   stage's fraction of the step times the ξ fraction where it leaves); a step rejected by
//!   the error control shrinks as in [`super::adaptive`]. Once m < 2 — an element face, the
//!   mesh surface or an end plane within 2h — the branch takes one RK4 step of h exactly as
//!   [`Integrator::Rk4`](super::Integrator::Rk4) does (same stages, Euler fallback at the
//!   surface, clipping onto the end plane), so the kinks cost exactly what they cost today.
//! * Accepted long steps fill their chord with points on the cubic Hermite interpolant
//!   (position and direction at both ends, error O(H⁴)), at most
//!   [`AdaptiveParams::output_spacing`](super::AdaptiveParams::output_spacing) apart; the
//!   fiber stage interpolates linearly between them.
//!
//! Measured on the biceps 33 × 33 (`bench --fibers 33`): with long steps up to the element
//! edge one of 883 fibers deviated from RK4's by 1.16 % of the element length on the
//! unimproved mesh, near the bottom plane, whatever the tolerance (1.16 / 1.18 / 1.23 % at
//! 10⁻⁹ / 10⁻⁷ / 10⁻⁵): the points inside a long step come from its cubic Hermite
//! interpolant, whose O(H⁴) error the step's error estimate does not see, and the fibers bend
//! there. With the long steps capped at three fiber element lengths
//! ([`AdaptiveParams::hybrid_max_step`](super::AdaptiveParams)) the largest deviation is
//! 0.36 % (unimproved mesh) / 0.46 % (improved), mean 0.002 %, tracing ~10× faster than RK4.

//! `max_steps` counts RK4-equivalent steps (a long step of m·h counts m), so a branch ends
//! with `MaxSteps` where RK4 would.

use super::Termination;
use super::adaptive::{E, Hermite, stage_increment};
use super::integrate::Tracer;
use super::locate::Located;
use crate::geom::{Point3, Vector3};

/// Nodes c₂ … c₇ of the Dormand–Prince stages: where each stage lies, as a fraction of the
/// step.
const C: [f64; 6] = [0.2, 0.3, 0.8, 8.0 / 9.0, 1.0, 1.0];

/// Step-size controller of Hairer et al. (Eq. II.4.13): safety factor and the limits of the
/// change of the step multiple per step.
const SAFETY: f64 = 0.9;
const SHRINK_MIN: f64 = 0.2;
const GROW_MAX: f64 = 5.0;

/// Where a long step's stages went.
enum InCell {
    /// All stages in the element: the fifth-order end point, its direction k₇ (FSAL) and the
    /// embedded error estimate.
    Done { end: Located, k7: Vector3, err: f64 },
    /// A stage left the element at about this fraction of the step.
    Leaves { t: f64 },
}

impl Tracer<'_> {
    /// One branch along `sign`·∇p (see the module docs).
    pub(super) fn branch_hybrid(
        &mut self,
        seed: &Located,
        sign: f64,
    ) -> (Vec<Point3>, Termination) {
        let h = self.params.step;
        let ap = self.params.adaptive;
        let mut cur = *seed;
        let mut pts = Vec::new();
        // The direction at `cur` when known (FSAL after a long step).
        let mut k_cur: Option<Vector3> = None;
        let mut m = 2usize;
        let mut done = 0usize;
        while done < self.params.max_steps {
            let k1 = match k_cur.map_or_else(|| self.direction(&cur, sign), Ok) {
                Ok(d) => d,
                Err(t) => return (pts, t),
            };
            let h_max = ap
                .max_step
                .unwrap_or_else(|| self.geom.cell_min_edge(cur.cell))
                .min(ap.hybrid_max_step.unwrap_or(f64::INFINITY));
            let cap = (h_max / h).floor() as usize;
            let mut mm = m.min(cap).min(self.params.max_steps - done);
            let mut accepted = None;
            while mm >= 2 {
                let len = mm as f64 * h;
                match self.dopri_in_cell(&cur, k1, len, sign) {
                    // A stage where the field vanishes or is invalid: RK4 decides below.
                    Err(_) => break,
                    Ok(InCell::Leaves { t }) => {
                        self.stats.rejected_steps += 1;
                        mm = shorter(mm, t);
                    }
                    Ok(InCell::Done { end, k7, err }) => {
                        if let Some(plane) = self.crossed_plane(cur.x, end.x) {
                            self.stats.rejected_steps += 1;
                            mm = shorter(mm, (plane - cur.x.z) / (end.x.z - cur.x.z));
                        } else if err > ap.hybrid_tolerance {
                            self.stats.rejected_steps += 1;
                            mm = shorter(mm, controller(ap.hybrid_tolerance, err));
                        } else {
                            accepted = Some((end, k7, err));
                            break;
                        }
                    }
                }
            }
            if let Some((end, k7, err)) = accepted {
                let len = mm as f64 * h;
                let hermite = Hermite { x0: cur.x, x1: end.x, t0: k1 * len, t1: k7 * len };
                hermite.fill(&mut pts, 1.0, len, ap.output_spacing);
                pts.push(end.x);
                self.stats.steps += 1;
                done += mm;
                let grow = controller(ap.hybrid_tolerance, err).clamp(1.0, GROW_MAX);
                m = ((mm as f64 * grow).floor() as usize).max(mm);
                (cur, k_cur) = (end, Some(k7));
                continue;
            }
            // An element face, the surface or an end plane within 2h: the reference's step.
            match self.fixed_step(&cur, sign, &mut pts) {
                Ok(next) => (cur, k_cur) = (next, None),
                Err(t) => return (pts, t),
            }
            done += 1;
            m = m.max(2);
        }
        (pts, Termination::MaxSteps)
    }

    /// The seven Dormand–Prince stages of a step of length `h` from `cur`, each located by
    /// Newton in `cur`'s element only; stops at the first stage outside it.
    fn dopri_in_cell(
        &mut self,
        cur: &Located,
        k1: Vector3,
        h: f64,
        sign: f64,
    ) -> Result<InCell, Termination> {
        let mut k = [k1; 7];
        let mut at = *cur;
        for s in 1..7 {
            let x = cur.x + stage_increment(&k, s) * h;
            match self.geom.in_cell(x, cur.cell, at.xi, &self.params.newton) {
                Ok(loc) => {
                    k[s] = self.direction(&loc, sign)?;
                    at = loc;
                }
                Err(xi) => return Ok(InCell::Leaves { t: C[s - 1] * leave_fraction(cur.xi, xi) }),
            }
        }
        let mut e = Vector3::zeros();
        for (q, &w) in E.iter().enumerate() {
            e += k[q] * w;
        }
        Ok(InCell::Done { end: at, k7: k[6], err: (e * h).norm() })
    }
}

/// The step multiple after a rejection: ⌊m·f⌋, at least one less than m.
fn shorter(m: usize, f: f64) -> usize {
    let f = if f.is_finite() { f.clamp(0.0, 1.0) } else { 0.0 };
    ((m as f64 * f).floor() as usize).min(m - 1)
}

/// The controller's factor 0.9·(tol/err)^{1/5} (≥ 0.2; 5 for err = 0).
fn controller(tol: f64, err: f64) -> f64 {
    if err > 0.0 { (SAFETY * (tol / err).powf(0.2)).max(SHRINK_MIN) } else { GROW_MAX }
}

/// The fraction τ ∈ [0, 1] of the straight ξ path from `a` (inside) to `b` at which it
/// leaves [0, 1]³; ½ if `b` is unknown (Newton did not converge there).
fn leave_fraction(a: [f64; 3], b: Option<[f64; 3]>) -> f64 {
    let Some(b) = b else {
        return 0.5;
    };
    let mut t: f64 = 1.0;
    for q in 0..3 {
        if b[q] > 1.0 && b[q] > a[q] {
            t = t.min((1.0 - a[q]) / (b[q] - a[q]));
        } else if b[q] < 0.0 && b[q] < a[q] {
            t = t.min(a[q] / (a[q] - b[q]));
        }
    }
    t.clamp(0.0, 1.0)
}
