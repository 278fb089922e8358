//! Image quality metrics for NeRF evaluation.
//!
//! Today: [`mse`] and [`psnr`] (`-10 log10 MSE` for data range 1; identical images give
//! `+inf`) over `H x W x C` images. Still to come (issue "the main job"): SSIM with an 11x11
//! Gaussian window matching scikit-image. It depends on no other nerf crate.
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
}
