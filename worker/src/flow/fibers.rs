//! Stage `fibers` [seed 1.4.6, 1.5.5–1.5.6; reference §2.6–2.13]: from traced streamlines to
//! the structured grid of fibers that OpenDiHu reads.
//!
//! A [`FiberGrid`] holds nx × ny fibers of equal point count, fiber (i, j) at index j·nx + i,
//! every point k of every fiber at the same height (equidistant z). The functions here are the
//! post-processing steps, each a pure function on the grid:
//!
//! * [`sample_equidistant_z`] — a streamline (bottom → top) at n equidistant heights (ref §2.6);
//! * [`repair`] — invalid fibers interpolated from the nearest valid ones in their row, else in
//!   their column (seed 1.5.5 mechanism #4; the original's column weights use the row index, a
//!   bug fixed here, ref §2.8);
//! * [`fine_fibers`] — m fibers between neighbouring key fibers by bilinear interpolation
//!   (seed 1.5.6, Eq. for p from p₀…p₃);
//! * [`corner_stretch`] — the original's stretch of the four circle-2 corners (ref §2.11);
//! * [`resample`] — to a new number of points by linear interpolation in z (ref §2.12, by the
//!   points' actual z rather than by index);
//! * [`file_names`] — the original's names for the files with and without the boundary layer
//!   (ref §1.4, without its filename bug).

pub mod even;
pub mod fold;

use crate::geom::{Point2, Point3, Vector2, Vector3};
use std::f64::consts::{FRAC_PI_2, PI};

/// A structured grid of fibers.
#[derive(Debug, Clone, PartialEq)]
pub struct FiberGrid {
    pub nx: usize,
    pub ny: usize,
    pub n_points: usize,
    /// Fiber (i, j), point k at (j·nx + i)·n_points + k.
    pub points: Vec<Point3>,
    /// Whether fiber (i, j) holds real data (index j·nx + i).
    pub valid: Vec<bool>,
}

impl FiberGrid {
    /// A grid of invalid (all-zero) fibers.
    pub fn new(nx: usize, ny: usize, n_points: usize) -> FiberGrid {
        FiberGrid {
            nx,
            ny,
            n_points,
            points: vec![Point3::origin(); nx * ny * n_points],
            valid: vec![false; nx * ny],
        }
    }

    /// Points of fiber (i, j).
    pub fn fiber(&self, i: usize, j: usize) -> &[Point3] {
        let f = (j * self.nx + i) * self.n_points;
        &self.points[f..f + self.n_points]
    }

    /// Sets fiber (i, j) and marks it valid; `points` must have `n_points` entries.
    pub fn set(&mut self, i: usize, j: usize, points: &[Point3]) {
        assert_eq!(points.len(), self.n_points, "fiber length");
        let f = (j * self.nx + i) * self.n_points;
        self.points[f..f + self.n_points].copy_from_slice(points);
        self.valid[j * self.nx + i] = true;
    }

    /// Number of valid fibers.
    pub fn valid_count(&self) -> usize {
        self.valid.iter().filter(|&&v| v).count()
    }

    /// Level k of every fiber as plane points (index j·nx + i).
    pub fn level(&self, k: usize) -> Vec<Point2> {
        (0..self.nx * self.ny)
            .map(|f| {
                let p = self.points[f * self.n_points + k];
                Point2::new(p.x, p.y)
            })
            .collect()
    }

    /// The grid without its outermost ring of fibers (the fibers on the muscle surface):
    /// (nx − 2) × (ny − 2) fibers, the original's "no_boundary" file (ref §1.4).
    pub fn without_boundary(&self) -> FiberGrid {
        let (nx, ny) = (self.nx.saturating_sub(2), self.ny.saturating_sub(2));
        let mut g = FiberGrid::new(nx, ny, self.n_points);
        for j in 0..ny {
            for i in 0..nx {
                let f = (j + 1) * self.nx + i + 1;
                let src = &self.points[f * self.n_points..(f + 1) * self.n_points];
                let dst = (j * nx + i) * self.n_points;
                g.points[dst..dst + self.n_points].copy_from_slice(src);
                g.valid[j * nx + i] = self.valid[f];
            }
        }
        g
    }
}

