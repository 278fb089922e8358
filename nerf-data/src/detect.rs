//! Which format a path holds, the loader for it, and a COLMAP capture's sparse points.

use std::path::{Path, PathBuf};

use nerf_colmap::{ColmapError, ConvertOptions, Reconstruction, colmap_to_nerf};

use crate::{
    Dataset, LoadOptions, load_blender, load_colmap, load_llff, load_npz, load_transforms,
};

/// The dataset formats [`detect`] recognises.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Format {
    /// A folder with `transforms_train.json` (and maybe `_val`, `_test`).
    Blender(PathBuf),
    /// A single `transforms.json`.
    Transforms(PathBuf),
    /// The tiny NeRF npz.
    Npz(PathBuf),
    /// An LLFF folder (`poses_bounds.npy`), with the image folder to use.
    Llff(PathBuf),
    /// A COLMAP model folder and its images folder.
    Colmap {
        /// The model folder.
        model: PathBuf,
        /// The images folder.
        images: PathBuf,
    },
}

/// The marker file `nerf process` keeps in a capture while it works on it: a capture that
/// holds it is refused until a run of `nerf process` finishes it.
pub const PROCESS_IN_PROGRESS: &str = ".nerf-process-in-progress";

/// Which format `path` holds.
///
/// # Errors
/// [`ColmapError::Model`] naming `path` when it is none of them, or when it is a capture
/// `nerf process` has not finished ([`PROCESS_IN_PROGRESS`]).
pub fn detect(path: &Path) -> Result<Format, ColmapError> {
    let is = |name: &str| path.join(name).exists();
    if is(PROCESS_IN_PROGRESS) {
        return Err(ColmapError::Model {
            path: path.into(),
            message: "this capture is still being made (or its making was interrupted): run the same `nerf process` command again to finish it".into(),
        });
    }
    if path.is_file() {
        return match path.extension().and_then(|e| e.to_str()) {
            Some("json") => Ok(Format::Transforms(path.into())),
            Some("npz") => Ok(Format::Npz(path.into())),
            _ => Err(unknown(path)),
        };
    }
    if is("transforms_train.json") || is("transforms_test.json") {
        Ok(Format::Blender(path.into()))
    } else if is("transforms.json") {
        Ok(Format::Transforms(path.join("transforms.json")))
    } else if is("poses_bounds.npy") {
        Ok(Format::Llff(path.into()))
    } else if is("sparse/0") && is("images") {
        Ok(Format::Colmap {
            model: path.join("sparse/0"),
            images: path.join("images"),
        })
    } else if is("cameras.bin") || is("cameras.txt") {
        let images = path
            .parent()
            .and_then(Path::parent)
            .map(|p| p.join("images"))
            .unwrap_or_default();
        Ok(Format::Colmap {
            model: path.into(),
            images,
        })
    } else {
        Err(unknown(path))
    }
}

fn unknown(path: &Path) -> ColmapError {
    ColmapError::Model {
        path: path.into(),
        message: "not a dataset: expected a Blender scene folder (transforms_train.json), a transforms.json, a tiny NeRF .npz, an LLFF folder (poses_bounds.npy) or a COLMAP folder (sparse/0 + images)".into(),
    }
}

/// Loads whatever [`detect`] finds at `path`.
///
/// # Errors
/// Any loader's errors.
pub fn load(path: &Path, options: &LoadOptions<'_>) -> Result<Dataset, ColmapError> {
    match detect(path)? {
        Format::Blender(dir) => load_blender(&dir, options),
        Format::Transforms(file) => load_transforms(&file, options),
        Format::Npz(file) => load_npz(&file, options),
        Format::Llff(dir) => load_llff(&dir, options),
        Format::Colmap { model, images } => load_colmap(&model, &images, options),
    }
}

/// The COLMAP model at `path` (if it is a COLMAP capture) and the world transform [`load`]
/// applies to it.
fn colmap_model(
    path: &Path,
) -> Result<Option<(Reconstruction, nerf_pose::Similarity)>, ColmapError> {
    let Format::Colmap { model, .. } = detect(path)? else {
        return Ok(None);
    };
    let rec = Reconstruction::read(&model)?;
    let scene = colmap_to_nerf(&rec, &ConvertOptions::default(), &model)?;
    Ok(Some((rec, scene.transform)))
}

