//! `transforms.json`, as the NeRF Blender scenes, instant-ngp and nerfstudio write and read it:
//! shared intrinsics at the top (`camera_angle_x`, `fl_x`, `fl_y`, `cx`, `cy`, `w`, `h`, `k1`,
//! `k2`, `p1`, `p2`), or per frame when the cameras differ; per frame `file_path` and a 4x4
//! camera-to-world `transform_matrix` with OpenGL axes.

use std::path::Path;

use nerf_pose::nalgebra::Matrix4;
use nerf_pose::{CameraToWorld, DEFAULT_RIGID_TOLERANCE};
use serde::{Deserialize, Serialize};

use crate::io::write_json;
use crate::{ColmapError, Intrinsics, NerfScene};

/// Intrinsics fields, at the top level or in a frame (all optional when reading).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CameraFields {
    /// Horizontal field of view in radians (Blender scenes give only this).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera_angle_x: Option<f64>,
    /// Vertical field of view in radians.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera_angle_y: Option<f64>,
    /// Focal length x, pixels.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fl_x: Option<f64>,
    /// Focal length y, pixels.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fl_y: Option<f64>,
    /// Principal point x, pixels.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cx: Option<f64>,
    /// Principal point y, pixels.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cy: Option<f64>,
    /// Width, pixels.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub w: Option<u32>,
    /// Height, pixels.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub h: Option<u32>,
    /// Radial distortion k1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub k1: Option<f64>,
    /// Radial distortion k2.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub k2: Option<f64>,
    /// Tangential distortion p1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p1: Option<f64>,
    /// Tangential distortion p2.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p2: Option<f64>,
    /// nerfstudio's camera model name (`OPENCV` or `PINHOLE`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera_model: Option<String>,
}

impl CameraFields {
    /// Every field of `k`, for a frame of its own.
    pub fn from_intrinsics(k: &Intrinsics) -> Self {
        Self {
            camera_angle_x: Some(k.angle_x()),
            camera_angle_y: Some(2.0 * (0.5 * f64::from(k.height) / k.fy).atan()),
            fl_x: Some(k.fx),
            fl_y: Some(k.fy),
            cx: Some(k.cx),
            cy: Some(k.cy),
            w: Some(k.width),
            h: Some(k.height),
            k1: Some(k.k1),
            k2: Some(k.k2),
            p1: Some(k.p1),
            p2: Some(k.p2),
            camera_model: Some(
                if k.is_distorted() {
                    "OPENCV"
                } else {
                    "PINHOLE"
                }
                .into(),
            ),
        }
    }
}

/// One frame of a `transforms.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TransformsFrame {
    /// Image path relative to the JSON file (Blender scenes omit the extension).
    pub file_path: String,
    /// Camera-to-world, OpenGL axes, row-major.
    pub transform_matrix: [[f64; 4]; 4],
    /// Per-frame intrinsics, when the cameras differ.
    #[serde(flatten)]
    pub camera: CameraFields,
    /// Near bound (nerf-rs extension).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub near: Option<f64>,
    /// Far bound (nerf-rs extension).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub far: Option<f64>,
}

/// A whole `transforms.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TransformsJson {
    /// Shared intrinsics.
    #[serde(flatten)]
    pub camera: CameraFields,
    /// instant-ngp's scene bound (a power of two).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub aabb_scale: Option<u32>,
    /// The frames.
    pub frames: Vec<TransformsFrame>,
    /// How nerf-rs made the file (conversion options and world transform).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub nerf_rs: Option<serde_json::Value>,
}

impl TransformsFrame {
    /// The frame's pose, checked (finite, rigid within [`DEFAULT_RIGID_TOLERANCE`],
    /// re-orthonormalised: Blender writes 32-bit floats).
    ///
    /// # Errors
    /// [`ColmapError::Model`] naming `source` and the frame.
    pub fn pose(&self, source: &Path) -> Result<CameraToWorld, ColmapError> {
        let m = Matrix4::from_fn(|r, c| self.transform_matrix[r][c]);
        CameraToWorld::from_matrix_reorthonormalized(&m, DEFAULT_RIGID_TOLERANCE).map_err(|e| {
            ColmapError::Model {
                path: source.to_path_buf(),
                message: format!("frame {}: transform_matrix: {e}", self.file_path),
            }
        })
    }
}

