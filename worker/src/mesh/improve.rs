//! Stage `improve` [seed 1.5.2]: make a slice's quadrilateral grid valid, then better.
//!
//! The grid is n × n nodes, node (i, j) at index j·n + i; quad (i, j) has the corners
//! (i, j), (i+1, j), (i+1, j+1), (i, j+1), counter-clockwise when valid. Valid means every
//! corner strictly convex: stacked between horizontal slices, a hexahedron's corner scaled
//! Jacobian is the quad's corner sine times Δz/|d_k|, so a hex inverts exactly where a quad
//! has a reflex or straight corner ([`measure`]).
//!
//! Two entry points, both never worse than their input in inverted quads or smallest
//! corner sine (every accepted move is checked on its patch):
//!
//! * [`untangle_on_ring`], on by default in the pipeline: only quads that are invalid or
//!   nearly flat and their neighbourhood move, by max-min / Knupp-target moves of interior
//!   nodes and slides of boundary nodes along the ring ([`untangle`], [`slide`]).
//! * [`improve_on_ring`] (`--improve`): untangling, then the seed's Laplacian sweeps and the
//!   angle/length shape optimisation, each move kept only where it does not harm, then the
//!   constrained quality pass on the scaled Jacobian and the regularised shape measure
//!   ([`smooth`]), then untangling again for anything left. [`improve`] is the same with the
//!   boundary nodes fixed.
//!
//! The seed's own untangling (random deflections of exponentially growing length, kept when
//! the four quads' triangle score rises, 1.5.2) remains as the last resort for stragglers.
//!
//! References: P. Knupp, "Hexahedral and tetrahedral mesh untangling", Eng. Comput. 17
//! (2001); L. Freitag, P. Plassmann, "Local optimization-based simplicial mesh untangling and
//! improvement", IJNME 49 (2000); J. M. Escobar et al., "Simultaneous untangling and smoothing
//! of tetrahedral meshes", CMAME 192 (2003), and its quad/hex form by E. Ruiz-Gironès et al.;
//! the "smart" smoothing of Mesquite and Cubit (accept a move only if the patch's minimum
//! quality does not drop). Summary: `../shared/reference/untangling.md`.

pub mod measure;
pub mod slide;
pub mod untangle;
pub mod smooth;
pub mod hex;

use crate::boundary::BoundaryRing;
use crate::geom::{Point2, Vector2, orient2d};
use crate::quadrangulate::Domain;
pub use hex::{HexInfo, HexParams};
use slide::Slider;
pub use smooth::QualityParams;
pub use untangle::{UntangleInfo, UntangleParams};

/// Tunables of the improvement step.
#[derive(Debug, Clone, PartialEq)]
pub struct ImproveParams {
    /// Laplacian smoothing sweeps (seed 1.5.2: 20).
    pub smoothing_sweeps: usize,
    /// Sweeps of the shape optimization that follows the smoothing (0 = the seed's
    /// improvement alone).
    pub shape_sweeps: usize,
    /// Weight of the edge-length term against the angle term in the shape optimization.
    pub length_weight: f64,
    /// Smoothing and shape moves may not make a quad corner's angle sine fall below this
    /// (unless it already was below; then it may not decrease): sin 10°.
    pub min_corner_sine: f64,
    /// Random deflections tried per node (seed 1.5.2: 200).
    pub max_tries: usize,
    /// First deflection length relative to the mean length of the node's adjacent edges.
    pub initial_deflection: f64,
    /// Factor by which the deflection length grows per try (exponential growth, seed 1.5.2).
    pub growth: f64,
    /// Upper bound of accepted moves in the untangling phase, per grid node.
    pub max_moves_per_node: usize,
    /// Seed of the deflection generator.
    pub seed: u64,
    /// The optimisation-based untangler.
    pub untangle: UntangleParams,
    /// The constrained quality pass.
    pub quality: QualityParams,
    /// The stacked pass on the hexahedra (`--improve`, after the slices).
    pub hex: HexParams,
    /// The per-slice grid corners of `--improve`'s boundary points.
    pub corners: crate::boundary::corners::CornerParams,
}

