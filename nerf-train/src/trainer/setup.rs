//! What a configuration gives on a dataset's cameras: the model's settings (bounds, scene
//! scale, the scene box or contracted foreground, encodings, marching), the networks'
//! shape, fresh optimizers, the checked split and the step's workspace.

use std::path::Path;

use nerf_data::{Dataset, TrainTestSplit};
use nerf_encoding::HashGridConfig;
use nerf_mlp::{Adam, AdamConfig};
use nerf_model::{
    ContractionConfig, DirectionEncoding, MarchConfig, Model, ModelConfig, NetworkShape,
    Optimizers, PerspectiveConfig, PoseRefinementConfig, PositionEncoding, SceneKind, scaled_pose,
    scene_scale_for,
};
use nerf_render::{Aabb, CONTRACTED_CUBE, TrainWorkspace};

use crate::config::{DirectionKind, ForwardMap, PositionKind};
use crate::{TrainConfig, TrainError, detect_scene};

/// The width of one training pixel at the scene box's centre, in model units: the median
/// over the training cameras of distance / focal length. Marching at this step samples the
/// scene as finely as the images resolve it, and no finer.
fn pixel_footprint(data: &Dataset, train_views: &[usize], scale: f64, aabb: &Aabb) -> f32 {
    let centre: [f64; 3] = std::array::from_fn(|i| 0.5 * f64::from(aabb.min[i] + aabb.max[i]));
    let mut widths: Vec<f64> = train_views
        .iter()
        .map(|&i| {
            let v = &data.views[i];
            let p = v.c2w.position().coords * scale;
            let d =
                ((p.x - centre[0]).powi(2) + (p.y - centre[1]).powi(2) + (p.z - centre[2]).powi(2))
                    .sqrt();
            d / v.intrinsics.fx.min(v.intrinsics.fy)
        })
        .filter(|w| w.is_finite() && *w > 0.0)
        .collect();
    widths.sort_by(f64::total_cmp);
    match widths.get(widths.len() / 2) {
        Some(&w) => w as f32,
        None => aabb.diagonal() / 128.0,
    }
}

/// The coarsest finest hash grid resolution [`grid_from_cameras`] picks.
pub const AUTO_FINEST_MIN: u32 = 512;
/// The finest it picks.
pub const AUTO_FINEST_MAX: u32 = 4096;
/// The table size (log2 entries per level) it picks at [`AUTO_FINEST_MIN`]; one more per
/// doubling of the finest resolution.
pub const AUTO_LOG2_TABLE_MIN: u32 = 17;

/// The hash grid an object requires, where the configuration leaves it to the cameras (0): two
/// cells of the finest level per training pixel's footprint across the scene box (`pixels_across`:
/// the box's longest side over the footprint), to a power of two in [[`AUTO_FINEST_MIN`],
/// [`AUTO_FINEST_MAX`]], and a table that doubles with each doubling of it, from
/// 2^[`AUTO_LOG2_TABLE_MIN`] (so that the finer levels keep about as many entries per cell as at
/// 512). The finest resolution and the log2 table size.
pub fn grid_from_cameras(pixels_across: f64) -> (u32, u32) {
    let wanted = (2.0 * pixels_across).clamp(1.0, f64::from(AUTO_FINEST_MAX));
    let finest = (wanted.ceil() as u32)
        .next_power_of_two()
        .clamp(AUTO_FINEST_MIN, AUTO_FINEST_MAX);
    let doublings = (finest / AUTO_FINEST_MIN).ilog2();
    (finest, AUTO_LOG2_TABLE_MIN + doublings)
}

/// The model settings for a configuration on a dataset: bounds and scene scale, the scene
/// box from the training cameras, encodings, marching.
///
/// # Errors
/// [`TrainError::Render`] when no scene box can be found.
pub fn model_config_for(
    c: &TrainConfig,
    data: &Dataset,
    train_views: &[usize],
) -> Result<ModelConfig, TrainError> {
    Ok(sized_model_config(c, data, train_views)?.0)
}

