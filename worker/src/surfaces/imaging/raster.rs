//! Raster types of the imaging stage [seed 1.3.2]: 8-bit RGB images, binary masks, the
//! RGB-range classification of Tab. 1.1 and the 3×3 morphology (dilation, erosion, closing,
//! opening).
//!
//! Pixel (col, row) has row 0 at the top of the image. Morphology windows are clipped at the
//! image border (pixels outside the image are ignored, not taken as 0), so a region touching
//! the border is not eroded from that side; this matches OpenCV's default border handling.

/// An 8-bit RGB image, row-major, row 0 at the top, 3 bytes per pixel.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RgbImage {
    width: usize,
    height: usize,
    data: Vec<u8>,
}

impl RgbImage {
    /// A `width × height` image filled with `fill`.
    pub fn new(width: usize, height: usize, fill: [u8; 3]) -> Self {
        let data = fill.iter().copied().cycle().take(3 * width * height).collect();
        RgbImage { width, height, data }
    }

    /// An image from row-major RGB bytes; `None` unless `data.len() == 3·width·height`.
    pub fn from_raw(width: usize, height: usize, data: Vec<u8>) -> Option<Self> {
        (data.len() == 3 * width * height).then_some(RgbImage { width, height, data })
    }

    pub fn width(&self) -> usize {
        self.width
    }

    pub fn height(&self) -> usize {
        self.height
    }

    /// The row-major RGB bytes.
    pub fn data(&self) -> &[u8] {
        &self.data
    }

    /// The colour of pixel (col, row). Precondition: col < width, row < height.
    pub fn get(&self, col: usize, row: usize) -> [u8; 3] {
        let i = 3 * (row * self.width + col);
        [self.data[i], self.data[i + 1], self.data[i + 2]]
    }

    /// Sets pixel (col, row). Precondition: col < width, row < height.
    pub fn set(&mut self, col: usize, row: usize, rgb: [u8; 3]) {
        let i = 3 * (row * self.width + col);
        self.data[i..i + 3].copy_from_slice(&rgb);
    }
}

/// An inclusive box in RGB space: a pixel matches iff every channel lies in its range.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RgbRange {
    pub red: (u8, u8),
    pub green: (u8, u8),
    pub blue: (u8, u8),
}

impl RgbRange {
    /// Muscle tissue, Tab. 1.1 of the seed: R 60–100, G 30–75, B 15–60.
    pub const MUSCLE: RgbRange = RgbRange { red: (60, 100), green: (30, 75), blue: (15, 60) };
    /// Bone, Tab. 1.1 of the seed: R 145–255, G 135–205, B 60–160.
    pub const BONE: RgbRange = RgbRange { red: (145, 255), green: (135, 205), blue: (60, 160) };

    /// Whether `rgb` lies in the box (bounds inclusive).
    pub fn contains(&self, rgb: [u8; 3]) -> bool {
        let within = |v: u8, (lo, hi): (u8, u8)| lo <= v && v <= hi;
        within(rgb[0], self.red) && within(rgb[1], self.green) && within(rgb[2], self.blue)
    }

    /// The channel whose lower bound exceeds its upper bound, if any.
    pub(crate) fn empty_channel(&self) -> Option<&'static str> {
        [("red", self.red), ("green", self.green), ("blue", self.blue)]
            .into_iter()
            .find(|(_, (lo, hi))| lo > hi)
            .map(|(name, _)| name)
    }
}

/// A pixel window: columns x0 ≤ col < x1, rows y0 ≤ row < y1.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Window {
    pub x0: usize,
    pub y0: usize,
    pub x1: usize,
    pub y1: usize,
}

/// A binary image: `true` for a categorized pixel (the seed's value 1).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Mask {
    width: usize,
    height: usize,
    data: Vec<bool>,
}

impl Mask {
    /// An all-`false` mask.
    pub fn new(width: usize, height: usize) -> Self {
        Mask { width, height, data: vec![false; width * height] }
    }

    pub fn width(&self) -> usize {
        self.width
    }

    pub fn height(&self) -> usize {
        self.height
    }

    /// Pixel (col, row); `false` outside the mask, so callers may probe neighbours freely.
    pub fn get(&self, col: i64, row: i64) -> bool {
        if col < 0 || row < 0 || col >= self.width as i64 || row >= self.height as i64 {
            return false;
        }
        self.data[row as usize * self.width + col as usize]
    }

    /// Sets pixel (col, row). Precondition: col < width, row < height.
    pub fn set(&mut self, col: usize, row: usize, value: bool) {
        self.data[row * self.width + col] = value;
    }

    /// Number of `true` pixels.
    pub fn count(&self) -> usize {
        self.data.iter().filter(|&&b| b).count()
    }
}

