//! How good are converted poses? Align them onto ground-truth cameras with a robust
//! similarity and report per-image rotation and centre errors.

use std::path::Path;

use nerf_pose::nalgebra::Point3;
use nerf_pose::{Similarity, umeyama_robust};
use serde::Serialize;

use crate::{ColmapError, NerfScene, TransformsJson};

/// One image's errors after alignment.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ImageError {
    /// The image name.
    pub name: String,
    /// Angle between the aligned and the true camera rotation, degrees.
    pub rotation_deg: f64,
    /// Distance between the aligned and the true camera centre, ground-truth units.
    pub centre: f64,
    /// Whether the robust fit kept it.
    pub inlier: bool,
}

/// The alignment of converted poses onto ground truth.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AlignmentReport {
    /// Scale, rotation (w, x, y, z) and translation of the fitted similarity.
    pub scale: f64,
    /// The fitted rotation as a COLMAP-order quaternion.
    pub rotation_wxyz: [f64; 4],
    /// The fitted translation.
    pub translation: [f64; 3],
    /// Mean distance of the true camera centres from the point they look at (the "camera
    /// radius").
    pub gt_radius: f64,
    /// Per image, in the scene's order.
    pub images: Vec<ImageError>,
    /// Over the inliers: max and median rotation error, degrees.
    pub max_rotation_deg: f64,
    /// Median rotation error over the inliers, degrees.
    pub median_rotation_deg: f64,
    /// Over the inliers: max centre error as a fraction of `gt_radius`.
    pub max_centre_fraction: f64,
    /// Ratio of the first frame's focal length to the ground truth's, minus one.
    pub focal_error: Option<f64>,
}

/// What `nerf colmap2nerf --compare` prints: the scale and inliers, the rotation and centre
/// errors, the focal error, and the outliers by name, one finding per line.
impl std::fmt::Display for AlignmentReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let outliers: Vec<String> = self
            .images
            .iter()
            .filter(|e| !e.inlier)
            .map(|e| {
                format!(
                    "{} ({:.1} deg, {:.3} units off)",
                    e.name, e.rotation_deg, e.centre
                )
            })
            .collect();
        writeln!(
            f,
            "scale {:.6}, {} of {} images inliers",
            self.scale,
            self.images.len() - outliers.len(),
            self.images.len()
        )?;
        write!(
            f,
            "  rotation error: max {:.3} deg, median {:.3} deg; centre error: max {:.3}% of the camera radius {:.3}",
            self.max_rotation_deg,
            self.median_rotation_deg,
            100.0 * self.max_centre_fraction,
            self.gt_radius
        )?;
        if let Some(e) = self.focal_error {
            write!(
                f,
                "\n  focal length: {:+.2}% against the ground truth",
                100.0 * e
            )?;
        }
        if !outliers.is_empty() {
            write!(
                f,
                "\n  outliers (probably mis-registered by COLMAP): {}",
                outliers.join(", ")
            )?;
        }
        Ok(())
    }
}