/// [`model_config_for`], with a sentence for each setting chosen from the cameras (the hash
/// grid's finest resolution and table size where the configuration gives 0).
///
/// # Errors
/// As [`model_config_for`].
pub fn sized_model_config(
    c: &TrainConfig,
    data: &Dataset,
    train_views: &[usize],
) -> Result<(ModelConfig, Vec<String>), TrainError> {
    let mut notes = Vec::new();
    let s = &c.sampling;
    let detection = detect_scene(data, train_views, s.scene);
    let near = if s.near > 0.0 { s.near } else { data.near };
    let far = if s.far > 0.0 {
        s.far
    } else if detection.kind == SceneKind::Object {
        object_far(data, train_views)
    } else {
        data.far
    };
    // Everything below is in model units.
    let scale = scene_scale_for(far);
    let (near, far) = (near * scale, far * scale);
    let hash = c.encoding.position == PositionKind::Hash;
    let o = &c.occupancy;
    let cameras: Vec<_> = train_views
        .iter()
        .map(|&i| {
            let v = &data.views[i];
            (scaled_pose(&v.c2w, scale), v.intrinsics)
        })
        .collect();
    // Unbounded space needs the marcher and the hash grid; other presets keep their box.
    let contracted = detection.kind != SceneKind::Object && hash && o.enabled;
    let (aabb, far) = if contracted {
        let foreground = foreground_box(&cameras, near, far, s.bounds_fraction, detection.kind)?;
        // Out to where the contraction leaves a hair of the cube: 256 foreground diagonals.
        (
            Some(foreground),
            far.max(256.0 * f64::from(foreground.diagonal())),
        )
    } else if hash || o.enabled {
        let b = nerf_render::scene_bounds(&cameras, near, far, s.bounds_fraction)?;
        (Some(b), far)
    } else {
        (None, far)
    };
    let perspective =
        if contracted && detection.kind == SceneKind::Forward && s.forward_map == ForwardMap::Ndc {
            Some(ndc_reference(&cameras, near)?)
        } else {
            None
        };
    // NDC's grid is at least twice as fine as the images' larger side, whatever is chosen.
    let ndc_finest = perspective
        .as_ref()
        .map(|_| ndc_finest_resolution(&cameras));
    let model_finest = |f: u32| ndc_finest.map_or(f, |n| f.max(n));
    let e = &c.encoding;
    let grid_box = |b: &Aabb| if contracted { CONTRACTED_CUBE } else { *b };
    let (mut finest, mut log2_table) = (e.hash_finest_resolution, e.hash_log2_table_size);
    if let (Some(b), true) = (&aabb, hash)
        && (finest == 0 || log2_table == 0)
    {
        // Contracted scenes keep the grid they were measured with until their sizing by
        // the cameras is.
        let (chosen, why) = if contracted {
            (
                (AUTO_FINEST_MIN, AUTO_LOG2_TABLE_MIN),
                "contracted scenes keep the preset's grid".to_string(),
            )
        } else {
            let footprint = f64::from(pixel_footprint(data, train_views, scale, b));
            let side = (0..3)
                .map(|i| f64::from(b.max[i] - b.min[i]))
                .fold(0.0, f64::max);
            let across = side / footprint.max(1e-12);
            (
                grid_from_cameras(across),
                format!(
                    "chosen from the cameras: a training pixel covers {footprint:.4} model units at the scene, so the scene box is {across:.0} pixels across and gets two cells per pixel, to a power of two in [{AUTO_FINEST_MIN}, {AUTO_FINEST_MAX}]"
                ),
            )
        };
        if finest == 0 {
            finest = chosen.0;
        }
        if log2_table == 0 {
            log2_table = chosen.1;
        }
        let raised = match ndc_finest {
            Some(n) if n > finest => {
                format!(", raised to {n} in NDC (at least twice the images' larger side)")
            }
            _ => String::new(),
        };
        notes.push(format!(
            "hash grid: finest resolution {}, 2^{log2_table} entries per level, {why}{raised} (--set hash_finest_resolution=... or hash_log2_table_size=... to choose)",
            model_finest(finest)
        ));
    }
    let position_encoding = match (&aabb, hash) {
        (Some(b), true) => PositionEncoding::HashGrid(HashGridConfig {
            levels: e.hash_levels,
            features: e.hash_features,
            log2_table_size: log2_table,
            base_resolution: e.hash_base_resolution,
            finest_resolution: model_finest(finest),
            aabb_min: grid_box(b).min.map(f64::from),
            aabb_max: grid_box(b).max.map(f64::from),
        }),
        _ => PositionEncoding::Frequency {
            frequencies: e.position_frequencies,
            include_input: e.include_input,
        },
    };
    let march = match &aabb {
        Some(b) if o.enabled => Some(MarchConfig {
            aabb_min: grid_box(b).min,
            aabb_max: grid_box(b).max,
            resolution: o.resolution,
            step: if o.march_steps > 0 {
                b.diagonal() / o.march_steps as f32
            } else {
                pixel_footprint(data, train_views, scale, b)
            },
            max_samples: o.max_samples,
            contraction: contracted.then_some(ContractionConfig {
                foreground_min: b.min,
                foreground_max: b.max,
                cone: o.cone,
                perspective,
            }),
        }),
        _ => None,
    };
    Ok((
        ModelConfig {
            position_encoding,
            direction_encoding: match e.direction {
                DirectionKind::Sh => DirectionEncoding::SphericalHarmonics {
                    degree: e.sh_degree,
                },
                DirectionKind::Frequency => DirectionEncoding::Frequency {
                    frequencies: e.direction_frequencies,
                    include_input: e.include_input,
                },
            },
            density: c.network.density,
            near: near as f32,
            far: far as f32,
            coarse_samples: s.coarse_samples,
            fine_samples: if o.enabled { 0 } else { s.fine_samples },
            background: data.background,
            pixel_offset: nerf_render::PIXEL_CENTRE,
            march,
            scene_scale: scale,
            scene: detection.kind,
            // Codes where photos differ: objects (rendered, one exposure) and forward-facing
            // captures (one short sweep under one light; fern at 3,626 steps: 25.17 dB without,
            // 24.95 and 24.93 with, over two seeds, and 3-4% faster per step) train without them.
            appearance: (c.network.appearance > 0
                && matches!(detection.kind, SceneKind::Unbounded | SceneKind::Walk))
            .then_some(nerf_model::AppearanceConfig {
                dim: c.network.appearance,
                images: train_views.len(),
            }),
            pose_refinement: (c.optimizer.pose_learning_rate > 0.0).then_some(
                PoseRefinementConfig {
                    images: train_views.len(),
                },
            ),
        },
        notes,
    ))
}

