//! What kind of capture a dataset is, from its training cameras (and whether its images have
//! alpha): it decides the space a model covers.

use nerf_data::Dataset;
use nerf_model::SceneKind;
use nerf_pose::CameraToWorld;
use serde::{Deserialize, Serialize};

/// The scene kind a run asks for: detected, or given.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum SceneChoice {
    /// From the cameras: their directions and whether the images have alpha.
    #[default]
    Auto,
    /// A bounded object.
    Object,
    /// A 360-degree capture with the world behind the centre.
    Unbounded,
    /// Forward-facing.
    Forward,
    /// A walk-through or inside-out capture.
    Walk,
}

impl std::fmt::Display for SceneChoice {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.kind() {
            Some(k) => k.fmt(f),
            None => f.write_str("auto"),
        }
    }
}

impl SceneChoice {
    /// The kind given, if any.
    pub fn kind(self) -> Option<SceneKind> {
        match self {
            Self::Auto => None,
            Self::Object => Some(SceneKind::Object),
            Self::Unbounded => Some(SceneKind::Unbounded),
            Self::Forward => Some(SceneKind::Forward),
            Self::Walk => Some(SceneKind::Walk),
        }
    }
}

/// A detected scene kind and why.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneDetection {
    /// The kind.
    pub kind: SceneKind,
    /// The evidence, for people.
    pub reason: String,
}

/// Forward-facing: every camera within this angle of the mean view direction.
const FORWARD_CONE_DEG: f64 = 40.0;
/// Around a centre: a camera looks at it when its view is within this angle of it...
const LOOKS_AT_DEG: f64 = 30.0;
/// ... and this fraction of the cameras do.
const AROUND_FRACTION: f64 = 0.75;

/// Whether the first (up to) three views' images have borders of one flat colour, as a
/// rendered object on a plain background has (a photo's borders never are): 95% of the border
/// pixels within 0.02 of the border's mean colour. Images that cannot be read count as not.
fn uniform_background(data: &Dataset, views: &[usize]) -> bool {
    let checked: Vec<bool> = views
        .iter()
        .take(3)
        .map(|&i| {
            let image = match data.images.get(i) {
                Some(img) => Some(img.clone()),
                None => data
                    .views
                    .get(i)
                    .and_then(|v| nerf_data::read_image(&v.path, data.background).ok()),
            };
            image.is_some_and(|img| flat_border(&img))
        })
        .collect();
    !checked.is_empty() && checked.iter().all(|&b| b)
}

fn flat_border(img: &ndarray::Array3<f32>) -> bool {
    let (h, w, _) = img.dim();
    if h < 3 || w < 3 {
        return false;
    }
    let border: Vec<[f32; 3]> = (0..w)
        .flat_map(|x| [(0, x), (h - 1, x)])
        .chain((0..h).flat_map(|y| [(y, 0), (y, w - 1)]))
        .map(|(y, x)| [img[[y, x, 0]], img[[y, x, 1]], img[[y, x, 2]]])
        .collect();
    let n = border.len() as f32;
    let mean: [f32; 3] = std::array::from_fn(|c| border.iter().map(|p| p[c]).sum::<f32>() / n);
    let flat = border
        .iter()
        .filter(|p| (0..3).all(|c| (p[c] - mean[c]).abs() < 0.02))
        .count();
    flat as f32 >= 0.95 * n
}

fn angle_deg(a: &nerf_pose::nalgebra::Vector3<f64>, b: &nerf_pose::nalgebra::Vector3<f64>) -> f64 {
    let c = a.dot(b) / (a.norm() * b.norm()).max(f64::MIN_POSITIVE);
    c.clamp(-1.0, 1.0).acos().to_degrees()
}

