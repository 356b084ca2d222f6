//! Small pictures of quad grids (fiber cross-sections, mesh slices) and histograms, as SVG
//! text and PNG rasters, for people who would rather look than read.
//!
//! A [`QuadPicture`] is an `nx × ny` grid of plane points (`None` = invalid fiber). Quads are
//! filled by a value in [−1, 1] (the scaled Jacobian: red ≤ 0 … yellow 0.5 … green 1) if
//! values are given; folded quads (corners turning against the grid's majority, see
//! [`QuadPicture::folded`]) are filled red either way. Grid lines are drawn dark grey.

use std::io;
use std::path::Path;

/// A grid of plane points to draw.
#[derive(Debug, Clone, PartialEq)]
pub struct QuadPicture {
    pub nx: usize,
    pub ny: usize,
    /// Point (i, j) at `j·nx + i`, `None` for an invalid fiber.
    pub points: Vec<Option<[f64; 2]>>,
    /// One value per quad ((nx−1)(ny−1), quad (i, j) at `j·(nx−1) + i`) to colour it by.
    pub values: Option<Vec<f64>>,
}

/// An RGB image.
#[derive(Debug, Clone, PartialEq)]
pub struct Raster {
    pub width: usize,
    pub height: usize,
    pub rgb: Vec<u8>,
}

const FOLDED: [u8; 3] = [230, 30, 30];
const LINE: [u8; 3] = [60, 60, 60];

impl QuadPicture {
    /// A picture without quad values.
    pub fn new(nx: usize, ny: usize, points: Vec<Option<[f64; 2]>>) -> QuadPicture {
        QuadPicture { nx, ny, points, values: None }
    }

    fn quad(&self, i: usize, j: usize) -> Option<[[f64; 2]; 4]> {
        let p = |a: usize, b: usize| self.points[b * self.nx + a];
        Some([p(i, j)?, p(i + 1, j)?, p(i + 1, j + 1)?, p(i, j + 1)?])
    }

    /// Per quad: whether its corners do not all turn the way most quads turn (or an edge has
    /// zero length). Quads with an invalid corner are not folded.
    pub fn folded(&self) -> Vec<bool> {
        let (qx, qy) = (self.nx.saturating_sub(1), self.ny.saturating_sub(1));
        let mut sign = vec![0i8; qx * qy]; // +1, −1, or 2 = mixed/degenerate, 0 = none
        for j in 0..qy {
            for i in 0..qx {
                if let Some(q) = self.quad(i, j) {
                    sign[j * qx + i] = turn_sign(&q);
                }
            }
        }
        let pos = sign.iter().filter(|&&s| s == 1).count();
        let neg = sign.iter().filter(|&&s| s == -1).count();
        let minority = if pos >= neg { -1 } else { 1 };
        sign.iter().map(|&s| s == 2 || s == minority).collect()
    }

    fn bounds(&self) -> ([f64; 2], [f64; 2]) {
        let mut lo = [f64::INFINITY; 2];
        let mut hi = [f64::NEG_INFINITY; 2];
        for p in self.points.iter().flatten() {
            for d in 0..2 {
                lo[d] = lo[d].min(p[d]);
                hi[d] = hi[d].max(p[d]);
            }
        }
        if lo[0] > hi[0] {
            return ([0.0; 2], [1.0; 2]);
        }
        (lo, hi)
    }

    /// Maps world (x, y) to picture (px, py) for a picture whose longer side is `size`,
    /// y up; returns the map's width and height too.
    fn frame(&self, size: f64) -> (impl Fn([f64; 2]) -> [f64; 2], f64, f64) {
        let (lo, hi) = self.bounds();
        let (w, h) = ((hi[0] - lo[0]).max(1e-300), (hi[1] - lo[1]).max(1e-300));
        let margin = 0.04 * size;
        let s = (size - 2.0 * margin) / w.max(h);
        let (pw, ph) = (w * s + 2.0 * margin, h * s + 2.0 * margin);
        (move |p: [f64; 2]| [margin + (p[0] - lo[0]) * s, ph - margin - (p[1] - lo[1]) * s], pw, ph)
    }

