//! What a model is made of, as typed settings (serde on every part): the encodings, the
//! density activation, the bounds and samples, the marching grid and the scene scale.

use nerf_encoding::HashGridConfig;
use nerf_render::DensityActivation;
use serde::{Deserialize, Serialize};

use crate::ModelError;

/// Most stratified or hierarchical samples per ray a model may ask for.
pub const MAX_SAMPLES_PER_RAY: usize = 4096;

/// How sample positions are encoded.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum PositionEncoding {
    /// The original NeRF's sines and cosines of `frequencies` octaves.
    Frequency {
        /// Octaves `L`.
        frequencies: usize,
        /// Whether the raw input comes first.
        include_input: bool,
    },
    /// instant-ngp's multiresolution hash grid over a box (model units).
    HashGrid(HashGridConfig),
}

impl PositionEncoding {
    /// The hash grid's finest level (cells per side), `None` for the frequency encoding.
    pub fn finest_resolution(&self) -> Option<u32> {
        match self {
            Self::HashGrid(h) => Some(h.finest_resolution),
            Self::Frequency { .. } => None,
        }
    }
}

/// How view directions are encoded (for networks that take them).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum DirectionEncoding {
    /// Sines and cosines of `frequencies` octaves.
    Frequency {
        /// Octaves.
        frequencies: usize,
        /// Whether the raw direction comes first.
        include_input: bool,
    },
    /// Real spherical harmonics up to `degree` (`degree^2` outputs).
    SphericalHarmonics {
        /// Degree (1 to 4).
        degree: usize,
    },
}

/// The occupancy grid and marching settings of a model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MarchConfig {
    /// The scene box's lower corner (model units, from the training cameras).
    pub aabb_min: [f32; 3],
    /// Its upper corner.
    pub aabb_max: [f32; 3],
    /// Cells per side.
    pub resolution: usize,
    /// Step between samples, model units.
    pub step: f32,
    /// Samples per ray at most.
    pub max_samples: usize,
    /// Unbounded space: the box above is the contracted cube `[-2, 2]^3`, the scene's
    /// foreground and the cone of growing steps are here (absent in bounded models and in
    /// files from before it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub contraction: Option<ContractionConfig>,
}

/// The contraction of an unbounded scene (see `nerf_render::Contraction`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ContractionConfig {
    /// The foreground box's lower corner (model units): kept as is.
    pub foreground_min: [f32; 3],
    /// Its upper corner.
    pub foreground_max: [f32; 3],
    /// Steps grow as `cone x distance` (at least the march step).
    pub cone: f32,
    /// The perspective (NDC) map of a forward-facing scene instead of the box contraction
    /// (absent: the box; files from before it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub perspective: Option<PerspectiveConfig>,
}

/// The reference camera of a perspective (NDC) map (see `nerf_render::Contraction::perspective`),
/// model units.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PerspectiveConfig {
    /// Camera-to-world rotation, rows (OpenGL axes).
    pub rotation: [[f32; 3]; 3],
    /// The camera centre.
    pub origin: [f32; 3],
    /// Focal lengths over half the width and height.
    pub focal: [f32; 2],
    /// The depth mapped to the cube's front.
    pub near: f32,
}

/// What kind of capture a scene is, from its cameras: it decides the space a model covers.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum SceneKind {
    /// A bounded object (the Blender scenes): a box from the camera frusta, nothing outside.
    #[default]
    Object,
    /// Cameras around a centre with the world behind it (a 360-degree capture): the box
    /// around the centre, contracted space out to infinity.
    Unbounded,
    /// Cameras facing one way (LLFF): the box of what they see, contracted beyond.
    Forward,
    /// Cameras moving along or inside the scene (a walk-through, a room): the box of the
    /// cameras, contracted beyond.
    Walk,
}

impl SceneKind {
    /// The lowercase name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Object => "object",
            Self::Unbounded => "unbounded",
            Self::Forward => "forward",
            Self::Walk => "walk",
        }
    }
}

