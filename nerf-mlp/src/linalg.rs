//! Matrix products on ndarray views through the `gemm` crate.

use ndarray::{Array2, ArrayView2, ArrayViewMut2, LinalgScalar};

use crate::MlpError;

pub(crate) mod sealed {
    pub trait Sealed: Copy {
        /// `if keep { old } else { new }` by bit masks, with no branch: a loop of these
        /// vectorises, where a branch per element mispredicts on irregular data.
        fn keep_or(keep: bool, old: Self, new: Self) -> Self;
    }
    impl Sealed for f32 {
        #[inline(always)]
        fn keep_or(keep: bool, old: f32, new: f32) -> f32 {
            let mask = u32::from(keep).wrapping_neg();
            f32::from_bits((old.to_bits() & mask) | (new.to_bits() & !mask))
        }
    }
    impl Sealed for f64 {
        #[inline(always)]
        fn keep_or(keep: bool, old: f64, new: f64) -> f64 {
            let mask = u64::from(keep).wrapping_neg();
            f64::from_bits((old.to_bits() & mask) | (new.to_bits() & !mask))
        }
    }
}

/// The floating-point types the network runs in: `f32` (the fast default) and `f64`
/// (exact gradient checks).
pub trait Scalar:
    LinalgScalar
    + num_traits::Float
    + std::ops::AddAssign
    + std::ops::SubAssign
    + std::ops::MulAssign
    + ndarray::ScalarOperand
    + npyz::Serialize
    + npyz::Deserialize
    + npyz::AutoSerialize
    + Send
    + Sync
    + std::fmt::Debug
    + sealed::Sealed
{
}
impl Scalar for f32 {}
impl Scalar for f64 {}

/// `c = alpha * a * b + beta * c`, single-threaded (callers parallelise over ray chunks).
///
/// Views may have any strides, including transposed ones (`a.t()`). With `beta == 0` the old
/// contents of `c` are not read, so it may hold garbage or NaN, as in BLAS.
///
/// # Errors
/// [`MlpError::ShapeMismatch`] unless `a` is `m x k`, `b` is `k x n` and `c` is `m x n`.
pub fn matmul_into<T: Scalar>(
    alpha: T,
    a: &ArrayView2<'_, T>,
    b: &ArrayView2<'_, T>,
    beta: T,
    c: &mut ArrayViewMut2<'_, T>,
) -> Result<(), MlpError> {
    let (m, k) = a.dim();
    let (k2, n) = b.dim();
    if k != k2 || c.dim() != (m, n) {
        return Err(MlpError::ShapeMismatch {
            op: "matmul",
            lhs: (m, k),
            rhs: (k2, n),
            out: c.dim(),
        });
    }
    if m == 0 || n == 0 {
        return Ok(());
    }
    if k == 0 {
        // The product is empty: C = beta C (and 0 where C is not to be read).
        if beta == T::zero() {
            c.fill(T::zero());
        } else {
            c.map_inplace(|v| *v = beta * *v);
        }
        return Ok(());
    }
    let (a_rs, a_cs) = (a.strides()[0], a.strides()[1]);
    let (b_rs, b_cs) = (b.strides()[0], b.strides()[1]);
    let (c_rs, c_cs) = (c.strides()[0], c.strides()[1]);
    // SAFETY: the pointers and strides describe live ndarray views whose shapes were checked
    // above to be m x k, k x n and m x n; `c` is a unique borrow, so it aliases neither input.
    // gemm computes dst := alpha_g dst + beta_g lhs rhs, hence the swapped scalars; with
    // read_dst false the old dst is never read.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c.as_mut_ptr(),
            c_cs,
            c_rs,
            beta != T::zero(),
            a.as_ptr(),
            a_cs,
            a_rs,
            b.as_ptr(),
            b_cs,
            b_rs,
            beta,
            alpha,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
    Ok(())
}

/// The product `a * b` as a new array.
///
/// # Errors
/// [`MlpError::ShapeMismatch`] unless the inner dimensions agree.
pub fn matmul<T: Scalar>(
    a: &ArrayView2<'_, T>,
    b: &ArrayView2<'_, T>,
) -> Result<Array2<T>, MlpError> {
    let mut c = Array2::zeros((a.nrows(), b.ncols()));
    matmul_into(T::one(), a, b, T::zero(), &mut c.view_mut())?;
    Ok(c)
}

