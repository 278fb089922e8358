//! What the hash-grid benches share.

use ndarray::Array2;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// `rays` rays of `per_ray` evenly spaced samples, through random points of the box.
pub fn samples(rays: usize, per_ray: usize, rng: &mut ChaCha8Rng) -> Array2<f32> {
    let mut x = Array2::zeros((rays * per_ray, 3));
    for r in 0..rays {
        let centre: [f32; 3] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
        let mut d: [f32; 3] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
        let norm = d.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-3);
        d.iter_mut().for_each(|v| *v /= norm);
        for s in 0..per_ray {
            let t = (s as f32 / per_ray as f32 - 0.5) * 2.0;
            for k in 0..3 {
                x[[r * per_ray + s, k]] = centre[k] + t * d[k];
            }
        }
    }
    x
}
