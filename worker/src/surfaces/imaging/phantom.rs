//! A synthetic slice stack with a known muscle boundary, for tests, benchmarks and the demo:
//! a [`MuscleShape`] rendered into colour cryosection-like images.
//!
//! Every slice shows gelatine-blue background, the muscle cross-section at z in the muscle
//! colour range of Tab. 1.1, a bone disc beside it in the bone range, optionally a second,
//! smaller muscle-coloured disc, and the artifacts the seed's morphology is there for: small
//! fat-coloured holes inside the muscle and small muscle-coloured specks outside it. All
//! colours carry uniform per-channel noise from a SplitMix64 generator seeded by
//! (`seed`, slice index), so a stack is reproducible bit for bit.
//!
//! Pixel (col, row) covers the point origin + (col·h, −row·h) at its centre (the convention
//! of [`super::extract`]); a pixel is muscle iff its centre lies inside the cross-section.

use super::raster::RgbImage;
use super::{ImagingError, StackParams};
use crate::geom::{Point2, Vector2};
use crate::synth::MuscleShape;
use std::f64::consts::TAU;

/// Options of [`phantom_stack`]. Lengths in mm unless the name says pixels.
#[derive(Debug, Clone, PartialEq)]
pub struct PhantomParams {
    /// In-plane pixel size h, mm. Default 0.5: a 25 mm belly radius is 50 pixels.
    pub pixel_size: f64,
    /// Slices at z_k = k·L/(slices − 1), k = 0 … slices − 1 (≥ 2). Default 31.
    pub slices: usize,
    /// Free pixels around everything drawn. Default 20.
    pub margin_px: usize,
    /// Seed of the colour noise and artifact positions.
    pub seed: u64,
    /// Every channel is the base colour ± up to this much, uniformly. Default 15, which keeps
    /// the muscle and bone colours inside their Tab. 1.1 ranges.
    pub colour_noise: u8,
    /// Muscle-coloured specks of 1–3 × 1–3 pixels per slice, at least 10 pixels from every
    /// region, removed by the opening. Default 8.
    pub specks_per_slice: usize,
    /// Fat-coloured holes of 1–3 × 1–3 pixels per slice inside the muscle, at least 4 pixels
    /// from its boundary, filled by the closing. Default 12.
    pub holes_per_slice: usize,
    /// A bone-coloured disc, centred at an offset from the muscle centre c(z). Default: 8 mm
    /// radius at (−40, 0) mm, 7 mm beside the fusiform muscle's belly.
    pub bone: Option<Disc>,
    /// A second muscle-coloured disc (another muscle), centred at an offset from c(z).
    pub second_region: Option<Disc>,
    /// Slices that show no muscle but a single 5 × 5 pixel muscle-coloured square at c(z),
    /// which survives the morphology with a 16-pixel contour: the seed's discard case.
    pub tiny_slices: Vec<usize>,
}

impl Default for PhantomParams {
    fn default() -> Self {
        PhantomParams {
            pixel_size: 0.5,
            slices: 31,
            margin_px: 20,
            seed: 1,
            colour_noise: 15,
            specks_per_slice: 8,
            holes_per_slice: 12,
            bone: Some(Disc { offset: [-40.0, 0.0], radius: 8.0 }),
            second_region: None,
            tiny_slices: Vec::new(),
        }
    }
}

/// A disc at `offset` from the muscle centre c(z), mm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Disc {
    pub offset: [f64; 2],
    pub radius: f64,
}

impl Disc {
    fn centre(&self, c: Point2) -> Point2 {
        c + Vector2::new(self.offset[0], self.offset[1])
    }
}

/// Gelatine blue: outside both Tab. 1.1 ranges (blue above 60 and red below 145).
pub const GELATINE: [u8; 3] = [45, 75, 150];
/// Muscle red-brown, the middle of Tab. 1.1's muscle range (R 60–100, G 30–75, B 15–60).
pub const MUSCLE: [u8; 3] = [80, 52, 37];
/// Bone, inside Tab. 1.1's bone range (R 145–255, G 135–205, B 60–160).
pub const BONE: [u8; 3] = [200, 170, 110];
/// Fat, outside both ranges (green above 205, blue above 160).
pub const FAT: [u8; 3] = [235, 225, 195];

/// Minimum radial gap between a speck and a region, pixels: more than the closing's reach
/// (2 dilations = 2 pixels on each side), so no speck merges with a region.
const SPECK_CLEARANCE_PX: f64 = 10.0;
/// Minimum radial depth of a hole inside the muscle, pixels.
const HOLE_DEPTH_PX: f64 = 4.0;
/// Largest phantom image, pixels (64 Mpx: 192 MiB per slice).
pub const MAX_PHANTOM_PIXELS: usize = 1 << 26;
/// Directions sampled to find the extent of the shape.
const EXTENT_SAMPLES: usize = 720;
/// Attempts to place one artifact before giving up on it.
const PLACEMENT_ATTEMPTS: usize = 200;

