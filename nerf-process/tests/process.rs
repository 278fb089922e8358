//! `nerf process` end to end: known poses recovered from a rendered video through the real
//! COLMAP and ffmpeg, COLMAP's renamed options through a stand-in, and the quirks of phone
//! footage (EXIF rotation, mixed sizes, odd files, broken videos), each a clear error or
//! warning with nothing half-written.
#![allow(clippy::unwrap_used, clippy::print_stderr)]

use std::path::{Path, PathBuf};
use std::process::Command;

use image::{ImageEncoder, Rgb, RgbImage};
use nerf_process::{ProcessError, ProcessOptions, Stage};

/// In CI the programs must be there (a test that skips cannot pass by skipping).
fn tools_required() -> bool {
    std::env::var_os("NERF_REQUIRE_TOOLS").is_some()
}

fn have(program: &str) -> bool {
    let found = Command::new(program)
        .arg(if program == "colmap" {
            "-h"
        } else {
            "-version"
        })
        .env("QT_QPA_PLATFORM", "offscreen")
        .output()
        .is_ok_and(|o| o.status.success());
    if !found {
        assert!(
            !tools_required(),
            "NERF_REQUIRE_TOOLS: {program} is missing"
        );
        eprintln!("skipped: {program} is not installed");
    }
    found
}

/// Warnings collected.
#[derive(Default)]
struct Seen {
    warnings: Vec<String>,
    stages: Vec<(Stage, bool)>,
}

impl nerf_process::Observer for Seen {
    fn warning(&mut self, message: &str) {
        self.warnings.push(message.into());
    }
    fn finished(&mut self, record: &nerf_process::StageRecord) {
        self.stages.push((record.stage, record.skipped));
    }
}

fn encode_video(frames: &Path, pattern: &str, out: &Path, extra: &[&str]) {
    let status = Command::new("ffmpeg")
        .args(["-v", "error", "-y", "-framerate", "10", "-i"])
        .arg(frames.join(pattern))
        .args(extra)
        .args(["-c:v", "libx264", "-pix_fmt", "yuv420p", "-crf", "18"])
        .arg(out)
        .status()
        .unwrap();
    assert!(status.success());
}

#[test]
fn known_poses_are_recovered_from_a_video_of_the_textured_scene() {
    if !have("colmap") || !have("ffmpeg") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let config = nerf_scene::SceneConfig {
        width: 192,
        height: 192,
        train_views: 48,
        test_views: 1,
        supersample: 2,
        textured: true,
        orbit: true,
        ..Default::default()
    };
    let scene = dir.path().join("scene");
    nerf_scene::write_blender(&config, &scene).unwrap();
    // The video is named after the frames, so that its frames' names (r_000.jpg ...) match
    // the ground truth's.
    let video = dir.path().join("r.mp4");
    encode_video(&scene.join("train"), "r_%03d.png", &video, &[]);
    let mut options = ProcessOptions::new(vec![video], dir.path().join("capture"));
    options.frames = 48;
    let mut seen = Seen::default();
    let record = nerf_process::process(&options, &mut seen).unwrap();
    assert!(
        record.registered_fraction() >= 0.9,
        "registered {} of {}",
        record.registered,
        record.given
    );
    assert_eq!(record.given, 48);
    let model = options.out.join("sparse/0");
    let rec = nerf_colmap::Reconstruction::read(&model).unwrap();
    let converted =
        nerf_colmap::colmap_to_nerf(&rec, &nerf_colmap::ConvertOptions::default(), &model).unwrap();
    let gt_path = scene.join("transforms_train.json");
    let gt = nerf_colmap::TransformsJson::read(&gt_path).unwrap();
    let report = nerf_colmap::compare_to_ground_truth(&converted, &gt, &gt_path).unwrap();
    assert!(
        report.median_rotation_deg <= 1.0,
        "median rotation error {} degrees",
        report.median_rotation_deg
    );
    // The capture loads as a dataset, and is no longer marked in progress.
    assert!(!nerf_process::in_progress(&options.out));
    let data = nerf_data::load(
        &options.out,
        &nerf_data::LoadOptions {
            cameras_only: true,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(data.views.len(), record.registered);

    // A re-run skips every stage; --force would redo them.
    let mut again = Seen::default();
    nerf_process::process(&options, &mut again).unwrap();
    assert!(
        again.stages.iter().all(|(_, skipped)| *skipped),
        "{:?}",
        again.stages
    );
    // A changed matching option redoes matching and mapping only.
    options.overlap = 5;
    let mut changed = Seen::default();
    nerf_process::process(&options, &mut changed).unwrap();
    let redone: Vec<Stage> = changed
        .stages
        .iter()
        .filter(|(_, skipped)| !skipped)
        .map(|(s, _)| *s)
        .collect();
    assert_eq!(redone, [Stage::Matching, Stage::Mapping]);
}

/// A stand-in for a COLMAP that knows only the new option names (3.13 renamed
/// `SiftExtraction.use_gpu` and `SiftMatching.use_gpu`): it refuses the old ones, records
/// the arguments it was given and makes no model.
fn new_colmap(dir: &Path) -> PathBuf {
    let script = dir.join("colmap");
    let args = dir.join("args.txt");
    let text = format!(
        r#"#!/bin/sh
if [ "$1" = "-h" ]; then echo "COLMAP 3.13.0 -- Structure-from-Motion and Multi-View Stereo"; exit 0; fi
if [ "$2" = "-h" ]; then
  echo "  --database_path arg"
  case "$1" in
    feature_extractor) echo "  --FeatureExtraction.use_gpu arg (=1)"; echo "  --FeatureExtraction.max_image_size arg (=3200)"; echo "  --SiftExtraction.max_num_features arg (=8192)";;
    *_matcher|matches_importer) echo "  --FeatureMatching.use_gpu arg (=1)";;
  esac
  exit 0
fi
echo "$@" >> {args}
for a in "$@"; do
  case "$a" in --SiftExtraction.use_gpu|--SiftMatching.use_gpu) echo "Failed to parse options - unrecognised option '$a'" >&2; exit 1;; esac
done
if [ "$1" = mapper ]; then echo "Finding good initial image pair"; echo "ERROR: failed to create sparse model" >&2; exit 1; fi
touch "$3"
echo "Processed file [1/1]"
"#,
        args = args.display()
    );
    std::fs::write(&script, text).unwrap();
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&script, std::fs::Permissions::from_mode(0o755)).unwrap();
    }
    script
}

