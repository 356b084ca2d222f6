//! Validity of a fiber grid's cross-sections: folded and degenerate quads, corner angles, and
//! a local untangling that removes folds while boundary fibers stay on the surface.
//!
//! A level of an nx × ny fiber grid is a structured quad grid in the plane, quad (i, j) with
//! the corners (i, j), (i+1, j), (i+1, j+1), (i, j+1). At corner c with edges a (to the
//! previous corner) and b (to the next) the angle is arccos(a·b / (|a||b|)) and the turn is
//! a × b — exactly as the original's quality script (reference §3.11b) and
//! `checks/fiber_angles.py` compute them, in the same order, so the pooled angle variance is
//! the same number.
//!
//! * folded quad: its corner turns have both signs (non-convex), or all have the sign opposite
//!   to the grid's orientation (inverted: convex but flipped over its neighbours, which the
//!   original's script does not count);
//! * degenerate quad: an edge of zero length, or a corner with |cos| ≥ 1 − `collinear_cos`
//!   (exactly collinear edges make the original's script return NaN).

use crate::geom::{Point2, cross2};

/// Thresholds of the cross-section checks and the untangling.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FoldParams {
    /// A corner is degenerate if |cos| ≥ 1 − `collinear_cos`. Default 1e-12: edges collinear
    /// to rounding (angles within ~1.4e-6 rad of 0 or π), which make arccos of the
    /// normalised dot product 0 or π exactly.
    pub collinear_cos: f64,
    /// Quads with a corner sine below this are re-embedded too (well before they fold).
    /// Default 0.01 (a corner within ~0.6° of 0° or 180°).
    pub min_sine: f64,
    /// Gauss–Seidel sweeps of one region relaxation at most. Default 2000 (a 33 × 33 region
    /// converges in about that many).
    pub relax_sweeps: usize,
    /// Largest region radius (index distance around an invalid quad). Default: unbounded,
    /// up to the whole grid (measured on the biceps: folds near the fiber ends can span
    /// half the section, and only a wide re-embedding removes them).
    pub max_radius: usize,
    /// How far along the ring a grid corner may move to where the ring turns, in spacings
    /// of its boundary neighbours. Default 3.
    pub corner_reach: f64,
    /// Sweeps of the node-wise max-min optimisation after the re-embedding. Default 100.
    pub greedy_sweeps: usize,
}

impl Default for FoldParams {
    fn default() -> Self {
        FoldParams {
            collinear_cos: 1e-12,
            min_sine: 0.01,
            relax_sweeps: 2000,
            max_radius: usize::MAX,
            corner_reach: 3.0,
            greedy_sweeps: 100,
        }
    }
}

/// The checks of one level or a whole grid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SectionQuality {
    pub folded_quads: usize,
    pub degenerate_quads: usize,
    /// Smallest corner angle, degrees (180 for no quads).
    pub min_corner_angle_deg: f64,
}

impl Default for SectionQuality {
    fn default() -> Self {
        SectionQuality { folded_quads: 0, degenerate_quads: 0, min_corner_angle_deg: 180.0 }
    }
}

impl SectionQuality {
    pub fn add(&mut self, o: &SectionQuality) {
        self.folded_quads += o.folded_quads;
        self.degenerate_quads += o.degenerate_quads;
        self.min_corner_angle_deg = self.min_corner_angle_deg.min(o.min_corner_angle_deg);
    }

    pub fn is_valid(&self) -> bool {
        self.folded_quads == 0 && self.degenerate_quads == 0
    }
}

/// Corners of quad (i, j), counter-clockwise in index space.
fn quad(s: &[Point2], nx: usize, i: usize, j: usize) -> [Point2; 4] {
    [s[j * nx + i], s[j * nx + i + 1], s[(j + 1) * nx + i + 1], s[(j + 1) * nx + i]]
}

/// Checks every quad of one level; pushes the corner angles (radians, in the script's order:
/// j, i, corner) to `angles` if given.
pub fn check_level(
    s: &[Point2],
    nx: usize,
    ny: usize,
    p: &FoldParams,
    angles: Option<&mut Vec<f64>>,
) -> SectionQuality {
    check(s, nx, ny, p, angles, true, None)
}

/// What [`check_level`] found at one quad: folded, degenerate, and how many corner angles it
/// pushed (corners with a zero edge have none).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct QuadCheck {
    pub folded: bool,
    pub degenerate: bool,
    pub angles: u8,
}

/// [`check_level`], also recording every quad's [`QuadCheck`] (in quad order j, i) in
/// `quads`, so the checks of a sub-grid of quads can be added up without checking again.
pub fn check_level_quads(
    s: &[Point2],
    nx: usize,
    ny: usize,
    p: &FoldParams,
    angles: &mut Vec<f64>,
    quads: &mut Vec<QuadCheck>,
) -> SectionQuality {
    check(s, nx, ny, p, Some(angles), true, Some(quads))
}

/// Edge lengths of a level: `h[j·nx + i]` of edge (i, j)–(i + 1, j), `v[j·nx + i]` of edge
/// (i, j)–(i, j + 1), as `hypot` — each edge once, where the corners of the quads on either
/// side of it ask for it eight times (hypot(−x, −y) = hypot(x, y) and b − a = −(a − b)
/// exactly, so the lengths are the same numbers in either direction).
fn edge_lengths(s: &[Point2], nx: usize, ny: usize) -> (Vec<f64>, Vec<f64>) {
    let len = |a: Point2, b: Point2| {
        let d = b - a;
        d.x.hypot(d.y)
    };
    let (mut h, mut v) = (vec![0.0; nx * ny], vec![0.0; nx * ny]);
    for j in 0..ny {
        for i in 0..nx {
            let n = j * nx + i;
            if i + 1 < nx {
                h[n] = len(s[n], s[n + 1]);
            }
            if j + 1 < ny {
                v[n] = len(s[n], s[n + nx]);
            }
        }
    }
    (h, v)
}

/// [`check_level`]; without `with_angles` no arccos is taken (the counts only, for the
/// untangler's final check: `min_corner_angle_deg` stays 180).
fn check(
    s: &[Point2],
    nx: usize,
    ny: usize,
    p: &FoldParams,
    mut angles: Option<&mut Vec<f64>>,
    with_angles: bool,
    mut quads: Option<&mut Vec<QuadCheck>>,
) -> SectionQuality {
    let mut out = SectionQuality::default();
    if nx < 2 || ny < 2 {
        return out;
    }
    let (h, v) = edge_lengths(s, nx, ny);
    // A quad whose corners all turn against the grid's orientation is inverted: convex, but
    // flipped over its neighbours. It counts as folded (the original's script, which looks for
    // corners turning both ways, misses it).
    let sign = orientation(s, nx, ny);
    for j in 0..ny - 1 {
        for i in 0..nx - 1 {
            let q = quad(s, nx, i, j);
            // Edge c runs from corner c to corner c + 1.
            let n = j * nx + i;
            let edge = [h[n], v[n + 1], h[n + nx], v[n]];
            let (mut neg, mut pos, mut degenerate) = (false, false, false);
            let mut pushed = 0u8;
            for c in 0..4 {
                let a = q[(c + 3) % 4] - q[c];
                let b = q[(c + 1) % 4] - q[c];
                let (la, lb) = (edge[(c + 3) % 4], edge[c]);
                if la == 0.0 || lb == 0.0 {
                    degenerate = true;
                    continue;
                }
                let c0 = (a.x * b.x + a.y * b.y) / (la * lb);
                if c0.abs() >= 1.0 - p.collinear_cos {
                    degenerate = true;
                }
                if with_angles {
                    let ang = c0.clamp(-1.0, 1.0).acos();
                    if let Some(v) = angles.as_deref_mut() {
                        v.push(ang);
                        pushed += 1;
                    }
                    out.min_corner_angle_deg = out.min_corner_angle_deg.min(ang.to_degrees());
                }
                let t = a.x * b.y - a.y * b.x;
                neg |= t < 0.0;
                pos |= t > 0.0;
            }
            // Turns (previous − corner) × (next − corner) are negative on a quad whose
            // corners run counter-clockwise, as the grid's do for a positive orientation.
            let inverted = if sign > 0.0 { pos && !neg } else { neg && !pos };
            let folded = (neg && pos) || inverted;
            if folded {
                out.folded_quads += 1;
            }
            if degenerate {
                out.degenerate_quads += 1;
            }
            if let Some(quads) = quads.as_deref_mut() {
                quads.push(QuadCheck { folded, degenerate, angles: pushed });
            }
        }
    }
    out
}