impl TransformsJson {
    /// Reads and parses a `transforms.json`.
    ///
    /// # Errors
    /// [`ColmapError::Io`], or [`ColmapError::Text`] with the line of a JSON error.
    pub fn read(path: &Path) -> Result<Self, ColmapError> {
        let text = std::fs::read(path).map_err(|e| ColmapError::io(path, e))?;
        Self::parse(&text, path)
    }

    /// Parses the bytes of a `transforms.json`; `path` only names the source in errors.
    ///
    /// # Errors
    /// [`ColmapError::Text`] with the line of a JSON error.
    pub fn parse(text: &[u8], path: &Path) -> Result<Self, ColmapError> {
        serde_json::from_slice(text).map_err(|e| {
            // Python's json module writes non-finite numbers as bare NaN / Infinity.
            let at = text
                .split(|&b| b == b'\n')
                .nth(e.line().saturating_sub(1))
                .and_then(|l| l.get(e.column().saturating_sub(1)..))
                .unwrap_or_default();
            let non_finite = [&b"NaN"[..], b"Infinity", b"-Infinity"]
                .iter()
                .any(|t| at.starts_with(t));
            let hint = if non_finite {
                " (a non-finite number: NaN and Infinity are not JSON)"
            } else {
                ""
            };
            ColmapError::Text {
                path: path.to_path_buf(),
                line: e.line(),
                message: format!("{e}{hint}"),
            }
        })
    }

    /// The intrinsics of `frame`: its own fields, else the file's, else `camera_angle_x`
    /// with the principal point at the centre; `image_size` (width, height) is used where
    /// neither gives `w` and `h`.
    ///
    /// # Errors
    /// [`ColmapError::Model`] naming `source` and the frame: no focal length, a focal length
    /// that is not finite and positive, a zero size, a non-finite principal point or
    /// distortion, a near/far pair that is not `0 <= near < far`.
    pub fn intrinsics(
        &self,
        frame: &TransformsFrame,
        image_size: (u32, u32),
        source: &Path,
    ) -> Result<Intrinsics, ColmapError> {
        let bad = |message: String| ColmapError::Model {
            path: source.to_path_buf(),
            message: format!("frame {:?}: {message}", frame.file_path),
        };
        let (f, t) = (&frame.camera, &self.camera);
        let pick = |a: Option<f64>, b: Option<f64>| a.or(b);
        let w = f.w.or(t.w).unwrap_or(image_size.0);
        let h = f.h.or(t.h).unwrap_or(image_size.1);
        if w == 0 || h == 0 {
            return Err(bad(format!("image size {w}x{h} is empty")));
        }
        let fx = match (
            pick(f.fl_x, t.fl_x),
            pick(f.camera_angle_x, t.camera_angle_x),
        ) {
            (Some(fx), _) => fx,
            (None, Some(angle)) if angle > 0.0 && angle < std::f64::consts::PI => {
                0.5 * f64::from(w) / (0.5 * angle).tan()
            }
            (None, Some(angle)) => {
                return Err(bad(format!(
                    "camera_angle_x {angle} is not an angle in (0, pi)"
                )));
            }
            (None, None) => return Err(bad("no focal length (fl_x or camera_angle_x)".into())),
        };
        let fy = pick(f.fl_y, t.fl_y).unwrap_or(fx);
        for (name, v) in [("fl_x", fx), ("fl_y", fy)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(format!("{name} is {v}, not a positive number")));
            }
        }
        let zero = |a: Option<f64>, b: Option<f64>| pick(a, b).unwrap_or(0.0);
        let k = Intrinsics {
            fx,
            fy,
            cx: pick(f.cx, t.cx).unwrap_or(0.5 * f64::from(w)),
            cy: pick(f.cy, t.cy).unwrap_or(0.5 * f64::from(h)),
            width: w,
            height: h,
            k1: zero(f.k1, t.k1),
            k2: zero(f.k2, t.k2),
            p1: zero(f.p1, t.p1),
            p2: zero(f.p2, t.p2),
        };
        for (name, v) in [
            ("cx", k.cx),
            ("cy", k.cy),
            ("k1", k.k1),
            ("k2", k.k2),
            ("p1", k.p1),
            ("p2", k.p2),
        ] {
            if !v.is_finite() {
                return Err(bad(format!("{name} is {v}")));
            }
        }
        match (frame.near, frame.far) {
            (Some(n), _) if !(n.is_finite() && n >= 0.0) => {
                return Err(bad(format!("near is {n}, not a number >= 0")));
            }
            (_, Some(f)) if !(f.is_finite() && f > 0.0) => {
                return Err(bad(format!("far is {f}, not a positive number")));
            }
            (Some(n), Some(f)) if n >= f => {
                return Err(bad(format!("near {n} is not below far {f}")));
            }
            _ => {}
        }
        Ok(k)
    }

    /// Writes it (pretty-printed, atomically).
    ///
    /// # Errors
    /// [`ColmapError::Io`] naming the file.
    pub fn write(&self, path: &Path) -> Result<(), ColmapError> {
        write_json(path, self)
    }

    /// The file for a converted COLMAP scene; `image_dir` is prefixed to each image name
    /// (the images' folder relative to where the JSON will be written).
    pub fn from_scene(scene: &NerfScene, image_dir: &str) -> Self {
        let shared = scene.frames.first().map(|f| f.intrinsics);
        let all_same = scene.frames.iter().all(|f| Some(f.intrinsics) == shared);
        let frames = scene
            .frames
            .iter()
            .map(|f| {
                let m = f.c2w.to_matrix();
                TransformsFrame {
                    file_path: if image_dir.is_empty() {
                        f.name.clone()
                    } else {
                        format!("{image_dir}/{}", f.name)
                    },
                    transform_matrix: std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)])),
                    camera: if all_same {
                        CameraFields::default()
                    } else {
                        CameraFields::from_intrinsics(&f.intrinsics)
                    },
                    near: f.near,
                    far: f.far,
                }
            })
            .collect();
        let t = &scene.transform;
        let provenance = serde_json::json!({
            "source": "COLMAP",
            "options": scene.options,
            "world_to_scene": {
                "scale": t.scale,
                "rotation_wxyz": nerf_pose::colmap_quaternion(&t.rotation),
                "translation": [t.translation.x, t.translation.y, t.translation.z],
            },
        });
        Self {
            camera: match (all_same, shared) {
                (true, Some(k)) => CameraFields::from_intrinsics(&k),
                _ => CameraFields::default(),
            },
            aabb_scale: Some(16),
            frames,
            nerf_rs: Some(provenance),
        }
    }
}

