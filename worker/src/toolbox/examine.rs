//! `examine`: what a fiber file holds and how good its cross-sections are, in one streaming
//! pass (the original's `examine_bin_fibers.py` and `mesh_evaluate_quality.py`, reference
//! §1.7 and §3.11b).
//!
//! * Header (text, variant, the ten ints), bounding box of the valid fibers, valid/invalid
//!   fibers ([`super::is_invalid`]).
//! * Quality at every z level (point index k), on the (x, y) of the points, over the quads
//!   whose four fibers are valid: the four corner angles arccos(â·b̂) of every quad (â, b̂ the
//!   normalised edges from the corner, as `../shared/checks/fiber_angles.py`; this is the
//!   same set as §3.11b's neighbour pairs at the nodes), pooled over all levels → angle
//!   variance [rad²]; §3.11b's length measure var(E)/mean(E)² per level, averaged.
//! * Folded quads: at each level the quads whose corners do not all turn the way most quads
//!   of that level turn (mixed or reversed turns, or a zero-length edge).
//! * Pictures of the bottom, centre and top cross-sections (k = 0, n/2, n−1) and of the level
//!   with the most folded quads (`most_folded`, a second pass) as SVG and PNG, folded quads
//!   filled red.
//!
//! Memory: three rows of fibers and the three pictured levels, whatever the file size.

use super::picture::{self, QuadPicture};
use super::{ToolError, is_invalid};
use myomesh_proto::fibers::FiberReader;
use myomesh_proto::toolbox::{ExamineReport, LevelReport};
use std::path::{Path, PathBuf};

/// Where [`examine`] writes pictures: `None` for none; else `dir/{stem}_{bottom,centre,top}`
/// `.svg` and `.png`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ExamineParams {
    pub pictures: Option<PathBuf>,
    /// Pixels of the PNG pictures' longer side.
    pub png_size: usize,
}

/// Examines `path` (see the module docs).
pub fn examine(path: &Path, params: &ExamineParams) -> Result<ExamineReport, ToolError> {
    let mut reader = FiberReader::open(path)?;
    let layout = reader.layout();
    let (nx, ny, np) = (layout.nx, layout.ny, layout.n_points);
    let header = *reader.header();
    let mut acc = Accumulator::new(nx, np);
    // rows[0] = row j − 1, rows[1] = row j, rows[2] = row j + 1.
    let mut rows: Vec<Row> = Vec::with_capacity(3);
    let mut fiber = Vec::with_capacity(np);
    for j in 0..=ny {
        if j < ny {
            let mut row = Row { points: Vec::with_capacity(nx * np), valid: vec![false; nx] };
            for i in 0..nx {
                reader.read_fiber_into(&mut fiber)?;
                row.valid[i] = !is_invalid(&fiber);
                row.points.extend_from_slice(&fiber);
            }
            acc.fibers(&row, j);
            rows.push(row);
        }
        // Row j − 1 is complete with its upper neighbour: its length edges and quads.
        if j >= 1 {
            let cur = rows.len() - if j < ny { 2 } else { 1 };
            let above = (j < ny).then(|| &rows[cur + 1]);
            acc.row(&rows[cur], above);
        }
        if rows.len() == 3 {
            rows.remove(0);
        }
    }
    let mut report = acc.report(nx, ny, np);
    report.file = path.display().to_string();
    report.bytes = layout.file_len();
    report.header_text = header.text_lossy();
    report.version2 = header.is_version2();
    report.header_ints = header.params.to_vec();
    // The level with the most folded quads is pictured too (a second pass over the file).
    let mut snapshots = acc.snapshots.clone();
    if let Some((k, folded)) = acc.most_folded()
        && !acc.picture_levels.contains(&k)
    {
        let mut reader = FiberReader::open(path)?;
        let (mut level, mut z) = (Vec::with_capacity(nx * ny), (0.0, 0usize));
        while reader.read_fiber_into(&mut fiber)?.is_some() {
            let ok = !is_invalid(&fiber);
            level.push(ok.then(|| [fiber[k][0], fiber[k][1]]));
            if ok {
                z = (z.0 + fiber[k][2], z.1 + 1);
            }
        }
        let z = z.0 / z.1.max(1) as f64;
        report.levels.push(LevelReport {
            name: "most_folded".into(),
            index: k,
            z,
            folded_quads: folded,
        });
        snapshots.push(level);
    }
    if let Some(dir) = &params.pictures {
        let stem = path.file_stem().map_or("fibers".into(), |s| s.to_string_lossy().into_owned());
        for (level, snapshot) in report.levels.iter().zip(&snapshots) {
            let pic = QuadPicture::new(nx, ny, snapshot.clone());
            let title = format!("{stem}: {} (k = {}, z = {:.4})", level.name, level.index, level.z);
            let svg = dir.join(format!("{stem}_{}.svg", level.name));
            let png = dir.join(format!("{stem}_{}.png", level.name));
            let written = myomesh_proto::atomic::write_file(&svg, pic.svg(&title).as_bytes())
                .map_err(|e| (svg.clone(), e))
                .and_then(|()| {
                    picture::write_png(&png, &pic.raster(params.png_size.max(64)))
                        .map_err(|e| (png.clone(), e))
                });
            match written {
                Ok(()) => {
                    report.pictures.push(svg.display().to_string());
                    report.pictures.push(png.display().to_string());
                }
                Err((p, e)) => report.warnings.push(format!("cannot write {}: {e}", p.display())),
            }
        }
    }
    Ok(report)
}