/// Orientation of the grid: the sign of its total signed area (the quads' cross products
/// summed in quad order; −1 if the sum is negative, else 1).
///
/// The untangler asks for it tens of thousands of times per fiber grid, so the sum is first
/// taken with four running sums (no chain of dependent additions). Any order of summing the
/// same n terms tᵢ lands within γ·Σ|tᵢ| of the exact sum, γ = (n − 1)·u/(1 − (n − 1)·u)
/// (u = 2⁻⁵³; N. J. Higham, "Accuracy and Stability of Numerical Algorithms", 2nd ed.,
/// §4.2); where the fast sum is further than 8·n·u·Σ|tᵢ| from zero, the exact sum and the
/// sequential one have its sign. Otherwise (and for non-finite terms) the sequential sum
/// decides, so the answer is always the sequential sum's.
pub fn orientation(s: &[Point2], nx: usize, ny: usize) -> f64 {
    let term = |i: usize, j: usize| {
        let q = quad(s, nx, i, j);
        cross2(q[2] - q[0], q[3] - q[1])
    };
    let (mut part, mut size) = ([0.0f64; 4], [0.0f64; 4]);
    let (cols, rows) = (nx.saturating_sub(1), ny.saturating_sub(1));
    for j in 0..rows {
        let mut i = 0;
        while i + 4 <= cols {
            let t = [term(i, j), term(i + 1, j), term(i + 2, j), term(i + 3, j)];
            for l in 0..4 {
                part[l] += t[l];
                size[l] += t[l].abs();
            }
            i += 4;
        }
        for i in i..cols {
            let t = term(i, j);
            part[0] += t;
            size[0] += t.abs();
        }
    }
    let (n, magnitude) = (cols * rows, (size[0] + size[1]) + (size[2] + size[3]));
    let fast = (part[0] + part[1]) + (part[2] + part[3]);
    if fast.abs() > 4.0 * n as f64 * f64::EPSILON * magnitude {
        return if fast < 0.0 { -1.0 } else { 1.0 };
    }
    sequential_orientation(s, nx, ny)
}

/// [`orientation`] by the sequential sum.
fn sequential_orientation(s: &[Point2], nx: usize, ny: usize) -> f64 {
    let mut area = 0.0;
    for j in 0..ny.saturating_sub(1) {
        for i in 0..nx.saturating_sub(1) {
            let q = quad(s, nx, i, j);
            area += cross2(q[2] - q[0], q[3] - q[1]);
        }
    }
    if area < 0.0 { -1.0 } else { 1.0 }
}

/// What [`untangle_level`] did.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct UntangleInfo {
    /// Nodes moved by more than 1e-9 of the mean edge.
    pub moved: usize,
    /// Quads still folded or degenerate afterwards.
    pub remaining: usize,
}

/// The closed polygon a level's boundary fibers lie on, with arc lengths for sliding.
#[derive(Debug, Clone)]
pub struct Ring<'a> {
    pub points: &'a [Point2],
    cum: Vec<f64>,
}

