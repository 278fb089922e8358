//! The original NeRF's trained lego networks, fed the samples of `tf_reference_samples.json`
//! through our positional encoding, reproduce TensorFlow's sigma and rgb: this pins the
//! encoding order, the skip layout, the heads and the activations to the original.
#![allow(clippy::unwrap_used)]

use ndarray::Array2;
use nerf_encoding::{Encoding, PositionalEncoding};
use nerf_mlp::Mlp;
use nerf_tests::data_dir;

fn f32s(v: &serde_json::Value) -> Vec<f32> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number") as f32)
        .collect()
}

#[test]
fn lego_weights_reproduce_tensorflow() {
    let Some(dir) = data_dir("nerf_lego_weights") else {
        return;
    };
    let text = std::fs::read_to_string(dir.join("tf_reference_samples.json")).unwrap();
    let reference: serde_json::Value = serde_json::from_str(&text).unwrap();
    let z = f32s(&reference["z_vals"]);
    let pos_enc = PositionalEncoding::nerf_position();
    let dir_enc = PositionalEncoding::nerf_direction();
    let coarse = Mlp::<f32>::from_tf_weights(&dir.join("coarse")).unwrap();
    let fine = Mlp::<f32>::from_tf_weights(&dir.join("fine")).unwrap();
    assert_eq!(coarse.config().depth, 8);
    assert_eq!(coarse.config().skips, vec![4]);
    assert_eq!(
        (coarse.config().position_dim, coarse.config().direction_dim),
        (63, 27)
    );

    let examples = reference["examples"].as_array().unwrap();
    assert!(!examples.is_empty());
    let mut checked = 0;
    for ex in examples {
        let o = f32s(&ex["ray_o"]);
        let d = f32s(&ex["ray_d"]);
        let v = f32s(&ex["viewdir_unit"]);
        // Sample points as TensorFlow computes them, in f32: o + d * z.
        let points = Array2::from_shape_fn((z.len(), 3), |(i, j)| o[j] + d[j] * z[i]);
        let dirs = Array2::from_shape_fn((z.len(), 3), |(_, j)| v[j]);
        let p = pos_enc.encode(&points.view()).unwrap();
        let q = dir_enc.encode(&dirs.view()).unwrap();
        for (mlp, key) in [(&coarse, "coarse"), (&fine, "fine")] {
            let out = mlp.forward(&p.view(), Some(&q.view())).unwrap();
            let sigma_ref = f32s(&ex[format!("{key}_sigma")]);
            let rgb_ref: Vec<Vec<f32>> = ex[format!("{key}_rgb")]
                .as_array()
                .unwrap()
                .iter()
                .map(f32s)
                .collect();
            for i in 0..z.len() {
                // The original applies ReLU to the raw density in its renderer.
                let sigma = out.density[i].max(0.0);
                let tol = |r: f32| 1e-4_f32.max(1e-4 * r.abs());
                assert!(
                    (sigma - sigma_ref[i]).abs() <= tol(sigma_ref[i]),
                    "{key} pixel {} sample {i}: sigma {sigma} vs TF {}",
                    ex["pixel"],
                    sigma_ref[i]
                );
                for (c, &theirs) in rgb_ref[i].iter().enumerate() {
                    let ours = out.rgb[[i, c]];
                    assert!(
                        (ours - theirs).abs() <= tol(theirs),
                        "{key} pixel {} sample {i} channel {c}: rgb {ours} vs TF {theirs}",
                        ex["pixel"]
                    );
                }
                checked += 1;
            }
        }
    }
    assert!(checked >= 2 * examples.len() * z.len());
}

#[test]
fn damaged_weight_files_are_clear_errors() {
    let Some(dir) = data_dir("nerf_lego_weights") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    // A shapes file naming a tensor whose .bin is too short.
    for entry in std::fs::read_dir(dir.join("coarse")).unwrap() {
        let entry = entry.unwrap();
        std::fs::copy(entry.path(), tmp.path().join(entry.file_name())).unwrap();
    }
    let bin = tmp.path().join("dense3_kernel.bin");
    let bytes = std::fs::read(&bin).unwrap();
    std::fs::write(&bin, &bytes[..bytes.len() - 4]).unwrap();
    let err = Mlp::<f32>::from_tf_weights(tmp.path())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("dense3_kernel.bin") && err.contains("bytes"),
        "{err}"
    );
    std::fs::remove_file(tmp.path().join("rgb_bias.bin")).unwrap();
    std::fs::write(&bin, &bytes).unwrap();
    let err = Mlp::<f32>::from_tf_weights(tmp.path())
        .unwrap_err()
        .to_string();
    assert!(err.contains("rgb_bias.bin"), "{err}");
    let err = Mlp::<f32>::from_tf_weights(&tmp.path().join("nowhere"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("shapes.txt"), "{err}");
}

/// Our rays through pixel corners, for camera 0 of the half-resolution lego, equal the rays
/// the original TensorFlow code generated (`ray_o`, `ray_d`; `pixel` is `[row, column]`).
#[test]
fn rays_match_the_original() {
    let Some(dir) = data_dir("nerf_lego_weights") else {
        return;
    };
    let text = std::fs::read_to_string(dir.join("tf_reference_samples.json")).unwrap();
    let reference: serde_json::Value = serde_json::from_str(&text).unwrap();
    let m = &reference["camera_matrix"];
    let c2w = nerf_pose::nalgebra::Matrix4::from_fn(|r, c| {
        if r < 3 {
            m[r][c].as_f64().unwrap()
        } else if c == 3 {
            1.0
        } else {
            0.0
        }
    });
    let c2w = nerf_pose::CameraToWorld::from_matrix_reorthonormalized(&c2w, 1e-5).unwrap();
    let hwf = f32s(&reference["hwf"]);
    let (h, w, focal) = (hwf[0] as u32, hwf[1] as u32, f64::from(hwf[2]));
    let k =
        nerf_pose::Intrinsics::pinhole(focal, focal, 0.5 * f64::from(w), 0.5 * f64::from(h), w, h);
    for ex in reference["examples"].as_array().unwrap() {
        let px = ex["pixel"].as_array().unwrap();
        let (y, x) = (
            px[0].as_u64().unwrap() as u32,
            px[1].as_u64().unwrap() as u32,
        );
        let ray = nerf_render::pixel_ray(&c2w, &k, x, y, nerf_render::PIXEL_CORNER).unwrap();
        let (o, d) = (f32s(&ex["ray_o"]), f32s(&ex["ray_d"]));
        for c in 0..3 {
            assert!((ray.origin[c] - o[c]).abs() < 1e-5, "pixel {px:?} origin");
            assert!(
                (ray.direction[c] - d[c]).abs() < 1e-5,
                "pixel {px:?} direction {:?} vs {d:?}",
                ray.direction
            );
        }
        let unit = ray.unit_direction();
        let v = f32s(&ex["viewdir_unit"]);
        assert!((0..3).all(|c| (unit[c] - v[c]).abs() < 1e-5));
    }
}
