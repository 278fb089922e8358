//! Input encodings for NeRF networks.
//!
//! An [`Encoding`] maps a batch of `N x d` inputs to `N x output_dim()` features and hands
//! gradients back: to its inputs, and to its own parameters when it has any. Fixed encodings
//! have no parameters; a trainable one ([`HashGrid`], instant-ngp's multiresolution hash
//! encoding) implements the same trait, so callers do not change.
//! [`SphericalHarmonics`] encodes view directions (degree 4: 16 outputs).
//!
//! [`PositionalEncoding`] is the original NeRF's Fourier encoding, in its exact layout:
//! `[p, sin(2^0 p), cos(2^0 p), ..., sin(2^(L-1) p), cos(2^(L-1) p)]`, each entry a vector of
//! the input's dimension, no pi factor by default. `L = 0` without the raw input is rejected;
//! `L = 0` with it is the identity (the "unencoded" model).
//!
//! ```
//! use approx::assert_relative_eq;
//! use ndarray::array;
//! use nerf_encoding::{Encoding, PositionalEncoding};
//!
//! let pe = PositionalEncoding::nerf_position(); // L = 10 with the raw input: 3 -> 63
//! assert_eq!(pe.output_dim(), 63);
//! let x = array![[0.5_f32, -1.0, 2.0]];
//! let y = pe.encode(&x.view()).unwrap();
//! assert_relative_eq!(y[[0, 0]], 0.5);            // the raw input first
//! assert_relative_eq!(y[[0, 3]], 0.5_f32.sin());  // then sin(2^0 p) for all three ...
//! assert_relative_eq!(y[[0, 6]], 0.5_f32.cos());  // ... then cos(2^0 p)
//! assert_relative_eq!(y[[0, 9]], 1.0_f32.sin());  // sin(2^1 p)
//! ```
#![deny(missing_docs)]

mod error;
mod hash_grid;
mod positional;
mod spherical;

pub use error::EncodingError;
pub use hash_grid::{HASH_PRIMES, HashGrid, HashGridConfig};
pub use positional::PositionalEncoding;
pub use spherical::SphericalHarmonics;

use ndarray::{Array2, ArrayView2, ArrayViewMut2};

mod sealed {
    /// Only this crate's two types implement [`super::Float`]: the SIMD paths trust
    /// `as_f32` to return the very values they were given, which a type elsewhere need not.
    pub trait Sealed {}
    impl Sealed for f32 {}
    impl Sealed for f64 {}
}

/// The floating-point types encodings run in (`f32`, `f64`); sealed.
pub trait Float:
    num_traits::Float + Send + Sync + std::fmt::Debug + 'static + sealed::Sealed
{
    /// The slice as `f32`, when `Self` is `f32` (for the SIMD paths, which run in `f32`).
    fn as_f32(values: &[Self]) -> Option<&[f32]>;
    /// [`Float::as_f32`] of a writable slice.
    fn as_f32_mut(values: &mut [Self]) -> Option<&mut [f32]>;
}
impl Float for f32 {
    fn as_f32(values: &[Self]) -> Option<&[f32]> {
        Some(values)
    }
    fn as_f32_mut(values: &mut [Self]) -> Option<&mut [f32]> {
        Some(values)
    }
}
impl Float for f64 {
    fn as_f32(_: &[Self]) -> Option<&[f32]> {
        None
    }
    fn as_f32_mut(_: &mut [Self]) -> Option<&mut [f32]> {
        None
    }
}

/// An encoding of network inputs: a fixed function or one with trainable parameters.
pub trait Encoding<T: Float>: Send + Sync {
    /// The dimension of each input row.
    fn input_dim(&self) -> usize;

    /// The dimension of each encoded row.
    fn output_dim(&self) -> usize;

    /// Encodes `x` (`N x input_dim`) into `out` (`N x output_dim`).
    ///
    /// # Errors
    /// [`EncodingError::Shape`] when the shapes do not match.
    fn encode_into(
        &self,
        x: &ArrayView2<'_, T>,
        out: &mut ArrayViewMut2<'_, T>,
    ) -> Result<(), EncodingError>;

