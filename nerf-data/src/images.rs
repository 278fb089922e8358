//! Decoding images (in parallel, alpha kept beside the composited colours), downscaling,
//! and the bounds and splits that finish a loaded dataset.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

use ndarray::{Array2, Array3, ArrayView2, ArrayView3, Axis};
use nerf_colmap::ColmapError;
use rayon::prelude::*;

use crate::splits::holdout_splits;
use crate::{Dataset, LoadOptions, View};

/// Decodes one image as linear RGB in `[0, 1]`, compositing alpha on `background`.
///
/// # Errors
/// [`ColmapError::Io`] or [`ColmapError::Model`] naming the file.
pub fn read_image(path: &Path, background: [f32; 3]) -> Result<Array3<f32>, ColmapError> {
    Ok(read_image_alpha(path, background, false)?.0)
}

/// [`read_image`], and with `keep_alpha` the alpha channel (`H x W`, in `[0, 1]`) when the
/// file has one.
fn read_image_alpha(
    path: &Path,
    background: [f32; 3],
    keep_alpha: bool,
) -> Result<(Array3<f32>, Option<Array2<f32>>), ColmapError> {
    let img = image::open(path).map_err(|e| match e {
        image::ImageError::IoError(io) => ColmapError::io(path, io),
        other => ColmapError::Model {
            path: path.into(),
            message: format!("cannot decode image: {other}"),
        },
    })?;
    let has_alpha = keep_alpha && img.color().has_alpha();
    let rgba = img.to_rgba32f();
    let (w, h) = rgba.dimensions();
    let mut out = Array3::zeros((h as usize, w as usize, 3));
    let mut alpha = has_alpha.then(|| Array2::zeros((h as usize, w as usize)));
    for (x, y, p) in rgba.enumerate_pixels() {
        let a = p.0[3];
        for c in 0..3 {
            out[[y as usize, x as usize, c]] = p.0[c] * a + background[c] * (1.0 - a);
        }
        if let Some(alpha) = alpha.as_mut() {
            alpha[[y as usize, x as usize]] = a;
        }
    }
    Ok((out, alpha))
}

/// An alpha channel in `[0, 1]` box-averaged down by `factor` (as [`downscale_image`]) and
/// stored in 8 bits.
pub(crate) fn downscale_alpha(alpha: &ArrayView2<'_, f32>, factor: usize) -> Array2<u8> {
    let small = downscale_image(&alpha.view().insert_axis(Axis(2)), factor);
    alpha_bytes(&small.index_axis(Axis(2), 0))
}

/// An alpha channel in `[0, 1]` stored as [`Dataset::alphas`] stores it (0 to 255, rounded;
/// out-of-range values clamped).
pub fn alpha_bytes(alpha: &ArrayView2<'_, f32>) -> Array2<u8> {
    alpha.mapv(|a| (a.clamp(0.0, 1.0) * 255.0).round() as u8)
}

/// Box-average downscale by an integer factor (the remainder rows and columns are dropped).
pub fn downscale_image(img: &ArrayView3<'_, f32>, factor: usize) -> Array3<f32> {
    if factor <= 1 {
        return img.to_owned();
    }
    let (h, w, c) = img.dim();
    let (nh, nw) = (h / factor, w / factor);
    let norm = 1.0 / (factor * factor) as f32;
    Array3::from_shape_fn((nh, nw, c), |(y, x, ch)| {
        let mut sum = 0.0;
        for dy in 0..factor {
            for dx in 0..factor {
                sum += img[[y * factor + dy, x * factor + dx, ch]];
            }
        }
        sum * norm
    })
}

/// An image and its alpha channel, if it has one.
pub(crate) type Decoded = (Array3<f32>, Option<Array2<u8>>);

