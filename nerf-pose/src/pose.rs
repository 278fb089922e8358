//! Rigid camera poses as two newtypes that cannot be confused: [`WorldToCamera`] and
//! [`CameraToWorld`], converted only through `inverse()`.

use nalgebra::{
    Isometry3, Matrix3, Matrix4, Point3, Rotation3, Translation3, Unit, UnitQuaternion, Vector3,
    Vector4,
};

use crate::PoseError;
use crate::quaternion::{
    check_finite_matrix, orthonormality_error, project_to_rotation, unit_quaternion_from_colmap,
};

/// Default tolerance on `|R^T R - I|` when a 4x4 matrix is read as a rigid transform: loose
/// enough for poses stored as 32-bit floats (Blender's `transform_matrix`), tight enough to
/// reject scaled or sheared matrices.
pub const DEFAULT_RIGID_TOLERANCE: f64 = 1e-4;

/// How the rotation block of a checked 4x4 matrix becomes a rotation.
#[derive(Clone, Copy)]
enum Projection {
    /// The quaternion of the block as given (it is orthonormal to within the tolerance).
    AsGiven,
    /// The rotation nearest to the block (SVD).
    Nearest,
}

/// Reads a homogeneous 4x4 matrix as a rigid transform: finite, bottom row `[0 0 0 1]` and an
/// orthonormal, positive-determinant rotation block, each within `tolerance`.
fn isometry_from_matrix(
    m: &Matrix4<f64>,
    tolerance: f64,
    projection: Projection,
) -> Result<Isometry3<f64>, PoseError> {
    check_finite_matrix(m, "4x4 pose matrix")?;
    let bottom: Vector4<f64> = m.row(3).transpose();
    if (bottom - Vector4::new(0.0, 0.0, 0.0, 1.0)).amax() > tolerance {
        return Err(PoseError::BadBottomRow {
            row: [bottom[0], bottom[1], bottom[2], bottom[3]],
        });
    }
    let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    let det = r.determinant();
    if det <= 0.0 {
        return Err(PoseError::Reflection { det });
    }
    let error = orthonormality_error(&r);
    let not_orthonormal = PoseError::NotOrthonormal { error, tolerance };
    if error.is_nan() || error > tolerance {
        return Err(not_orthonormal);
    }
    let rotation = match projection {
        Projection::AsGiven => Rotation3::from_matrix_unchecked(r),
        Projection::Nearest => project_to_rotation(&r).ok_or(not_orthonormal)?,
    };
    let t: Vector3<f64> = m.fixed_view::<3, 1>(0, 3).into_owned();
    Ok(Isometry3::from_parts(
        Translation3::from(t),
        UnitQuaternion::from_rotation_matrix(&rotation),
    ))
}

/// The parts both pose newtypes share: construction from an isometry or a checked 4x4 matrix,
/// and access to the rotation, translation and matrix.
macro_rules! rigid_newtype_common {
    ($name:ident) => {
        impl $name {
            /// Wraps an isometry that already maps in this type's direction.
            pub fn from_isometry(isometry: Isometry3<f64>) -> Self {
                Self(isometry)
            }

            /// Builds the pose from a rotation and a translation (`x -> R x + t`).
            pub fn from_parts(rotation: UnitQuaternion<f64>, translation: Vector3<f64>) -> Self {
                Self(Isometry3::from_parts(
                    Translation3::from(translation),
                    rotation,
                ))
            }

            /// Reads a homogeneous matrix `[R | t; 0 0 0 1]`, checking that it is finite, that
            /// its bottom row is `[0 0 0 1]` and that `R` is a rotation within `tolerance`
            /// (`|R^T R - I| <= tolerance`, `det R > 0`).
            ///
            /// # Errors
            /// [`PoseError::NonFiniteMatrix`], [`PoseError::BadBottomRow`],
            /// [`PoseError::Reflection`] or [`PoseError::NotOrthonormal`].
            pub fn try_from_matrix(m: &Matrix4<f64>, tolerance: f64) -> Result<Self, PoseError> {
                isometry_from_matrix(m, tolerance, Projection::AsGiven).map(Self)
            }

            /// Like [`Self::try_from_matrix`], but accepts a rotation block up to `max_error`
            /// away from orthonormal (`|R^T R - I|`) and replaces it by the nearest rotation
            /// (SVD). For poses that drifted through rounding or 32-bit storage.
            ///
            /// # Errors
            /// As [`Self::try_from_matrix`].
            pub fn from_matrix_reorthonormalized(
                m: &Matrix4<f64>,
                max_error: f64,
            ) -> Result<Self, PoseError> {
                isometry_from_matrix(m, max_error, Projection::Nearest).map(Self)
            }

            /// The homogeneous matrix `[R | t; 0 0 0 1]`.
            pub fn to_matrix(&self) -> Matrix4<f64> {
                self.0.to_homogeneous()
            }

            /// The underlying isometry.
            pub fn isometry(&self) -> &Isometry3<f64> {
                &self.0
            }

            /// The rotation part `R`.
            pub fn rotation(&self) -> UnitQuaternion<f64> {
                self.0.rotation
            }

            /// The rotation part as a 3x3 matrix.
            pub fn rotation_matrix(&self) -> Matrix3<f64> {
                self.0.rotation.to_rotation_matrix().into_inner()
            }

            /// The translation part `t`.
            pub fn translation(&self) -> Vector3<f64> {
                self.0.translation.vector
            }

            /// Whether every number in the pose is finite.
            pub fn is_finite(&self) -> bool {
                self.0.translation.vector.iter().all(|v| v.is_finite())
                    && self.0.rotation.coords.iter().all(|v| v.is_finite())
            }
        }
    };
}

