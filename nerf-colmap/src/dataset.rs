//! One `Dataset` type for every format nerf-rs trains on: images as linear f32 RGB
//! (`H x W x 3`, RGBA composited on a background), per-view intrinsics and camera-to-world
//! poses (OpenGL axes), named splits and near/far bounds.
//!
//! Loaders: Blender scenes (`transforms_{train,val,test}.json`), any `transforms.json`
//! (instant-ngp, nerfstudio, ours), the tiny NeRF's npz (`images`, `poses`, `focal`), LLFF
//! (`poses_bounds.npy` + `images_N/`) and a COLMAP model with its images. [`detect`] picks
//! the loader from what a path holds. Images are decoded in parallel (rayon).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use ndarray::{Array2, Array3, ArrayView2, ArrayView3, Axis};
use nerf_pose::nalgebra::{Matrix3, Matrix4, UnitQuaternion, Vector3};
use nerf_pose::{CameraToWorld, DEFAULT_RIGID_TOLERANCE};
use rayon::prelude::*;

use crate::{
    ColmapError, ConvertOptions, Intrinsics, Reconstruction, TransformsJson, colmap_to_nerf,
};

/// One camera view of a dataset.
#[derive(Debug, Clone, PartialEq)]
pub struct View {
    /// The image file.
    pub path: PathBuf,
    /// Camera-to-world, OpenGL axes.
    pub c2w: CameraToWorld,
    /// Intrinsics at the loaded resolution.
    pub intrinsics: Intrinsics,
    /// Near bound along the view axis, if the format gives one.
    pub near: Option<f64>,
    /// Far bound.
    pub far: Option<f64>,
}

/// Images with their cameras.
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    /// The views, in file order.
    pub views: Vec<View>,
    /// One image per view, `H x W x 3`, linear in the file's values, in `[0, 1]` (empty when
    /// loaded with `cameras_only`).
    pub images: Vec<Array3<f32>>,
    /// Named splits (`train`, `val`, `test`) as indices into `views`.
    pub splits: BTreeMap<String, Vec<usize>>,
    /// Scene-wide near bound (smallest per-view near, or the format's customary one).
    pub near: f64,
    /// Scene-wide far bound.
    pub far: f64,
    /// The colour transparent pixels were composited on.
    pub background: [f32; 3],
    /// Whether the images have an alpha channel (a rendered object on a background, as the
    /// Blender scenes), judged from the first image's header.
    pub transparent: bool,
    /// When `transparent`: each image's alpha at the loaded resolution (`H x W`, 0 clear to
    /// 255 opaque; 255 throughout for an image without alpha), so that a target can be
    /// composited again on another colour. Empty for opaque photos and with `cameras_only`.
    pub alphas: Vec<Array2<u8>>,
}

/// How to load.
#[derive(Clone)]
pub struct LoadOptions<'a> {
    /// Integer downscale factor applied at load by area averaging (1 = full size).
    pub downscale: u32,
    /// Background for RGBA images (white for Blender scenes).
    pub background: [f32; 3],
    /// Called with (images done, total) as images are decoded.
    pub progress: Option<&'a (dyn Fn(usize, usize) + Sync)>,
    /// Read only the cameras: image headers are checked for their size, no pixel is decoded,
    /// and `Dataset::images` stays empty (the npz format, which holds its pixels, ignores it).
    pub cameras_only: bool,
}

impl std::fmt::Debug for LoadOptions<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LoadOptions")
            .field("downscale", &self.downscale)
            .field("background", &self.background)
            .field("cameras_only", &self.cameras_only)
            .finish_non_exhaustive()
    }
}

impl Default for LoadOptions<'_> {
    fn default() -> Self {
        Self {
            downscale: 1,
            background: [1.0; 3],
            progress: None,
            cameras_only: false,
        }
    }
}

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