impl<'a> Ring<'a> {
    pub fn new(points: &'a [Point2]) -> Ring<'a> {
        let n = points.len();
        let mut cum = Vec::with_capacity(n + 1);
        cum.push(0.0);
        for e in 0..n {
            cum.push(cum[e] + (points[(e + 1) % n] - points[e]).norm());
        }
        Ring { points, cum }
    }

    pub fn perimeter(&self) -> f64 {
        self.cum[self.points.len()]
    }

    /// Whether p lies inside the closed polygon (crossing number; points on an edge count
    /// either way).
    pub fn contains(&self, p: Point2) -> bool {
        let n = self.points.len();
        let mut inside = false;
        for e in 0..n {
            let (a, b) = (self.points[e], self.points[(e + 1) % n]);
            if (a.y > p.y) != (b.y > p.y) {
                let x = a.x + (p.y - a.y) / (b.y - a.y) * (b.x - a.x);
                if p.x < x {
                    inside = !inside;
                }
            }
        }
        inside
    }

    /// Arc-length position of the polygon point nearest to p.
    pub fn position(&self, p: Point2) -> f64 {
        let n = self.points.len();
        let mut best = (f64::INFINITY, 0.0);
        for e in 0..n {
            let (a, b) = (self.points[e], self.points[(e + 1) % n]);
            let ab = b - a;
            let l2 = ab.norm_squared();
            let t = if l2 > 0.0 { ((p - a).dot(&ab) / l2).clamp(0.0, 1.0) } else { 0.0 };
            let d = (a + ab * t - p).norm_squared();
            if d < best.0 {
                best = (d, self.cum[e] + t * (self.cum[e + 1] - self.cum[e]));
            }
        }
        best.1
    }

    /// The shortest signed arc length from arc position `from` to `to` (positive
    /// counter-clockwise, in [−perimeter/2, perimeter/2)).
    pub fn signed_arc(&self, from: f64, to: f64) -> f64 {
        let total = self.perimeter();
        (to - from + 0.5 * total).rem_euclid(total) - 0.5 * total
    }

    /// The polygon point at arc length s (modulo the perimeter).
    pub fn at(&self, s: f64) -> Point2 {
        let n = self.points.len();
        let s = s.rem_euclid(self.perimeter());
        let e = self.cum.partition_point(|&c| c <= s).saturating_sub(1).min(n - 1);
        let len = self.cum[e + 1] - self.cum[e];
        let t = if len > 0.0 { (s - self.cum[e]) / len } else { 0.0 };
        self.points[e] + (self.points[(e + 1) % n] - self.points[e]) * t
    }
}

/// Boundary node indices of an nx × ny grid in counter-clockwise index order (j = 0 side
/// first), each once.
pub fn boundary_cycle(nx: usize, ny: usize) -> Vec<usize> {
    let mut v = Vec::with_capacity(2 * (nx + ny));
    v.extend(0..nx - 1);
    v.extend((0..ny - 1).map(|j| j * nx + nx - 1));
    v.extend((1..nx).rev().map(|i| (ny - 1) * nx + i));
    v.extend((1..ny).rev().map(|j| j * nx));
    v
}

/// Removes folded and degenerate quads of one level by local re-embedding: the nodes within
/// index distance r of every invalid quad form a region; its interior nodes are relaxed to the
/// mean of their four neighbours (Tutte's barycentric embedding of the region with its border
/// fixed, convex quads wherever the region's border is convex), and runs of boundary nodes in
/// the region slide along `ring` to equal arc-length spacing between the run's fixed ends (grid
/// corners stay). r grows 1, 2, 4, … until the level is valid or the region is the whole grid.
/// Quads still invalid after that and [`greedy_untangle`] go to [`local_untangle`], once from
/// the re-embedded level and once from the level as it came; the result with fewer folded
/// and degenerate quads is kept (measured on the biceps, ℓ = 2, 33 × 33: 844 folded /
/// 27 degenerate quads left before, 152 / 78 with it; the 31 × 31 file 113 / 7 → 12 / 6).
/// What is still left goes to [`relieve_boundary`] (boundary nodes and grid corners free to
/// leave the ring inwards) and then to Winslow smoothing ([`winslow_region`]) of regions
/// around it growing 4, 8, 16, … nodes wide, each kept only where it leaves fewer bad quads
/// (biceps, parallel ℓ = 2 with even spacing, 33 × 33 / 31 × 31: 40 / 3 folded and 28 / 0
/// degenerate → 0 and 0, with inverted quads counted as folded — 42 before — also 0; ℓ = 0,
/// m = 3: 327 / 126 folded, 24 / 6 degenerate → 0 and 0; the synthetic deep-groove muscle at
/// ℓ = 1: 2 → 0; ℓ = 1 and the serial biceps jobs, which have none left before,
/// byte-identical).
/// Nodes outside the regions do not move, so a valid level is returned unchanged.
pub fn untangle_level(
    s: &mut [Point2],
    nx: usize,
    ny: usize,
    ring: Option<&Ring>,
    p: &FoldParams,
) -> UntangleInfo {
    let mut info = UntangleInfo::default();
    // A valid level (no quad the loop below would act on, hence none folded or degenerate)
    // is returned unchanged without the work (on the biceps 33 × 33 grid nearly every level has
    // a quad to act on: about 1 480 of 1 481, measured).
    if nx < 3 || ny < 3 {
        return info;
    }
    let mut bad = invalid_quads(s, nx, ny, p);
    if bad.is_empty() {
        return info;
    }
    let before = s.to_vec();
    let cycle = boundary_cycle(nx, ny);
    let mut r = 1;
    loop {
        if r > 1 {
            bad = invalid_quads(s, nx, ny, p);
        }
        if bad.is_empty() {
            break;
        }
        let mut region = vec![false; nx * ny];
        for &(qi, qj) in &bad {
            for j in qj.saturating_sub(r - 1)..(qj + r + 1).min(ny) {
                for i in qi.saturating_sub(r - 1)..(qi + r + 1).min(nx) {
                    region[j * nx + i] = true;
                }
            }
        }
        if let Some(ring) = ring {
            respace_boundary(s, nx, ny, &cycle, &region, ring);
            if fix_grid_corners(s, nx, ny, ring, p) {
                // Sides equidistant between the corners and their (moved) neighbours.
                let mut all = region.clone();
                for (q, &n) in cycle.iter().enumerate() {
                    let (i, j) = (n % nx, n / nx);
                    let next_to_corner = |x: usize, m: usize| x == 1 || x + 2 == m;
                    let fixed = (next_to_corner(i, nx) && (j == 0 || j == ny - 1))
                        || (next_to_corner(j, ny) && (i == 0 || i == nx - 1));
                    all[n] = !fixed;
                    let _ = q;
                }
                respace_boundary(s, nx, ny, &cycle, &all, ring);
                for (n, flag) in all.iter().enumerate() {
                    region[n] |= *flag;
                }
            }
        }
        relax_region(s, nx, ny, &region, p.relax_sweeps);
        repair_corner_quads(s, nx, ny, p);
        if r >= p.max_radius.min(nx.max(ny)) {
            break;
        }
        r *= 2;
    }
    greedy_untangle(s, nx, ny, p);
    if !invalid_quads(s, nx, ny, p).is_empty() {
        // Node-wise untangling of what is left, from here and from the level as it came;
        // the one with fewer folded and degenerate quads is kept.
        let mut from_raw = before.clone();
        local_untangle(s, nx, ny, ring, p);
        local_untangle(&mut from_raw, nx, ny, ring, p);
        let left = |x: &[Point2]| {
            let q = check(x, nx, ny, p, None, false, None);
            q.folded_quads + q.degenerate_quads
        };
        if left(&from_raw) < left(s) {
            s.copy_from_slice(&from_raw);
        }
        if let Some(ring) = ring.filter(|_| left(s) > 0) {
            let mut relieved = s.to_vec();
            relieve_boundary(&mut relieved, nx, ny, ring, p);
            if left(&relieved) < left(s) {
                s.copy_from_slice(&relieved);
            }
        }
        // Around a re-entrant stretch of the ring (the groove between two muscle heads) the
        // barycentric re-embedding folds and node-wise moves stall; the elliptic (Winslow)
        // grid does neither in the limit. Regions around what is left grow until it is gone.
        let mut r = 4;
        while left(s) > 0 && r <= 2 * nx.max(ny) {
            let bad = invalid_quads(s, nx, ny, p);
            let mut region = vec![false; nx * ny];
            for &(qi, qj) in &bad {
                for j in qj.saturating_sub(r - 1)..(qj + r + 1).min(ny) {
                    for i in qi.saturating_sub(r - 1)..(qi + r + 1).min(nx) {
                        let boundary = i == 0 || j == 0 || i == nx - 1 || j == ny - 1;
                        region[j * nx + i] = !boundary;
                    }
                }
            }
            let mut smoothed = s.to_vec();
            winslow_region(&mut smoothed, nx, ny, &region, WINSLOW_SWEEPS);
            if let Some(ring) = ring {
                relieve_boundary(&mut smoothed, nx, ny, ring, p);
            }
            if left(&smoothed) < left(s) {
                s.copy_from_slice(&smoothed);
            }
            r *= 2;
        }
    }
    let scale = mean_edge(&before, nx, ny).max(f64::MIN_POSITIVE);
    info.moved = s.iter().zip(&before).filter(|(a, b)| (*a - *b).norm() > 1e-9 * scale).count();
    let q = check(s, nx, ny, p, None, false, None);
    info.remaining = q.folded_quads.max(q.degenerate_quads);
    info
}

/// The signed sine of the corner angle at grid corner node (ci, cj) in its quad (positive:
/// convex for the grid's orientation); −1 for a zero edge.
pub fn grid_corner_sine(s: &[Point2], nx: usize, ny: usize, ci: usize, cj: usize) -> f64 {
    corner_sine(s, nx, ny, orientation(s, nx, ny), ci, cj)
}

/// [`grid_corner_sine`] for a grid of orientation `sign`.
fn corner_sine(s: &[Point2], nx: usize, ny: usize, sign: f64, ci: usize, cj: usize) -> f64 {
    let (i0, j0) = (ci.min(nx - 2), cj.min(ny - 2));
    let q = quad(s, nx, i0, j0);
    let ids = [(i0, j0), (i0 + 1, j0), (i0 + 1, j0 + 1), (i0, j0 + 1)];
    let c = ids.iter().position(|&x| x == (ci, cj)).unwrap_or(0);
    let (a, b) = (q[(c + 3) % 4] - q[c], q[(c + 1) % 4] - q[c]);
    let l = a.norm() * b.norm();
    if l > 0.0 { sign * cross2(b, a) / l } else { -1.0 }
}

/// A grid corner C whose angle between its ring neighbours A and B is reflex, straight or
/// below `min_sine` moves to the ring vertex within `corner_reach` spacings along the ring
/// where the corner angle — with its neighbours at the same arc distances as A and B — is
/// most convex (a per-level choice of corners: where the ring turns). Returns whether a
/// corner moved (the caller then re-spaces the sides).
fn fix_grid_corners(s: &mut [Point2], nx: usize, ny: usize, ring: &Ring, p: &FoldParams) -> bool {
    let per = ring.perimeter();
    // The orientation changes only where a corner moved.
    let mut sign = orientation(s, nx, ny);
    let mut moved = false;
    for (ci, cj) in [(0, 0), (nx - 1, 0), (nx - 1, ny - 1), (0, ny - 1)] {
        if moved {
            sign = orientation(s, nx, ny);
        }
        let here = corner_sine(s, nx, ny, sign, ci, cj);
        if here >= p.min_sine {
            continue;
        }
        let c = cj * nx + ci;
        let ai = if ci == 0 { 1 } else { ci - 1 };
        let bj = if cj == 0 { 1 } else { cj - 1 };
        let (a, b) = (s[cj * nx + ai], s[bj * nx + ci]);
        let (sa, sc, sb) = (ring.position(a), ring.position(s[c]), ring.position(b));
        let off = |x: f64, from: f64| {
            let d = (x - from).rem_euclid(per);
            if d > per / 2.0 { d - per } else { d }
        };
        let (da, db) = (off(sa, sc), off(sb, sc));
        let reach = p.corner_reach * 0.5 * (da.abs() + db.abs());
        // The corner sine for C at q with neighbours at arc offsets da, db; the sense of
        // the three points matches the grid's at this corner as for the current C.
        let turn = |q: Point2, qa: Point2, qb: Point2| {
            let (u, v) = (qa - q, qb - q);
            let l = u.norm() * v.norm();
            if l > 0.0 { cross2(u, v) / l } else { 0.0 }
        };
        let t0 = turn(s[c], a, b);
        let sense = if t0 == 0.0 { 1.0 } else { here.signum() * t0.signum() };
        let mut best = (here, None);
        for (v, &q) in ring.points.iter().enumerate() {
            let sv = ring.cum[v];
            if off(sv, sc).abs() > reach {
                continue;
            }
            let sine = sense * turn(q, ring.at(sv + da), ring.at(sv + db));
            if sine > best.0 + 1e-12 {
                best = (sine, Some(sv));
            }
        }
        if let Some(sv) = best.1 {
            s[c] = ring.at(sv);
            s[cj * nx + ai] = ring.at(sv + da);
            s[bj * nx + ci] = ring.at(sv + db);
            moved = true;
        }
    }
    moved
}

/// The quad at a grid corner C with its ring neighbours A, B is nearly a triangle (the ring
/// is nearly straight at C); where it is invalid, its inner node D moves onto the segment from
/// the midpoint of A and B towards the next node inwards on the diagonal, at the first of
/// the fractions ½, ¼, ¾, ⅛ that leaves all four quads around D valid.
fn repair_corner_quads(s: &mut [Point2], nx: usize, ny: usize, p: &FoldParams) {
    if nx < 4 || ny < 4 {
        return;
    }
    // The grid's orientation, recomputed only after s changed (`None`).
    let mut sign = None;
    let invalid_in = |s: &[Point2], sign: &mut Option<f64>, quads: &[(usize, usize)]| {
        let sign = *sign.get_or_insert_with(|| orientation(s, nx, ny));
        quads.iter().filter(|&&(i, j)| quad_invalid(s, nx, ny, p, sign, i, j)).count()
    };
    for (ci, cj, di, dj) in [
        (0, 0, 1, 1),
        (nx - 1, 0, nx - 2, 1),
        (nx - 1, ny - 1, nx - 2, ny - 2),
        (0, ny - 1, 1, ny - 2),
    ] {
        let (qi, qj) = (ci.min(nx - 2), cj.min(ny - 2));
        if invalid_in(s, &mut sign, &[(qi, qj)]) == 0 {
            continue;
        }
        let (a, b) = (s[cj * nx + di], s[dj * nx + ci]);
        let (ei, ej) = (if di == 1 { 2 } else { nx - 3 }, if dj == 1 { 2 } else { ny - 3 });
        let (m, e) = (Point2::from((a.coords + b.coords) * 0.5), s[ej * nx + ei]);
        let d = dj * nx + di;
        let old = s[d];
        let around: Vec<(usize, usize)> = [(di - 1, dj - 1), (di, dj - 1), (di - 1, dj), (di, dj)]
            .into_iter()
            .filter(|&(i, j)| i + 1 < nx && j + 1 < ny)
            .collect();
        let before = invalid_in(s, &mut sign, &around);
        let mut best = (before, old);
        for t in [0.5, 0.25, 0.75, 0.125] {
            s[d] = m + (e - m) * t;
            sign = None;
            let n = invalid_in(s, &mut sign, &around);
            if n < best.0 {
                best = (n, s[d]);
            }
            if n == 0 {
                break;
            }
        }
        s[d] = best.1;
        sign = None;
    }
}

/// Node-wise optimisation where re-embedding cannot help (next to a concave stretch of the
/// ring, where barycentric positions leave the section): every interior node within two of
/// an invalid quad tries positions on the lines towards the mean of its neighbours and towards
/// each neighbour, and keeps the one that maximises the smallest corner sine of its four
/// quads (the max-min untangling of Freitag & Plassmann, "Local optimization-based
/// simplicial mesh untangling and improvement", 2000, on a discrete candidate set).
fn greedy_untangle(s: &mut [Point2], nx: usize, ny: usize, p: &FoldParams) {
    let sign = orientation(s, nx, ny);
    let node_quality = |s: &[Point2], i: usize, j: usize| {
        let mut m = f64::INFINITY;
        for (qi, qj) in [(i - 1, j - 1), (i, j - 1), (i - 1, j), (i, j)] {
            let q = quad(s, nx, qi, qj);
            for c in 0..4 {
                let (a, b) = (q[(c + 3) % 4] - q[c], q[(c + 1) % 4] - q[c]);
                let l = a.norm() * b.norm();
                m = m.min(if l > 0.0 { sign * cross2(b, a) / l } else { -1.0 });
            }
        }
        m
    };
    for _ in 0..p.greedy_sweeps {
        let bad = invalid_quads(s, nx, ny, p);
        if bad.is_empty() {
            return;
        }
        let nodes = nodes_near(&bad, nx, ny, |i, j| i > 0 && j > 0 && i + 1 < nx && j + 1 < ny);
        for &(i, j) in &nodes {
            let n = j * nx + i;
            let old = s[n];
            let mean = Point2::from(
                (s[n - 1].coords + s[n + 1].coords + s[n - nx].coords + s[n + nx].coords) * 0.25,
            );
            let mut best = (node_quality(s, i, j), old);
            let targets = [mean, s[n - 1], s[n + 1], s[n - nx], s[n + nx]];
            for t in targets {
                for f in [0.1, 0.25, 0.5, 0.75, 1.0] {
                    s[n] = old + (t - old) * f;
                    let q = node_quality(s, i, j);
                    if q > best.0 {
                        best = (q, s[n]);
                    }
                }
            }
            s[n] = best.1;
        }
    }
}

/// The scaled corner area (≈ the corner sine) every corner of a node's quads is given by
/// [`local_untangle`]'s projection: well above `min_sine`, so the quads are clearly convex.
const PROJECT_BETA: f64 = 0.05;

/// Sweeps of [`local_untangle`] at most.
const LOCAL_SWEEPS: usize = 200;

/// Sweeps of [`local_untangle`] without fewer invalid quads after which it stops.
const LOCAL_PATIENCE: usize = 20;

/// Node-wise untangling of the quads that the re-embedding and [`greedy_untangle`] left
/// invalid — typically where the section's boundary is reflex (on the biceps at ℓ = 2, the
/// ridge between the two heads pushing into the muscle at z ≥ 190: the traced fibers next to
/// it crowd against the surface, and the barycentric embedding of a region whose border is not
/// convex folds too). Reference/untangling.md, methods 1 and 3:
/// * every node near an invalid quad (its quads and their neighbours') moves to the nearest
///   point where each corner of its quads has a scaled area of at least [`PROJECT_BETA`] —
///   the corner areas det(b, a) are affine in the node, scaled by the corner's current edge
///   lengths, so this is a projection onto an intersection of half-planes, exact at the feet
///   and pairwise intersections of their lines — the least move that untangles its star;
/// * where no such point exists, to the maximiser of the smallest scaled corner area
///   (Freitag and Plassmann 2000: a linear programme in (x, y, t), exact at its vertices);
/// * both within the bounding box of the nodes up to [`STAR_BOX`] steps away;
/// * a boundary node (not a grid corner) slides along `ring` instead, within the middle half
///   of the arc between its ring neighbours (so the boundary fibers keep their order and no
///   gap opens), to the sample where its star's smallest corner sine is largest.
///
/// A move is kept only if the node's smallest corner sine grows, so no star gets worse; the
/// sweeps stop when no quad is invalid, nothing moved, or [`LOCAL_PATIENCE`] sweeps went by
/// without fewer invalid quads.
fn local_untangle(s: &mut [Point2], nx: usize, ny: usize, ring: Option<&Ring>, p: &FoldParams) {
    let sign = orientation(s, nx, ny);
    let cycle = boundary_cycle(nx, ny);
    let mut on_cycle = vec![usize::MAX; nx * ny];
    for (q, &n) in cycle.iter().enumerate() {
        on_cycle[n] = q;
    }
    sweeps_while_improving(s, nx, ny, p, |s, bad| {
        let nodes = nodes_near(bad, nx, ny, |i, j| {
            let corner = (i == 0 || i == nx - 1) && (j == 0 || j == ny - 1);
            let boundary = i == 0 || j == 0 || i == nx - 1 || j == ny - 1;
            !corner && (!boundary || ring.is_some())
        });
        let mut moved = false;
        for &(i, j) in &nodes {
            let n = j * nx + i;
            let star = Star::new(s, nx, ny, sign, i, j);
            let old = s[n];
            let now = star.worst(s, n, old);
            let best = match (ring, on_cycle[n]) {
                (Some(ring), q) if q != usize::MAX => {
                    let c = cycle.len();
                    let (a, b) = (s[cycle[(q + c - 1) % c]], s[cycle[(q + 1) % c]]);
                    slide_maxmin(&star, s, n, ring, a, b)
                }
                _ if now >= PROJECT_BETA => None,
                _ => star.nearest_feasible(s, n, PROJECT_BETA).or_else(|| star.lp_optimum(s, n)),
            };
            if let Some((value, at)) = best {
                if value > now + 1e-12 {
                    s[n] = at;
                    moved = true;
                }
            }
        }
        moved
    });
}

/// The sweeps of [`local_untangle`] and [`relieve_boundary`]: `sweep` gets the invalid quads
/// and says whether it moved a node; they stop when no quad is invalid, nothing moved,
/// [`LOCAL_SWEEPS`] ran, or [`LOCAL_PATIENCE`] sweeps went by without fewer invalid quads
/// (sweeps that stop removing invalid quads are not worth their cost).
fn sweeps_while_improving(
    s: &mut [Point2],
    nx: usize,
    ny: usize,
    p: &FoldParams,
    mut sweep: impl FnMut(&mut [Point2], &[(usize, usize)]) -> bool,
) {
    let (mut fewest, mut stalled) = (usize::MAX, 0);
    for _ in 0..LOCAL_SWEEPS {
        let bad = invalid_quads(s, nx, ny, p);
        if bad.is_empty() {
            return;
        }
        if bad.len() < fewest {
            (fewest, stalled) = (bad.len(), 0);
        } else {
            stalled += 1;
            if stalled >= LOCAL_PATIENCE {
                return;
            }
        }
        if !sweep(s, &bad) {
            return;
        }
    }
}

/// The last resort where sliding along the ring leaves quads folded or degenerate — a grid
/// corner on a straight stretch of the section, whose quad is a triangle, or boundary fibers
/// along a concave groove: the nodes of those quads and their neighbours, boundary nodes and
/// grid corners included, move as interior nodes do in [`local_untangle`] (the nearest point
/// where all their corners have a sine of at least [`PROJECT_BETA`], else the max-min
/// optimum), a boundary node only to a point inside the section, so its fiber leaves the
/// surface inwards by the least move that makes its quads convex. Measured on the biceps,
/// ℓ = 2 (33 × 33 file): see the README's parallel table.
fn relieve_boundary(s: &mut [Point2], nx: usize, ny: usize, ring: &Ring, p: &FoldParams) {
    let sign = orientation(s, nx, ny);
    sweeps_while_improving(s, nx, ny, p, |s, bad| {
        let mut moved = false;
        for (i, j) in nodes_near(bad, nx, ny, |_, _| true) {
            let n = j * nx + i;
            let boundary = i == 0 || j == 0 || i == nx - 1 || j == ny - 1;
            let star = Star::new(s, nx, ny, sign, i, j);
            let now = star.worst(s, n, s[n]);
            if now >= PROJECT_BETA {
                continue;
            }
            let best = star.nearest_feasible(s, n, PROJECT_BETA).or_else(|| star.lp_optimum(s, n));
            // At most the node's shortest edge away: a fiber keeps its place in the grid
            // (an optimum across the section would make it jump at this height).
            let reach = incident_edges(s, nx, ny, i, j).fold(f64::INFINITY, f64::min);
            if let Some((value, at)) = best {
                if value > now + 1e-12
                    && (at - s[n]).norm() <= reach
                    && (!boundary || ring.contains(at))
                {
                    s[n] = at;
                    moved = true;
                }
            }
        }
        moved
    });
}

/// The corners of the (up to four) quads around node (i, j) whose turn depends on the node:
/// each as the indices of its previous, own and next node.
struct Star {
    corners: Vec<[usize; 3]>,
    sign: f64,
    /// Bounding box of the nodes up to [`STAR_BOX`] steps away (the node's moves stay inside).
    lo: Point2,
    hi: Point2,
}

impl Star {
    fn new(s: &[Point2], nx: usize, ny: usize, sign: f64, i: usize, j: usize) -> Star {
        let n = j * nx + i;
        let mut corners = Vec::new();
        let (mut lo, mut hi) = (s[n], s[n]);
        for (qi, qj) in [
            (i.wrapping_sub(1), j.wrapping_sub(1)),
            (i, j.wrapping_sub(1)),
            (i.wrapping_sub(1), j),
            (i, j),
        ] {
            if qi >= nx - 1 || qj >= ny - 1 {
                continue;
            }
            let ids = [qj * nx + qi, qj * nx + qi + 1, (qj + 1) * nx + qi + 1, (qj + 1) * nx + qi];
            for c in 0..4 {
                let tri = [ids[(c + 3) % 4], ids[c], ids[(c + 1) % 4]];
                if tri.contains(&n) {
                    corners.push(tri);
                }
            }
        }
        for b in j.saturating_sub(STAR_BOX)..(j + STAR_BOX + 1).min(ny) {
            for a in i.saturating_sub(STAR_BOX)..(i + STAR_BOX + 1).min(nx) {
                let q = s[b * nx + a];
                lo = Point2::new(lo.x.min(q.x), lo.y.min(q.y));
                hi = Point2::new(hi.x.max(q.x), hi.y.max(q.y));
            }
        }
        Star { corners, sign, lo, hi }
    }