impl Default for ImproveParams {
    fn default() -> Self {
        // Shape weights measured on the biceps (43 slices, 11 × 11, fan + circle 2): w = 6
        // balances lengths and angles (w = 4: angle var 0.201, length var 0.021; w = 12: 0.243,
        // 0.011). 0.01 · 1.03^199 ≈ 3.6 edge lengths: the last tries can move a node across a
        // neighbouring element, enough to unfold any local tangle.
        ImproveParams {
            smoothing_sweeps: 20,
            shape_sweeps: 10,
            length_weight: 6.0,
            min_corner_sine: 0.173_648_177_666_930_35,
            max_tries: 200,
            initial_deflection: 0.01,
            growth: 1.03,
            max_moves_per_node: 50,
            seed: 0,
            untangle: UntangleParams::default(),
            quality: QualityParams::default(),
            hex: HexParams::default(),
            corners: Default::default(),
        }
    }
}

/// What the improvement did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ImproveInfo {
    /// Accepted untangling moves (optimiser moves, slides and seed deflections).
    pub untangle_moves: usize,
    /// Quads still not strictly convex at the end.
    pub remaining_invalid: usize,
    /// Smoothing moves rejected because they would have made a quad worse.
    pub rejected_smoothing_moves: usize,
    /// Boundary nodes slid along the ring.
    pub slides: usize,
}

/// The default step: untangles invalid and nearly flat quads of a grid on `ring` (boundary
/// nodes slide along it; `ring = None` keeps them fixed). Never worse than the input.
pub fn untangle_on_ring(
    points: &mut [Point2],
    n: usize,
    ring: Option<&BoundaryRing>,
    domain: Domain,
    params: &ImproveParams,
) -> ImproveInfo {
    let mut slider = ring.and_then(|r| Slider::new(r, domain, n, points, params.untangle.min_gap));
    let u = untangle::untangle(points, n, slider.as_mut(), &params.untangle);
    let mut info =
        ImproveInfo { untangle_moves: u.moves, slides: u.slides, ..ImproveInfo::default() };
    if u.remaining_invalid > 0 {
        info.untangle_moves += seed_untangle(points, n, params);
    }
    info.remaining_invalid = count_invalid(points, n);
    info
}

/// `--improve`: untangling, smoothing and the quality pass on a grid on `ring` (see the
/// module documentation). Never worse than the input in inverted quads or smallest corner
/// sine.
pub fn improve_on_ring(
    points: &mut [Point2],
    n: usize,
    ring: Option<&BoundaryRing>,
    domain: Domain,
    params: &ImproveParams,
) -> ImproveInfo {
    let input = points.to_vec();
    let before = measure::grid_state(points, n);
    let mut slider = ring.and_then(|r| Slider::new(r, domain, n, points, params.untangle.min_gap));
    let u = untangle::untangle(points, n, slider.as_mut(), &params.untangle);
    let mut info =
        ImproveInfo { untangle_moves: u.moves, slides: u.slides, ..ImproveInfo::default() };
    // The floor of the seed's smoothing and the shape optimisation: sin 10°, or the grid's
    // smallest sine if that is higher, so neither can lower the grid's minimum.
    let floor = params.min_corner_sine.max(measure::grid_state(points, n).1);
    info.rejected_smoothing_moves = smooth(points, n, params.smoothing_sweeps, floor);
    optimize_shape(points, n, params, floor);
    info.untangle_moves += smooth::optimise(points, n, slider.as_mut(), &params.quality);
    let u = untangle::untangle(points, n, slider.as_mut(), &params.untangle);
    info.untangle_moves += u.moves;
    info.slides += u.slides;
    if u.remaining_invalid > 0 {
        info.untangle_moves += seed_untangle(points, n, params);
    }
    let after = measure::grid_state(points, n);
    if after.0 > before.0 || (after.0 == before.0 && after.1 < before.1) {
        points.copy_from_slice(&input); // cannot happen move by move; kept as the guarantee
    }
    info.remaining_invalid = count_invalid(points, n);
    info
}

/// Untangles (if needed) and then smooths the grid in place, boundary nodes fixed.
pub fn improve(points: &mut [Point2], n: usize, params: &ImproveParams) -> ImproveInfo {
    improve_on_ring(points, n, None, Domain::Square1, params)
}

/// Number of convex corners of quad (i, j): the seed's score, 0..=4.
pub fn quad_score(points: &[Point2], n: usize, i: usize, j: usize) -> u32 {
    let c = quad_corners(points, n, i, j);
    (0..4).filter(|&k| orient2d(c[k], c[(k + 1) % 4], c[(k + 2) % 4]) > 0.0).count() as u32
}

/// Quads of the grid that are not strictly convex.
pub fn count_invalid(points: &[Point2], n: usize) -> usize {
    let mut bad = 0;
    for j in 0..n - 1 {
        for i in 0..n - 1 {
            if quad_score(points, n, i, j) < 4 {
                bad += 1;
            }
        }
    }
    bad
}

