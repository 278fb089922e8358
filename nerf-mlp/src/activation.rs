//! Element-wise activations, with derivatives expressed through the activation's output so
//! that the backward pass needs only what the forward pass kept.

use serde::{Deserialize, Serialize};

use crate::Scalar;

/// An element-wise activation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Activation {
    /// `y = x`.
    Identity,
    /// `y = max(x, 0)`.
    Relu,
    /// `y = 1 / (1 + e^-x)`.
    Sigmoid,
    /// `y = ln(1 + e^x)`, computed without overflow.
    Softplus,
    /// `y = e^x`.
    Exp,
}

impl Activation {
    /// `y = f(x)`.
    pub fn apply<T: Scalar>(self, x: T) -> T {
        match self {
            Activation::Identity => x,
            Activation::Relu => x.max(T::zero()),
            Activation::Sigmoid => {
                // Evaluated on the side where the exponential cannot overflow.
                if x >= T::zero() {
                    T::one() / (T::one() + (-x).exp())
                } else {
                    let e = x.exp();
                    e / (T::one() + e)
                }
            }
            Activation::Softplus => x.max(T::zero()) + (-x.abs()).exp().ln_1p(),
            Activation::Exp => x.exp(),
        }
    }

    /// `f'(x)` written through the output `y = f(x)`.
    pub fn derivative_from_output<T: Scalar>(self, y: T) -> T {
        match self {
            Activation::Identity => T::one(),
            Activation::Relu => {
                if y > T::zero() {
                    T::one()
                } else {
                    T::zero()
                }
            }
            Activation::Sigmoid => y * (T::one() - y),
            // f' = sigmoid(x) = 1 - e^-y.
            Activation::Softplus => -(-y).exp_m1(),
            Activation::Exp => y,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const ALL: [Activation; 5] = [
        Activation::Identity,
        Activation::Relu,
        Activation::Sigmoid,
        Activation::Softplus,
        Activation::Exp,
    ];

    #[test]
    fn derivatives_match_central_differences() {
        let xs = [-7.3_f64, -1.2, -0.31, 0.27, 0.9, 3.1, 8.0];
        for act in ALL {
            let analytic: Vec<f64> = xs
                .iter()
                .map(|&x| act.derivative_from_output(act.apply(x)))
                .collect();
            let moved = |i: usize, delta: f64| act.apply(xs[i] + delta);
            let tolerance = nerf_gradcheck::Tolerance::new(1e-7, 1e-6);
            nerf_gradcheck::check(&analytic, 1e-6, tolerance, moved)
                .unwrap_or_else(|e| panic!("{act:?}: {e}"));
        }
    }

    #[test]
    fn extremes_stay_finite() {
        for &x in &[-1e30_f32, -100.0, 100.0, 1e30] {
            for act in [Activation::Sigmoid, Activation::Softplus, Activation::Relu] {
                let y = act.apply(x);
                assert!(y.is_finite(), "{act:?}({x}) = {y}");
                assert!(act.derivative_from_output(y).is_finite());
            }
        }
        assert_eq!(Activation::Sigmoid.apply(-1e30_f32), 0.0);
        assert_eq!(Activation::Sigmoid.apply(1e30_f32), 1.0);
        assert_eq!(Activation::Softplus.apply(1e30_f32), 1e30);
    }
}