/// The sparse points of the dataset at `path`, in the frame [`load`] puts its cameras in
/// (COLMAP models; other formats have none and give an empty list).
///
/// # Errors
/// [`detect`]'s errors, and reading or converting the COLMAP model.
pub fn points(path: &Path) -> Result<Vec<[f64; 3]>, ColmapError> {
    let Some((rec, transform)) = colmap_model(path)? else {
        return Ok(Vec::new());
    };
    Ok(rec
        .points3d
        .values()
        .map(|p| {
            let q = transform.apply_point(&nerf_pose::nalgebra::Point3::from(p.xyz));
            [q.x, q.y, q.z]
        })
        .collect())
}

/// An image's name (its path in the images folder) and the sparse points it observes.
pub type ObservedPoints = (String, Vec<[f64; 3]>);

/// The sparse points each image of the dataset at `path` observes, in the frame [`load`] puts
/// its cameras in, by image name (its path in the images folder), in name order: what sparse
/// depth supervision projects into each view (COLMAP models; other formats have none and
/// give an empty list).
///
/// # Errors
/// [`detect`]'s errors, and reading or converting the COLMAP model.
pub fn observed_points(path: &Path) -> Result<Vec<ObservedPoints>, ColmapError> {
    let Some((rec, transform)) = colmap_model(path)? else {
        return Ok(Vec::new());
    };
    let mut images: Vec<_> = rec.images.values().collect();
    images.sort_by(|a, b| a.name.cmp(&b.name));
    Ok(images
        .into_iter()
        .map(|image| {
            let points = image
                .points2d
                .iter()
                .filter_map(|p| p.point3d_id.and_then(|id| rec.points3d.get(&id)))
                .map(|p| {
                    let q = transform.apply_point(&nerf_pose::nalgebra::Point3::from(p.xyz));
                    [q.x, q.y, q.z]
                })
                .collect();
            (image.name.clone(), points)
        })
        .collect())
}

/// The transform from the frame [`load`] puts the cameras of `path` in back to the dataset's
/// own frame: for a COLMAP model, the inverse of the recentring, up alignment and rescaling
/// (so that exported geometry overlays COLMAP's points); the identity for every other format,
/// whose cameras load as written.
///
/// # Errors
/// [`detect`]'s errors, and reading or converting the COLMAP model.
pub fn to_source_frame(path: &Path) -> Result<nerf_pose::Similarity, ColmapError> {
    Ok(colmap_model(path)?.map_or_else(nerf_pose::Similarity::identity, |(_, t)| t.inverse()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_format_is_told_by_what_the_path_holds() {
        let tmp = tempfile::tempdir().unwrap();
        let at = |p: &str| {
            let path = tmp.path().join(p);
            std::fs::create_dir_all(path.parent().unwrap()).unwrap();
            std::fs::write(&path, b"").unwrap();
            path.parent().unwrap().to_path_buf()
        };
        let blender = at("blender/transforms_train.json");
        assert_eq!(detect(&blender).unwrap(), Format::Blender(blender.clone()));
        let one = at("one/transforms.json");
        assert_eq!(
            detect(&one).unwrap(),
            Format::Transforms(one.join("transforms.json"))
        );
        let llff = at("llff/poses_bounds.npy");
        assert_eq!(detect(&llff).unwrap(), Format::Llff(llff.clone()));
        let capture = at("cap/sparse/0/cameras.bin").join("../..");
        std::fs::create_dir_all(capture.join("images")).unwrap();
        assert!(matches!(detect(&capture).unwrap(), Format::Colmap { .. }));
        let model = tmp.path().join("cap/sparse/0");
        let Format::Colmap { images, .. } = detect(&model).unwrap() else {
            panic!("a model folder is a COLMAP capture");
        };
        assert!(images.ends_with("images"), "{}", images.display());
        let npz = tmp.path().join("tiny.npz");
        std::fs::write(&npz, b"").unwrap();
        assert_eq!(detect(&npz).unwrap(), Format::Npz(npz.clone()));
        let e = detect(tmp.path()).unwrap_err().to_string();
        assert!(e.contains("not a dataset"), "{e}");
    }
}
