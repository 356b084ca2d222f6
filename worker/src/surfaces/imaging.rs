//! Stage `imaging` [seed 1.3.2, automatic surface extraction]: a stack of colour slice images
//! (the Visible Human's cryosections) becomes one muscle contour per slice, in mm, ready for
//! the spline fit (the left branch of the seed's Fig. 1.2).
//!
//! Per slice, independently and in parallel (results in slice order):
//!
//! 1. classify the pixels of the crop window by the RGB ranges of Tab. 1.1 into a muscle
//!    mask and a bone mask ([`raster::classify`]);
//! 2. closing, then opening, each with `morphology_iterations` (the seed: 2) 3×3 dilations
//!    and erosions ([`raster::close`], [`raster::open`]): holes inside and specks outside
//!    the tissue disappear;
//! 3. trace the outer contour of every 8-connected region ([`contour`], Moore-neighbour
//!    tracing; holes ignored) and drop contours shorter than `min_contour_px` pixels (the
//!    seed: 20); a slice with none left is discarded and the report says why;
//! 4. choose one contour by [`ContourSelection`] (the seed: the one "located the most in the
//!    upper right"), convert it to mm and orient it counter-clockwise.
//!
//! Coordinates: pixel (col, row) of the full image (row 0 at the top) is the point
//! `x = origin[0] + col·pixel_size`, `y = origin[1] − row·pixel_size` (y up, so the image is
//! seen as printed, from +z), in the plane z = z0 + index·slice_thickness, index the
//! position in the stack. Contour points are boundary pixel centres, so they lie up to one
//! pixel inside the true boundary (half a pixel on average).
//!
//! Deliberately absent: the seed's removal of bone artifacts near the outer gelatine (the
//! bone contour here is the largest bone region, for the report and demonstration only).

pub mod raster;
pub mod contour;
pub mod io;
pub mod phantom;
pub mod tube;

pub use io::{list_stack, read_png, read_stack, write_png};
pub use phantom::{Disc, PhantomParams, phantom_stack};
pub use raster::{Mask, RgbImage, RgbRange, Window};
pub use tube::{contours_to_rings, rings_to_surface};

use crate::geom::{Point2, polygon_area};
use contour::PixelContour;
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

/// Options of the surface extraction. Lengths in mm.
#[derive(Debug, Clone, PartialEq)]
pub struct StackParams {
    /// In-plane size of a pixel, mm (> 0). Default 0.33 mm: the Visible Human Male colour
    /// cryosections (2048 × 1216 pixels, 0.33 mm each; the seed uses that data set).
    pub pixel_size: f64,
    /// Distance between consecutive slices, mm (> 0). Default 1 mm (Visible Human Male).
    pub slice_thickness: f64,
    /// Height of the first slice, mm.
    pub z0: f64,
    /// Position (x, y) of the centre of pixel (0, 0) of the full image, mm.
    pub origin: [f64; 2],
    /// Colour range of muscle tissue; default Tab. 1.1.
    pub muscle: RgbRange,
    /// Colour range of bone; default Tab. 1.1.
    pub bone: RgbRange,
    /// Dilations and erosions in each of closing and opening; the seed found 2 effective.
    pub morphology_iterations: usize,
    /// Contours with fewer boundary pixels are dropped; a slice with none left is discarded.
    /// The seed: 20.
    pub min_contour_px: usize,
    /// Which contour of a slice is the muscle.
    pub selection: ContourSelection,
    /// Only this pixel window of every image is processed (the seed crops the biceps to
    /// x ∈ [1300, 1720], y ∈ [1030, 1720]); `None`: the whole image. Contour coordinates stay
    /// those of the full image.
    pub crop: Option<Window>,
    /// Worker threads; 0: the available parallelism.
    pub threads: usize,
}

impl Default for StackParams {
    fn default() -> Self {
        StackParams {
            pixel_size: 0.33,
            slice_thickness: 1.0,
            z0: 0.0,
            origin: [0.0, 0.0],
            muscle: RgbRange::MUSCLE,
            bone: RgbRange::BONE,
            morphology_iterations: 2,
            min_contour_px: 20,
            selection: ContourSelection::UpperRight,
            crop: None,
            threads: 0,
        }
    }
}

