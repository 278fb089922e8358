//! Splits: the views a run trains on and those it is judged on, named splits, leaving
//! images out, and a dataset downscaled.

use std::collections::BTreeMap;
use std::path::Path;

use nerf_colmap::ColmapError;

use crate::images::{downscale_alpha, downscale_image};
use crate::{Dataset, View};

/// Every 8th view held out as `test`, the rest `train` (LLFF's rule).
pub(crate) fn holdout_splits(n: usize) -> BTreeMap<String, Vec<usize>> {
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
    /// Every 8th of `views` (from the first) held out, the rest kept for training: LLFF's rule.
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
                    "no image is named {} (of the images to leave out)",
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
                message: "leaving these images out leaves none".into(),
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
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Intrinsics;
    use ndarray::{Array2, Array3};
    use std::path::PathBuf;

    fn dataset(names: &[&str], splits: &[(&str, &[usize])]) -> Dataset {
        let k = Intrinsics::pinhole(2.0, 2.0, 1.0, 1.0, 2, 2);
        Dataset {
            views: names
                .iter()
                .map(|n| View {
                    path: PathBuf::from(format!("scene/train/{n}.png")),
                    c2w: nerf_pose::CameraToWorld::from_isometry(
                        nerf_pose::nalgebra::Isometry3::identity(),
                    ),
                    intrinsics: k,
                    near: None,
                    far: None,
                })
                .collect(),
            images: (0..names.len())
                .map(|i| Array3::from_elem((2, 2, 3), i as f32))
                .collect(),
            splits: splits
                .iter()
                .map(|(n, v)| ((*n).to_owned(), v.to_vec()))
                .collect(),
            near: 2.0,
            far: 6.0,
            background: [1.0; 3],
            transparent: true,
            alphas: (0..names.len())
                .map(|i| Array2::from_elem((2, 2), i as u8))
                .collect(),
        }
    }

    #[test]
    fn every_eighth_view_is_held_out_from_the_first() {
        let s = TrainTestSplit::every_eighth((10..27).collect());
        assert_eq!(s.test, [10, 18, 26]);
        assert_eq!(s.train.len(), 14);
        assert!(s.train.iter().all(|v| !s.test.contains(v)));
    }

    #[test]
    fn a_dataset_without_a_test_split_holds_out_every_eighth_training_view() {
        let names: Vec<String> = (0..10).map(|i| format!("r_{i}")).collect();
        let names: Vec<&str> = names.iter().map(String::as_str).collect();
        let d = dataset(&names, &[]);
        let s = d.train_test_split();
        assert_eq!((s.test.clone(), s.train.len()), (vec![0, 8], 8));
        assert_eq!(d.split("test", Path::new("x")).unwrap(), s.test);
        let e = d.split("val", Path::new("x")).unwrap_err().to_string();
        assert!(e.contains("no split \"val\""), "{e}");
    }

    #[test]
    fn leaving_images_out_renumbers_the_splits_and_keeps_images_with_their_views() {
        let d = dataset(
            &["a", "b", "c", "d"],
            &[("train", &[0, 1, 2]), ("test", &[3]), ("val", &[1])],
        );
        assert!(d.view_is(1, "b") && d.view_is(1, "b.png") && d.view_is(1, "train/b.png"));
        assert!(!d.view_is(1, "a/b.png"));
        let out = d.exclude(&["b".into()], Path::new("scene")).unwrap();
        assert_eq!(out.views.len(), 3);
        assert_eq!(out.splits["train"], [0, 1]);
        assert_eq!(out.splits["test"], [2]);
        assert!(
            !out.splits.contains_key("val"),
            "an emptied split is dropped"
        );
        assert_eq!(out.images[1][[0, 0, 0]], 2.0, "c's image moved with c");
        assert_eq!(out.alphas[2][[0, 0]], 3);
        let e = d.exclude(&["zz".into()], Path::new("scene")).unwrap_err();
        assert!(e.to_string().contains("\"zz\""), "{e}");
        let all: Vec<String> = ["a", "b", "c", "d"].map(String::from).to_vec();
        let e = d.exclude(&all, Path::new("scene")).unwrap_err();
        assert!(e.to_string().contains("leaves none"), "{e}");
    }

    #[test]
    fn a_downscaled_dataset_scales_images_alphas_and_intrinsics_together() {
        let mut d = dataset(&["a"], &[]);
        d.images[0] = Array3::from_shape_fn((4, 6, 3), |(y, x, _)| (y * 6 + x) as f32);
        d.alphas[0] = Array2::from_elem((4, 6), 255);
        d.views[0].intrinsics = Intrinsics::pinhole(10.0, 10.0, 3.0, 2.0, 6, 4);
        let small = d.downscale(2);
        assert_eq!(small.images[0].dim(), (2, 3, 3));
        // The top-left 2x2 block of 0, 1, 6, 7.
        assert_eq!(small.images[0][[0, 0, 0]], 3.5);
        assert_eq!(small.alphas[0].dim(), (2, 3));
        assert_eq!(small.alphas[0][[1, 2]], 255);
        let k = small.views[0].intrinsics;
        assert_eq!((k.width, k.height), (3, 2));
        assert!((k.fx - 5.0).abs() < 1e-12);
    }
}
