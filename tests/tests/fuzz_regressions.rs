//! Replays every committed fuzz seed (`fuzz/seeds/TARGET`) and every input a fuzzer ever
//! crashed on (`fuzz/regressions/TARGET`) through the parsers of `nerf_tests::fuzz`: none may
//! panic. `cargo test -p nerf-tests --test fuzz_regressions -- --ignored` rewrites the seeds.
#![allow(clippy::unwrap_used)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use nerf_colmap::{Camera, CameraModel, Image, Point2D, Point3D, TrackElement};
use nerf_mlp::{Adam, AdamConfig, ArrayState, Checkpoint, Mlp, MlpConfig, NetworkState};
use nerf_tests::fuzz::{TARGETS, run};
use npyz::WriterBuilder;

fn fuzz_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz")
}

fn files(dir: &Path) -> Vec<PathBuf> {
    let mut out: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|d| d.filter_map(|e| e.ok().map(|e| e.path())).collect())
        .unwrap_or_default();
    out.retain(|p| p.is_file());
    out.sort();
    out
}

/// The largest single allocation since the last reset: the replay checks that no input makes
/// a parser allocate far beyond its size (a count or length taken on trust). One test runs
/// in this binary, so no other test's allocations interfere.
struct Tracking;

static LARGEST: AtomicUsize = AtomicUsize::new(0);

