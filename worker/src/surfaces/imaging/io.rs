//! Reading a slice stack from PNG files and writing PNG images.
//!
//! Files are ordered naturally: by the file stem without its trailing number, then by that
//! number, then by name, so `slice_9.png` comes before `slice_10.png`. Consecutive files with
//! the same stem prefix must be numbered without gaps or repeats: a gap means a slice is
//! missing, which would silently stretch the muscle along z.

use super::ImagingError;
use super::raster::RgbImage;
use std::path::{Path, PathBuf};

/// The PNG files of a stack in slice order. Every input is a directory (all `*.png` files
/// directly inside it, case-insensitive extension) or a file; all are ordered together (see
/// the module). Errors: an unreadable directory, no files at all, a gap or a repeat in a
/// numbered sequence.
pub fn list_stack(inputs: &[PathBuf]) -> Result<Vec<PathBuf>, ImagingError> {
    let mut files = Vec::new();
    for input in inputs {
        if input.is_dir() {
            let entries = std::fs::read_dir(input).map_err(|e| io_error(input, &e))?;
            for entry in entries {
                let path = entry.map_err(|e| io_error(input, &e))?.path();
                let png = path
                    .extension()
                    .and_then(|e| e.to_str())
                    .is_some_and(|e| e.eq_ignore_ascii_case("png"));
                if png && path.is_file() {
                    files.push(path);
                }
            }
        } else {
            files.push(input.clone());
        }
    }
    if files.is_empty() {
        return Err(ImagingError::EmptyStack { inputs: inputs.to_vec() });
    }
    files.sort_by_cached_key(|p| sort_key(p));
    check_numbering(&files)?;
    Ok(files)
}

/// [`list_stack`], then every file decoded by [`read_png`]; all images must have the size of
/// the first.
pub fn read_stack(inputs: &[PathBuf]) -> Result<Vec<RgbImage>, ImagingError> {
    let files = list_stack(inputs)?;
    let mut images: Vec<RgbImage> = Vec::with_capacity(files.len());
    for path in &files {
        let image = read_png(path)?;
        let first_size =
            images.first().map_or((image.width(), image.height()), |f| (f.width(), f.height()));
        if first_size != (image.width(), image.height()) {
            return Err(ImagingError::SizeMismatch {
                first: files[0].clone(),
                first_size,
                path: path.clone(),
                size: (image.width(), image.height()),
            });
        }
        images.push(image);
    }
    Ok(images)
}

/// Decodes one PNG into 8-bit RGB. Grayscale is replicated into the three channels, a
/// palette is expanded, 16-bit samples are reduced to their high byte, and alpha is dropped
/// (the colour is classified as stored).
pub fn read_png(path: &Path) -> Result<RgbImage, ImagingError> {
    let file = std::fs::File::open(path).map_err(|e| io_error(path, &e))?;
    let decode = |e: png::DecodingError| ImagingError::Decode {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let mut decoder = png::Decoder::new(std::io::BufReader::new(file));
    decoder.set_transformations(png::Transformations::normalize_to_color8());
    let mut reader = decoder.read_info().map_err(decode)?;
    let size = reader.output_buffer_size().ok_or_else(|| ImagingError::Decode {
        path: path.to_path_buf(),
        message: "the image is too large for this platform".into(),
    })?;
    let mut buf = vec![0; size];
    let info = reader.next_frame(&mut buf).map_err(decode)?;
    let (color, depth) = reader.output_color_type();
    let samples = match color {
        png::ColorType::Grayscale => 1,
        png::ColorType::GrayscaleAlpha => 2,
        png::ColorType::Rgb => 3,
        png::ColorType::Rgba => 4,
        png::ColorType::Indexed => 0,
    };
    if depth != png::BitDepth::Eight || samples == 0 {
        return Err(ImagingError::UnsupportedFormat {
            path: path.to_path_buf(),
            format: format!("{color:?} with {depth:?} bit samples"),
        });
    }
    let (w, h) = (info.width as usize, info.height as usize);
    let mut data = Vec::with_capacity(3 * w * h);
    for row in buf[..info.buffer_size()].chunks_exact(info.line_size).take(h) {
        for px in row[..w * samples].chunks_exact(samples) {
            match samples {
                1 | 2 => data.extend_from_slice(&[px[0]; 3]),
                _ => data.extend_from_slice(&px[..3]),
            }
        }
    }
    RgbImage::from_raw(w, h, data).ok_or_else(|| ImagingError::Decode {
        path: path.to_path_buf(),
        message: "the decoded frame is shorter than its header says".into(),
    })
}

/// Writes `image` as an 8-bit RGB PNG, atomically (a temporary file renamed when complete).
pub fn write_png(path: &Path, image: &RgbImage) -> Result<(), ImagingError> {
    let encode = |message: String| ImagingError::Encode { path: path.to_path_buf(), message };
    let (w, h) = (image.width(), image.height());
    let (Ok(w32), Ok(h32)) = (u32::try_from(w), u32::try_from(h)) else {
        return Err(encode(format!("{w} × {h} pixels exceed the PNG size limit")));
    };
    let mut bytes = Vec::new();
    {
        let mut encoder = png::Encoder::new(&mut bytes, w32, h32);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        let mut writer = encoder.write_header().map_err(|e| encode(e.to_string()))?;
        writer.write_image_data(image.data()).map_err(|e| encode(e.to_string()))?;
        writer.finish().map_err(|e| encode(e.to_string()))?;
    }
    myomesh_proto::atomic::write_file(path, &bytes).map_err(|e| io_error(path, &e))
}

fn io_error(path: &Path, e: &std::io::Error) -> ImagingError {
    ImagingError::Io { path: path.to_path_buf(), message: e.to_string() }
}

/// (stem without its trailing digits, the trailing number, file name).
fn sort_key(path: &Path) -> (String, Option<u64>, String) {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let (prefix, number) = split_number(path);
    (prefix, number, name)
}

fn split_number(path: &Path) -> (String, Option<u64>) {
    let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let digits = stem.chars().rev().take_while(|c| c.is_ascii_digit()).count();
    let (prefix, number) = stem.split_at(stem.len() - digits);
    (prefix.to_string(), number.parse().ok())
}

/// Consecutive files with the same prefix and a number must count up by one.
fn check_numbering(files: &[PathBuf]) -> Result<(), ImagingError> {
    for pair in files.windows(2) {
        let (pa, na) = split_number(&pair[0]);
        let (pb, nb) = split_number(&pair[1]);
        let (Some(a), Some(b)) = (na, nb) else { continue };
        if pa != pb {
            continue;
        }
        if b == a {
            return Err(ImagingError::DuplicateSlice {
                number: a,
                first: pair[0].clone(),
                second: pair[1].clone(),
            });
        }
        if b > a + 1 {
            return Err(ImagingError::MissingSlice {
                number: a + 1,
                missing: b - a - 1,
                before: pair[0].clone(),
                after: pair[1].clone(),
            });
        }
    }
    Ok(())
}
