//! `nerf check`'s library: what is wrong with a capture before hours go into training it.
//!
//! [`check`] measures, per image and overall: registration against the images folder and
//! cameras never used (COLMAP), reprojection error and tracks from the sparse points, blur
//! (variance of the Laplacian, against the capture's own median), exposure and white balance
//! (against the median), the view directions around the scene's centre with the largest
//! uncovered cone and held-out views far from every training view, baselines between
//! neighbours (near-duplicates), portrait/landscape mixes and EXIF rotations, focal length
//! changes, and radial residuals that betray lens distortion left in "undistorted" images.
//! Each finding becomes a [`Problem`] with a verdict and what to do; [`Report`] serialises
//! with stable keys (`check.json`).
#![deny(missing_docs)]

mod colmap;
mod images;
mod layout;
mod text;

use std::collections::BTreeMap;
use std::path::Path;

use nerf_colmap::Reconstruction;
use nerf_data::Dataset;
use rayon::prelude::*;
use serde::Serialize;

pub use colmap::{
    RadialFit, Reprojection, point_exposure, reprojection, unregistered, unused_cameras,
};
pub use images::{PixelStats, pixel_stats};
pub use layout::{Direction, Layout, layout, nearest_neighbours};

/// The thresholds of the check.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckOptions {
    /// Blurred: sharpness below this fraction of the capture's median.
    pub blur_ratio: f64,
    /// Exposure off: more than this many stops from the others by every measure there is
    /// (the mean luminance against the median image's, and on the same sparse points against
    /// the other images where a COLMAP model has them: content changes move the first, view-
    /// dependent shading and mismatched points the second, a real exposure change both).
    pub exposure_stops: f64,
    /// Inconsistent points: the same sparse points more than this many stops off in an image
    /// whose mean luminance is normal (lego_colmap's mis-registered r_25: +2.2; the untouched
    /// statue's largest: 1.3).
    pub inconsistent_stops: f64,
    /// White balance off: `ln(R/G)` or `ln(B/G)` more than this from the median.
    pub white_balance: f64,
    /// Reprojection outlier: mean error above this many times the median image's, and above
    /// `reprojection_min_px`.
    pub reprojection_factor: f64,
    /// See `reprojection_factor`.
    pub reprojection_min_px: f64,
    /// Uncovered: a cone of directions (half-angle, degrees) with no training camera, above
    /// this and above 3 times the cameras' median spacing.
    pub gap_deg: f64,
    /// A held-out view is far when its nearest training camera is more than this many degrees
    /// away and more than 3 times the median spacing.
    pub far_deg: f64,
    /// Leftover distortion: the fitted radial residual at the corners above this many pixels,
    /// explaining at least a quarter of the radial residuals.
    pub distortion_px: f64,
}

impl Default for CheckOptions {
    fn default() -> Self {
        Self {
            blur_ratio: 0.35,
            exposure_stops: 1.0,
            inconsistent_stops: 1.6,
            white_balance: 0.25,
            reprojection_factor: 3.0,
            reprojection_min_px: 1.5,
            gap_deg: 40.0,
            far_deg: 20.0,
            distortion_px: 1.5,
        }
    }
}

/// A COLMAP capture's model and folders.
#[derive(Debug, Clone, Copy)]
pub struct ColmapInput<'a> {
    /// The model.
    pub model: &'a Reconstruction,
    /// Its images folder.
    pub images_dir: &'a Path,
    /// The model folder (names it in errors).
    pub model_dir: &'a Path,
}

/// What to check.
#[derive(Debug, Clone)]
pub struct CheckInput<'a> {
    /// The dataset; its images may be empty (the pixel measures are then skipped) and at any
    /// downscale.
    pub data: &'a Dataset,
    /// Each view's name as the user knows it (what `--exclude` takes), views' order.
    pub names: Vec<String>,
    /// Training and held-out views.
    pub train: Vec<usize>,
    /// See `train`.
    pub test: Vec<usize>,
    /// The COLMAP model, when the capture has one.
    pub colmap: Option<ColmapInput<'a>>,
    /// Whether the cameras surround a centre (an object or a 360-degree capture): coverage
    /// applies. Not for forward-facing or walk-through captures.
    pub around_centre: bool,
}