/// Corners of quad (i, j) in counter-clockwise order.
fn quad_corners(points: &[Point2], n: usize, i: usize, j: usize) -> [Point2; 4] {
    [points[j * n + i], points[j * n + i + 1], points[(j + 1) * n + i + 1], points[(j + 1) * n + i]]
}

/// Quads (i, j) around interior node (i, j): the up to four quads that have it as a corner.
fn quads_around(n: usize, i: usize, j: usize) -> impl Iterator<Item = (usize, usize)> {
    let is = [i.checked_sub(1), (i + 1 < n).then_some(i)];
    let js = [j.checked_sub(1), (j + 1 < n).then_some(j)];
    js.into_iter().flatten().flat_map(move |qj| is.into_iter().flatten().map(move |qi| (qi, qj)))
}

fn score_around(points: &[Point2], n: usize, i: usize, j: usize) -> u32 {
    quads_around(n, i, j).map(|(qi, qj)| quad_score(points, n, qi, qj)).sum()
}

fn all_convex_around(points: &[Point2], n: usize, i: usize, j: usize) -> bool {
    quads_around(n, i, j).all(|(qi, qj)| quad_score(points, n, qi, qj) == 4)
}

/// Whether a move of node (i, j) keeps its quads acceptable: no more invalid quads than
/// before, and no corner sine below `floor` unless the patch already was (then its smallest
/// sine may not decrease). The callers pass floor ≥ the grid's smallest sine, so the grid's
/// smallest sine never drops.
fn keeps_shape(
    points: &[Point2],
    n: usize,
    i: usize,
    j: usize,
    before: measure::PatchState,
    floor: f64,
) -> bool {
    let after = measure::patch_state(points, n, i, j);
    after.bad <= before.bad && after.min_sine >= before.min_sine.min(floor)
}

/// Mean length of the edges from interior node (i, j) to its four direct neighbours.
fn local_size(points: &[Point2], n: usize, i: usize, j: usize) -> f64 {
    let p = points[j * n + i];
    let nb = [
        points[j * n + i - 1],
        points[j * n + i + 1],
        points[(j - 1) * n + i],
        points[(j + 1) * n + i],
    ];
    nb.iter().map(|q| (q - p).norm()).sum::<f64>() / 4.0
}

/// SplitMix64: a small, fast, seedable generator; uniform doubles in [0, 1).
#[derive(Debug, Clone)]
struct SplitMix64(u64);

