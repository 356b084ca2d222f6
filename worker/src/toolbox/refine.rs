//! `refine`: m fine fibers between every two neighbouring key fibers in x and y (reference
//! §2.13, the original's `interpolateFineFibersFromFile`; seed 1.5.6), streamed.
//!
//! N_new = (N − 1)(m + 1) + 1 per direction. Fine fiber (i, j) lies in the key cell
//! (ki, kj) = (⌊i/(m+1)⌋, ⌊j/(m+1)⌋) (the last cell for the last fiber) with
//! αx = (i − ki(m+1))/(m+1), αy = (j − kj(m+1))/(m+1), and point k is
//! p = (1−αx)(1−αy)p₀₀ + αx(1−αy)p₁₀ + (1−αx)αy p₀₁ + αx αy p₁₁
//! over the corners with non-zero weight (key fibers are copied exactly). If all those
//! corners share the point's z (fibers sampled at common levels), z is copied exactly.
//! A fine fiber is invalid if a corner with non-zero weight is invalid.
//!
//! Memory: two rows of key fibers and one fine fiber, whatever the size of the output
//! (33 × 33 × 1481 → 513 × 513: 2 × 1.2 MB). Key rows are read in order with the streaming
//! reader; fine fibers are written as they are produced.

use super::{ToolError, derived_header, is_invalid};
use myomesh_proto::fibers::{FiberReader, FiberWriter};
use std::path::Path;

/// What [`refine`] wrote.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RefineInfo {
    /// Fibers per direction of the output (x, y).
    pub nx: usize,
    pub ny: usize,
    pub n_points: usize,
    pub invalid: usize,
    pub bytes: u64,
}

/// Refines `input` by `m` fine fibers and writes `output` (atomically). The header: a
/// version-2 input gets a version-2 header, an original-variant one the refine program's
/// (text `opendihu fibers file`, new fiber count at 36, old nx at 44, m at 52, reference
/// §1.3).
pub fn refine(
    input: &Path,
    m: usize,
    output: &Path,
    timestamp: i32,
) -> Result<RefineInfo, ToolError> {
    let mut reader = FiberReader::open(input)?;
    let layout = reader.layout();
    let (knx, kny, np) = (layout.nx, layout.ny, layout.n_points);
    if knx < 2 || kny < 2 {
        return Err(ToolError::Input(format!(
            "refine needs at least 2 × 2 key fibers, {} has {knx} × {kny}",
            input.display()
        )));
    }
    let s = m + 1;
    let (nx, ny) = ((knx - 1) * s + 1, (kny - 1) * s + 1);
    if nx.checked_mul(ny).is_none_or(|n| n > i32::MAX as usize) {
        return Err(ToolError::Input(format!("{nx} × {ny} fibers do not fit a fiber file")));
    }
    let mut header = derived_header(reader.header(), nx, ny, np, timestamp);
    if !header.is_version2() {
        header.params[3] = knx as i32;
        header.params[5] = m as i32;
    }
    let mut writer = FiberWriter::create(output, header)?;
    // Key rows kj and kj + 1, each knx fibers of np points, with their validity.
    let mut rows = [KeyRow::new(knx, np), KeyRow::new(knx, np)];
    rows[0].read(&mut reader)?;
    rows[1].read(&mut reader)?;
    let mut loaded = 0; // rows[0] holds key row `loaded`
    let mut fine = vec![[0.0; 3]; np];
    let mut invalid = 0;
    for j in 0..ny {
        let kj = (j / s).min(kny - 2);
        while loaded < kj {
            rows.swap(0, 1);
            rows[1].read(&mut reader)?;
            loaded += 1;
        }
        let ay = (j - kj * s) as f64 / s as f64;
        for i in 0..nx {
            let ki = (i / s).min(knx - 2);
            let ax = (i - ki * s) as f64 / s as f64;
            if interpolate(&rows, ki, ax, ay, &mut fine) {
                writer.write_fiber(&fine)?;
            } else {
                writer.write_invalid_fiber()?;
                invalid += 1;
            }
        }
    }
    let bytes = writer.layout().file_len();
    writer.finish()?;
    Ok(RefineInfo { nx, ny, n_points: np, invalid, bytes })
}

/// One row of key fibers.
struct KeyRow {
    points: Vec<[f64; 3]>,
    valid: Vec<bool>,
    np: usize,
}

impl KeyRow {
    fn new(n: usize, np: usize) -> KeyRow {
        KeyRow { points: vec![[0.0; 3]; n * np], valid: vec![false; n], np }
    }

    fn read(&mut self, reader: &mut FiberReader) -> Result<(), ToolError> {
        let mut fiber = Vec::with_capacity(self.np);
        for i in 0..self.valid.len() {
            reader
                .read_fiber_into(&mut fiber)?
                .ok_or_else(|| ToolError::Input("the key file ended before its last row".into()))?;
            self.valid[i] = !is_invalid(&fiber);
            self.points[i * self.np..(i + 1) * self.np].copy_from_slice(&fiber);
        }
        Ok(())
    }

