//! Blender scenes (`transforms_{train,val,test}.json`) and any `transforms.json`.

use std::collections::BTreeMap;
use std::path::Path;

use nerf_colmap::{ColmapError, TransformsJson};

use crate::images::{decode_all, decode_with_holdout, finish};
use crate::{Dataset, LoadOptions, View};

/// The views of one transforms file; `file_path` without an extension gets `.png`.
fn views_of(path: &Path) -> Result<Vec<View>, ColmapError> {
    let json = TransformsJson::read(path)?;
    let base = path.parent().unwrap_or(Path::new("."));
    json.frames
        .iter()
        .map(|frame| {
            let mut image = base.join(&frame.file_path);
            if image.extension().is_none() {
                image.set_extension("png");
            }
            if !image.is_file() {
                return Err(ColmapError::Model {
                    path: image,
                    message: format!(
                        "image of frame {:?} in {} is missing",
                        frame.file_path,
                        path.display()
                    ),
                });
            }
            let (f, t) = (&frame.camera, &json.camera);
            let size = match (f.w.or(t.w), f.h.or(t.h)) {
                (Some(w), Some(h)) => (w, h),
                _ => image::image_dimensions(&image).map_err(|e| ColmapError::Model {
                    path: image.clone(),
                    message: format!("cannot decode the image to read its size: {e}"),
                })?,
            };
            Ok(View {
                intrinsics: json.intrinsics(frame, size, path)?,
                c2w: frame.pose(path)?,
                path: image,
                near: frame.near,
                far: frame.far,
            })
        })
        .collect()
}

/// A Blender scene: `transforms_{train,val,test}.json` (a missing split is fine, at least one
/// must exist). Near and far are the customary 2 and 6.
///
/// # Errors
/// Missing or unreadable JSON or images, bad poses, an image of the wrong size.
pub fn load_blender(dir: &Path, options: &LoadOptions<'_>) -> Result<Dataset, ColmapError> {
    let mut views = Vec::new();
    let mut splits = BTreeMap::new();
    for split in ["train", "val", "test"] {
        let path = dir.join(format!("transforms_{split}.json"));
        if !path.is_file() {
            continue;
        }
        let v = views_of(&path)?;
        if v.is_empty() {
            return Err(ColmapError::Model {
                path,
                message: "the split has no frames".into(),
            });
        }
        splits.insert(
            split.to_owned(),
            (views.len()..views.len() + v.len()).collect(),
        );
        views.extend(v);
    }
    let Some(first) = views.first() else {
        return Err(ColmapError::Model {
            path: dir.into(),
            message: "no transforms_train.json, transforms_val.json or transforms_test.json".into(),
        });
    };
    // One camera for the whole scene: every image must have the first one's size.
    let size = (first.intrinsics.width, first.intrinsics.height);
    if let Some(v) = views
        .iter()
        .find(|v| (v.intrinsics.width, v.intrinsics.height) != size)
    {
        return Err(ColmapError::Model {
            path: v.path.clone(),
            message: format!(
                "image is {}x{} but the scene's first image ({}) is {}x{}",
                v.intrinsics.width,
                v.intrinsics.height,
                first.path.display(),
                size.0,
                size.1
            ),
        });
    }
    let decoded = decode_all(&mut views, options)?;
    Ok(finish(
        views,
        decoded,
        splits,
        (2.0, 6.0),
        options.background,
    ))
}

/// Any `transforms.json`; every 8th frame is held out as `test`.
///
/// # Errors
/// As [`load_blender`].
pub fn load_transforms(path: &Path, options: &LoadOptions<'_>) -> Result<Dataset, ColmapError> {
    let views = views_of(path)?;
    if views.is_empty() {
        return Err(ColmapError::Model {
            path: path.into(),
            message: "no frames".into(),
        });
    }
    decode_with_holdout(views, (2.0, 6.0), options)
}