/// The reference camera of LLFF's normalised device coordinates (model units): the average
/// of the training cameras, the first one's focal lengths over its half width and height,
/// and 0.9 of the near bound (cameras in front of the average see a little nearer).
fn ndc_reference(
    cameras: &[(nerf_pose::CameraToWorld, nerf_pose::Intrinsics)],
    near: f64,
) -> Result<PerspectiveConfig, TrainError> {
    let poses: Vec<_> = cameras.iter().map(|(c, _)| *c).collect();
    let average = nerf_pose::average_pose(&poses)
        .map_err(|e| TrainError::Data(format!("the average camera for NDC: {e}")))?;
    let Some((_, k)) = cameras.first() else {
        return Err(TrainError::Data("no training camera for NDC".into()));
    };
    let r = average.rotation_matrix();
    let p = average.position();
    Ok(PerspectiveConfig {
        rotation: std::array::from_fn(|i| std::array::from_fn(|j| r[(i, j)] as f32)),
        origin: [p.x as f32, p.y as f32, p.z as f32],
        focal: [
            (k.fx / (0.5 * f64::from(k.width))) as f32,
            (k.fy / (0.5 * f64::from(k.height))) as f32,
        ],
        near: (0.9 * near) as f32,
    })
}

/// The finest hash grid level NDC needs: twice the training images' larger side, to a power
/// of two (at most [`MAX_NDC_FINEST`]). NDC spreads the reference frustum over `2 / m` of the
/// cube's half side (m = 1.25): this gives it about 1.6 cells per pixel. Fern at 504x378
/// gets 1024, where the presets' 512 gave 0.8 cells per pixel.
fn ndc_finest_resolution(cameras: &[(nerf_pose::CameraToWorld, nerf_pose::Intrinsics)]) -> u32 {
    let side = cameras
        .iter()
        .map(|(_, k)| k.width.max(k.height))
        .max()
        .unwrap_or(0);
    side.saturating_mul(2)
        .checked_next_power_of_two()
        .unwrap_or(MAX_NDC_FINEST)
        .min(MAX_NDC_FINEST)
}

