//! The COLMAP stages: feature extraction (one camera per group of images), matching,
//! mapping (the largest model kept) and undistortion; each a real `colmap` command, its
//! output parsed into progress and appended to `colmap.log`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use serde::{Deserialize, Serialize};

use crate::photos::PreparedImage;
use crate::tools::{Log, headless, run_logged};
use crate::{Colmap, ProcessError, Stage};

/// The most images matched exhaustively by default (pairs grow with the square).
pub const EXHAUSTIVE_MAX_IMAGES: usize = 100;
/// A camera shared by at least this many images gets OPENCV's eight parameters by default;
/// fewer get SIMPLE_RADIAL's four, which a few images constrain better.
pub const OPENCV_MIN_IMAGES: usize = 30;
/// Frames spread over a sequence matched all with all (loop closure without a vocabulary).
const KEYFRAMES: usize = 24;

/// Which images are matched with which.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Matcher {
    /// Exhaustive for up to [`EXHAUSTIVE_MAX_IMAGES`] photos, sequential for video or more.
    Auto,
    /// Every pair (COLMAP's `exhaustive_matcher`).
    Exhaustive,
    /// Each image with its neighbours in name order (an overlap window and doubling
    /// distances) plus keyframes spread over the sequence matched all with all, so an orbit
    /// closes its loop and several videos of one scene connect; no vocabulary tree needed.
    Sequential,
}

impl Matcher {
    /// What `Auto` means for these images.
    pub fn resolve(self, images: usize, any_video: bool) -> Self {
        match self {
            Self::Auto if any_video || images > EXHAUSTIVE_MAX_IMAGES => Self::Sequential,
            Self::Auto => Self::Exhaustive,
            m => m,
        }
    }
}

/// A COLMAP camera: the images that share it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraGroup {
    /// What the images share (a video, or a photo camera and size).
    pub name: String,
    /// COLMAP's camera model for it.
    pub model: String,
    /// The image names.
    pub images: Vec<String>,
    /// The focal length prior in pixels (from EXIF), if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub focal_px: Option<f64>,
}

/// Groups images by their camera; `model` forces one COLMAP camera model for all.
pub fn groups(images: &[PreparedImage], model: Option<&str>) -> Vec<CameraGroup> {
    let mut by: BTreeMap<String, CameraGroup> = BTreeMap::new();
    let mut order = Vec::new();
    for im in images {
        let g = by.entry(im.camera.clone()).or_insert_with(|| {
            order.push(im.camera.clone());
            CameraGroup {
                name: im.camera.clone(),
                model: String::new(),
                images: Vec::new(),
                focal_px: im.focal_px,
            }
        });
        g.images.push(im.name.clone());
    }
    order
        .into_iter()
        .filter_map(|k| by.remove(&k))
        .map(|mut g| {
            g.model = model.map_or_else(
                || {
                    if g.images.len() >= OPENCV_MIN_IMAGES {
                        "OPENCV".into()
                    } else {
                        "SIMPLE_RADIAL".into()
                    }
                },
                str::to_string,
            );
            g
        })
        .collect()
}

