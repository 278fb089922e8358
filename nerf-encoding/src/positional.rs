//! The original NeRF's positional (Fourier) encoding.

use ndarray::{Array2, ArrayView2, ArrayViewMut2};
use serde::{Deserialize, Serialize};

use crate::{Encoding, EncodingError, Float};

/// `[p, sin(2^0 s p), cos(2^0 s p), ..., sin(2^(L-1) s p), cos(2^(L-1) s p)]` with `s` the
/// scale (1 in the original NeRF, pi as an option), each entry a vector of `input_dim` values.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PositionalEncoding {
    input_dim: usize,
    frequencies: usize,
    include_input: bool,
    scale: f64,
}

impl PositionalEncoding {
    /// An encoding of `input_dim`-vectors with `frequencies` octaves (`L`), the raw input in
    /// front or not, and a scale on the argument (1.0 as the original, or `std::f64::consts::PI`).
    ///
    /// # Errors
    /// [`EncodingError::Config`] for an empty output (no input, or `L = 0` without the raw
    /// input), more than 63 octaves, or a non-finite or non-positive scale.
    pub fn new(
        input_dim: usize,
        frequencies: usize,
        include_input: bool,
        scale: f64,
    ) -> Result<Self, EncodingError> {
        if input_dim == 0 {
            return Err(EncodingError::Config("input dimension is 0".into()));
        }
        if frequencies == 0 && !include_input {
            return Err(EncodingError::Config(
                "L = 0 without the raw input encodes nothing".into(),
            ));
        }
        if frequencies > 63 {
            return Err(EncodingError::Config(format!(
                "{frequencies} octaves: 2^(L-1) overflows the argument's precision"
            )));
        }
        if !(scale.is_finite() && scale > 0.0) {
            return Err(EncodingError::Config(format!(
                "scale {scale} must be finite and positive"
            )));
        }
        Ok(Self {
            input_dim,
            frequencies,
            include_input,
            scale,
        })
    }

    /// The original NeRF's encoding of positions: 3-vectors, `L = 10`, raw input kept (63).
    pub fn nerf_position() -> Self {
        Self {
            input_dim: 3,
            frequencies: 10,
            include_input: true,
            scale: 1.0,
        }
    }

    /// The original NeRF's encoding of view directions: 3-vectors, `L = 4`, raw input kept (27).
    pub fn nerf_direction() -> Self {
        Self {
            frequencies: 4,
            ..Self::nerf_position()
        }
    }

    /// The dimension of each input row.
    pub fn input_dim(&self) -> usize {
        self.input_dim
    }

    /// The dimension of each encoded row: `d` (raw input, if kept) `+ 2 L d`.
    pub fn output_dim(&self) -> usize {
        self.raw_width() + 2 * self.frequencies * self.input_dim
    }

    /// The number of octaves `L`.
    pub fn frequencies(&self) -> usize {
        self.frequencies
    }

    /// Whether the raw input comes first.
    pub fn includes_input(&self) -> bool {
        self.include_input
    }

    /// The scale on the sine arguments.
    pub fn scale(&self) -> f64 {
        self.scale
    }

    fn raw_width(&self) -> usize {
        if self.include_input {
            self.input_dim
        } else {
            0
        }
    }

    /// Checks `x` (`N x input_dim`) and its companion `other` (`N x output_dim`).
    fn check(
        &self,
        x: (usize, usize),
        other: (usize, usize),
        other_name: &'static str,
    ) -> Result<(), EncodingError> {
        if x.1 != self.input_dim {
            return Err(EncodingError::Shape {
                what: "positional encoding input",
                expected: (x.0, self.input_dim),
                got: x,
            });
        }
        if other != (x.0, self.output_dim()) {
            return Err(EncodingError::Shape {
                what: other_name,
                expected: (x.0, self.output_dim()),
                got: other,
            });
        }
        Ok(())
    }

    /// `2^k * scale` in `T`.
    fn factor<T: Float>(&self, k: usize) -> T {
        T::from(self.scale * (1u64 << k) as f64).unwrap_or_else(T::one)
    }
}

impl<T: Float> Encoding<T> for PositionalEncoding {
    fn input_dim(&self) -> usize {
        PositionalEncoding::input_dim(self)
    }

    fn output_dim(&self) -> usize {
        PositionalEncoding::output_dim(self)
    }

    fn encode_into(
        &self,
        x: &ArrayView2<'_, T>,
        out: &mut ArrayViewMut2<'_, T>,
    ) -> Result<(), EncodingError> {
        self.check(x.dim(), out.dim(), "positional encoding output")?;
        let d = self.input_dim;
        let raw = self.raw_width();
        // sin and cos of `2^k a` by the double-angle recurrence in f64 from one `sin_cos(a)`
        // (relative error about 2^k * 1e-16, far below f32 resolution), instead of one
        // `sin_cos` per octave: the encoding was ~10% of a training step.
        let scale = self.scale;
        for (row, mut o) in x.rows().into_iter().zip(out.rows_mut()) {
            for j in 0..raw {
                o[j] = row[j];
            }
            for j in 0..d {
                let a = row[j].to_f64().unwrap_or(f64::NAN) * scale;
                let (mut sn, mut cs) = a.sin_cos();
                for k in 0..self.frequencies {
                    let base = raw + 2 * k * d;
                    o[base + j] = T::from(sn).unwrap_or_else(T::nan);
                    o[base + d + j] = T::from(cs).unwrap_or_else(T::nan);
                    (sn, cs) = (2.0 * sn * cs, (cs - sn) * (cs + sn));
                }
            }
        }
        Ok(())
    }

