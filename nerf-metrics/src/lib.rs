//! Image quality metrics for NeRF evaluation.
//!
//! [`mse`], [`psnr`] (`-10 log10 MSE` for data range 1; identical images give `+inf`) and
//! [`ssim`] (11 x 11 Gaussian window, sigma 1.5, K1 0.01, K2 0.03, population covariances,
//! averaged over channels), over `H x W x C` images in `[0, 1]`. [`ssim`] equals
//! scikit-image's `structural_similarity(a, b, gaussian_weights=True, sigma=1.5,
//! use_sample_covariance=False, data_range=1.0, channel_axis=-1)`: the same separable
//! Gaussian (radius `int(3.5 sigma + 0.5) = 5`, normalised), the same half-sample symmetric
//! border (scipy's `reflect`), the SSIM map's 5-pixel border cropped before the mean. The
//! committed pairs in `tests/data` (made by `scripts/ssim_reference.py`) check it within 1e-4.
//! It depends on no other nerf crate.
//!
//! ```
//! use ndarray::Array3;
//! let a = Array3::<f32>::zeros((4, 4, 3));
//! let b = Array3::<f32>::from_elem((4, 4, 3), 0.1);
//! assert!((nerf_metrics::psnr(&a.view(), &b.view()).unwrap() - 20.0).abs() < 1e-4);
//! assert_eq!(nerf_metrics::psnr(&a.view(), &a.view()).unwrap(), f64::INFINITY);
//! ```
#![deny(missing_docs)]

use ndarray::ArrayView3;

/// What is wrong with a pair of images.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum MetricError {
    /// The images differ in shape.
    #[error("images differ in shape: {a:?} and {b:?}")]
    Shape {
        /// The first image's shape.
        a: (usize, usize, usize),
        /// The second image's shape.
        b: (usize, usize, usize),
    },
    /// An image is empty.
    #[error("the images are empty")]
    Empty,
    /// An image is smaller than the SSIM window (as scikit-image, which refuses it).
    #[error("image is {height}x{width}, smaller than the {window}x{window} SSIM window")]
    TooSmall {
        /// Rows.
        height: usize,
        /// Columns.
        width: usize,
        /// The window side.
        window: usize,
    },
    /// A pixel is NaN or infinite.
    #[error("image {image} has a non-finite value at {index:?}")]
    NonFinite {
        /// 0 for the first image, 1 for the second.
        image: usize,
        /// Where.
        index: (usize, usize, usize),
    },
}

fn check(a: &ArrayView3<'_, f32>, b: &ArrayView3<'_, f32>) -> Result<(), MetricError> {
    if a.dim() != b.dim() {
        return Err(MetricError::Shape {
            a: a.dim(),
            b: b.dim(),
        });
    }
    if a.is_empty() {
        return Err(MetricError::Empty);
    }
    for (image, img) in [a, b].iter().enumerate() {
        if let Some((index, _)) = img.indexed_iter().find(|(_, v)| !v.is_finite()) {
            return Err(MetricError::NonFinite { image, index });
        }
    }
    Ok(())
}

/// Mean squared error over all pixels and channels, accumulated in f64.
///
/// # Errors
/// [`MetricError`] for different shapes, empty images or non-finite values.
pub fn mse(a: &ArrayView3<'_, f32>, b: &ArrayView3<'_, f32>) -> Result<f64, MetricError> {
    check(a, b)?;
    let sum: f64 = a
        .iter()
        .zip(b)
        .map(|(x, y)| (f64::from(*x) - f64::from(*y)).powi(2))
        .sum();
    Ok(sum / a.len() as f64)
}

/// Peak signal-to-noise ratio for data range 1: `-10 log10 MSE`; `+inf` for identical images.
///
/// # Errors
/// As [`mse`].
pub fn psnr(a: &ArrayView3<'_, f32>, b: &ArrayView3<'_, f32>) -> Result<f64, MetricError> {
    let m = mse(a, b)?;
    Ok(if m == 0.0 {
        f64::INFINITY
    } else {
        -10.0 * m.log10()
    })
}