    /// Corner sine of corner `k` with node n at `at` (−1 for a zero edge).
    fn sine(&self, s: &[Point2], n: usize, at: Point2, k: usize) -> f64 {
        let pos = |m: usize| if m == n { at } else { s[m] };
        let [a, c, b] = self.corners[k];
        let (u, w) = (pos(a) - pos(c), pos(b) - pos(c));
        let l = u.norm() * w.norm();
        if l > 0.0 { self.sign * cross2(w, u) / l } else { -1.0 }
    }

    /// Smallest corner sine of the star with node n at `at`.
    fn worst(&self, s: &[Point2], n: usize, at: Point2) -> f64 {
        (0..self.corners.len()).map(|k| self.sine(s, n, at, k)).fold(f64::INFINITY, f64::min)
    }

    /// The corner areas as affine functions g·x + h of the node's position x, each scaled by
    /// its edge lengths at the node's current position.
    fn affine(&self, s: &[Point2], n: usize) -> Vec<(crate::geom::Vector2, f64)> {
        let p0 = s[n];
        let area = |k: usize, at: Point2| {
            let pos = |m: usize| if m == n { at } else { s[m] };
            let [a, c, b] = self.corners[k];
            let (u, w) = (pos(a) - pos(c), pos(b) - pos(c));
            self.sign * cross2(w, u)
        };
        let h = ((self.hi - self.lo).norm()).max(f64::MIN_POSITIVE);
        (0..self.corners.len())
            .map(|k| {
                let [a, c, b] = self.corners[k];
                let len = |m: usize, o: usize| (s[m] - s[o]).norm().max(1e-3 * h);
                let scale = 1.0 / (len(a, c) * len(b, c));
                let f0 = area(k, p0);
                let gx = (area(k, p0 + crate::geom::Vector2::new(h, 0.0)) - f0) / h;
                let gy = (area(k, p0 + crate::geom::Vector2::new(0.0, h)) - f0) / h;
                let g = crate::geom::Vector2::new(gx, gy) * scale;
                (g, f0 * scale - g.dot(&p0.coords))
            })
            .collect()
    }