// SAFETY: every call is forwarded to the system allocator unchanged.
unsafe impl GlobalAlloc for Tracking {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        LARGEST.fetch_max(layout.size(), Ordering::Relaxed);
        // SAFETY: the caller's contract is System's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        LARGEST.fetch_max(layout.size(), Ordering::Relaxed);
        // SAFETY: as above.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        LARGEST.fetch_max(new_size, Ordering::Relaxed);
        // SAFETY: as above.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: as above.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static ALLOCATOR: Tracking = Tracking;

/// Runs one input, checking that it neither panics, nor hangs, nor allocates more than a
/// bounded multiple of its size (deflated formats may inflate ~1000x).
fn replay(target: &str, name: &Path, data: &[u8]) -> bool {
    let inflation = if matches!(target, "npz_dataset" | "checkpoint") {
        1100
    } else {
        64
    };
    let limit = (1 << 20) + inflation * data.len();
    LARGEST.store(0, Ordering::Relaxed);
    let start = Instant::now();
    let outcome = std::panic::catch_unwind(|| run(target, data));
    let (largest, took) = (LARGEST.load(Ordering::Relaxed), start.elapsed());
    let accepted = outcome.unwrap_or_else(|_| panic!("{target}: {} panics", name.display()));
    assert!(
        largest <= limit,
        "{target}: {} ({} bytes) allocated {largest} bytes at once",
        name.display(),
        data.len()
    );
    // A hang check, not a timing: the fuzzer's timeouts were exponential blow-ups.
    assert!(
        took < Duration::from_secs(10),
        "{target}: {} took {took:?}",
        name.display()
    );
    accepted
}

/// Every committed seed, every crash a fuzzer found, and every seed cut at every length:
/// none panics, hangs or allocates without bound, and each target accepts a seed.
#[test]
fn seeds_regressions_and_truncations_are_handled() {
    for target in TARGETS {
        let seeds = files(&fuzz_dir().join("seeds").join(target));
        assert!(!seeds.is_empty(), "no seeds for {target}");
        let mut accepted = 0;
        for p in &seeds {
            let data = std::fs::read(p).unwrap();
            accepted += usize::from(replay(target, p, &data));
            let step = (data.len() / 200).max(1);
            for len in (0..data.len()).step_by(step) {
                replay(target, p, &data[..len]);
            }
        }
        assert!(
            accepted > 0,
            "no seed of {target} parses: the seeds are stale"
        );
        for p in files(&fuzz_dir().join("regressions").join(target)) {
            replay(target, &p, &std::fs::read(&p).unwrap());
        }
    }
}

fn camera(id: u32, model: CameraModel, params: Vec<f64>) -> Camera {
    Camera {
        id,
        model,
        width: 64,
        height: 48,
        params,
    }
}

fn small_model() -> (
    BTreeMap<u32, Camera>,
    BTreeMap<u32, Image>,
    BTreeMap<u64, Point3D>,
) {
    let cameras = BTreeMap::from([
        (
            1,
            camera(1, CameraModel::Pinhole, vec![50.0, 51.0, 32.0, 24.0]),
        ),
        (
            2,
            camera(2, CameraModel::SimpleRadial, vec![50.0, 32.0, 24.0, 0.01]),
        ),
    ]);
    let image = |id: u32, qvec: [f64; 4], tvec: [f64; 3], camera_id: u32| Image {
        id,
        qvec,
        tvec,
        camera_id,
        name: format!("im {id}.png"),
        points2d: vec![
            Point2D {
                x: 1.5,
                y: 2.5,
                point3d_id: Some(7),
            },
            Point2D {
                x: 10.0,
                y: 20.0,
                point3d_id: None,
            },
        ],
    };
    let images = BTreeMap::from([
        (1, image(1, [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 4.0], 1)),
        (2, image(2, [0.9, 0.1, 0.3, 0.0], [0.5, 0.0, 4.0], 2)),
        (3, image(3, [0.7, 0.0, 0.7, 0.1], [0.0, 0.2, 4.0], 1)),
    ]);
    let points = BTreeMap::from([(
        7,
        Point3D {
            id: 7,
            xyz: [0.1, 0.2, 0.3],
            rgb: [10, 20, 30],
            error: 0.5,
            track: vec![
                TrackElement {
                    image_id: 1,
                    point2d_idx: 0,
                },
                TrackElement {
                    image_id: 2,
                    point2d_idx: 0,
                },
            ],
        },
    )]);
    (cameras, images, points)
}

fn npy<T: npyz::AutoSerialize + Copy>(shape: &[u64], data: &[T]) -> Vec<u8> {
    let mut out = Vec::new();
    let mut w = npyz::WriteOptions::new()
        .default_dtype()
        .shape(shape)
        .writer(&mut out)
        .begin_nd()
        .unwrap();
    w.extend(data.iter().copied()).unwrap();
    w.finish().unwrap();
    out
}

fn npz(stored: bool, arrays: &[(&str, Vec<u64>, Vec<f32>)]) -> Vec<u8> {
    let mut w = npyz::npz::NpzWriter::new(std::io::Cursor::new(Vec::new()));
    let mut opts = npyz::zip::write::FileOptions::default();
    if stored {
        opts = opts.compression_method(npyz::zip::CompressionMethod::Stored);
    }
    for (name, shape, data) in arrays {
        let mut a = w
            .array::<f32>(name, opts)
            .unwrap()
            .default_dtype()
            .shape(shape)
            .begin_nd()
            .unwrap();
        a.extend(data.iter().copied()).unwrap();
        a.finish().unwrap();
    }
    w.zip_writer().finish().unwrap().into_inner()
}

#[test]
#[ignore = "rewrites fuzz/seeds; run by hand when a format changes"]
fn write_seeds() {
    let tmp = tempfile::tempdir().unwrap();
    let mut seeds: Vec<(&str, &str, Vec<u8>)> = Vec::new();
    let (cameras, images, points) = small_model();
    let file = |name: &str| tmp.path().join(name);
    nerf_colmap::write_cameras_binary(&file("c.bin"), &cameras).unwrap();
    nerf_colmap::write_images_binary(&file("i.bin"), &images).unwrap();
    nerf_colmap::write_points3d_binary(&file("p.bin"), &points).unwrap();
    nerf_colmap::write_cameras_text(&file("c.txt"), &cameras).unwrap();
    nerf_colmap::write_images_text(&file("i.txt"), &images).unwrap();
    nerf_colmap::write_points3d_text(&file("p.txt"), &points).unwrap();
    for (target, name) in [
        ("colmap_cameras_bin", "c.bin"),
        ("colmap_images_bin", "i.bin"),
        ("colmap_points3d_bin", "p.bin"),
        ("colmap_cameras_txt", "c.txt"),
        ("colmap_images_txt", "i.txt"),
        ("colmap_points3d_txt", "p.txt"),
    ] {
        seeds.push((target, "small", std::fs::read(file(name)).unwrap()));
    }
    seeds.push((
        "transforms_json",
        "blender",
        br#"{"camera_angle_x": 0.69, "frames": [
  {"file_path": "./train/r_0", "rotation": 0.01,
   "transform_matrix": [[-1, 0, 0, 0], [0, -0.73, 0.68, 2.7], [0, 0.68, 0.73, 2.95], [0, 0, 0, 1]]},
  {"file_path": "./train/r_1", "transform_matrix": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 4], [0, 0, 0, 1]]}]}"#
            .to_vec(),
    ));
    seeds.push((
        "transforms_json",
        "ngp",
        br#"{"fl_x": 50.5, "fl_y": 50.1, "cx": 32, "cy": 24, "w": 64, "h": 48, "k1": 0.01, "k2": 0, "p1": 0, "p2": 0,
 "aabb_scale": 16, "frames": [
  {"file_path": "images/a.png", "near": 0.5, "far": 6.0, "fl_x": 49.0, "w": 32, "h": 24,
   "transform_matrix": [[1, 0, 0, 0.5], [0, 0, -1, 0], [0, 1, 0, 4], [0, 0, 0, 1]]}]}"#
            .to_vec(),
    ));
    let pose = [
        1.0f32, 0.0, 0.0, 0.1, 0.0, 1.0, 0.0, 0.2, 0.0, 0.0, 1.0, 4.0, 0.0, 0.0, 0.0, 1.0,
    ];
    let poses: Vec<f32> = pose.iter().chain(pose.iter()).copied().collect();
    let pixels: Vec<f32> = (0..2 * 4 * 4 * 3).map(|i| (i % 7) as f32 / 7.0).collect();
    let arrays = [
        ("images", vec![2, 4, 4, 3], pixels),
        ("poses", vec![2, 4, 4], poses),
        ("focal", vec![], vec![5.0]),
    ];
    seeds.push(("npz_dataset", "stored", npz(true, &arrays)));
    seeds.push(("npz_dataset", "deflated", npz(false, &arrays)));
    let row = |t: f64| {
        let mut r = vec![
            0.0, 1.0, 0.0, t, 48.0, -1.0, 0.0, 0.0, 0.0, 64.0, 0.0, 0.0, 1.0, 4.0, 50.0,
        ];
        r.extend([1.5, 20.0]);
        r
    };
    let rows: Vec<f64> = row(0.0).into_iter().chain(row(0.3)).collect();
    seeds.push(("llff_poses_bounds", "f64", npy(&[2, 17], &rows)));
    let rows32: Vec<f32> = rows.iter().map(|&v| v as f32).collect();
    seeds.push(("llff_poses_bounds", "f32", npy(&[2, 17], &rows32)));
    let config = MlpConfig {
        width: 3,
        depth: 2,
        skips: vec![0],
        colour_width: 2,
        colour_depth: 1,
        ..MlpConfig::small(3, 2)
    };
    let mlp = Mlp::<f32>::new(config, 1).unwrap();
    let adam = Adam::new(AdamConfig::default(), mlp.num_params()).unwrap();
    let checkpoint = Checkpoint {
        networks: vec![NetworkState {
            name: "coarse".into(),
            mlp,
            adam: Some(adam),
        }],
        arrays: vec![ArrayState {
            name: "table".into(),
            values: vec![0.5, -0.25, 1.0, 2.0],
            adam: None,
        }],
        metadata: r#"{"step": 3}"#.into(),
    };
    nerf_mlp::save_checkpoint(&file("ckpt.npz"), &checkpoint).unwrap();
    seeds.push((
        "checkpoint",
        "small",
        std::fs::read(file("ckpt.npz")).unwrap(),
    ));

    for (target, name, bytes) in seeds {
        assert!(run(target, &bytes), "seed {target}/{name} does not parse");
        let dir = fuzz_dir().join("seeds").join(target);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join(name), bytes).unwrap();
    }
}