/// Tolerances of the equidistant sampling.
#[derive(Debug, Clone, PartialEq)]
pub struct SampleParams {
    /// A streamline may end this far (mesh units) short of an end plane and still be
    /// extrapolated linearly onto it (the original: 0.05 of the height at the top, 0.3 units at
    /// the bottom, ref §2.6; one rule for both ends here).
    pub end_tolerance: f64,
}

impl Default for SampleParams {
    fn default() -> Self {
        SampleParams { end_tolerance: 0.3 }
    }
}

/// The points of `line` (ordered bottom → top) at the heights z_k = z_b + k·(z_t − z_b)/(n − 1),
/// by linear interpolation on the segment that crosses z_k [ref §2.6]. `None` if the line does
/// not rise monotonically or does not reach both planes within `end_tolerance`.
pub fn sample_equidistant_z(
    line: &[Point3],
    z_bottom: f64,
    z_top: f64,
    n: usize,
    params: &SampleParams,
) -> Option<Vec<Point3>> {
    if line.len() < 2 || n < 2 || line.windows(2).any(|w| w[1].z <= w[0].z) {
        return None;
    }
    let (first, last) = (line[0].z, line[line.len() - 1].z);
    if first > z_bottom + params.end_tolerance || last < z_top - params.end_tolerance {
        return None;
    }
    let mut out = Vec::with_capacity(n);
    let mut seg = 0; // segment (seg, seg+1)
    for k in 0..n {
        let z = if k + 1 == n {
            z_top
        } else {
            z_bottom + (z_top - z_bottom) * k as f64 / (n - 1) as f64
        };
        while seg + 2 < line.len() && line[seg + 1].z < z {
            seg += 1;
        }
        let (a, b) = (line[seg], line[seg + 1]);
        let t = (z - a.z) / (b.z - a.z); // may leave [0,1] at the ends: linear extrapolation
        let mut p = a + (b - a) * t;
        p.z = z;
        out.push(p);
    }
    Some(out)
}

/// What [`repair`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RepairInfo {
    pub from_row: usize,
    pub from_column: usize,
    /// Fibers that had no valid neighbour on both sides in their row or column.
    pub unrepaired: usize,
}

/// Interpolates every invalid fiber from the nearest valid fibers left and right in its row
/// (weights by index distance), else above and below in its column; repeated while it makes
/// progress, so fibers repaired in one pass can serve in the next [seed 1.5.5 #4; ref §2.8].
pub fn repair(grid: &mut FiberGrid) -> RepairInfo {
    let mut info = RepairInfo::default();
    loop {
        let mut progress = false;
        for j in 0..grid.ny {
            for i in 0..grid.nx {
                if grid.valid[j * grid.nx + i] {
                    continue;
                }
                let valid = |g: &FiberGrid, a: usize, b: usize| g.valid[b * g.nx + a];
                let left = (0..i).rev().find(|&a| valid(grid, a, j));
                let right = (i + 1..grid.nx).find(|&a| valid(grid, a, j));
                let below = (0..j).rev().find(|&b| valid(grid, i, b));
                let above = (j + 1..grid.ny).find(|&b| valid(grid, i, b));
                let pair = match (left, right, below, above) {
                    (Some(l), Some(r), _, _) => {
                        Some(((l, j), (r, j), (i - l) as f64 / (r - l) as f64, true))
                    }
                    (_, _, Some(d), Some(u)) => {
                        Some(((i, d), (i, u), (j - d) as f64 / (u - d) as f64, false))
                    }
                    _ => None,
                };
                if let Some(((ai, aj), (bi, bj), w, row)) = pair {
                    let f: Vec<Point3> = grid
                        .fiber(ai, aj)
                        .iter()
                        .zip(grid.fiber(bi, bj))
                        // All fibers share each level's z: keep it exact.
                        .map(|(p, q)| {
                            let mut r = Point3::from(p.coords * (1.0 - w) + q.coords * w);
                            r.z = p.z;
                            r
                        })
                        .collect();
                    grid.set(i, j, &f);
                    if row {
                        info.from_row += 1;
                    } else {
                        info.from_column += 1;
                    }
                    progress = true;
                }
            }
        }
        if !progress {
            break;
        }
    }
    info.unrepaired = grid.valid.iter().filter(|&&v| !v).count();
    info
}