/// Side of the SSIM window.
pub const SSIM_WINDOW: usize = 11;
/// Standard deviation of the SSIM window's Gaussian.
pub const SSIM_SIGMA: f64 = 1.5;
const SSIM_K1: f64 = 0.01;
const SSIM_K2: f64 = 0.03;

/// scipy's normalised Gaussian kernel of radius `int(3.5 sigma + 0.5)`.
fn gaussian_kernel(sigma: f64) -> Vec<f64> {
    let radius = (3.5 * sigma + 0.5) as i64;
    let k: Vec<f64> = (-radius..=radius)
        .map(|x| (-0.5 * (x * x) as f64 / (sigma * sigma)).exp())
        .collect();
    let sum: f64 = k.iter().sum();
    k.into_iter().map(|v| v / sum).collect()
}

/// scipy's `reflect` border (`d c b a | a b c d | d c b a`), for any offset.
fn reflect(i: i64, n: i64) -> usize {
    let period = 2 * n;
    let m = i.rem_euclid(period);
    (if m < n { m } else { period - 1 - m }) as usize
}

/// Separable Gaussian filter of an `h x w` plane.
fn blur(plane: &[f64], h: usize, w: usize, kernel: &[f64]) -> Vec<f64> {
    let r = (kernel.len() / 2) as i64;
    let mut rows = vec![0.0; h * w];
    for y in 0..h {
        for x in 0..w {
            rows[y * w + x] = kernel
                .iter()
                .enumerate()
                .map(|(k, wk)| wk * plane[y * w + reflect(x as i64 + k as i64 - r, w as i64)])
                .sum();
        }
    }
    let mut out = vec![0.0; h * w];
    for y in 0..h {
        for x in 0..w {
            out[y * w + x] = kernel
                .iter()
                .enumerate()
                .map(|(k, wk)| wk * rows[reflect(y as i64 + k as i64 - r, h as i64) * w + x])
                .sum();
        }
    }
    out
}

