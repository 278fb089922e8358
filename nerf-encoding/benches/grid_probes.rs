//! Two probes of what other hash-grid layouts could buy at most, on the `fast`
//! grid (16 levels x 2 features, 2^17 entries, resolutions 16 to 512) and samples laid out
//! as a training chunk sees them (rays through random points of the box, in order along
//! each), in one run:
//! - **An f16 table**: the same passes over a table of 2^16 entries, which takes the bytes
//!   a 2^17-entry table of f16 values would (512 KiB a level instead of 1 MiB), the same
//!   number of entries read and written per sample. What halving the bytes is worth to the
//!   caches, before any conversion is paid for.
//! - **Samples sorted by cell**: the same samples in Morton order (10 bits per axis), so
//!   neighbours in space are neighbours in the batch. What the order is worth, before the
//!   sort (and the gather back to ray order) is paid for.
//!
//! Run: `cargo bench -p nerf-encoding --bench grid_probes`.
#![allow(clippy::unwrap_used, missing_docs)]

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use ndarray::Array2;
use nerf_encoding::{Encoding, HashGrid, HashGridConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

mod common;
use common::samples;

/// The rows of `x` in Morton order of their cell in a 1024^3 grid over `[-2, 2]^3`.
fn morton_sorted(x: &Array2<f32>) -> Array2<f32> {
    let spread = |v: u32| (0..10).fold(0_u32, |acc, b| acc | (((v >> b) & 1) << (3 * b)));
    let code = |r: usize| {
        (0..3).fold(0_u32, |acc, k| {
            let q = (((x[[r, k]] + 2.0) / 4.0 * 1024.0) as i64).clamp(0, 1023) as u32;
            acc | (spread(q) << k)
        })
    };
    let mut order: Vec<usize> = (0..x.nrows()).collect();
    order.sort_by_key(|&r| code(r));
    Array2::from_shape_fn((x.nrows(), 3), |(i, k)| x[[order[i], k]])
}

fn bench(c: &mut Criterion) {
    let grid = |log2_table_size| {
        HashGrid::<f32>::new(
            HashGridConfig {
                log2_table_size,
                finest_resolution: 512,
                ..HashGridConfig::default()
            },
            0,
        )
        .unwrap()
    };
    let (full, half) = (grid(17), grid(16));
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for (rays, per_ray) in [(256, 20), (2048, 20)] {
        let x = samples(rays, per_ray, &mut rng);
        let sorted = morton_sorted(&x);
        let n = x.nrows();
        let width = full.output_dim();
        let mut out = Array2::zeros((n, width));
        let d_out = Array2::from_shape_fn((n, width), |_| rng.random_range(-1e-3f32..1e-3));
        let mut group = c.benchmark_group(format!("grid_probes/{n}"));
        group.throughput(Throughput::Elements(n as u64));
        group.sample_size(20);
        for (name, g, x) in [
            ("2^17 f32, ray order", &full, &x),
            ("2^16 (f16 bytes), ray order", &half, &x),
            ("2^17 f32, Morton order", &full, &sorted),
        ] {
            let mut d_params = vec![0.0f32; g.num_params()];
            group.bench_function(format!("encode/{name}"), |b| {
                b.iter(|| {
                    g.encode_into(&x.view(), &mut out.view_mut()).unwrap();
                    black_box(&out);
                });
            });
            group.bench_function(format!("backward/{name}"), |b| {
                b.iter(|| {
                    g.backward_params(&x.view(), &d_out.view(), &mut d_params)
                        .unwrap();
                    black_box(&d_params);
                });
            });
        }
        group.finish();
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
