//! Quality smoothing that cannot make a grid worse ("smart" or constrained smoothing, as in
//! Mesquite and Cubit's smoothers).
//!
//! Node by node, in sweeps, a compass search (interior nodes: 8 directions, steps halved from
//! a tenth of the local edge length) or a parameter search along the ring (boundary nodes,
//! [`super::slide`]) looks for a better position by the score
//! (min(σ_min, σ*), −Σ η_δ²): first the patch's smallest corner sine σ_min up to the target
//! σ* (the max-min optimisation of Freitag and Plassmann 2000 on the scaled Jacobian), then
//! the sum of squared regularised shape measures η_δ of its corners (Escobar et al. 2003;
//! Ruiz-Gironès et al. for quads; [`super::measure`]). A move is accepted only if the patch's
//! smallest corner sine does not drop and its count of invalid quads does not grow, so the
//! grid's minimum scaled Jacobian and inverted count never get worse. Boundary nodes slide
//! only when their patch is below the target: the boundary points stay equidistant where
//! nothing needs fixing.

// `!(x > y)` is deliberate: unlike `x <= y` it also rejects NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use super::measure::{
    PatchState, patch_shape_energy, patch_size, patch_state, patch_state_and_energy,
};
use super::slide::Slider;
use crate::geom::{Point2, Vector2};

/// Tunables of the quality pass.
#[derive(Debug, Clone, PartialEq)]
pub struct QualityParams {
    /// Sweeps over all nodes.
    pub sweeps: usize,
    /// Target corner sine σ*: below it the smallest sine is raised first (sin 20°; issue 9
    /// asks for a minimum scaled Jacobian ≥ 0.1 of the hexahedra, which is the sine times
    /// the cosine of the node lines' tilt).
    pub target_sine: f64,
    /// δ of the regularised measure relative to the squared local edge length.
    pub delta: f64,
    /// First compass step relative to the local edge length.
    pub first_step: f64,
    /// Step halvings per node.
    pub halvings: usize,
}

impl Default for QualityParams {
    fn default() -> Self {
        QualityParams {
            // Off by default: measured on the biceps (43 slices, fan + circle 2), 8 sweeps
            // with sliding boundary nodes raise neither the hexahedra's minimum scaled Jacobian
            // (0.0137 either way: it sits at a grid corner on a flat ring stretch) nor the
            // angles, and they stretch the boundary layer (rel. edge-length std 0.412 against
            // 0.153, max aspect ratio 284 against 42). The seed's smoothing and the shape
            // optimisation before it give the better mesh; set sweeps > 0 to study the pass.
            sweeps: 0,
            target_sine: 0.342_020_143_325_668_7,
            delta: 1e-3,
            first_step: 0.1,
            halvings: 5,
        }
    }
}

/// Score of a patch: (min(σ_min, σ*), −energy), compared lexicographically.
#[derive(Debug, Clone, Copy)]
struct Score {
    state: PatchState,
    capped: f64,
    energy: f64,
}

fn score(p: &[Point2], n: usize, i: usize, j: usize, target: f64, delta: f64) -> Score {
    let (state, energy) = patch_state_and_energy(p, n, i, j, delta);
    Score { state, capped: state.min_sine.min(target), energy }
}

/// Whether `b` may replace `a`: not worse in invalid count or smallest sine, and better by the
/// lexicographic score.
fn accept(b: &Score, a: &Score) -> bool {
    const EPS: f64 = 1e-12;
    if b.state.bad > a.state.bad || b.state.min_sine < a.state.min_sine {
        return false;
    }
    b.capped > a.capped + EPS || (b.capped >= a.capped && b.energy < a.energy * (1.0 - 1e-9))
}