struct Row {
    points: Vec<[f64; 3]>,
    valid: Vec<bool>,
}

/// Sums over the streamed rows.
struct Accumulator {
    nx: usize,
    np: usize,
    valid: usize,
    lo: [f64; 3],
    hi: [f64; 3],
    /// Per level: Σ|e|, Σ|e|², count.
    len: Vec<(f64, f64, usize)>,
    /// Angles: Σ(a − π/2), Σ(a − π/2)², count, min, max.
    ang: (f64, f64, usize, f64, f64),
    /// Per level: quads turning +, −, mixed/degenerate.
    turns: Vec<[usize; 3]>,
    nonconvex: usize,
    /// The pictured levels' (x, y) per fiber, None if invalid.
    snapshots: Vec<Vec<Option<[f64; 2]>>>,
    picture_levels: [usize; 3],
    level_z: [(f64, usize); 3],
}

impl Accumulator {
    fn new(nx: usize, np: usize) -> Accumulator {
        let last = np.saturating_sub(1);
        Accumulator {
            nx,
            np,
            valid: 0,
            lo: [f64::INFINITY; 3],
            hi: [f64::NEG_INFINITY; 3],
            len: vec![(0.0, 0.0, 0); np],
            ang: (0.0, 0.0, 0, f64::INFINITY, f64::NEG_INFINITY),
            turns: vec![[0; 3]; np],
            nonconvex: 0,
            snapshots: vec![Vec::new(); 3],
            picture_levels: [0, np / 2, last],
            level_z: [(0.0, 0); 3],
        }
    }

    /// Validity, bounding box and pictured levels of a row's fibers.
    fn fibers(&mut self, row: &Row, _j: usize) {
        for i in 0..self.nx {
            let f = &row.points[i * self.np..(i + 1) * self.np];
            let ok = row.valid[i];
            if ok {
                self.valid += 1;
                for p in f {
                    for d in 0..3 {
                        self.lo[d] = self.lo[d].min(p[d]);
                        self.hi[d] = self.hi[d].max(p[d]);
                    }
                }
            }
            for (s, &k) in self.picture_levels.iter().enumerate() {
                let p = f.get(k).filter(|_| ok);
                self.snapshots[s].push(p.map(|p| [p[0], p[1]]));
                if let Some(p) = p {
                    self.level_z[s].0 += p[2];
                    self.level_z[s].1 += 1;
                }
            }
        }
    }

    /// Length edges of `row` and the quads between `row` and `above`, at every level.
    fn row(&mut self, row: &Row, above: Option<&Row>) {
        let (nx, np) = (self.nx, self.np);
        let at = |r: &Row, i: usize, k: usize| {
            let p = r.points[i * np + k];
            [p[0], p[1]]
        };
        for i in 0..nx {
            let right = (i + 1 < nx).then_some((row, i + 1));
            let next = right.or(above.map(|a| (a, i)));
            if let Some((r, ni)) = next.filter(|(r, ni)| row.valid[i] && r.valid[*ni]) {
                for k in 0..np {
                    let l = dist(at(row, i, k), at(r, ni, k));
                    let e = &mut self.len[k];
                    e.0 += l;
                    e.1 += l * l;
                    e.2 += 1;
                }
            }
        }
        let Some(above) = above else { return };
        for i in 0..nx.saturating_sub(1) {
            if !(row.valid[i] && row.valid[i + 1] && above.valid[i] && above.valid[i + 1]) {
                continue;
            }
            for k in 0..np {
                let q = [at(row, i, k), at(row, i + 1, k), at(above, i + 1, k), at(above, i, k)];
                self.quad(&q, k);
            }
        }
    }

    fn quad(&mut self, q: &[[f64; 2]; 4], k: usize) {
        let (mut pos, mut neg, mut degenerate) = (0, 0, false);
        for c in 0..4 {
            let (p, prev, next) = (q[c], q[(c + 3) % 4], q[(c + 1) % 4]);
            let a = [prev[0] - p[0], prev[1] - p[1]];
            let b = [next[0] - p[0], next[1] - p[1]];
            let (la, lb) = (a[0].hypot(a[1]), b[0].hypot(b[1]));
            if la == 0.0 || lb == 0.0 {
                degenerate = true;
                continue;
            }
            let cos = ((a[0] * b[0] + a[1] * b[1]) / (la * lb)).clamp(-1.0, 1.0);
            let angle = cos.acos();
            let s = angle - std::f64::consts::FRAC_PI_2;
            self.ang.0 += s;
            self.ang.1 += s * s;
            self.ang.2 += 1;
            self.ang.3 = self.ang.3.min(angle);
            self.ang.4 = self.ang.4.max(angle);
            let turn = a[0] * b[1] - a[1] * b[0];
            if turn > 0.0 {
                pos += 1;
            } else if turn < 0.0 {
                neg += 1;
            } else {
                degenerate = true;
            }
        }
        if pos > 0 && neg > 0 {
            self.nonconvex += 1;
        }
        let slot = if degenerate || (pos > 0 && neg > 0) {
            2
        } else if pos == 4 {
            0
        } else {
            1
        };
        self.turns[k][slot] += 1;
    }