    /// The quad fills: colour per quad, `None` = not filled.
    fn fills(&self) -> Vec<Option<[u8; 3]>> {
        let folded = self.folded();
        folded
            .iter()
            .enumerate()
            .map(
                |(q, &f)| {
                    if f { Some(FOLDED) } else { self.values.as_ref().map(|v| colour(v[q])) }
                },
            )
            .collect()
    }

    /// The picture as SVG (about 600 px wide), with a title line.
    pub fn svg(&self, title: &str) -> String {
        let (map, w, h) = self.frame(600.0);
        let mut s = format!(
            "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{:.0}\" height=\"{:.0}\" \
             viewBox=\"0 -24 {w:.1} {:.1}\" font-family=\"sans-serif\" font-size=\"13\">\n\
             <rect x=\"0\" y=\"-24\" width=\"{w:.1}\" height=\"{:.1}\" fill=\"white\"/>\n\
             <text x=\"6\" y=\"-8\">{}</text>\n",
            w,
            h + 24.0,
            h + 24.0,
            h + 24.0,
            xml_escape(title)
        );
        let qx = self.nx.saturating_sub(1);
        for (q, fill) in self.fills().into_iter().enumerate() {
            let (Some(fill), Some(c)) = (fill, self.quad(q % qx.max(1), q / qx.max(1))) else {
                continue;
            };
            let pts: Vec<String> =
                c.iter().map(|&p| map(p)).map(|p| format!("{:.2},{:.2}", p[0], p[1])).collect();
            s += &format!(
                "<polygon points=\"{}\" fill=\"rgb({},{},{})\"/>\n",
                pts.join(" "),
                fill[0],
                fill[1],
                fill[2]
            );
        }
        for line in self.lines() {
            let pts: Vec<String> =
                line.iter().map(|&p| map(p)).map(|p| format!("{:.2},{:.2}", p[0], p[1])).collect();
            s += &format!(
                "<polyline points=\"{}\" fill=\"none\" stroke=\"rgb(60,60,60)\" stroke-width=\"0.6\"/>\n",
                pts.join(" ")
            );
        }
        // Folded quads may be slivers: a red ring around each makes them findable.
        for c in self.folded_centres() {
            let p = map(c);
            s += &format!(
                "<circle cx=\"{:.2}\" cy=\"{:.2}\" r=\"6\" fill=\"none\" stroke=\"rgb(230,30,30)\" stroke-width=\"1.5\"/>\n",
                p[0], p[1]
            );
        }
        s + "</svg>\n"
    }

    /// Centroids of the folded quads.
    fn folded_centres(&self) -> Vec<[f64; 2]> {
        let qx = self.nx.saturating_sub(1).max(1);
        self.folded()
            .iter()
            .enumerate()
            .filter(|&(_, &f)| f)
            .filter_map(|(q, _)| self.quad(q % qx, q / qx))
            .map(|c| {
                [
                    0.25 * (c[0][0] + c[1][0] + c[2][0] + c[3][0]),
                    0.25 * (c[0][1] + c[1][1] + c[2][1] + c[3][1]),
                ]
            })
            .collect()
    }

    /// Grid lines: rows and columns, split at invalid points.
    fn lines(&self) -> Vec<Vec<[f64; 2]>> {
        let mut out = Vec::new();
        let mut walk = |it: &mut dyn Iterator<Item = Option<[f64; 2]>>| {
            let mut cur = Vec::new();
            for p in it {
                match p {
                    Some(p) => cur.push(p),
                    None => {
                        if cur.len() > 1 {
                            out.push(std::mem::take(&mut cur));
                        }
                        cur.clear();
                    }
                }
            }
            if cur.len() > 1 {
                out.push(cur);
            }
        };
        for j in 0..self.ny {
            walk(&mut (0..self.nx).map(|i| self.points[j * self.nx + i]));
        }
        for i in 0..self.nx {
            walk(&mut (0..self.ny).map(|j| self.points[j * self.nx + i]));
        }
        out
    }