/// The pixels of `window` whose colour lies in `range`, as a mask of the window's size
/// (mask pixel (c, r) is image pixel (x0 + c, y0 + r)). Precondition: the window lies
/// inside the image.
pub fn classify(image: &RgbImage, range: &RgbRange, window: Window) -> Mask {
    let (w, h) = (window.x1 - window.x0, window.y1 - window.y0);
    let mut mask = Mask::new(w, h);
    for r in 0..h {
        for c in 0..w {
            if range.contains(image.get(window.x0 + c, window.y0 + r)) {
                mask.set(c, r, true);
            }
        }
    }
    mask
}

/// 3×3 dilation: each pixel becomes the maximum (logical or) of its clipped 3×3 window.
pub fn dilate(mask: &Mask) -> Mask {
    filter3x3(mask, true)
}

/// 3×3 erosion: each pixel becomes the minimum (logical and) of its clipped 3×3 window.
pub fn erode(mask: &Mask) -> Mask {
    filter3x3(mask, false)
}

/// Closing [seed 1.3.2]: `iterations` dilations, then as many erosions. Fills holes and
/// gaps up to about 2·iterations pixels wide.
pub fn close(mask: &Mask, iterations: usize) -> Mask {
    let mut m = mask.clone();
    for _ in 0..iterations {
        m = dilate(&m);
    }
    for _ in 0..iterations {
        m = erode(&m);
    }
    m
}

/// Opening [seed 1.3.2]: `iterations` erosions, then as many dilations. Removes objects
/// thinner than about 2·iterations + 1 pixels.
pub fn open(mask: &Mask, iterations: usize) -> Mask {
    let mut m = mask.clone();
    for _ in 0..iterations {
        m = erode(&m);
    }
    for _ in 0..iterations {
        m = dilate(&m);
    }
    m
}

/// The square 3×3 window is separable: a horizontal then a vertical 3-pixel pass. With
/// `or` the pass takes the maximum, otherwise the minimum; the window is clipped at the
/// border in both passes, which is the clipped 2D window.
fn filter3x3(mask: &Mask, or: bool) -> Mask {
    let (w, h) = (mask.width, mask.height);
    let combine = |a: bool, b: bool| if or { a || b } else { a && b };
    let mut tmp = vec![false; w * h];
    for r in 0..h {
        let row = &mask.data[r * w..(r + 1) * w];
        for c in 0..w {
            let mut v = row[c];
            if c > 0 {
                v = combine(v, row[c - 1]);
            }
            if c + 1 < w {
                v = combine(v, row[c + 1]);
            }
            tmp[r * w + c] = v;
        }
    }
    let mut out = vec![false; w * h];
    for r in 0..h {
        for c in 0..w {
            let mut v = tmp[r * w + c];
            if r > 0 {
                v = combine(v, tmp[(r - 1) * w + c]);
            }
            if r + 1 < h {
                v = combine(v, tmp[(r + 1) * w + c]);
            }
            out[r * w + c] = v;
        }
    }
    Mask { width: w, height: h, data: out }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A mask from text rows, '#' set (shared by the imaging tests).
    pub(crate) fn mask_from(rows: &[&str]) -> Mask {
        let mut m = Mask::new(rows[0].len(), rows.len());
        for (r, line) in rows.iter().enumerate() {
            for (c, ch) in line.chars().enumerate() {
                m.set(c, r, ch == '#');
            }
        }
        m
    }

    #[test]
    fn ranges_of_table_1_1() {
        assert!(RgbRange::MUSCLE.contains([60, 30, 15]));
        assert!(RgbRange::MUSCLE.contains([100, 75, 60]));
        assert!(!RgbRange::MUSCLE.contains([101, 50, 30]));
        assert!(RgbRange::BONE.contains([200, 170, 110]));
        assert!(!RgbRange::BONE.contains([200, 210, 110]));
        assert_eq!(RgbRange::MUSCLE.empty_channel(), None);
        let bad = RgbRange { green: (9, 3), ..RgbRange::MUSCLE };
        assert_eq!(bad.empty_channel(), Some("green"));
    }

    #[test]
    fn dilation_and_erosion_are_3x3_max_and_min() {
        let m = mask_from(&[".....", ".....", "..#..", ".....", "....."]);
        let d = dilate(&m);
        assert_eq!(d.count(), 9);
        assert!(d.get(1, 1) && d.get(3, 3) && !d.get(0, 0));
        assert_eq!(erode(&d), m);
        // Clipped border: a full mask stays full under erosion.
        let full = mask_from(&["###", "###"]);
        assert_eq!(erode(&full), full);
    }

    #[test]
    fn closing_fills_holes_and_opening_removes_specks() {
        let mut m = Mask::new(30, 30);
        for r in 5..25 {
            for c in 5..25 {
                m.set(c, r, true);
            }
        }
        m.set(12, 12, false);
        m.set(13, 12, false);
        m.set(12, 13, false);
        m.set(1, 1, true);
        m.set(28, 2, true);
        m.set(28, 3, true);
        let cleaned = open(&close(&m, 2), 2);
        assert!(cleaned.get(12, 12) && cleaned.get(13, 12));
        assert!(!cleaned.get(1, 1) && !cleaned.get(28, 2));
        assert_eq!(cleaned.count(), 400);
    }
}