/// The largest finest level [`ndc_finest_resolution`] gives.
const MAX_NDC_FINEST: u32 = 8192;

/// The far bound of an object scene: the 90th percentile of the training views' own far
/// bounds where the format gives them (COLMAP's, from the points each image sees), else the
/// dataset's. The scene-wide maximum follows a few stray points: on `lego_colmap` one view's
/// far is 11.8 where 90% are under 6.2, and the larger far cost 1.5x the samples per ray
/// (15 against 10) and a third of the steps in a fixed budget. An object's far only has to
/// reach past the object, which nearly every view's own bounds already do.
fn object_far(data: &Dataset, train_views: &[usize]) -> f64 {
    views_far(data, train_views).unwrap_or(data.far)
}

/// The 90th percentile of the training views' own far bounds (at most the dataset's), where
/// every view has one: COLMAP's and LLFF's, not Blender's.
fn views_far(data: &Dataset, train_views: &[usize]) -> Option<f64> {
    let mut fars: Vec<f64> = train_views
        .iter()
        .filter_map(|&i| data.views[i].far)
        .filter(|f| f.is_finite() && *f > data.near)
        .collect();
    if fars.is_empty() || fars.len() < train_views.len() {
        return None;
    }
    fars.sort_by(f64::total_cmp);
    let at = ((fars.len() - 1) as f64 * 0.9).round() as usize;
    Some(fars[at].min(data.far))
}

/// The depths a depth map's colours span for `model`'s renders of `data`, world units:
/// [`Model::depth_range`], its far end brought in to the 90th percentile of the training
/// views' own far bounds where the format gives them (COLMAP's, from the points each image
/// sees). Without that, a walk-through's colours reach twice its foreground box's diagonal
/// (about 67 units on the clubroom, whose photos see 2.7-10.5), and its depth maps are
/// nearly one colour.
pub fn depth_colour_range(model: &Model, data: &Dataset, train_views: &[usize]) -> (f32, f32) {
    let (near, far) = model.depth_range();
    match views_far(data, train_views).map(|f| f as f32) {
        Some(seen) if seen > near => (near, far.min(seen)),
        _ => (near, far),
    }
}

/// The foreground of a contracted scene (model units): for a forward-facing capture, what
/// half the cameras see between near and 2.5 x near (farther depths are contracted, so that
/// samples thin out in disparity, as NDC spaces them); otherwise the cameras' own box grown by
/// half its largest extent on every side: the object of a 360-degree capture stands inside the ring
/// of cameras, and a walk-through's cameras move inside the scene (mip-NeRF 360 likewise puts
/// the cameras inside the uncontracted region).
fn foreground_box(
    cameras: &[(nerf_pose::CameraToWorld, nerf_pose::Intrinsics)],
    near: f64,
    far: f64,
    fraction: f64,
    kind: SceneKind,
) -> Result<Aabb, TrainError> {
    if kind == SceneKind::Forward
        && let Ok(b) = nerf_render::scene_bounds(cameras, near, far.min(2.5 * near), fraction)
    {
        return Ok(b);
    }
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for (c2w, _) in cameras {
        let p = c2w.position();
        for i in 0..3 {
            lo[i] = lo[i].min(p[i]);
            hi[i] = hi[i].max(p[i]);
        }
    }
    // Grown by half the largest extent on every axis (cameras on a ring or in a plane look
    // above and below it), at least a tenth of the far bound.
    let pad = 0.5 * (0..3).map(|i| hi[i] - lo[i]).fold(0.1 * far, f64::max);
    Ok(Aabb::new(
        std::array::from_fn(|i| (lo[i] - pad) as f32),
        std::array::from_fn(|i| (hi[i] + pad) as f32),
    )?)
}

/// The colour branch's layers for `scene`: the configuration's, or with `colour_depth = 0`
/// two for an object (a second layer fits its view-dependent colour better) and one for
/// photos (a second layer gained nothing there and made training less stable).
pub fn colour_layers(c: &TrainConfig, scene: SceneKind) -> usize {
    match (c.network.colour_depth, scene) {
        (0, SceneKind::Object) => 2,
        (0, _) => 1,
        (d, _) => d,
    }
}