    /// The picture as an RGB raster whose longer side is `size` pixels.
    pub fn raster(&self, size: usize) -> Raster {
        let (map, w, h) = self.frame(size as f64);
        let (width, height) = (w.ceil() as usize, h.ceil() as usize);
        let mut r = Raster { width, height, rgb: vec![255; width * height * 3] };
        let qx = self.nx.saturating_sub(1);
        for (q, fill) in self.fills().into_iter().enumerate() {
            if let (Some(fill), Some(c)) = (fill, self.quad(q % qx.max(1), q / qx.max(1))) {
                r.fill_polygon(&c.map(&map), fill);
            }
        }
        for line in self.lines() {
            for w in line.windows(2) {
                r.line(map(w[0]), map(w[1]), LINE);
            }
        }
        for c in self.folded_centres() {
            let p = map(c);
            let ring = [[-6.0, -6.0], [6.0, -6.0], [6.0, 6.0], [-6.0, 6.0]];
            for e in 0..4 {
                let (a, b) = (ring[e], ring[(e + 1) % 4]);
                r.line([p[0] + a[0], p[1] + a[1]], [p[0] + b[0], p[1] + b[1]], FOLDED);
            }
        }
        r
    }
}

/// +1 if all four corners of the quad turn left, −1 if all turn right, 2 otherwise.
fn turn_sign(q: &[[f64; 2]; 4]) -> i8 {
    let (mut pos, mut neg) = (0, 0);
    for c in 0..4 {
        let (p, a, b) = (q[c], q[(c + 3) % 4], q[(c + 1) % 4]);
        let t = (a[0] - p[0]) * (b[1] - p[1]) - (a[1] - p[1]) * (b[0] - p[0]);
        if t > 0.0 {
            pos += 1;
        } else if t < 0.0 {
            neg += 1;
        }
    }
    match (pos, neg) {
        (4, 0) => 1,
        (0, 4) => -1,
        _ => 2,
    }
}

/// Colour of a scaled Jacobian: red at ≤ 0, yellow at 0.5, green at 1.
pub fn colour(v: f64) -> [u8; 3] {
    let stops = [[215.0, 48.0, 39.0], [254.0, 224.0, 139.0], [26.0, 152.0, 80.0]];
    let t = if v.is_finite() { v.clamp(0.0, 1.0) * 2.0 } else { 0.0 };
    let (a, b, f) = if t < 1.0 { (stops[0], stops[1], t) } else { (stops[1], stops[2], t - 1.0) };
    [0, 1, 2].map(|d| (a[d] + (b[d] - a[d]) * f).round() as u8)
}

impl Raster {
    fn set(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as usize) < self.width && (y as usize) < self.height {
            let o = (y as usize * self.width + x as usize) * 3;
            self.rgb[o..o + 3].copy_from_slice(&c);
        }
    }

    /// Bresenham line.
    fn line(&mut self, a: [f64; 2], b: [f64; 2], c: [u8; 3]) {
        let (mut x0, mut y0) = (a[0].round() as i64, a[1].round() as i64);
        let (x1, y1) = (b[0].round() as i64, b[1].round() as i64);
        let (dx, dy) = ((x1 - x0).abs(), -(y1 - y0).abs());
        let (sx, sy) = (if x0 < x1 { 1 } else { -1 }, if y0 < y1 { 1 } else { -1 });
        let mut err = dx + dy;
        loop {
            self.set(x0, y0, c);
            if x0 == x1 && y0 == y1 {
                break;
            }
            let e2 = 2 * err;
            if e2 >= dy {
                err += dy;
                x0 += sx;
            }
            if e2 <= dx {
                err += dx;
                y0 += sy;
            }
        }
    }

    /// Even-odd scanline fill of a polygon, sampled at pixel centres.
    fn fill_polygon(&mut self, poly: &[[f64; 2]], c: [u8; 3]) {
        let ymin = poly.iter().map(|p| p[1]).fold(f64::INFINITY, f64::min).floor().max(0.0);
        let ymax = poly.iter().map(|p| p[1]).fold(f64::NEG_INFINITY, f64::max).ceil();
        let mut xs = Vec::new();
        let mut y = ymin as i64;
        while (y as f64) <= ymax.min(self.height as f64) {
            let yc = y as f64 + 0.5;
            xs.clear();
            for e in 0..poly.len() {
                let (a, b) = (poly[e], poly[(e + 1) % poly.len()]);
                if (a[1] <= yc) != (b[1] <= yc) {
                    xs.push(a[0] + (yc - a[1]) / (b[1] - a[1]) * (b[0] - a[0]));
                }
            }
            xs.sort_by(f64::total_cmp);
            for pair in xs.chunks_exact(2) {
                let (from, to) = ((pair[0] - 0.5).ceil() as i64, (pair[1] - 0.5).floor() as i64);
                for x in from..=to {
                    self.set(x, y, c);
                }
            }
            y += 1;
        }
    }
}

