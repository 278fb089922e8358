//! Photos into the capture's `images/`: upright (the EXIF orientation applied to the pixels,
//! which COLMAP ignores), at most `max_size` pixels on the long side, under their own names;
//! HEIC through Debian's `heif-convert`. What the EXIF says about the camera groups the
//! photos into COLMAP cameras.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use image::{DynamicImage, ImageDecoder, ImageReader, metadata::Orientation};
use serde::{Deserialize, Serialize};

use crate::ProcessError;

/// One image of the capture, as it was made.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PreparedImage {
    /// Its file name in `images/`.
    pub name: String,
    /// Where it came from.
    pub source: PathBuf,
    /// The video frame it is, for frames of a video.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frame: Option<u64>,
    /// Width in pixels, as written.
    pub width: u32,
    /// Height in pixels, as written.
    pub height: u32,
    /// The camera it shares with others: a video, or photos of one size and EXIF camera.
    pub camera: String,
    /// The focal length in pixels the EXIF implies (35 mm equivalent), if it says.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub focal_px: Option<f64>,
    /// The sharpness measure (`nerf check`'s) of a video frame, among its window's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sharpness: Option<f64>,
    /// What was done to it: `copied`, `resized`, `rotated`, `converted`, `frame`.
    pub done: Vec<String>,
}

/// The EXIF facts a photo's camera is known by.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ExifCamera {
    /// Make and model (`Apple iPhone 13`), if given.
    pub model: Option<String>,
    /// The 35 mm equivalent focal length in mm, if given.
    pub focal_35mm: Option<f64>,
}

/// Reads make, model and the 35 mm focal length from raw EXIF bytes (as a decoder returns
/// them); empty for anything unreadable.
pub fn exif_camera(raw: &[u8]) -> ExifCamera {
    let Ok(exif) = exif::Reader::new().read_raw(raw.to_vec()) else {
        return ExifCamera::default();
    };
    let text = |tag| match &exif.get_field(tag, exif::In::PRIMARY)?.value {
        exif::Value::Ascii(parts) => parts
            .iter()
            .map(|p| {
                String::from_utf8_lossy(p)
                    .trim_matches(['\0', ' '])
                    .to_string()
            })
            .find(|s| !s.is_empty()),
        _ => None,
    };
    let model = match (text(exif::Tag::Make), text(exif::Tag::Model)) {
        (Some(make), Some(model)) if model.starts_with(&make) => Some(model),
        (Some(make), Some(model)) => Some(format!("{make} {model}")),
        (a, b) => a.or(b),
    };
    let focal_35mm = exif
        .get_field(exif::Tag::FocalLengthIn35mmFilm, exif::In::PRIMARY)
        .and_then(|f| f.value.get_uint(0))
        .map(f64::from)
        .filter(|f| *f > 0.0);
    ExifCamera { model, focal_35mm }
}

/// The size at most `max_size` on the long side (never enlarged).
pub fn fit(width: u32, height: u32, max_size: u32) -> (u32, u32) {
    let long = width.max(height);
    if max_size == 0 || long <= max_size {
        return (width, height);
    }
    let s = f64::from(max_size) / f64::from(long);
    let scale = |v: u32| ((f64::from(v) * s).round() as u32).max(1);
    (scale(width), scale(height))
}

/// The name a photo gets in `images/`: its own, with `.jpg` for formats COLMAP and the
/// loaders may not read.
pub fn output_name(source: &Path) -> String {
    let name = source
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "image".into());
    let ext = crate::inputs::is_photo(source).then(|| {
        source
            .extension()
            .map(|e| e.to_string_lossy().to_ascii_lowercase())
            .unwrap_or_default()
    });
    match ext.as_deref() {
        Some("jpg" | "jpeg" | "png") => name,
        _ => {
            let stem = source
                .file_stem()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_else(|| "image".into());
            format!("{stem}.jpg")
        }
    }
}

/// Decodes a photo with its orientation and EXIF camera.
fn decode(path: &Path) -> Result<(DynamicImage, Orientation, ExifCamera), String> {
    let reader = ImageReader::open(path)
        .map_err(|e| e.to_string())?
        .with_guessed_format()
        .map_err(|e| e.to_string())?;
    let mut decoder = reader.into_decoder().map_err(|e| e.to_string())?;
    let orientation = decoder.orientation().unwrap_or(Orientation::NoTransforms);
    let camera = decoder
        .exif_metadata()
        .ok()
        .flatten()
        .map(|raw| exif_camera(&raw))
        .unwrap_or_default();
    let image = DynamicImage::from_decoder(decoder).map_err(|e| e.to_string())?;
    Ok((image, orientation, camera))
}

/// Converts a HEIC/HEIF photo to a JPEG in `scratch` with `heif-convert`.
fn convert_heic(source: &Path, scratch: &Path) -> Result<PathBuf, ProcessError> {
    let out = scratch.join(format!(
        "{}.jpg",
        source.file_stem().unwrap_or_default().to_string_lossy()
    ));
    let status = Command::new("heif-convert")
        .args(["-q", "95"])
        .arg(source)
        .arg(&out)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .output();
    match status {
        Ok(o) if o.status.success() && out.is_file() => Ok(out),
        Ok(o) => Err(ProcessError::input(
            source,
            format!(
                "heif-convert could not read it: {}",
                String::from_utf8_lossy(&o.stderr).trim()
            ),
        )),
        Err(e) => Err(ProcessError::MissingProgram {
            program: "heif-convert".into(),
            why: format!("{e}; it converts HEIC/HEIF photos"),
            package: "libheif-examples",
            hint: ", or convert the photos to JPEG first",
        }),
    }
}