/// How one contour per slice is chosen among those at least `min_contour_px` long.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ContourSelection {
    /// The seed's rule, "the one located the most in the upper right location within the
    /// image": the largest c̄ − r̄, the mean column minus the mean row of the contour's
    /// pixels (a 45° diagonal towards the top right corner). Ties: the larger region, then
    /// the first in raster order.
    #[default]
    UpperRight,
    /// The contour enclosing the most pixels. Ties: the first in raster order.
    Largest,
    /// The contour whose pixel mean is nearest to the previous kept slice's choice; on the
    /// first kept slice, [`ContourSelection::Largest`]. Follows one muscle through a stack
    /// where it does not stay in the upper right.
    NearestToPrevious,
}

/// The chosen contour of one slice: a closed polygon (no repeated closing point),
/// counter-clockwise seen from +z, in mm.
#[derive(Debug, Clone, PartialEq)]
pub struct SliceContour {
    /// Position of the slice in the stack (0 = first image).
    pub index: usize,
    /// Height of the slice plane, mm.
    pub z: f64,
    pub points: Vec<Point2>,
}

/// Contours of a whole stack and what happened on every slice.
#[derive(Debug, Clone, PartialEq)]
pub struct Extraction {
    /// One muscle contour per kept slice, in slice order.
    pub muscle: Vec<SliceContour>,
    /// The largest bone contour of every slice that has one, in slice order.
    pub bone: Vec<SliceContour>,
    pub report: StackReport,
}

/// What the extraction did.
#[derive(Debug, Clone, PartialEq)]
pub struct StackReport {
    /// One entry per image, in slice order.
    pub slices: Vec<SliceReport>,
    /// Worker threads used.
    pub threads: usize,
    /// Wall time of the whole extraction.
    pub wall_time: Duration,
}

impl StackReport {
    /// The discarded slices and why.
    pub fn discarded(&self) -> Vec<(usize, Discard)> {
        self.slices.iter().filter_map(|s| s.discarded.map(|d| (s.index, d))).collect()
    }

    /// Sum of the per-slice processing times (the serial work).
    pub fn slice_time(&self) -> Duration {
        self.slices.iter().map(|s| s.time).sum()
    }
}

/// What happened on one slice.
#[derive(Debug, Clone, PartialEq)]
pub struct SliceReport {
    pub index: usize,
    pub z: f64,
    /// Pixels in the muscle colour range, before morphology.
    pub muscle_pixels: usize,
    /// Pixels in the bone colour range, before morphology.
    pub bone_pixels: usize,
    /// Boundary pixels of every muscle contour after morphology, in raster order.
    pub contour_lengths: Vec<usize>,
    /// The chosen contour, an index into `contour_lengths`.
    pub chosen: Option<usize>,
    /// Why the slice has no muscle contour.
    pub discarded: Option<Discard>,
    /// Boundary pixels of the bone contour, if there is one.
    pub bone_contour_length: Option<usize>,
    /// Processing time of this slice (classification to contours).
    pub time: Duration,
}

/// Why a slice was discarded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Discard {
    /// No pixel in the muscle colour range.
    NoMusclePixels,
    /// Morphology removed every muscle pixel.
    RemovedByMorphology,
    /// Every contour is shorter than `min_contour_px` (the seed's sign of bad segmentation).
    AllContoursShort { longest: usize, min: usize },
}

