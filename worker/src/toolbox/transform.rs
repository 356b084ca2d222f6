//! Rewrites of a fiber file, streamed (reference §1.7, §2.12): `translate`, `scale`,
//! `reverse-x`, `reverse-y`, `swap-xy` and `resample`.
//!
//! * translate: p + t for every point; scale: s·p (the C++ `scale` program). Invalid fibers
//!   stay all-zero (the original's scripts moved the zeros too, making them look valid).
//! * reverse-x: new(i, j) = old(nx−1−i, j); reverse-y: new(i, j) = old(i, ny−1−j); swap-xy:
//!   new(i, j) = old(j, i) (transpose; nx and ny swap). These mirror the grid, so its
//!   orientation in the plane flips — as in the original's scripts.
//! * resample: every fiber at `n` points equidistant in z over [z_b, z_t] (default: the
//!   first valid fiber's ends), by linear interpolation at the fibers' actual z (the C++
//!   `resampleFibersInFile` interpolates by index, assuming equidistant input, and does not
//!   check the range). A range outside the file's fibers is refused; a fiber that does not
//!   rise monotonically through the whole range is written invalid and counted.
//!
//! Memory: one row of fibers (reverse-x) or one fiber (the others).

use super::{RandomReader, ToolError, derived_header, is_invalid};
use crate::fibers::{SampleParams, sample_equidistant_z};
use crate::geom::Point3;
use myomesh_proto::fibers::{FiberReader, FiberWriter};
use std::path::Path;

/// A rewrite of the fibers' positions or order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Transform {
    Translate([f64; 3]),
    Scale(f64),
    ReverseX,
    ReverseY,
    SwapXy,
}

/// What a rewrite wrote.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Written {
    pub nx: usize,
    pub ny: usize,
    pub n_points: usize,
    /// Invalid fibers in the output.
    pub invalid: usize,
}

/// Applies `t` to `input`, writing `output` atomically.
pub fn transform(
    input: &Path,
    t: Transform,
    output: &Path,
    timestamp: i32,
) -> Result<Written, ToolError> {
    let mut random = RandomReader::open(input)?;
    let l = random.layout();
    let (nx, ny, np) = (l.nx, l.ny, l.n_points);
    let (onx, ony) = if t == Transform::SwapXy { (ny, nx) } else { (nx, ny) };
    let header = derived_header(random.header(), onx, ony, np, timestamp);
    let mut w = FiberWriter::create(output, header)?;
    let mut invalid = 0;
    let mut put = |w: &mut FiberWriter, f: &[[f64; 3]]| -> Result<(), ToolError> {
        if is_invalid(f) {
            invalid += 1;
            w.write_invalid_fiber()?;
        } else {
            w.write_fiber(f)?;
        }
        Ok(())
    };
    let mut buf = Vec::new();
    match t {
        Transform::Translate(_) | Transform::Scale(_) => {
            let mut reader = FiberReader::open(input)?;
            while reader.read_fiber_into(&mut buf)?.is_some() {
                if !is_invalid(&buf) {
                    for p in &mut buf {
                        *p = match t {
                            Transform::Translate(v) => [p[0] + v[0], p[1] + v[1], p[2] + v[2]],
                            Transform::Scale(s) => [p[0] * s, p[1] * s, p[2] * s],
                            _ => unreachable!("only the point maps reach here"),
                        };
                    }
                }
                put(&mut w, &buf)?;
            }
        }
        Transform::ReverseX => {
            for j in 0..ny {
                random.read_row(j, &mut buf)?;
                for i in (0..nx).rev() {
                    put(&mut w, &buf[i * np..(i + 1) * np])?;
                }
            }
        }
        Transform::ReverseY => {
            for j in (0..ny).rev() {
                random.read_row(j, &mut buf)?;
                for i in 0..nx {
                    put(&mut w, &buf[i * np..(i + 1) * np])?;
                }
            }
        }
        Transform::SwapXy => {
            for j in 0..ony {
                for i in 0..onx {
                    random.read_fiber(j, i, &mut buf)?;
                    put(&mut w, &buf)?;
                }
            }
        }
    }
    w.finish()?;
    Ok(Written { nx: onx, ny: ony, n_points: np, invalid })
}

