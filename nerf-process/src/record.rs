//! `process.json` and the run of the stages that fills it.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::colmap::{self, ColmapSettings, ModelSize};
use crate::photos::PreparedImage;
use crate::tools::Log;
use crate::{
    CameraGroup, CapturePaths, Colmap, Ffmpeg, Inputs, Observer, ProcessError, ProcessOptions,
    Stage,
};

/// Features below which an unregistered image is said to have too few.
const FEW_FEATURES: u64 = 300;

/// One stage as it ran.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageRecord {
    /// The stage.
    pub stage: Stage,
    /// Its options and those of the stages before it: equal keys mean nothing to redo.
    pub key: String,
    /// Seconds it took (this run, or the run that made it when skipped).
    pub seconds: f64,
    /// Skipped in this run because its outputs were there.
    pub skipped: bool,
    /// The commands it ran.
    pub commands: Vec<String>,
}

/// An image COLMAP did not register, with the likely reason.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Unregistered {
    /// Its name in `images/`.
    pub name: String,
    /// Why, as far as the log tells.
    pub reason: String,
}

/// What `nerf process` did: `process.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProcessRecord {
    /// The record's format.
    pub format: u32,
    /// Every stage finished.
    pub complete: bool,
    /// The inputs as given.
    pub inputs: Vec<PathBuf>,
    /// Files of the input folders left out, with why.
    pub skipped_inputs: Vec<(PathBuf, String)>,
    /// The options: frames, max_size, camera_model, matcher (resolved), max_features,
    /// overlap, undistort, seed.
    pub options: BTreeMap<String, serde_json::Value>,
    /// The programs' versions.
    pub programs: BTreeMap<String, String>,
    /// The images, as made.
    pub images: Vec<PreparedImage>,
    /// Frames of videos left out as repeats of the one before (the camera standing still).
    pub repeated_frames: usize,
    /// COLMAP's cameras.
    pub cameras: Vec<CameraGroup>,
    /// Features per image.
    pub features: BTreeMap<String, u64>,
    /// The stages.
    pub stages: Vec<StageRecord>,
    /// Every model the mapper made, largest (the one kept) first.
    pub models: Vec<ModelSize>,
    /// Images registered in the kept model.
    pub registered: usize,
    /// Images given to COLMAP.
    pub given: usize,
    /// The images not registered, with why.
    pub unregistered: Vec<Unregistered>,
    /// Mean reprojection error of the kept model, pixels.
    pub reprojection_error_px: Option<f64>,
    /// Seconds of this run.
    pub total_seconds: f64,
}

impl ProcessRecord {
    /// Reads a record; `None` when there is none or it cannot be read (then nothing is
    /// skipped).
    pub fn read(path: &Path) -> Option<Self> {
        let text = std::fs::read_to_string(path).ok()?;
        serde_json::from_str(&text).ok()
    }

    /// Writes it atomically.
    ///
    /// # Errors
    /// [`ProcessError::Io`].
    pub fn write(&self, path: &Path) -> Result<(), ProcessError> {
        let text =
            serde_json::to_string_pretty(self).map_err(|e| ProcessError::io(path, e.into()))?;
        nerf_fs::write_bytes(path, text.as_bytes()).map_err(|e| ProcessError::io(path, e))
    }

    /// The share of the images registered.
    pub fn registered_fraction(&self) -> f64 {
        if self.given == 0 {
            0.0
        } else {
            self.registered as f64 / self.given as f64
        }
    }

    fn stage(&self, stage: Stage) -> Option<&StageRecord> {
        self.stages.iter().find(|s| s.stage == stage)
    }
}

/// Redoes a stage unless the previous run finished it with the same key and its outputs
/// exist; once one stage is redone, every later one is too.
struct Plan<'a> {
    previous: Option<&'a ProcessRecord>,
    redo: bool,
}

impl Plan<'_> {
    fn skip(&mut self, stage: Stage, key: &str, outputs_exist: bool) -> Option<StageRecord> {
        if self.redo || !outputs_exist {
            self.redo = true;
            return None;
        }
        match self.previous.and_then(|p| p.stage(stage)) {
            Some(s) if s.key == key => Some(StageRecord {
                skipped: true,
                ..s.clone()
            }),
            _ => {
                self.redo = true;
                None
            }
        }
    }
}

fn remove(path: &Path) -> Result<(), ProcessError> {
    let result = if path.is_dir() {
        std::fs::remove_dir_all(path)
    } else if path.exists() {
        std::fs::remove_file(path)
    } else {
        Ok(())
    };
    result.map_err(|e| ProcessError::io(path, e))
}

fn mkdir(path: &Path) -> Result<(), ProcessError> {
    std::fs::create_dir_all(path).map_err(|e| ProcessError::io(path, e))
}