/// Which format `path` holds.
///
/// # Errors
/// [`ColmapError::Model`] naming `path` when it is none of them.
pub fn detect(path: &Path) -> Result<Format, ColmapError> {
    let is = |name: &str| path.join(name).exists();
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

/// Decodes one image as linear RGB in `[0, 1]`, compositing alpha on `background`.
///
/// # Errors
/// [`ColmapError::Io`] or [`ColmapError::Model`] naming the file.
pub fn read_image(path: &Path, background: [f32; 3]) -> Result<Array3<f32>, ColmapError> {
    Ok(read_image_alpha(path, background, false)?.0)
}

/// [`read_image`], and with `keep_alpha` the alpha channel (`H x W`, in `[0, 1]`) when the
/// file has one.
fn read_image_alpha(
    path: &Path,
    background: [f32; 3],
    keep_alpha: bool,
) -> Result<(Array3<f32>, Option<Array2<f32>>), ColmapError> {
    let img = image::open(path).map_err(|e| match e {
        image::ImageError::IoError(io) => ColmapError::io(path, io),
        other => ColmapError::Model {
            path: path.into(),
            message: format!("cannot decode image: {other}"),
        },
    })?;
    let has_alpha = keep_alpha && img.color().has_alpha();
    let rgba = img.to_rgba32f();
    let (w, h) = rgba.dimensions();
    let mut out = Array3::zeros((h as usize, w as usize, 3));
    let mut alpha = has_alpha.then(|| Array2::zeros((h as usize, w as usize)));
    for (x, y, p) in rgba.enumerate_pixels() {
        let a = p.0[3];
        for c in 0..3 {
            out[[y as usize, x as usize, c]] = p.0[c] * a + background[c] * (1.0 - a);
        }
        if let Some(alpha) = alpha.as_mut() {
            alpha[[y as usize, x as usize]] = a;
        }
    }
    Ok((out, alpha))
}

/// An alpha channel in `[0, 1]` box-averaged down by `factor` (as [`downscale_image`]) and
/// stored in 8 bits.
fn downscale_alpha(alpha: &ArrayView2<'_, f32>, factor: usize) -> Array2<u8> {
    let small = downscale_image(&alpha.view().insert_axis(Axis(2)), factor);
    alpha_bytes(&small.index_axis(Axis(2), 0))
}

/// An alpha channel in `[0, 1]` stored as [`Dataset::alphas`] stores it (0 to 255, rounded;
/// out-of-range values clamped).
pub fn alpha_bytes(alpha: &ArrayView2<'_, f32>) -> Array2<u8> {
    alpha.mapv(|a| (a.clamp(0.0, 1.0) * 255.0).round() as u8)
}

/// Box-average downscale by an integer factor (the remainder rows and columns are dropped).
pub fn downscale_image(img: &ArrayView3<'_, f32>, factor: usize) -> Array3<f32> {
    if factor <= 1 {
        return img.to_owned();
    }
    let (h, w, c) = img.dim();
    let (nh, nw) = (h / factor, w / factor);
    let norm = 1.0 / (factor * factor) as f32;
    Array3::from_shape_fn((nh, nw, c), |(y, x, ch)| {
        let mut sum = 0.0;
        for dy in 0..factor {
            for dx in 0..factor {
                sum += img[[y * factor + dy, x * factor + dx, ch]];
            }
        }
        sum * norm
    })
}

/// An image and its alpha channel, if it has one.
type Decoded = (Array3<f32>, Option<Array2<u8>>);

/// Decodes the images of `views` in parallel, checks each size against its intrinsics, and
/// downscales images (with their alpha channels) and intrinsics.
fn decode_all(views: &mut [View], options: &LoadOptions<'_>) -> Result<Vec<Decoded>, ColmapError> {
    let done = AtomicUsize::new(0);
    let total = views.len();
    let factor = options.downscale.max(1);
    let images = views
        .par_iter()
        .map(|v| {
            if options.cameras_only {
                let (w, h) = image::image_dimensions(&v.path).map_err(|e| ColmapError::Model {
                    path: v.path.clone(),
                    message: format!("cannot read the image header: {e}"),
                })?;
                return if (w, h) == (v.intrinsics.width, v.intrinsics.height) {
                    Ok(None)
                } else {
                    Err(ColmapError::Model {
                        path: v.path.clone(),
                        message: format!(
                            "image is {w}x{h} but its camera says {}x{}",
                            v.intrinsics.width, v.intrinsics.height
                        ),
                    })
                };
            }
            let (img, alpha) = read_image_alpha(&v.path, options.background, true)?;
            let (h, w, _) = img.dim();
            if (w as u32, h as u32) != (v.intrinsics.width, v.intrinsics.height) {
                return Err(ColmapError::Model {
                    path: v.path.clone(),
                    message: format!(
                        "image is {w}x{h} but its camera says {}x{}",
                        v.intrinsics.width, v.intrinsics.height
                    ),
                });
            }
            let small = downscale_image(&img.view(), factor as usize);
            let alpha = alpha.map(|a| downscale_alpha(&a.view(), factor as usize));
            let n = done.fetch_add(1, Ordering::Relaxed) + 1;
            if let Some(progress) = options.progress {
                progress(n, total);
            }
            Ok(Some((small, alpha)))
        })
        .collect::<Result<Vec<Option<_>>, _>>()?
        .into_iter()
        .flatten()
        .collect();
    for v in views.iter_mut() {
        v.intrinsics = v.intrinsics.downscaled(factor);
    }
    Ok(images)
}

fn finish(
    views: Vec<View>,
    decoded: Vec<Decoded>,
    splits: BTreeMap<String, Vec<usize>>,
    default_bounds: (f64, f64),
    background: [f32; 3],
) -> Dataset {
    let near = views
        .iter()
        .filter_map(|v| v.near)
        .fold(f64::INFINITY, f64::min);
    let far = views.iter().filter_map(|v| v.far).fold(0.0, f64::max);
    let (near, far) = if near.is_finite() && far > near {
        (near, far)
    } else {
        default_bounds
    };
    let transparent = views.first().is_some_and(|v| has_alpha(&v.path));
    let (images, alphas): (Vec<_>, Vec<_>) = decoded.into_iter().unzip();
    let alphas = if transparent {
        alphas
            .into_iter()
            .zip(&images)
            .map(|(a, img)| a.unwrap_or_else(|| Array2::from_elem((img.dim().0, img.dim().1), 255)))
            .collect()
    } else {
        Vec::new()
    };
    Dataset {
        views,
        images,
        splits,
        near,
        far,
        background,
        transparent,
        alphas,
    }
}

/// Whether the image file at `path` has an alpha channel (from its header; false when it
/// cannot be read).
pub fn has_alpha(path: &Path) -> bool {
    image::ImageReader::open(path)
        .and_then(image::ImageReader::with_guessed_format)
        .ok()
        .and_then(|r| r.into_decoder().ok())
        .is_some_and(|d| image::ImageDecoder::color_type(&d).has_alpha())
}

/// Decodes the views' images and holds every 8th view out as `test`.
fn decode_with_holdout(
    mut views: Vec<View>,
    default_bounds: (f64, f64),
    options: &LoadOptions<'_>,
) -> Result<Dataset, ColmapError> {
    let decoded = decode_all(&mut views, options)?;
    let splits = holdout_splits(views.len());
    Ok(finish(
        views,
        decoded,
        splits,
        default_bounds,
        options.background,
    ))
}

/// Every 8th view held out as `test`, the rest `train` (LLFF's and the seed blog's rule).
fn holdout_splits(n: usize) -> BTreeMap<String, Vec<usize>> {
    let split = TrainTestSplit::every_eighth((0..n).collect());
    BTreeMap::from([
        ("train".to_owned(), split.train),
        ("test".to_owned(), split.test),
    ])
}

/// The views a run trains on and the views it is judged on.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TrainTestSplit {
    /// Training views (indices into `Dataset::views`).
    pub train: Vec<usize>,
    /// Held-out views.
    pub test: Vec<usize>,
}