/// Renders `shape` into `params.slices` images and returns them with the [`StackParams`]
/// that map their pixels back to the shape's coordinates (pixel size, slice spacing L/(n−1),
/// z0 = 0, origin; the other fields default). Errors: an invalid shape (see
/// [`MuscleShape::validate`]), a pixel size that is not finite and positive, fewer than 2
/// slices, or images above [`MAX_PHANTOM_PIXELS`].
pub fn phantom_stack(
    shape: &MuscleShape,
    params: &PhantomParams,
) -> Result<(Vec<RgbImage>, StackParams), ImagingError> {
    let invalid =
        |field, value: String, reason| ImagingError::InvalidParams { field, value, reason };
    shape
        .validate(crate::synth::Resolution::default())
        .map_err(|e| invalid("shape", e.to_string(), "the muscle shape must be valid"))?;
    let h = params.pixel_size;
    if !(h.is_finite() && h > 0.0) {
        return Err(invalid("pixel_size", h.to_string(), "must be finite and > 0"));
    }
    let n = params.slices;
    if n < 2 {
        return Err(invalid("slices", n.to_string(), "at least 2"));
    }
    let thickness = shape.length / (n - 1) as f64;
    let zs: Vec<f64> = (0..n).map(|k| k as f64 * thickness).collect();
    let (lo, hi) = extent(shape, params, &zs);
    let margin = params.margin_px as f64 * h;
    let origin = [lo.x - margin, hi.y + margin];
    let span = |d: f64| (d / h).ceil() + 2.0 * params.margin_px as f64 + 1.0;
    let (w, ht) = (span(hi.x - lo.x), span(hi.y - lo.y));
    if !(w * ht).is_finite() || w * ht > MAX_PHANTOM_PIXELS as f64 {
        return Err(invalid("pixel_size", h.to_string(), "the images would be too large"));
    }
    let (width, height) = (w as usize, ht as usize);
    let frame = Frame { origin, h, width, height };
    let images =
        zs.iter().enumerate().map(|(k, &z)| render_slice(shape, params, &frame, k, z)).collect();
    let stack = StackParams {
        pixel_size: h,
        slice_thickness: thickness,
        z0: 0.0,
        origin,
        ..StackParams::default()
    };
    Ok((images, stack))
}

/// Pixel geometry of the phantom.
struct Frame {
    origin: [f64; 2],
    h: f64,
    width: usize,
    height: usize,
}

impl Frame {
    fn centre(&self, col: usize, row: usize) -> Point2 {
        Point2::new(self.origin[0] + col as f64 * self.h, self.origin[1] - row as f64 * self.h)
    }
}

/// Bounding box of everything drawn on any slice.
fn extent(shape: &MuscleShape, params: &PhantomParams, zs: &[f64]) -> (Point2, Point2) {
    let mut lo = Point2::new(f64::INFINITY, f64::INFINITY);
    let mut hi = Point2::new(f64::NEG_INFINITY, f64::NEG_INFINITY);
    let mut add = |p: Point2| {
        lo = Point2::new(lo.x.min(p.x), lo.y.min(p.y));
        hi = Point2::new(hi.x.max(p.x), hi.y.max(p.y));
    };
    for &z in zs {
        let c = shape.centre(z);
        for j in 0..EXTENT_SAMPLES {
            let theta = TAU * j as f64 / EXTENT_SAMPLES as f64;
            add(shape.cross_section(z, theta));
            for d in params.bone.iter().chain(params.second_region.iter()) {
                add(d.centre(c) + d.radius * Vector2::new(theta.cos(), theta.sin()));
            }
        }
    }
    (lo, hi)
}

/// Radial depth of `p` inside the cross-section at z, mm: |q(θ) − c| − |p − c| with θ the
/// direction of p from c (positive inside; exact as the section is star-shaped about c).
pub(super) fn depth(shape: &MuscleShape, z: f64, p: Point2) -> f64 {
    let c = shape.centre(z);
    let d = p - c;
    let theta = d.y.atan2(d.x);
    (shape.cross_section(z, theta) - c).norm() - d.norm()
}

