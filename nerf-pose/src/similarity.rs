//! Similarity transforms (`x -> s R x + t`) of points and poses, and Umeyama's alignment.

use nalgebra::{Matrix3, Point3, UnitQuaternion, Vector3};

use crate::quaternion::project_to_rotation;
use crate::vector::check_positive;
use crate::{CameraToWorld, PoseError};

/// A similarity transform `x -> scale * R x + t` of the world: how a scene is recentred,
/// rotated and rescaled, or how one reconstruction maps onto another.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Similarity {
    /// The uniform scale `s`, positive.
    pub scale: f64,
    /// The rotation `R`.
    pub rotation: UnitQuaternion<f64>,
    /// The translation `t`, applied after scaling and rotating.
    pub translation: Vector3<f64>,
}

impl Similarity {
    /// The identity transform.
    pub fn identity() -> Self {
        Self {
            scale: 1.0,
            rotation: UnitQuaternion::identity(),
            translation: Vector3::zeros(),
        }
    }

    /// `x -> x + t`.
    pub fn translation(t: Vector3<f64>) -> Self {
        Self {
            translation: t,
            ..Self::identity()
        }
    }

    /// `x -> R x`.
    pub fn rotation(rotation: UnitQuaternion<f64>) -> Self {
        Self {
            rotation,
            ..Self::identity()
        }
    }

    /// `x -> s x`.
    ///
    /// # Errors
    /// [`PoseError::InvalidParameter`] unless `scale` is finite and positive.
    pub fn scaling(scale: f64) -> Result<Self, PoseError> {
        Ok(Self {
            scale: check_positive(scale, "similarity scale")?,
            ..Self::identity()
        })
    }

    /// Maps a world point.
    pub fn apply_point(&self, p: &Point3<f64>) -> Point3<f64> {
        Point3::from(self.scale * (self.rotation * p.coords) + self.translation)
    }

    /// Maps a camera: its centre moves as a point, its axes rotate by `R` (they stay unit).
    pub fn apply_pose(&self, c2w: &CameraToWorld) -> CameraToWorld {
        CameraToWorld::from_parts(
            self.rotation * c2w.rotation(),
            self.apply_point(&c2w.position()).coords,
        )
    }

    /// `self` after `first`: `x -> self(first(x))`.
    pub fn after(&self, first: &Similarity) -> Similarity {
        Similarity {
            scale: self.scale * first.scale,
            rotation: self.rotation * first.rotation,
            translation: self.scale * (self.rotation * first.translation) + self.translation,
        }
    }

    /// The inverse transform.
    pub fn inverse(&self) -> Similarity {
        let rotation = self.rotation.inverse();
        Similarity {
            scale: 1.0 / self.scale,
            rotation,
            translation: -(rotation * self.translation) / self.scale,
        }
    }
}