impl TrainTestSplit {
    /// Every 8th of `views` (from the first) held out, the rest kept for training: LLFF's and
    /// the seed blog's rule.
    pub fn every_eighth(views: Vec<usize>) -> Self {
        let (test, train) = views
            .into_iter()
            .enumerate()
            .partition::<Vec<_>, _>(|(k, _)| k % 8 == 0);
        Self {
            train: train.into_iter().map(|(_, v)| v).collect(),
            test: test.into_iter().map(|(_, v)| v).collect(),
        }
    }
}

impl Dataset {
    /// The training and held-out views: the `train` and `test` splits; without a `train`
    /// split every view not in `test`; without a `test` split every 8th training view.
    pub fn train_test_split(&self) -> TrainTestSplit {
        let test: Vec<usize> = self.splits.get("test").cloned().unwrap_or_default();
        let train: Vec<usize> = match self.splits.get("train") {
            Some(t) if !t.is_empty() => t.clone(),
            _ => (0..self.views.len())
                .filter(|i| !test.contains(i))
                .collect(),
        };
        if test.is_empty() {
            TrainTestSplit::every_eighth(train)
        } else {
            TrainTestSplit { train, test }
        }
    }

    /// Whether view `i` is the image `name`: its file name, its stem, or a trailing part of
    /// its path (`train/r_3.png`, `DSC_5283`).
    pub fn view_is(&self, i: usize, name: &str) -> bool {
        let path = &self.views[i].path;
        let name_path = Path::new(name);
        path.file_name().is_some_and(|f| f == name_path.as_os_str())
            || path.file_stem().is_some_and(|f| f == name_path.as_os_str())
            || (name_path.components().count() > 1 && path.ends_with(name_path))
    }