impl SplitMix64 {
    fn next_f64(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// The seed's untangling (1.5.2) on what the optimiser left; returns the accepted deflections.
fn seed_untangle(points: &mut [Point2], n: usize, params: &ImproveParams) -> usize {
    let mut info = ImproveInfo::default();
    let mut rng = SplitMix64(params.seed ^ 0x6d79_6f6d_6573_6800);
    let budget = params.max_moves_per_node * n * n;
    'scan: while info.untangle_moves < budget {
        for j in 1..n - 1 {
            for i in 1..n - 1 {
                if all_convex_around(points, n, i, j) {
                    continue;
                }
                if deflect(points, n, i, j, params, &mut rng) {
                    info.untangle_moves += 1;
                    continue 'scan; // the seed starts the scan anew after every improvement
                }
            }
        }
        break;
    }
    info.untangle_moves
}

/// Tries random deflections of node (i, j); keeps the first that raises its quads' score.
fn deflect(
    points: &mut [Point2],
    n: usize,
    i: usize,
    j: usize,
    params: &ImproveParams,
    rng: &mut SplitMix64,
) -> bool {
    let k = j * n + i;
    let origin = points[k];
    let before = score_around(points, n, i, j);
    let mut size = params.initial_deflection * local_size(points, n, i, j);
    for _ in 0..params.max_tries {
        let d = Vector2::new(rng.next_f64() - 0.5, rng.next_f64() - 0.5) * (2.0 * size);
        points[k] = origin + d;
        if score_around(points, n, i, j) > before {
            return true;
        }
        size *= params.growth;
    }
    points[k] = origin;
    false
}

/// Gauss–Seidel Laplacian smoothing; returns the number of rejected moves.
fn smooth(points: &mut [Point2], n: usize, sweeps: usize, floor: f64) -> usize {
    let mut rejected = 0;
    for _ in 0..sweeps {
        for j in 1..n - 1 {
            for i in 1..n - 1 {
                let k = j * n + i;
                let mut c = Vector2::zeros();
                for dj in [-1isize, 0, 1] {
                    for di in [-1isize, 0, 1] {
                        if di != 0 || dj != 0 {
                            let q = (j as isize + dj) as usize * n + (i as isize + di) as usize;
                            let w = if di == 0 || dj == 0 { 2.0 } else { 1.0 };
                            c += points[q].coords * w;
                        }
                    }
                }
                let old = points[k];
                let before = measure::patch_state(points, n, i, j);
                points[k] = Point2::from(c / 12.0);
                if !keeps_shape(points, n, i, j, before, floor) {
                    points[k] = old;
                    rejected += 1;
                }
            }
        }
    }
    rejected
}

/// Shape optimization: every interior node in turn moves (compass search, convexity kept) to
/// lower the local energy Σ (θ − π/2)² + w·Σ (ℓ/h − 1)² over the angles θ at the node and the
/// neighbour angles formed with its edges, and the lengths ℓ of its four edges, h the slice's
/// mean edge length. This targets exactly what the quality measures count (reference §3.11b)
/// and, unlike Laplacian smoothing, opens the near-180° angles of the circle-2 layers.
fn optimize_shape(points: &mut [Point2], n: usize, params: &ImproveParams, floor: f64) {
    if params.shape_sweeps == 0 || n < 3 {
        return;
    }
    let h = mean_edge_length(points, n);
    if h <= 0.0 {
        return;
    }
    for _ in 0..params.shape_sweeps {
        for j in 1..n - 1 {
            for i in 1..n - 1 {
                let k = j * n + i;
                let mut best = local_energy(points, n, i, j, h, params.length_weight);
                let before = measure::patch_state(points, n, i, j);
                let mut step = 0.05 * h;
                for _ in 0..8 {
                    let mut moved = false;
                    for d in [
                        Vector2::new(step, 0.0),
                        Vector2::new(-step, 0.0),
                        Vector2::new(0.0, step),
                        Vector2::new(0.0, -step),
                    ] {
                        let old = points[k];
                        points[k] = old + d;
                        let e = local_energy(points, n, i, j, h, params.length_weight);
                        if e < best && keeps_shape(points, n, i, j, before, floor) {
                            best = e;
                            moved = true;
                        } else {
                            points[k] = old;
                        }
                    }
                    if !moved {
                        step *= 0.5;
                    }
                }
            }
        }
    }
}

fn mean_edge_length(points: &[Point2], n: usize) -> f64 {
    let mut s = 0.0;
    for j in 0..n {
        for i in 0..n - 1 {
            s += (points[j * n + i + 1] - points[j * n + i]).norm()
                + (points[(i + 1) * n + j] - points[i * n + j]).norm();
        }
    }
    s / (2 * n * (n - 1)) as f64
}

/// The angle between `u` and `v` whose lengths are `lu` and `lv` (0 if one is zero).
#[inline]
fn angle_between(u: Vector2, v: Vector2, lu: f64, lv: f64) -> f64 {
    let d = lu * lv;
    if d > 0.0 { (u.dot(&v) / d).clamp(-1.0, 1.0).acos() } else { 0.0 }
}

/// Local energy of interior node (i, j) (see [`optimize_shape`]): Σ (θ − π/2)² over the four
/// angles at the node and, for each neighbour q = p + d, the two angles at q formed with the
/// edge back to p, plus w·Σ (ℓ/h − 1)² over the node's four edges.
///
/// The shape optimisation evaluates it ~15 000 times per slice: each edge's length is computed
/// once here (the same bits as per angle), in the same order of summation as always.
fn local_energy(points: &[Point2], n: usize, i: usize, j: usize, h: f64, w: f64) -> f64 {
    let right = std::f64::consts::FRAC_PI_2;
    let k = j * n + i;
    let p = points[k];
    // The four neighbours in the order of `DIRS`: +i, −i, +j, −j.
    let q = [points[k + 1], points[k - 1], points[k + n], points[k - n]];
    let e: [Vector2; 4] = std::array::from_fn(|d| q[d] - p);
    let l: [f64; 4] = std::array::from_fn(|d| e[d].norm());
    let mut en = 0.0;
    // At p, the pairs of `PAIRS`: (+i, +j), (+j, −i), (−i, −j), (−j, +i).
    for (a, b) in [(0, 2), (2, 1), (1, 3), (3, 0)] {
        en += (angle_between(e[a], e[b], l[a], l[b]) - right).powi(2);
    }
    // At neighbour q = p + d, the pairs of `PAIRS` that contain the edge back to p (direction
    // −d), in `PAIRS` order; the other edge of each goes to a node beside p (or off the grid).
    let (ii, jj) = (i as isize, j as isize);
    for (d, (di, dj)) in DIRS.into_iter().enumerate() {
        let (qi, qj) = (ii + di, jj + dj);
        let back = (-di, -dj);
        for (a, b) in PAIRS {
            if a != back && b != back {
                continue;
            }
            let other = if a == back { b } else { a };
            let (oi, oj) = (qi + other.0, qj + other.1);
            if oi < 0 || oj < 0 || oi as usize >= n || oj as usize >= n {
                continue;
            }
            let o = points[oj as usize * n + oi as usize] - q[d];
            let t = angle_between(p - q[d], o, l[d], o.norm());
            en += (t - right).powi(2);
        }
        en += w * (l[d] / h - 1.0).powi(2);
    }
    en
}

const PAIRS: [((isize, isize), (isize, isize)); 4] =
    [((1, 0), (0, 1)), ((0, 1), (-1, 0)), ((-1, 0), (0, -1)), ((0, -1), (1, 0))];

const DIRS: [(isize, isize); 4] = [(1, 0), (-1, 0), (0, 1), (0, -1)];

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(n: usize) -> Vec<Point2> {
        (0..n * n).map(|k| Point2::new((k % n) as f64, (k / n) as f64)).collect()
    }