/// How bad a problem is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Severity {
    /// Worth knowing; training goes fine.
    Info,
    /// Likely to cost quality (floaters, blur, low scores).
    Warning,
}

/// One finding, with a verdict and the advice.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Problem {
    /// A stable identifier (`blurred`, `exposure`, `unregistered`, ...).
    pub code: &'static str,
    /// How bad.
    pub severity: Severity,
    /// The images concerned (names as in `--exclude`).
    pub images: Vec<String>,
    /// What is wrong.
    pub message: String,
    /// What to do.
    pub advice: String,
}

/// One image's measures (absent where they do not apply).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ImageReport {
    /// The name.
    pub name: String,
    /// `train` or `test`.
    pub split: &'static str,
    /// Image size at the checked resolution.
    pub width: u32,
    /// See `width`.
    pub height: u32,
    /// Variance of the Laplacian.
    pub sharpness: Option<f64>,
    /// Sharpness over the capture's median.
    pub sharpness_ratio: Option<f64>,
    /// Exposure against the others, stops: `exposure_points` where measured, else
    /// `exposure_mean`.
    pub exposure_stops: Option<f64>,
    /// The mean luminance against the median image's, stops.
    pub exposure_mean: Option<f64>,
    /// On the same sparse points against the other images, stops (COLMAP).
    pub exposure_points: Option<f64>,
    /// `ln(R/G)`, `ln(B/G)` less the medians.
    pub white_balance: Option<[f64; 2]>,
    /// Mean reprojection error, pixels (COLMAP).
    pub reprojection_mean: Option<f64>,
    /// Largest reprojection error, pixels.
    pub reprojection_max: Option<f64>,
    /// Observations with a 3-D point.
    pub points: Option<usize>,
    /// Mean track length of those points.
    pub mean_track: Option<f64>,
    /// Distance to the nearest other camera, scene units.
    pub nearest_baseline: f64,
    /// Direction from the scene's centre (where coverage applies).
    pub direction: Option<Direction>,
    /// Angle to the nearest training camera, degrees (where coverage applies).
    pub nearest_train_deg: Option<f64>,
    /// The codes of the problems naming this image.
    pub flags: Vec<&'static str>,
}

/// Coverage of the directions around the centre.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Coverage {
    /// The centre the directions are taken from, loader frame.
    pub centre: [f64; 3],
    /// Half-angle of the largest cone (inside the cameras' elevation band) with no training
    /// camera, degrees.
    pub largest_gap_deg: f64,
    /// Its axis.
    pub gap_direction: Direction,
    /// Median angle between neighbouring training cameras, degrees.
    pub spacing_deg: f64,
}

/// The capture's overall geometry.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Geometry {
    /// Median distance between neighbouring cameras, scene units.
    pub median_baseline: f64,
    /// Scene-wide near and far bounds.
    pub near: f64,
    /// See `near`.
    pub far: f64,
    /// Images taller than wide, and wider than tall (or square).
    pub portrait: usize,
    /// See `portrait`.
    pub landscape: usize,
    /// Largest relative difference of the focal length (over the width) from the median.
    pub focal_spread: f64,
}

/// Everything the check found.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    /// Views in the dataset.
    pub images: usize,
    /// Training views.
    pub train: usize,
    /// Held-out views.
    pub test: usize,
    /// One entry per view.
    pub per_image: Vec<ImageReport>,
    /// Image files the model does not register (COLMAP).
    pub unregistered: Vec<String>,
    /// Cameras no image uses (COLMAP).
    pub unused_cameras: Vec<u32>,
    /// Directions around the centre, where they apply.
    pub coverage: Option<Coverage>,
    /// Baselines, bounds, orientation, focal lengths.
    pub geometry: Geometry,
    /// The radial residual fit of undistorted cameras (COLMAP, when measurable).
    pub distortion: Option<DistortionFit>,
    /// The findings, warnings first.
    pub problems: Vec<Problem>,
}

/// [`RadialFit`] for the report.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DistortionFit {
    /// The fitted radial residual at the corners, pixels.
    pub corner_px: f64,
    /// The share of the radial residual variance it explains.
    pub explained: f64,
    /// Observations fitted.
    pub points: usize,
}