    /// The dataset without the views named in `names` (see [`Dataset::view_is`]); splits are
    /// renumbered, and a split left empty is dropped.
    ///
    /// # Errors
    /// [`ColmapError::Model`] naming `source` and the names that match no view, or when
    /// nothing would be left.
    pub fn exclude(&self, names: &[String], source: &Path) -> Result<Dataset, ColmapError> {
        let unknown: Vec<&String> = names
            .iter()
            .filter(|n| !(0..self.views.len()).any(|i| self.view_is(i, n)))
            .collect();
        if !unknown.is_empty() {
            return Err(ColmapError::Model {
                path: source.into(),
                message: format!(
                    "--exclude: no image is named {}",
                    unknown
                        .iter()
                        .map(|n| format!("{n:?}"))
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            });
        }
        let keep: Vec<usize> = (0..self.views.len())
            .filter(|&i| !names.iter().any(|n| self.view_is(i, n)))
            .collect();
        if keep.is_empty() {
            return Err(ColmapError::Model {
                path: source.into(),
                message: "--exclude leaves no image".into(),
            });
        }
        let new_index: BTreeMap<usize, usize> =
            keep.iter().enumerate().map(|(k, &i)| (i, k)).collect();
        let splits = self
            .splits
            .iter()
            .map(|(name, views)| {
                let kept: Vec<usize> = views
                    .iter()
                    .filter_map(|i| new_index.get(i).copied())
                    .collect();
                (name.clone(), kept)
            })
            .filter(|(_, v)| !v.is_empty())
            .collect();
        Ok(Dataset {
            views: keep.iter().map(|&i| self.views[i].clone()).collect(),
            images: if self.images.is_empty() {
                Vec::new()
            } else {
                keep.iter().map(|&i| self.images[i].clone()).collect()
            },
            splits,
            near: self.near,
            far: self.far,
            background: self.background,
            transparent: self.transparent,
            alphas: if self.alphas.is_empty() {
                Vec::new()
            } else {
                keep.iter().map(|&i| self.alphas[i].clone()).collect()
            },
        })
    }

    /// The views of the split `name`: `train` and `test` as [`Dataset::train_test_split`]
    /// chooses them, any other name from [`Dataset::splits`].
    ///
    /// # Errors
    /// [`ColmapError::Model`] naming `source`: no such split, or an empty one.
    pub fn split(&self, name: &str, source: &Path) -> Result<Vec<usize>, ColmapError> {
        let bad = |message: String| ColmapError::Model {
            path: source.to_path_buf(),
            message,
        };
        let TrainTestSplit { train, test } = self.train_test_split();
        let views = match name {
            "test" => test,
            "train" => train,
            other => self.splits.get(other).cloned().ok_or_else(|| {
                bad(format!(
                    "no split {other:?} (have {:?})",
                    self.splits.keys().collect::<Vec<_>>()
                ))
            })?,
        };
        if views.is_empty() {
            return Err(bad(format!("split {name:?} is empty")));
        }
        Ok(views)
    }
}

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

fn npy_error(path: &Path, what: &str, e: impl std::fmt::Display) -> ColmapError {
    ColmapError::Model {
        path: path.into(),
        message: format!("{what}: {e}"),
    }
}

/// The tiny NeRF npz: `images` (`N x H x W x 3`, f32 in `[0, 1]`), `poses` (`N x 4 x 4`
/// camera-to-world) and `focal` (a scalar); every 8th view held out as `test`.
///
/// # Errors
/// A missing array, wrong shapes, or poses that are not rigid.
pub fn load_npz(path: &Path, options: &LoadOptions<'_>) -> Result<Dataset, ColmapError> {
    let bytes = std::fs::read(path).map_err(|e| ColmapError::io(path, e))?;
    load_npz_bytes(&bytes, path, options)
}

/// [`load_npz`] from the file's bytes; `path` only names the source in errors.
///
/// # Errors
/// As [`load_npz`].
pub fn load_npz_bytes(
    bytes: &[u8],
    path: &Path,
    options: &LoadOptions<'_>,
) -> Result<Dataset, ColmapError> {
    let mut npz = nerf_npy::Npz::new(bytes).map_err(|e| npy_error(path, "archive", e))?;
    let mut get = |name: &str| -> Result<(Vec<u64>, Vec<f64>), ColmapError> {
        let entry = npz
            .entry(name)
            .map_err(|e| npy_error(path, name, e))?
            .ok_or_else(|| npy_error(path, name, "array missing (need images, poses, focal)"))?;
        nerf_npy::read_f64(&entry).map_err(|e| npy_error(path, name, e))
    };
    let (ishape, pixels) = get("images")?;
    let (pshape, poses) = get("poses")?;
    let (_, focal) = get("focal")?;
    let [n, h, w, 3] = ishape[..] else {
        return Err(npy_error(
            path,
            "images",
            format!("shape {ishape:?}, expected N x H x W x 3"),
        ));
    };
    if pshape[..] != [n, 4, 4] && pshape[..] != [n, 3, 4] {
        return Err(npy_error(
            path,
            "poses",
            format!("shape {pshape:?}, expected {n} x 4 x 4"),
        ));
    }
    let focal = *focal
        .first()
        .ok_or_else(|| npy_error(path, "focal", "empty"))?;
    if !focal.is_finite() || focal <= 0.0 {
        return Err(npy_error(
            path,
            "focal",
            format!("{focal} is not a positive number"),
        ));
    }
    let count = |shape: &[u64]| {
        shape
            .iter()
            .try_fold(1usize, |acc, &d| acc.checked_mul(usize::try_from(d).ok()?))
    };
    if count(&ishape) != Some(pixels.len()) || count(&pshape) != Some(poses.len()) {
        return Err(npy_error(path, "images", "array sizes overflow"));
    }
    if n == 0 || h == 0 || w == 0 {
        return Err(npy_error(
            path,
            "images",
            format!("shape {ishape:?} holds no pixels"),
        ));
    }
    let (n, h, w) = (n as usize, h as usize, w as usize);
    let (Ok(w32), Ok(h32)) = (u32::try_from(w), u32::try_from(h)) else {
        return Err(npy_error(path, "images", format!("{w}x{h} is too large")));
    };
    if let Some(bad) = pixels.iter().position(|p| !p.is_finite()) {
        return Err(npy_error(
            path,
            "images",
            format!("value {} at index {bad} is not finite", pixels[bad]),
        ));
    }
    let rows = pshape[1] as usize;
    let mut views = Vec::with_capacity(n);
    let mut images = Vec::with_capacity(n);
    let factor = options.downscale.max(1);
    for i in 0..n {
        let m = Matrix4::from_fn(|r, c| {
            if r < rows {
                poses[i * rows * 4 + r * 4 + c]
            } else if c == 3 {
                1.0
            } else {
                0.0
            }
        });
        let c2w = CameraToWorld::from_matrix_reorthonormalized(&m, DEFAULT_RIGID_TOLERANCE)
            .map_err(|e| npy_error(path, &format!("poses[{i}]"), e))?;
        let img = Array3::from_shape_fn((h, w, 3), |(y, x, c)| {
            pixels[((i * h + y) * w + x) * 3 + c] as f32
        });
        images.push((downscale_image(&img.view(), factor as usize), None));
        let k = Intrinsics::pinhole(focal, focal, 0.5 * w as f64, 0.5 * h as f64, w32, h32);
        views.push(View {
            path: path.into(),
            c2w,
            intrinsics: k.downscaled(factor),
            near: None,
            far: None,
        });
        if let Some(progress) = options.progress {
            progress(i + 1, n);
        }
    }
    Ok(finish(
        views,
        images,
        holdout_splits(n),
        (2.0, 6.0),
        options.background,
    ))
}

/// An LLFF scene: `poses_bounds.npy` (`N x 17`: a 3x5 `[R | t | hwf]` per view with columns
/// `[down, right, back]`, then near and far) and the images in `images_8`, `images_4` or
/// `images` (the smallest present; sorted by name). Rotations are converted to OpenGL
/// `[right, up, back]`; the focal is rescaled to the images' width.
///
/// # Errors
/// A wrong array shape, a count that differs from the images, bad poses or images.
pub fn load_llff(dir: &Path, options: &LoadOptions<'_>) -> Result<Dataset, ColmapError> {
    let path = dir.join("poses_bounds.npy");
    let bytes = std::fs::read(&path).map_err(|e| ColmapError::io(&path, e))?;
    let poses = parse_poses_bounds(&bytes, &path)?;
    let n = poses.len();
    let folder = ["images_8", "images_4", "images"]
        .iter()
        .map(|f| dir.join(f))
        .find(|p| p.is_dir())
        .ok_or_else(|| ColmapError::Model {
            path: dir.into(),
            message: "no images_8, images_4 or images folder".into(),
        })?;
    let mut files: Vec<PathBuf> = std::fs::read_dir(&folder)
        .map_err(|e| ColmapError::io(&folder, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            matches!(
                p.extension()
                    .and_then(|e| e.to_str())
                    .map(str::to_ascii_lowercase)
                    .as_deref(),
                Some("png" | "jpg" | "jpeg")
            )
        })
        .collect();
    files.sort();
    if files.len() != n {
        return Err(ColmapError::Model {
            path: folder,
            message: format!("{} images but poses_bounds.npy has {n} poses", files.len()),
        });
    }
    let mut views = Vec::with_capacity(n);
    for (pose, file) in poses.into_iter().zip(files) {
        let (w, h) =
            image::image_dimensions(&file).map_err(|e| npy_error(&file, "image size", e))?;
        let s = f64::from(w) / pose.width;
        if ((f64::from(h) / pose.height) - s).abs() > 0.01 {
            return Err(npy_error(
                &file,
                "image size",
                format!(
                    "{w}x{h} is not a scaled copy of {}x{}",
                    pose.width, pose.height
                ),
            ));
        }
        let k = Intrinsics::pinhole(
            pose.focal * s,
            pose.focal * s,
            0.5 * f64::from(w),
            0.5 * f64::from(h),
            w,
            h,
        );
        views.push(View {
            path: file,
            c2w: pose.c2w,
            intrinsics: k,
            near: Some(pose.near),
            far: Some(pose.far),
        });
    }
    decode_with_holdout(views, (0.0, 1.0), options)
}

/// One row of an LLFF `poses_bounds.npy`.
#[derive(Debug, Clone, PartialEq)]
pub struct LlffPose {
    /// Camera-to-world, OpenGL axes.
    pub c2w: CameraToWorld,
    /// Height of the images the poses were computed at, pixels.
    pub height: f64,
    /// Width, pixels.
    pub width: f64,
    /// Focal length at that size, pixels.
    pub focal: f64,
    /// Near bound.
    pub near: f64,
    /// Far bound.
    pub far: f64,
}

/// Parses the bytes of an LLFF `poses_bounds.npy` (`N x 17`, f32 or f64): per row a 3x5
/// `[R | t | hwf]` with columns `[down, right, back]`, converted to OpenGL
/// `[right, up, back]`, then near and far. `path` only names the source in errors.
///
/// # Errors
/// [`ColmapError::Model`] naming `path`: not an npy file, a shape other than `N x 17`, no
/// rows, a non-finite value, a rotation that is not one, a size or focal that is not
/// positive, bounds that are not `0 <= near < far`.
pub fn parse_poses_bounds(bytes: &[u8], path: &Path) -> Result<Vec<LlffPose>, ColmapError> {
    let (shape, data) =
        nerf_npy::read_f64(bytes).map_err(|e| npy_error(path, "poses_bounds", e))?;
    let [n, 17] = shape[..] else {
        return Err(npy_error(
            path,
            "poses_bounds",
            format!("shape {shape:?}, expected N x 17"),
        ));
    };
    if n == 0 || usize::try_from(n).ok().and_then(|n| n.checked_mul(17)) != Some(data.len()) {
        return Err(npy_error(
            path,
            "poses_bounds",
            format!("shape {shape:?} holds no poses"),
        ));
    }
    data.chunks_exact(17)
        .enumerate()
        .map(|(i, row)| {
            let bad = |message: String| npy_error(path, &format!("pose {i}"), message);
            if let Some(j) = row.iter().position(|v| !v.is_finite()) {
                return Err(bad(format!("value {j} is {}", row[j])));
            }
            let m = |r: usize, c: usize| row[r * 5 + c];
            // [down, right, back] -> [right, up, back].
            let r = Matrix3::from_fn(|rr, c| match c {
                0 => m(rr, 1),
                1 => -m(rr, 0),
                _ => m(rr, 2),
            });
            let rotation = nerf_pose::rotation_from_matrix(&r, DEFAULT_RIGID_TOLERANCE)
                .or_else(|_| nerf_pose::nearest_rotation(&r))
                .map_err(|e| bad(e.to_string()))?;
            let c2w = CameraToWorld::from_parts(
                UnitQuaternion::from(rotation),
                Vector3::new(m(0, 3), m(1, 3), m(2, 3)),
            );
            let (height, width, focal) = (m(0, 4), m(1, 4), m(2, 4));
            if !(height >= 1.0 && width >= 1.0 && focal > 0.0) {
                return Err(bad(format!(
                    "height {height}, width {width} and focal {focal} must be positive"
                )));
            }
            let (near, far) = (row[15], row[16]);
            if !(near >= 0.0 && far > near) {
                return Err(bad(format!(
                    "bounds near {near}, far {far}: need 0 <= near < far"
                )));
            }
            Ok(LlffPose {
                c2w,
                height,
                width,
                focal,
                near,
                far,
            })
        })
        .collect()
}

impl Dataset {
    /// The dataset with every image box-averaged down by `factor` and the intrinsics scaled
    /// to match.
    pub fn downscale(&self, factor: u32) -> Dataset {
        Dataset {
            views: self
                .views
                .iter()
                .map(|v| View {
                    intrinsics: v.intrinsics.downscaled(factor),
                    ..v.clone()
                })
                .collect(),
            images: self
                .images
                .iter()
                .map(|i| downscale_image(&i.view(), factor.max(1) as usize))
                .collect(),
            alphas: self
                .alphas
                .iter()
                .map(|a| {
                    downscale_alpha(
                        &a.mapv(|v| f32::from(v) / 255.0).view(),
                        factor.max(1) as usize,
                    )
                })
                .collect(),
            splits: self.splits.clone(),
            near: self.near,
            far: self.far,
            background: self.background,
            transparent: self.transparent,
        }
    }