/// The kind of the scene seen by `data`'s views `views`, the choice `choice` when it names
/// one. Images with alpha, or whose borders are one flat colour, make an object; otherwise
/// the cameras decide: all looking one way
/// (within 40 degrees of their mean direction) is forward-facing, three quarters looking
/// within 30 degrees of a common centre in front of them is an unbounded 360-degree capture,
/// anything else a walk-through.
pub fn detect_scene(data: &Dataset, views: &[usize], choice: SceneChoice) -> SceneDetection {
    if let Some(kind) = choice.kind() {
        return SceneDetection {
            kind,
            reason: "given".into(),
        };
    }
    let poses: Vec<CameraToWorld> = views
        .iter()
        .filter_map(|&i| data.views.get(i).map(|v| v.c2w))
        .collect();
    if data.transparent {
        return SceneDetection {
            kind: SceneKind::Object,
            reason: "the images have alpha: an object on its background".into(),
        };
    }
    if uniform_background(data, views) {
        return SceneDetection {
            kind: SceneKind::Object,
            reason: "the images' borders are one flat colour: an object on a plain background"
                .into(),
        };
    }
    let n = poses.len();
    if n < 2 {
        return SceneDetection {
            kind: SceneKind::Object,
            reason: format!("{n} camera(s): too few to tell"),
        };
    }
    let mean = poses
        .iter()
        .map(|p| p.forward().into_inner())
        .sum::<nerf_pose::nalgebra::Vector3<f64>>();
    let spread = poses
        .iter()
        .map(|p| angle_deg(&p.forward().into_inner(), &mean))
        .fold(0.0, f64::max);
    if spread <= FORWARD_CONE_DEG {
        return SceneDetection {
            kind: SceneKind::Forward,
            reason: format!(
                "all {n} cameras look within {spread:.0} degrees of one direction (forward-facing)"
            ),
        };
    }
    if let Ok(centre) = nerf_pose::centre_of_attention(&poses) {
        let looking = poses
            .iter()
            .filter(|p| {
                let to = centre - p.position();
                angle_deg(&p.forward().into_inner(), &to) <= LOOKS_AT_DEG
            })
            .count();
        let fraction = looking as f64 / n as f64;
        if fraction >= AROUND_FRACTION {
            return SceneDetection {
                kind: SceneKind::Unbounded,
                reason: format!(
                    "{looking} of {n} cameras look within {LOOKS_AT_DEG} degrees of a common centre, views spread over {spread:.0} degrees, photos without alpha (a 360-degree capture with the world behind)"
                ),
            };
        }
        return SceneDetection {
            kind: SceneKind::Walk,
            reason: format!(
                "only {looking} of {n} cameras look at their common centre and views spread over {spread:.0} degrees (a walk-through or inside-out capture)"
            ),
        };
    }
    SceneDetection {
        kind: SceneKind::Walk,
        reason: format!("the {n} cameras share no centre of attention (a walk-through)"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nerf_pose::nalgebra::{Point3, Vector3};
    use nerf_pose::{Intrinsics, look_at, pose_spherical};

    fn dataset(poses: Vec<CameraToWorld>, transparent: bool) -> Dataset {
        let k = Intrinsics::pinhole(50.0, 50.0, 25.0, 25.0, 50, 50);
        Dataset {
            views: poses
                .into_iter()
                .map(|c2w| nerf_data::View {
                    path: "x.png".into(),
                    c2w,
                    intrinsics: k,
                    near: None,
                    far: None,
                })
                .collect(),
            images: Vec::new(),
            splits: Default::default(),
            near: 1.0,
            far: 10.0,
            background: [1.0; 3],
            transparent,
            alphas: Vec::new(),
        }
    }

    fn kind(poses: Vec<CameraToWorld>, transparent: bool) -> SceneKind {
        let data = dataset(poses, transparent);
        let views: Vec<usize> = (0..data.views.len()).collect();
        detect_scene(&data, &views, SceneChoice::Auto).kind
    }

    #[test]
    fn camera_layouts_are_told_apart() {
        let around: Vec<_> = (0..24)
            .map(|i| pose_spherical(15.0 * f64::from(i), -30.0, 4.0))
            .collect();
        assert_eq!(kind(around.clone(), true), SceneKind::Object);
        assert_eq!(kind(around.clone(), false), SceneKind::Unbounded);
        let forward: Vec<_> = (0..12)
            .map(|i| {
                let eye = Point3::new(0.1 * f64::from(i % 4), 0.1 * f64::from(i / 4), 0.0);
                look_at(&eye, &(eye + Vector3::new(0.05, 0.0, -1.0)), &Vector3::y()).unwrap()
            })
            .collect();
        assert_eq!(kind(forward, false), SceneKind::Forward);
        // Inside-out: cameras on a circle looking outwards at the walls.
        let outward: Vec<_> = (0..24)
            .map(|i| {
                let a = f64::from(i) * std::f64::consts::TAU / 24.0;
                let eye = Point3::new(a.cos(), a.sin(), 0.0);
                look_at(
                    &eye,
                    &Point3::new(3.0 * a.cos(), 3.0 * a.sin(), 0.0),
                    &Vector3::z(),
                )
                .unwrap()
            })
            .collect();
        assert_eq!(kind(outward.clone(), false), SceneKind::Walk);
        let data = dataset(outward, false);
        let given = detect_scene(&data, &[0, 1], SceneChoice::Object);
        assert_eq!(
            (given.kind, given.reason.as_str()),
            (SceneKind::Object, "given")
        );
    }

    #[test]
    fn a_plain_background_makes_an_object_and_a_photo_does_not() {
        let around: Vec<_> = (0..24)
            .map(|i| pose_spherical(15.0 * f64::from(i), -30.0, 4.0))
            .collect();
        let mut data = dataset(around, false);
        let views: Vec<usize> = (0..data.views.len()).collect();
        // White borders, something in the middle.
        let mut img = ndarray::Array3::<f32>::ones((20, 20, 3));
        img.slice_mut(ndarray::s![5..15, 5..15, ..]).fill(0.3);
        data.images = vec![img; 24];
        assert_eq!(
            detect_scene(&data, &views, SceneChoice::Auto).kind,
            SceneKind::Object
        );
        // A photo: the borders vary.
        let photo = ndarray::Array3::from_shape_fn((20, 20, 3), |(y, x, c)| {
            ((y * 7 + x * 13 + c * 5) % 17) as f32 / 17.0
        });
        data.images = vec![photo; 24];
        assert_eq!(
            detect_scene(&data, &views, SceneChoice::Auto).kind,
            SceneKind::Unbounded
        );
    }
}