fn photos(dir: &Path, n: usize) -> PathBuf {
    let photos = dir.join("photos");
    std::fs::create_dir_all(&photos).unwrap();
    for i in 0..n {
        let img = RgbImage::from_fn(64, 48, |x, y| {
            Rgb([(x * 4) as u8, (y * 5) as u8, (i * 20) as u8])
        });
        img.save(photos.join(format!("IMG_{i}.jpg"))).unwrap();
    }
    photos
}

#[test]
fn newer_colmap_option_names_are_used_when_the_program_knows_only_those() {
    let dir = tempfile::tempdir().unwrap();
    let colmap = new_colmap(dir.path());
    let mut options = ProcessOptions::new(vec![photos(dir.path(), 4)], dir.path().join("capture"));
    options.colmap = colmap;
    let err = nerf_process::process(&options, &mut ()).unwrap_err();
    // Extraction and matching ran under the new names; the mapper's failure names its
    // stage, quotes the log and says what to try.
    let ProcessError::Stage {
        stage,
        tail,
        advice,
        ..
    } = &err
    else {
        panic!("{err}");
    };
    assert_eq!(*stage, Stage::Mapping, "{err}");
    assert!(tail.contains("failed to create sparse model"), "{tail}");
    assert!(advice.contains("--matcher exhaustive"), "{advice}");
    let args = std::fs::read_to_string(dir.path().join("args.txt")).unwrap();
    assert!(args.contains("--FeatureExtraction.use_gpu 0"), "{args}");
    assert!(args.contains("--FeatureMatching.use_gpu 0"), "{args}");
    assert!(!args.contains("SiftExtraction.use_gpu"), "{args}");
    // The interrupted capture is refused by the loaders until a run finishes it.
    assert!(nerf_process::in_progress(&options.out));
    let e = nerf_data::detect(&options.out).unwrap_err().to_string();
    assert!(e.contains("still being made"), "{e}");
}

#[test]
fn a_missing_colmap_is_named_with_its_package_before_any_work() {
    let dir = tempfile::tempdir().unwrap();
    let mut options = ProcessOptions::new(vec![photos(dir.path(), 3)], dir.path().join("capture"));
    options.colmap = dir.path().join("no-colmap-here");
    let e = nerf_process::process(&options, &mut ())
        .unwrap_err()
        .to_string();
    assert!(e.contains("apt-get install colmap"), "{e}");
    assert!(!options.out.exists(), "nothing is written");
}