/// The prior parameters of `model` with focal `f` at the centre of a `w x h` image, in
/// COLMAP's order, or `None` for models this does not know.
pub fn prior_params(model: &str, f: f64, w: u32, h: u32) -> Option<String> {
    let (cx, cy) = (f64::from(w) / 2.0, f64::from(h) / 2.0);
    let p = match model {
        "SIMPLE_PINHOLE" => vec![f, cx, cy],
        "PINHOLE" => vec![f, f, cx, cy],
        "SIMPLE_RADIAL" => vec![f, cx, cy, 0.0],
        "RADIAL" => vec![f, cx, cy, 0.0, 0.0],
        "OPENCV" => vec![f, f, cx, cy, 0.0, 0.0, 0.0, 0.0],
        "FULL_OPENCV" => vec![f, f, cx, cy, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        _ => return None,
    };
    Some(
        p.iter()
            .map(|v| format!("{v}"))
            .collect::<Vec<_>>()
            .join(","),
    )
}

/// `[i/N]` or `[i/N, j/M]` at the start of a progress line after `prefix`: (done, total).
pub fn bracket_progress(line: &str, prefix: &str) -> Option<(u64, u64)> {
    let rest = line.trim_start().strip_prefix(prefix)?.trim_start();
    let inner = rest.strip_prefix('[')?.split(']').next()?;
    let parts: Vec<(u64, u64)> = inner
        .split(',')
        .map(|p| {
            let (a, b) = p.trim().split_once('/')?;
            Some((a.trim().parse().ok()?, b.trim().parse().ok()?))
        })
        .collect::<Option<_>>()?;
    match parts.as_slice() {
        [(i, n)] => Some((*i, *n)),
        [(i, n), (j, m)] => Some(((i - 1).saturating_mul(*m) + j, n * m)),
        _ => None,
    }
}

/// The GPU off, under whichever name this COLMAP uses.
fn gpu_off(
    colmap: &mut Colmap,
    command: &str,
    names: &[&'static str],
    cmd: &mut Command,
) -> Result<(), ProcessError> {
    if let Some(name) = colmap.option(command, names)? {
        cmd.arg(format!("--{name}")).arg("0");
    }
    Ok(())
}

/// An option under the first name this COLMAP knows; quietly left out when it knows none
/// (only for options whose default is also acceptable).
fn maybe(
    colmap: &mut Colmap,
    command: &str,
    names: &[&'static str],
    value: &str,
    cmd: &mut Command,
) -> Result<(), ProcessError> {
    if let Some(name) = colmap.option(command, names)? {
        cmd.arg(format!("--{name}")).arg(value);
    }
    Ok(())
}

/// Features per image name, from `feature_extractor`'s output.
pub fn parse_features(lines: &[String]) -> BTreeMap<String, u64> {
    let mut out = BTreeMap::new();
    let mut name = None;
    for line in lines {
        let t = line.trim();
        if let Some(n) = t.strip_prefix("Name:") {
            name = Some(n.trim().to_string());
        } else if let (Some(f), Some(n)) = (t.strip_prefix("Features:"), &name)
            && let Ok(f) = f.trim().parse()
        {
            out.insert(n.clone(), f);
        }
    }
    out
}

/// Options of the COLMAP stages.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ColmapSettings {
    /// SIFT features kept per image.
    pub max_features: u32,
    /// The neighbours each image is matched with in sequential matching.
    pub overlap: usize,
    /// COLMAP's random seed.
    pub seed: u64,
}

/// What every COLMAP stage works on: the program, the database, the images it reads, the
/// settings and the log.
#[derive(Debug)]
pub struct Session<'a> {
    /// The program.
    pub colmap: &'a mut Colmap,
    /// The database (`database.db`).
    pub database: PathBuf,
    /// The images COLMAP reads.
    pub images: PathBuf,
    /// The stages' options.
    pub settings: ColmapSettings,
    /// `colmap.log`.
    pub log: &'a Log,
}

/// Runs `feature_extractor` once per camera group into a new database.
///
/// # Errors
/// [`ProcessError::Stage`] with the log's tail.
pub fn extract_features(
    session: &mut Session<'_>,
    groups: &[CameraGroup],
    sizes: &BTreeMap<String, (u32, u32)>,
    progress: &mut dyn FnMut(u64, u64),
) -> Result<(BTreeMap<String, u64>, Vec<String>), ProcessError> {
    let Session {
        colmap,
        database,
        images,
        settings,
        log,
    } = session;
    let (database, images, log): (&Path, &Path, &Log) = (database, images, log);
    let total: usize = groups.iter().map(|g| g.images.len()).sum();
    let mut done = 0u64;
    let mut features = BTreeMap::new();
    let mut commands = Vec::new();
    let cmd_name = "feature_extractor";
    let max_size = sizes.values().map(|(w, h)| *w.max(h)).max().unwrap_or(0);
    for (k, g) in groups.iter().enumerate() {
        let list = database.with_file_name(format!("camera{k}.txt"));
        nerf_fs::write_bytes(&list, (g.images.join("\n") + "\n").as_bytes())
            .map_err(|e| ProcessError::io(&list, e))?;
        let mut cmd = headless(Command::new(&colmap.path));
        cmd.arg(cmd_name)
            .arg("--database_path")
            .arg(database)
            .arg("--image_path")
            .arg(images)
            .arg("--image_list_path")
            .arg(&list)
            .args(["--ImageReader.camera_model", &g.model])
            .args(["--ImageReader.single_camera", "1"]);
        if let (Some(f), Some((w, h))) = (g.focal_px, g.images.first().and_then(|n| sizes.get(n)))
            && let Some(params) = prior_params(&g.model, f, *w, *h)
        {
            cmd.args(["--ImageReader.camera_params", &params]);
        }
        gpu_off(
            colmap,
            cmd_name,
            &["FeatureExtraction.use_gpu", "SiftExtraction.use_gpu"],
            &mut cmd,
        )?;
        maybe(
            colmap,
            cmd_name,
            &["SiftExtraction.max_num_features"],
            &settings.max_features.to_string(),
            &mut cmd,
        )?;
        maybe(
            colmap,
            cmd_name,
            &[
                "FeatureExtraction.max_image_size",
                "SiftExtraction.max_image_size",
            ],
            &max_size.max(1).to_string(),
            &mut cmd,
        )?;
        commands.push(crate::tools::describe(&cmd));
        let base = done;
        let lines = run_logged(
            cmd,
            Stage::Features,
            log,
            "check that the images open (nerf check), or pass --max-size smaller",
            &mut |line| {
                if let Some((i, _)) = bracket_progress(line, "Processed file") {
                    done = base + i;
                    progress(done, total as u64);
                }
            },
        )?;
        done = base + g.images.len() as u64;
        features.extend(parse_features(&lines));
    }
    Ok((features, commands))
}

/// The pairs of sequential matching over `names` (in their order): each with the next
/// `overlap`, with those at doubling distances beyond, and keyframes all with all.
pub fn sequential_pairs(names: &[String], overlap: usize) -> Vec<(usize, usize)> {
    let n = names.len();
    let mut pairs = std::collections::BTreeSet::new();
    for i in 0..n {
        for j in i + 1..=(i + overlap).min(n.saturating_sub(1)) {
            pairs.insert((i, j));
        }
        let mut d = overlap.max(1).next_power_of_two();
        while i + d < n {
            pairs.insert((i, i + d));
            d *= 2;
        }
    }
    let stride = n.div_ceil(KEYFRAMES).max(1);
    let keys: Vec<usize> = (0..n).step_by(stride).collect();
    for (a, &i) in keys.iter().enumerate() {
        for &j in &keys[a + 1..] {
            pairs.insert((i, j));
        }
    }
    pairs.into_iter().collect()
}

/// Runs the matcher.
///
/// # Errors
/// [`ProcessError::Stage`].
pub fn match_features(
    session: &mut Session<'_>,
    names: &[String],
    matcher: Matcher,
    progress: &mut dyn FnMut(u64, u64),
) -> Result<Vec<String>, ProcessError> {
    let Session {
        colmap,
        database,
        settings,
        log,
        ..
    } = session;
    let (database, log): (&Path, &Log) = (database, log);
    let spaces = names.iter().any(|n| n.contains(char::is_whitespace));
    let (command, prefix) = match matcher {
        Matcher::Exhaustive | Matcher::Auto => ("exhaustive_matcher", "Matching block"),
        Matcher::Sequential if spaces => ("sequential_matcher", "Matching image"),
        Matcher::Sequential => ("matches_importer", "Matching block"),
    };
    let mut cmd = headless(Command::new(&colmap.path));
    cmd.arg(command).arg("--database_path").arg(database);
    match command {
        "matches_importer" => {
            let list = database.with_file_name("pairs.txt");
            let text: String = sequential_pairs(names, settings.overlap)
                .into_iter()
                .map(|(i, j)| format!("{} {}\n", names[i], names[j]))
                .collect();
            nerf_fs::write_bytes(&list, text.as_bytes()).map_err(|e| ProcessError::io(&list, e))?;
            cmd.arg("--match_list_path")
                .arg(&list)
                .args(["--match_type", "pairs"]);
        }
        "sequential_matcher" => {
            let o = settings.overlap.to_string();
            cmd.args(["--SequentialMatching.overlap", &o])
                .args(["--SequentialMatching.quadratic_overlap", "1"]);
        }
        _ => {}
    }
    gpu_off(
        colmap,
        command,
        &["FeatureMatching.use_gpu", "SiftMatching.use_gpu"],
        &mut cmd,
    )?;
    let line = crate::tools::describe(&cmd);
    run_logged(
        cmd,
        Stage::Matching,
        log,
        "more overlap between the images, or --matcher exhaustive",
        &mut |l| {
            if let Some((i, n)) = bracket_progress(l, prefix) {
                progress(i, n);
            }
        },
    )?;
    Ok(vec![line])
}

/// One model the mapper made: its folder and how many images it registered.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelSize {
    /// The folder.
    pub path: PathBuf,
    /// Images registered.
    pub images: usize,
    /// 3-D points.
    pub points: usize,
}

