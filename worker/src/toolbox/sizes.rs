//! `sizes`: the seed's Table 1.2 — fibers per direction and file sizes of the parallel
//! algorithm's results for recursion level ℓ, fine fibers m and elements per subdomain
//! (reference §1.5, the original's `compute_sizes.py`):
//! N_with = 2^ℓ·((2·nBPX − 2)(m + 1)) + 1, N_without = N_with − 2, 8^ℓ ranks, file size
//! 72 + N²·points·24 (the script hard-codes 1481 points; here a parameter).

use myomesh_proto::estimate::fiber_file_bytes;
use myomesh_proto::spec::{FiberAlgorithm, FiberSpec};
use myomesh_proto::toolbox::SizesRow;

/// One row of the table.
pub fn row(level: usize, fine: usize, elements: usize, points: usize) -> SizesRow {
    let spec = FiberSpec {
        algorithm: FiberAlgorithm::Parallel,
        level,
        fine,
        elements_x: elements,
        ..FiberSpec::default()
    };
    let with = spec.fibers_with_boundary();
    let without = with.saturating_sub(2);
    SizesRow {
        level,
        fine,
        elements_per_subdomain: spec.border_points_x() - 1,
        ranks: spec.ranks_needed(),
        fibers_with_boundary: with,
        fibers_without_boundary: without,
        points_per_fiber: points,
        bytes_with_boundary: fiber_file_bytes(with, points),
        bytes_without_boundary: fiber_file_bytes(without, points),
    }
}

/// All rows for the given levels × fine counts × element counts, in that nesting order.
pub fn table(
    levels: &[usize],
    fines: &[usize],
    elements: &[usize],
    points: usize,
) -> Vec<SizesRow> {
    let mut rows = Vec::new();
    for &l in levels {
        for &m in fines {
            for &e in elements {
                rows.push(row(l, m, e, points));
            }
        }
    }
    rows
}

/// A byte count as the seed writes them (MiB / GiB with one decimal).
pub fn human(bytes: u64) -> String {
    let b = bytes as f64;
    if b >= 1024f64.powi(3) {
        format!("{:.1} GiB", b / 1024f64.powi(3))
    } else if b >= 1024f64.powi(2) {
        format!("{:.1} MiB", b / 1024f64.powi(2))
    } else {
        format!("{:.1} KiB", b / 1024.0)
    }
}

/// The rows as a CSV (header line first).
pub fn csv(rows: &[SizesRow]) -> String {
    let mut s = String::from(
        "level,fine,elements_per_subdomain,ranks,fibers_with_boundary,fibers_without_boundary,points_per_fiber,bytes_with_boundary,bytes_without_boundary\n",
    );
    for r in rows {
        s += &format!(
            "{},{},{},{},{},{},{},{},{}\n",
            r.level,
            r.fine,
            r.elements_per_subdomain,
            r.ranks,
            r.fibers_with_boundary,
            r.fibers_without_boundary,
            r.points_per_fiber,
            r.bytes_with_boundary,
            r.bytes_without_boundary
        );
    }
    s
}

/// The rows as a text table.
pub fn text(rows: &[SizesRow]) -> String {
    let mut s = format!(
        "{:>3} {:>3} {:>5} {:>7} {:>14} {:>14} {:>7} {:>11} {:>11}\n",
        "ℓ", "m", "n_el", "ranks", "fibers", "no boundary", "points", "size", "size nb"
    );
    for r in rows {
        s += &format!(
            "{:>3} {:>3} {:>5} {:>7} {:>14} {:>14} {:>7} {:>11} {:>11}\n",
            r.level,
            r.fine,
            r.elements_per_subdomain,
            r.ranks,
            format!("{0}×{0}", r.fibers_with_boundary),
            format!("{0}×{0}", r.fibers_without_boundary),
            r.points_per_fiber,
            human(r.bytes_with_boundary),
            human(r.bytes_without_boundary)
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_originals_pipeline_table_and_sizes() {
        // Reference §1.5: (m, ℓ, n) = (0,0,4)→9/7, (0,0,6)→13/11, (0,1,6)→25/23, (0,2,4)→33/31,
        // (2,1,4)→49/47, (2,1,6)→73/71.
        for (m, l, n, want) in [
            (0, 0, 4, 9),
            (0, 0, 6, 13),
            (0, 1, 6, 25),
            (0, 2, 4, 33),
            (2, 1, 4, 49),
            (2, 1, 6, 73),
        ] {
            let r = row(l, m, n, 1481);
            assert_eq!((r.fibers_with_boundary, r.fibers_without_boundary), (want, want - 2));
        }
        // Reference §8: 9×9 with 1481 points is 2 879 136 bytes.
        assert_eq!(row(0, 0, 4, 1481).bytes_with_boundary, 2_879_136);
        assert_eq!(row(2, 0, 4, 1481).ranks, 64);
        assert_eq!(human(fiber_file_bytes(513, 1481)), "8.7 GiB");
    }
}