impl Report {
    /// Whether nothing worse than information was found.
    pub fn is_clean(&self) -> bool {
        self.problems.iter().all(|p| p.severity == Severity::Info)
    }

    /// The problem with `code`, if found.
    pub fn problem(&self, code: &str) -> Option<&Problem> {
        self.problems.iter().find(|p| p.code == code)
    }
}

fn median(v: impl IntoIterator<Item = f64>) -> f64 {
    layout::median_of(&v.into_iter().filter(|x| x.is_finite()).collect::<Vec<_>>())
}

fn list(names: &[String]) -> String {
    const SHOWN: usize = 12;
    let mut s = names
        .iter()
        .take(SHOWN)
        .cloned()
        .collect::<Vec<_>>()
        .join(",");
    if names.len() > SHOWN {
        s.push_str(&format!(",... ({} in all)", names.len()));
    }
    s
}

/// Checks a capture.
pub fn check(input: &CheckInput<'_>, options: &CheckOptions) -> Report {
    let data = input.data;
    let n = data.views.len();
    let is_train: Vec<bool> = (0..n).map(|i| input.train.contains(&i)).collect();
    let pixels: Vec<Option<PixelStats>> = (0..n)
        .into_par_iter()
        .map(|i| data.images.get(i).map(pixel_stats))
        .collect();
    let sharp_median = median(pixels.iter().flatten().map(|p| p.sharpness));
    let lum_median = median(pixels.iter().flatten().map(|p| p.luminance));
    let chroma_median = [0, 1].map(|c| median(pixels.iter().flatten().map(|p| p.chroma[c])));
    let (reproj, radial) = match &input.colmap {
        Some(c) => reprojection(c.model, c.model_dir),
        None => (BTreeMap::new(), None),
    };
    let colmap_name = |i: usize| -> Option<String> {
        let c = input.colmap.as_ref()?;
        let rel = data.views[i].path.strip_prefix(c.images_dir).ok()?;
        Some(rel.to_string_lossy().replace('\\', "/"))
    };
    // Exposure on the same scene points where the model has them (content-independent),
    // else from the mean luminance.
    let by_points = match &input.colmap {
        Some(c) if !data.images.is_empty() => {
            let index: BTreeMap<String, usize> = (0..n)
                .filter_map(|i| colmap_name(i).map(|m| (m, i)))
                .collect();
            let cameras: BTreeMap<&str, u64> = c
                .model
                .images
                .values()
                .filter_map(|im| {
                    Some((im.name.as_str(), c.model.cameras.get(&im.camera_id)?.width))
                })
                .collect();
            point_exposure(c.model, |name| {
                let &i = index.get(name)?;
                let scale = f64::from(data.views[i].intrinsics.width) / *cameras.get(name)? as f64;
                Some((&data.images[i], scale))
            })
        }
        _ => BTreeMap::new(),
    };
    let poses: Vec<_> = data.views.iter().map(|v| v.c2w).collect();
    let around = if input.around_centre {
        layout(&poses, &is_train)
    } else {
        None
    };
    let neighbours = nearest_neighbours(&poses);
    let median_baseline = median(neighbours.iter().map(|n| n.0));

    let mut per_image: Vec<ImageReport> = (0..n)
        .map(|i| {
            let v = &data.views[i];
            let p = pixels[i];
            let name = colmap_name(i);
            let r = name.as_ref().and_then(|n| reproj.get(n).copied());
            let exposure_mean = p.map(|p| (p.luminance / lum_median).log2());
            let exposure_points = name.as_ref().and_then(|n| by_points.get(n).copied());
            ImageReport {
                name: input.names[i].clone(),
                split: if is_train[i] { "train" } else { "test" },
                width: v.intrinsics.width,
                height: v.intrinsics.height,
                sharpness: p.map(|p| p.sharpness),
                sharpness_ratio: p.map(|p| p.sharpness / sharp_median),
                exposure_stops: exposure_points.or(exposure_mean),
                exposure_mean,
                exposure_points,
                white_balance: p.map(|p| {
                    [
                        p.chroma[0] - chroma_median[0],
                        p.chroma[1] - chroma_median[1],
                    ]
                }),
                reprojection_mean: r.map(|r| r.mean),
                reprojection_max: r.map(|r| r.max),
                points: r.map(|r| r.points),
                mean_track: r.map(|r| r.mean_track),
                nearest_baseline: neighbours[i].0,
                direction: around.as_ref().map(|l| l.directions[i]),
                nearest_train_deg: around.as_ref().map(|l| l.nearest_train_angle[i]),
                flags: Vec::new(),
            }
        })
        .collect();

    let mut problems = Vec::new();
    let add = |problems: &mut Vec<Problem>,
               code,
               severity,
               images: Vec<String>,
               message: String,
               advice: String| {
        problems.push(Problem {
            code,
            severity,
            images,
            message,
            advice,
        });
    };
    let names_where = |f: &dyn Fn(&ImageReport) -> bool| -> Vec<String> {
        per_image
            .iter()
            .filter(|r| f(r))
            .map(|r| r.name.clone())
            .collect()
    };

    // Registration (COLMAP).
    let (unregistered_files, unused) = match &input.colmap {
        Some(c) => (unregistered(c.model, c.images_dir), unused_cameras(c.model)),
        None => (Vec::new(), Vec::new()),
    };
    if !unregistered_files.is_empty() {
        add(
            &mut problems,
            "unregistered",
            Severity::Warning,
            unregistered_files.clone(),
            format!(
                "{} image(s) in the images folder are not in the COLMAP model: {}",
                unregistered_files.len(),
                list(&unregistered_files)
            ),
            "COLMAP could not register them, so they are not used: re-run the mapper with more overlap between neighbouring photos, or remove them".into(),
        );
    }
    if !unused.is_empty() {
        let ids: Vec<String> = unused.iter().map(u32::to_string).collect();
        add(
            &mut problems,
            "unused_cameras",
            Severity::Info,
            Vec::new(),
            format!(
                "{} camera(s) of the model are used by no image: {}",
                unused.len(),
                ids.join(", ")
            ),
            "harmless: left over from images COLMAP dropped".into(),
        );
    }
    // Reprojection outliers.
    let reproj_median = median(per_image.iter().filter_map(|r| r.reprojection_mean));
    let limit = (options.reprojection_factor * reproj_median).max(options.reprojection_min_px);
    let outliers = names_where(&|r| r.reprojection_mean.is_some_and(|m| m > limit));
    if !outliers.is_empty() {
        add(
            &mut problems,
            "reprojection",
            Severity::Warning,
            outliers.clone(),
            format!(
                "{} image(s) reproject the sparse points badly (mean error above {limit:.2} px; the capture's median is {reproj_median:.2} px): {}",
                outliers.len(),
                list(&outliers)
            ),
            format!(
                "their poses are doubtful: drop them (--exclude {}) or re-run COLMAP's bundle adjustment",
                list(&outliers)
            ),
        );
    }
    // Blur.
    let blurred = names_where(&|r| r.sharpness_ratio.is_some_and(|s| s < options.blur_ratio));
    if !blurred.is_empty() {
        add(
            &mut problems,
            "blurred",
            Severity::Warning,
            blurred.clone(),
            format!(
                "{} image(s) are blurred (sharpness below {:.0}% of the capture's median): {}",
                blurred.len(),
                100.0 * options.blur_ratio,
                list(&blurred)
            ),
            format!(
                "drop these {} frames: --exclude {}",
                blurred.len(),
                list(&blurred)
            ),
        );
    }
    // Exposure and white balance.
    let exposure = names_where(&|r| {
        let t = options.exposure_stops;
        let measures: Vec<f64> = [r.exposure_mean, r.exposure_points]
            .into_iter()
            .flatten()
            .collect();
        !measures.is_empty()
            && (measures.iter().all(|&m| m > t) || measures.iter().all(|&m| m < -t))
    });
    if !exposure.is_empty() {
        let worst = per_image
            .iter()
            .filter(|r| exposure.contains(&r.name))
            .filter_map(|r| r.exposure_stops)
            .fold(0.0f64, |m, s| if s.abs() > m.abs() { s } else { m });
        add(
            &mut problems,
            "exposure",
            Severity::Warning,
            exposure.clone(),
            format!(
                "{} image(s) are exposed more than {} stop(s) away from the others (worst {worst:+.1} stops): {}",
                exposure.len(),
                options.exposure_stops,
                list(&exposure)
            ),
            format!(
                "lock the exposure when shooting; train with appearance codes (`--set appearance=16`, the fast preset's default for photos), or drop them: --exclude {}",
                list(&exposure)
            ),
        );
    }
    // Points that look different here than everywhere else while the image as a whole does
    // not: the image sees other points than the model thinks (a mis-registered view: COLMAP
    // flips views of near-symmetric objects), or a strong reflection.
    let inconsistent = names_where(&|r| {
        matches!((r.exposure_points, r.exposure_mean), (Some(p), Some(m))
            if p.abs() > options.inconsistent_stops && m.abs() <= options.exposure_stops)
    });
    if !inconsistent.is_empty() {
        add(
            &mut problems,
            "inconsistent_points",
            Severity::Warning,
            inconsistent.clone(),
            format!(
                "{} image(s) see the sparse points more than {} stops brighter or darker than the other images do, while their overall exposure is normal: {}",
                inconsistent.len(),
                options.inconsistent_stops,
                list(&inconsistent)
            ),
            format!(
                "their poses are likely wrong (COLMAP can register a view of a near-symmetric object from the opposite side): drop them (--exclude {}) or re-run the mapper",
                list(&inconsistent)
            ),
        );
    }
    let balance = names_where(&|r| {
        r.white_balance
            .is_some_and(|w| w.iter().any(|c| c.abs() > options.white_balance))
    });
    if !balance.is_empty() {
        add(
            &mut problems,
            "white_balance",
            Severity::Warning,
            balance.clone(),
            format!(
                "{} image(s) have a white balance far from the others': {}",
                balance.len(),
                list(&balance)
            ),
            format!(
                "lock the white balance when shooting; appearance codes absorb some of it; or drop them: --exclude {}",
                list(&balance)
            ),
        );
    }
    // Coverage.
    let coverage = around.as_ref().map(|l| Coverage {
        centre: [l.centre.x, l.centre.y, l.centre.z],
        largest_gap_deg: l.largest_gap.0,
        gap_direction: l.largest_gap.1,
        spacing_deg: l.spacing,
    });
    if let Some(c) = &coverage {
        if c.largest_gap_deg > options.gap_deg.max(3.0 * c.spacing_deg) {
            add(
                &mut problems,
                "coverage_gap",
                Severity::Warning,
                Vec::new(),
                format!(
                    "no training camera within {:.0} degrees of the direction at azimuth {:.0}, elevation {:.0} from the scene's centre (cameras are {:.0} degrees apart elsewhere)",
                    c.largest_gap_deg,
                    c.gap_direction.azimuth,
                    c.gap_direction.elevation,
                    c.spacing_deg
                ),
                format!(
                    "re-shoot that side of the scene (around azimuth {:.0}): what the cameras never saw will be a guess, full of floaters",
                    c.gap_direction.azimuth
                ),
            );
        }
        let far_limit = options.far_deg.max(3.0 * c.spacing_deg);
        let far = names_where(&|r| {
            r.split == "test" && r.nearest_train_deg.is_some_and(|a| a > far_limit)
        });
        if !far.is_empty() {
            add(
                &mut problems,
                "far_test_views",
                Severity::Warning,
                far.clone(),
                format!(
                    "{} held-out view(s) are more than {far_limit:.0} degrees from every training view: {}",
                    far.len(),
                    list(&far)
                ),
                "their scores will be low and say little about the model: hold out views between training views, or add photos near them".into(),
            );
        }
    }
    // Orientation.
    let portrait = per_image.iter().filter(|r| r.height > r.width).count();
    let landscape = n - portrait;
    let minority_portrait = portrait > 0 && portrait * 4 <= n;
    let minority_landscape = landscape > 0 && landscape * 4 <= n;
    if minority_portrait || minority_landscape {
        let odd = names_where(&|r| (r.height > r.width) == minority_portrait);
        add(
            &mut problems,
            "orientation_mix",
            Severity::Warning,
            odd.clone(),
            format!(
                "{} of {n} images are {} among {} ones: {}",
                odd.len(),
                if minority_portrait {
                    "portrait"
                } else {
                    "landscape"
                },
                if minority_portrait {
                    "landscape"
                } else {
                    "portrait"
                },
                list(&odd)
            ),
            format!(
                "an image rotated on export (EXIF) with its camera's size swapped? Check that they look upright and that the camera matches, or drop them: --exclude {}",
                list(&odd)
            ),
        );
    }
    let rotated: Vec<String> = (0..n)
        .filter(|&i| exif_rotated(&data.views[i].path))
        .map(|i| input.names[i].clone())
        .collect();
    if !rotated.is_empty() {
        add(
            &mut problems,
            "exif_rotation",
            Severity::Info,
            rotated.clone(),
            format!("{} image(s) carry an EXIF rotation, which nerf-rs (as COLMAP) ignores: {}", rotated.len(), list(&rotated)),
            "fine if COLMAP saw the same stored pixels; if they were rotated on export after COLMAP ran, re-export them upright".into(),
        );
    }
    // Baselines: near-duplicate frames.
    let duplicates: Vec<String> = (0..n)
        .filter(|&i| neighbours[i].0 < 0.02 * median_baseline && neighbours[i].1 < 2.0)
        .map(|i| input.names[i].clone())
        .collect();
    if !duplicates.is_empty() {
        add(
            &mut problems,
            "near_duplicates",
            Severity::Info,
            duplicates.clone(),
            format!(
                "{} frame(s) have a neighbour at nearly the same pose (a paused video?): {}",
                duplicates.len(),
                list(&duplicates)
            ),
            "they add time, not information: keeping one of each pair is enough".into(),
        );
    }
    // Focal lengths.
    let focal: Vec<f64> = data
        .views
        .iter()
        .map(|v| v.intrinsics.fx / f64::from(v.intrinsics.width.max(1)))
        .collect();
    let focal_median = median(focal.iter().copied());
    let focal_spread = focal
        .iter()
        .map(|f| (f / focal_median - 1.0).abs())
        .fold(0.0, f64::max);
    if focal_spread > 0.1 {
        add(
            &mut problems,
            "focal_mix",
            Severity::Info,
            Vec::new(),
            format!("the focal length changes by up to {:.0}% between images (zoom)", 100.0 * focal_spread),
            "fine when each image has its own calibrated camera; a shared camera would be wrong for some".into(),
        );
    }
    // Leftover distortion.
    let distortion = radial.map(|r| DistortionFit {
        corner_px: r.corner_px,
        explained: r.explained,
        points: r.points,
    });
    if let Some(d) =
        distortion.filter(|d| d.corner_px.abs() > options.distortion_px && d.explained >= 0.25)
    {
        add(
            &mut problems,
            "distortion_left",
            Severity::Warning,
            Vec::new(),
            format!(
                "the reprojection residuals of the undistorted (pinhole) cameras grow with the radius as lens distortion does: {:.1} px at the corners, {:.0}% of the radial residual",
                d.corner_px,
                100.0 * d.explained
            ),
            "the images are not undistorted: run COLMAP's image_undistorter, or keep a SIMPLE_RADIAL/OPENCV camera model".into(),
        );
    }
    problems.sort_by_key(|p| std::cmp::Reverse(p.severity));
    for p in &problems {
        for r in per_image.iter_mut().filter(|r| p.images.contains(&r.name)) {
            r.flags.push(p.code);
        }
    }
    Report {
        images: n,
        train: input.train.len(),
        test: input.test.len(),
        per_image,
        unregistered: unregistered_files,
        unused_cameras: unused,
        coverage,
        geometry: Geometry {
            median_baseline,
            near: data.near,
            far: data.far,
            portrait,
            landscape,
            focal_spread,
        },
        distortion,
        problems,
    }
}

/// Whether the image file carries an EXIF orientation other than upright.
fn exif_rotated(path: &Path) -> bool {
    use image::ImageDecoder;
    let Ok(reader) = image::ImageReader::open(path).and_then(|r| r.with_guessed_format()) else {
        return false;
    };
    let Ok(mut decoder) = reader.into_decoder() else {
        return false;
    };
    decoder
        .orientation()
        .is_ok_and(|o| o != image::metadata::Orientation::NoTransforms)
}