    /// Writes the seed blog's tiny NeRF npz: `images` (`N x H x W x 3` float32), `poses`
    /// (`N x 4 x 4` float32 camera-to-world) and `focal` (a float32 scalar), which
    /// `numpy.load` reads as such. Written atomically.
    ///
    /// The focal written is the mean of every view's `fx` and `fy`; returned with the largest
    /// relative deviation from it.
    ///
    /// # Errors
    /// [`ColmapError::Model`] when a view has lens distortion, the images differ in size or a
    /// focal length deviates from the mean by more than 1% (the format has one of each),
    /// [`ColmapError::Io`] when writing fails.
    pub fn write_npz(&self, path: &Path) -> Result<(f64, f64), ColmapError> {
        use npyz::WriterBuilder;
        let fail = |message: String| ColmapError::Model {
            path: path.into(),
            message,
        };
        let Some(first_image) = self.images.first() else {
            return Err(fail("no views to write".into()));
        };
        if self.views.iter().any(|v| v.intrinsics.is_distorted()) {
            return Err(fail(
                "the npz format has no distortion coefficients; undistort the images with `colmap image_undistorter` or use --format json".into(),
            ));
        }
        let (h, w, _) = first_image.dim();
        if self.images.iter().any(|i| i.dim() != (h, w, 3)) {
            return Err(fail(
                "images differ in size; the npz format holds one size".into(),
            ));
        }
        // One focal for all: the mean of fx and fy over the views, which must agree within 1%
        // (COLMAP's PINHOLE fx and fy differ slightly even for square pixels).
        let focals: Vec<f64> = self
            .views
            .iter()
            .flat_map(|v| [v.intrinsics.fx, v.intrinsics.fy])
            .collect();
        let focal = focals.iter().sum::<f64>() / focals.len() as f64;
        let spread = focals
            .iter()
            .map(|f| (f / focal - 1.0).abs())
            .fold(0.0, f64::max);
        if spread > 0.01 {
            return Err(fail(format!(
                "focal lengths differ by up to {:.2}% from their mean {focal:.3}; the npz format holds one focal",
                100.0 * spread
            )));
        }
        let n = self.views.len() as u64;
        let io = |e: std::io::Error| ColmapError::io(path, e);
        let mut w_npz = npyz::npz::NpzWriter::new(std::io::Cursor::new(Vec::new()));
        let opts = npyz::zip::write::FileOptions::default();
        let mut a = w_npz
            .array::<f32>("images", opts)
            .map_err(io)?
            .default_dtype()
            .shape(&[n, h as u64, w as u64, 3])
            .begin_nd()
            .map_err(io)?;
        for img in &self.images {
            a.extend(img.iter().copied()).map_err(io)?;
        }
        a.finish().map_err(io)?;
        let mut a = w_npz
            .array::<f32>("poses", opts)
            .map_err(io)?
            .default_dtype()
            .shape(&[n, 4, 4])
            .begin_nd()
            .map_err(io)?;
        for v in &self.views {
            let m = v.c2w.to_matrix();
            a.extend((0..16).map(|i| m[(i / 4, i % 4)] as f32))
                .map_err(io)?;
        }
        a.finish().map_err(io)?;
        let mut a = w_npz
            .array::<f32>("focal", opts)
            .map_err(io)?
            .default_dtype()
            .shape(&[])
            .begin_nd()
            .map_err(io)?;
        a.push(&(focal as f32)).map_err(io)?;
        a.finish().map_err(io)?;
        let bytes = w_npz
            .zip_writer()
            .finish()
            .map_err(|e| io(std::io::Error::other(e)))?
            .into_inner();
        crate::io::write_atomically(path, &bytes)?;
        Ok((focal, spread))
    }
}