/// The stem of a path: `./train/r_25` and `r_25.jpg` both give `r_25`.
fn stem(path: &str) -> &str {
    let file = path.rsplit(['/', '\\']).next().unwrap_or(path);
    file.split_once('.').map_or(file, |(s, _)| s)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

/// Matches frames to `gt` by file stem, fits a similarity from converted camera centres to
/// true ones, setting aside images whose residual exceeds 5x the median (and 2.5% of the
/// camera radius), and reports each image's errors.
///
/// # Errors
/// [`ColmapError::Model`] naming `gt_path` when fewer than 3 frames match or a pose is bad.
pub fn compare_to_ground_truth(
    scene: &NerfScene,
    gt: &TransformsJson,
    gt_path: &Path,
) -> Result<AlignmentReport, ColmapError> {
    let fail = |message: String| ColmapError::Model {
        path: gt_path.to_path_buf(),
        message,
    };
    let mut ours = Vec::new();
    let mut truth = Vec::new();
    for frame in &scene.frames {
        if let Some(g) = gt
            .frames
            .iter()
            .find(|g| stem(&g.file_path) == stem(&frame.name))
        {
            ours.push(frame);
            truth.push(g.pose(gt_path)?);
        }
    }
    if ours.len() < 3 {
        return Err(fail(format!(
            "only {} frames match the ground truth by file name",
            ours.len()
        )));
    }
    let src: Vec<Point3<f64>> = ours.iter().map(|f| f.c2w.position()).collect();
    let dst: Vec<Point3<f64>> = truth.iter().map(|p| p.position()).collect();
    // The camera radius: mean distance from what the true cameras look at (their mean
    // centre for a forward-facing capture).
    let centre = nerf_pose::centre_of_attention(&truth)
        .or_else(|_| nerf_pose::mean_camera_centre(&truth))
        .map_err(|e| fail(format!("ground-truth poses: {e}")))?;
    let gt_radius = dst.iter().map(|p| (p - centre).norm()).sum::<f64>() / dst.len() as f64;
    let fit = umeyama_robust(&src, &dst, 5.0, 0.025 * gt_radius)
        .map_err(|e| fail(format!("alignment: {e}")))?;
    let s: &Similarity = &fit.similarity;
    let images: Vec<ImageError> = ours
        .iter()
        .zip(&truth)
        .zip(&fit.inliers)
        .map(|((f, t), &inlier)| {
            let aligned = s.apply_pose(&f.c2w);
            ImageError {
                name: f.name.clone(),
                rotation_deg: aligned.rotation().angle_to(&t.rotation()).to_degrees(),
                centre: (aligned.position() - t.position()).norm(),
                inlier,
            }
        })
        .collect();
    let kept: Vec<&ImageError> = images.iter().filter(|e| e.inlier).collect();
    let focal_error = match (gt.camera.camera_angle_x, ours.first()) {
        (Some(angle), Some(f)) => {
            let gt_fx = 0.5 * f64::from(f.intrinsics.width) / (0.5 * angle).tan();
            Some(f.intrinsics.fx / gt_fx - 1.0)
        }
        _ => None,
    };
    Ok(AlignmentReport {
        scale: s.scale,
        rotation_wxyz: nerf_pose::colmap_quaternion(&s.rotation),
        translation: [s.translation.x, s.translation.y, s.translation.z],
        gt_radius,
        max_rotation_deg: kept.iter().map(|e| e.rotation_deg).fold(0.0, f64::max),
        median_rotation_deg: median(kept.iter().map(|e| e.rotation_deg).collect()),
        max_centre_fraction: kept.iter().map(|e| e.centre).fold(0.0, f64::max) / gt_radius,
        images,
        focal_error,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn error(name: &str, rotation_deg: f64, inlier: bool) -> ImageError {
        ImageError {
            name: name.into(),
            rotation_deg,
            centre: 0.5,
            inlier,
        }
    }

    #[test]
    fn the_report_reads_one_finding_per_line_and_names_its_outliers() {
        let mut report = AlignmentReport {
            scale: 2.0,
            rotation_wxyz: [1.0, 0.0, 0.0, 0.0],
            translation: [0.0; 3],
            gt_radius: 4.0,
            images: vec![error("a.png", 0.1, true), error("b.png", 12.0, false)],
            max_rotation_deg: 12.0,
            median_rotation_deg: 6.05,
            max_centre_fraction: 0.125,
            focal_error: None,
        };
        let text = report.to_string();
        assert_eq!(text.lines().count(), 3, "{text}");
        assert!(
            text.starts_with("scale 2.000000, 1 of 2 images inliers"),
            "{text}"
        );
        assert!(
            text.contains("max 12.500% of the camera radius 4.000"),
            "{text}"
        );
        assert!(
            text.ends_with("COLMAP): b.png (12.0 deg, 0.500 units off)"),
            "{text}"
        );
        report.focal_error = Some(-0.0123);
        report.images[1].inlier = true;
        let text = report.to_string();
        assert!(
            text.ends_with("focal length: -1.23% against the ground truth"),
            "{text}"
        );
        assert!(!text.contains("outliers"), "{text}");
    }
}