    #[test]
    fn a_regular_grid_stays_put() {
        let mut g = grid(6);
        let before = g.clone();
        let info = improve(&mut g, 6, &ImproveParams::default());
        assert_eq!(info.untangle_moves, 0);
        for (a, b) in g.iter().zip(&before) {
            assert!((a - b).norm() < 1e-12);
        }
    }

    #[test]
    fn a_folded_node_is_untangled() {
        let n = 5;
        let mut g = grid(n);
        // Push node (2, 2) across its neighbour (3, 2): two quads fold.
        g[2 * n + 2] = Point2::new(3.6, 2.1);
        assert!(count_invalid(&g, n) > 0);
        let params = ImproveParams { smoothing_sweeps: 0, ..ImproveParams::default() };
        let info = improve(&mut g, n, &params);
        assert!(info.untangle_moves > 0);
        assert_eq!(count_invalid(&g, n), 0);
        // Deterministic: the same input gives the same output.
        let mut h = grid(n);
        h[2 * n + 2] = Point2::new(3.6, 2.1);
        improve(&mut h, n, &params);
        assert_eq!(g, h);
    }

    #[test]
    fn smoothing_equalizes_a_distorted_grid_and_keeps_the_boundary() {
        let n = 7;
        let mut g = grid(n);
        for j in 1..n - 1 {
            for i in 1..n - 1 {
                let k = j * n + i;
                g[k].x += 0.3 * ((i * 7 + j * 3) % 5) as f64 / 5.0 - 0.15;
                g[k].y += 0.3 * ((i * 2 + j * 5) % 5) as f64 / 5.0 - 0.15;
            }
        }
        improve(&mut g, n, &ImproveParams::default());
        let reg = grid(n);
        for k in 0..n * n {
            assert!((g[k] - reg[k]).norm() < 1e-3, "node {k}: {:?}", g[k]);
        }
    }

    /// A deterministic generator for the property tests.
    fn rng(seed: u64) -> impl FnMut() -> f64 {
        let mut r = SplitMix64(seed);
        move || r.next_f64()
    }

    /// A regular grid with random interior displacements of up to `amp` edge lengths (large
    /// amplitudes fold quads).
    fn shaken(n: usize, amp: f64, rnd: &mut impl FnMut() -> f64) -> Vec<Point2> {
        let mut g = grid(n);
        for j in 1..n - 1 {
            for i in 1..n - 1 {
                g[j * n + i] += Vector2::new(rnd() - 0.5, rnd() - 0.5) * (2.0 * amp);
            }
        }
        g
    }

