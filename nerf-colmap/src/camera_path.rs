//! nerfstudio's `camera_path.json`: the camera path its viewer exports and `ns-render
//! camera-path` renders. nerf-rs reads and writes the fields `ns-render` uses: the output size
//! (`render_width`, `render_height`), `fps` and `seconds`, and one `camera_path` entry per
//! frame with a row-major 4x4 `camera_to_world` (OpenGL axes, as `transforms.json`), the
//! vertical field of view `fov` in degrees and the `aspect` ratio. Other fields (the viewer's
//! `keyframes`, `smoothness_value`, ...) are kept when a file is read and written back.
//!
//! A path with fewer entries than `fps x seconds` frames (a list of keyframes) is interpolated
//! by [`CameraPathFile::frames`] with [`nerf_pose::resample_path`] (centripetal Catmull-Rom
//! positions, SLERP rotations, even spacing along the path).

use std::path::Path;

use nerf_pose::nalgebra::Matrix4;
use nerf_pose::{CameraToWorld, DEFAULT_RIGID_TOLERANCE, Intrinsics};
use serde::{Deserialize, Serialize};

use crate::ColmapError;
use crate::io::write_json;

/// One camera of a path.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraPathEntry {
    /// Camera-to-world, row-major 4x4, flattened (16 numbers).
    pub camera_to_world: Vec<f64>,
    /// Vertical field of view in degrees.
    pub fov: f64,
    /// Width over height.
    #[serde(default = "one")]
    pub aspect: f64,
}

fn one() -> f64 {
    1.0
}

/// A `camera_path.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraPathFile {
    /// Always `perspective` here (the only camera nerf-rs renders).
    #[serde(default = "perspective")]
    pub camera_type: String,
    /// Output width in pixels.
    pub render_width: u32,
    /// Output height in pixels.
    pub render_height: u32,
    /// Frames per second.
    #[serde(default = "default_fps")]
    pub fps: f64,
    /// The video's length.
    pub seconds: f64,
    /// The cameras, one per frame (or keyframes, see [`CameraPathFile::frames`]).
    pub camera_path: Vec<CameraPathEntry>,
    /// Fields nerf-rs does not use, kept as they were.
    #[serde(flatten)]
    pub other: serde_json::Map<String, serde_json::Value>,
}

fn perspective() -> String {
    "perspective".into()
}

fn default_fps() -> f64 {
    24.0
}

impl CameraPathFile {
    /// The path of `poses`, every one with the vertical field of view of `k`, at `k`'s size,
    /// played at `fps`.
    pub fn new(poses: &[CameraToWorld], k: &Intrinsics, fps: f64) -> Self {
        let fov = 2.0 * (0.5 * f64::from(k.height) / k.fy).atan().to_degrees();
        let aspect = f64::from(k.width) / f64::from(k.height.max(1));
        Self {
            camera_type: perspective(),
            render_width: k.width,
            render_height: k.height,
            fps,
            seconds: poses.len() as f64 / fps,
            camera_path: poses
                .iter()
                .map(|p| {
                    let m = p.to_matrix();
                    CameraPathEntry {
                        camera_to_world: (0..16).map(|i| m[(i / 4, i % 4)]).collect(),
                        fov,
                        aspect,
                    }
                })
                .collect(),
            other: serde_json::Map::new(),
        }
    }

    /// Reads and checks a camera path.
    ///
    /// # Errors
    /// [`ColmapError::Io`], [`ColmapError::Text`] with the line of a JSON error, and
    /// [`ColmapError::Model`] for what [`CameraPathFile::check`] refuses.
    pub fn read(path: &Path) -> Result<Self, ColmapError> {
        let text = std::fs::read(path).map_err(|e| ColmapError::io(path, e))?;
        Self::parse(&text, path)
    }

