//! The network learns: a small MLP fits a smooth 2-D function, and with positional encoding
//! it fits a high-frequency image that the unencoded network cannot (with a
//! margin).
#![allow(clippy::unwrap_used)]

use ndarray::{Array1, Array2};
use nerf_encoding::{Encoding, PositionalEncoding};
use nerf_mlp::{Activation, Adam, AdamConfig, Init, Mlp, MlpConfig};

/// A grid of `side x side` points in `[0, 1]^2` and the target grey level at each.
fn grid(side: usize, f: impl Fn(f32, f32) -> f32) -> (Array2<f32>, Array2<f32>) {
    let n = side * side;
    let xy = Array2::from_shape_fn((n, 2), |(i, j)| {
        let (r, c) = (i / side, i % side);
        (if j == 0 { c } else { r }) as f32 / (side - 1) as f32
    });
    let target = Array2::from_shape_fn((n, 3), |(i, _)| f(xy[[i, 0]], xy[[i, 1]]));
    (xy, target)
}

fn config(position_dim: usize, width: usize, depth: usize) -> MlpConfig {
    MlpConfig {
        position_dim,
        direction_dim: 0,
        width,
        depth,
        skips: vec![],
        colour_width: 0,
        colour_depth: 1,
        rgb_activation: Activation::Sigmoid,
        density_activation: Activation::Identity,
        init: Init::GlorotUniform,
    }
}

/// Full-batch Adam on the rgb MSE; returns (initial MSE, final MSE).
fn fit(
    mlp: &mut Mlp<f32>,
    input: &Array2<f32>,
    target: &Array2<f32>,
    steps: usize,
    lr: f64,
) -> (f32, f32) {
    let mut adam = Adam::new(AdamConfig::default(), mlp.num_params()).unwrap();
    let n = input.nrows();
    let zero_density = Array1::<f32>::zeros(n);
    let mse = |mlp: &Mlp<f32>| {
        let out = mlp.forward(&input.view(), None).unwrap();
        (&out.rgb - target).mapv(|d| d * d).mean().unwrap()
    };
    let initial = mse(mlp);
    for _ in 0..steps {
        let (out, mut cache) = mlp.forward_train(&input.view(), None).unwrap();
        // d/d rgb of mean((rgb - target)^2) over all 3n entries.
        let d_rgb = (&out.rgb - target) * (2.0 / (3 * n) as f32);
        let mut grads = vec![0.0; mlp.num_params()];
        mlp.backward(&mut cache, &d_rgb.view(), &zero_density.view(), &mut grads)
            .unwrap();
        adam.step(mlp.params_mut(), &grads, lr).unwrap();
    }
    (initial, mse(mlp))
}

fn psnr(mse: f32) -> f32 {
    -10.0 * mse.log10()
}

#[test]
fn fitting_a_smooth_function_lowers_the_loss_100_fold() {
    let (xy, target) = grid(16, |x, y| {
        0.5 + 0.35 * (2.0 * x).sin() * (3.0 * y - 1.0).cos()
    });
    let mut mlp = Mlp::<f32>::new(config(2, 64, 2), 7).unwrap();
    let (initial, last) = fit(&mut mlp, &xy, &target, 1500, 5e-3);
    assert!(
        last * 100.0 <= initial,
        "MSE {initial} -> {last}: less than a 100-fold drop"
    );
}

#[test]
fn encoding_fits_high_frequencies_the_unencoded_network_cannot() {
    // Four periods across the image in each direction.
    let (xy, target) = grid(32, |x, y| {
        let k = 4.0 * std::f32::consts::TAU;
        0.5 + 0.4 * (k * x).sin() * (k * y).sin()
    });
    let steps = 600;
    let mut plain = Mlp::<f32>::new(config(2, 64, 2), 11).unwrap();
    let (_, plain_mse) = fit(&mut plain, &xy, &target, steps, 5e-3);

    let pe = PositionalEncoding::new(2, 6, true, std::f64::consts::PI).unwrap();
    let encoded_input = pe.encode(&xy.view()).unwrap();
    let mut encoded = Mlp::<f32>::new(config(pe.output_dim(), 64, 2), 11).unwrap();
    let (_, encoded_mse) = fit(&mut encoded, &encoded_input, &target, steps, 5e-3);

    let (p_plain, p_encoded) = (psnr(plain_mse), psnr(encoded_mse));
    assert!(
        p_encoded >= 25.0,
        "encoded network reached only {p_encoded:.1} dB"
    );
    assert!(
        p_encoded >= p_plain + 10.0,
        "encoded {p_encoded:.1} dB vs unencoded {p_plain:.1} dB: the margin is under 10 dB"
    );
}