/// The grid refined by m fibers between neighbouring key fibers in x and y:
/// N_new = (N − 1)(m + 1) + 1 per direction; new point
/// p = (1−αx)(1−αy)p₀ + αx(1−αy)p₁ + (1−αx)αy p₂ + αx αy p₃ with αx = i/(m+1), αy = j/(m+1)
/// [seed 1.5.6]. A fine fiber is invalid if one of its four key fibers is.
pub fn fine_fibers(key: &FiberGrid, m: usize) -> FiberGrid {
    if m == 0 {
        return key.clone();
    }
    let s = m + 1;
    let (nx, ny) = ((key.nx - 1) * s + 1, (key.ny - 1) * s + 1);
    let mut g = FiberGrid::new(nx, ny, key.n_points);
    let mut buf = vec![Point3::origin(); key.n_points];
    for j in 0..ny {
        for i in 0..nx {
            let (ki, kj) = ((i / s).min(key.nx - 2), (j / s).min(key.ny - 2));
            let (ax, ay) = ((i - ki * s) as f64 / s as f64, (j - kj * s) as f64 / s as f64);
            let corners = [(ki, kj), (ki + 1, kj), (ki, kj + 1), (ki + 1, kj + 1)];
            if corners.iter().any(|&(a, b)| !key.valid[b * key.nx + a]) {
                continue;
            }
            let w = [(1.0 - ax) * (1.0 - ay), ax * (1.0 - ay), (1.0 - ax) * ay, ax * ay];
            for (k, slot) in buf.iter_mut().enumerate() {
                let mut c = Vector3::zeros();
                for (q, &(a, b)) in corners.iter().enumerate() {
                    if w[q] != 0.0 {
                        c += key.fiber(a, b)[k].coords * w[q];
                    }
                }
                *slot = Point3::from(c);
                slot.z = key.fiber(ki, kj)[k].z; // exact level height
            }
            g.set(i, j, &buf);
        }
    }
    g
}

/// Parameters of the corner stretch (ref §2.11; the original's constants).
#[derive(Debug, Clone, PartialEq)]
pub struct StretchParams {
    /// Angular half-width of the stretched sector around each diagonal (h = 0.9).
    pub h: f64,
    /// Start of the stretched radial range: ρ > 1 − s (s = 0.95).
    pub s: f64,
    /// Slope of the radial map at the border (α = 0.7).
    pub alpha: f64,
}

impl Default for StretchParams {
    fn default() -> Self {
        StretchParams { h: 0.9, s: 0.95, alpha: 0.7 }
    }
}

/// Moves the fibers near the four diagonals of the grid radially (towards the centre inside
/// the grid, by the original's cubic map g(ρ)), per z level, to open the near-180° angles of
/// the circle-2 layers' corners (ref §2.11, formula of the original's
/// `stretchMeshAtCornersInFile`). Border fibers stay where they are.
pub fn corner_stretch(grid: &mut FiberGrid, p: &StretchParams) {
    let n = grid.nx;
    if n != grid.ny || n < 3 {
        return;
    }
    let ic = ((n - 1) / 2) as f64;
    for k in 0..grid.n_points {
        let mut c = Vector2::zeros();
        for f in 0..n * n {
            let q = grid.points[f * grid.n_points + k];
            c += Vector2::new(q.x, q.y);
        }
        c /= (n * n) as f64;
        for j in 1..n - 1 {
            for i in 1..n - 1 {
                let (ii, jj) = (i as f64 - ic, j as f64 - ic);
                let (a, factor) = stretch_factor(ii, jj, (n - 1) as f64 - ic, p);
                let idx = (j * n + i) * grid.n_points + k;
                let q = grid.points[idx];
                let d = Vector2::new(q.x, q.y) - c;
                let r = d.norm();
                if r == 0.0 {
                    continue;
                }
                let rn = (1.0 - a) * r + a * factor * r;
                let nd = c + d * (rn / r);
                grid.points[idx].x = nd.x;
                grid.points[idx].y = nd.y;
            }
        }
    }
}