/// Writes a raster as an 8-bit RGB PNG (atomically).
pub fn write_png(path: &Path, r: &Raster) -> io::Result<()> {
    let mut bytes = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut bytes, r.width as u32, r.height as u32);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header().map_err(io::Error::other)?;
        w.write_image_data(&r.rgb).map_err(io::Error::other)?;
    }
    myomesh_proto::atomic::write_file(path, &bytes)
}

/// An SVG bar chart of `counts` over equal bins of [lo, hi], bars coloured by [`colour`] of
/// the bin centre if `coloured`.
pub fn histogram_svg(counts: &[usize], lo: f64, hi: f64, title: &str, coloured: bool) -> String {
    let (w, h, m) = (420.0, 220.0, 34.0);
    let max = counts.iter().copied().max().unwrap_or(0).max(1) as f64;
    let bw = (w - 2.0 * m) / counts.len().max(1) as f64;
    let mut s = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" font-family=\"sans-serif\" font-size=\"11\">\n\
         <rect width=\"{w}\" height=\"{h}\" fill=\"white\"/>\n<text x=\"{m}\" y=\"16\">{}</text>\n",
        xml_escape(title)
    );
    for (b, &n) in counts.iter().enumerate() {
        let bh = (h - 2.0 * m) * n as f64 / max;
        let centre = lo + (hi - lo) * (b as f64 + 0.5) / counts.len() as f64;
        let c = if coloured { colour(centre) } else { [70, 110, 170] };
        s += &format!(
            "<rect x=\"{:.1}\" y=\"{:.1}\" width=\"{:.1}\" height=\"{bh:.1}\" fill=\"rgb({},{},{})\"><title>{n}</title></rect>\n",
            m + b as f64 * bw,
            h - m - bh,
            (bw - 1.0).max(0.5),
            c[0],
            c[1],
            c[2]
        );
    }
    s += &format!(
        "<line x1=\"{m}\" y1=\"{y}\" x2=\"{x2}\" y2=\"{y}\" stroke=\"black\"/>\n\
         <text x=\"{m}\" y=\"{t}\">{lo}</text><text x=\"{x2}\" y=\"{t}\" text-anchor=\"end\">{hi}</text>\n\
         <text x=\"{m}\" y=\"30\" font-size=\"10\">max {}</text>\n</svg>\n",
        max as usize,
        y = h - m,
        x2 = w - m,
        t = h - m + 14.0
    );
    s
}

/// Several SVG pictures side by side in one SVG (nested `<svg>` elements, each with its own
/// width and height attributes, laid out left to right).
pub fn side_by_side(parts: &[String]) -> String {
    let size = |s: &str, attr: &str| -> f64 {
        let key = format!("{attr}=\"");
        s.find(&key)
            .and_then(|p| s[p + key.len()..].split('"').next().and_then(|v| v.parse().ok()))
            .unwrap_or(400.0)
    };
    let mut x = 0.0;
    let mut body = String::new();
    let mut height = 0.0f64;
    for p in parts {
        let (w, h) = (size(p, "width"), size(p, "height"));
        body += &p.replacen("<svg ", &format!("<svg x=\"{x}\" y=\"0\" "), 1);
        x += w + 8.0;
        height = height.max(h);
    }
    format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{x}\" height=\"{height}\">\n{body}</svg>\n"
    )
}