/// Runs the mapper into `sparse` and returns its models, largest first.
///
/// # Errors
/// [`ProcessError::Stage`], also when no model came out.
pub fn map(
    session: &mut Session<'_>,
    sparse: &Path,
    total: usize,
    progress: &mut dyn FnMut(u64, u64),
) -> Result<(Vec<ModelSize>, Vec<String>), ProcessError> {
    let Session {
        colmap,
        database,
        images,
        settings,
        log,
    } = session;
    let (database, images, log): (&Path, &Path, &Log) = (database, images, log);
    std::fs::create_dir_all(sparse).map_err(|e| ProcessError::io(sparse, e))?;
    let mut cmd = headless(Command::new(&colmap.path));
    cmd.arg("mapper")
        .arg("--database_path")
        .arg(database)
        .arg("--image_path")
        .arg(images)
        .arg("--output_path")
        .arg(sparse);
    maybe(
        colmap,
        "mapper",
        &["random_seed"],
        &settings.seed.to_string(),
        &mut cmd,
    )?;
    let line = crate::tools::describe(&cmd);
    let advice =
        "more overlap and texture (--matcher exhaustive, fewer blurred frames, more photos)";
    let mut best = 0u64;
    run_logged(cmd, Stage::Mapping, log, advice, &mut |l| {
        if let Some(rest) = l.trim().strip_prefix("Registering image #")
            && let Some(n) = rest
                .split('(')
                .nth(1)
                .and_then(|s| s.trim_end_matches(')').trim().parse::<u64>().ok())
        {
            best = best.max(n);
            progress(best.min(total as u64), total as u64);
        }
    })?;
    let mut models = Vec::new();
    for entry in std::fs::read_dir(sparse).map_err(|e| ProcessError::io(sparse, e))? {
        let path = entry.map_err(|e| ProcessError::io(sparse, e))?.path();
        if path.is_dir()
            && let Ok(rec) = nerf_colmap::Reconstruction::read(&path)
        {
            models.push(ModelSize {
                path,
                images: rec.images.len(),
                points: rec.points3d.len(),
            });
        }
    }
    models.sort_by(|a, b| b.images.cmp(&a.images).then(b.points.cmp(&a.points)));
    if models.is_empty() {
        return Err(ProcessError::Stage {
            stage: Stage::Mapping,
            message: "COLMAP's mapper made no model: no pair of images had enough matches with enough parallax to start from".into(),
            log: log.path().into(),
            tail: String::new(),
            advice: advice.into(),
        });
    }
    Ok((models, vec![line]))
}

