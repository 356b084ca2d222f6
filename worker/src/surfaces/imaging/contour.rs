//! Outer contours of the 8-connected regions of a mask by Moore-neighbour tracing
//! [seed 1.3.2: "the contours of all regions with marked pixels … lines with a width of one
//! pixel"]. Holes are ignored: only the outer boundary of every region is traced.
//!
//! Regions are found by a raster scan: the first pixel of a region in raster order (its
//! topmost, then leftmost pixel) starts the trace, entered from its west neighbour, which is
//! background. The trace walks the 8 neighbours of the current pixel clockwise on screen
//! (row down), starting just after the background pixel it came from, and moves to the first
//! region pixel. It stops when it is back at the start pixel and would make the same first
//! move again (Jacob's criterion), so pixels where the boundary touches itself (one-pixel
//! necks) are visited once per pass. The region is then flood-filled so it is not traced
//! twice.

use super::raster::Mask;

/// Moore neighbourhood, clockwise on screen (row grows downwards): N, NE, E, SE, S, SW, W, NW.
const OFFSETS: [(i64, i64); 8] =
    [(0, -1), (1, -1), (1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1)];
/// Index of W in [`OFFSETS`].
const WEST: usize = 6;

/// One traced outer boundary: the boundary pixels (col, row) in tracing order, without a
/// repeated closing pixel; a pixel where the boundary touches itself appears once per visit.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PixelContour {
    pub pixels: Vec<(usize, usize)>,
    /// Pixels of the region the contour encloses (holes included as region pixels only if
    /// they are set in the mask).
    pub region_pixels: usize,
}

/// The outer contours of all 8-connected regions of `mask`, in raster order of their first
/// pixel.
pub fn trace_outer_contours(mask: &Mask) -> Vec<PixelContour> {
    let (w, h) = (mask.width(), mask.height());
    let mut visited = vec![false; w * h];
    let mut out = Vec::new();
    for r in 0..h {
        for c in 0..w {
            if visited[r * w + c] || !mask.get(c as i64, r as i64) {
                continue;
            }
            let region_pixels = flood(mask, &mut visited, (c, r));
            let pixels = trace(mask, (c, r), region_pixels);
            out.push(PixelContour { pixels, region_pixels });
        }
    }
    out
}

/// Marks the 8-connected region of `start` as visited; returns its pixel count.
fn flood(mask: &Mask, visited: &mut [bool], start: (usize, usize)) -> usize {
    let w = mask.width();
    let mut stack = vec![start];
    visited[start.1 * w + start.0] = true;
    let mut count = 0;
    while let Some((c, r)) = stack.pop() {
        count += 1;
        for (dc, dr) in OFFSETS {
            let (qc, qr) = (c as i64 + dc, r as i64 + dr);
            if mask.get(qc, qr) && !visited[qr as usize * w + qc as usize] {
                visited[qr as usize * w + qc as usize] = true;
                stack.push((qc as usize, qr as usize));
            }
        }
    }
    count
}

/// Moore-neighbour tracing from the region's first pixel in raster order (see the module).
fn trace(mask: &Mask, start: (usize, usize), region_pixels: usize) -> Vec<(usize, usize)> {
    let start = (start.0 as i64, start.1 as i64);
    let mut out = vec![start];
    let Some((first, mut back)) = step(mask, start, WEST) else {
        return vec![(start.0 as usize, start.1 as usize)];
    };
    let mut p = first;
    out.push(first);
    // Each region pixel is entered at most once from each of its 4 sides per pass; the cap
    // only guards against a bug turning into an endless loop.
    let cap = 4 * region_pixels + 8;
    while out.len() <= cap {
        let Some((q, b)) = step(mask, p, back) else { break };
        if p == start && q == first {
            break;
        }
        out.push(q);
        p = q;
        back = b;
    }
    debug_assert!(out.len() <= cap, "Moore tracing did not close");
    if out.len() > 1 && out.last() == Some(&start) {
        out.pop();
    }
    out.into_iter().map(|(c, r)| (c as usize, r as usize)).collect()
}