#[test]
fn a_folder_that_is_not_a_capture_is_refused_and_inputs_are_never_replaced() {
    let dir = tempfile::tempdir().unwrap();
    let photos = photos(dir.path(), 3);
    let mut options = ProcessOptions::new(vec![photos.clone()], dir.path().to_path_buf());
    options.colmap = new_colmap(dir.path());
    let e = nerf_process::process(&options, &mut ())
        .unwrap_err()
        .to_string();
    assert!(e.contains("not a capture made by nerf process"), "{e}");
    // Photos inside the capture's own images/ folder would be replaced by the run.
    let capture = dir.path().join("capture");
    std::fs::create_dir_all(capture.join("images")).unwrap();
    std::fs::write(capture.join(nerf_process::RECORD), "{}").unwrap();
    let options = ProcessOptions {
        inputs: vec![capture.join("images")],
        ..ProcessOptions::new(vec![], capture.clone())
    };
    let e = nerf_process::process(&options, &mut ())
        .unwrap_err()
        .to_string();
    assert!(e.contains("which processing replaces"), "{e}");
    assert_eq!(std::fs::read_dir(&photos).unwrap().count(), 3);
}

/// A TIFF block with one Orientation tag (what a phone writes for a photo held sideways),
/// plus make and model.
fn exif_rotated(orientation: u16) -> Vec<u8> {
    let mut t = b"II\x2a\x00\x08\x00\x00\x00".to_vec();
    let make = b"Phone\0";
    let model = b"Phone X2\0\0";
    let entries = 3u16;
    let data_at = 8 + 2 + 12 * u32::from(entries) + 4;
    t.extend_from_slice(&entries.to_le_bytes());
    // Make (ASCII), Model (ASCII), Orientation (SHORT).
    for (tag, kind, count, value) in [
        (0x010f_u16, 2u16, make.len() as u32, data_at),
        (0x0110, 2, model.len() as u32, data_at + make.len() as u32),
        (0x0112, 3, 1, u32::from(orientation)),
    ] {
        t.extend_from_slice(&tag.to_le_bytes());
        t.extend_from_slice(&kind.to_le_bytes());
        t.extend_from_slice(&count.to_le_bytes());
        t.extend_from_slice(&value.to_le_bytes());
    }
    t.extend_from_slice(&0u32.to_le_bytes());
    t.extend_from_slice(make);
    t.extend_from_slice(model);
    t
}

#[test]
fn phone_photos_come_out_upright_under_their_own_names_grouped_by_camera() {
    let dir = tempfile::tempdir().unwrap();
    let images = dir.path().join("images");
    std::fs::create_dir(&images).unwrap();
    // Stored landscape, left half red, right half blue; EXIF 6: shown turned 90 degrees
    // clockwise, so upright it is portrait with red on top.
    let stored = RgbImage::from_fn(40, 20, |x, _| {
        if x < 20 {
            Rgb([255, 0, 0])
        } else {
            Rgb([0, 0, 255])
        }
    });
    let src = dir.path().join("IMG_0001.JPG");
    let mut bytes = Vec::new();
    let mut enc = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, 95);
    enc.set_exif_metadata(exif_rotated(6)).unwrap();
    enc.write_image(stored.as_raw(), 40, 20, image::ExtendedColorType::Rgb8)
        .unwrap();
    std::fs::write(&src, &bytes).unwrap();
    let p = nerf_process::photos::prepare_photo(&src, &images, dir.path(), 1600).unwrap();
    assert_eq!(p.name, "IMG_0001.JPG");
    assert_eq!((p.width, p.height), (20, 40));
    assert!(p.done.contains(&"rotated".to_string()), "{:?}", p.done);
    assert_eq!(p.camera, "Phone X2, 20x40");
    let upright = image::open(images.join("IMG_0001.JPG")).unwrap().to_rgb8();
    let (top, bottom) = (upright.get_pixel(10, 5), upright.get_pixel(10, 35));
    assert!(top[0] > 200 && top[2] < 60, "top {top:?}");
    assert!(bottom[2] > 200 && bottom[0] < 60, "bottom {bottom:?}");

    // A landscape photo of the same phone is another camera (another size).
    let land = dir.path().join("IMG_0002.JPG");
    let mut bytes = Vec::new();
    let mut enc = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, 95);
    enc.set_exif_metadata(exif_rotated(1)).unwrap();
    enc.write_image(stored.as_raw(), 40, 20, image::ExtendedColorType::Rgb8)
        .unwrap();
    std::fs::write(&land, &bytes).unwrap();
    let q = nerf_process::photos::prepare_photo(&land, &images, dir.path(), 1600).unwrap();
    assert_eq!((q.width, q.height), (40, 20));
    let groups = nerf_process::colmap::groups(&[p, q], None);
    assert_eq!(groups.len(), 2, "{groups:?}");
}

