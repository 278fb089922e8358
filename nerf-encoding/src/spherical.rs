//! Real spherical harmonics of unit view directions, degree 4 (bands `l = 0..3`, 16 outputs),
//! as instant-ngp encodes directions. Inputs are normalised first, so any non-zero vector
//! works; the gradient is that of the normalised direction.

use ndarray::{Array2, ArrayView2, ArrayViewMut2};

use crate::{Encoding, EncodingError, Float};

/// Spherical harmonics with `degree^2` outputs (`degree` 1 to 4).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SphericalHarmonics {
    degree: usize,
}

impl SphericalHarmonics {
    /// `degree` bands (`l < degree`): 1, 4, 9 or 16 outputs.
    ///
    /// # Errors
    /// [`EncodingError::Config`] outside `1..=4`.
    pub fn new(degree: usize) -> Result<Self, EncodingError> {
        if !(1..=4).contains(&degree) {
            return Err(EncodingError::Config(format!(
                "spherical harmonics of degree {degree}: 1 to 4 are supported"
            )));
        }
        Ok(Self { degree })
    }
}

/// The 16 basis functions at a unit `(x, y, z)` and their gradients with respect to it.
fn basis(x: f64, y: f64, z: f64) -> ([f64; 16], [[f64; 3]; 16]) {
    let (xx, yy, zz) = (x * x, y * y, z * z);
    let v = [
        0.282_094_791_773_878_14,
        -0.488_602_511_902_919_9 * y,
        0.488_602_511_902_919_9 * z,
        -0.488_602_511_902_919_9 * x,
        1.092_548_430_592_079_2 * x * y,
        -1.092_548_430_592_079_2 * y * z,
        0.946_174_695_757_56 * zz - 0.315_391_565_252_52,
        -1.092_548_430_592_079_2 * x * z,
        0.546_274_215_296_039_6 * (xx - yy),
        0.590_043_589_926_643_5 * y * (-3.0 * xx + yy),
        2.890_611_442_640_554 * x * y * z,
        0.457_045_799_464_465_7 * y * (1.0 - 5.0 * zz),
        0.373_176_332_590_115_4 * z * (5.0 * zz - 3.0),
        0.457_045_799_464_465_7 * x * (1.0 - 5.0 * zz),
        1.445_305_721_320_277 * z * (xx - yy),
        0.590_043_589_926_643_5 * x * (-xx + 3.0 * yy),
    ];
    let (a1, a2, a3) = (
        0.488_602_511_902_919_9,
        1.092_548_430_592_079_2,
        0.546_274_215_296_039_6,
    );
    let (b0, b1, b2, b3, b4) = (
        0.590_043_589_926_643_5,
        2.890_611_442_640_554,
        0.457_045_799_464_465_7,
        0.373_176_332_590_115_4,
        1.445_305_721_320_277,
    );
    let g = [
        [0.0, 0.0, 0.0],
        [0.0, -a1, 0.0],
        [0.0, 0.0, a1],
        [-a1, 0.0, 0.0],
        [a2 * y, a2 * x, 0.0],
        [0.0, -a2 * z, -a2 * y],
        [0.0, 0.0, 2.0 * 0.946_174_695_757_56 * z],
        [-a2 * z, 0.0, -a2 * x],
        [2.0 * a3 * x, -2.0 * a3 * y, 0.0],
        [-6.0 * b0 * x * y, b0 * (-3.0 * xx + 3.0 * yy), 0.0],
        [b1 * y * z, b1 * x * z, b1 * x * y],
        [0.0, b2 * (1.0 - 5.0 * zz), -10.0 * b2 * y * z],
        [0.0, 0.0, b3 * (15.0 * zz - 3.0)],
        [b2 * (1.0 - 5.0 * zz), 0.0, -10.0 * b2 * x * z],
        [2.0 * b4 * x * z, -2.0 * b4 * y * z, b4 * (xx - yy)],
        [b0 * (-3.0 * xx + 3.0 * yy), 6.0 * b0 * x * y, 0.0],
    ];
    (v, g)
}

fn normalised<T: Float>(row: &ndarray::ArrayView1<'_, T>) -> ([f64; 3], f64) {
    let d = [0, 1, 2].map(|i| row[i].to_f64().unwrap_or(f64::NAN));
    let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    if n > 0.0 && n.is_finite() {
        (d.map(|v| v / n), n)
    } else {
        ([0.0, 0.0, 1.0], 0.0)
    }
}

impl<T: Float> Encoding<T> for SphericalHarmonics {
    fn input_dim(&self) -> usize {
        3
    }