/// Resamples every fiber of `input` to `n` points equidistant in z over `z_range` (default:
/// the first valid fiber's first and last z), see the module docs.
pub fn resample(
    input: &Path,
    n: usize,
    z_range: Option<[f64; 2]>,
    output: &Path,
    timestamp: i32,
) -> Result<Written, ToolError> {
    if n < 2 {
        return Err(ToolError::Input(format!("resample needs at least 2 points, got {n}")));
    }
    let mut reader = FiberReader::open(input)?;
    let l = reader.layout();
    let mut first = None;
    let mut buf = Vec::new();
    while reader.read_fiber_into(&mut buf)?.is_some() {
        if !is_invalid(&buf) {
            first = Some((buf[0][2], buf[buf.len() - 1][2]));
            break;
        }
    }
    let Some((zb, zt)) = first else {
        return Err(ToolError::Input(format!("{} has no valid fiber", input.display())));
    };
    let [b, t] = z_range.unwrap_or([zb, zt]);
    let eps = 1e-9 * (zt - zb).abs().max(1.0);
    if b.is_nan() || t.is_nan() || b >= t || b < zb.min(zt) - eps || t > zb.max(zt) + eps {
        return Err(ToolError::Input(format!(
            "z range {b}..{t} is not inside the fibers' {zb}..{zt} (resampling does not \
             extrapolate)"
        )));
    }
    let header = derived_header(reader.header(), l.nx, l.ny, n, timestamp);
    let mut w = FiberWriter::create(output, header)?;
    let mut reader = FiberReader::open(input)?;
    let params = SampleParams { end_tolerance: eps };
    let mut invalid = 0;
    while reader.read_fiber_into(&mut buf)?.is_some() {
        let line: Vec<Point3> = buf.iter().map(|p| Point3::new(p[0], p[1], p[2])).collect();
        let sampled =
            (!is_invalid(&buf)).then(|| sample_equidistant_z(&line, b, t, n, &params)).flatten();
        match sampled {
            Some(points) => {
                let points: Vec<[f64; 3]> = points.iter().map(|p| [p.x, p.y, p.z]).collect();
                w.write_fiber(&points)?;
            }
            None => {
                invalid += 1;
                w.write_invalid_fiber()?;
            }
        }
    }
    w.finish()?;
    Ok(Written { nx: l.nx, ny: l.ny, n_points: n, invalid })
}

#[cfg(test)]
mod tests {
    use super::super::test_files::{TempDir, write};
    use super::*;
    use myomesh_proto::fibers::FiberFile;

    fn f(i: usize, j: usize, k: usize) -> [f64; 3] {
        [i as f64 + 1.0, 10.0 * j as f64 + 1.0, 2.0 * k as f64]
    }

    #[test]
    fn reversals_and_swap_move_fibers_as_the_scripts() {
        let dir = TempDir::new("transform");
        let src = write(&dir.path("a.bin"), 3, 2, 4, f);
        let run = |t, name: &str| {
            transform(&dir.path("a.bin"), t, &dir.path(name), 5).unwrap();
            FiberFile::read(&dir.path(name)).unwrap()
        };
        let rx = run(Transform::ReverseX, "rx.bin");
        assert_eq!(rx.fiber(0, 1), src.fiber(2, 1));
        let ry = run(Transform::ReverseY, "ry.bin");
        assert_eq!(ry.fiber(2, 0), src.fiber(2, 1));
        let sw = run(Transform::SwapXy, "sw.bin");
        assert_eq!((sw.nx(), sw.ny()), (2, 3));
        assert_eq!(sw.fiber(1, 2), src.fiber(2, 1));
        let tr = run(Transform::Translate([1.0, 2.0, 3.0]), "t.bin");
        assert_eq!(tr.point(1, 1, 1), [3.0, 13.0, 5.0]);
        let sc = run(Transform::Scale(0.5), "s.bin");
        assert_eq!(sc.point(1, 1, 1), [1.0, 5.5, 1.0]);
    }

    #[test]
    fn invalid_fibers_stay_invalid_and_resampling_interpolates() {
        let dir = TempDir::new("resample");
        write(&dir.path("a.bin"), 2, 2, 5, |i, j, k| {
            if (i, j) == (1, 1) { [0.0; 3] } else { [k as f64, 0.0, 2.0 * k as f64] }
        });
        let w =
            transform(&dir.path("a.bin"), Transform::Translate([1.0; 3]), &dir.path("t.bin"), 1)
                .unwrap();
        assert_eq!(w.invalid, 1);
        assert!(is_invalid(FiberFile::read(&dir.path("t.bin")).unwrap().fiber(1, 1)));
        let r = resample(&dir.path("a.bin"), 3, Some([1.0, 7.0]), &dir.path("r.bin"), 1).unwrap();
        assert_eq!((r.n_points, r.invalid), (3, 1));
        let file = FiberFile::read(&dir.path("r.bin")).unwrap();
        assert_eq!(file.fiber(0, 0), &[[0.5, 0.0, 1.0], [2.0, 0.0, 4.0], [3.5, 0.0, 7.0]]);
        assert!(resample(&dir.path("a.bin"), 3, Some([-1.0, 7.0]), &dir.path("x.bin"), 1).is_err());
    }
}