impl std::fmt::Display for SceneKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// How a model's networks are queried and rendered.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelConfig {
    /// The position encoding.
    pub position_encoding: PositionEncoding,
    /// The direction encoding (used when the network takes directions).
    pub direction_encoding: DirectionEncoding,
    /// Raw density to sigma.
    pub density: DensityActivation,
    /// Near bound, model units.
    pub near: f32,
    /// Far bound, model units.
    pub far: f32,
    /// Stratified samples per ray.
    pub coarse_samples: usize,
    /// Hierarchical samples per ray (for a fine network).
    pub fine_samples: usize,
    /// Background colour.
    pub background: [f32; 3],
    /// Where rays cross a pixel at the training resolution: 0.5 through centres, 0.0 through
    /// corners (the original).
    pub pixel_offset: f64,
    /// Ray marching through an occupancy grid instead of stratified + hierarchical samples.
    pub march: Option<MarchConfig>,
    /// World units to model units: every position the networks see is the world position
    /// times this (see [`scene_scale_for`]); `near`, `far`, the scene box and the marching
    /// step are in model units. Poses given to and depths returned by a `Model` are in world
    /// units.
    pub scene_scale: f64,
    /// The kind of scene the model was made for (files from before it: an object).
    #[serde(default)]
    pub scene: SceneKind,
    /// Per-image appearance codes into the colour branch (NeRF-W), if any.
    #[serde(default)]
    pub appearance: Option<AppearanceConfig>,
    /// A learned rigid correction of each training camera (pose refinement), if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose_refinement: Option<PoseRefinementConfig>,
}

/// Pose refinement: one rigid correction per training image, six numbers each (an
/// axis-angle rotation about the camera centre, then a translation, in model units; see
/// `nerf_pose::PoseCorrection`). Held-out views are rendered with their given poses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct PoseRefinementConfig {
    /// Training images (one correction each).
    pub images: usize,
}

/// Per-training-image appearance codes: learned vectors appended to the colour branch's
/// direction input, for exposure and white-balance changes between photos. Views that were
/// not trained on (held-out views, novel paths) render with the mean code.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct AppearanceConfig {
    /// Length of a code.
    pub dim: usize,
    /// Training images (one code each).
    pub images: usize,
}

/// Appearance codes at most this long.
pub const MAX_APPEARANCE_DIM: usize = 256;
/// At most this many appearance codes.
pub const MAX_APPEARANCE_IMAGES: usize = 1 << 20;

/// The factor that brings a scene's far bound to 6, the scale the presets are tuned at
/// (Blender scenes have far 6: scale exactly 1, nothing changes). The same scene measured in
/// millimetres or kilometres then trains alike: the networks see the same numbers.
pub fn scene_scale_for(far: f64) -> f64 {
    if far.is_finite() && far > 0.0 {
        (6.0 / far).clamp(1e-30, 1e30)
    } else {
        1.0
    }
}

impl ModelConfig {
    /// The original NeRF's lego settings (for its published weights).
    pub fn original() -> Self {
        Self {
            position_encoding: PositionEncoding::Frequency {
                frequencies: 10,
                include_input: true,
            },
            direction_encoding: DirectionEncoding::Frequency {
                frequencies: 4,
                include_input: true,
            },
            density: DensityActivation::Relu,
            near: 2.0,
            far: 6.0,
            coarse_samples: 64,
            fine_samples: 128,
            background: [1.0; 3],
            pixel_offset: nerf_render::PIXEL_CORNER,
            march: None,
            scene_scale: 1.0,
            scene: SceneKind::Object,
            appearance: None,
            pose_refinement: None,
        }
    }

    /// Checks every value before anything is built from it: bounds, sample counts, the
    /// background, the scale (the encodings and the marcher check their own).
    ///
    /// # Errors
    /// [`ModelError::Invalid`] naming the value.
    pub fn validate(&self) -> Result<(), ModelError> {
        let bad = |m: String| Err(ModelError::Invalid(m));
        if !(self.near > 0.0 && self.near < self.far && self.far.is_finite()) {
            return bad(format!(
                "near {} and far {}: need 0 < near < far, finite",
                self.near, self.far
            ));
        }
        if !(1..=MAX_SAMPLES_PER_RAY).contains(&self.coarse_samples)
            || self.fine_samples > MAX_SAMPLES_PER_RAY
        {
            return bad(format!(
                "{} coarse and {} fine samples: need 1..={MAX_SAMPLES_PER_RAY} and at most {MAX_SAMPLES_PER_RAY}",
                self.coarse_samples, self.fine_samples
            ));
        }
        if !self.background.iter().all(|c| c.is_finite()) {
            return bad(format!("background {:?} is not finite", self.background));
        }
        if !(0.0..=1.0).contains(&self.pixel_offset) {
            return bad(format!("pixel offset {}: need 0..=1", self.pixel_offset));
        }
        if let Some(a) = self.appearance
            && !((1..=MAX_APPEARANCE_DIM).contains(&a.dim)
                && (1..=MAX_APPEARANCE_IMAGES).contains(&a.images))
        {
            return bad(format!(
                "appearance codes of {} values for {} images: need 1..={MAX_APPEARANCE_DIM} values and 1..={MAX_APPEARANCE_IMAGES} images",
                a.dim, a.images
            ));
        }
        if let Some(p) = self.pose_refinement
            && !(1..=MAX_APPEARANCE_IMAGES).contains(&p.images)
        {
            return bad(format!(
                "pose corrections for {} images: need 1..={MAX_APPEARANCE_IMAGES}",
                p.images
            ));
        }
        if !(self.scene_scale.is_finite() && self.scene_scale > 0.0) {
            return bad(format!(
                "scene scale {}: need a finite number > 0",
                self.scene_scale
            ));
        }
        Ok(())
    }
}

