//! The optimizer's pass over a hash grid's table (in parallel chunks of 2^16 entries): 12.2M
//! parameters (16 levels of up to 2^19 two-feature entries, lego 800x800's grid) with a
//! gradient shaped as a late 800x800 step's (measured by `nerf train --resume` on a long
//! 800x800 run): 19% of the entries non-zero, in half of the 16-entry blocks. Three ways in one
//! run: `Adam::step_sparse` (blocks of 16, no branch per entry), the entry-by-entry lazy loop
//! it replaced (kept here as the baseline), and the dense `Adam::step`.
//!
//! Run: `cargo bench -p nerf-mlp --bench adam`.
#![allow(clippy::unwrap_used, missing_docs)]

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use nerf_mlp::{Adam, AdamConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const N: usize = 12_197_850;

/// A gradient with `N` entries: each 16-entry block active with probability 1/2, and in an
/// active block each two-feature entry non-zero with probability 0.38.
fn sparse_gradient() -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut g = vec![0.0_f32; N];
    let mut active = false;
    for i in (0..N).step_by(2) {
        if i % 16 == 0 {
            active = rng.random_bool(0.5);
        }
        if active && rng.random_bool(0.38) {
            g[i] = rng.random_range(-1e-3..1e-3);
            if i + 1 < N {
                g[i + 1] = rng.random_range(-1e-3..1e-3);
            }
        }
    }
    g
}

/// The lazy update entry by entry, with a branch on each gradient (the loop before blocks).
fn entry_by_entry(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], t: u64) {
    let c = AdamConfig {
        beta2: 0.99,
        ..AdamConfig::default()
    };
    let t = t as f64;
    let lr_t = (1e-2 * (1.0 - c.beta2.powf(t)).sqrt() / (1.0 - c.beta1.powf(t))) as f32;
    let (b1, b2, eps) = (c.beta1 as f32, c.beta2 as f32, c.epsilon as f32);
    if g.iter().any(|x| !x.is_finite()) {
        return;
    }
    for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
        if g == 0.0 {
            continue;
        }
        *m = b1 * *m + (1.0 - b1) * g;
        *v = b2 * *v + (1.0 - b2) * g * g;
        *p -= lr_t * *m / (v.sqrt() + eps);
    }
}

fn bench(c: &mut Criterion) {
    let g = sparse_gradient();
    let config = AdamConfig {
        beta2: 0.99,
        ..AdamConfig::default()
    };
    let mut group = c.benchmark_group("adam_hash_table");
    group.sample_size(10);
    group.throughput(Throughput::Elements(N as u64));
    let mut p = vec![0.1_f32; N];
    let mut adam = Adam::<f32>::new(config, N).unwrap();
    group.bench_function("step_sparse (blocks of 16)", |b| {
        b.iter(|| {
            adam.step_sparse(black_box(&mut p), black_box(&g), 1e-2)
                .unwrap()
        });
    });
    let (mut m, mut v) = (vec![0.0_f32; N], vec![0.0_f32; N]);
    let mut t = 0;
    group.bench_function("entry by entry (before)", |b| {
        b.iter(|| {
            t += 1;
            entry_by_entry(black_box(&mut p), black_box(&g), &mut m, &mut v, t);
        });
    });
    let mut dense = Adam::<f32>::new(config, N).unwrap();
    group.bench_function("step (dense)", |b| {
        b.iter(|| dense.step(black_box(&mut p), black_box(&g), 1e-2).unwrap());
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