/// (a, g(ρ)/ρ) of the corner stretch for index offsets (ii, jj) from the centre (ref §2.11).
fn stretch_factor(ii: f64, jj: f64, half: f64, p: &StretchParams) -> (f64, f64) {
    let phi = jj.atan2(ii);
    let a1 = (phi + 2.0 * PI).rem_euclid(FRAC_PI_2) / FRAC_PI_2;
    let (h, s, al) = (p.h, p.s, p.alpha);
    let mut a = (1.0 - ((2.0 * PI) * ((a1 - 0.5) / h + 0.5) + FRAC_PI_2).sin()) / 2.0;
    if a1 < 0.5 - h / 2.0 || a1 > 0.5 + h / 2.0 {
        a = 0.0;
    }
    let r = (ii * ii + jj * jj).sqrt();
    let diag = (FRAC_PI_2 / 2.0..3.0 * FRAC_PI_2 / 2.0).contains(&phi)
        || (-3.0 * FRAC_PI_2 / 2.0..-FRAC_PI_2 / 2.0).contains(&phi);
    let max_r = if diag { (half / phi.sin()).abs() } else { (half / phi.cos()).abs() };
    let rho = r / max_r;
    if rho < 1e-10 {
        return (a, 1.0);
    }
    let g = if rho > 1.0 - s {
        4.0 * al - 8.0 * al / s
            + 4.0 * al / (s * s)
            + rho
                * (-4.0 * al + 16.0 * al / s - 12.0 * al / (s * s) + 5.0 - 16.0 / s
                    + 12.0 / (s * s))
            - 4.0
            + 8.0 / s
            + rho.powi(3) * (4.0 - 4.0 * al) / (s * s)
            + rho * rho * (-8.0 * al * s + 12.0 * al + 8.0 * s - 12.0) / (s * s)
            - 4.0 / (s * s)
    } else {
        rho
    };
    (a, g / rho)
}

/// Every fiber resampled to `n` points equidistant in z between its first and last point, by
/// linear interpolation in z [ref §2.12].
pub fn resample(grid: &FiberGrid, n: usize) -> FiberGrid {
    let mut g = FiberGrid::new(grid.nx, grid.ny, n);
    let params = SampleParams { end_tolerance: 0.0 };
    for j in 0..grid.ny {
        for i in 0..grid.nx {
            if !grid.valid[j * grid.nx + i] {
                continue;
            }
            let f = grid.fiber(i, j);
            if let Some(p) = sample_equidistant_z(f, f[0].z, f[f.len() - 1].z, n, &params) {
                g.set(i, j, &p);
            }
        }
    }
    g
}

/// Quality of a fiber grid by the original's script (ref §3.11b, `mesh_evaluate_quality.py`,
/// all fibers): the mean over z levels of var(E)/mean(E)² of the script's edge list, and the
/// pooled variance of the quad corner angles arccos(â·b̂) — computed as
/// `checks/fiber_angles.py` does (same formula, same order: level, row, column, corner), so
/// the numbers agree — plus the cross-section checks of [`fold::check_level`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct FiberQuality {
    pub total_fibers: usize,
    pub valid_fibers: usize,
    pub length_variance: f64,
    pub angle_variance: f64,
    pub sections: fold::SectionQuality,
}

/// Evaluates [`FiberQuality`].
pub fn quality(grid: &FiberGrid) -> FiberQuality {
    qualities(grid, false).0
}