/// Structural similarity for data range 1 (see the crate documentation), in `[-1, 1]`; 1 for
/// identical images, constant ones included.
///
/// # Errors
/// As [`mse`], and [`MetricError::TooSmall`] for images under 11 x 11 pixels.
pub fn ssim(a: &ArrayView3<'_, f32>, b: &ArrayView3<'_, f32>) -> Result<f64, MetricError> {
    check(a, b)?;
    let (h, w, channels) = a.dim();
    if h < SSIM_WINDOW || w < SSIM_WINDOW {
        return Err(MetricError::TooSmall {
            height: h,
            width: w,
            window: SSIM_WINDOW,
        });
    }
    let kernel = gaussian_kernel(SSIM_SIGMA);
    let (c1, c2) = (SSIM_K1 * SSIM_K1, SSIM_K2 * SSIM_K2);
    let pad = (SSIM_WINDOW - 1) / 2;
    let mut total = 0.0;
    for c in 0..channels {
        let x: Vec<f64> = a
            .slice(ndarray::s![.., .., c])
            .iter()
            .map(|&v| f64::from(v))
            .collect();
        let y: Vec<f64> = b
            .slice(ndarray::s![.., .., c])
            .iter()
            .map(|&v| f64::from(v))
            .collect();
        let product =
            |p: &[f64], q: &[f64]| -> Vec<f64> { p.iter().zip(q).map(|(u, v)| u * v).collect() };
        let ux = blur(&x, h, w, &kernel);
        let uy = blur(&y, h, w, &kernel);
        let uxx = blur(&product(&x, &x), h, w, &kernel);
        let uyy = blur(&product(&y, &y), h, w, &kernel);
        let uxy = blur(&product(&x, &y), h, w, &kernel);
        let mut sum = 0.0;
        for row in pad..h - pad {
            for col in pad..w - pad {
                let i = row * w + col;
                let (mx, my) = (ux[i], uy[i]);
                let vx = uxx[i] - mx * mx;
                let vy = uyy[i] - my * my;
                let vxy = uxy[i] - mx * my;
                sum += ((2.0 * mx * my + c1) * (2.0 * vxy + c2))
                    / ((mx * mx + my * my + c1) * (vx + vy + c2));
            }
        }
        total += sum / ((h - 2 * pad) * (w - 2 * pad)) as f64;
    }
    Ok(total / channels as f64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::Array3;

    #[test]
    fn values_and_errors() {
        let a =
            Array3::<f32>::from_shape_fn((2, 3, 3), |(y, x, c)| (y * 9 + x * 3 + c) as f32 / 20.0);
        let mut b = a.clone();
        b[[1, 2, 0]] += 0.5;
        assert!((mse(&a.view(), &b.view()).unwrap() - 0.25 / 18.0).abs() < 1e-12);
        assert!(
            (psnr(&a.view(), &b.view()).unwrap() - (-10.0 * (0.25_f64 / 18.0).log10())).abs()
                < 1e-9
        );
        b[[0, 0, 1]] = f32::NAN;
        assert_eq!(
            psnr(&a.view(), &b.view()),
            Err(MetricError::NonFinite {
                image: 1,
                index: (0, 0, 1)
            })
        );
        let c = Array3::<f32>::zeros((2, 2, 3));
        assert!(matches!(
            mse(&a.view(), &c.view()),
            Err(MetricError::Shape { .. })
        ));
        let e = Array3::<f32>::zeros((0, 2, 3));
        assert_eq!(mse(&e.view(), &e.view()), Err(MetricError::Empty));
    }

    #[test]
    fn ssim_edge_cases() {
        let k = gaussian_kernel(SSIM_SIGMA);
        assert_eq!(k.len(), SSIM_WINDOW);
        assert!((k.iter().sum::<f64>() - 1.0).abs() < 1e-15);
        // scipy's reflect: -1 -> 0, -2 -> 1, n -> n - 1.
        assert_eq!(
            (reflect(-1, 5), reflect(-2, 5), reflect(5, 5), reflect(6, 5)),
            (0, 1, 4, 3)
        );
        let flat = Array3::<f32>::from_elem((12, 12, 3), 0.3);
        assert!((ssim(&flat.view(), &flat.view()).unwrap() - 1.0).abs() < 1e-12);
        let tiny = Array3::<f32>::zeros((10, 12, 3));
        assert_eq!(
            ssim(&tiny.view(), &tiny.view()),
            Err(MetricError::TooSmall {
                height: 10,
                width: 12,
                window: 11
            })
        );
        let mut nan = flat.clone();
        nan[[3, 4, 2]] = f32::NAN;
        assert!(matches!(
            ssim(&flat.view(), &nan.view()),
            Err(MetricError::NonFinite { image: 1, .. })
        ));
        // Inverted contrast is negatively correlated.
        let ramp = Array3::<f32>::from_shape_fn((16, 16, 1), |(y, x, _)| (x + y) as f32 / 30.0);
        let inverted = ramp.mapv(|v| 1.0 - v);
        assert!(ssim(&ramp.view(), &inverted.view()).unwrap() < 0.0);
    }
}

/// The three scores of one image pair.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scores {
    /// [`mse`].
    pub mse: f64,
    /// [`psnr`] (`+inf` for identical images).
    pub psnr: f64,
    /// [`ssim`].
    pub ssim: f64,
}

/// [`mse`], [`psnr`] and [`ssim`] of `a` against `b`.
///
/// # Errors
/// As [`ssim`] (which also refuses images smaller than its window).
pub fn compare(a: &ArrayView3<'_, f32>, b: &ArrayView3<'_, f32>) -> Result<Scores, MetricError> {
    let mse = mse(a, b)?;
    Ok(Scores {
        mse,
        psnr: psnr(a, b)?,
        ssim: ssim(a, b)?,
    })
}
