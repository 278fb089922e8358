//! The capture check for a dataset on disk: names, splits, the COLMAP model and the scene's
//! kind gathered for [`nerf_check::check`].

use std::path::Path;

use nerf_check::{CheckInput, CheckOptions, ColmapInput, Report};
use nerf_colmap::Reconstruction;
use nerf_data::{Dataset, Format};
use nerf_model::SceneKind;

use crate::{SceneChoice, TrainError, detect_scene};

/// The name of each view as `--exclude` and the report use it: its path inside the images
/// folder for a COLMAP capture, else inside the dataset folder (`train/r_3.png`).
pub fn view_names(data: &Dataset, path: &Path) -> Vec<String> {
    let root = match nerf_data::detect(path) {
        Ok(Format::Colmap { images, .. }) => images,
        _ if path.is_file() => path.parent().map(Path::to_path_buf).unwrap_or_default(),
        _ => path.to_path_buf(),
    };
    data.views
        .iter()
        .map(|v| {
            v.path
                .strip_prefix(&root)
                .unwrap_or(&v.path)
                .to_string_lossy()
                .replace('\\', "/")
        })
        .collect()
}

/// Checks the capture at `path`, loaded as `data` (images at any downscale, or none for the
/// cameras alone), held out as training would; the scene's kind decides whether coverage
/// around a centre applies.
///
/// # Errors
/// [`TrainError`] when the COLMAP model cannot be read.
pub fn check_capture(
    path: &Path,
    data: &Dataset,
    options: &CheckOptions,
) -> Result<(Report, SceneKind), TrainError> {
    let split = data.train_test_split();
    let kind = detect_scene(data, &split.train, SceneChoice::Auto).kind;
    let model = match nerf_data::detect(path)? {
        Format::Colmap { model, images } => Some((Reconstruction::read(&model)?, model, images)),
        _ => None,
    };
    let input = CheckInput {
        data,
        names: view_names(data, path),
        train: split.train,
        test: split.test,
        colmap: model
            .as_ref()
            .map(|(rec, model_dir, images_dir)| ColmapInput {
                model: rec,
                images_dir,
                model_dir,
            }),
        around_centre: matches!(kind, SceneKind::Object | SceneKind::Unbounded),
    };
    Ok((nerf_check::check(&input, options), kind))
}
