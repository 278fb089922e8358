//! Single-threaded f32 GEMM, 65536x256 by 256x256 (one 8x256 NeRF layer over 65536 samples),
//! on every backend we considered. Throughput is reported in elements per second where one
//! element is one floating-point operation, so `Gelem/s` reads as GFLOP/s.
//!
//! - `gemm-crate`: the pure-Rust `gemm` crate with AVX-512 kernels (our default).
//! - `matrixmultiply`: ndarray's own default `dot`.
//! - `openblas[<core>]`: Debian's OpenBLAS (`libopenblas-dev`), loaded at run time. The kernel
//!   it picked is in the name; run again with `OPENBLAS_CORETYPE=SkylakeX` to compare.
//! - `blis`: Debian's BLIS (`libblis-dev`), loaded at run time.
//!
//! System libraries that are not installed are skipped with a message.
//! Run: `cargo bench -p nerf-mlp --bench gemm` (or `make bench`).
#![allow(clippy::print_stderr, clippy::unwrap_used, missing_docs)]

use std::ffi::{CStr, c_char, c_int};
use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use libloading::{Library, Symbol};
use ndarray::Array2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const M: usize = 65536;
const K: usize = 256;
const N: usize = 256;

type CblasSgemm = unsafe extern "C" fn(
    c_int,
    c_int,
    c_int,
    c_int,
    c_int,
    c_int,
    f32,
    *const f32,
    c_int,
    *const f32,
    c_int,
    f32,
    *mut f32,
    c_int,
);
const ROW_MAJOR: c_int = 101;
const NO_TRANS: c_int = 111;

struct Cblas {
    name: String,
    sgemm: CblasSgemm,
    _lib: Library,
}

impl Cblas {
    fn run(&self, a: &Array2<f32>, b: &Array2<f32>, c: &mut Array2<f32>) {
        // SAFETY: standard, contiguous row-major operands of the declared sizes.
        unsafe {
            (self.sgemm)(
                ROW_MAJOR,
                NO_TRANS,
                NO_TRANS,
                M as c_int,
                N as c_int,
                K as c_int,
                1.0,
                a.as_ptr(),
                K as c_int,
                b.as_ptr(),
                N as c_int,
                0.0,
                c.as_mut_ptr(),
                N as c_int,
            );
        }
    }
}

fn load(soname: &str) -> Option<Library> {
    // SAFETY: loading a system BLAS runs its initialisers, which have no preconditions.
    match unsafe { Library::new(soname) } {
        Ok(lib) => Some(lib),
        Err(e) => {
            eprintln!("skipping {soname}: {e} (install it with apt-get, see README)");
            None
        }
    }
}

fn openblas() -> Option<Cblas> {
    let lib = load("libopenblas.so.0")?;
    // SAFETY: these are OpenBLAS's documented C entry points with these signatures.
    unsafe {
        let set_threads: Symbol<'_, unsafe extern "C" fn(c_int)> =
            lib.get(b"openblas_set_num_threads").ok()?;
        set_threads(1);
        let corename: Symbol<'_, unsafe extern "C" fn() -> *const c_char> =
            lib.get(b"openblas_get_corename").ok()?;
        let core = CStr::from_ptr(corename()).to_string_lossy().into_owned();
        let sgemm = *lib.get::<CblasSgemm>(b"cblas_sgemm").ok()?;
        Some(Cblas {
            name: format!("openblas[{core}]"),
            sgemm,
            _lib: lib,
        })
    }
}

fn blis() -> Option<Cblas> {
    let lib = load("libblis.so.4")?;
    // SAFETY: BLIS's CBLAS compatibility layer and its thread-count setter.
    unsafe {
        if let Ok(set_threads) = lib.get::<unsafe extern "C" fn(i64)>(b"bli_thread_set_num_threads")
        {
            set_threads(1);
        }
        let sgemm = *lib.get::<CblasSgemm>(b"cblas_sgemm").ok()?;
        Some(Cblas {
            name: "blis".to_owned(),
            sgemm,
            _lib: lib,
        })
    }
}

fn random(rows: usize, cols: usize, rng: &mut ChaCha8Rng) -> Array2<f32> {
    Array2::from_shape_simple_fn((rows, cols), || rng.random_range(-1.0..1.0))
}

/// Largest relative deviation between two results of the same product.
fn max_rel_diff(x: &Array2<f32>, y: &Array2<f32>) -> f32 {
    let scale = y.iter().fold(0.0_f32, |m, v| m.max(v.abs()));
    x.iter()
        .zip(y)
        .fold(0.0_f32, |m, (a, b)| m.max((a - b).abs()))
        / scale
}

fn bench_gemm(crit: &mut Criterion) {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let a = random(M, K, &mut rng);
    let b = random(K, N, &mut rng);
    let mut c = Array2::<f32>::zeros((M, N));
    eprintln!(
        "gemm crate kernels on this CPU: {}",
        nerf_mlp::gemm_kernel()
    );

    let reference = nerf_mlp::matmul(&a.view(), &b.view()).unwrap();
    let mut group = crit.benchmark_group(format!("sgemm_{M}x{K}x{N}_1thread"));
    group.throughput(Throughput::Elements((2 * M * N * K) as u64));
    group.sample_size(10);

    group.bench_function("gemm-crate", |bench| {
        bench.iter(|| {
            nerf_mlp::matmul_into(1.0, &a.view(), &b.view(), 0.0, &mut c.view_mut()).unwrap();
            black_box(&c);
        });
    });
    group.bench_function("matrixmultiply", |bench| {
        bench.iter(|| {
            ndarray::linalg::general_mat_mul(1.0, &a, &b, 0.0, &mut c);
            black_box(&c);
        });
    });
    for backend in [openblas(), blis()].into_iter().flatten() {
        backend.run(&a, &b, &mut c);
        let diff = max_rel_diff(&c, &reference);
        assert!(
            diff < 1e-5,
            "{} disagrees with the reference: {diff}",
            backend.name
        );
        group.bench_function(backend.name.clone(), |bench| {
            bench.iter(|| {
                backend.run(&a, &b, &mut c);
                black_box(&c);
            });
        });
    }
    group.finish();

    // The f64 path of the same product (exact gradient checks run in f64).
    let a64 = a.mapv(f64::from);
    let b64 = b.mapv(f64::from);
    let mut c64 = Array2::<f64>::zeros((M, N));
    let mut group = crit.benchmark_group(format!("dgemm_{M}x{K}x{N}_1thread"));
    group.throughput(Throughput::Elements((2 * M * N * K) as u64));
    group.sample_size(10);
    group.bench_function("gemm-crate", |bench| {
        bench.iter(|| {
            nerf_mlp::matmul_into(1.0, &a64.view(), &b64.view(), 0.0, &mut c64.view_mut()).unwrap();
            black_box(&c64);
        });
    });
    group.finish();
}

criterion_group!(benches, bench_gemm);
criterion_main!(benches);