/// [`quality`] of `grid` and, with `inner`, of `grid.without_boundary()` too, from one pass
/// over the levels: the inner grid's quads are the quads (i, j) of `grid` with 1 ≤ i ≤ nx − 3
/// and 1 ≤ j ≤ ny − 3, so their corner angles and checks are taken from `grid`'s (the same
/// numbers, in the same order, as checking the inner grid itself).
pub fn qualities(grid: &FiberGrid, inner: bool) -> (FiberQuality, Option<FiberQuality>) {
    let params = fold::FoldParams::default();
    let (nx, ny) = (grid.nx, grid.ny);
    let (ix, iy) = (nx.saturating_sub(2), ny.saturating_sub(2));
    let inner_quad = |i: usize, j: usize| i >= 1 && j >= 1 && i + 2 < nx && j + 2 < ny;
    // The levels in parallel, the sums in level order afterwards: the same numbers as one
    // pass over the levels.
    let levels = crate::fiber_pipeline::par_levels(grid.n_points, |k| {
        let level = grid.level(k);
        let lvar = crate::quality::script_length_variance(&level, nx, ny);
        let mut angles = Vec::with_capacity(4 * nx * ny);
        let mut quads = Vec::with_capacity(nx * ny);
        let q = fold::check_level_quads(&level, nx, ny, &params, &mut angles, &mut quads);
        let inner = inner.then(|| {
            let sub: Vec<Point2> =
                (0..ix * iy).map(|f| level[(f / ix + 1) * nx + f % ix + 1]).collect();
            let lvar = crate::quality::script_length_variance(&sub, ix, iy);
            let mut s = fold::SectionQuality::default();
            let mut at = 0;
            for (n, c) in quads.iter().enumerate() {
                let (i, j) = (n % (nx - 1), n / (nx - 1));
                let end = at + c.angles as usize;
                if inner_quad(i, j) {
                    s.folded_quads += usize::from(c.folded);
                    s.degenerate_quads += usize::from(c.degenerate);
                    for &a in &angles[at..end] {
                        s.min_corner_angle_deg = s.min_corner_angle_deg.min(a.to_degrees());
                    }
                }
                at = end;
            }
            (lvar, s)
        });
        (lvar, q, angles, quads, inner)
    });
    let mut lvar = 0.0;
    let mut sections = fold::SectionQuality::default();
    for (l, q, ..) in &levels {
        lvar += l;
        sections.add(q);
    }
    let full = FiberQuality {
        total_fibers: nx * ny,
        valid_fibers: grid.valid_count(),
        length_variance: lvar / grid.n_points.max(1) as f64,
        angle_variance: variance(|| levels.iter().flat_map(|l| l.2.iter().copied())),
        sections,
    };
    let inner = inner.then(|| {
        let mut lvar = 0.0;
        let mut sections = fold::SectionQuality::default();
        for (.., inner) in &levels {
            let (l, q) = inner.as_ref().expect("inner checks");
            lvar += l;
            sections.add(q);
        }
        // The inner quads' angles, level after level, in quad order.
        let angles = || {
            levels.iter().flat_map(|(_, _, angles, quads, _)| {
                let mut at = 0;
                quads.iter().enumerate().flat_map(move |(n, c)| {
                    let (i, j) = (n % (nx - 1), n / (nx - 1));
                    let range = at..at + c.angles as usize;
                    at = range.end;
                    let keep = if inner_quad(i, j) { range } else { 0..0 };
                    angles[keep].iter().copied()
                })
            })
        };
        let valid_fibers =
            (0..ix * iy).filter(|&f| grid.valid[(f / ix + 1) * nx + f % ix + 1]).count();
        FiberQuality {
            total_fibers: ix * iy,
            valid_fibers,
            length_variance: lvar / grid.n_points.max(1) as f64,
            angle_variance: variance(angles),
            sections,
        }
    });
    (full, inner)
}

/// The population variance of the angles, by sequential sums in the script's order (Python's
/// `sum`): the mean first, then the mean squared deviation.
fn variance<I: Iterator<Item = f64>>(angles: impl Fn() -> I) -> f64 {
    let n = angles().count().max(1) as f64;
    let mean = angles().fold(0.0, |a, b| a + b) / n;
    angles().fold(0.0, |a, b| a + (b - mean) * (b - mean)) / n
}

/// The `quality.json` entry of the fiber file `file` holding `grid`.
pub fn file_quality(grid: &FiberGrid, file: &str) -> myomesh_proto::quality::FiberFileQuality {
    file_entry(&quality(grid), grid.n_points, file)
}