    /// The point nearest to the node's position where every scaled corner area is at least
    /// `beta` (a projection onto an intersection of half-planes, found among the feet and
    /// pairwise intersections of their lines), inside the box; `None` if there is none.
    fn nearest_feasible(&self, s: &[Point2], n: usize, beta: f64) -> Option<(f64, Point2)> {
        let f = self.affine(s, n);
        let p0 = s[n];
        let e = 1e-9 * (self.hi - self.lo).norm();
        let ok = |x: Point2| {
            x.x >= self.lo.x - e
                && x.x <= self.hi.x + e
                && x.y >= self.lo.y - e
                && x.y <= self.hi.y + e
                && f.iter().all(|(g, h)| g.dot(&x.coords) + h >= beta * (1.0 - 1e-9))
        };
        let mut best: Option<(f64, Point2)> = None;
        let mut consider = |x: Point2| {
            if x.x.is_finite() && x.y.is_finite() && ok(x) {
                let d = (x - p0).norm_squared();
                if best.is_none_or(|b| d < b.0) {
                    best = Some((d, x));
                }
            }
        };
        consider(p0);
        let line = |k: usize| (f[k].0, beta - f[k].1); // g·x = r
        for k in 0..f.len() {
            let (g, r) = line(k);
            let gg = g.norm_squared();
            if gg > 1e-300 {
                consider(p0 + g * ((r - g.dot(&p0.coords)) / gg));
            }
            for l in k + 1..f.len() {
                let (g2, r2) = line(l);
                let det = g.x * g2.y - g.y * g2.x;
                if det.abs() > 1e-300 {
                    consider(Point2::new((r * g2.y - g.y * r2) / det, (g.x * r2 - r * g2.x) / det));
                }
            }
        }
        best.map(|(_, x)| (self.worst(s, n, x), x))
    }

    /// The maximiser of the smallest scaled corner area inside the box, found among the
    /// vertices of the linear programme; with its true smallest corner sine.
    fn lp_optimum(&self, s: &[Point2], n: usize) -> Option<(f64, Point2)> {
        let f = self.affine(s, n);
        let value =
            |x: Point2| f.iter().map(|(g, h)| g.dot(&x.coords) + h).fold(f64::INFINITY, f64::min);
        let inside = |x: Point2| {
            let e = 1e-9 * (self.hi - self.lo).norm();
            x.x >= self.lo.x - e
                && x.x <= self.hi.x + e
                && x.y >= self.lo.y - e
                && x.y <= self.hi.y + e
        };
        let mut cands = vec![
            s[n],
            self.lo,
            self.hi,
            Point2::new(self.lo.x, self.hi.y),
            Point2::new(self.hi.x, self.lo.y),
        ];
        let m = f.len();
        for k in 0..m {
            for l in k + 1..m {
                // Line (g_k − g_l)·x = h_l − h_k.
                let (d, r) = (f[k].0 - f[l].0, f[l].1 - f[k].1);
                for e in l + 1..m {
                    let (d2, r2) = (f[k].0 - f[e].0, f[e].1 - f[k].1);
                    let det = d.x * d2.y - d.y * d2.x;
                    if det.abs() > 1e-300 {
                        cands.push(Point2::new(
                            (r * d2.y - d.y * r2) / det,
                            (d.x * r2 - r * d2.x) / det,
                        ));
                    }
                }
                for x in [self.lo.x, self.hi.x] {
                    if d.y.abs() > 1e-300 {
                        cands.push(Point2::new(x, (r - d.x * x) / d.y));
                    }
                }
                for y in [self.lo.y, self.hi.y] {
                    if d.x.abs() > 1e-300 {
                        cands.push(Point2::new((r - d.y * y) / d.x, y));
                    }
                }
            }
        }
        let best = cands
            .into_iter()
            .filter(|x| x.x.is_finite() && x.y.is_finite() && inside(*x))
            .map(|x| (value(x), x))
            .fold(None, |acc: Option<(f64, Point2)>, c| match acc {
                Some(a) if a.0 >= c.0 => Some(a),
                _ => Some(c),
            })?;
        Some((self.worst(s, n, best.1), best.1))
    }
}

/// Index reach of the box a node's move in [`local_untangle`] stays in.
const STAR_BOX: usize = 2;

/// Sample intervals of a sliding boundary node's arc.
const SLIDE_SAMPLES: usize = 32;

/// The position on `ring` in the middle half of the arc between the boundary node's ring
/// neighbours `a` and `b` (counter-clockwise) with the largest smallest corner sine of the
/// node's star, among [`SLIDE_SAMPLES`] + 1 equidistant samples.
fn slide_maxmin(
    star: &Star,
    s: &[Point2],
    n: usize,
    ring: &Ring,
    a: Point2,
    b: Point2,
) -> Option<(f64, Point2)> {
    let total = ring.perimeter();
    let sa = ring.position(a);
    let span = (ring.position(b) - sa).rem_euclid(total);
    if span <= 0.0 {
        return None;
    }
    (0..=SLIDE_SAMPLES)
        .map(|q| ring.at(sa + span * (0.25 + 0.5 * q as f64 / SLIDE_SAMPLES as f64)))
        .map(|x| (star.worst(s, n, x), x))
        .fold(None, |acc: Option<(f64, Point2)>, c| match acc {
            Some(a) if a.0 >= c.0 => Some(a),
            _ => Some(c),
        })
}

/// The nodes (i, j) with `keep(i, j)` of the quads `bad` and of their neighbouring quads, each
/// once, in the order the quads and their rows are visited.
fn nodes_near(
    bad: &[(usize, usize)],
    nx: usize,
    ny: usize,
    keep: impl Fn(usize, usize) -> bool,
) -> Vec<(usize, usize)> {
    let mut nodes = Vec::new();
    let mut seen = vec![false; nx * ny];
    for &(qi, qj) in bad {
        for j in qj.saturating_sub(1)..(qj + 3).min(ny) {
            for i in qi.saturating_sub(1)..(qi + 3).min(nx) {
                if !seen[j * nx + i] && keep(i, j) {
                    seen[j * nx + i] = true;
                    nodes.push((i, j));
                }
            }
        }
    }
    nodes
}

/// Quads (i, j) that are folded, degenerate, or have a corner below `min_sine`.
///
/// Each edge's length is taken once (a quad's corners ask for each of its edges twice, and
/// each inner edge borders two quads); |b − a| = |a − b| exactly, so the checks are
/// [`quad_invalid`]'s bit for bit.
fn invalid_quads(s: &[Point2], nx: usize, ny: usize, p: &FoldParams) -> Vec<(usize, usize)> {
    let sign = orientation(s, nx, ny);
    let (mut h, mut v) = (vec![0.0; nx * ny], vec![0.0; nx * ny]);
    for n in 0..nx * ny {
        if n % nx + 1 < nx {
            h[n] = (s[n + 1] - s[n]).norm();
        }
        if n + nx < nx * ny {
            v[n] = (s[n + nx] - s[n]).norm();
        }
    }
    let mut out = Vec::new();
    for j in 0..ny - 1 {
        for i in 0..nx - 1 {
            let n = j * nx + i;
            if quad_invalid_with(s, nx, ny, p, sign, i, j, [h[n], v[n + 1], h[n + nx], v[n]]) {
                out.push((i, j));
            }
        }
    }
    out
}

/// Whether quad (i, j) is folded, degenerate, or has a corner below `min_sine`, for a grid
/// of orientation `sign`.
fn quad_invalid(
    s: &[Point2],
    nx: usize,
    ny: usize,
    p: &FoldParams,
    sign: f64,
    i: usize,
    j: usize,
) -> bool {
    let q = quad(s, nx, i, j);
    let edge =
        [(q[1] - q[0]).norm(), (q[2] - q[1]).norm(), (q[3] - q[2]).norm(), (q[0] - q[3]).norm()];
    quad_invalid_with(s, nx, ny, p, sign, i, j, edge)
}

/// [`quad_invalid`] with the lengths of the quad's edges given (edge c from corner c to
/// corner c + 1).
#[inline(always)]
fn quad_invalid_with(
    s: &[Point2],
    nx: usize,
    ny: usize,
    p: &FoldParams,
    sign: f64,
    i: usize,
    j: usize,
    edge: [f64; 4],
) -> bool {
    let q = quad(s, nx, i, j);
    let ids = [(i, j), (i + 1, j), (i + 1, j + 1), (i, j + 1)];
    (0..4).any(|c| {
        let (a, b) = (q[(c + 3) % 4] - q[c], q[(c + 1) % 4] - q[c]);
        let l = edge[(c + 3) % 4] * edge[c];
        // The angle at a grid corner is the ring's (its two edges run along the
        // ring) and no move of other nodes changes it: only its validity counts.
        let (ci, cj) = ids[c];
        let grid_corner = (ci == 0 || ci == nx - 1) && (cj == 0 || cj == ny - 1);
        l == 0.0
            || (a.dot(&b) / l).abs() >= 1.0 - p.collinear_cos
            || sign * cross2(b, a) / l < if grid_corner { 0.0 } else { p.min_sine }
    })
}

/// The lengths of the grid edges at node (i, j) (two to four).
fn incident_edges(
    s: &[Point2],
    nx: usize,
    ny: usize,
    i: usize,
    j: usize,
) -> impl Iterator<Item = f64> + '_ {
    let n = j * nx + i;
    [
        (i > 0).then(|| n - 1),
        (i + 1 < nx).then(|| n + 1),
        (j > 0).then(|| n - nx),
        (j + 1 < ny).then(|| n + nx),
    ]
    .into_iter()
    .flatten()
    .map(move |m| (s[m] - s[n]).norm())
}