    /// Parses and checks the bytes of a camera path; `path` only names the source in errors.
    ///
    /// # Errors
    /// As [`CameraPathFile::read`].
    pub fn parse(text: &[u8], path: &Path) -> Result<Self, ColmapError> {
        let file: Self = serde_json::from_slice(text).map_err(|e| ColmapError::Text {
            path: path.to_path_buf(),
            line: e.line(),
            message: format!(
                "{e} (expected nerfstudio's camera path: render_width, render_height, seconds, camera_path: [{{camera_to_world: 16 numbers, fov, aspect}}])"
            ),
        })?;
        file.check(path)?;
        Ok(file)
    }

    /// Checks the size, the timing and every camera (16 finite numbers of a rigid motion, a
    /// field of view in (0, 180) degrees, a positive aspect).
    ///
    /// # Errors
    /// [`ColmapError::Model`] naming `source` and the camera.
    pub fn check(&self, source: &Path) -> Result<(), ColmapError> {
        let bad = |message: String| ColmapError::Model {
            path: source.to_path_buf(),
            message,
        };
        if self.render_width == 0 || self.render_height == 0 {
            return Err(bad(format!(
                "render size {}x{} is empty",
                self.render_width, self.render_height
            )));
        }
        if !(self.fps.is_finite()
            && self.fps > 0.0
            && self.seconds.is_finite()
            && self.seconds >= 0.0)
        {
            return Err(bad(format!(
                "fps {} and seconds {}: need a positive rate and a length >= 0",
                self.fps, self.seconds
            )));
        }
        if self.camera_path.is_empty() {
            return Err(bad("camera_path has no camera".into()));
        }
        for (i, e) in self.camera_path.iter().enumerate() {
            if !(e.fov.is_finite() && e.fov > 0.0 && e.fov < 180.0) {
                return Err(bad(format!(
                    "camera {i}: fov {} is not an angle in (0, 180) degrees",
                    e.fov
                )));
            }
            if !(e.aspect.is_finite() && e.aspect > 0.0) {
                return Err(bad(format!(
                    "camera {i}: aspect {} is not positive",
                    e.aspect
                )));
            }
            self.pose(i, source)?;
        }
        Ok(())
    }

    /// Camera `i`'s pose, checked (16 finite numbers, rigid) and re-orthonormalised.
    ///
    /// # Errors
    /// [`ColmapError::Model`] naming `source` and the camera.
    pub fn pose(&self, i: usize, source: &Path) -> Result<CameraToWorld, ColmapError> {
        let bad = |message: String| ColmapError::Model {
            path: source.to_path_buf(),
            message: format!("camera {i}: camera_to_world: {message}"),
        };
        let m = &self
            .camera_path
            .get(i)
            .ok_or_else(|| bad("no such camera".into()))?
            .camera_to_world;
        if m.len() != 16 {
            return Err(bad(format!("{} numbers, expected 16", m.len())));
        }
        let m = Matrix4::from_fn(|r, c| m[4 * r + c]);
        CameraToWorld::from_matrix_reorthonormalized(&m, DEFAULT_RIGID_TOLERANCE)
            .map_err(|e| bad(e.to_string()))
    }

    /// The frames to render, `max(round(fps x seconds), entries)`: the entries themselves
    /// when there are that many, else the entries as keyframes interpolated (positions by
    /// centripetal Catmull-Rom, rotations by SLERP, evenly spaced along the path).
    ///
    /// # Errors
    /// [`ColmapError::Model`] for a bad camera (see [`CameraPathFile::pose`]).
    pub fn frames(&self, source: &Path) -> Result<Vec<CameraToWorld>, ColmapError> {
        let keys = (0..self.camera_path.len())
            .map(|i| self.pose(i, source))
            .collect::<Result<Vec<_>, _>>()?;
        let wanted = (self.fps * self.seconds).round() as usize;
        if wanted <= keys.len() {
            return Ok(keys);
        }
        nerf_pose::resample_path(&keys, wanted).map_err(|e| ColmapError::Model {
            path: source.to_path_buf(),
            message: format!("interpolating {} keyframes: {e}", keys.len()),
        })
    }

