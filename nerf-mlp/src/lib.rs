//! The NeRF network: dense layers on [ndarray] with manual backprop, Adam, and the matrix
//! products under them.
//!
//! - [`MlpConfig`] describes a network: the original 8x256 model with its skip and view
//!   direction branch ([`MlpConfig::original`]), the "NeRF from Nothing" tutorial's 2x128
//!   ([`MlpConfig::small`]) and a tiny one ([`MlpConfig::tiny`]).
//! - [`Mlp`] holds the parameters in one flat buffer; [`Mlp::forward_train`] keeps what
//!   [`Mlp::backward`] needs; the backward pass is written by hand (no autodiff) and gives the
//!   gradients of every parameter and of the inputs. Generic over `f32` and `f64`.
//! - [`Adam`] and [`ExponentialDecay`] train it; [`save_checkpoint`] / [`load_checkpoint`]
//!   store networks and optimizer state as npz, with the architecture recorded;
//!   [`Mlp::from_tf_weights`] loads the original NeRF's trained weights.
//! - [`matmul_into`] computes `C = alpha A B + beta C` through the pure-Rust [`gemm`] crate,
//!   which picks AVX-512, AVX2/FMA or SSE kernels at run time ([`gemm_kernel`] says which).
//!   The choice was made by measurement (`cargo bench -p nerf-mlp --bench gemm`, README
//!   "Matrix products"). Every call is single-threaded: callers parallelise over batch chunks.
//!
//! ```
//! use ndarray::Array2;
//! use nerf_mlp::{Mlp, MlpConfig};
//!
//! let mlp = Mlp::<f32>::new(MlpConfig::small(63, 27), 0).unwrap();
//! let position = Array2::<f32>::zeros((5, 63));
//! let direction = Array2::<f32>::zeros((5, 27));
//! let out = mlp.forward(&position.view(), Some(&direction.view())).unwrap();
//! assert_eq!(out.rgb.dim(), (5, 3));
//! assert_eq!(out.density.len(), 5);
//! // Zero inputs and zero biases: raw density 0, rgb sigmoid(0) = 0.5.
//! assert!(out.rgb.iter().all(|&v| (v - 0.5).abs() < 1e-6));
//! ```
#![deny(missing_docs)]

mod activation;
mod adam;
mod checkpoint;
mod config;
mod error;
mod linalg;
mod mlp;
mod tf_weights;

pub use activation::Activation;
pub use adam::{Adam, AdamConfig, ExponentialDecay};
pub use checkpoint::{
    ArrayState, Checkpoint, NetworkState, load_checkpoint, parse_checkpoint, save_checkpoint,
};
pub use config::{Init, MlpConfig};
pub use error::MlpError;
pub use linalg::{Scalar, gemm_kernel, matmul, matmul_into, reshape_buffer};
pub use mlp::{
    DensityAndFeatures, DensityAndFeaturesView, ForwardCache, InputGradients, LayerSpec, Mlp,
    MlpOutput,
};