/// Gauss–Seidel sweeps of a Winslow region smoothing at most.
const WINSLOW_SWEEPS: usize = 3000;

/// Winslow's elliptic grid generation on the nodes of `region` (the others fixed): the grid
/// as the inverse of a harmonic map from the section onto the index square, discretised by
/// central differences and solved by Gauss–Seidel (Thompson, Warsi & Mastin, *Numerical Grid
/// Generation*, 1985, §6.3; Knupp & Steinberg 1993, Ch. 8): at node (i, j) with
/// α = |x_η|², β = x_ξ·x_η, γ = |x_ξ|²,
/// x = (α (x_E + x_W) + γ (x_N + x_S) − β/2 (x_NE − x_SE − x_NW + x_SW)) / (2 (α + γ)).
/// Unlike the barycentric embedding, whose grid folds where the region's border is not
/// convex, the continuous Winslow grid is a homeomorphism onto any simply connected region.
fn winslow_region(s: &mut [Point2], nx: usize, ny: usize, region: &[bool], sweeps: usize) {
    let tol = 1e-9 * mean_edge(s, nx, ny);
    let nodes: Vec<usize> = (0..nx * ny).filter(|&n| region[n]).collect();
    for _ in 0..sweeps {
        let mut largest = 0.0f64;
        for &n in &nodes {
            let (i, j) = (n % nx, n / nx);
            let at = |a: usize, b: usize| s[b * nx + a].coords;
            let (e, w, no, so) = (at(i + 1, j), at(i - 1, j), at(i, j + 1), at(i, j - 1));
            let (x_xi, x_eta) = ((e - w) * 0.5, (no - so) * 0.5);
            let (alpha, beta, gamma) =
                (x_eta.norm_squared(), x_xi.dot(&x_eta), x_xi.norm_squared());
            let cross = at(i + 1, j + 1) - at(i + 1, j - 1) - at(i - 1, j + 1) + at(i - 1, j - 1);
            let denom = 2.0 * (alpha + gamma);
            if denom.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
                continue;
            }
            let new = (alpha * (e + w) + gamma * (no + so) - cross * (0.5 * beta)) / denom;
            largest = largest.max((new - s[n].coords).norm());
            s[n] = Point2::from(new);
        }
        if largest.partial_cmp(&tol) != Some(std::cmp::Ordering::Greater) {
            break;
        }
    }
}

/// Over-relaxation factor of the region relaxation: successive over-relaxation converges to
/// the same barycentric embedding as Gauss–Seidel in O(n) instead of O(n²) sweeps on an n × n
/// region (the optimum for the 5-point Laplacian is 2/(1 + sin(π/n)) ≈ 1.83 for n = 33).
const SOR_OMEGA: f64 = 1.8;

/// Successive over-relaxation sweeps moving every interior node of `region` towards the mean
/// of its four neighbours, until no step is longer than 1e-9 of the mean edge.
///
/// The sweep is the lexicographic one (node index j·nx + i ascending: the left and lower
/// neighbours already moved in this sweep, the right and upper ones not yet), computed in
/// wavefront order ([`wavefront`]) on the grid stored diagonal by diagonal ([`Diagonals`]):
/// the same numbers, faster.
fn relax_region(s: &mut [Point2], nx: usize, ny: usize, region: &[bool], sweeps: usize) {
    let tol = 1e-9 * mean_edge(s, nx, ny);
    // A sweep ends the relaxation where the square root of its largest squared step is at
    // most tol (`f64::max`: NaN steps are passed over): where no squared step is above
    // `limit`, the largest double whose square root is at most tol (square roots are
    // correctly rounded, hence monotone). A NaN tol ends nothing.
    let limit = (tol >= 0.0).then(|| {
        let mut t = tol * tol;
        while t > 0.0 && t.sqrt() > tol {
            t = f64::from_bits(t.to_bits() - 1);
        }
        while t < f64::INFINITY && f64::from_bits(t.to_bits() + 1).sqrt() <= tol {
            t = f64::from_bits(t.to_bits() + 1);
        }
        t
    });
    let mut grid = Diagonals::new(s, nx, ny, region);
    for _ in 0..sweeps {
        let moved = grid.sweep(limit.unwrap_or(f64::INFINITY));
        if !moved && limit.is_some() {
            break;
        }
    }
    grid.write_back(s);
}

/// A grid's coordinates for the relaxation, stored by anti-diagonal d = i + j (node (i, j) at
/// `d·nx + i`), x and y apart, with the runs of region nodes of each diagonal.
///
/// The wavefront order ([`wavefront`]) updates one diagonal after the other, and node (i, j)
/// of diagonal d reads its left and lower neighbours at positions i − 1 and i of diagonal
/// d − 1, its right and upper ones at i + 1 and i of diagonal d + 1: in this layout a run of
/// consecutive nodes on a diagonal reads four runs of consecutive values, and the processor
/// updates two nodes with one instruction. Every node gets the same operations as in the
/// indexed sweep, in the same order (mean = ((left + right) + lower) + upper, times ¼;
/// step = ω·(mean − node)): the same numbers bit for bit.
#[derive(Debug)]
struct Diagonals {
    nx: usize,
    ny: usize,
    x: Vec<f64>,
    y: Vec<f64>,
    /// (d, first i, one past the last i) of each run of interior region nodes, in wavefront
    /// order.
    runs: Vec<(usize, usize, usize)>,
}

impl Diagonals {
    fn new(s: &[Point2], nx: usize, ny: usize, region: &[bool]) -> Diagonals {
        let len = (nx + ny).saturating_sub(1) * nx;
        let (mut x, mut y) = (vec![0.0; len], vec![0.0; len]);
        for j in 0..ny {
            for i in 0..nx {
                x[(i + j) * nx + i] = s[j * nx + i].x;
                y[(i + j) * nx + i] = s[j * nx + i].y;
            }
        }
        let mut runs: Vec<(usize, usize, usize)> = Vec::new();
        for n in wavefront(nx, ny, |n| region[n]) {
            let (i, d) = (n % nx, n % nx + n / nx);
            match runs.last_mut() {
                Some(run) if run.0 == d && run.2 == i => run.2 += 1,
                _ => runs.push((d, i, i + 1)),
            }
        }
        Diagonals { nx, ny, x, y, runs }
    }

