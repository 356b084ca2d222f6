//! Integration of one streamline from its located seed, in both directions [seed 1.4.7,
//! reference §2.5]: explicit Euler or classical RK4 on the normalized field ∇p/|∇p|, each
//! new point located from the previous one's element, the last step clipped onto the end
//! plane.

use super::field::GradientField;
use super::locate::{Geometry, Located, SearchStats};
use super::{Integrator, Streamline, Termination, TraceParams};
use crate::geom::{Point3, Vector3};

/// Counters of one tracer (one thread).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(crate) struct TracerStats {
    pub search: SearchStats,
    pub steps: u64,
    pub euler_fallbacks: u64,
    pub rejected_steps: u64,
    pub forced_steps: u64,
    pub face_crossings: u64,
}

/// Traces streamlines on one thread.
pub(crate) struct Tracer<'a> {
    pub geom: &'a Geometry<'a>,
    pub field: &'a dyn GradientField,
    pub params: &'a TraceParams,
    /// End planes z_bottom < z_top.
    pub planes: (f64, f64),
    /// The step is no longer than the shortest element edge (see [`Geometry::locate`]).
    pub near: bool,
    pub stats: TracerStats,
}

impl Tracer<'_> {
    /// The streamline through `seed`, bottom → top: the −∇p branch reversed, the seed, the
    /// +∇p branch.
    pub fn streamline(&mut self, seed: &Located, seed_index: usize) -> Streamline {
        let (down_pts, down) = self.branch(seed, -1.0);
        let (up_pts, up) = self.branch(seed, 1.0);
        let mut points = Vec::with_capacity(down_pts.len() + up_pts.len() + 1);
        points.extend(down_pts.iter().rev());
        points.push(seed.x);
        points.extend(up_pts);
        Streamline { points, seed_index, down, up }
    }

    /// One branch along `sign`·∇p: the points after the seed and why it ended. Every
    /// point lies in the mesh; the last one of a `ReachedEnd` branch lies on an end plane.
    fn branch(&mut self, seed: &Located, sign: f64) -> (Vec<Point3>, Termination) {
        match self.params.integrator {
            Integrator::Rk45 => return self.branch_adaptive(seed, sign),
            Integrator::Hybrid => return self.branch_hybrid(seed, sign),
            Integrator::Euler | Integrator::Rk4 => {}
        }
        let mut cur = *seed;
        let mut pts = Vec::new();
        for _ in 0..self.params.max_steps {
            match self.fixed_step(&cur, sign, &mut pts) {
                Ok(next) => cur = next,
                Err(t) => return (pts, t),
            }
        }
        (pts, Termination::MaxSteps)
    }

    /// One Euler or RK4 step of the fixed step h from `cur`: the new point is appended and
    /// returned located, or the branch ends (on the end plane, with the clipped point
    /// appended, or where the point left the mesh).
    pub(super) fn fixed_step(
        &mut self,
        cur: &Located,
        sign: f64,
        pts: &mut Vec<Point3>,
    ) -> Result<Located, Termination> {
        let k1 = self.direction(cur, sign)?;
        let next = self.advance(cur, k1, self.params.step, sign)?;
        self.stats.steps += 1;
        if let Some(plane) = self.crossed_plane(cur.x, next) {
            let end = self.clip(cur, k1, sign, next, plane)?;
            if end != cur.x {
                pts.push(end);
            }
            return Err(Termination::ReachedEnd);
        }
        let hint = (cur.cell, cur.xi);
        match self.geom.locate(next, hint, self.near, &self.params.newton, &mut self.stats.search) {
            Some(loc) => {
                pts.push(next);
                Ok(loc)
            }
            None => Err(Termination::LeftDomain),
        }
    }

    /// The unit direction d = sign·∇p/|∇p| at a located point; `Stagnation` if
    /// |∇p| < `stagnation_threshold`, `InvalidGradient` if ∇p is not finite.
    pub(super) fn direction(&self, at: &Located, sign: f64) -> Result<Vector3, Termination> {
        let g = self.field.gradient(at.cell, at.xi);
        if !g.iter().all(|c| c.is_finite()) {
            return Err(Termination::InvalidGradient);
        }
        let n = g.norm();
        if n < self.params.stagnation_threshold || n == 0.0 {
            return Err(Termination::Stagnation);
        }
        Ok(g * (sign / n))
    }

    /// One step of length `h` from `cur` (where the direction is `k1`):
    /// Euler x + h k1 (the seed's p⁽ⁱ⁺¹⁾ = p⁽ⁱ⁾ + h ∇p, normalized as in the original), or
    /// RK4 x + h/6 (k1 + 2k2 + 2k3 + k4) with k2 = d(x + h/2 k1), k3 = d(x + h/2 k2),
    /// k4 = d(x + h k3). An RK4 stage outside the mesh (near its surface) makes this step an
    /// Euler step, which needs the field only at x.
    fn advance(
        &mut self,
        cur: &Located,
        k1: Vector3,
        h: f64,
        sign: f64,
    ) -> Result<Point3, Termination> {
        let euler = cur.x + k1 * h;
        if self.params.integrator == Integrator::Euler || h == 0.0 {
            return Ok(euler);
        }
        let mut ks = [k1; 4];
        for s in 1..4 {
            let c = if s == 3 { h } else { 0.5 * h };
            let x = cur.x + ks[s - 1] * c;
            let hint = (cur.cell, cur.xi);
            match self.geom.locate(x, hint, self.near, &self.params.newton, &mut self.stats.search)
            {
                Some(loc) => ks[s] = self.direction(&loc, sign)?,
                None => {
                    self.stats.euler_fallbacks += 1;
                    return Ok(euler);
                }
            }
        }
        Ok(cur.x + (ks[0] + ks[1] * 2.0 + ks[2] * 2.0 + ks[3]) * (h / 6.0))
    }

    /// The end plane the segment a → b reaches or passes in its direction of travel.
    pub(super) fn crossed_plane(&self, a: Point3, b: Point3) -> Option<f64> {
        let (zb, zt) = self.planes;
        if b.z >= zt && b.z > a.z {
            Some(zt)
        } else if b.z <= zb && b.z < a.z {
            Some(zb)
        } else {
            None
        }
    }

    /// The end of a step that crossed `plane`: the step length s ∈ [0, h] with
    /// z(x_s) = plane, by regula falsi on s starting from the linear interpolation of the
    /// crossing (exact in one iteration for Euler, whose step is linear in s), then z set to
    /// the plane exactly.
    fn clip(
        &mut self,
        cur: &Located,
        k1: Vector3,
        sign: f64,
        next: Point3,
        plane: f64,
    ) -> Result<Point3, Termination> {
        let (mut lo, mut f_lo) = (0.0, cur.x.z - plane);
        let (mut hi, mut f_hi) = (self.params.step, next.z - plane);
        let mut best = next;
        for _ in 0..self.params.clip_iterations.max(1) {
            if f_lo == f_hi {
                break;
            }
            let s = (lo + (hi - lo) * f_lo / (f_lo - f_hi)).clamp(lo, hi);
            best = self.advance(cur, k1, s, sign)?;
            let f = best.z - plane;
            if f.abs() <= self.params.clip_tol * self.params.step {
                break;
            }
            if (f < 0.0) == (f_lo < 0.0) {
                (lo, f_lo) = (s, f);
            } else {
                (hi, f_hi) = (s, f);
            }
        }
        best.z = plane;
        Ok(best)
    }
}