/// One camera in a file of its own, as `nerf render --pose` reads and `nerf render --orbit`
/// and `nerf explore` write: a camera-to-world `transform_matrix` (OpenGL axes, as in
/// `transforms.json`) and optionally its intrinsics (`camera_angle_x` or `fl_x`, `w`, `h`, ...).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PoseFile {
    /// Camera-to-world, OpenGL axes, row-major.
    pub transform_matrix: [[f64; 4]; 4],
    /// The intrinsics given (missing ones come from a base camera).
    #[serde(flatten)]
    pub camera: CameraFields,
}

impl PoseFile {
    /// The file of the camera `c2w` with intrinsics `k`.
    pub fn new(c2w: &CameraToWorld, k: &Intrinsics) -> Self {
        let m = c2w.to_matrix();
        Self {
            transform_matrix: std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)])),
            camera: CameraFields::from_intrinsics(k),
        }
    }

    /// Reads a pose file.
    ///
    /// # Errors
    /// [`ColmapError::Io`], or [`ColmapError::Text`] with the line of a JSON error.
    pub fn read(path: &Path) -> Result<Self, ColmapError> {
        let text = std::fs::read(path).map_err(|e| ColmapError::io(path, e))?;
        serde_json::from_slice(&text).map_err(|e| ColmapError::Text {
            path: path.to_path_buf(),
            line: e.line(),
            message: format!(
                "{e} (expected {{\"transform_matrix\": 4x4, optional camera_angle_x or fl_x, w, h}})"
            ),
        })
    }

    /// Writes the file atomically (pretty JSON).
    ///
    /// # Errors
    /// [`ColmapError::Io`].
    pub fn write(&self, path: &Path) -> Result<(), ColmapError> {
        write_json(path, self)
    }

    /// The pose, checked (finite, rigid) and re-orthonormalised.
    ///
    /// # Errors
    /// [`ColmapError::Model`] naming `source`.
    pub fn pose(&self, source: &Path) -> Result<CameraToWorld, ColmapError> {
        let m = Matrix4::from_fn(|r, c| self.transform_matrix[r][c]);
        CameraToWorld::from_matrix_reorthonormalized(&m, DEFAULT_RIGID_TOLERANCE).map_err(|e| {
            ColmapError::Model {
                path: source.to_path_buf(),
                message: format!("transform_matrix: {e}"),
            }
        })
    }

    /// The camera's intrinsics: the file's, the rest from `base` (its focal length scaled to
    /// the width when only the size is given, the principal point centred, no distortion).
    ///
    /// # Errors
    /// [`ColmapError::Model`] naming `source`: an empty size, or a focal length, principal
    /// point or distortion coefficient that is not finite (or a focal length not positive).
    pub fn intrinsics(&self, base: &Intrinsics, source: &Path) -> Result<Intrinsics, ColmapError> {
        let bad = |message: String| ColmapError::Model {
            path: source.to_path_buf(),
            message,
        };
        let c = &self.camera;
        let (w, h) = (c.w.unwrap_or(base.width), c.h.unwrap_or(base.height));
        if w == 0 || h == 0 {
            return Err(bad(format!("image size {w}x{h} is empty")));
        }
        let from_angle = c
            .camera_angle_x
            .map(|a| 0.5 * f64::from(w) / (0.5 * a).tan());
        let fx = c
            .fl_x
            .or(from_angle)
            .unwrap_or(base.fx * f64::from(w) / f64::from(base.width));
        let fy = c.fl_y.unwrap_or(fx);
        let cx = c.cx.unwrap_or(0.5 * f64::from(w));
        let cy = c.cy.unwrap_or(0.5 * f64::from(h));
        for (name, v) in [("focal length x", fx), ("focal length y", fy)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(format!("{name} is {v}, not a positive number")));
            }
        }
        let k = Intrinsics {
            k1: c.k1.unwrap_or(0.0),
            k2: c.k2.unwrap_or(0.0),
            p1: c.p1.unwrap_or(0.0),
            p2: c.p2.unwrap_or(0.0),
            ..Intrinsics::pinhole(fx, fy, cx, cy, w, h)
        };
        let named = [
            ("cx", k.cx),
            ("cy", k.cy),
            ("k1", k.k1),
            ("k2", k.k2),
            ("p1", k.p1),
            ("p2", k.p2),
        ];
        if let Some((name, v)) = named.iter().find(|(_, v)| !v.is_finite()) {
            return Err(bad(format!("{name} is {v}, not a finite number")));
        }
        Ok(k)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_pose_file_round_trips_and_fills_what_it_lacks_from_the_base_camera() {
        let dir = tempfile::tempdir().unwrap();
        let c2w = nerf_pose::pose_spherical(30.0, -20.0, 4.0);
        let k = Intrinsics {
            k1: 0.01,
            ..Intrinsics::pinhole(50.0, 51.0, 31.0, 33.0, 64, 66)
        };
        let path = dir.path().join("pose.json");
        PoseFile::new(&c2w, &k).write(&path).unwrap();
        let back = PoseFile::read(&path).unwrap();
        assert_eq!(
            back.intrinsics(&Intrinsics::pinhole(1.0, 1.0, 0.5, 0.5, 1, 1), &path)
                .unwrap(),
            k
        );
        let m = (back.pose(&path).unwrap().to_matrix() - c2w.to_matrix())
            .abs()
            .max();
        assert!(m < 1e-12, "{m}");

        // Only a size: the base focal length scaled to the new width.
        let mut only_size = back.clone();
        only_size.camera = CameraFields {
            w: Some(128),
            h: Some(132),
            ..CameraFields::default()
        };
        let base = Intrinsics::pinhole(50.0, 50.0, 32.0, 33.0, 64, 66);
        let k2 = only_size.intrinsics(&base, &path).unwrap();
        assert_eq!((k2.fx, k2.cx, k2.cy, k2.width), (100.0, 64.0, 66.0, 128));

        for (camera, needle) in [
            (
                CameraFields {
                    w: Some(0),
                    ..CameraFields::default()
                },
                "empty",
            ),
            (
                CameraFields {
                    fl_x: Some(-1.0),
                    ..CameraFields::default()
                },
                "focal length x",
            ),
            (
                CameraFields {
                    k1: Some(f64::NAN),
                    ..CameraFields::default()
                },
                "k1",
            ),
        ] {
            let bad = PoseFile {
                camera,
                ..back.clone()
            };
            let e = bad.intrinsics(&base, &path).unwrap_err().to_string();
            assert!(e.contains(needle) && e.contains("pose.json"), "{e}");
        }
        std::fs::write(&path, "{\"transform_matrix\": 3}").unwrap();
        let e = PoseFile::read(&path).unwrap_err().to_string();
        assert!(
            e.contains("pose.json line 1") && e.contains("transform_matrix"),
            "{e}"
        );
    }
}