    #[test]
    fn improve_and_untangle_are_never_worse_on_random_grids() {
        // Property test, fixed seed: neither step raises the count of invalid quads or lowers
        // the smallest corner sine, and both untangle most folded grids completely.
        let mut rnd = rng(42);
        let (mut folded, mut fixed) = (0, 0);
        for case in 0..150 {
            let n = 4 + case % 7;
            let amp = 0.1 + 0.7 * rnd();
            let g = shaken(n, amp, &mut rnd);
            let (bad0, min0) = measure::grid_state(&g, n);
            for step in 0..2 {
                let mut h = g.clone();
                let p = ImproveParams::default();
                if step == 0 {
                    untangle_on_ring(&mut h, n, None, Domain::Square1, &p);
                } else {
                    improve(&mut h, n, &p);
                }
                let (bad, min) = measure::grid_state(&h, n);
                assert!(bad <= bad0, "case {case} step {step}: {bad0} → {bad} invalid");
                assert!(min >= min0, "case {case} step {step}: min sine {min0} → {min}");
                if step == 0 && bad0 > 0 {
                    folded += 1;
                    fixed += (bad == 0) as usize;
                }
            }
        }
        assert!(folded > 30, "{folded} folded cases");
        assert!(fixed * 10 >= folded * 9, "untangled {fixed} of {folded}");
    }

    /// A bean-shaped ring (concave on +y) of `m` points.
    fn bean(m: usize) -> BoundaryRing {
        let r = |a: f64| 10.0 * (1.0 - 0.8 * a.sin().max(0.0).powi(3)) * (1.0 + 0.3 * a.cos());
        let points = (0..m)
            .map(|k| {
                // Phase π/4: the grid corners sit between the notch and the sides (a grid
                // corner on the notch's reflex vertices is the boundary sampling's job, the
                // per-slice drift of `boundary::sample`).
                let a = std::f64::consts::FRAC_PI_4 + std::f64::consts::TAU * k as f64 / m as f64;
                Point2::new(1.5 * r(a) * a.cos(), r(a) * a.sin())
            })
            .collect();
        BoundaryRing { index: 0, z: 0.0, points }
    }

    #[test]
    fn boundary_nodes_slide_exactly_on_the_ring_and_keep_their_order() {
        // The pull-back of a concave slice, then untangling with sliding boundary nodes: every
        // boundary node stays on the ring polygon, in order, and the grid gets valid.
        use crate::harmonic::{self, HarmonicParams};
        use crate::quadrangulate::{QuadParams, boundary_parameter, quadrangulate};
        use crate::triangulate::{TriangulateParams, triangulate};
        use myomesh_proto::spec::Triangulation;
        for (m, n) in [(40, 11), (41, 11), (80, 11), (24, 7)] {
            let ring = bean(m);
            let tri =
                triangulate(&ring, Triangulation::Fan, &TriangulateParams::default()).unwrap();
            let map = harmonic::solve(&tri, Domain::Circle2, &HarmonicParams::default()).unwrap();
            let (qg, _) =
                quadrangulate(&ring, &map, Domain::Circle2, n, &QuadParams::default()).unwrap();
            let mut g = qg.points.clone();
            let (bad0, min0) = measure::grid_state(&g, n);
            let p = ImproveParams::default();
            improve_on_ring(&mut g, n, Some(&ring), Domain::Circle2, &p);
            let (bad, min) = measure::grid_state(&g, n);
            assert!(bad <= bad0 && min >= min0, "m = {m}: ({bad0}, {min0}) → ({bad}, {min})");
            assert_eq!(bad, 0, "m = {m}");
            // Boundary nodes on the polygon, in counter-clockwise order.
            let mut ts = Vec::new();
            for j in 0..n {
                for i in 0..n {
                    if let Some(t0) = boundary_parameter(Domain::Circle2, n, i, j, m) {
                        let q = g[j * n + i];
                        // Locate q on the polygon: the edge it lies on, and its parameter.
                        let t = (0..m)
                            .find_map(|e| {
                                let (a, b) = (ring.points[e], ring.points[(e + 1) % m]);
                                let s = (q - a).dot(&(b - a)) / (b - a).norm_squared();
                                let off = (a + (b - a) * s - q).norm();
                                ((-1e-9..=1.0 + 1e-9).contains(&s) && off < 1e-9)
                                    .then_some(e as f64 + s)
                            })
                            .unwrap_or_else(|| panic!("m = {m}: node ({i}, {j}) is off the ring"));
                        let b = (t0 * (4 * (n - 1)) as f64 / m as f64).round() as usize;
                        ts.push((b, t));
                    }
                }
            }
            ts.sort_by_key(|x| x.0);
            let turns = ts.windows(2).filter(|w| w[1].1 < w[0].1).count()
                + (ts[0].1 < ts[ts.len() - 1].1) as usize;
            assert_eq!(turns, 1, "m = {m}: boundary nodes out of order: {ts:?}");
        }
    }
}