    /// Encodes `x` into a new array.
    ///
    /// # Errors
    /// [`EncodingError::Shape`] when `x` does not have `input_dim` columns.
    fn encode(&self, x: &ArrayView2<'_, T>) -> Result<Array2<T>, EncodingError> {
        let mut out = Array2::zeros((x.nrows(), self.output_dim()));
        self.encode_into(x, &mut out.view_mut())?;
        Ok(out)
    }

    /// Backward pass: given the inputs `x` and `d_out = dL/d(encoded)`, returns `dL/dx` and
    /// adds `dL/d(parameters)` into `d_params` (of length [`Self::num_params`]).
    ///
    /// # Errors
    /// [`EncodingError::Shape`] when the shapes do not match.
    fn backward(
        &self,
        x: &ArrayView2<'_, T>,
        d_out: &ArrayView2<'_, T>,
        d_params: &mut [T],
    ) -> Result<Array2<T>, EncodingError>;

    /// The input half of [`Encoding::backward`]: `dL/dx` alone, no parameter gradient (a
    /// trainable encoding overrides it to skip its parameters; the default runs the full
    /// pass into a scratch buffer).
    ///
    /// # Errors
    /// As [`Encoding::backward`].
    fn backward_input(
        &self,
        x: &ArrayView2<'_, T>,
        d_out: &ArrayView2<'_, T>,
    ) -> Result<Array2<T>, EncodingError> {
        let mut scratch = vec![T::zero(); self.num_params()];
        self.backward(x, d_out, &mut scratch)
    }

    /// The parameter half of [`Encoding::backward`]: adds `dL/d(parameters)` into
    /// `d_params` without computing `dL/dx` (training needs only this; a trainable encoding
    /// overrides it with a cheaper pass).
    ///
    /// # Errors
    /// As [`Encoding::backward`].
    fn backward_params(
        &self,
        x: &ArrayView2<'_, T>,
        d_out: &ArrayView2<'_, T>,
        d_params: &mut [T],
    ) -> Result<(), EncodingError> {
        self.backward(x, d_out, d_params).map(|_| ())
    }

    /// The parameters split into parts whose gradients
    /// [`Encoding::backward_params_parts`] computes independently: contiguous ranges, in
    /// order, covering `0..num_params()` (a hash grid's levels). The default is one part.
    fn param_parts(&self) -> Vec<std::ops::Range<usize>> {
        std::iter::once(0..self.num_params()).collect()
    }

    /// [`Encoding::backward_params`] for the parts `parts` only (indices into
    /// [`Encoding::param_parts`]), adding into `d_parts`, the gradient's slice from the first
    /// part's start to the last part's end. Disjoint part ranges write disjoint slices, so
    /// they can run on different threads; each entry's sum is the same as in one pass.
    ///
    /// # Errors
    /// As [`Encoding::backward`], and [`EncodingError::Shape`] for parts out of range or a
    /// slice of the wrong length.
    fn backward_params_parts(
        &self,
        x: &ArrayView2<'_, T>,
        d_out: &ArrayView2<'_, T>,
        parts: std::ops::Range<usize>,
        d_parts: &mut [T],
    ) -> Result<(), EncodingError> {
        if parts != (0..1) {
            return Err(EncodingError::Shape {
                what: "encoding parameter parts",
                expected: (0, 1),
                got: (parts.start, parts.end),
            });
        }
        self.backward_params(x, d_out, d_parts)
    }

    /// The number of trainable parameters (0 for a fixed encoding).
    fn num_params(&self) -> usize {
        0
    }

    /// The trainable parameters, flat.
    fn params(&self) -> &[T] {
        &[]
    }

    /// The trainable parameters, flat and writable (for an optimizer).
    fn params_mut(&mut self) -> &mut [T] {
        &mut []
    }
}
