//! The network's forward, and forward + backward, on 65,536 samples: the original 8x256 network
//! with view directions and the "NeRF from Nothing" tutorial's 2x128, in f32 and f64, next to the
//! plain GEMM of one 256-wide layer on the same run. Throughput is in FLOPs (two per multiply-add
//! of the dense layers; forward + backward counts three times the forward), so `Gelem/s` reads as
//! GFLOP/s; samples/s = FLOP/s / (FLOP per sample, printed at start).
//!
//! Also printed: the peak heap of one 65,536-sample forward + backward of the 8x256 network
//! (a counting allocator), and a two-thread variant (rayon over four batch chunks, each on a
//! single-threaded GEMM) for the parallelism choice.
//!
//! Run: `cargo bench -p nerf-mlp --bench mlp`.
#![allow(clippy::print_stderr, clippy::unwrap_used, missing_docs)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::hint::black_box;
use std::sync::atomic::{AtomicUsize, Ordering};

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use ndarray::{Array1, Array2, s};
use nerf_mlp::{ForwardCache, Mlp, MlpConfig, Scalar};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

struct Counting;
static CURRENT: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

// SAFETY: forwards to the system allocator and only counts bytes.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        // SAFETY: same contract as the caller's.
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            let now = CURRENT.fetch_add(layout.size(), Ordering::Relaxed) + layout.size();
            PEAK.fetch_max(now, Ordering::Relaxed);
        }
        p
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) };
        CURRENT.fetch_sub(layout.size(), Ordering::Relaxed);
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

const N: usize = 65536;

struct Batch<T> {
    pos: Array2<T>,
    dir: Array2<T>,
    d_rgb: Array2<T>,
    d_density: Array1<T>,
}

fn batch<T: Scalar>(rng: &mut ChaCha8Rng) -> Batch<T> {
    let mut r = |rows, cols| {
        Array2::from_shape_simple_fn((rows, cols), || {
            T::from(rng.random_range(-1.0..1.0)).unwrap()
        })
    };
    Batch {
        pos: r(N, 63),
        dir: r(N, 27),
        d_rgb: r(N, 3),
        d_density: r(N, 1).column(0).to_owned(),
    }
}

fn forward_backward<T: Scalar>(
    mlp: &Mlp<T>,
    b: &Batch<T>,
    rows: std::ops::Range<usize>,
    cache: &mut ForwardCache<T>,
    grads: &mut [T],
) {
    let pos = b.pos.slice(s![rows.clone(), ..]);
    let dir = b.dir.slice(s![rows.clone(), ..]);
    mlp.forward_train_into(&pos, Some(&dir), cache).unwrap();
    mlp.backward(
        cache,
        &b.d_rgb.slice(s![rows.clone(), ..]),
        &b.d_density.slice(s![rows]),
        grads,
    )
    .unwrap();
}

fn bench_network<T: Scalar>(
    crit: &mut Criterion,
    name: &str,
    config: MlpConfig,
    b: &Batch<T>,
    parallel: bool,
) {
    let mlp = Mlp::<T>::new(config, 1).unwrap();
    let forward_flops = (2 * mlp.macs_per_sample() * N) as u64;
    eprintln!(
        "{name}: {:.4} MFLOP per sample forward, {} parameters",
        2.0 * mlp.macs_per_sample() as f64 / 1e6,
        mlp.num_params()
    );
    let mut group = crit.benchmark_group(format!("mlp_{N}_samples"));
    group.sample_size(10);
    group.throughput(Throughput::Elements(forward_flops));
    group.bench_function(format!("{name}/forward"), |bench| {
        bench.iter(|| black_box(mlp.forward(&b.pos.view(), Some(&b.dir.view())).unwrap()));
    });
    group.throughput(Throughput::Elements(3 * forward_flops));
    let mut grads = vec![T::zero(); mlp.num_params()];
    let mut cache = ForwardCache::default();
    group.bench_function(format!("{name}/forward_backward"), |bench| {
        bench.iter(|| {
            forward_backward(&mlp, b, 0..N, &mut cache, &mut grads);
            black_box(&grads);
        });
    });
    if parallel {
        let chunks = 4;
        let mut caches: Vec<ForwardCache<T>> =
            (0..chunks).map(|_| ForwardCache::default()).collect();
        group.bench_function(
            format!(
                "{name}/forward_backward_rayon{}",
                rayon::current_num_threads()
            ),
            |bench| {
                bench.iter(|| {
                    let partial: Vec<Vec<T>> = caches
                        .par_iter_mut()
                        .enumerate()
                        .map(|(c, cache)| {
                            let mut g = vec![T::zero(); mlp.num_params()];
                            let rows = c * N / chunks..(c + 1) * N / chunks;
                            forward_backward(&mlp, b, rows, cache, &mut g);
                            g
                        })
                        .collect();
                    let mut total = vec![T::zero(); mlp.num_params()];
                    for g in partial {
                        total.iter_mut().zip(g).for_each(|(t, v)| *t += v);
                    }
                    black_box(total)
                });
            },
        );
    }
    group.finish();
}

fn bench_mlp(crit: &mut Criterion) {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let b32 = batch::<f32>(&mut rng);

    // Peak heap of one forward + backward of the 8x256 network (inputs excluded).
    let mlp = Mlp::<f32>::new(MlpConfig::original(63, 27), 1).unwrap();
    let mut grads = vec![0.0_f32; mlp.num_params()];
    let base = CURRENT.load(Ordering::Relaxed);
    PEAK.store(base, Ordering::Relaxed);
    forward_backward(&mlp, &b32, 0..N, &mut ForwardCache::default(), &mut grads);
    let peak = PEAK.load(Ordering::Relaxed) - base;
    eprintln!(
        "peak heap of a {N}-sample forward + backward, 8x256 f32: {:.0} MiB",
        peak as f64 / (1 << 20) as f64
    );

    // The plain product of one 256-wide layer, same run.
    let a = Array2::from_shape_simple_fn((N, 256), || rng.random_range(-1.0..1.0_f32));
    let w = Array2::from_shape_simple_fn((256, 256), || rng.random_range(-1.0..1.0_f32));
    let mut c = Array2::<f32>::zeros((N, 256));
    let mut group = crit.benchmark_group(format!("mlp_{N}_samples"));
    group.sample_size(10);
    group.throughput(Throughput::Elements((2 * N * 256 * 256) as u64));
    group.bench_function("plain_sgemm_65536x256x256", |bench| {
        bench.iter(|| {
            nerf_mlp::matmul_into(1.0, &a.view(), &w.view(), 0.0, &mut c.view_mut()).unwrap();
            black_box(&c);
        });
    });
    group.finish();

    bench_network(
        crit,
        "original_8x256_f32",
        MlpConfig::original(63, 27),
        &b32,
        true,
    );
    bench_network(
        crit,
        "small_2x128_f32",
        MlpConfig::small(63, 27),
        &b32,
        false,
    );
    drop(b32);
    let b64 = batch::<f64>(&mut rng);
    bench_network(
        crit,
        "original_8x256_f64",
        MlpConfig::original(63, 27),
        &b64,
        false,
    );
    bench_network(
        crit,
        "small_2x128_f64",
        MlpConfig::small(63, 27),
        &b64,
        false,
    );
}

criterion_group!(benches, bench_mlp);
criterion_main!(benches);