#[test]
fn odd_files_corrupt_photos_and_broken_videos_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let photos = photos(dir.path(), 4);
    std::fs::write(photos.join("notes.txt"), "a shopping list").unwrap();
    std::fs::write(photos.join("IMG_9.jpg"), b"\xff\xd8\xff\xe0 cut short").unwrap();
    let mut options = ProcessOptions::new(vec![photos.clone()], dir.path().join("capture"));
    options.colmap = new_colmap(dir.path());
    let mut seen = Seen::default();
    let _ = nerf_process::process(&options, &mut seen);
    let all = seen.warnings.join("\n");
    assert!(
        all.contains("notes.txt") && all.contains("neither a photo nor a video"),
        "{all}"
    );
    assert!(
        all.contains("IMG_9.jpg") && all.contains("not a readable image"),
        "{all}"
    );
    let record = nerf_process::ProcessRecord::read(&options.out.join("process.json")).unwrap();
    assert_eq!(record.images.len(), 4, "the readable photos are kept");

    if !have("ffmpeg") {
        return;
    }
    let fail = |video: &Path| {
        let options = ProcessOptions {
            colmap: new_colmap(dir.path()),
            ..ProcessOptions::new(
                vec![video.to_path_buf()],
                dir.path()
                    .join(format!("cap-{}", video.display().to_string().len())),
            )
        };
        let e = nerf_process::process(&options, &mut ())
            .unwrap_err()
            .to_string();
        assert!(
            !options.out.join("images").exists(),
            "nothing half-written: {e}"
        );
        e
    };
    let empty = dir.path().join("empty.mp4");
    std::fs::write(&empty, b"").unwrap();
    assert!(fail(&empty).contains("empty file"));
    let junk = dir.path().join("junk.mov");
    std::fs::write(&junk, vec![7u8; 5000]).unwrap();
    let e = fail(&junk);
    assert!(
        e.contains("junk.mov") && e.contains("not a video ffmpeg can read"),
        "{e}"
    );
    let short = dir.path().join("short.mp4");
    encode_video(&photos, "IMG_%d.jpg", &short, &["-frames:v", "3"]);
    let e = fail(&short);
    assert!(e.contains("only 3 frames"), "{e}");
}

#[test]
fn a_rotated_phone_video_gives_upright_frames() {
    if !have("ffmpeg") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let frames = dir.path().join("frames");
    std::fs::create_dir(&frames).unwrap();
    for i in 0..12 {
        RgbImage::from_fn(64, 32, |x, y| Rgb([(x * 4 + i) as u8, (y * 8) as u8, 90]))
            .save(frames.join(format!("f{i}.png")))
            .unwrap();
    }
    let plain = dir.path().join("plain.mp4");
    encode_video(&frames, "f%d.png", &plain, &[]);
    let rotated = dir.path().join("rotated.mp4");
    let status = Command::new("ffmpeg")
        .args(["-v", "error", "-y", "-i"])
        .arg(&plain)
        .args(["-c", "copy", "-metadata:s:v", "rotate=90"])
        .arg(&rotated)
        .status()
        .unwrap();
    assert!(status.success());
    let ffmpeg = nerf_process::Ffmpeg::find(Path::new("ffmpeg"), Path::new("ffprobe")).unwrap();
    let info = nerf_process::video::probe(&ffmpeg, &rotated).unwrap();
    assert_eq!(
        (info.width, info.height, info.frames),
        (32, 64, 12),
        "{info:?}"
    );
    assert_eq!(info.rotation.rem_euclid(180), 90);
    let files = nerf_process::video::extract_candidates(
        &ffmpeg,
        &rotated,
        &info,
        2,
        1600,
        &dir.path().join("c"),
        &mut |_| {},
    )
    .unwrap();
    assert_eq!(files.len(), 6);
    assert_eq!(image::image_dimensions(&files[0]).unwrap(), (32, 64));
}