/// [`accept`] of the current position's score against `best`, the score if accepted: the
/// shape energy (half the cost of a score) is only computed where the decision needs it or
/// the score is kept, so the result is the same as scoring first.
fn accepted(
    p: &[Point2],
    n: usize,
    i: usize,
    j: usize,
    best: &Score,
    target: f64,
    delta: f64,
) -> Option<Score> {
    const EPS: f64 = 1e-12;
    let state = patch_state(p, n, i, j);
    if state.bad > best.state.bad || state.min_sine < best.state.min_sine {
        return None;
    }
    let capped = state.min_sine.min(target);
    let energy = || patch_shape_energy(p, n, i, j, delta);
    if capped > best.capped + EPS {
        return Some(Score { state, capped, energy: energy() });
    }
    if !(capped >= best.capped) {
        return None;
    }
    let e = energy();
    (e < best.energy * (1.0 - 1e-9)).then_some(Score { state, capped, energy: e })
}

/// Runs the quality pass in place; returns the accepted moves.
pub fn optimise(
    points: &mut [Point2],
    n: usize,
    mut slider: Option<&mut Slider>,
    params: &QualityParams,
) -> usize {
    let mut moves = 0;
    for _ in 0..params.sweeps {
        let mut moved = 0;
        for j in 0..n {
            for i in 0..n {
                let interior = i > 0 && j > 0 && i + 1 < n && j + 1 < n;
                let h = patch_size(points, n, i, j);
                if !(h > 0.0) {
                    continue;
                }
                let delta = params.delta * h * h;
                let ok = if interior {
                    compass(points, n, i, j, h, delta, params)
                } else if let Some(s) = slider.as_deref_mut() {
                    slide(points, n, i, j, s, delta, params)
                } else {
                    false
                };
                moved += ok as usize;
            }
        }
        moves += moved;
        if moved == 0 {
            break;
        }
    }
    moves
}

fn compass(
    p: &mut [Point2],
    n: usize,
    i: usize,
    j: usize,
    h: f64,
    delta: f64,
    params: &QualityParams,
) -> bool {
    let k = j * n + i;
    let start = score(p, n, i, j, params.target_sine, delta);
    let mut best = start;
    let mut step = params.first_step * h;
    let mut moved = false;
    let d = std::f64::consts::FRAC_1_SQRT_2;
    let dirs =
        [(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0), (d, d), (-d, d), (d, -d), (-d, -d)];
    for _ in 0..params.halvings {
        let mut improved = false;
        for (dx, dy) in dirs {
            let x0 = p[k];
            p[k] = x0 + Vector2::new(dx, dy) * step;
            if let Some(s) = accepted(p, n, i, j, &best, params.target_sine, delta) {
                best = s;
                improved = true;
                moved = true;
            } else {
                p[k] = x0;
            }
        }
        if !improved {
            step *= 0.5;
        }
    }
    moved
}

fn slide(
    p: &mut [Point2],
    n: usize,
    i: usize,
    j: usize,
    s: &mut Slider,
    delta: f64,
    params: &QualityParams,
) -> bool {
    let k = j * n + i;
    let Some(slot) = s.slot(k) else { return false };
    let start = score(p, n, i, j, params.target_sine, delta);
    if start.state.min_sine >= params.target_sine {
        return false;
    }
    let (lo, hi) = s.range(slot);
    if !(hi > lo) {
        return false;
    }
    let (t0, x0) = (s.t(slot), p[k]);
    let mut best = (t0, start);
    if s.is_corner(slot) {
        // Corners only move between polygon vertices (see `Slider::is_corner`).
        let cands: Vec<f64> = s.vertices_in(lo, hi).collect();
        for t in cands {
            p[k] = s.at(t);
            let sc = score(p, n, i, j, params.target_sine, delta);
            if accept(&sc, &best.1) {
                best = (t, sc);
            }
        }
        p[k] = x0;
        if best.0 != t0 {
            s.set(slot, best.0, p);
            return true;
        }
        return false;
    }
    let mut step = 0.25 * (hi - lo);
    for _ in 0..params.halvings + 3 {
        let mut improved = false;
        for t in [best.0 - step, best.0 + step] {
            if t > lo && t < hi {
                p[k] = s.at(t);
                let sc = score(p, n, i, j, params.target_sine, delta);
                if accept(&sc, &best.1) {
                    best = (t, sc);
                    improved = true;
                }
            }
        }
        if !improved {
            step *= 0.5;
        }
    }
    p[k] = x0;
    if best.0 != t0 {
        s.set(slot, best.0, p);
        true
    } else {
        false
    }
}