    /// One SOR sweep; whether a squared step was above `limit`.
    fn sweep(&mut self, limit: f64) -> bool {
        let nx = self.nx;
        let mut moved = false;
        for &(d, lo, hi) in &self.runs {
            let n = hi - lo;
            let (before, rest) = self.x.split_at_mut(d * nx);
            let (xc, after) = rest.split_at_mut(nx);
            let (xp, xn) = (&before[(d - 1) * nx..], &after[..nx]);
            let (before, rest) = self.y.split_at_mut(d * nx);
            let (yc, after) = rest.split_at_mut(nx);
            let (yp, yn) = (&before[(d - 1) * nx..], &after[..nx]);
            // Left (i − 1) and lower (i) neighbours on diagonal d − 1, right (i + 1) and
            // upper (i) ones on d + 1.
            moved |= sor_run(
                &mut xc[lo..hi],
                &xp[lo - 1..lo - 1 + n],
                &xn[lo + 1..lo + 1 + n],
                &xp[lo..hi],
                &xn[lo..hi],
                &mut yc[lo..hi],
                &yp[lo - 1..lo - 1 + n],
                &yn[lo + 1..lo + 1 + n],
                &yp[lo..hi],
                &yn[lo..hi],
                limit,
            );
        }
        moved
    }

    fn write_back(&self, s: &mut [Point2]) {
        let nx = self.nx;
        for j in 0..self.ny {
            for i in 0..nx {
                s[j * nx + i] = Point2::new(self.x[(i + j) * nx + i], self.y[(i + j) * nx + i]);
            }
        }
    }
}

/// SOR updates of a run of nodes (x in `xc`, y in `yc`) from their left, right, lower and
/// upper neighbours; whether a squared step was above `limit`.
#[inline(never)]
fn sor_run(
    xc: &mut [f64],
    xl: &[f64],
    xr: &[f64],
    xd: &[f64],
    xu: &[f64],
    yc: &mut [f64],
    yl: &[f64],
    yr: &[f64],
    yd: &[f64],
    yu: &[f64],
    limit: f64,
) -> bool {
    let n = xc.len();
    let (xl, xr, xd, xu) = (&xl[..n], &xr[..n], &xd[..n], &xu[..n]);
    let (yc, yl, yr, yd, yu) = (&mut yc[..n], &yl[..n], &yr[..n], &yd[..n], &yu[..n]);
    let mut moved = false;
    for k in 0..n {
        let sx = ((((xl[k] + xr[k]) + xd[k]) + xu[k]) * 0.25 - xc[k]) * SOR_OMEGA;
        let sy = ((((yl[k] + yr[k]) + yd[k]) + yu[k]) * 0.25 - yc[k]) * SOR_OMEGA;
        xc[k] += sx;
        yc[k] += sy;
        moved |= sx * sx + sy * sy > limit;
    }
    moved
}

/// The interior nodes n = j·nx + i of an nx × ny grid with `keep(n)`, ordered by
/// anti-diagonal i + j, then by i.
///
/// A Gauss–Seidel (or SOR) sweep of the 5-point stencil in lexicographic order reads, at
/// node (i, j), the new values of (i − 1, j) and (i, j − 1) and the old values of (i + 1, j)
/// and (i, j + 1). Those are on the diagonals before and after node (i, j)'s, so the sweep in
/// this order reads the same values and computes exactly the same numbers; but the nodes of
/// one diagonal do not depend on each other, and the processor overlaps their updates instead
/// of waiting for each node's result before starting the next (measured on the 33 × 33 fiber
/// grids of the biceps: the relaxation, most of the untangling's time, about 2× faster).
pub(crate) fn wavefront(nx: usize, ny: usize, keep: impl Fn(usize) -> bool) -> Vec<usize> {
    let mut out = Vec::with_capacity(nx * ny);
    if nx < 3 || ny < 3 {
        return out;
    }
    for d in 2..nx + ny - 3 {
        let lo = d.saturating_sub(ny - 2).max(1);
        let hi = (d - 1).min(nx - 2);
        for i in lo..=hi {
            let n = (d - i) * nx + i;
            if keep(n) {
                out.push(n);
            }
        }
    }
    out
}

/// Every maximal run of boundary nodes in `region` (along the boundary cycle, split at the
/// four grid corners, which stay) placed at equal arc-length spacing on `ring` between the
/// run's two neighbours outside it.
fn respace_boundary(
    s: &mut [Point2],
    nx: usize,
    ny: usize,
    cycle: &[usize],
    region: &[bool],
    ring: &Ring,
) {
    let c = cycle.len();
    let corner = |n: usize| {
        let (i, j) = (n % nx, n / nx);
        (i == 0 || i == nx - 1) && (j == 0 || j == ny - 1)
    };
    let free = |q: usize| region[cycle[q % c]] && !corner(cycle[q % c]);
    // Start at a node that is not free (a corner always is).
    let Some(start) = (0..c).find(|&q| !free(q)) else { return };
    let per = ring.perimeter();
    let mut q = start;
    while q < start + c {
        if !free(q + 1) {
            q += 1;
            continue;
        }
        let a = q;
        let mut b = q + 1;
        while free(b) {
            b += 1;
        }
        // Nodes a+1 … b−1 are free; a and b are fixed.
        let (sa, sb) = (ring.position(s[cycle[a % c]]), ring.position(s[cycle[b % c]]));
        let span = (sb - sa).rem_euclid(per);
        let m = (b - a) as f64;
        for t in a + 1..b {
            s[cycle[t % c]] = ring.at(sa + span * (t - a) as f64 / m);
        }
        q = b;
    }
    let _ = ny;
}