/// Why a stack could not be read or turned into contours.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ImagingError {
    #[error("{}: {message}", path.display())]
    Io { path: PathBuf, message: String },
    #[error("{}: not a readable PNG: {message}", path.display())]
    Decode { path: PathBuf, message: String },
    #[error("{}: unsupported PNG format {format}; use 8-bit RGB, RGBA, grayscale or palette", path.display())]
    UnsupportedFormat { path: PathBuf, format: String },
    #[error(
        "{} is {}×{} pixels but {} is {}×{}: all slices of a stack must have the same size",
        path.display(), size.0, size.1, first.display(), first_size.0, first_size.1
    )]
    SizeMismatch { first: PathBuf, first_size: (usize, usize), path: PathBuf, size: (usize, usize) },
    #[error(
        "slice number {number} is missing ({missing} slice(s) between {} and {})",
        before.display(), after.display()
    )]
    MissingSlice { number: u64, missing: u64, before: PathBuf, after: PathBuf },
    #[error("slice number {number} appears twice: {} and {}", first.display(), second.display())]
    DuplicateSlice { number: u64, first: PathBuf, second: PathBuf },
    #[error("no PNG files in {inputs:?}")]
    EmptyStack { inputs: Vec<PathBuf> },
    #[error("{}: cannot write PNG: {message}", path.display())]
    Encode { path: PathBuf, message: String },
    #[error("the stack has no images")]
    NoImages,
    #[error(
        "image {index} is {}×{} pixels but image 0 is {}×{}: all slices must have the same size",
        size.0, size.1, expected.0, expected.1
    )]
    ImageSizeMismatch { index: usize, size: (usize, usize), expected: (usize, usize) },
    #[error(
        "crop window x ∈ [{}, {}), y ∈ [{}, {}) is empty or outside the {width}×{height} images",
        crop.x0, crop.x1, crop.y0, crop.y1
    )]
    CropOutside { crop: Window, width: usize, height: usize },
    #[error("parameter {field} = {value} is invalid: {reason}")]
    InvalidParams { field: &'static str, value: String, reason: &'static str },
    #[error(
        "no pixel of the {slices} slice(s) lies in the muscle colour range {range:?}; wrong \
         crop window or colour range?"
    )]
    NoMusclePixels { slices: usize, range: RgbRange },
    #[error(
        "all {slices} slices were discarded: the longest muscle contour has {longest} pixels, \
         fewer than min_contour_px = {min}"
    )]
    AllSlicesDiscarded { slices: usize, longest: usize, min: usize },
    #[error("ring {ring} has {points} points but ring 0 has {expected}: rings must match")]
    RingSizeMismatch { ring: usize, points: usize, expected: usize },
    #[error("a tube needs at least 2 rings of at least 3 points, got {rings} ring(s) of {points}")]
    TooFewRingPoints { rings: usize, points: usize },
}

/// Extracts one muscle contour per slice from `images` (see the module for the steps and
/// the coordinate convention). Errors: no images, images of different sizes, invalid
/// parameters, no muscle-coloured pixel in the whole stack, every slice discarded.
pub fn extract(images: &[RgbImage], params: &StackParams) -> Result<Extraction, ImagingError> {
    let started = Instant::now();
    let window = check_input(images, params)?;
    let threads = match params.threads {
        0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
        n => n,
    }
    .min(images.len());
    let work = par_map(images, threads, |_, image| process_slice(image, window, params));
    let muscle_pixels: usize = work.iter().map(|w| w.muscle_pixels).sum();
    if muscle_pixels == 0 {
        return Err(ImagingError::NoMusclePixels { slices: images.len(), range: params.muscle });
    }
    let mut out = assemble(work, params, threads)?;
    out.report.wall_time = started.elapsed();
    Ok(out)
}