/// The networks' shape of a configuration for a scene of the kind given.
pub fn network_shape(c: &TrainConfig, scene: SceneKind) -> NetworkShape {
    NetworkShape {
        width: c.network.width,
        depth: c.network.depth,
        skips: c.network.skips.clone(),
        colour_width: c.network.colour_width,
        colour_depth: colour_layers(c, scene),
        view_directions: c.network.view_directions,
        fine: c.sampling.fine_samples > 0 && !c.occupancy.enabled,
    }
}

pub(super) fn fresh_optimizers(c: &TrainConfig, model: &Model) -> Result<Optimizers, TrainError> {
    let adam = AdamConfig {
        learning_rate: c.optimizer.learning_rate,
        beta2: c.optimizer.adam_beta2,
        epsilon: c.optimizer.adam_epsilon,
        ..AdamConfig::default()
    };
    let encoding = model.position_encoding().num_params();
    Ok(Optimizers {
        coarse: Some(Adam::new(adam, model.coarse().num_params())?),
        fine: match model.fine() {
            Some(f) => Some(Adam::new(adam, f.num_params())?),
            None => None,
        },
        position_encoding: if encoding > 0 {
            Some(Adam::new(adam, encoding)?)
        } else {
            None
        },
        appearance: match model.appearance_codes().len() {
            0 => None,
            n => Some(Adam::new(adam, n)?),
        },
        poses: match model.pose_corrections().len() {
            0 => None,
            n => Some(Adam::new(adam, n)?),
        },
    })
}

pub(super) fn checked_split(data: &Dataset, source: &Path) -> Result<TrainTestSplit, TrainError> {
    let split = data.train_test_split();
    if split.train.is_empty() {
        return Err(TrainError::Data(format!(
            "{}: no training views",
            source.display()
        )));
    }
    if split.test.is_empty() {
        return Err(TrainError::Data(format!(
            "{}: no held-out views (the test split is empty)",
            source.display()
        )));
    }
    Ok(split)
}

/// A workspace of `lanes` lanes that computes the rays' gradients when `model` refines its
/// training cameras.
pub(super) fn workspace_for(model: &Model, lanes: usize) -> TrainWorkspace {
    let mut w = TrainWorkspace::new(lanes);
    w.set_ray_gradients(!model.pose_corrections().is_empty());
    w
}

#[cfg(test)]
mod tests {
    use super::*;
    use nerf_pose::{Intrinsics, pose_spherical};

    /// `fast`'s colour branch follows the scene (two layers for an object, one for photos);
    /// a depth that is set is kept whatever the scene.
    #[test]
    fn the_hash_grid_follows_the_pixels_across_the_scene() {
        // Two cells per pixel, to a power of two, 512 to 4096; the table doubles with it.
        assert_eq!(grid_from_cameras(0.0), (512, 17));
        assert_eq!(grid_from_cameras(122.0), (512, 17));
        assert_eq!(grid_from_cameras(256.0), (512, 17));
        assert_eq!(grid_from_cameras(257.0), (1024, 18));
        assert_eq!(grid_from_cameras(978.0), (2048, 19));
        assert_eq!(grid_from_cameras(1e9), (4096, 20));
        assert_eq!(grid_from_cameras(f64::NAN).0, 512);
    }

    #[test]
    fn the_colour_layers_follow_the_scene_unless_set() {
        let fast = TrainConfig::fast();
        assert_eq!(fast.network.colour_depth, 0);
        let kinds = [
            (SceneKind::Object, 2),
            (SceneKind::Unbounded, 1),
            (SceneKind::Forward, 1),
            (SceneKind::Walk, 1),
        ];
        for (kind, layers) in kinds {
            assert_eq!(colour_layers(&fast, kind), layers, "{kind:?}");
            assert_eq!(network_shape(&fast, kind).colour_depth, layers, "{kind:?}");
            let set = fast.clone().set("colour_depth=3").unwrap();
            assert_eq!(colour_layers(&set, kind), 3, "{kind:?}");
        }
        assert_eq!(colour_layers(&TrainConfig::tiny(), SceneKind::Object), 1);
    }

