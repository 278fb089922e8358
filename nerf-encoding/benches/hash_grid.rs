//! The hash grid's encode and parameter backward on samples laid out as a training chunk
//! sees them (rays in random directions through the box, samples in order along each), for
//! the `fast` preset's grid (16 levels x 2 features, 2^17 entries, resolutions 16 to 512),
//! today's level-major passes (SIMD where the CPU has AVX-512 or AVX2, and the portable
//! ones) next to the point-major ones they replaced, in one run.
//! Throughput is in samples.
//!
//! Run: `cargo bench -p nerf-encoding --bench hash_grid`.
#![allow(clippy::unwrap_used, missing_docs)]

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use ndarray::Array2;
use nerf_encoding::{Encoding, HashGrid, HashGridConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

mod common;
use common::samples;

fn bench(c: &mut Criterion) {
    let config = HashGridConfig {
        log2_table_size: 17,
        finest_resolution: 512,
        ..HashGridConfig::default()
    };
    let grid = HashGrid::<f32>::new(config, 0).unwrap();
    let mut portable = grid.clone();
    portable.set_simd(false);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for (rays, per_ray) in [(256, 20), (2048, 20)] {
        let x = samples(rays, per_ray, &mut rng);
        let n = x.nrows();
        let width = grid.output_dim();
        let mut out = Array2::zeros((n, width));
        let d_out = Array2::from_shape_fn((n, width), |_| rng.random_range(-1e-3f32..1e-3));
        let mut d_params = vec![0.0f32; grid.num_params()];
        let mut group = c.benchmark_group(format!("hash_grid/{n}"));
        group.throughput(Throughput::Elements(n as u64));
        group.sample_size(20);
        group.bench_function("encode/point_major", |b| {
            b.iter(|| {
                grid.encode_point_major(&x.view(), &mut out.view_mut())
                    .unwrap();
                black_box(&out);
            });
        });
        group.bench_function("encode/level_major", |b| {
            b.iter(|| {
                grid.encode_into(&x.view(), &mut out.view_mut()).unwrap();
                black_box(&out);
            });
        });
        group.bench_function("encode/level_major_portable", |b| {
            b.iter(|| {
                portable
                    .encode_into(&x.view(), &mut out.view_mut())
                    .unwrap();
                black_box(&out);
            });
        });
        group.bench_function("backward/level_major_portable", |b| {
            b.iter(|| {
                portable
                    .backward_params(&x.view(), &d_out.view(), &mut d_params)
                    .unwrap();
                black_box(&d_params);
            });
        });
        group.bench_function("backward/point_major", |b| {
            b.iter(|| {
                grid.backward_params_point_major(&x.view(), &d_out.view(), &mut d_params)
                    .unwrap();
                black_box(&d_params);
            });
        });
        group.bench_function("backward/level_major", |b| {
            b.iter(|| {
                grid.backward_params(&x.view(), &d_out.view(), &mut d_params)
                    .unwrap();
                black_box(&d_params);
            });
        });
        group.finish();
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