/// Writes `source` into `images` as [`output_name`], upright and fitted to `max_size`;
/// byte-copied when nothing needs changing (its EXIF then still tells COLMAP the focal
/// length). `scratch` holds HEIC conversions.
///
/// # Errors
/// [`ProcessError::Input`] for a photo that cannot be decoded (naming it),
/// [`ProcessError::MissingProgram`] for HEIC without `heif-convert`, [`ProcessError::Io`].
pub fn prepare_photo(
    source: &Path,
    images: &Path,
    scratch: &Path,
    max_size: u32,
) -> Result<PreparedImage, ProcessError> {
    let ext = source
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    let mut done = Vec::new();
    let readable = if ext == "heic" || ext == "heif" {
        done.push("converted".to_string());
        convert_heic(source, scratch)?
    } else {
        source.to_path_buf()
    };
    let (mut image, orientation, camera) = decode(&readable)
        .map_err(|e| ProcessError::input(source, format!("not a readable image: {e}")))?;
    let name = output_name(source);
    let dest = images.join(&name);
    let (w, h) = fit(image.width(), image.height(), max_size);
    let rotate = orientation != Orientation::NoTransforms;
    let resize = (w, h) != (image.width(), image.height());
    if !rotate && !resize && done.is_empty() && matches!(ext.as_str(), "jpg" | "jpeg" | "png") {
        std::fs::copy(source, &dest).map_err(|e| ProcessError::io(&dest, e))?;
        done.push("copied".into());
    } else {
        if rotate {
            image.apply_orientation(orientation);
            done.push("rotated".into());
        }
        let (w, h) = fit(image.width(), image.height(), max_size);
        if (w, h) != (image.width(), image.height()) {
            image = image.resize_exact(w, h, image::imageops::FilterType::Lanczos3);
            done.push("resized".into());
        }
        write_image(&image, &dest)?;
    }
    let (width, height) = image::image_dimensions(&dest)
        .map_err(|e| ProcessError::input(&dest, format!("written but not readable back: {e}")))?;
    // A 35 mm frame is 36 mm wide: the focal in pixels along the long side.
    let focal_px = camera
        .focal_35mm
        .map(|f| f / 36.0 * f64::from(width.max(height)));
    let model = camera.model.unwrap_or_else(|| "unknown camera".into());
    Ok(PreparedImage {
        name,
        source: source.to_path_buf(),
        frame: None,
        width,
        height,
        camera: format!("{model}, {width}x{height}"),
        focal_px,
        sharpness: None,
        done,
    })
}

/// Writes an image atomically: JPEG (quality 95) or PNG by `path`'s extension.
pub(crate) fn write_image(image: &DynamicImage, path: &Path) -> Result<(), ProcessError> {
    let png = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("png"));
    nerf_fs::write_with(path, |w| {
        let result = if png {
            image.write_to(w, image::ImageFormat::Png)
        } else {
            let rgb = image.to_rgb8();
            image::codecs::jpeg::JpegEncoder::new_with_quality(w, 95).encode_image(&rgb)
        };
        result.map_err(std::io::Error::other)
    })
    .map_err(|e| ProcessError::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fit_keeps_the_aspect_and_never_enlarges() {
        assert_eq!(fit(4000, 3000, 1600), (1600, 1200));
        assert_eq!(fit(3000, 4000, 1600), (1200, 1600));
        assert_eq!(fit(800, 600, 1600), (800, 600));
        assert_eq!(fit(800, 600, 0), (800, 600));
    }

    #[test]
    fn names_are_kept_and_odd_formats_become_jpeg() {
        assert_eq!(output_name(Path::new("a/IMG_1.JPG")), "IMG_1.JPG");
        assert_eq!(output_name(Path::new("a/x.png")), "x.png");
        assert_eq!(output_name(Path::new("a/IMG_2.HEIC")), "IMG_2.jpg");
        assert_eq!(output_name(Path::new("a/s.tiff")), "s.jpg");
    }

    #[test]
    fn a_corrupt_photo_is_named_and_nothing_is_written() {
        let dir = tempfile::tempdir().unwrap();
        let bad = dir.path().join("bad.jpg");
        std::fs::write(&bad, b"\xff\xd8\xff\xe0 not really a jpeg").unwrap();
        let images = dir.path().join("images");
        std::fs::create_dir(&images).unwrap();
        let e = prepare_photo(&bad, &images, dir.path(), 1600).unwrap_err();
        assert!(e.to_string().contains("bad.jpg"), "{e}");
        assert!(e.to_string().contains("not a readable image"), "{e}");
        assert_eq!(std::fs::read_dir(&images).unwrap().count(), 0);
    }

    #[test]
    fn large_photos_are_resized_small_ones_copied() {
        let dir = tempfile::tempdir().unwrap();
        let images = dir.path().join("images");
        std::fs::create_dir(&images).unwrap();
        let big = dir.path().join("big.png");
        DynamicImage::new_rgb8(300, 200).save(&big).unwrap();
        let p = prepare_photo(&big, &images, dir.path(), 150).unwrap();
        assert_eq!((p.width, p.height), (150, 100));
        assert_eq!(p.done, ["resized"]);
        let p = prepare_photo(&big, &images, dir.path(), 400).unwrap();
        assert_eq!((p.width, p.height), (300, 200));
        assert_eq!(p.done, ["copied"]);
        assert_eq!(p.camera, "unknown camera, 300x200");
    }
}
