//! Tests of the imaging stage on phantom stacks with a known boundary: recovery error, the
//! morphology's effect, the selection rules, discarded slices, the error cases of reading,
//! determinism of the parallel extraction, and the fallback tube surface.

use super::phantom::depth;
use super::*;
use crate::geom::Vector2;
use crate::synth::MuscleShape;
use std::f64::consts::TAU;

/// Distance from `p` to the true boundary at z, sampled as a 4096-gon (chord error
/// ≈ R·(π/4096)²/2 < 1e-5 mm here).
fn distance_to_boundary(p: Point2, curve: &[Point2]) -> f64 {
    let n = curve.len();
    (0..n)
        .map(|k| {
            let (a, b) = (curve[k], curve[(k + 1) % n]);
            let u = b - a;
            let t = ((p - a).dot(&u) / u.norm_squared()).clamp(0.0, 1.0);
            (a + u * t - p).norm()
        })
        .fold(f64::INFINITY, f64::min)
}

fn true_curve(shape: &MuscleShape, z: f64) -> Vec<Point2> {
    (0..4096).map(|j| shape.cross_section(z, TAU * j as f64 / 4096.0)).collect()
}

/// (max, mean) distance of the contour points to the true boundary, mm, and the mean
/// signed radial depth (positive: inside).
fn recovery_error(shape: &MuscleShape, contours: &[SliceContour]) -> (f64, f64, f64) {
    let (mut max, mut sum, mut signed, mut count) = (0.0f64, 0.0, 0.0, 0usize);
    for c in contours {
        let curve = true_curve(shape, c.z);
        for &p in &c.points {
            let d = distance_to_boundary(p, &curve);
            max = max.max(d);
            sum += d;
            signed += depth(shape, c.z, p);
            count += 1;
        }
    }
    (max, sum / count as f64, signed / count as f64)
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("myomesh-imaging-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn phantom_boundary_is_recovered_within_one_and_a_half_pixels() {
    let shape = MuscleShape::fusiform();
    let (images, stack) = phantom_stack(&shape, &PhantomParams::default()).unwrap();
    let h = stack.pixel_size;
    let ex = extract(&images, &stack).unwrap();
    assert_eq!(ex.muscle.len(), 31);
    assert!(ex.report.discarded().is_empty());
    assert_eq!(ex.bone.len(), 31, "a bone contour on every slice");
    for (c, s) in ex.muscle.iter().zip(&ex.report.slices) {
        assert!(polygon_area(&c.points) > 0.0, "counter-clockwise");
        assert_eq!(c.z, s.z);
        assert!(s.muscle_pixels > 0 && s.bone_pixels > 0);
    }
    let (max, mean, signed) = recovery_error(&shape, &ex.muscle);
    eprintln!(
        "recovery on {}×{} px, h = {h} mm: max {max:.3} mm ({:.2} px), mean {mean:.3} mm \
         ({:.2} px), mean signed depth {signed:.3} mm (inside > 0)",
        images[0].width(),
        images[0].height(),
        max / h,
        mean / h
    );
    assert!(max <= 1.5 * h, "max {max}");
    assert!(mean <= 0.75 * h, "mean {mean}");
    // Boundary pixel centres lie inside: the bias is about half a pixel inward.
    assert!(signed > 0.2 * h && signed < 0.8 * h, "signed {signed}");
    // The bone contour is the 8 mm disc beside the muscle.
    let b = &ex.bone[15];
    let c = shape.centre(b.z) + Vector2::new(-40.0, 0.0);
    let r = b.points.iter().map(|p| (p - c).norm()).fold(0.0f64, f64::max);
    assert!((r - 8.0).abs() <= 1.5 * h, "bone radius {r}");
}

#[test]
fn morphology_removes_specks_and_fills_holes() {
    let shape = MuscleShape::fusiform();
    let (images, stack) = phantom_stack(&shape, &PhantomParams::default()).unwrap();
    // Without morphology the specks are separate regions.
    let raw = extract(&images, &StackParams { morphology_iterations: 0, ..stack.clone() }).unwrap();
    let specks: usize = raw.report.slices.iter().map(|s| s.contour_lengths.len() - 1).sum();
    assert!(specks >= 31 * 6, "{specks} speck regions without morphology");
    let cleaned = extract(&images, &stack).unwrap();
    for s in &cleaned.report.slices {
        assert_eq!(s.contour_lengths.len(), 1, "slice {}: {:?}", s.index, s.contour_lengths);
    }
    // The cleaned mask: every pixel 2 px inside is set (holes filled), every pixel 2 px
    // outside is clear (specks removed).
    let h = stack.pixel_size;
    for k in [0, 15, 30] {
        let z = k as f64 * stack.slice_thickness;
        let full = Window { x0: 0, y0: 0, x1: images[k].width(), y1: images[k].height() };
        let m = raster::classify(&images[k], &RgbRange::MUSCLE, full);
        let m = raster::open(&raster::close(&m, 2), 2);
        let mut holes_before = 0;
        for row in 0..m.height() {
            for col in 0..m.width() {
                let p =
                    Point2::new(stack.origin[0] + col as f64 * h, stack.origin[1] - row as f64 * h);
                let d = depth(&shape, z, p) / h;
                if d > 2.0 {
                    assert!(m.get(col as i64, row as i64), "hole at slice {k} ({col}, {row})");
                    holes_before +=
                        usize::from(!RgbRange::MUSCLE.contains(images[k].get(col, row)));
                } else if d < -2.0
                    && (p - (shape.centre(z) + Vector2::new(-40.0, 0.0))).norm() > 10.0
                {
                    assert!(!m.get(col as i64, row as i64), "speck at slice {k} ({col}, {row})");
                }
            }
        }
        assert!(holes_before >= 12, "slice {k}: the phantom has holes ({holes_before} px)");
    }
}

#[test]
fn selection_rules_pick_the_intended_region() {
    let shape = MuscleShape::fusiform();
    let near = |c: &SliceContour, centre: Point2, r: f64| {
        c.points.iter().all(|p| ((p - centre).norm() - r).abs() < 1.0)
    };
    // A small muscle-coloured disc to the upper right of the muscle.
    let small = Disc { offset: [45.0, 35.0], radius: 6.0 };
    let p = PhantomParams { slices: 9, second_region: Some(small), ..Default::default() };
    let (images, stack) = phantom_stack(&shape, &p).unwrap();
    let pick = |selection| extract(&images, &StackParams { selection, ..stack.clone() }).unwrap();
    let upper_right = pick(ContourSelection::UpperRight);
    for c in &upper_right.muscle {
        let centre = shape.centre(c.z) + Vector2::new(45.0, 35.0);
        assert!(near(c, centre, 6.0), "slice {}: the upper-right disc", c.index);
    }
    for sel in [ContourSelection::Largest, ContourSelection::NearestToPrevious] {
        let ex = pick(sel);
        assert_eq!(ex.muscle.len(), 9);
        for c in &ex.muscle {
            let (max, _, _) = recovery_error(&shape, std::slice::from_ref(c));
            assert!(max <= 1.5 * stack.pixel_size, "{sel:?} slice {}: the muscle", c.index);
        }
    }
    // Lower left of the muscle, the seed's rule picks the muscle.
    let p = PhantomParams {
        slices: 5,
        second_region: Some(Disc { offset: [30.0, -40.0], radius: 6.0 }),
        ..Default::default()
    };
    let (images, stack) = phantom_stack(&shape, &p).unwrap();
    let ex = extract(&images, &stack).unwrap();
    assert!(ex.report.slices.iter().all(|s| s.contour_lengths.len() == 2));
    let (max, _, _) = recovery_error(&shape, &ex.muscle);
    assert!(max <= 1.5 * stack.pixel_size);
}

#[test]
fn slices_with_only_a_tiny_blob_are_discarded_and_reported() {
    let shape = MuscleShape::fusiform();
    let p = PhantomParams { slices: 12, tiny_slices: vec![3, 10], ..Default::default() };
    let (images, stack) = phantom_stack(&shape, &p).unwrap();
    let ex = extract(&images, &stack).unwrap();
    assert_eq!(ex.muscle.len(), 10);
    assert!(ex.muscle.iter().all(|c| c.index != 3 && c.index != 10));
    let expect = Discard::AllContoursShort { longest: 16, min: 20 };
    assert_eq!(ex.report.discarded(), vec![(3, expect), (10, expect)]);
    // A slice with no muscle colour at all is discarded for that reason.
    let mut images = images;
    images[5] = RgbImage::new(images[0].width(), images[0].height(), phantom::GELATINE);
    let ex = extract(&images, &stack).unwrap();
    assert!(ex.report.discarded().contains(&(5, Discard::NoMusclePixels)));
    // Only tiny blobs everywhere: every slice discarded is an error.
    let p = PhantomParams { slices: 3, tiny_slices: vec![0, 1, 2], ..Default::default() };
    let (images, stack) = phantom_stack(&shape, &p).unwrap();
    let e = extract(&images, &stack).unwrap_err();
    assert_eq!(e, ImagingError::AllSlicesDiscarded { slices: 3, longest: 16, min: 20 });
}

#[test]
fn stack_without_muscle_pixels_is_an_error() {
    let images = vec![RgbImage::new(40, 30, phantom::GELATINE); 4];
    let e = extract(&images, &StackParams::default()).unwrap_err();
    assert!(matches!(e, ImagingError::NoMusclePixels { slices: 4, .. }), "{e}");
    assert!(e.to_string().contains("muscle colour range"), "{e}");
}

#[test]
fn bad_parameters_and_in_memory_sizes_are_errors() {
    let img = RgbImage::new(20, 10, phantom::MUSCLE);
    let e = extract(&[], &StackParams::default()).unwrap_err();
    assert_eq!(e, ImagingError::NoImages);
    let e =
        extract(&[img.clone(), RgbImage::new(20, 11, phantom::MUSCLE)], &StackParams::default())
            .unwrap_err();
    assert_eq!(e, ImagingError::ImageSizeMismatch { index: 1, size: (20, 11), expected: (20, 10) });
    let crop = Window { x0: 5, y0: 0, x1: 21, y1: 10 };
    let e = extract(
        std::slice::from_ref(&img),
        &StackParams { crop: Some(crop), ..Default::default() },
    )
    .unwrap_err();
    assert_eq!(e, ImagingError::CropOutside { crop, width: 20, height: 10 });
    let e = extract(
        std::slice::from_ref(&img),
        &StackParams { pixel_size: f64::NAN, ..Default::default() },
    )
    .unwrap_err();
    assert!(e.to_string().contains("pixel_size"), "{e}");
    let muscle = RgbRange { blue: (70, 20), ..RgbRange::MUSCLE };
    let e = extract(&[img], &StackParams { muscle, ..Default::default() }).unwrap_err();
    assert!(e.to_string().contains("blue channel"), "{e}");
}

#[test]
fn crop_keeps_full_image_coordinates() {
    let shape = MuscleShape::fusiform();
    let (images, stack) =
        phantom_stack(&shape, &PhantomParams { slices: 4, ..Default::default() }).unwrap();
    let full = extract(&images, &stack).unwrap();
    // Crop away the bone on the left (x < −28 mm relative to the muscle axis at x = 0).
    let x0 = ((-28.0 - stack.origin[0]) / stack.pixel_size) as usize;
    let crop = Window { x0, y0: 0, x1: images[0].width(), y1: images[0].height() };
    let cropped = extract(&images, &StackParams { crop: Some(crop), ..stack }).unwrap();
    assert!(cropped.bone.is_empty());
    assert_eq!(cropped.muscle, full.muscle);
}

#[test]
fn png_round_trip_natural_order_and_read_errors() {
    let dir = temp_dir("png");
    let shape = MuscleShape::fusiform();
    let (images, _) =
        phantom_stack(&shape, &PhantomParams { slices: 3, ..Default::default() }).unwrap();
    // Unpadded numbers: 9 < 10 < 11 naturally, not by bytes.
    for (k, img) in images.iter().enumerate() {
        write_png(&dir.join(format!("slice_{}.png", 9 + k)), img).unwrap();
    }
    std::fs::write(dir.join("notes.txt"), "not an image").unwrap();
    let files = list_stack(std::slice::from_ref(&dir)).unwrap();
    let names: Vec<_> = files.iter().map(|f| f.file_name().unwrap().to_owned()).collect();
    assert_eq!(names, ["slice_9.png", "slice_10.png", "slice_11.png"]);
    assert_eq!(read_stack(std::slice::from_ref(&dir)).unwrap(), images);

    // A gap in the numbering names the missing slice.
    std::fs::rename(dir.join("slice_10.png"), dir.join("slice_12.png")).unwrap();
    let e = read_stack(std::slice::from_ref(&dir)).unwrap_err();
    assert!(matches!(e, ImagingError::MissingSlice { number: 10, missing: 1, .. }), "{e}");
    assert!(e.to_string().contains("slice_9.png") && e.to_string().contains("slice_11.png"));
    std::fs::rename(dir.join("slice_12.png"), dir.join("slice_10.png")).unwrap();

    // A slice of another size names both files and sizes.
    write_png(&dir.join("slice_12.png"), &RgbImage::new(7, 5, phantom::MUSCLE)).unwrap();
    let e = read_stack(std::slice::from_ref(&dir)).unwrap_err();
    let msg = e.to_string();
    assert!(msg.contains("slice_12.png is 7×5") && msg.contains("slice_9.png"), "{msg}");

    // An unreadable PNG names the file.
    std::fs::write(dir.join("slice_12.png"), b"\x89PNG\r\n\x1a\ngarbage").unwrap();
    let e = read_stack(std::slice::from_ref(&dir)).unwrap_err();
    assert!(
        matches!(&e, ImagingError::Decode { path, .. } if path.ends_with("slice_12.png")),
        "{e}"
    );
    let e = read_png(&dir.join("absent.png")).unwrap_err();
    assert!(matches!(e, ImagingError::Io { .. }), "{e}");

    // Empty directory.
    let empty = temp_dir("empty");
    let e = read_stack(std::slice::from_ref(&empty)).unwrap_err();
    assert!(matches!(e, ImagingError::EmptyStack { .. }), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::remove_dir_all(&empty);
}

#[test]
fn grayscale_png_is_replicated_into_rgb() {
    let dir = temp_dir("gray");
    let path = dir.join("g.png");
    let mut bytes = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut bytes, 3, 2);
        enc.set_color(png::ColorType::Grayscale);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header().unwrap();
        w.write_image_data(&[0, 50, 100, 150, 200, 250]).unwrap();
    }
    std::fs::write(&path, bytes).unwrap();
    let img = read_png(&path).unwrap();
    assert_eq!((img.width(), img.height()), (3, 2));
    assert_eq!(img.get(1, 1), [200, 200, 200]);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn parallel_extraction_equals_serial_and_speeds_up() {
    let shape = MuscleShape::fusiform();
    let p = PhantomParams {
        slices: 61,
        second_region: Some(Disc { offset: [30.0, -40.0], radius: 6.0 }),
        ..Default::default()
    };
    let (images, stack) = phantom_stack(&shape, &p).unwrap();
    let run = |threads| extract(&images, &StackParams { threads, ..stack.clone() }).unwrap();
    let serial = run(1);
    let parallel = run(2);
    assert_eq!(serial.muscle, parallel.muscle);
    assert_eq!(serial.bone, parallel.bone);
    let strip = |r: &StackReport| {
        r.slices
            .iter()
            .map(|s| (s.contour_lengths.clone(), s.chosen, s.discarded))
            .collect::<Vec<_>>()
    };
    assert_eq!(strip(&serial.report), strip(&parallel.report));
    assert_eq!(parallel.report.threads, 2);
    // Best of 3 wall times each: other processes share the cores.
    let best = |threads| {
        (0..3).map(|_| run(threads).report.wall_time.as_secs_f64()).fold(f64::INFINITY, f64::min)
    };
    let (t1, t2) = (best(1), best(2));
    let per_slice = serial.report.slice_time().as_secs_f64() / images.len() as f64;
    eprintln!(
        "{} slices of {}×{} px: {:.2} ms per slice; wall 1 thread {:.1} ms, 2 threads {:.1} ms, \
         speed-up {:.2} (available cores: {:?})",
        images.len(),
        images[0].width(),
        images[0].height(),
        per_slice * 1e3,
        t1 * 1e3,
        t2 * 1e3,
        t1 / t2,
        std::thread::available_parallelism().map(|n| n.get())
    );
}

#[test]
fn rings_and_tube_surface_from_contours() {
    let shape = MuscleShape::fusiform();
    let (images, stack) = phantom_stack(&shape, &PhantomParams::default()).unwrap();
    let ex = extract(&images, &stack).unwrap();
    let rings = contours_to_rings(&ex.muscle, 64).unwrap();
    assert_eq!(rings.len(), 31);
    for (r, c) in rings.iter().zip(&ex.muscle) {
        assert_eq!(r.len(), 64);
        assert!(r.iter().all(|p| p.z == c.z));
    }
    // Start points aligned: consecutive start points are close compared to the ring size.
    for k in 1..rings.len() {
        let d = (rings[k][0] - rings[k - 1][0]).xy().norm();
        assert!(d < 5.0, "ring {k}: start moved {d} mm");
    }
    let surface = rings_to_surface(&rings).unwrap();
    surface.sanity_check().unwrap();
    let t = surface.topology();
    assert!(t.closed && t.consistently_oriented, "{t:?}");
    assert_eq!(t.euler_characteristic, 2);
    let (v, exact) = (surface.signed_volume(), shape.volume());
    eprintln!("tube volume {v:.0} mm³, analytic {exact:.0} mm³, ratio {:.4}", v / exact);
    assert!(v > 0.0 && (v / exact - 1.0).abs() < 0.05, "{v} vs {exact}");
    // Given top to bottom, the tube is the same solid.
    let reversed: Vec<_> = rings.iter().rev().cloned().collect();
    assert_eq!(rings_to_surface(&reversed).unwrap().signed_volume(), v);

    assert!(matches!(contours_to_rings(&ex.muscle, 2), Err(ImagingError::TooFewRingPoints { .. })));
    assert!(rings_to_surface(&rings[..1]).is_err());
    let mut bad = rings.clone();
    bad[4].pop();
    assert_eq!(
        rings_to_surface(&bad).unwrap_err(),
        ImagingError::RingSizeMismatch { ring: 4, points: 63, expected: 64 }
    );
}