/// A world-to-camera transform (`x_cam = R x_world + t`), as COLMAP stores it.
///
/// Its camera centre is `-R^T t`. Turn it into a [`CameraToWorld`] only with
/// [`WorldToCamera::inverse`]. The axis convention of the camera frame is the caller's (COLMAP:
/// OpenCV, see [`crate::CameraAxes`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorldToCamera(Isometry3<f64>);

/// A camera-to-world transform (`x_world = R x_cam + t`): the columns of `R` are the camera's
/// axes in the world, and `t` is the camera centre.
///
/// Inside nerf-rs the camera frame uses OpenGL axes (NeRF/Blender: `-z` forward, `+y` up); the
/// direction helpers ([`Self::forward`], [`Self::up`], [`Self::right`]) assume them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraToWorld(Isometry3<f64>);

rigid_newtype_common!(WorldToCamera);
rigid_newtype_common!(CameraToWorld);

impl WorldToCamera {
    /// A world-to-camera pose from COLMAP's `images.txt` fields: the quaternion
    /// `(qw, qx, qy, qz)` (normalised here) and the translation `(tx, ty, tz)`.
    ///
    /// # Errors
    /// The quaternion errors of [`crate::unit_quaternion_from_colmap`], and
    /// [`PoseError::NonFinite`] for a non-finite translation.
    pub fn from_colmap(q: [f64; 4], t: [f64; 3]) -> Result<Self, PoseError> {
        let rotation = unit_quaternion_from_colmap(q[0], q[1], q[2], q[3])?;
        if t.iter().any(|v| !v.is_finite()) {
            return Err(PoseError::NonFinite {
                what: "translation",
            });
        }
        Ok(Self::from_parts(rotation, Vector3::from(t)))
    }

    /// The camera-to-world transform: `(R^T, -R^T t)`. The one place where the direction of a
    /// pose changes.
    pub fn inverse(&self) -> CameraToWorld {
        CameraToWorld(self.0.inverse())
    }

    /// The camera centre in world coordinates, `-R^T t`.
    pub fn camera_centre(&self) -> Point3<f64> {
        Point3::from(-(self.0.rotation.inverse() * self.0.translation.vector))
    }

    /// Maps a world point into the camera frame.
    pub fn world_to_camera(&self, p: &Point3<f64>) -> Point3<f64> {
        self.0.transform_point(p)
    }
}

impl CameraToWorld {
    /// The world-to-camera transform: `(R^T, -R^T t)`.
    pub fn inverse(&self) -> WorldToCamera {
        WorldToCamera(self.0.inverse())
    }

    /// The camera centre in world coordinates (the translation).
    pub fn position(&self) -> Point3<f64> {
        Point3::from(self.0.translation.vector)
    }

    /// The same orientation moved to `position`.
    pub fn with_position(&self, position: Point3<f64>) -> Self {
        Self::from_parts(self.0.rotation, position.coords)
    }

    /// The view direction in the world, the camera's `-z` axis (OpenGL axes).
    pub fn forward(&self) -> Unit<Vector3<f64>> {
        Unit::new_unchecked(self.0.rotation * -Vector3::z())
    }

    /// The camera's up direction in the world, its `+y` axis (OpenGL axes).
    pub fn up(&self) -> Unit<Vector3<f64>> {
        Unit::new_unchecked(self.0.rotation * Vector3::y())
    }

    /// The camera's right direction in the world, its `+x` axis: `forward x up`.
    pub fn right(&self) -> Unit<Vector3<f64>> {
        Unit::new_unchecked(self.0.rotation * Vector3::x())
    }

    /// Maps a camera-frame point into the world.
    pub fn camera_to_world(&self, p: &Point3<f64>) -> Point3<f64> {
        self.0.transform_point(p)
    }

    /// Rotates a camera-frame direction into the world.
    pub fn direction_to_world(&self, d: &Vector3<f64>) -> Vector3<f64> {
        self.0.rotation * d
    }
}