/// From pixel `p`, entered with the background neighbour in direction `back`: the first
/// region pixel clockwise after `back`, and the direction from it to the background pixel
/// examined just before it.
fn step(mask: &Mask, p: (i64, i64), back: usize) -> Option<((i64, i64), usize)> {
    for k in 1..=8 {
        let d = (back + k) % 8;
        let q = (p.0 + OFFSETS[d].0, p.1 + OFFSETS[d].1);
        if mask.get(q.0, q.1) {
            let prev = OFFSETS[(back + k - 1) % 8];
            let rel = (p.0 + prev.0 - q.0, p.1 + prev.1 - q.1);
            let nb = OFFSETS.iter().position(|&o| o == rel).unwrap_or(WEST);
            return Some((q, nb));
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::imaging::raster::tests::mask_from;

    #[test]
    fn square_contour_is_its_ring_of_boundary_pixels() {
        let m = mask_from(&[".......", ".#####.", ".#####.", ".##.##.", ".#####.", "......."]);
        let cs = trace_outer_contours(&m);
        assert_eq!(cs.len(), 1);
        let p = &cs[0].pixels;
        // 5 × 4 block: perimeter pixels 2·5 + 2·2 = 14; the hole is ignored.
        assert_eq!(p.len(), 14, "{p:?}");
        assert_eq!(p[0], (1, 1));
        assert_eq!(p[1], (2, 1), "clockwise on screen: east first");
        for k in 0..p.len() {
            let (a, b) = (p[k], p[(k + 1) % p.len()]);
            assert!(a.0.abs_diff(b.0) <= 1 && a.1.abs_diff(b.1) <= 1, "8-connected chain");
        }
        assert_eq!(cs[0].region_pixels, 19);
    }

    #[test]
    fn regions_single_pixels_and_necks() {
        let m = mask_from(&["#....#", "......", "..##..", "..##..", "....##", "....##"]);
        let cs = trace_outer_contours(&m);
        // Pixels (0,0) and (5,0), and the two 2 × 2 blocks joined diagonally at a neck.
        assert_eq!(cs.len(), 3);
        assert_eq!(cs[0].pixels, vec![(0, 0)]);
        assert_eq!(cs[1].pixels, vec![(5, 0)]);
        // Each 2 × 2 block is 4 pixels; the neck pixels (3,3), (4,4) are passed twice.
        assert_eq!(cs[2].pixels.len(), 10, "{:?}", cs[2].pixels);
        assert_eq!(cs[2].region_pixels, 8);
    }

    #[test]
    fn line_is_traced_there_and_back() {
        let m = mask_from(&["....", "####", "...."]);
        let cs = trace_outer_contours(&m);
        assert_eq!(cs[0].pixels, vec![(0, 1), (1, 1), (2, 1), (3, 1), (2, 1), (1, 1)]);
    }

    /// Region pixels 4-adjacent to the background component that reaches outside the mask
    /// (4-connected background, the dual of 8-connected regions), by flood fill from a frame.
    fn outer_boundary_pixels(m: &Mask) -> Vec<(usize, usize)> {
        let (w, h) = (m.width() as i64, m.height() as i64);
        let idx = |c: i64, r: i64| ((r + 1) * (w + 2) + c + 1) as usize;
        let mut outside = vec![false; ((w + 2) * (h + 2)) as usize];
        let mut stack = vec![(-1i64, -1i64)];
        outside[idx(-1, -1)] = true;
        while let Some((c, r)) = stack.pop() {
            for (dc, dr) in [(1, 0), (-1, 0), (0, 1), (0, -1)] {
                let (qc, qr) = (c + dc, r + dr);
                if qc < -1 || qr < -1 || qc > w || qr > h || outside[idx(qc, qr)] || m.get(qc, qr) {
                    continue;
                }
                outside[idx(qc, qr)] = true;
                stack.push((qc, qr));
            }
        }
        let mut out = Vec::new();
        for r in 0..h {
            for c in 0..w {
                let touches = [(1, 0), (-1, 0), (0, 1), (0, -1)]
                    .iter()
                    .any(|&(dc, dr)| outside[idx(c + dc, r + dr)]);
                if m.get(c, r) && touches {
                    out.push((c as usize, r as usize));
                }
            }
        }
        out
    }

    #[test]
    fn random_masks_trace_closed_chains_through_every_outer_boundary_pixel() {
        let mut state = 0x1234_5678_9abc_def0u64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        for case in 0..300 {
            let (w, h) = (3 + (next() % 30) as usize, 3 + (next() % 30) as usize);
            let density = 30 + next() % 50;
            let mut m = Mask::new(w, h);
            for r in 0..h {
                for c in 0..w {
                    m.set(c, r, next() % 100 < density);
                }
            }
            let contours = trace_outer_contours(&m);
            let region_total: usize = contours.iter().map(|c| c.region_pixels).sum();
            assert_eq!(region_total, m.count(), "case {case}: regions partition the mask");
            let mut on_contour = vec![false; w * h];
            for c in &contours {
                let p = &c.pixels;
                assert!(p.len() < 4 * c.region_pixels + 8, "case {case}: trace did not close");
                for k in 0..p.len() {
                    let (a, b) = (p[k], p[(k + 1) % p.len()]);
                    assert!(m.get(a.0 as i64, a.1 as i64));
                    assert!(a.0.abs_diff(b.0) <= 1 && a.1.abs_diff(b.1) <= 1, "case {case}");
                    on_contour[a.1 * w + a.0] = true;
                }
            }
            for (c, r) in outer_boundary_pixels(&m) {
                assert!(on_contour[r * w + c], "case {case}: ({c}, {r}) missed");
            }
        }
    }
}