    /// The level with the most folded quads and their number, if any quad is folded.
    fn most_folded(&self) -> Option<(usize, usize)> {
        let folded = |t: &[usize; 3]| t[2] + t[0].min(t[1]);
        let (k, n) =
            self.turns.iter().map(folded).enumerate().max_by_key(|&(k, n)| (n, usize::MAX - k))?;
        (n > 0).then_some((k, n))
    }

    fn report(&self, nx: usize, ny: usize, np: usize) -> ExamineReport {
        let folded = |t: &[usize; 3]| t[2] + t[0].min(t[1]);
        let (mut lvar, mut levels_with_edges) = (0.0, 0);
        for &(s, s2, n) in &self.len {
            if n > 0 && s > 0.0 {
                let mean = s / n as f64;
                lvar += (s2 / n as f64 - mean * mean).max(0.0) / (mean * mean);
                levels_with_edges += 1;
            }
        }
        let (s, s2, n, amin, amax) = self.ang;
        let nf = n.max(1) as f64;
        let names = ["bottom", "centre", "top"];
        let levels = (0..3)
            .filter(|_| np > 0)
            .map(|l| LevelReport {
                name: names[l].into(),
                index: self.picture_levels[l],
                z: self.level_z[l].0 / self.level_z[l].1.max(1) as f64,
                folded_quads: folded(&self.turns[self.picture_levels[l]]),
            })
            .collect();
        let valid = self.valid;
        let (lo, hi) = if valid > 0 { (self.lo, self.hi) } else { ([0.0; 3], [0.0; 3]) };
        ExamineReport {
            nx,
            ny,
            n_points: np,
            total_fibers: nx * ny,
            valid_fibers: valid,
            invalid_fibers: nx * ny - valid,
            bbox_min: lo,
            bbox_max: hi,
            length_variance: lvar / levels_with_edges.max(1) as f64,
            angle_variance: (s2 / nf - (s / nf).powi(2)).max(0.0),
            mean_angle_deg: (s / nf + std::f64::consts::FRAC_PI_2).to_degrees(),
            min_angle_deg: if n > 0 { amin.to_degrees() } else { 0.0 },
            max_angle_deg: if n > 0 { amax.to_degrees() } else { 0.0 },
            folded_quads: self.turns.iter().map(folded).sum(),
            nonconvex_quads: self.nonconvex,
            quads: self.turns.iter().map(|t| t.iter().sum::<usize>()).sum(),
            levels,
            ..ExamineReport::default()
        }
    }
}

fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    (b[0] - a[0]).hypot(b[1] - a[1])
}

#[cfg(test)]
mod tests {
    use super::super::test_files::{TempDir, write};
    use super::*;
    use crate::fibers::{FiberGrid, quality};
    use crate::geom::Point3;

    #[test]
    fn matches_the_in_memory_quality_and_finds_a_fold() {
        let dir = TempDir::new("examine");
        let f = |i: usize, j: usize, k: usize| {
            let (x, y) = (i as f64, j as f64);
            let mut p = [x + 0.2 * (y + k as f64).sin(), y + 0.1 * x * x, k as f64];
            if (i, j, k) == (2, 2, 0) {
                p[0] += 1.5; // folds the quads around (2, 2) at the bottom
            }
            p
        };
        let file = write(&dir.path("f.bin"), 5, 4, 3, f);
        let params = ExamineParams { pictures: Some(dir.0.clone()), png_size: 128 };
        let r = examine(&dir.path("f.bin"), &params).unwrap();
        let mut grid = FiberGrid::new(5, 4, 3);
        for ((i, j), fib) in file.fibers() {
            let pts: Vec<Point3> = fib.iter().map(|p| Point3::new(p[0], p[1], p[2])).collect();
            grid.set(i, j, &pts);
        }
        let q = quality(&grid);
        assert!((r.angle_variance - q.angle_variance).abs() < 1e-12, "{r:?} {q:?}");
        assert!((r.length_variance - q.length_variance).abs() < 1e-12);
        assert_eq!((r.valid_fibers, r.quads), (20, 4 * 3 * 3));
        assert!(r.levels[0].folded_quads >= 1 && r.levels[1].folded_quads == 0);
        assert_eq!(r.folded_quads, r.levels[0].folded_quads);
        assert_eq!(r.pictures.len(), 6, "the most folded level is the bottom one, pictured");
        assert!(r.pictures.iter().all(|p| std::fs::metadata(p).unwrap().len() > 100));
    }
}