/// The similarity that best maps `source[i]` onto `target[i]` in the least-squares sense
/// (Umeyama 1991): minimises `sum |target_i - (s R source_i + t)|^2`. Used to compare a
/// COLMAP reconstruction with ground-truth camera centres.
///
/// # Errors
/// [`PoseError::LengthMismatch`], [`PoseError::TooFew`] (fewer than 3 pairs),
/// [`PoseError::NonFinite`] and [`PoseError::DegeneratePoints`] when the source points are
/// coincident or collinear (the rotation about their line is then undetermined).
///
/// ```
/// use approx::assert_relative_eq;
/// use nalgebra::{Point3, UnitQuaternion, Vector3};
/// use nerf_pose::{Similarity, umeyama};
/// let truth = Similarity {
///     scale: 2.5,
///     rotation: UnitQuaternion::from_euler_angles(0.1, -0.4, 1.2),
///     translation: Vector3::new(1.0, -2.0, 3.0),
/// };
/// let src = [Point3::new(0.0, 0.0, 0.0), Point3::new(1.0, 0.0, 0.0), Point3::new(0.0, 2.0, 0.0), Point3::new(0.0, 0.0, 3.0)];
/// let dst: Vec<_> = src.iter().map(|p| truth.apply_point(p)).collect();
/// let found = umeyama(&src, &dst).unwrap();
/// assert_relative_eq!(found.scale, 2.5, epsilon = 1e-12);
/// assert_relative_eq!(found.translation, truth.translation, epsilon = 1e-12);
/// ```
pub fn umeyama(source: &[Point3<f64>], target: &[Point3<f64>]) -> Result<Similarity, PoseError> {
    if source.len() != target.len() {
        return Err(PoseError::LengthMismatch {
            source_len: source.len(),
            target_len: target.len(),
        });
    }
    let n = source.len();
    if n < 3 {
        return Err(PoseError::TooFew {
            what: "point pairs for a similarity",
            needed: 3,
            got: n,
        });
    }
    if !source
        .iter()
        .chain(target)
        .all(|p| p.iter().all(|c| c.is_finite()))
    {
        return Err(PoseError::NonFinite {
            what: "alignment points",
        });
    }
    let inv_n = 1.0 / n as f64;
    let mean_s = source.iter().fold(Vector3::zeros(), |a, p| a + p.coords) * inv_n;
    let mean_t = target.iter().fold(Vector3::zeros(), |a, p| a + p.coords) * inv_n;
    let mut cov = Matrix3::zeros();
    let mut var_s = 0.0;
    for (s, t) in source.iter().zip(target) {
        let ds = s.coords - mean_s;
        let dt = t.coords - mean_t;
        cov += dt * ds.transpose();
        var_s += ds.norm_squared();
    }
    cov *= inv_n;
    var_s *= inv_n;
    let degenerate = PoseError::DegeneratePoints {
        what: "source points",
    };
    if !var_s.is_finite() || var_s <= 0.0 {
        return Err(degenerate);
    }
    let svd = cov.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Err(degenerate);
    };
    let sv = svd.singular_values;
    // The second singular value vanishes when either set is collinear.
    let mut sorted = [sv[0], sv[1], sv[2]];
    sorted.sort_by(|a, b| b.total_cmp(a));
    if sorted[1].is_nan() || sorted[1] <= sorted[0] * 1e-10 {
        return Err(degenerate);
    }
    let d = if (u * v_t).determinant() < 0.0 {
        -1.0
    } else {
        1.0
    };
    // The sign flip goes on the smallest singular value.
    let smallest = (0..3).min_by(|&a, &b| sv[a].total_cmp(&sv[b])).unwrap_or(2);
    let mut s_diag = Vector3::new(1.0, 1.0, 1.0);
    s_diag[smallest] = d;
    let r = u * Matrix3::from_diagonal(&s_diag) * v_t;
    let scale = sv.dot(&s_diag) / var_s;
    let rotation = project_to_rotation(&r).ok_or(degenerate)?;
    let rotation = UnitQuaternion::from_rotation_matrix(&rotation);
    let translation = mean_t - scale * (rotation * mean_s);
    Ok(Similarity {
        scale,
        rotation,
        translation,
    })
}

/// A similarity fitted with outliers set aside, and which pairs were kept.
#[derive(Debug, Clone, PartialEq)]
pub struct RobustFit {
    /// The similarity fitted to the inliers.
    pub similarity: Similarity,
    /// `inliers[i]` says whether pair `i` was used in the final fit.
    pub inliers: Vec<bool>,
}

/// [`umeyama`] made robust to gross outliers (a mis-registered camera): fit all pairs, then
/// repeatedly refit on the pairs whose residual is at most `factor` times the median
/// residual (and at least `min_residual`), until the inlier set stops changing.
///
/// # Errors
/// As [`umeyama`]; [`PoseError::TooFew`] when fewer than 3 inliers remain.
pub fn umeyama_robust(
    source: &[Point3<f64>],
    target: &[Point3<f64>],
    factor: f64,
    min_residual: f64,
) -> Result<RobustFit, PoseError> {
    let mut inliers = vec![true; source.len()];
    let mut fit = umeyama(source, target)?;
    for _ in 0..20 {
        let residuals: Vec<f64> = source
            .iter()
            .zip(target)
            .map(|(s, t)| (fit.apply_point(s) - t).norm())
            .collect();
        let mut kept: Vec<f64> = residuals
            .iter()
            .zip(&inliers)
            .filter(|(_, keep)| **keep)
            .map(|(r, _)| *r)
            .collect();
        kept.sort_by(f64::total_cmp);
        let median = kept.get(kept.len() / 2).copied().unwrap_or(0.0);
        let limit = (factor * median).max(min_residual);
        let next: Vec<bool> = residuals.iter().map(|r| *r <= limit).collect();
        if next == inliers {
            break;
        }
        inliers = next;
        let (s, t): (Vec<_>, Vec<_>) = source
            .iter()
            .zip(target)
            .zip(&inliers)
            .filter(|(_, keep)| **keep)
            .map(|((s, t), _)| (*s, *t))
            .unzip();
        fit = umeyama(&s, &t)?;
    }
    Ok(RobustFit {
        similarity: fit,
        inliers,
    })
}