/// Runs the stages (see [`crate::process`]).
#[allow(clippy::too_many_arguments)]
pub(crate) fn run(
    options: &ProcessOptions,
    inputs: &Inputs,
    colmap: &mut Colmap,
    ffmpeg: Option<&Ffmpeg>,
    paths: &CapturePaths,
    previous: Option<&ProcessRecord>,
    log: &Log,
    observer: &mut dyn Observer,
) -> Result<ProcessRecord, ProcessError> {
    let mut programs = BTreeMap::from([("colmap".to_string(), colmap.version.clone())]);
    if let Some(f) = ffmpeg {
        programs.insert("ffmpeg".into(), f.version.clone());
    }
    let mut record = ProcessRecord {
        format: 1,
        complete: false,
        inputs: options.inputs.clone(),
        skipped_inputs: inputs.skipped.clone(),
        options: BTreeMap::new(),
        programs,
        images: Vec::new(),
        repeated_frames: 0,
        cameras: Vec::new(),
        features: BTreeMap::new(),
        stages: Vec::new(),
        models: Vec::new(),
        registered: 0,
        given: 0,
        unregistered: Vec::new(),
        reprojection_error_px: None,
        total_seconds: 0.0,
    };
    let mut plan = Plan {
        previous,
        redo: false,
    };
    let colmap_images = paths.colmap_images(options.undistort);

    // 1. Images.
    let key = serde_json::json!({
        "inputs": options.inputs, "frames": options.frames, "max_size": options.max_size,
        "undistort": options.undistort,
    })
    .to_string();
    let done = plan.skip(Stage::Images, &key, colmap_images.is_dir());
    let stage = match (done, previous) {
        (Some(s), Some(p)) => {
            record.images = p.images.clone();
            record.repeated_frames = p.repeated_frames;
            s
        }
        _ => {
            let t = Instant::now();
            let (images, repeats) =
                make_images(options, inputs, ffmpeg, paths, &colmap_images, observer)?;
            record.images = images;
            record.repeated_frames = repeats;
            StageRecord {
                stage: Stage::Images,
                key: key.clone(),
                seconds: t.elapsed().as_secs_f64(),
                skipped: false,
                commands: Vec::new(),
            }
        }
    };
    finish(&mut record, stage, paths, observer)?;
    if record.images.len() < 3 {
        return Err(ProcessError::input(
            options.inputs.first().cloned().unwrap_or_default(),
            format!(
                "only {} usable images: a capture needs many views of the scene (dozens of photos, or a video moving around it)",
                record.images.len()
            ),
        ));
    }
    let any_video = record.images.iter().any(|i| i.frame.is_some());
    let matcher = options.matcher.resolve(record.images.len(), any_video);
    record.options = serde_json::json!({
        "frames": options.frames, "max_size": options.max_size,
        "camera_model": options.camera_model.clone().unwrap_or_else(|| "auto".into()),
        "matcher": matcher, "max_features": options.max_features, "overlap": options.overlap,
        "undistort": options.undistort, "seed": options.seed,
    })
    .as_object()
    .map(|o| o.clone().into_iter().collect())
    .unwrap_or_default();
    record.cameras = colmap::groups(&record.images, options.camera_model.as_deref());
    let database = paths.database();
    let mut session = colmap::Session {
        colmap,
        database: database.clone(),
        images: colmap_images.clone(),
        settings: ColmapSettings {
            max_features: options.max_features,
            overlap: options.overlap,
            seed: options.seed,
        },
        log,
    };
    let sizes: BTreeMap<String, (u32, u32)> = record
        .images
        .iter()
        .map(|i| (i.name.clone(), (i.width, i.height)))
        .collect();
    let names: Vec<String> = record.images.iter().map(|i| i.name.clone()).collect();
    record.given = names.len();

    // 2. Features.
    let key = format!("{key}|{:?}|{}", record.cameras, options.max_features);
    let stage = match plan.skip(Stage::Features, &key, database.is_file()) {
        Some(s) => {
            record.features = previous.map(|p| p.features.clone()).unwrap_or_default();
            s
        }
        None => {
            remove(&database)?;
            let t = Instant::now();
            observer.started(Stage::Features, names.len() as u64);
            let (features, commands) =
                colmap::extract_features(&mut session, &record.cameras, &sizes, &mut |d, n| {
                    observer.progress(Stage::Features, d, n)
                })?;
            record.features = features;
            StageRecord {
                stage: Stage::Features,
                key: key.clone(),
                seconds: t.elapsed().as_secs_f64(),
                skipped: false,
                commands,
            }
        }
    };
    finish(&mut record, stage, paths, observer)?;

    // 3. Matching: its outputs live in the database, so only the key tells.
    let key = format!("{key}|{matcher:?}|{}", options.overlap);
    let stage = match plan.skip(Stage::Matching, &key, database.is_file()) {
        Some(s) => s,
        None => {
            let t = Instant::now();
            observer.started(Stage::Matching, 0);
            let commands = colmap::match_features(&mut session, &names, matcher, &mut |d, n| {
                observer.progress(Stage::Matching, d, n)
            })?;
            StageRecord {
                stage: Stage::Matching,
                key: key.clone(),
                seconds: t.elapsed().as_secs_f64(),
                skipped: false,
                commands,
            }
        }
    };
    finish(&mut record, stage, paths, observer)?;

    // 4. Mapping.
    let key = format!("{key}|{}", options.seed);
    let model = paths.model();
    let final_model = if options.undistort {
        paths.work().join("sparse_kept")
    } else {
        model.clone()
    };
    let stage = match plan.skip(
        Stage::Mapping,
        &key,
        !colmap::model_files(&final_model).is_empty(),
    ) {
        Some(s) => {
            record.models = previous.map(|p| p.models.clone()).unwrap_or_default();
            s
        }
        None => {
            let t = Instant::now();
            observer.started(Stage::Mapping, names.len() as u64);
            let sparse = paths.work().join("sparse");
            remove(&sparse)?;
            let (models, commands) =
                colmap::map(&mut session, &sparse, names.len(), &mut |d, n| {
                    observer.progress(Stage::Mapping, d, n)
                })?;
            replace_model(&models[0].path, &final_model)?;
            record.models = models;
            StageRecord {
                stage: Stage::Mapping,
                key: key.clone(),
                seconds: t.elapsed().as_secs_f64(),
                skipped: false,
                commands,
            }
        }
    };
    finish(&mut record, stage, paths, observer)?;

    // 5. Undistortion.
    if options.undistort {
        let key = format!("{key}|undistort");
        let stage = match plan.skip(
            Stage::Undistortion,
            &key,
            paths.images().is_dir() && !colmap::model_files(&model).is_empty(),
        ) {
            Some(s) => s,
            None => {
                let t = Instant::now();
                observer.started(Stage::Undistortion, 0);
                let out = paths.work().join("undistorted");
                remove(&out)?;
                let commands = colmap::undistort(&mut session, &final_model, &out, &mut |d, n| {
                    observer.progress(Stage::Undistortion, d, n)
                })?;
                remove(&paths.images())?;
                std::fs::rename(out.join("images"), paths.images())
                    .map_err(|e| ProcessError::io(paths.images(), e))?;
                replace_model(&out.join("sparse"), &model)?;
                StageRecord {
                    stage: Stage::Undistortion,
                    key,
                    seconds: t.elapsed().as_secs_f64(),
                    skipped: false,
                    commands,
                }
            }
        };
        finish(&mut record, stage, paths, observer)?;
    }
    summarise(&mut record, &model)?;
    Ok(record)
}