    fn ring(fars: &[Option<f64>]) -> Dataset {
        let k = Intrinsics::pinhole(50.0, 50.0, 25.0, 25.0, 50, 50);
        let views = fars
            .iter()
            .enumerate()
            .map(|(i, &far)| nerf_data::View {
                path: "x.jpg".into(),
                c2w: pose_spherical(10.0 * i as f64, -30.0, 4.0),
                intrinsics: k,
                near: far.map(|_| 2.5),
                far,
            })
            .collect();
        Dataset {
            views,
            images: Vec::new(),
            splits: Default::default(),
            near: 2.5,
            far: fars.iter().flatten().fold(6.0, |a, &b| f64::max(a, b)),
            background: [1.0; 3],
            transparent: false,
            alphas: Vec::new(),
        }
    }

    /// Forward-facing cameras on a small grid, all looking down world -z.
    fn forward_rig() -> Dataset {
        let k = Intrinsics::pinhole(60.0, 60.0, 40.0, 30.0, 80, 60);
        let views = (0..9)
            .map(|i| nerf_data::View {
                path: "x.jpg".into(),
                c2w: nerf_pose::CameraToWorld::from_parts(
                    Default::default(),
                    nerf_pose::nalgebra::Vector3::new(
                        0.2 * (i % 3) as f64,
                        0.1 * (i / 3) as f64,
                        0.0,
                    ),
                ),
                intrinsics: k,
                near: Some(2.0),
                far: Some(20.0),
            })
            .collect();
        Dataset {
            views,
            images: Vec::new(),
            splits: Default::default(),
            near: 2.0,
            far: 20.0,
            background: [1.0; 3],
            transparent: false,
            alphas: Vec::new(),
        }
    }

    /// A forward scene in NDC: wide images raise the grid's finest level above what a
    /// contracted scene keeps, and the printed note says the number the model uses and why.
    #[test]
    fn the_note_names_ndcs_finest_level_where_it_raises_the_grid() {
        let mut data = forward_rig();
        for v in &mut data.views {
            v.intrinsics = Intrinsics::pinhole(300.0, 300.0, 200.0, 30.0, 400, 60);
        }
        let all: Vec<usize> = (0..9).collect();
        let (c, notes) = sized_model_config(&TrainConfig::fast(), &data, &all).unwrap();
        assert_eq!(c.scene, SceneKind::Forward);
        assert_eq!(c.position_encoding.finest_resolution(), Some(1024));
        let note = notes.iter().find(|n| n.starts_with("hash grid:")).unwrap();
        assert!(
            note.contains("finest resolution 1024,") && note.contains("raised to 1024 in NDC"),
            "{note}"
        );
    }