/// The quality picture beside `quality.json`: the bottom, centre and top cross-sections of a
/// hexahedral mesh with every quad coloured by the scaled Jacobian of the element above it
/// (below it for the top slice; folded quads red), and the histogram of all elements' scaled
/// Jacobians over [−1, 1] in 20 bins.
pub fn mesh_quality_svg(
    mesh: &crate::stack::HexMesh,
    elements: &crate::quality::ElementQuality,
) -> String {
    let (nx, ny, nz) = (mesh.nx, mesh.ny, mesh.nz);
    let [ex, ey, ez] = mesh.elements();
    let mut parts = Vec::new();
    if ex * ey * ez > 0 {
        for (name, k, layer) in
            [("bottom", 0, 0), ("centre", nz / 2, (nz / 2).min(ez - 1)), ("top", nz - 1, ez - 1)]
        {
            let points = mesh.slice(k).iter().map(|p| Some([p.x, p.y])).collect();
            let values = elements.scaled_jacobian[layer * ex * ey..(layer + 1) * ex * ey].to_vec();
            let pic = QuadPicture { nx, ny, points, values: Some(values) };
            let z = mesh.node(0, 0, k).z;
            parts.push(pic.svg(&format!("{name} (slice {k}, z = {z:.3}): scaled Jacobian")));
        }
    }
    let mut bins = vec![0usize; 20];
    for &v in &elements.scaled_jacobian {
        let b = (((v + 1.0) / 2.0 * 20.0).floor() as isize).clamp(0, 19) as usize;
        bins[b] += 1;
    }
    let min = elements.scaled_jacobian.iter().copied().fold(f64::INFINITY, f64::min);
    parts.push(histogram_svg(
        &bins,
        -1.0,
        1.0,
        &format!("scaled Jacobian of {} elements (min {min:.3})", elements.scaled_jacobian.len()),
        true,
    ));
    side_by_side(&parts)
}

/// Writes [`mesh_quality_svg`] to `path` atomically.
pub fn write_mesh_quality_svg(
    path: &Path,
    mesh: &crate::stack::HexMesh,
    elements: &crate::quality::ElementQuality,
) -> io::Result<()> {
    myomesh_proto::atomic::write_file(path, mesh_quality_svg(mesh, elements).as_bytes())
}

fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(n: usize) -> QuadPicture {
        let pts = (0..n * n).map(|q| Some([(q % n) as f64, (q / n) as f64])).collect();
        QuadPicture::new(n, n, pts)
    }

    #[test]
    fn a_regular_grid_has_no_folds_and_a_moved_node_folds() {
        let mut g = grid(4);
        assert!(g.folded().iter().all(|f| !f));
        g.points[5] = Some([2.6, 1.0]);
        let folded = g.folded();
        assert!(folded[0] || folded[1]);
        let r = g.raster(100);
        assert!(r.rgb.chunks(3).any(|c| c == FOLDED));
        assert!(g.svg("t").contains("rgb(230,30,30)"));
    }

    #[test]
    fn the_mesh_quality_picture_has_three_sections_and_a_histogram() {
        let g: Vec<crate::geom::Point2> =
            (0..16).map(|q| crate::geom::Point2::new((q % 4) as f64, (q / 4) as f64)).collect();
        let mesh =
            crate::stack::HexMesh::from_slices(4, &[g.clone(), g.clone(), g], &[0.0, 1.0, 2.0])
                .unwrap();
        let e = crate::quality::element_quality(&mesh);
        let svg = mesh_quality_svg(&mesh, &e);
        assert_eq!(svg.matches("<svg").count(), 5);
        assert!(svg.contains("rgb(26,152,80)"), "perfect cubes are green");
    }

    #[test]
    fn colours_run_red_to_green() {
        assert_eq!(colour(-1.0), [215, 48, 39]);
        assert_eq!(colour(1.0), [26, 152, 80]);
        assert!(histogram_svg(&[1, 2, 0], -1.0, 1.0, "h", true).contains("<rect"));
    }
}
