//! A COLMAP model with its images.

use std::path::Path;

use nerf_colmap::{ColmapError, ConvertOptions, Reconstruction, colmap_to_nerf};

use crate::images::decode_with_holdout;
use crate::{Dataset, LoadOptions, View};

/// A COLMAP model and its images, converted with the default [`ConvertOptions`]; every 8th
/// image (by name) is held out as `test`.
///
/// # Errors
/// The model's errors, a missing image, an image whose size differs from its camera's.
pub fn load_colmap(
    model_dir: &Path,
    images_dir: &Path,
    options: &LoadOptions<'_>,
) -> Result<Dataset, ColmapError> {
    let model = Reconstruction::read(model_dir)?;
    let scene = colmap_to_nerf(&model, &ConvertOptions::default(), model_dir)?;
    let views: Vec<View> = scene
        .frames
        .iter()
        .map(|f| View {
            path: images_dir.join(&f.name),
            c2w: f.c2w,
            intrinsics: f.intrinsics,
            near: f.near,
            far: f.far,
        })
        .collect();
    if let Some(v) = views.iter().find(|v| !v.path.is_file()) {
        return Err(ColmapError::Model {
            path: v.path.clone(),
            message: "image named by the COLMAP model is missing".into(),
        });
    }
    decode_with_holdout(views, (0.1, 10.0), options)
}
