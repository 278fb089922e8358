//! `transforms.json`, as the NeRF Blender scenes, instant-ngp and nerfstudio write and read it:
//! shared intrinsics at the top (`camera_angle_x`, `fl_x`, `fl_y`, `cx`, `cy`, `w`, `h`, `k1`,
//! `k2`, `p1`, `p2`), or per frame when the cameras differ; per frame `file_path` and a 4x4
//! camera-to-world `transform_matrix` with OpenGL axes.

use std::path::Path;

use nerf_pose::nalgebra::Matrix4;
use nerf_pose::{CameraToWorld, DEFAULT_RIGID_TOLERANCE};
use serde::{Deserialize, Serialize};

use crate::io::write_atomically;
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
    fn from_intrinsics(k: &Intrinsics) -> Self {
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
        let text = std::fs::read_to_string(path).map_err(|e| ColmapError::io(path, e))?;
        serde_json::from_str(&text).map_err(|e| ColmapError::Text {
            path: path.to_path_buf(),
            line: e.line(),
            message: e.to_string(),
        })
    }

    /// Writes it (pretty-printed, atomically).
    ///
    /// # Errors
    /// [`ColmapError::Io`] naming the file.
    pub fn write(&self, path: &Path) -> Result<(), ColmapError> {
        let text = serde_json::to_string_pretty(self)
            .map_err(|e| ColmapError::io(path, std::io::Error::other(e)))?;
        write_atomically(path, text.as_bytes())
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