/// The sequential part: selection (which may depend on the previous slice), conversion to
/// mm and the report, in slice order.
fn assemble(
    work: Vec<SliceWork>,
    params: &StackParams,
    threads: usize,
) -> Result<Extraction, ImagingError> {
    let slices = work.len();
    let mut out = Extraction {
        muscle: Vec::new(),
        bone: Vec::new(),
        report: StackReport { slices: Vec::new(), threads, wall_time: Duration::ZERO },
    };
    let mut previous: Option<(f64, f64)> = None;
    for (index, w) in work.into_iter().enumerate() {
        let z = params.z0 + index as f64 * params.slice_thickness;
        let kept: Vec<usize> = (0..w.contours.len())
            .filter(|&k| w.contours[k].pixels.len() >= params.min_contour_px)
            .collect();
        let chosen = choose(&w.contours, &kept, params.selection, previous);
        let discarded = match (chosen, w.muscle_pixels, w.contours.len()) {
            (Some(_), _, _) => None,
            (None, 0, _) => Some(Discard::NoMusclePixels),
            (None, _, 0) => Some(Discard::RemovedByMorphology),
            (None, _, _) => Some(Discard::AllContoursShort {
                longest: w.contours.iter().map(|c| c.pixels.len()).max().unwrap_or(0),
                min: params.min_contour_px,
            }),
        };
        if let Some(k) = chosen {
            previous = Some(pixel_mean(&w.contours[k]));
            out.muscle.push(to_mm(index, z, &w.contours[k], params));
        }
        if let Some(b) = &w.bone {
            out.bone.push(to_mm(index, z, b, params));
        }
        out.report.slices.push(SliceReport {
            index,
            z,
            muscle_pixels: w.muscle_pixels,
            bone_pixels: w.bone_pixels,
            contour_lengths: w.contours.iter().map(|c| c.pixels.len()).collect(),
            chosen,
            discarded,
            bone_contour_length: w.bone.as_ref().map(|b| b.pixels.len()),
            time: w.time,
        });
    }
    if out.muscle.is_empty() {
        let longest = out.report.slices.iter().flat_map(|s| s.contour_lengths.iter()).max();
        return Err(ImagingError::AllSlicesDiscarded {
            slices,
            longest: longest.copied().unwrap_or(0),
            min: params.min_contour_px,
        });
    }
    Ok(out)
}

/// Validates the stack and the parameters; returns the pixel window to process.
fn check_input(images: &[RgbImage], params: &StackParams) -> Result<Window, ImagingError> {
    let first = images.first().ok_or(ImagingError::NoImages)?;
    let (width, height) = (first.width(), first.height());
    for (index, image) in images.iter().enumerate() {
        if (image.width(), image.height()) != (width, height) {
            return Err(ImagingError::ImageSizeMismatch {
                index,
                size: (image.width(), image.height()),
                expected: (width, height),
            });
        }
    }
    let invalid = |field, value: f64, reason| ImagingError::InvalidParams {
        field,
        value: value.to_string(),
        reason,
    };
    if !(params.pixel_size.is_finite() && params.pixel_size > 0.0) {
        return Err(invalid("pixel_size", params.pixel_size, "must be finite and > 0"));
    }
    if !(params.slice_thickness.is_finite() && params.slice_thickness > 0.0) {
        return Err(invalid("slice_thickness", params.slice_thickness, "must be finite and > 0"));
    }
    for (field, v) in
        [("z0", params.z0), ("origin[0]", params.origin[0]), ("origin[1]", params.origin[1])]
    {
        if !v.is_finite() {
            return Err(invalid(field, v, "must be finite"));
        }
    }
    for (field, range) in [("muscle", params.muscle), ("bone", params.bone)] {
        if let Some(channel) = range.empty_channel() {
            return Err(ImagingError::InvalidParams {
                field,
                value: format!("{channel} channel of {range:?}"),
                reason: "a channel's lower bound exceeds its upper bound",
            });
        }
    }
    let crop = params.crop.unwrap_or(Window { x0: 0, y0: 0, x1: width, y1: height });
    if crop.x0 >= crop.x1 || crop.y0 >= crop.y1 || crop.x1 > width || crop.y1 > height {
        return Err(ImagingError::CropOutside { crop, width, height });
    }
    Ok(crop)
}

/// What one slice yields before the (sequential) selection.
struct SliceWork {
    muscle_pixels: usize,
    bone_pixels: usize,
    /// Muscle contours in full-image pixel coordinates, raster order.
    contours: Vec<PixelContour>,
    /// The bone contour with the most region pixels among those long enough.
    bone: Option<PixelContour>,
    time: Duration,
}

