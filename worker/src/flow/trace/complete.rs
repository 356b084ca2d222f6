//! The seed's repair rule [1.4.7]: a streamline that leaves the side of the muscle shortly
//! before an end plane (discretization error near the surface) is completed from up to four
//! neighbouring parallel streamlines of the seed grid.

use super::{Streamline, Termination, TraceError};
use crate::geom::{Point3, Vector3};

/// Tunables of [`complete_from_neighbours`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CompletionParams {
    /// A branch is completed only if the missing z range |z_end − z_leave| is at most this
    /// fraction of the neighbour's z extent. Default 0.05: the seed says only "shortly
    /// before reaching the end"; 5 % is the original's tolerance for extrapolating a
    /// streamline to its end plane when sampling it (reference §2.6).
    pub max_missing_fraction: f64,
}

impl Default for CompletionParams {
    fn default() -> Self {
        CompletionParams { max_missing_fraction: 0.05 }
    }
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum End {
    Down,
    Up,
}

/// Completes branches that ended with [`Termination::LeftDomain`] near an end plane, for
/// streamlines on an nx × ny seed grid (`lines[j·nx + i]`); returns how many branches were
/// completed (their termination becomes [`Termination::Completed`]).
///
/// For a branch leaving at q (its last point), each grid neighbour (i±1, j), (i, j±1) whose
/// same branch reached the end gives a continuation: its remaining part beyond the height
/// z_q, translated by the offset o = q − n(z_q) (n(z) = the neighbour's point at height z,
/// linear on its polyline). The continuations are averaged at the heights of the first
/// neighbour's remaining points: x(z) = q-side average of n_m(z) + o_m; the last height is
/// the end plane. Neighbours are judged by their terminations before this call, so the
/// result does not depend on the order of the lines.
pub fn complete_from_neighbours(
    lines: &mut [Streamline],
    grid: (usize, usize),
    params: &CompletionParams,
) -> Result<usize, TraceError> {
    let (nx, ny) = grid;
    if nx.checked_mul(ny) != Some(lines.len()) {
        return Err(TraceError::GridMismatch { lines: lines.len(), nx, ny });
    }
    let before: Vec<(Termination, Termination)> = lines.iter().map(|l| (l.down, l.up)).collect();
    let term = |idx: usize, end| if end == End::Up { before[idx].1 } else { before[idx].0 };
    let mut completed = 0;
    for idx in 0..lines.len() {
        for end in [End::Down, End::Up] {
            if term(idx, end) != Termination::LeftDomain || lines[idx].points.is_empty() {
                continue;
            }
            let (i, j) = (idx % nx, idx / nx);
            let nbs: Vec<usize> = [(-1, 0), (1, 0), (0, -1), (0, 1)]
                .iter()
                .filter_map(|&(di, dj)| {
                    let (a, b) = (i as i64 + di, j as i64 + dj);
                    (a >= 0 && b >= 0 && (a as usize) < nx && (b as usize) < ny)
                        .then(|| b as usize * nx + a as usize)
                })
                .filter(|&n| term(n, end) == Termination::ReachedEnd)
                .collect();
            let Some(tail) = continuation(lines, idx, &nbs, end, params) else {
                continue;
            };
            let line = &mut lines[idx];
            match end {
                End::Up => {
                    line.points.extend(tail);
                    line.up = Termination::Completed;
                }
                End::Down => {
                    let mut pts: Vec<Point3> = tail.into_iter().rev().collect();
                    pts.extend_from_slice(&line.points);
                    line.points = pts;
                    line.down = Termination::Completed;
                }
            }
            completed += 1;
        }
    }
    Ok(completed)
}

/// The averaged, translated continuation of `lines[idx]` beyond its `end` point, ordered
/// from the leaving point towards the end plane; `None` if no neighbour qualifies.
fn continuation(
    lines: &[Streamline],
    idx: usize,
    nbs: &[usize],
    end: End,
    params: &CompletionParams,
) -> Option<Vec<Point3>> {
    // Polylines oriented towards the end in question.
    let toward = |l: &Streamline| -> Vec<Point3> {
        match end {
            End::Up => l.points.clone(),
            End::Down => l.points.iter().rev().copied().collect(),
        }
    };
    let own = toward(&lines[idx]);
    let q = *own.last()?;
    // Per neighbour: its polyline from height z_q to the end, translated by the offset.
    let mut parts: Vec<(Vec<Point3>, f64)> = Vec::new();
    for &n in nbs {
        let pts = toward(&lines[n]);
        let extent = (pts.last()?.z - pts.first()?.z).abs();
        if let Some((at, rest)) = tail_from(&pts, q.z) {
            let o: Vector3 = q - at;
            let mut part = vec![q];
            part.extend(rest.iter().map(|p| p + o));
            parts.push((part, extent));
        }
    }
    let (first, extent) = parts.first()?;
    let z_end = first.last()?.z;
    if (z_end - q.z).abs() > params.max_missing_fraction * extent {
        return None;
    }
    let out = first[1..]
        .iter()
        .map(|p| {
            let s: Vector3 = parts.iter().map(|(part, _)| point_at_z(part, p.z).coords).sum();
            let mut avg = Point3::from(s / parts.len() as f64);
            avg.z = p.z;
            avg
        })
        .collect();
    Some(out)
}

/// The crossing of height z nearest the end of `pts` (the last segment a → b with z
/// between a.z and b.z) and the points after it.
fn tail_from(pts: &[Point3], z: f64) -> Option<(Point3, &[Point3])> {
    (1..pts.len()).rev().find_map(|m| {
        let (a, b) = (pts[m - 1], pts[m]);
        let brackets = (a.z - z) * (b.z - z) <= 0.0 && a.z != b.z;
        brackets.then(|| (a + (b - a) * ((z - a.z) / (b.z - a.z)), &pts[m..]))
    })
}

/// The point of a polyline at height z: linear on the first segment bracketing z, else the
/// nearer end point.
fn point_at_z(pts: &[Point3], z: f64) -> Point3 {
    for w in pts.windows(2) {
        let (a, b) = (w[0], w[1]);
        if (a.z - z) * (b.z - z) <= 0.0 && a.z != b.z {
            return a + (b - a) * ((z - a.z) / (b.z - a.z));
        }
    }
    let (first, last) = (pts[0], pts[pts.len() - 1]);
    if (first.z - z).abs() < (last.z - z).abs() { first } else { last }
}