/// Runs `image_undistorter` from `model` into `out` (COLMAP layout: `images/`, `sparse/`).
///
/// # Errors
/// [`ProcessError::Stage`].
pub fn undistort(
    session: &mut Session<'_>,
    model: &Path,
    out: &Path,
    progress: &mut dyn FnMut(u64, u64),
) -> Result<Vec<String>, ProcessError> {
    let Session {
        colmap,
        images,
        log,
        ..
    } = session;
    let (images, log): (&Path, &Log) = (images, log);
    let mut cmd = headless(Command::new(&colmap.path));
    cmd.arg("image_undistorter")
        .arg("--image_path")
        .arg(images)
        .arg("--input_path")
        .arg(model)
        .arg("--output_path")
        .arg(out)
        .args(["--output_type", "COLMAP"]);
    let line = crate::tools::describe(&cmd);
    run_logged(
        cmd,
        Stage::Undistortion,
        log,
        "process without --undistort",
        &mut |l| {
            if let Some((i, n)) = bracket_progress(l, "Undistorting image") {
                progress(i, n);
            }
        },
    )?;
    Ok(vec![line])
}

/// Images of the capture not in `registered`.
pub fn unregistered<'a>(all: &'a [PreparedImage], registered: &[String]) -> Vec<&'a PreparedImage> {
    let set: std::collections::BTreeSet<&str> = registered.iter().map(String::as_str).collect();
    all.iter()
        .filter(|i| !set.contains(i.name.as_str()))
        .collect()
}

