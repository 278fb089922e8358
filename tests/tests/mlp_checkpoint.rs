//! Checkpoints: save -> load gives bit-identical outputs and optimizer state; damaged or
//! mismatched files are clear errors naming the file.
#![allow(clippy::unwrap_used)]

use ndarray::Array2;
use nerf_mlp::{
    Adam, AdamConfig, ArrayState, Checkpoint, Mlp, MlpConfig, MlpError, NetworkState,
    load_checkpoint, save_checkpoint,
};
use npyz::WriterBuilder;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn trained_state(seed: u64) -> (NetworkState<f32>, Array2<f32>, Array2<f32>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut mlp = Mlp::<f32>::new(MlpConfig::small(9, 6), seed).unwrap();
    let mut adam = Adam::new(AdamConfig::default(), mlp.num_params()).unwrap();
    let pos = Array2::from_shape_simple_fn((16, 9), || rng.random_range(-1.0..1.0));
    let dir = Array2::from_shape_simple_fn((16, 6), || rng.random_range(-1.0..1.0));
    for _ in 0..3 {
        let (out, mut cache) = mlp.forward_train(&pos.view(), Some(&dir.view())).unwrap();
        let mut grads = vec![0.0; mlp.num_params()];
        mlp.backward(&mut cache, &out.rgb.view(), &out.density.view(), &mut grads)
            .unwrap();
        adam.step(mlp.params_mut(), &grads, 1e-3).unwrap();
    }
    let state = NetworkState {
        name: "coarse".into(),
        mlp,
        adam: Some(adam),
    };
    (state, pos, dir)
}

fn save_single(path: &std::path::Path, state: NetworkState<f32>) {
    let ckpt = Checkpoint {
        networks: vec![state],
        arrays: vec![],
        metadata: String::new(),
    };
    save_checkpoint(path, &ckpt).unwrap();
}

#[test]
fn save_load_is_bit_identical() {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("ckpt.npz");
    let (state, pos, dir) = trained_state(1);
    let tiny = NetworkState {
        name: "fine".into(),
        mlp: Mlp::<f32>::new(MlpConfig::tiny(9), 2).unwrap(),
        adam: None,
    };
    let deep_colour = NetworkState {
        name: "deep_colour".into(),
        mlp: Mlp::<f32>::new(
            MlpConfig {
                colour_depth: 3,
                ..MlpConfig::small(9, 6)
            },
            4,
        )
        .unwrap(),
        adam: None,
    };
    let mut grid_adam = Adam::new(AdamConfig::default(), 5).unwrap();
    grid_adam
        .step(&mut [0.5; 5], &[0.1, -0.2, 0.0, 0.3, 1.0], 1e-2)
        .unwrap();
    let ckpt = Checkpoint {
        networks: vec![state.clone(), tiny.clone(), deep_colour],
        arrays: vec![
            ArrayState {
                name: "hash_grid".into(),
                values: vec![1.0, -2.5, 3.25, f32::MIN_POSITIVE, 7.0],
                adam: Some(grid_adam),
            },
            ArrayState {
                name: "occupancy".into(),
                values: vec![0.0; 3],
                adam: None,
            },
        ],
        metadata: r#"{"step": 3}"#.into(),
    };
    save_checkpoint(&path, &ckpt).unwrap();
    let loaded = load_checkpoint::<f32>(&path).unwrap();
    assert_eq!(loaded, ckpt);
    let a = state.mlp.forward(&pos.view(), Some(&dir.view())).unwrap();
    let b = loaded.networks[0]
        .mlp
        .forward(&pos.view(), Some(&dir.view()))
        .unwrap();
    let bits = |x: &Array2<f32>| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&a.rgb), bits(&b.rgb));
    assert_eq!(
        a.density.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
        b.density.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
    );
    // Overwriting goes through a temporary file: no stray files remain.
    save_checkpoint(&path, &ckpt).unwrap();
    let names: Vec<_> = std::fs::read_dir(tmp.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names.len(), 1, "{names:?}");
}

/// A network written before the colour branch's depth was a setting has the one layer it
/// was built with.
#[test]
fn a_config_without_colour_depth_has_one_colour_layer() {
    let mut value = serde_json::to_value(MlpConfig {
        colour_depth: 2,
        ..MlpConfig::small(9, 6)
    })
    .unwrap();
    value
        .as_object_mut()
        .unwrap()
        .remove("colour_depth")
        .unwrap();
    let old: MlpConfig = serde_json::from_value(value).unwrap();
    assert_eq!(old, MlpConfig::small(9, 6));
    assert_eq!(old.colour_depth, 1);
}

#[test]
fn damaged_files_are_errors_naming_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("ckpt.npz");
    let (state, _, _) = trained_state(3);
    save_single(&path, state);
    let bytes = std::fs::read(&path).unwrap();

    let truncated = tmp.path().join("truncated.npz");
    std::fs::write(&truncated, &bytes[..bytes.len() / 2]).unwrap();
    let err = load_checkpoint::<f32>(&truncated).unwrap_err();
    assert!(matches!(err, MlpError::BadFile { .. }), "{err}");
    assert!(err.to_string().contains("truncated.npz"), "{err}");

    let err = load_checkpoint::<f64>(&path).unwrap_err().to_string();
    assert!(err.contains("written with f32"), "{err}");

    let missing = tmp.path().join("missing.npz");
    assert!(matches!(
        load_checkpoint::<f32>(&missing),
        Err(MlpError::Io { .. })
    ));

    let garbage = tmp.path().join("garbage.npz");
    std::fs::write(&garbage, b"not a zip at all").unwrap();
    assert!(
        load_checkpoint::<f32>(&garbage)
            .unwrap_err()
            .to_string()
            .contains("garbage.npz")
    );
}