    /// The intrinsics every frame renders with: the output size and the first camera's
    /// vertical field of view (square pixels, the principal point centred), `downscale`
    /// times smaller.
    pub fn intrinsics(&self, downscale: u32) -> Intrinsics {
        let d = downscale.max(1);
        let (w, h) = (
            (self.render_width / d).max(1),
            (self.render_height / d).max(1),
        );
        let fov = self.camera_path.first().map_or(50.0, |e| e.fov);
        let f = 0.5 * f64::from(h) / (0.5 * fov.to_radians()).tan();
        Intrinsics::pinhole(f, f, 0.5 * f64::from(w), 0.5 * f64::from(h), w, h)
    }

    /// Writes the file atomically (pretty JSON).
    ///
    /// # Errors
    /// [`ColmapError::Io`].
    pub fn write(&self, path: &Path) -> Result<(), ColmapError> {
        write_json(path, self)
    }
}

/// The poses of a fly-through, recorded for a `camera_path.json`: every pose the camera
/// takes, or only the keyframes marked, played 2 seconds apart (a renderer interpolates).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FlightRecorder {
    poses: Vec<CameraToWorld>,
    keyframes: bool,
}

impl FlightRecorder {
    /// Seconds between keyframes when played.
    pub const KEYFRAME_SECONDS: f64 = 2.0;

    /// A recorder of every pose, or with `keyframes` of marked ones only.
    pub fn new(keyframes: bool) -> Self {
        Self {
            poses: Vec::new(),
            keyframes,
        }
    }

    /// The camera moved to `pose` (recorded unless keyframes are, or it did not move).
    pub fn moved(&mut self, pose: &CameraToWorld) {
        if !self.keyframes && self.poses.last() != Some(pose) {
            self.poses.push(*pose);
        }
    }

    /// A keyframe marked at `pose` (when recording every pose, it is already there).
    pub fn mark(&mut self, pose: &CameraToWorld) {
        if self.keyframes {
            self.poses.push(*pose);
        }
    }

    /// The poses recorded.
    pub fn poses(&self) -> &[CameraToWorld] {
        &self.poses
    }

    /// Whether only keyframes are recorded.
    pub fn keyframes(&self) -> bool {
        self.keyframes
    }