/// The paths of a model's files.
pub fn model_files(model: &Path) -> Vec<PathBuf> {
    ["cameras", "images", "points3D"]
        .iter()
        .flat_map(|f| {
            [
                model.join(format!("{f}.bin")),
                model.join(format!("{f}.txt")),
            ]
        })
        .filter(|p| p.is_file())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn progress_lines_are_parsed() {
        assert_eq!(
            bracket_progress("Processed file [3/23]", "Processed file"),
            Some((3, 23))
        );
        assert_eq!(
            bracket_progress("Matching block [2/3, 1/3] in 2.0s", "Matching block"),
            Some((4, 9))
        );
        assert_eq!(
            bracket_progress("Matching image [7/90] in 0.1s", "Matching image"),
            Some((7, 90))
        );
        assert_eq!(
            bracket_progress("Matching block [x/3]", "Matching block"),
            None
        );
        assert_eq!(bracket_progress("Elapsed time", "Matching block"), None);
    }

    #[test]
    fn features_per_image_are_read_from_the_log() {
        let lines: Vec<String> = "Processed file [1/2]\n  Name:            a b.jpg\n  Features:        2382\nProcessed file [2/2]\n  Name: c.jpg\n  ERROR: no features\n"
            .lines()
            .map(String::from)
            .collect();
        let f = parse_features(&lines);
        assert_eq!(f.get("a b.jpg"), Some(&2382));
        assert_eq!(f.get("c.jpg"), None);
    }

    #[test]
    fn sequential_pairs_are_local_with_loop_keyframes() {
        let names: Vec<String> = (0..100).map(|i| format!("{i}")).collect();
        let pairs = sequential_pairs(&names, 10);
        assert!(pairs.contains(&(0, 10)) && !pairs.contains(&(0, 11)));
        assert!(pairs.contains(&(0, 16)) && pairs.contains(&(0, 64)));
        // Keyframes every 5 images: the start meets the end of an orbit.
        assert!(pairs.contains(&(0, 95)));
        assert!(pairs.iter().all(|(i, j)| i < j && *j < 100));
        // Far fewer than exhaustive's 4950.
        assert!(pairs.len() < 2000, "{}", pairs.len());
    }

    #[test]
    fn cameras_shared_by_many_images_get_opencv() {
        let im = |name: &str, camera: &str| PreparedImage {
            name: name.into(),
            source: name.into(),
            frame: None,
            width: 10,
            height: 10,
            camera: camera.into(),
            focal_px: None,
            sharpness: None,
            done: vec![],
        };
        let mut images: Vec<_> = (0..OPENCV_MIN_IMAGES)
            .map(|i| im(&format!("v{i}"), "video"))
            .collect();
        images.push(im("p", "phone"));
        let g = groups(&images, None);
        assert_eq!(g.len(), 2);
        assert_eq!(
            (g[0].model.as_str(), g[0].images.len()),
            ("OPENCV", OPENCV_MIN_IMAGES)
        );
        assert_eq!(g[1].model, "SIMPLE_RADIAL");
        assert!(
            groups(&images, Some("PINHOLE"))
                .iter()
                .all(|g| g.model == "PINHOLE")
        );
        assert_eq!(
            prior_params("OPENCV", 100.0, 10, 20).unwrap(),
            "100,100,5,10,0,0,0,0"
        );
    }
}