    /// The presets' `forward_map = "ndc"` gives a forward scene the perspective map of the
    /// average camera (its focal lengths over the half sizes, 0.9 of the near bound);
    /// `"box"` the box, and other kinds of scene the box whatever the setting.
    #[test]
    fn ndc_maps_a_forward_scene_from_the_average_camera() {
        let data = forward_rig();
        let all: Vec<usize> = (0..9).collect();
        let ndc = TrainConfig::fast();
        let c = model_config_for(&ndc, &data, &all).unwrap();
        assert_eq!(c.scene, SceneKind::Forward);
        // The preset has codes, but a forward-facing sweep trains without them.
        assert!(ndc.network.appearance > 0 && c.appearance.is_none());
        let p = c
            .march
            .as_ref()
            .unwrap()
            .contraction
            .as_ref()
            .unwrap()
            .perspective
            .unwrap();
        let scale = c.scene_scale as f32;
        assert!((p.near - 0.9 * 2.0 * scale).abs() < 1e-5, "{p:?}");
        assert_eq!(p.focal, [1.5, 2.0]);
        assert!(
            (p.origin[0] - 0.2 * scale).abs() < 1e-5 && (p.origin[1] - 0.1 * scale).abs() < 1e-5
        );
        // The model builds its marcher from it: the average camera's axis maps to the centre
        // line of the cube, its near plane to the front.
        let model = Model::init(c.clone(), &network_shape(&ndc, c.scene), 0).unwrap();
        let m = model.marcher().unwrap().contraction().unwrap();
        assert!(m.is_perspective());
        let q = m.contract([p.origin[0], p.origin[1], -p.near]);
        assert!(
            q[0].abs() < 1e-5 && q[1].abs() < 1e-5 && (q[2] + 2.0).abs() < 1e-5,
            "{q:?}"
        );
        // NDC's finest grid level: twice the larger side (80), to a power of two.
        let finest = |c: &ModelConfig| c.position_encoding.finest_resolution().unwrap_or(0);
        assert_eq!(finest(&c), 512);
        let mut coarse = ndc.clone();
        coarse.encoding.hash_finest_resolution = 64;
        assert_eq!(
            finest(&model_config_for(&coarse, &data, &all).unwrap()),
            256
        );
        let boxed =
            model_config_for(&ndc.clone().set("forward_map=box").unwrap(), &data, &all).unwrap();
        assert_eq!(finest(&boxed), 512);
        let mut boxed_coarse = coarse.clone().set("forward_map=box").unwrap();
        boxed_coarse.encoding.hash_finest_resolution = 64;
        assert_eq!(
            finest(&model_config_for(&boxed_coarse, &data, &all).unwrap()),
            64
        );
        assert!(
            boxed
                .march
                .unwrap()
                .contraction
                .unwrap()
                .perspective
                .is_none()
        );
        let ring = ring(&[None; 12]);
        let ring_views: Vec<usize> = (0..12).collect();
        let c = model_config_for(&ndc, &ring, &ring_views).unwrap();
        assert_eq!(c.scene, SceneKind::Unbounded);
        // A 360-degree capture of photos keeps its codes.
        assert_eq!(c.appearance.map(|a| a.dim), Some(ndc.network.appearance));
        assert!(
            c.march
                .and_then(|m| m.contraction)
                .is_none_or(|c| c.perspective.is_none())
        );
    }

    #[test]
    fn depth_colours_span_what_the_training_views_see() {
        // 19 views see out to 5.0-5.9; two see stray points at 40 and 50.
        let mut fars: Vec<Option<f64>> = (0..19).map(|i| Some(5.0 + 0.05 * i as f64)).collect();
        fars.extend([Some(40.0), Some(50.0)]);
        let model_of = |data: &Dataset, views: &[usize]| {
            let c = TrainConfig::fast();
            let mc = model_config_for(&c, data, views).unwrap();
            Model::init(mc, &network_shape(&c, SceneKind::Unbounded), 0).unwrap()
        };
        let all: Vec<usize> = (0..fars.len()).collect();
        let seen = ring(&fars);
        let model = model_of(&seen, &all);
        let (near, far) = model.depth_range();
        let (n, f) = depth_colour_range(&model, &seen, &all);
        assert_eq!(n, near);
        assert!(f < far && (5.8..=6.0).contains(&f), "{f} of {near}..{far}");
        // Without per-view bounds the model's range stays.
        let blind = ring(&[None; 12]);
        let twelve: Vec<usize> = (0..12).collect();
        let model = model_of(&blind, &twelve);
        assert_eq!(
            depth_colour_range(&model, &blind, &twelve),
            model.depth_range()
        );
    }

    #[test]
    fn an_objects_far_ignores_a_few_stray_views() {
        // 19 views see the object out to 5.0-5.9; two see stray points at 11 and 12.
        let mut fars: Vec<Option<f64>> = (0..19).map(|i| Some(5.0 + 0.05 * i as f64)).collect();
        fars.extend([Some(11.0), Some(12.0)]);
        let data = ring(&fars);
        let all: Vec<usize> = (0..fars.len()).collect();
        let far = object_far(&data, &all);
        assert!((5.8..=6.0).contains(&far), "far {far}");
        // Leaving the two stray views out of training changes nothing.
        assert!((5.8..=6.0).contains(&object_far(&data, &all[..19])));
        // Without per-view bounds (Blender), or with only some, the dataset's far stays.
        let mut partial = fars.clone();
        partial[3] = None;
        assert_eq!(object_far(&ring(&partial), &all), 12.0);
        assert_eq!(object_far(&ring(&[None; 5]), &[0, 1, 2, 3, 4]), 6.0);
    }
}