fn finish(
    record: &mut ProcessRecord,
    stage: StageRecord,
    paths: &CapturePaths,
    observer: &mut dyn Observer,
) -> Result<(), ProcessError> {
    observer.finished(&stage);
    record.stages.push(stage);
    record.write(&paths.record())
}

/// Copies a model's files into `dest` (replacing what was there), through a temporary
/// sibling renamed into place.
fn replace_model(src: &Path, dest: &Path) -> Result<(), ProcessError> {
    let parent = dest.parent().unwrap_or(Path::new("."));
    mkdir(parent)?;
    let tmp = parent.join(format!(
        ".{}.partial",
        dest.file_name().unwrap_or_default().to_string_lossy()
    ));
    remove(&tmp)?;
    mkdir(&tmp)?;
    for f in colmap::model_files(src) {
        let to = tmp.join(f.file_name().unwrap_or_default());
        std::fs::copy(&f, &to).map_err(|e| ProcessError::io(&to, e))?;
    }
    remove(dest)?;
    std::fs::rename(&tmp, dest).map_err(|e| ProcessError::io(dest, e))
}

/// Frames and photos into a fresh `images` folder (made beside it, renamed at the end).
fn make_images(
    options: &ProcessOptions,
    inputs: &Inputs,
    ffmpeg: Option<&Ffmpeg>,
    paths: &CapturePaths,
    images: &Path,
    observer: &mut dyn Observer,
) -> Result<(Vec<PreparedImage>, usize), ProcessError> {
    use rayon::prelude::*;
    let partial = images.with_file_name(".images.partial");
    remove(&partial)?;
    mkdir(&partial)?;
    let scratch = paths.work().join("scratch");
    remove(&scratch)?;
    mkdir(&scratch)?;
    let mut out: Vec<PreparedImage> = Vec::new();
    let mut repeats = 0;
    if !inputs.videos.is_empty() {
        let Some(ffmpeg) = ffmpeg else {
            return Err(ProcessError::MissingProgram {
                program: "ffmpeg".into(),
                why: "videos need it".into(),
                package: "ffmpeg",
                hint: "",
            });
        };
        let infos = inputs
            .videos
            .iter()
            .map(|v| crate::video::probe(ffmpeg, v))
            .collect::<Result<Vec<_>, _>>()?;
        let all: u64 = infos.iter().map(|i| i.frames).sum();
        for (k, (video, info)) in inputs.videos.iter().zip(&infos).enumerate() {
            // Each video's share of the frames, by its length.
            let wanted = ((options.frames as u64 * info.frames).div_ceil(all.max(1))).max(1);
            let step = crate::video::candidate_step(info.frames, wanted);
            let expected = info.frames.div_ceil(step);
            observer.started(Stage::Images, expected);
            let dir = scratch.join(format!("video{k}"));
            let files = crate::video::extract_candidates(
                ffmpeg,
                video,
                info,
                step,
                options.max_size,
                &dir,
                &mut |n| observer.progress(Stage::Images, n.min(expected), expected),
            )?;
            let candidates = crate::video::measure(&files, step)?;
            let (kept, r) = crate::video::select(&candidates, wanted as usize);
            repeats += r;
            out.extend(crate::video::keep_frames(
                video,
                &candidates,
                &kept,
                &partial,
                info,
            )?);
            remove(&dir)?;
        }
    }
    if !inputs.photos.is_empty() {
        let mut seen: BTreeMap<String, &PathBuf> =
            out.iter().map(|i| (i.name.clone(), &i.source)).collect();
        for p in &inputs.photos {
            let name = crate::photos::output_name(p);
            if let Some(other) = seen.insert(name.clone(), p) {
                return Err(ProcessError::input(
                    p,
                    format!(
                        "has the same name ({name}) as {}: rename one, since the capture keeps the photos' own names",
                        other.display()
                    ),
                ));
            }
        }
        let total = inputs.photos.len() as u64;
        observer.started(Stage::Images, total);
        // In parallel chunks, reporting progress between them.
        let mut results: Vec<Result<PreparedImage, ProcessError>> = Vec::new();
        for chunk in inputs.photos.chunks(8) {
            results.extend(
                chunk
                    .par_iter()
                    .map(|p| crate::photos::prepare_photo(p, &partial, &scratch, options.max_size))
                    .collect::<Vec<_>>(),
            );
            observer.progress(Stage::Images, results.len() as u64, total);
        }
        for r in results {
            match r {
                Ok(im) => out.push(im),
                // A missing tool stops the run; one unreadable photo of many does not.
                Err(e @ ProcessError::MissingProgram { .. }) => return Err(e),
                Err(e @ ProcessError::Io { .. }) => return Err(e),
                Err(e) => observer.warning(&format!("{e}: left out")),
            }
        }
    }
    remove(&scratch)?;
    remove(images)?;
    std::fs::rename(&partial, images).map_err(|e| ProcessError::io(images, e))?;
    Ok((out, repeats))
}