    fn backward(
        &self,
        x: &ArrayView2<'_, T>,
        d_out: &ArrayView2<'_, T>,
        _d_params: &mut [T],
    ) -> Result<Array2<T>, EncodingError> {
        self.check(x.dim(), d_out.dim(), "positional encoding output gradient")?;
        let d = self.input_dim;
        let raw = self.raw_width();
        let factors: Vec<T> = (0..self.frequencies).map(|k| self.factor(k)).collect();
        let mut dx = Array2::zeros(x.dim());
        for ((row, g), mut dxr) in x.rows().into_iter().zip(d_out.rows()).zip(dx.rows_mut()) {
            for j in 0..raw {
                dxr[j] = g[j];
            }
            for (k, &f) in factors.iter().enumerate() {
                let base = raw + 2 * k * d;
                for j in 0..d {
                    // d/dx sin(f x) = f cos(f x); d/dx cos(f x) = -f sin(f x).
                    let (s, c) = (row[j] * f).sin_cos();
                    dxr[j] = dxr[j] + f * (g[base + j] * c - g[base + d + j] * s);
                }
            }
        }
        Ok(dx)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::array;
    use nerf_gradcheck::Tolerance;

    #[test]
    fn layout_matches_the_original() {
        let pe = PositionalEncoding::new(3, 2, true, 1.0).unwrap();
        let x = array![[0.1_f64, 0.2, 0.3]];
        let y = pe.encode(&x.view()).unwrap();
        let mut expected = vec![0.1, 0.2, 0.3];
        for f in [1.0, 2.0] {
            expected.extend([0.1, 0.2, 0.3].map(|v: f64| (f * v).sin()));
            expected.extend([0.1, 0.2, 0.3].map(|v: f64| (f * v).cos()));
        }
        assert_eq!(y.ncols(), expected.len());
        for (a, b) in y.iter().zip(&expected) {
            assert!((a - b).abs() < 1e-15);
        }
    }

    #[test]
    fn options_change_the_width_and_scale() {
        let unencoded = PositionalEncoding::new(3, 0, true, 1.0).unwrap();
        let x = array![[1.0_f32, 2.0, 3.0], [4.0, 5.0, 6.0]];
        assert_eq!(unencoded.encode(&x.view()).unwrap(), x);
        let no_raw = PositionalEncoding::new(3, 1, false, std::f64::consts::PI).unwrap();
        let y = no_raw.encode(&x.view()).unwrap();
        assert_eq!(y.dim(), (2, 6));
        assert!((y[[0, 0]] - (std::f32::consts::PI).sin()).abs() < 1e-6);
        assert!((y[[0, 3]] + 1.0).abs() < 1e-6);
        assert!(PositionalEncoding::new(3, 0, false, 1.0).is_err());
        assert!(PositionalEncoding::new(3, 4, true, f64::NAN).is_err());
        assert!(PositionalEncoding::new(0, 4, true, 1.0).is_err());
    }

    #[test]
    fn wrong_shapes_are_errors() {
        let pe = PositionalEncoding::nerf_position();
        let x = ndarray::Array2::<f32>::zeros((4, 2));
        assert!(matches!(
            pe.encode(&x.view()),
            Err(EncodingError::Shape { .. })
        ));
        let x = ndarray::Array2::<f32>::zeros((4, 3));
        let g = ndarray::Array2::<f32>::zeros((4, 10));
        assert!(pe.backward(&x.view(), &g.view(), &mut []).is_err());
    }

    /// Central differences of a random linear functional of the encoding.
    #[test]
    fn backward_matches_finite_differences() {
        for pe in [
            PositionalEncoding::new(3, 6, true, 1.0).unwrap(),
            PositionalEncoding::new(2, 3, false, std::f64::consts::PI).unwrap(),
        ] {
            let d = pe.input_dim();
            let out = pe.output_dim();
            let x = Array2::from_shape_fn((4, d), |(i, j)| 0.3 * i as f64 - 0.7 * j as f64 + 0.11);
            let w = Array2::from_shape_fn((4, out), |(i, j)| {
                ((i * 31 + j * 17) % 13) as f64 / 13.0 - 0.5
            });
            let loss = |x: &Array2<f64>| (pe.encode(&x.view()).unwrap() * &w).sum();
            let dx = pe.backward(&x.view(), &w.view(), &mut []).unwrap();
            let moved = |i: usize, delta: f64| {
                let mut x = x.clone();
                x[[i / d, i % d]] += delta;
                loss(&x)
            };
            let analytic: Vec<f64> = dx.iter().copied().collect();
            // sin(2^5 x) has curvature ~ 2^10, so the h^2 error is ~ 1e-9.
            let tolerance = Tolerance::new(1e-6, 1e-6);
            nerf_gradcheck::check(&analytic, 1e-6, tolerance, moved).unwrap();
        }
    }
}