fn render_slice(
    shape: &MuscleShape,
    params: &PhantomParams,
    frame: &Frame,
    k: usize,
    z: f64,
) -> RgbImage {
    let mut rng = SplitMix64::new(params.seed ^ (k as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
    let noise = params.colour_noise;
    let c = shape.centre(z);
    let tiny = params.tiny_slices.contains(&k);
    let discs: Vec<(Disc, [u8; 3])> = params
        .bone
        .iter()
        .map(|&d| (d, BONE))
        .chain(params.second_region.iter().map(|&d| (d, MUSCLE)))
        .collect();
    let mut image = RgbImage::new(frame.width, frame.height, GELATINE);
    for row in 0..frame.height {
        for col in 0..frame.width {
            let p = frame.centre(col, row);
            let mut colour = GELATINE;
            for (d, disc_colour) in &discs {
                if (p - d.centre(c)).norm() < d.radius {
                    colour = *disc_colour;
                }
            }
            if !tiny && depth(shape, z, p) > 0.0 {
                colour = MUSCLE;
            }
            image.set(col, row, rng.jitter(colour, noise));
        }
    }
    if tiny {
        let (col, row) = frame.pixel_of(c);
        fill_square(
            &mut image,
            &mut rng,
            (col.saturating_sub(2), row.saturating_sub(2)),
            5,
            MUSCLE,
            noise,
        );
    } else {
        for _ in 0..params.holes_per_slice {
            let ok = |p: Point2| depth(shape, z, p) > HOLE_DEPTH_PX * frame.h;
            place(&mut image, &mut rng, frame, FAT, noise, ok);
        }
    }
    for _ in 0..params.specks_per_slice {
        let clear = SPECK_CLEARANCE_PX * frame.h;
        let ok = |p: Point2| {
            depth(shape, z, p) < -clear
                && discs.iter().all(|(d, _)| (p - d.centre(c)).norm() > d.radius + clear)
        };
        place(&mut image, &mut rng, frame, MUSCLE, noise, ok);
    }
    image
}

impl Frame {
    /// The pixel whose centre is nearest to `p`, clamped to the image.
    fn pixel_of(&self, p: Point2) -> (usize, usize) {
        let col = ((p.x - self.origin[0]) / self.h).round().max(0.0) as usize;
        let row = ((self.origin[1] - p.y) / self.h).round().max(0.0) as usize;
        (col.min(self.width - 1), row.min(self.height - 1))
    }
}

/// Draws a square of side 1–3 pixels whose pixel centres all satisfy `ok`, at a random
/// position (skipped after [`PLACEMENT_ATTEMPTS`] failures).
fn place(
    image: &mut RgbImage,
    rng: &mut SplitMix64,
    frame: &Frame,
    colour: [u8; 3],
    noise: u8,
    ok: impl Fn(Point2) -> bool,
) {
    let side = 1 + rng.below(3);
    if frame.width < side || frame.height < side {
        return;
    }
    for _ in 0..PLACEMENT_ATTEMPTS {
        let (col, row) = (rng.below(frame.width - side + 1), rng.below(frame.height - side + 1));
        let all_ok = (0..side).all(|dr| (0..side).all(|dc| ok(frame.centre(col + dc, row + dr))));
        if all_ok {
            fill_square(image, rng, (col, row), side, colour, noise);
            return;
        }
    }
}

fn fill_square(
    image: &mut RgbImage,
    rng: &mut SplitMix64,
    (col, row): (usize, usize),
    side: usize,
    colour: [u8; 3],
    noise: u8,
) {
    for r in row..(row + side).min(image.height()) {
        for c in col..(col + side).min(image.width()) {
            image.set(c, r, rng.jitter(colour, noise));
        }
    }
}

/// SplitMix64 (Steele, Lea, Flood 2014): a tiny, well-mixed, reproducible generator.
#[derive(Debug, Clone)]
struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    fn new(seed: u64) -> Self {
        SplitMix64 { state: seed }
    }

    fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in 0 … n − 1 (n ≥ 1; the modulo bias is below 2⁻⁵⁰ for image sizes).
    fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n.max(1) as u64) as usize
    }

    /// `colour` with every channel moved by a uniform integer in [−noise, noise], saturating.
    fn jitter(&mut self, colour: [u8; 3], noise: u8) -> [u8; 3] {
        let span = 2 * noise as u64 + 1;
        let bits = self.next_u64();
        let mut out = colour;
        for (i, ch) in out.iter_mut().enumerate() {
            let d = ((bits >> (16 * i)) & 0xFFFF) % span;
            *ch = (*ch as i64 + d as i64 - noise as i64).clamp(0, 255) as u8;
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn phantom_is_reproducible_and_in_range() {
        let shape = MuscleShape::fusiform();
        let p = PhantomParams { slices: 3, ..Default::default() };
        let (a, stack) = phantom_stack(&shape, &p).unwrap();
        let (b, _) = phantom_stack(&shape, &p).unwrap();
        assert_eq!(a, b);
        assert_eq!(stack.slice_thickness, 150.0);
        // The middle slice's belly centre pixel is muscle-coloured.
        let frame =
            Frame { origin: stack.origin, h: 0.5, width: a[1].width(), height: a[1].height() };
        let (col, row) = frame.pixel_of(shape.centre(150.0) + Vector2::new(10.0, 0.0));
        assert!(super::super::RgbRange::MUSCLE.contains(a[1].get(col, row)));
        assert!(!super::super::RgbRange::MUSCLE.contains(a[1].get(0, 0)));
        for bad in [
            PhantomParams { pixel_size: 0.0, ..Default::default() },
            PhantomParams { pixel_size: 1e-6, ..Default::default() },
            PhantomParams { slices: 1, ..Default::default() },
        ] {
            assert!(phantom_stack(&shape, &bad).is_err());
        }
        let flat = MuscleShape { radius_x: -1.0, ..MuscleShape::fusiform() };
        assert!(phantom_stack(&flat, &p).is_err());
    }
}