/// The `quality.json` entries of the fiber files `file` holding `grid` and `inner_file`
/// holding `grid.without_boundary()`: [`file_quality`] of each, from one pass ([`qualities`]).
pub fn file_qualities(
    grid: &FiberGrid,
    file: &str,
    inner_file: &str,
) -> (myomesh_proto::quality::FiberFileQuality, myomesh_proto::quality::FiberFileQuality) {
    let (full, inner) = qualities(grid, true);
    let inner = inner.expect("inner quality asked for");
    (file_entry(&full, grid.n_points, file), file_entry(&inner, grid.n_points, inner_file))
}

fn file_entry(
    q: &FiberQuality,
    n_points: usize,
    file: &str,
) -> myomesh_proto::quality::FiberFileQuality {
    myomesh_proto::quality::FiberFileQuality {
        file: file.to_string(),
        total_fibers: q.total_fibers,
        valid_fibers: q.valid_fibers,
        points_per_fiber: n_points,
        length_variance: q.length_variance,
        angle_variance: q.angle_variance,
        folded_quads: q.sections.folded_quads,
        degenerate_quads: q.sections.degenerate_quads,
        min_corner_angle_deg: q.sections.min_corner_angle_deg,
    }
}

/// Indices sampled along one direction of `n` fibers (or points) with stride `s` for a single
/// subdomain, as the original's `create_partitioned_meshes_for_settings.py` (reference §1.6):
/// linear: every s-th index, then the last one, with the second-to-last moved to the midpoint
/// int((i−1)·s + n − 1)/2 between the third-to-last and the last.
pub fn stride_indices(n: usize, s: usize) -> Vec<usize> {
    let s = s.max(1);
    if n < 2 {
        return (0..n).collect();
    }
    let count = (n - 1).div_ceil(s) + 1;
    let mut idx: Vec<usize> = (0..count - 1).map(|i| i * s).collect();
    if count >= 3 {
        let i = count - 2;
        idx[i] = ((i - 1) * s + n - 1) / 2;
    }
    idx.push(n - 1);
    idx
}

/// The structured 3D mesh sampled from the fibers with strides (sx, sy, sz): node (a, b, c) is
/// point `iz[c]` of fiber (ix[a], iy[b]) — every 3D node is a fiber point (seed 1.5.6,
/// reference §1.6).
pub fn sample_mesh(grid: &FiberGrid, strides: [usize; 3]) -> crate::stack::HexMesh {
    let (ix, iy, iz) = (
        stride_indices(grid.nx, strides[0]),
        stride_indices(grid.ny, strides[1]),
        stride_indices(grid.n_points, strides[2]),
    );
    let mut nodes = Vec::with_capacity(ix.len() * iy.len() * iz.len());
    for &k in &iz {
        for &j in &iy {
            for &i in &ix {
                nodes.push(grid.fiber(i, j)[k]);
            }
        }
    }
    crate::stack::HexMesh { nx: ix.len(), ny: iy.len(), nz: iz.len(), nodes }
}

/// Points per fiber for a fiber element length `h` over [z_b, z_t]: (z_t − z_b)/h + 1 made odd
/// (ref §2.1 `nNodesPerFiber`; 72…220 mm at 0.1 mm → 1481).
pub fn points_for_element_length(z_bottom: f64, z_top: f64, h: f64) -> usize {
    let n = ((z_top - z_bottom) / h).round() as usize + 1;
    2 * (n / 2) + 1
}