fn mean_edge(s: &[Point2], nx: usize, ny: usize) -> f64 {
    let (mut sum, mut n) = (0.0, 0usize);
    for j in 0..ny {
        for i in 0..nx {
            if i + 1 < nx {
                sum += (s[j * nx + i + 1] - s[j * nx + i]).norm();
                n += 1;
            }
            if j + 1 < ny {
                sum += (s[(j + 1) * nx + i] - s[j * nx + i]).norm();
                n += 1;
            }
        }
    }
    sum / n.max(1) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(n: usize) -> Vec<Point2> {
        (0..n * n).map(|q| Point2::new((q % n) as f64, (q / n) as f64)).collect()
    }

    /// The fast orientation is the sequential sum's sign, also for grids of nearly zero area.
    #[test]
    fn fast_orientation_is_the_sequential_one() {
        let n = 9;
        let mut s = square(n);
        for flip in [1.0, -1.0] {
            let g: Vec<Point2> = s.iter().map(|p| Point2::new(flip * p.x, p.y)).collect();
            assert_eq!(orientation(&g, n, n), sequential_orientation(&g, n, n));
            assert_eq!(orientation(&g, n, n), flip);
        }
        // Rows folded back onto each other: total area zero up to rounding.
        for q in 0..n * n {
            let (i, j) = (q % n, q / n);
            let y = if j < n / 2 { j as f64 } else { (n - 1 - j) as f64 + 1e-13 * i as f64 };
            s[q] = Point2::new(0.1 * i as f64 + 0.3, 0.7 * y + 0.1);
        }
        assert_eq!(orientation(&s, n, n), sequential_orientation(&s, n, n));
        s[3] = Point2::new(f64::NAN, 0.0);
        assert_eq!(orientation(&s, n, n), sequential_orientation(&s, n, n));
    }

    /// The wavefront order lists every interior node once, and every node after its left
    /// and lower neighbours and before its right and upper ones (what makes the sweep in
    /// that order the lexicographic sweep).
    #[test]
    fn wavefront_order_keeps_the_sweep_dependencies() {
        for (nx, ny) in [(3, 3), (5, 9), (9, 5), (33, 33), (4, 17)] {
            let order = wavefront(nx, ny, |_| true);
            assert_eq!(order.len(), (nx - 2) * (ny - 2));
            let mut at = vec![usize::MAX; nx * ny];
            for (q, &n) in order.iter().enumerate() {
                assert_eq!(at[n], usize::MAX, "node {n} twice");
                at[n] = q;
            }
            for &n in &order {
                for before in [n - 1, n - nx] {
                    assert!(at[before] == usize::MAX || at[before] < at[n]);
                }
                for after in [n + 1, n + nx] {
                    assert!(at[after] == usize::MAX || at[after] > at[n]);
                }
            }
            let some = wavefront(nx, ny, |n| n % 3 == 0);
            assert!(some.iter().all(|&n| n % 3 == 0));
            assert_eq!(some.len(), order.iter().filter(|&&n| n % 3 == 0).count());
        }
    }

    /// The wavefront sweep gives bit for bit the lexicographic sweep's nodes.
    #[test]
    fn relaxation_in_wavefront_order_is_the_lexicographic_one() {
        let (nx, ny) = (13, 11);
        let mut s: Vec<Point2> = (0..nx * ny)
            .map(|q| {
                let (i, j) = ((q % nx) as f64, (q / nx) as f64);
                Point2::new(i + 0.37 * (1.7 * j + i).sin(), j + 0.29 * (2.3 * i - j).cos())
            })
            .collect();
        let region: Vec<bool> = (0..nx * ny).map(|n| (n * 7) % 5 != 0).collect();
        let mut lex = s.clone();
        let tol = 1e-9 * mean_edge(&lex, nx, ny);
        for _ in 0..200 {
            let mut moved2: f64 = 0.0;
            for n in (0..nx * ny).filter(|&n| {
                region[n] && n % nx > 0 && n % nx < nx - 1 && n / nx > 0 && n / nx < ny - 1
            }) {
                let m = (lex[n - 1].coords
                    + lex[n + 1].coords
                    + lex[n - nx].coords
                    + lex[n + nx].coords)
                    * 0.25;
                let step = (m - lex[n].coords) * SOR_OMEGA;
                moved2 = moved2.max(step.norm_squared());
                lex[n] += step;
            }
            if moved2.sqrt() <= tol {
                break;
            }
        }
        relax_region(&mut s, nx, ny, &region, 200);
        for (a, b) in s.iter().zip(&lex) {
            assert_eq!(a.x.to_bits(), b.x.to_bits());
            assert_eq!(a.y.to_bits(), b.y.to_bits());
        }
    }

    #[test]
    fn a_square_grid_is_valid_with_right_angles() {
        let s = square(5);
        let mut angles = Vec::new();
        let q = check_level(&s, 5, 5, &FoldParams::default(), Some(&mut angles));
        assert!(q.is_valid());
        assert_eq!(angles.len(), 16 * 4);
        assert!((q.min_corner_angle_deg - 90.0).abs() < 1e-12);
    }

    #[test]
    fn folds_and_collinear_corners_are_counted_and_untangled() {
        let mut s = square(5);
        // Node (2, 2) pushed across its neighbour: the four quads around it fold.
        s[2 * 5 + 2] = Point2::new(3.4, 2.3);
        let p = FoldParams::default();
        let q = check_level(&s, 5, 5, &p, None);
        assert!(q.folded_quads >= 2, "{q:?}");
        // Node (0, 1) moved onto the line through (0, 0) and (1, 0): an exactly straight
        // corner at (0, 0), which the original's script turns into NaN.
        let mut t = square(5);
        t[5] = Point2::new(-1.0, 0.0);
        let qt = check_level(&t, 5, 5, &p, None);
        assert_eq!(qt.degenerate_quads, 1, "{qt:?}");
        assert_eq!(qt.min_corner_angle_deg.min(0.0), 0.0);
        let info = untangle_level(&mut s, 5, 5, None, &p);
        assert_eq!(info.remaining, 0);
        assert!(check_level(&s, 5, 5, &p, None).is_valid());
        // Boundary nodes were not touched without a ring.
        let sq = square(5);
        for &n in &boundary_cycle(5, 5) {
            assert_eq!(s[n], sq[n]);
        }
    }

    #[test]
    fn boundary_nodes_slide_along_the_ring() {
        // A 5 × 5 grid on the unit circle's inscribed polygon with one boundary node
        // pushed along the ring past its neighbour: sliding restores the order.
        let n = 5;
        let cycle = boundary_cycle(n, n);
        let ring: Vec<Point2> = (0..400)
            .map(|k| {
                let t = std::f64::consts::TAU * k as f64 / 400.0;
                Point2::new(t.cos(), t.sin())
            })
            .collect();
        let r = Ring::new(&ring);
        let mut s = vec![Point2::origin(); n * n];
        for (q, &node) in cycle.iter().enumerate() {
            let t = -3.0 * std::f64::consts::FRAC_PI_4
                + std::f64::consts::TAU * q as f64 / cycle.len() as f64;
            s[node] = Point2::new(t.cos(), t.sin());
        }
        for j in 1..n - 1 {
            for i in 1..n - 1 {
                s[j * n + i] =
                    Point2::new(0.6 * (i as f64 - 2.0) / 2.0 + 0.0, 0.6 * (j as f64 - 2.0) / 2.0);
            }
        }
        let p = FoldParams::default();
        assert!(check_level(&s, n, n, &p, None).is_valid());
        // Push boundary node 2 (i = 2, j = 0) far along the ring past node 3.
        let t = -3.0 * std::f64::consts::FRAC_PI_4 + std::f64::consts::TAU * 3.6 / 16.0;
        s[2] = Point2::new(t.cos(), t.sin());
        assert!(!check_level(&s, n, n, &p, None).is_valid());
        let info = untangle_level(&mut s, n, n, Some(&r), &p);
        assert_eq!(info.remaining, 0, "{info:?}");
        for &node in &cycle {
            assert!((s[node].coords.norm() - 1.0).abs() < 1e-3, "on the ring");
        }
    }

    /// A convex quad flipped over its neighbour (all its corners turning against the grid)
    /// counts as folded, though no corner turns the other way within it.
    #[test]
    fn an_inverted_quad_counts_as_folded() {
        // Two quads side by side; the right one's far side pulled back across the shared edge.
        let s: Vec<Point2> =
            [(0.0, 0.0), (1.0, 0.0), (0.5, 0.0), (0.0, 1.0), (1.0, 1.0), (0.5, 1.0)]
                .iter()
                .map(|&(x, y)| Point2::new(x, y))
                .collect();
        let q = check_level(&s, 3, 2, &FoldParams::default(), None);
        assert_eq!((q.folded_quads, q.degenerate_quads), (1, 0), "{q:?}");
        assert!(!q.is_valid());
    }

    /// A section with a tall ridge rising into it from one side (the groove between two
    /// muscle heads, seen from inside): the boundary fibers run over the ridge, the interior
    /// ones on a lattice straight past it fold (8 folded, 2 inverted quads). The untangling
    /// leaves no folded or degenerate quad and moves no fiber out of the section.
    #[test]
    fn a_ridge_into_the_section_is_untangled_without_leaving_it() {
        let (n, w) = (17, 16.0);
        let ring: Vec<Point2> = [
            (0.0, 0.0),
            (6.0, 0.0),
            (7.6, 9.0),
            (8.0, 9.5),
            (8.4, 9.0),
            (10.0, 0.0),
            (w, 0.0),
            (w, w),
            (0.0, w),
        ]
        .iter()
        .map(|&(x, y)| Point2::new(x, y))
        .collect();
        let r = Ring::new(&ring);
        // Boundary nodes equidistant in arc length on each of the four sides.
        let side = |from: f64, to: f64, t: f64| r.at(from + (to - from) * t);
        let corners = [0.0, r.position(Point2::new(w, 0.0)), r.position(Point2::new(w, w))];
        let corners = [corners[0], corners[1], corners[2], r.position(Point2::new(0.0, w))];
        let mut s = vec![Point2::origin(); n * n];
        for k in 0..n {
            let t = k as f64 / (n - 1) as f64;
            s[k] = side(corners[0], corners[1], t);
            s[k * n + n - 1] = side(corners[1], corners[2], t);
            s[(n - 1) * n + k] = side(corners[3], corners[2], t);
            s[k * n] = side(r.perimeter(), corners[3], t);
        }
        // Interior nodes on the square's lattice, as if traced straight past the ridge.
        for j in 1..n - 1 {
            for i in 1..n - 1 {
                let h = w / (n - 1) as f64;
                s[j * n + i] = Point2::new(i as f64 * h, j as f64 * h);
            }
        }
        let inside = |x: Point2| (r.at(r.position(x)) - x).norm() < 1e-9 || r.contains(x);
        let was_inside: Vec<bool> = s.iter().map(|&x| inside(x)).collect();
        let p = FoldParams::default();
        assert!(!check_level(&s, n, n, &p, None).is_valid(), "the test grid must start folded");
        let info = untangle_level(&mut s, n, n, Some(&r), &p);
        let q = check_level(&s, n, n, &p, None);
        assert!(q.is_valid(), "{q:?} {info:?}");
        for (k, &x) in s.iter().enumerate() {
            assert!(!was_inside[k] || inside(x), "node {k} moved out of the section to {x:?}");
        }
    }

    /// The node-wise untangling moves only the nodes of the folded stars, by the least that
    /// makes them convex: a 9 × 9 grid with three interior nodes of one column pushed across
    /// their neighbours (fibers crowding against a ridge) ends valid, and every node two or
    /// more steps from a folded quad stays where it was.
    #[test]
    fn local_untangling_moves_only_the_folded_stars() {
        let n = 9;
        let mut s = square(n);
        for j in 3..6 {
            s[j * n + 4] = Point2::new(5.3, j as f64 + 0.1);
        }
        let p = FoldParams::default();
        let bad = invalid_quads(&s, n, n, &p);
        assert!(!bad.is_empty());
        let before = s.clone();
        local_untangle(&mut s, n, n, None, &p);
        assert!(invalid_quads(&s, n, n, &p).is_empty(), "{:?}", invalid_quads(&s, n, n, &p));
        for j in 0..n {
            for i in 0..n {
                let far = bad
                    .iter()
                    .all(|&(qi, qj)| i + 2 < qi || i > qi + 3 || j + 2 < qj || j > qj + 3);
                if far {
                    assert_eq!(s[j * n + i], before[j * n + i], "node ({i}, {j}) moved");
                }
            }
        }
        // The moved nodes' corners are clearly convex, not just barely.
        let q = check_level(&s, n, n, &p, None);
        assert!(q.is_valid() && q.min_corner_angle_deg > 1.0, "{q:?}");
    }
}