    /// The recording as a camera path at `k`'s size and `fps`; `None` when nothing was
    /// recorded.
    pub fn camera_path(&self, k: &Intrinsics, fps: f64) -> Option<CameraPathFile> {
        if self.poses.is_empty() {
            return None;
        }
        let mut file = CameraPathFile::new(&self.poses, k, fps);
        if self.keyframes {
            file.seconds = (Self::KEYFRAME_SECONDS * (self.poses.len() as f64 - 1.0)).max(1.0);
        }
        Some(file)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use nerf_pose::nalgebra::{Point3, Vector3};

    fn ring(n: usize) -> Vec<CameraToWorld> {
        (0..n)
            .map(|i| {
                let a = i as f64 / n as f64 * std::f64::consts::TAU;
                nerf_pose::look_at(
                    &Point3::new(4.0 * a.cos(), 4.0 * a.sin(), 1.0),
                    &Point3::origin(),
                    &Vector3::z(),
                )
                .unwrap()
            })
            .collect()
    }

    fn k() -> Intrinsics {
        Intrinsics::pinhole(300.0, 300.0, 200.0, 150.0, 400, 300)
    }

    #[test]
    fn written_paths_read_back_with_their_cameras_and_fov() {
        let poses = ring(12);
        let file = CameraPathFile::new(&poses, &k(), 24.0);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("camera_path.json");
        file.write(&path).unwrap();
        let back = CameraPathFile::read(&path).unwrap();
        assert_eq!(back.camera_path.len(), 12);
        let frames = back.frames(&path).unwrap();
        for (a, b) in frames.iter().zip(&poses) {
            assert!((a.to_matrix() - b.to_matrix()).abs().max() < 1e-12);
        }
        // The field of view gives back the focal length at the size written.
        let kb = back.intrinsics(1);
        assert!((kb.fy - 300.0).abs() < 1e-9 && (kb.width, kb.height) == (400, 300));
        assert_eq!(back.intrinsics(2).width, 200);
    }

    /// nerfstudio's own fields (as its viewer writes them) parse; keyframes are interpolated
    /// to fps x seconds frames that pass through the keys; unknown fields survive a rewrite.
    #[test]
    fn nerfstudio_files_parse_and_keyframes_interpolate() {
        let keys = ring(4);
        let mut file = CameraPathFile::new(&keys, &k(), 10.0);
        file.seconds = 2.0;
        let mut json = serde_json::to_value(&file).unwrap();
        json["smoothness_value"] = serde_json::json!(0.5);
        json["keyframes"] = serde_json::json!([{"matrix": "[1,0,0,0]", "fov": 50}]);
        let text = serde_json::to_vec(&json).unwrap();
        let p = Path::new("camera_path.json");
        let parsed = CameraPathFile::parse(&text, p).unwrap();
        assert!(parsed.other.contains_key("keyframes"));
        let frames = parsed.frames(p).unwrap();
        assert_eq!(frames.len(), 20);
        let centre = |c: &CameraToWorld| c.to_matrix().fixed_view::<3, 1>(0, 3).into_owned();
        assert!((centre(&frames[0]) - centre(&keys[0])).norm() < 1e-9);
        assert!((centre(&frames[19]) - centre(&keys[3])).norm() < 1e-9);
        let again = serde_json::to_value(&parsed).unwrap();
        assert_eq!(again["smoothness_value"], serde_json::json!(0.5));
    }

    #[test]
    fn bad_paths_are_named_errors() {
        let file = CameraPathFile::new(&ring(3), &k(), 24.0);
        let p = Path::new("path.json");
        let with = |f: &dyn Fn(&mut serde_json::Value)| {
            let mut v = serde_json::to_value(&file).unwrap();
            f(&mut v);
            CameraPathFile::parse(&serde_json::to_vec(&v).unwrap(), p)
                .unwrap_err()
                .to_string()
        };
        let e = with(&|v| v["camera_path"][1]["camera_to_world"][0] = serde_json::json!(7.0));
        assert!(e.contains("path.json") && e.contains("camera 1"), "{e}");
        let e = with(&|v| v["camera_path"][2]["fov"] = serde_json::json!(0.0));
        assert!(e.contains("camera 2") && e.contains("fov"), "{e}");
        let e = with(&|v| v["camera_path"][0]["camera_to_world"] = serde_json::json!([1.0, 0.0]));
        assert!(e.contains("expected 16"), "{e}");
        let e = with(&|v| v["render_width"] = serde_json::json!(0));
        assert!(e.contains("empty"), "{e}");
        let e = with(&|v| v["camera_path"] = serde_json::json!([]));
        assert!(e.contains("no camera"), "{e}");
        assert!(CameraPathFile::parse(b"{\"render_width\": 3", p).is_err());
    }

    #[test]
    fn a_flight_records_its_moves_or_its_keyframes() {
        let k = k();
        let at = |x: f64| ring(1)[0].with_position(Point3::new(x, 0.0, 0.0));
        let mut every = FlightRecorder::new(false);
        assert!(every.camera_path(&k, 24.0).is_none());
        for x in [0.0, 1.0, 1.0, 2.0] {
            every.moved(&at(x));
        }
        every.mark(&at(2.0));
        assert_eq!(every.poses().len(), 3, "a pose held is recorded once");
        let path = every.camera_path(&k, 24.0).unwrap();
        assert_eq!(path.camera_path.len(), 3);
        assert!((path.seconds - 3.0 / 24.0).abs() < 1e-12);
        let mut keys = FlightRecorder::new(true);
        keys.moved(&at(5.0));
        for x in [0.0, 3.0, 4.0] {
            keys.mark(&at(x));
        }
        let path = keys.camera_path(&k, 24.0).unwrap();
        assert_eq!(path.camera_path.len(), 3);
        assert_eq!(path.seconds, 4.0);
        assert_eq!(path.camera_path[1].camera_to_world[3], 3.0);
    }
}