/// The SIMD level the matrix kernels run at on this CPU: `"avx512f"`, `"avx2+fma"` or
/// `"baseline"` (SSE2 on x86-64, or a non-x86 target). The build compiles the AVX-512 kernels
/// in (`gemm` feature `x86-v4`), so a CPU that has AVX-512 always gets them.
pub fn gemm_kernel() -> &'static str {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            return "avx512f";
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            return "avx2+fma";
        }
    }
    "baseline"
}

/// Gives `slot` the shape `shape`, keeping its allocation: a reused buffer's elements are
/// left as they were (only elements past the longest shape it has had are zero), so it is for
/// buffers written before they are read. Batches of varying size (samples per chunk differ)
/// then allocate and zero nothing once the largest has been seen: a smaller shape views the
/// front of the same vector (C order, contiguous) and keeps the rest for the next larger one.
pub fn reshape_buffer<T: Clone + num_traits::Zero>(
    slot: &mut Array2<T>,
    shape: (usize, usize),
) -> &mut Array2<T> {
    if slot.dim() != shape {
        let (mut v, _) = std::mem::replace(slot, Array2::zeros((0, 0))).into_raw_vec_and_offset();
        let len = shape.0 * shape.1;
        if v.len() < len {
            v.resize(len, T::zero());
        }
        // Explicit C-order strides let the vector be longer than the shape needs.
        let strides = (shape.1.max(1), 1);
        *slot = Array2::from_shape_vec(ndarray::ShapeBuilder::strides(shape, strides), v)
            .unwrap_or_else(|_| Array2::zeros(shape));
    }
    slot
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::{Array2, ArrayView2, s};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A slow, obviously correct product: Kahan-compensated f64 sums.
    fn reference(a: &ArrayView2<'_, f64>, b: &ArrayView2<'_, f64>) -> Array2<f64> {
        Array2::from_shape_fn((a.nrows(), b.ncols()), |(i, j)| {
            let (mut sum, mut comp) = (0.0_f64, 0.0_f64);
            for p in 0..a.ncols() {
                let y = a[(i, p)] * b[(p, j)] - comp;
                let t = sum + y;
                comp = (t - sum) - y;
                sum = t;
            }
            sum
        })
    }

    fn random(rows: usize, cols: usize, rng: &mut ChaCha8Rng) -> Array2<f64> {
        Array2::from_shape_simple_fn((rows, cols), || rng.random_range(-1.0..1.0))
    }

    #[test]
    fn f64_product_matches_reference_for_odd_shapes_and_strides() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for &(m, k, n) in &[
            (1, 1, 1),
            (3, 5, 7),
            (17, 33, 9),
            (129, 64, 65),
            (300, 256, 31),
        ] {
            let a = random(m, k, &mut rng);
            let b = random(k, n, &mut rng);
            let expected = reference(&a.view(), &b.view());
            let c = matmul(&a.view(), &b.view()).unwrap();
            let err = (&c - &expected).iter().fold(0.0_f64, |e, v| e.max(v.abs()));
            assert!(err < 1e-12 * k as f64, "{m}x{k}x{n}: {err}");
            // Transposed (column-major) operands and a strided output.
            let at = a.t().to_owned();
            let bt = b.t().to_owned();
            let mut wide = Array2::<f64>::from_elem((m, 2 * n), f64::NAN);
            let mut strided = wide.slice_mut(s![.., ..;2]);
            matmul_into(1.0, &at.t(), &bt.t(), 0.0, &mut strided).unwrap();
            let err = (&strided - &expected)
                .iter()
                .fold(0.0_f64, |e, v| e.max(v.abs()));
            assert!(err < 1e-12 * k as f64, "transposed {m}x{k}x{n}: {err}");
        }
    }

    #[test]
    fn f32_product_matches_reference() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let (m, k, n) = (257, 256, 256);
        let a = random(m, k, &mut rng);
        let b = random(k, n, &mut rng);
        let expected = reference(&a.view(), &b.view());
        let c = matmul(&a.mapv(|v| v as f32).view(), &b.mapv(|v| v as f32).view()).unwrap();
        let err = c
            .iter()
            .zip(&expected)
            .fold(0.0_f64, |e, (x, y)| e.max((f64::from(*x) - y).abs()));
        // Inputs rounded to f32 (2^-24 relative) over k = 256 terms of magnitude <= 1.
        assert!(err < 1e-4, "{err}");
    }

    #[test]
    fn alpha_beta_accumulate() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let a = random(20, 30, &mut rng);
        let b = random(30, 10, &mut rng);
        let c0 = random(20, 10, &mut rng);
        let mut c = c0.clone();
        matmul_into(2.0, &a.view(), &b.view(), -0.5, &mut c.view_mut()).unwrap();
        let expected = reference(&a.view(), &b.view()) * 2.0 - &c0 * 0.5;
        let err = (&c - &expected).iter().fold(0.0_f64, |e, v| e.max(v.abs()));
        assert!(err < 1e-12, "{err}");
    }

    #[test]
    fn empty_inner_dimension_scales_the_output() {
        let a = Array2::<f64>::zeros((4, 0));
        let b = Array2::<f64>::zeros((0, 3));
        let mut c = Array2::<f64>::from_elem((4, 3), 2.0);
        matmul_into(1.0, &a.view(), &b.view(), 0.5, &mut c.view_mut()).unwrap();
        assert!(c.iter().all(|&v| (v - 1.0).abs() < 1e-15));
        let mut c = Array2::<f64>::from_elem((4, 3), f64::NAN);
        matmul_into(1.0, &a.view(), &b.view(), 0.0, &mut c.view_mut()).unwrap();
        assert!(c.iter().all(|&v| v == 0.0));
    }

    #[test]
    fn shape_mismatch_is_an_error() {
        let a = Array2::<f32>::zeros((4, 5));
        let b = Array2::<f32>::zeros((6, 3));
        assert!(matches!(
            matmul(&a.view(), &b.view()),
            Err(MlpError::ShapeMismatch {
                op: "matmul",
                lhs: (4, 5),
                rhs: (6, 3),
                out: (4, 3)
            })
        ));
        let b = Array2::<f32>::zeros((5, 3));
        let mut c = Array2::<f32>::zeros((4, 4));
        assert!(matmul_into(1.0, &a.view(), &b.view(), 0.0, &mut c.view_mut()).is_err());
    }

    #[test]
    fn reshaped_buffers_keep_their_allocation() {
        let mut a = Array2::<f32>::from_elem((100, 4), 7.0);
        let p = a.as_ptr();
        reshape_buffer(&mut a, (50, 6));
        assert_eq!((a.dim(), a.as_ptr()), ((50, 6), p));
        // Growing past the old length: the new elements are zero, the old ones kept.
        reshape_buffer(&mut a, (30, 20));
        assert_eq!(a.dim(), (30, 20));
        assert!(a.iter().take(300).all(|&v| v == 7.0));
        assert!(a.iter().skip(400).all(|&v| v == 0.0));
        reshape_buffer(&mut a, (0, 3));
        assert_eq!(a.dim(), (0, 3));
        // Shrinking and growing again within the longest length seen zeroes nothing and
        // keeps the allocation: the elements are the ones written before.
        let mut b = Array2::<f32>::from_elem((64, 8), 3.0);
        let p = b.as_ptr();
        reshape_buffer(&mut b, (10, 8)).fill(5.0);
        assert!(b.is_standard_layout() && b.as_slice().is_some_and(|s| s.len() == 80));
        reshape_buffer(&mut b, (60, 8));
        assert_eq!((b.dim(), b.as_ptr()), ((60, 8), p));
        assert!(b.iter().take(80).all(|&v| v == 5.0));
        assert!(b.iter().skip(80).all(|&v| v == 3.0));
        // A shape with no columns, then a full one again.
        reshape_buffer(&mut b, (5, 0));
        assert_eq!(b.dim(), (5, 0));
        assert_eq!(reshape_buffer(&mut b, (64, 8)).as_ptr(), p);
    }
}