    fn output_dim(&self) -> usize {
        self.degree * self.degree
    }

    fn encode_into(
        &self,
        x: &ArrayView2<'_, T>,
        out: &mut ArrayViewMut2<'_, T>,
    ) -> Result<(), EncodingError> {
        check(self, x.dim(), out.dim())?;
        for (row, mut o) in x.rows().into_iter().zip(out.rows_mut()) {
            let ([a, b, c], _) = normalised(&row);
            let (v, _) = basis(a, b, c);
            for (slot, value) in o.iter_mut().zip(v) {
                *slot = T::from(value).unwrap_or_else(T::zero);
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
        check(self, x.dim(), d_out.dim())?;
        let mut dx = Array2::zeros(x.dim());
        for ((row, g), mut dxr) in x.rows().into_iter().zip(d_out.rows()).zip(dx.rows_mut()) {
            let (u, n) = normalised(&row);
            if n == 0.0 {
                continue;
            }
            let (_, grad) = basis(u[0], u[1], u[2]);
            // dL/du, then through u = d / |d|: (I - u u^T) / |d|.
            let mut du = [0.0; 3];
            for (k, gk) in grad.iter().enumerate().take(self.degree * self.degree) {
                let w = g[k].to_f64().unwrap_or(0.0);
                for i in 0..3 {
                    du[i] += w * gk[i];
                }
            }
            let dot: f64 = (0..3).map(|i| du[i] * u[i]).sum();
            for i in 0..3 {
                dxr[i] = T::from((du[i] - dot * u[i]) / n).unwrap_or_else(T::zero);
            }
        }
        Ok(dx)
    }
}

fn check(
    sh: &SphericalHarmonics,
    x: (usize, usize),
    other: (usize, usize),
) -> Result<(), EncodingError> {
    if x.1 != 3 {
        return Err(EncodingError::Shape {
            what: "spherical harmonics input (3-D directions)",
            expected: (x.0, 3),
            got: x,
        });
    }
    if other != (x.0, sh.degree * sh.degree) {
        return Err(EncodingError::Shape {
            what: "spherical harmonics output",
            expected: (x.0, sh.degree * sh.degree),
            got: other,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use nerf_gradcheck::Tolerance;

    #[allow(clippy::needless_range_loop)]
    /// The basis is orthonormal on the sphere: a Fibonacci-sphere quadrature of the Gram
    /// matrix is the identity.
    #[test]
    fn orthonormal_on_the_sphere() {
        let n = 20_000;
        let mut gram = [[0.0_f64; 16]; 16];
        for i in 0..n {
            let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
            let r = (1.0 - z * z).sqrt();
            let phi = i as f64 * std::f64::consts::PI * (3.0 - 5.0_f64.sqrt());
            let (v, _) = basis(r * phi.cos(), r * phi.sin(), z);
            for a in 0..16 {
                for b in 0..16 {
                    gram[a][b] += v[a] * v[b] * 4.0 * std::f64::consts::PI / n as f64;
                }
            }
        }
        for a in 0..16 {
            for b in 0..16 {
                let want = if a == b { 1.0 } else { 0.0 };
                assert!(
                    (gram[a][b] - want).abs() < 2e-3,
                    "<{a},{b}> = {}",
                    gram[a][b]
                );
            }
        }
    }

    #[test]
    fn backward_matches_finite_differences() {
        let sh = SphericalHarmonics::new(4).unwrap();
        let x = Array2::from_shape_fn((5, 3), |(i, j)| 0.3 + 0.7 * i as f64 - 0.9 * j as f64);
        let w = Array2::from_shape_fn((5, 16), |(i, j)| ((i * 5 + j * 3) % 7) as f64 / 7.0 - 0.5);
        let loss = |x: &Array2<f64>| (sh.encode(&x.view()).unwrap() * &w).sum();
        let dx = sh.backward(&x.view(), &w.view(), &mut []).unwrap();
        let moved = |i: usize, delta: f64| {
            let mut x = x.clone();
            x[[i / 3, i % 3]] += delta;
            loss(&x)
        };
        let analytic: Vec<f64> = dx.iter().copied().collect();
        nerf_gradcheck::check(&analytic, 1e-6, Tolerance::new(1e-6, 0.0), moved).unwrap();
        assert!(SphericalHarmonics::new(5).is_err());
        let zero = Array2::<f64>::zeros((1, 3));
        assert!(
            sh.encode(&zero.view())
                .unwrap()
                .iter()
                .all(|v| v.is_finite())
        );
    }
}
