//! The finite-difference check of a gradient, shared by every backward pass's tests.
//!
//! A test computes its analytic gradient, then hands [`check`] a function that evaluates the
//! loss with one coordinate moved by a small step; [`check`] takes central differences
//! `(L(x + h) - L(x - h)) / 2h` and compares each with the analytic value within a
//! [`Tolerance`], naming the first coordinate that disagrees.
//!
//! ```
//! use nerf_gradcheck::{Tolerance, check};
//! // L(x) = sum of x_i^3, whose gradient is 3 x_i^2.
//! let x = [0.5, -1.0, 2.0];
//! let analytic: Vec<f64> = x.iter().map(|v| 3.0 * v * v).collect();
//! let loss = |i: usize, delta: f64| {
//!     let mut y = x;
//!     y[i] += delta;
//!     y.iter().map(|v| v * v * v).sum::<f64>()
//! };
//! check(&analytic, 1e-5, Tolerance::new(1e-8, 1e-6), loss).unwrap();
//! ```
#![deny(missing_docs)]

/// How far a central difference may be from the analytic value: `abs + rel * |analytic|`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tolerance {
    /// The absolute part.
    pub abs: f64,
    /// The part relative to the analytic value.
    pub rel: f64,
}

impl Tolerance {
    /// `abs + rel * |analytic|`.
    pub fn new(abs: f64, rel: f64) -> Self {
        Self { abs, rel }
    }

    /// Whether `numeric` is within the tolerance of `analytic` (never for a non-finite one).
    pub fn accepts(&self, numeric: f64, analytic: f64) -> bool {
        (numeric - analytic).abs() <= self.abs + self.rel * analytic.abs()
    }
}

/// A coordinate whose central difference and analytic gradient disagree.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mismatch {
    /// The coordinate.
    pub index: usize,
    /// The central difference.
    pub numeric: f64,
    /// The analytic value.
    pub analytic: f64,
}

impl std::fmt::Display for Mismatch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "coordinate {}: central difference {}, analytic {}",
            self.index, self.numeric, self.analytic
        )
    }
}

impl std::error::Error for Mismatch {}

/// The central difference `(L(+h) - L(-h)) / 2h`, where `loss(delta)` is the loss with the
/// coordinate moved by `delta`.
pub fn central(h: f64, mut loss: impl FnMut(f64) -> f64) -> f64 {
    (loss(h) - loss(-h)) / (2.0 * h)
}

/// Checks `analytic` (one value per coordinate) against central differences of step `h`:
/// `loss(i, delta)` is the loss with coordinate `i` moved by `delta`.
///
/// # Errors
/// The first [`Mismatch`].
pub fn check(
    analytic: &[f64],
    h: f64,
    tolerance: Tolerance,
    mut loss: impl FnMut(usize, f64) -> f64,
) -> Result<(), Mismatch> {
    for (index, &a) in analytic.iter().enumerate() {
        let numeric = central(h, |delta| loss(index, delta));
        if !tolerance.accepts(numeric, a) {
            return Err(Mismatch {
                index,
                numeric,
                analytic: a,
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_wrong_gradient_is_caught_at_its_coordinate() {
        let x = [1.0, 2.0, 3.0];
        let loss = |i: usize, d: f64| {
            let mut y = x;
            y[i] += d;
            y[0] * y[1] + y[2].sin()
        };
        let right = [2.0, 1.0, 3.0_f64.cos()];
        check(&right, 1e-5, Tolerance::new(1e-8, 1e-6), loss).unwrap();
        let wrong = [2.0, 1.0, 3.0_f64.cos() + 1e-3];
        let e = check(&wrong, 1e-5, Tolerance::new(1e-8, 1e-6), loss).unwrap_err();
        assert_eq!(e.index, 2);
        assert!(
            e.to_string()
                .starts_with("coordinate 2: central difference")
        );
        assert!(!Tolerance::new(1.0, 1.0).accepts(f64::NAN, 0.0));
    }
}