/// The settings as nerf-rs wrote them before typed settings (checkpoint metadata `run`):
/// read, never written.
#[derive(Debug, Clone, Deserialize)]
pub(crate) struct LegacyRunConfig {
    position_frequencies: usize,
    direction_frequencies: usize,
    include_input: bool,
    near: f32,
    far: f32,
    coarse_samples: usize,
    fine_samples: usize,
    background: [f32; 3],
    pixel_offset: f64,
    density: String,
    #[serde(default)]
    hash_grid: Option<HashGridConfig>,
    #[serde(default)]
    spherical_harmonics: Option<usize>,
    #[serde(default)]
    march: Option<MarchConfig>,
    #[serde(default = "unit_scale")]
    scene_scale: f64,
}

fn unit_scale() -> f64 {
    1.0
}

impl From<LegacyRunConfig> for ModelConfig {
    fn from(c: LegacyRunConfig) -> Self {
        Self {
            position_encoding: match c.hash_grid {
                Some(h) => PositionEncoding::HashGrid(h),
                None => PositionEncoding::Frequency {
                    frequencies: c.position_frequencies,
                    include_input: c.include_input,
                },
            },
            direction_encoding: match c.spherical_harmonics {
                Some(degree) => DirectionEncoding::SphericalHarmonics { degree },
                None => DirectionEncoding::Frequency {
                    frequencies: c.direction_frequencies,
                    include_input: c.include_input,
                },
            },
            // As the old reader: anything but "softplus" was ReLU.
            density: if c.density == "softplus" {
                DensityActivation::Softplus
            } else {
                DensityActivation::Relu
            },
            near: c.near,
            far: c.far,
            coarse_samples: c.coarse_samples,
            fine_samples: c.fine_samples,
            background: c.background,
            pixel_offset: c.pixel_offset,
            march: c.march,
            scene_scale: c.scene_scale,
            scene: SceneKind::Object,
            appearance: None,
            pose_refinement: None,
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn settings_read_back_and_bad_values_are_named() {
        let mut c = ModelConfig::original();
        c.position_encoding = PositionEncoding::HashGrid(HashGridConfig::default());
        c.direction_encoding = DirectionEncoding::SphericalHarmonics { degree: 4 };
        let json = serde_json::to_string(&c).unwrap();
        assert!(json.contains(r#""kind":"hash_grid""#), "{json}");
        assert!(json.contains(r#""density":"relu""#), "{json}");
        let back: ModelConfig = serde_json::from_str(&json).unwrap();
        assert_eq!(back, c);
        c.validate().unwrap();
        let far = ModelConfig {
            far: f32::INFINITY,
            ..c.clone()
        };
        assert!(far.validate().unwrap_err().to_string().contains("far inf"));
        let huge = ModelConfig {
            coarse_samples: 1 << 40,
            ..c
        };
        assert!(huge.validate().is_err());
    }

    #[test]
    fn legacy_settings_convert() {
        let legacy: LegacyRunConfig = serde_json::from_str(
            r#"{"position_frequencies":10,"direction_frequencies":4,"include_input":true,
                "near":2.0,"far":6.0,"coarse_samples":64,"fine_samples":128,
                "background":[1.0,1.0,1.0],"pixel_offset":0.0,"density":"relu"}"#,
        )
        .unwrap();
        assert_eq!(ModelConfig::from(legacy), ModelConfig::original());
    }
}
