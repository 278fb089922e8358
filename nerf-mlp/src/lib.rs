//! The NeRF network: dense layers on [ndarray] with manual backprop, and the matrix products
//! under them.
//!
//! Today this crate owns the matrix product every layer runs on: [`matmul_into`] computes
//! `C = alpha A B + beta C` for `f32` and `f64` views of any strides through the pure-Rust
//! [`gemm`] crate, which picks AVX-512, AVX2/FMA or SSE kernels at run time ([`gemm_kernel`]
//! says which). The choice was made by measurement (`cargo bench -p nerf-mlp --bench gemm`,
//! README "Matrix products"). The network itself (skip connections, density and colour heads,
//! backward passes, Adam, checkpoints) is issue "nerf-encoding and nerf-mlp".
//!
//! ```
//! use ndarray::array;
//! let a = array![[1.0_f32, 2.0], [3.0, 4.0]];
//! let b = array![[5.0_f32, 6.0], [7.0, 8.0]];
//! let c = nerf_mlp::matmul(&a.view(), &b.view()).unwrap();
//! assert_eq!(c, array![[19.0, 22.0], [43.0, 50.0]]);
//! ```
#![deny(missing_docs)]

mod error;
mod linalg;

pub use error::MlpError;
pub use linalg::{Scalar, gemm_kernel, matmul, matmul_into};