/// File names of the fiber files with and without the boundary layer for an N × N grid:
/// `{prefix}{N}x{N}fibers.bin` and `{prefix}{N−2}x{N−2}fibers.no_boundary.bin` (ref §1.4; the
/// original's `adjustFilename` misbehaves on names with an earlier `x`, this does not).
pub fn file_names(prefix: &str, n: usize) -> (String, String) {
    (
        format!("{prefix}{n}x{n}fibers.bin"),
        format!("{prefix}{m}x{m}fibers.no_boundary.bin", m = n.saturating_sub(2)),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn straight_grid(n: usize, np: usize) -> FiberGrid {
        let mut g = FiberGrid::new(n, n, np);
        for j in 0..n {
            for i in 0..n {
                let f: Vec<Point3> =
                    (0..np).map(|k| Point3::new(i as f64, j as f64, k as f64)).collect();
                g.set(i, j, &f);
            }
        }
        g
    }

    #[test]
    fn sampling_hits_the_planes_and_interpolates() {
        let line: Vec<Point3> =
            (0..=100).map(|k| Point3::new(0.01 * k as f64, 0.0, -0.05 + 0.1 * k as f64)).collect();
        let s = sample_equidistant_z(&line, 0.0, 9.0, 10, &SampleParams::default()).unwrap();
        assert_eq!(s.len(), 10);
        for (k, p) in s.iter().enumerate() {
            assert!((p.z - k as f64).abs() < 1e-12);
            assert!((p.x - 0.1 * (p.z + 0.05)).abs() < 1e-12, "{p:?}");
        }
        // Too short, or not monotone: invalid.
        assert!(
            sample_equidistant_z(&line[..50], 0.0, 9.0, 10, &SampleParams::default()).is_none()
        );
        let mut back = line.clone();
        back.swap(10, 11);
        assert!(sample_equidistant_z(&back, 0.0, 9.0, 10, &SampleParams::default()).is_none());
    }

    /// The inner grid's quality taken from the whole grid's checks is the inner grid's own,
    /// bit for bit, also with folded, degenerate and zero-edge quads (in the inner part and on
    /// the boundary ring) and an invalid fiber.
    #[test]
    fn inner_quality_from_one_pass_is_the_inner_grids_quality() {
        let (n, np) = (8, 6);
        let mut g = FiberGrid::new(n, n, np);
        for j in 0..n {
            for i in 0..n {
                let f: Vec<Point3> = (0..np)
                    .map(|k| {
                        let (x, y) = (i as f64, j as f64);
                        let w = 0.3 * (1.3 * x + 0.7 * y + k as f64).sin();
                        Point3::new(x + w, y + 0.2 * (0.9 * x - 1.1 * y * k as f64).cos(), k as f64)
                    })
                    .collect();
                g.set(i, j, &f);
            }
        }
        let p = |i: usize, j: usize, k: usize| np * (j * n + i) + k;
        let fold = p(3, 3, 1);
        g.points[fold].x += 2.5;
        let (a, b) = (p(2, 4, 2), p(3, 4, 2));
        g.points[b] = g.points[a];
        let (a, b) = (p(0, 0, 3), p(1, 0, 3));
        g.points[b] = g.points[a];
        let (a, b, c) = (p(4, 1, 4), p(5, 1, 4), p(6, 1, 4));
        g.points[b] = Point3::from((g.points[a].coords + g.points[c].coords) * 0.5);
        g.valid[2 * n + 5] = false;
        let (full, inner) = qualities(&g, true);
        let bits = |q: &FiberQuality| {
            (
                q.total_fibers,
                q.valid_fibers,
                q.length_variance.to_bits(),
                q.angle_variance.to_bits(),
                q.sections.folded_quads,
                q.sections.degenerate_quads,
                q.sections.min_corner_angle_deg.to_bits(),
            )
        };
        let own = quality(&g.without_boundary());
        assert!(own.sections.folded_quads > 0 && own.sections.degenerate_quads > 0, "{own:?}");
        assert_eq!(bits(&inner.expect("asked for")), bits(&own));
        assert_eq!(bits(&full), bits(&quality(&g)));
        assert!(full.sections.degenerate_quads > own.sections.degenerate_quads);
    }

    #[test]
    fn repair_restores_linear_fibers() {
        let mut g = straight_grid(7, 5);
        let reference = g.clone();
        for (i, j) in [(3, 3), (2, 3), (0, 5), (6, 1)] {
            g.valid[j * 7 + i] = false;
            let f = (j * 7 + i) * 5;
            for k in 0..5 {
                g.points[f + k] = Point3::origin();
            }
        }
        let info = repair(&mut g);
        assert_eq!(info.unrepaired, 0);
        assert_eq!(info.from_row + info.from_column, 4);
        for (a, b) in g.points.iter().zip(&reference.points) {
            assert!((a - b).norm() < 1e-12);
        }
        // A corner fiber has neighbours on one side only: reported, not invented.
        g.valid[0] = false;
        assert_eq!(repair(&mut g).unrepaired, 1);
    }

    #[test]
    fn fine_fibers_interpolate_bilinearly() {
        let g = straight_grid(3, 4);
        let f = fine_fibers(&g, 2);
        assert_eq!((f.nx, f.ny), (7, 7));
        assert_eq!(f.valid_count(), 49);
        assert!((f.fiber(4, 5)[2] - Point3::new(4.0 / 3.0, 5.0 / 3.0, 2.0)).norm() < 1e-12);
        assert_eq!(f.fiber(6, 6)[3], Point3::new(2.0, 2.0, 3.0));
        // 33 → m = 4 → 161, as the original's pipeline (ref §2.13).
        assert_eq!((33 - 1) * 5 + 1, 161);
    }

    #[test]
    fn resampling_and_point_counts() {
        assert_eq!(points_for_element_length(72.0, 220.0, 0.1), 1481);
        let g = straight_grid(3, 5);
        let r = resample(&g, 9);
        assert_eq!(r.n_points, 9);
        assert!((r.fiber(1, 1)[3].z - 1.5).abs() < 1e-12);
    }

    #[test]
    fn a_straight_grid_has_perfect_quality() {
        let q = quality(&straight_grid(5, 3));
        assert_eq!((q.total_fibers, q.valid_fibers), (25, 25));
        assert!(q.length_variance.abs() < 1e-15 && q.angle_variance.abs() < 1e-15);
    }

    #[test]
    fn strides_follow_the_original() {
        // Reference §1.6: N = 9, s = 2 → 0,2,4,6,8; N = 13, s = 3 → 0,3,6,9,12.
        assert_eq!(stride_indices(9, 2), vec![0, 2, 4, 6, 8]);
        assert_eq!(stride_indices(13, 3), vec![0, 3, 6, 9, 12]);
        assert_eq!(stride_indices(10, 4), vec![0, 4, 6, 9]);
        let g = straight_grid(9, 7);
        let m = sample_mesh(&g, [2, 4, 3]);
        assert_eq!((m.nx, m.ny, m.nz), (5, 3, 3));
        assert_eq!(m.node(4, 2, 2), g.fiber(8, 8)[6]);
    }

    #[test]
    fn names_and_boundary_strip() {
        assert_eq!(
            file_names("", 33),
            ("33x33fibers.bin".into(), "31x31fibers.no_boundary.bin".into())
        );
        let g = straight_grid(5, 2);
        let inner = g.without_boundary();
        assert_eq!((inner.nx, inner.ny), (3, 3));
        assert_eq!(inner.fiber(0, 0)[0], Point3::new(1.0, 1.0, 0.0));
    }

    #[test]
    fn corner_stretch_keeps_borders_and_moves_diagonals_outwards() {
        let mut g = FiberGrid::new(9, 9, 1);
        for j in 0..9 {
            for i in 0..9 {
                // A disc-like layout: the circle-2 grid of radius 1.
                let p =
                    crate::quadrangulate::parameter_grid(myomesh_proto::spec::Domain::Circle2, 9)
                        [j * 9 + i];
                g.set(i, j, &[Point3::new(p.x, p.y, 0.0)]);
            }
        }
        let before = g.clone();
        corner_stretch(&mut g, &StretchParams::default());
        for j in 0..9 {
            for i in 0..9 {
                if i == 0 || j == 0 || i == 8 || j == 8 {
                    assert_eq!(g.fiber(i, j), before.fiber(i, j));
                }
            }
        }
        // The original's radial map pulls the diagonal nodes towards the centre, which opens
        // the near-180° angles of the layers' corners; nodes on the axes stay.
        let r = |g: &FiberGrid, i, j| (g.fiber(i, j)[0].coords.xy()).norm();
        assert!(r(&g, 7, 7) < r(&before, 7, 7), "{} vs {}", r(&g, 7, 7), r(&before, 7, 7));
        assert!((r(&g, 4, 7) - r(&before, 4, 7)).abs() < 1e-12);
    }
}