/// Decodes the images of `views` in parallel, checks each size against its intrinsics, and
/// downscales images (with their alpha channels) and intrinsics.
pub(crate) fn decode_all(
    views: &mut [View],
    options: &LoadOptions<'_>,
) -> Result<Vec<Decoded>, ColmapError> {
    let done = AtomicUsize::new(0);
    let total = views.len();
    let factor = options.downscale.max(1);
    let images = views
        .par_iter()
        .map(|v| {
            if options.cameras_only {
                let (w, h) = image::image_dimensions(&v.path).map_err(|e| ColmapError::Model {
                    path: v.path.clone(),
                    message: format!("cannot read the image header: {e}"),
                })?;
                return if (w, h) == (v.intrinsics.width, v.intrinsics.height) {
                    Ok(None)
                } else {
                    Err(ColmapError::Model {
                        path: v.path.clone(),
                        message: format!(
                            "image is {w}x{h} but its camera says {}x{}",
                            v.intrinsics.width, v.intrinsics.height
                        ),
                    })
                };
            }
            let (img, alpha) = read_image_alpha(&v.path, options.background, true)?;
            let (h, w, _) = img.dim();
            if (w as u32, h as u32) != (v.intrinsics.width, v.intrinsics.height) {
                return Err(ColmapError::Model {
                    path: v.path.clone(),
                    message: format!(
                        "image is {w}x{h} but its camera says {}x{}",
                        v.intrinsics.width, v.intrinsics.height
                    ),
                });
            }
            let small = downscale_image(&img.view(), factor as usize);
            let alpha = alpha.map(|a| downscale_alpha(&a.view(), factor as usize));
            let n = done.fetch_add(1, Ordering::Relaxed) + 1;
            if let Some(progress) = options.progress {
                progress(n, total);
            }
            Ok(Some((small, alpha)))
        })
        .collect::<Result<Vec<Option<_>>, _>>()?
        .into_iter()
        .flatten()
        .collect();
    for v in views.iter_mut() {
        v.intrinsics = v.intrinsics.downscaled(factor);
    }
    Ok(images)
}

pub(crate) fn finish(
    views: Vec<View>,
    decoded: Vec<Decoded>,
    splits: BTreeMap<String, Vec<usize>>,
    default_bounds: (f64, f64),
    background: [f32; 3],
) -> Dataset {
    let near = views
        .iter()
        .filter_map(|v| v.near)
        .fold(f64::INFINITY, f64::min);
    let far = views.iter().filter_map(|v| v.far).fold(0.0, f64::max);
    let (near, far) = if near.is_finite() && far > near {
        (near, far)
    } else {
        default_bounds
    };
    let transparent = views.first().is_some_and(|v| has_alpha(&v.path));
    let (images, alphas): (Vec<_>, Vec<_>) = decoded.into_iter().unzip();
    let alphas = if transparent {
        alphas
            .into_iter()
            .zip(&images)
            .map(|(a, img)| a.unwrap_or_else(|| Array2::from_elem((img.dim().0, img.dim().1), 255)))
            .collect()
    } else {
        Vec::new()
    };
    Dataset {
        views,
        images,
        splits,
        near,
        far,
        background,
        transparent,
        alphas,
    }
}

/// Whether the image file at `path` has an alpha channel (from its header; false when it
/// cannot be read).
pub fn has_alpha(path: &Path) -> bool {
    image::ImageReader::open(path)
        .and_then(image::ImageReader::with_guessed_format)
        .ok()
        .and_then(|r| r.into_decoder().ok())
        .is_some_and(|d| image::ImageDecoder::color_type(&d).has_alpha())
}

/// Decodes the views' images and holds every 8th view out as `test`.
pub(crate) fn decode_with_holdout(
    mut views: Vec<View>,
    default_bounds: (f64, f64),
    options: &LoadOptions<'_>,
) -> Result<Dataset, ColmapError> {
    let decoded = decode_all(&mut views, options)?;
    let splits = holdout_splits(views.len());
    Ok(finish(
        views,
        decoded,
        splits,
        default_bounds,
        options.background,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::Array3;

    #[test]
    fn downscaling_averages_boxes_and_drops_the_remainder() {
        let img = Array3::from_shape_fn((5, 4, 1), |(y, x, _)| (y * 4 + x) as f32);
        let small = downscale_image(&img.view(), 2);
        assert_eq!(small.dim(), (2, 2, 1));
        assert_eq!(small[[0, 0, 0]], (0.0 + 1.0 + 4.0 + 5.0) / 4.0);
        assert_eq!(small[[1, 1, 0]], (10.0 + 11.0 + 14.0 + 15.0) / 4.0);
        assert_eq!(downscale_image(&img.view(), 1), img);
    }

    #[test]
    fn alpha_is_composited_on_the_background_and_kept_in_8_bits() {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("a.png");
        image::RgbaImage::from_fn(2, 1, |x, _| image::Rgba([255, 0, 0, [255, 0][x as usize]]))
            .save(&path)
            .unwrap();
        assert!(has_alpha(&path));
        let rgb = read_image(&path, [0.0, 0.0, 1.0]).unwrap();
        assert_eq!(rgb.slice(ndarray::s![0, 0, ..]).to_vec(), [1.0, 0.0, 0.0]);
        assert_eq!(rgb.slice(ndarray::s![0, 1, ..]).to_vec(), [0.0, 0.0, 1.0]);
        let a = ndarray::arr2(&[[0.0f32, 0.5, 1.2]]);
        assert_eq!(alpha_bytes(&a.view()).row(0).to_vec(), [0, 128, 255]);
        let e = read_image(&tmp.path().join("none.png"), [1.0; 3]).unwrap_err();
        assert!(e.to_string().contains("none.png"), "{e}");
    }
}