/// Registration summary of the kept model.
fn summarise(record: &mut ProcessRecord, model: &Path) -> Result<(), ProcessError> {
    let rec = nerf_colmap::Reconstruction::read(model)?;
    let registered: Vec<String> = rec.images.values().map(|i| i.name.clone()).collect();
    record.registered = registered.len();
    let (per_image, _) = nerf_check::reprojection(&rec, model);
    let (sum, n) = per_image.values().fold((0.0, 0usize), |(s, n), r| {
        (s + r.mean * r.points as f64, n + r.points)
    });
    record.reprojection_error_px = (n > 0).then(|| sum / n as f64);
    let in_other: std::collections::BTreeSet<String> = record
        .models
        .iter()
        .skip(1)
        .filter_map(|m| nerf_colmap::Reconstruction::read(&m.path).ok())
        .flat_map(|r| r.images.into_values().map(|i| i.name))
        .collect();
    record.unregistered = colmap::unregistered(&record.images, &registered)
        .into_iter()
        .map(|im| {
            let features = record.features.get(&im.name).copied();
            let reason = if in_other.contains(&im.name) {
                format!(
                    "registered in a separate smaller model ({} models came out): too little overlap joins them",
                    record.models.len()
                )
            } else {
                match features {
                    None => "no features: COLMAP could not read it, or found nothing in it".into(),
                    Some(f) if f < FEW_FEATURES => format!(
                        "too few features ({f}): blurred, dark or textureless"
                    ),
                    Some(f) => format!(
                        "{f} features, but too few matches with enough parallax to the registered images"
                    ),
                }
            };
            Unregistered {
                name: im.name.clone(),
                reason,
            }
        })
        .collect();
    Ok(())
}