/// A checkpoint whose header records another architecture than its arrays hold.
#[test]
fn architecture_mismatch_is_an_error() {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("ckpt.npz");
    let (state, _, _) = trained_state(4);
    save_single(&path, state);

    // Copy every array, but record a wider network in the header.
    let forged = tmp.path().join("forged.npz");
    rewrite(
        &path,
        &forged,
        |json| json["networks"][0]["config"]["width"] = serde_json::json!(129),
        |_, _| {},
    );
    let err = load_checkpoint::<f32>(&forged).unwrap_err().to_string();
    assert!(err.contains("forged.npz") && err.contains("shape"), "{err}");
}

/// Copies the checkpoint at `from` to `to`, editing its JSON header and its arrays on the way.
fn rewrite(
    from: &std::path::Path,
    to: &std::path::Path,
    edit_header: impl FnOnce(&mut serde_json::Value),
    mut edit_array: impl FnMut(&str, &mut Vec<f32>),
) {
    let mut archive = npyz::npz::NpzArchive::open(from).unwrap();
    let names: Vec<String> = archive.array_names().map(str::to_owned).collect();
    let header: Vec<u8> = archive
        .by_name("header")
        .unwrap()
        .unwrap()
        .into_vec()
        .unwrap();
    let mut json: serde_json::Value = serde_json::from_slice(&header).unwrap();
    edit_header(&mut json);
    let header = serde_json::to_vec(&json).unwrap();
    let mut w = npyz::npz::NpzWriter::create(to).unwrap();
    let opts = npyz::zip::write::FileOptions::default();
    let mut a = w
        .array::<u8>("header", opts)
        .unwrap()
        .default_dtype()
        .shape(&[header.len() as u64])
        .begin_nd()
        .unwrap();
    a.extend(header.iter().copied()).unwrap();
    a.finish().unwrap();
    for name in names.iter().filter(|n| *n != "header") {
        let file = archive.by_name(name).unwrap().unwrap();
        let shape = file.shape().to_vec();
        let mut data: Vec<f32> = file.into_vec().unwrap();
        edit_array(name, &mut data);
        let mut a = w
            .array::<f32>(name, opts)
            .unwrap()
            .default_dtype()
            .shape(&shape)
            .begin_nd()
            .unwrap();
        a.extend(data).unwrap();
        a.finish().unwrap();
    }
}

/// One changed value anywhere is caught by the header's checksum.
#[test]
fn a_changed_value_fails_the_checksum() {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("ckpt.npz");
    let (state, _, _) = trained_state(5);
    save_single(&path, state);
    let mut changed = 0;
    let bad = tmp.path().join("bad.npz");
    rewrite(
        &path,
        &bad,
        |_| {},
        |name, data| {
            if name.ends_with("adam_v") && changed == 0 {
                let mid = data.len() / 2;
                data[mid] += 1e-3;
                changed += 1;
            }
        },
    );
    assert_eq!(changed, 1);
    let err = load_checkpoint::<f32>(&bad).unwrap_err().to_string();
    assert!(
        err.contains("bad.npz") && err.contains("checksum mismatch"),
        "{err}"
    );

    // An untouched copy passes, and a version 1 file (no checksum) is still read.
    let copy = tmp.path().join("copy.npz");
    rewrite(&path, &copy, |_| {}, |_, _| {});
    assert_eq!(
        load_checkpoint::<f32>(&copy).unwrap(),
        load_checkpoint::<f32>(&path).unwrap()
    );
    let v1 = tmp.path().join("v1.npz");
    rewrite(
        &path,
        &v1,
        |json| {
            json["version"] = serde_json::json!(1);
            json.as_object_mut().unwrap().remove("crc32");
            json.as_object_mut().unwrap().remove("values");
        },
        |_, _| {},
    );
    assert!(load_checkpoint::<f32>(&v1).is_ok());
}

/// A header that claims a network far larger than the file is refused before allocating.
#[test]
fn a_header_claiming_a_huge_network_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("ckpt.npz");
    let (state, _, _) = trained_state(6);
    save_single(&path, state);
    for (width, depth) in [(1u64 << 40, 2u64), (256, 1 << 40), (1 << 62, 1 << 62)] {
        let huge = tmp.path().join("huge.npz");
        rewrite(
            &path,
            &huge,
            |json| {
                json["networks"][0]["config"]["width"] = serde_json::json!(width);
                json["networks"][0]["config"]["depth"] = serde_json::json!(depth);
            },
            |_, _| {},
        );
        let err = load_checkpoint::<f32>(&huge).unwrap_err().to_string();
        assert!(
            err.contains("huge.npz") && err.contains("more parameters than a file"),
            "{err}"
        );
    }
}

proptest::proptest! {
    /// The closed-form parameter count matches the network actually built.
    #[test]
    fn num_params_matches_the_built_network(
        position_dim in 1usize..40,
        direction_dim in 0usize..30,
        width in 1usize..40,
        depth in 1usize..6,
        skips in proptest::collection::vec(0usize..6, 0..3),
        colour_width in 1usize..20,
        colour_depth in 1usize..4,
    ) {
        let skips: Vec<usize> = skips.into_iter().filter(|&s| s < depth).collect();
        let config = MlpConfig {
            position_dim,
            direction_dim,
            width,
            depth,
            skips,
            colour_width,
            colour_depth,
            ..MlpConfig::small(position_dim, direction_dim)
        };
        let built = Mlp::<f32>::zeros(config.clone()).unwrap().num_params();
        proptest::prop_assert_eq!(config.num_params(), Some(built));
    }
}