fn process_slice(image: &RgbImage, window: Window, params: &StackParams) -> SliceWork {
    let started = Instant::now();
    let k = params.morphology_iterations;
    let segment = |range: &RgbRange| {
        let mask = raster::classify(image, range, window);
        let count = mask.count();
        let cleaned = raster::open(&raster::close(&mask, k), k);
        let mut contours = contour::trace_outer_contours(&cleaned);
        for c in &mut contours {
            for p in &mut c.pixels {
                *p = (p.0 + window.x0, p.1 + window.y0);
            }
        }
        (count, contours)
    };
    let (muscle_pixels, contours) = segment(&params.muscle);
    let (bone_pixels, bones) = segment(&params.bone);
    let bone = bones.into_iter().filter(|c| c.pixels.len() >= params.min_contour_px).fold(
        None,
        |best: Option<PixelContour>, c| match best {
            Some(b) if b.region_pixels >= c.region_pixels => Some(b),
            _ => Some(c),
        },
    );
    SliceWork { muscle_pixels, bone_pixels, contours, bone, time: started.elapsed() }
}

/// The selection rule over the contours `kept` (indices into `contours`, raster order).
fn choose(
    contours: &[PixelContour],
    kept: &[usize],
    selection: ContourSelection,
    previous: Option<(f64, f64)>,
) -> Option<usize> {
    // Keys are maximized; `max_by` keeps the last maximum, so iterate in reverse raster order
    // to let the first contour win ties.
    let best = |key: &dyn Fn(&PixelContour) -> (f64, f64)| {
        kept.iter().rev().copied().max_by(|&a, &b| {
            let (ka, kb) = (key(&contours[a]), key(&contours[b]));
            ka.partial_cmp(&kb).unwrap_or(std::cmp::Ordering::Equal)
        })
    };
    let area = |c: &PixelContour| c.region_pixels as f64;
    match (selection, previous) {
        (ContourSelection::UpperRight, _) => best(&|c| {
            let (col, row) = pixel_mean(c);
            (col - row, area(c))
        }),
        (ContourSelection::NearestToPrevious, Some((pc, pr))) => best(&|c| {
            let (col, row) = pixel_mean(c);
            (-((col - pc).powi(2) + (row - pr).powi(2)), area(c))
        }),
        (ContourSelection::Largest | ContourSelection::NearestToPrevious, _) => {
            best(&|c| (area(c), 0.0))
        }
    }
}

/// Mean (column, row) of a contour's boundary pixels.
fn pixel_mean(c: &PixelContour) -> (f64, f64) {
    let n = c.pixels.len() as f64;
    let (sc, sr) = c.pixels.iter().fold((0.0, 0.0), |(a, b), p| (a + p.0 as f64, b + p.1 as f64));
    (sc / n, sr / n)
}

/// Pixel centres to mm (module convention), counter-clockwise.
fn to_mm(index: usize, z: f64, c: &PixelContour, params: &StackParams) -> SliceContour {
    let [ox, oy] = params.origin;
    let h = params.pixel_size;
    let mut points: Vec<Point2> = c
        .pixels
        .iter()
        .map(|&(col, row)| Point2::new(ox + col as f64 * h, oy - row as f64 * h))
        .collect();
    if polygon_area(&points) < 0.0 {
        points.reverse();
    }
    SliceContour { index, z, points }
}

/// `f` over `items` on `threads` scoped threads (dynamic: each takes the next unclaimed
/// item), results in item order whatever the schedule.
fn par_map<T: Sync, R: Send>(
    items: &[T],
    threads: usize,
    f: impl Fn(usize, &T) -> R + Sync,
) -> Vec<R> {
    if threads <= 1 {
        return items.iter().enumerate().map(|(i, t)| f(i, t)).collect();
    }
    let next = AtomicUsize::new(0);
    let worker = || {
        let mut done = Vec::new();
        loop {
            let i = next.fetch_add(1, Ordering::Relaxed);
            if i >= items.len() {
                return done;
            }
            done.push((i, f(i, &items[i])));
        }
    };
    let mut all: Vec<(usize, R)> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads).map(|_| s.spawn(worker)).collect();
        let mut all = Vec::with_capacity(items.len());
        for h in handles {
            // A panicking worker is a bug; re-raise it on the caller's thread.
            all.extend(h.join().unwrap_or_else(|e| std::panic::resume_unwind(e)));
        }
        all
    });
    all.sort_by_key(|(i, _)| *i);
    all.into_iter().map(|(_, r)| r).collect()
}

#[cfg(test)]
mod tests;