    fn fiber(&self, i: usize) -> &[[f64; 3]] {
        &self.points[i * self.np..(i + 1) * self.np]
    }
}

/// The fine fiber at (ax, ay) in key cell (ki, ·) into `out`; false if a corner with non-zero
/// weight is invalid.
fn interpolate(rows: &[KeyRow; 2], ki: usize, ax: f64, ay: f64, out: &mut [[f64; 3]]) -> bool {
    let w = [(1.0 - ax) * (1.0 - ay), ax * (1.0 - ay), (1.0 - ax) * ay, ax * ay];
    let corner = [(0, ki), (0, ki + 1), (1, ki), (1, ki + 1)];
    let used: Vec<(f64, &[[f64; 3]])> = (0..4)
        .filter(|&q| w[q] != 0.0)
        .map(|q| (w[q], rows[corner[q].0].fiber(corner[q].1)))
        .collect();
    if corner.iter().zip(w).any(|(&(r, i), wq)| wq != 0.0 && !rows[r].valid[i]) {
        return false;
    }
    for (k, slot) in out.iter_mut().enumerate() {
        let mut c = [0.0; 3];
        for &(wq, f) in &used {
            for d in 0..3 {
                c[d] += f[k][d] * wq;
            }
        }
        let z = used[0].1[k][2];
        if used.iter().all(|(_, f)| f[k][2] == z) {
            c[2] = z;
        }
        *slot = c;
    }
    true
}

#[cfg(test)]
mod tests {
    use super::super::test_files::{TempDir, write};
    use super::*;
    use crate::fibers::{FiberGrid, fine_fibers};
    use crate::geom::Point3;
    use myomesh_proto::fibers::FiberFile;

    fn wobbly(i: usize, j: usize, k: usize) -> [f64; 3] {
        let (x, y) = (i as f64, j as f64);
        [x + 0.1 * (y * 1.3 + k as f64).sin(), y + 0.05 * x * x, 0.5 * k as f64]
    }

    #[test]
    fn equals_the_in_memory_fine_fibers() {
        let dir = TempDir::new("refine-eq");
        let (nx, ny, np, m) = (4, 3, 6, 2);
        let key = write(&dir.path("key.bin"), nx, ny, np, wobbly);
        refine(&dir.path("key.bin"), m, &dir.path("fine.bin"), 7).unwrap();
        let fine = FiberFile::read(&dir.path("fine.bin")).unwrap();
        let mut grid = FiberGrid::new(nx, ny, np);
        for ((i, j), f) in key.fibers() {
            let pts: Vec<Point3> = f.iter().map(|p| Point3::new(p[0], p[1], p[2])).collect();
            grid.set(i, j, &pts);
        }
        let reference = fine_fibers(&grid, m);
        assert_eq!((fine.nx(), fine.ny()), (reference.nx, reference.ny));
        assert_eq!((fine.nx(), fine.ny()), (10, 7));
        for ((i, j), f) in fine.fibers() {
            for (p, q) in f.iter().zip(reference.fiber(i, j)) {
                assert_eq!(*p, [q.x, q.y, q.z], "fiber ({i}, {j})");
            }
        }
        // Key fibers are copied exactly.
        assert_eq!(fine.fiber(3, 3), key.fiber(1, 1));
    }

    #[test]
    fn original_header_and_invalid_neighbours() {
        let dir = TempDir::new("refine-hdr");
        let mut file = write(&dir.path("k.bin"), 3, 3, 4, |i, j, k| {
            if (i, j) == (2, 2) { [0.0; 3] } else { [i as f64 + 1.0, j as f64, k as f64] }
        });
        file.header = myomesh_proto::fibers::FiberHeader::parallel("run", 3, 4, 5, 6, 0, 1, 1, 9);
        file.write(&dir.path("k.bin")).unwrap();
        let info = refine(&dir.path("k.bin"), 1, &dir.path("f.bin"), 11).unwrap();
        assert_eq!((info.nx, info.ny), (5, 5));
        let fine = FiberFile::read(&dir.path("f.bin")).unwrap();
        assert!(!fine.header.is_version2());
        assert_eq!(fine.header.text_lossy(), "opendihu fibers file");
        assert_eq!(fine.header.params[1..10], [25, 4, 3, 6, 1, 1, 1, 25, 11]);
        // Fibers touching the invalid corner (4, 4) with non-zero weight are invalid: (3..=4)².
        assert_eq!(info.invalid, 4);
        assert!(is_invalid(fine.fiber(3, 3)) && !is_invalid(fine.fiber(2, 4)));
        assert_eq!(fine.point(1, 0, 2), [1.5, 0.0, 2.0]);
    }
}
