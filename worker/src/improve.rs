//! Stage `improve` [seed 1.5.2]: untangle a slice's quadrilateral grid, then smooth it.
//!
//! The grid is n × n nodes, node (i, j) at index j·n + i; quad (i, j) has the corners
//! (i, j), (i+1, j), (i+1, j+1), (i, j+1), counter-clockwise when valid. Nodes on the
//! grid's index boundary (i or j ∈ {0, n−1}) never move.
//!
//! *Untangling.* The seed scores a quad by its four corner triangles (Fig. 1.20): each
//! counter-clockwise triangle scores 1, and a quad is valid for the seed at a score ≥ 3.
//! We require score 4 (every corner strictly convex): stacked between horizontal slices, a
//! quad with a reflex corner gives a hexahedron with a negative Jacobian at that corner, so
//! "valid" in the seed's sense is not enough for a simulation mesh. A node next to a quad
//! below score 4 is deflected by random vectors of exponentially growing length (seeded,
//! deterministic); the first deflection that raises the summed score of its four quads is
//! kept and the scan starts anew, as in the seed.
//!
//! *Smoothing.* 20 Gauss–Seidel sweeps of Laplacian smoothing: every interior node moves to
//! the centre of gravity of its eight neighbours (seed 1.5.2). A move that would make one of
//! its four quads non-convex is rejected (and counted), so smoothing never undoes untangling.

use crate::geom::{Point2, Vector2, orient2d};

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
        }
    }
}

/// What the improvement did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ImproveInfo {
    /// Accepted untangling deflections.
    pub untangle_moves: usize,
    /// Quads still not strictly convex after untangling.
    pub remaining_invalid: usize,
    /// Smoothing moves rejected because they would have made a quad non-convex.
    pub rejected_smoothing_moves: usize,
}

/// Untangles (if needed) and then smooths the grid in place.
pub fn improve(points: &mut [Point2], n: usize, params: &ImproveParams) -> ImproveInfo {
    let mut info = untangle(points, n, params);
    info.rejected_smoothing_moves =
        smooth(points, n, params.smoothing_sweeps, params.min_corner_sine);
    optimize_shape(points, n, params);
    info.remaining_invalid = count_invalid(points, n);
    info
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

/// Smallest sine of a corner angle over the quads around node (i, j) (negative: reflex).
fn min_corner_sine_around(points: &[Point2], n: usize, i: usize, j: usize) -> f64 {
    let mut m = f64::INFINITY;
    for (qi, qj) in quads_around(n, i, j) {
        let c = quad_corners(points, n, qi, qj);
        for k in 0..4 {
            let (a, b, d) = (c[k], c[(k + 1) % 4], c[(k + 2) % 4]);
            let (u, v) = (a - b, d - b);
            let l = u.norm() * v.norm();
            m = m.min(if l > 0.0 { crate::geom::cross2(v, u) / l } else { -1.0 });
        }
    }
    m
}

/// Whether a move of node (i, j) keeps its quads acceptable: strictly convex, and no corner
/// sharper or flatter than `floor` unless it already was (then it may not get worse).
fn keeps_shape(points: &[Point2], n: usize, i: usize, j: usize, before: f64, floor: f64) -> bool {
    let after = min_corner_sine_around(points, n, i, j);
    after > 0.0 && after >= before.min(floor)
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

fn untangle(points: &mut [Point2], n: usize, params: &ImproveParams) -> ImproveInfo {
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
    info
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
                let before = min_corner_sine_around(points, n, i, j);
                points[k] = Point2::from(c / 12.0);
                if before > 0.0 && !keeps_shape(points, n, i, j, before, floor) {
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
fn optimize_shape(points: &mut [Point2], n: usize, params: &ImproveParams) {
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
                let before = min_corner_sine_around(points, n, i, j);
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
                        if e < best && keeps_shape(points, n, i, j, before, params.min_corner_sine)
                        {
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

/// The angle at node (i, j) between the edges to (i+a.0, j+a.1) and (i+b.0, j+b.1), if both exist.
fn angle(
    points: &[Point2],
    n: usize,
    i: usize,
    j: usize,
    a: (isize, isize),
    b: (isize, isize),
) -> Option<f64> {
    let at = |d: (isize, isize)| {
        let (x, y) = (i as isize + d.0, j as isize + d.1);
        (x >= 0 && y >= 0 && (x as usize) < n && (y as usize) < n)
            .then(|| points[y as usize * n + x as usize])
    };
    let p = points[j * n + i];
    let (u, v) = (at(a)? - p, at(b)? - p);
    let d = u.norm() * v.norm();
    Some(if d > 0.0 { (u.dot(&v) / d).clamp(-1.0, 1.0).acos() } else { 0.0 })
}

const PAIRS: [((isize, isize), (isize, isize)); 4] =
    [((1, 0), (0, 1)), ((0, 1), (-1, 0)), ((-1, 0), (0, -1)), ((0, -1), (1, 0))];

fn local_energy(points: &[Point2], n: usize, i: usize, j: usize, h: f64, w: f64) -> f64 {
    let right = std::f64::consts::FRAC_PI_2;
    let mut e = 0.0;
    for (a, b) in PAIRS {
        if let Some(t) = angle(points, n, i, j, a, b) {
            e += (t - right).powi(2);
        }
    }
    // Neighbour q = p + d: its two angles that use the edge back to p (direction −d).
    for d in [(1isize, 0isize), (-1, 0), (0, 1), (0, -1)] {
        let (qi, qj) = ((i as isize + d.0) as usize, (j as isize + d.1) as usize);
        let back = (-d.0, -d.1);
        for (a, b) in PAIRS {
            if a == back || b == back {
                if let Some(t) = angle(points, n, qi, qj, a, b) {
                    e += (t - right).powi(2);
                }
            }
        }
        let l = (points[qj * n + qi] - points[j * n + i]).norm();
        e += w * (l / h - 1.0).powi(2);
    }
    e
}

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
}
