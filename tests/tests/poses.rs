//! Property tests of rigid poses, axis conventions, camera paths, pose statistics, Umeyama
//! alignment and the fly-through controller (nerf-pose).
#![allow(clippy::unwrap_used)]

use approx::assert_relative_eq;
use nalgebra::{Matrix4, Point3, UnitQuaternion, Vector3};
use nerf_pose::strategies::{camera_on_sphere, point3, rigid_pose, unit_quaternion};
use nerf_pose::{
    CameraAxes, CameraToWorld, Move, OrbitConfig, PoseError, Similarity, SpiralConfig, Turn,
    WorldToCamera, average_pose, centre_of_attention, fly, look_at, mean_camera_centre, mean_up,
    orbit, pose_spherical, rotation_aligning, scale_to_mean_radius, spiral, turn, umeyama,
};
use proptest::prelude::*;

fn max_abs(m: &Matrix4<f64>) -> f64 {
    m.amax()
}

/// The angle in radians between two rotations.
fn angle_between(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
    a.angle_to(b)
}

proptest! {
    /// c2w.inverse() composed with c2w is the identity, both ways.
    #[test]
    fn inverse_composes_to_identity(c2w in rigid_pose(100.0)) {
        let w2c = c2w.inverse();
        prop_assert!(max_abs(&(w2c.to_matrix() * c2w.to_matrix() - Matrix4::identity())) < 1e-12);
        prop_assert!(max_abs(&(c2w.to_matrix() * w2c.to_matrix() - Matrix4::identity())) < 1e-12);
        let back = w2c.inverse();
        prop_assert!(max_abs(&(back.to_matrix() - c2w.to_matrix())) < 1e-12);
    }

    /// The camera centre of a W2C, -R^T t, equals the translation of its C2W.
    #[test]
    fn camera_centre_is_c2w_translation(q in unit_quaternion(), t in point3(100.0)) {
        let w2c = WorldToCamera::from_parts(q, t.coords);
        let centre = w2c.camera_centre();
        let expected = -(q.to_rotation_matrix().matrix().transpose() * t.coords);
        prop_assert!((centre.coords - expected).amax() < 1e-12);
        prop_assert!((w2c.inverse().position() - centre).amax() < 1e-12);
        // The centre maps to the camera-frame origin.
        prop_assert!(w2c.world_to_camera(&centre).coords.amax() < 1e-12);
    }

    /// 4x4 matrices round-trip through the checked reader.
    #[test]
    fn matrix_round_trip(c2w in rigid_pose(100.0)) {
        let m = c2w.to_matrix();
        let back = CameraToWorld::try_from_matrix(&m, 1e-9).unwrap();
        prop_assert!(max_abs(&(back.to_matrix() - m)) < 1e-12);
    }

    /// A rotation block perturbed by 1e-4 is rejected by the strict reader and repaired by
    /// the re-orthonormalising one.
    #[test]
    fn reorthonormalising_reader(c2w in rigid_pose(10.0), noise in prop::array::uniform9(-1e-4..1e-4_f64)) {
        let mut m = c2w.to_matrix();
        for (i, n) in noise.iter().enumerate() {
            m[(i / 3, i % 3)] += n;
        }
        let err = nerf_pose::orthonormality_error(&m.fixed_view::<3, 3>(0, 0).into_owned());
        prop_assume!(err > 1e-7);
        let strict = CameraToWorld::try_from_matrix(&m, 1e-8);
        prop_assert!(matches!(strict, Err(PoseError::NotOrthonormal { .. })), "strict accepted {:?}", strict);
        let repaired = CameraToWorld::from_matrix_reorthonormalized(&m, 1e-2).unwrap();
        prop_assert!(angle_between(&repaired.rotation(), &c2w.rotation()) < 1e-3);
        prop_assert!((repaired.position() - c2w.position()).amax() < 1e-12);
    }

    /// OpenCV -> OpenGL -> OpenCV is the identity, for both pose directions; the centre stays.
    #[test]
    fn axis_conversion_round_trip(c2w in rigid_pose(100.0)) {
        let gl = c2w.convert_axes(CameraAxes::OpenCv, CameraAxes::OpenGl);
        let cv = gl.convert_axes(CameraAxes::OpenGl, CameraAxes::OpenCv);
        prop_assert!(max_abs(&(cv.to_matrix() - c2w.to_matrix())) < 1e-12);
        prop_assert!((gl.position() - c2w.position()).amax() < 1e-12);
        // The view direction is the same physical direction in both conventions.
        let cv_forward = c2w.direction_to_world(&CameraAxes::OpenCv.forward());
        prop_assert!((gl.forward().into_inner() - cv_forward).amax() < 1e-12);
        let cv_up = c2w.direction_to_world(&CameraAxes::OpenCv.up());
        prop_assert!((gl.up().into_inner() - cv_up).amax() < 1e-12);
        let w2c = c2w.inverse();
        let w2c_back = w2c.convert_axes(CameraAxes::OpenCv, CameraAxes::OpenGl)
            .convert_axes(CameraAxes::OpenGl, CameraAxes::OpenCv);
        prop_assert!(max_abs(&(w2c_back.to_matrix() - w2c.to_matrix())) < 1e-12);
    }

    /// Every orbit pose is at the given radius and elevation and looks at the target.
    #[test]
    fn orbit_looks_at_target(
        frames in 1..64_usize,
        elevation in -89.0..89.0_f64,
        radius in 1e-3..1e3_f64,
        target in point3(10.0),
        up in prop::array::uniform3(-1.0..1.0_f64),
    ) {
        let up = Vector3::from(up);
        prop_assume!(up.norm() > 1e-3);
        let config = OrbitConfig { frames, elevation_deg: elevation, radius, target, up, start_azimuth_deg: 0.0 };
        let poses = orbit(&config).unwrap();
        prop_assert_eq!(poses.len(), frames);
        let up = up.normalize();
        for p in &poses {
            let offset = p.position() - target;
            prop_assert!((offset.norm() / radius - 1.0).abs() < 1e-9);
            let sin_elevation = offset.normalize().dot(&up);
            prop_assert!((sin_elevation - elevation.to_radians().sin()).abs() < 1e-9);
            let to_target = (target - p.position()).normalize();
            prop_assert!((p.forward().into_inner() - to_target).amax() < 1e-9);
            // Level horizon: the camera's right axis is perpendicular to the world up.
            prop_assert!(p.right().dot(&up).abs() < 1e-9);
        }
    }

    /// The original NeRF's pose_spherical: the camera is at `radius` and looks at the origin.
    #[test]
    fn pose_spherical_looks_at_origin(theta in -360.0..360.0_f64, phi in -89.0..89.0_f64, radius in 0.1..100.0_f64) {
        let p = pose_spherical(theta, phi, radius);
        prop_assert!((p.position().coords.norm() - radius).abs() < 1e-9 * radius);
        let to_origin = -p.position().coords.normalize();
        prop_assert!((p.forward().into_inner() - to_origin).amax() < 1e-9);
        // Elevation is -phi (the original renders videos with phi = -30, from above).
        prop_assert!((p.position().z / radius - (-phi).to_radians().sin()).abs() < 1e-9);
        prop_assert!(p.right().z.abs() < 1e-9);
    }

    /// Umeyama recovers a random similarity with scale in 1e-3..1e3 from noiseless points.
    #[test]
    fn umeyama_recovers_similarity(
        log_scale in -3.0..3.0_f64,
        rotation in unit_quaternion(),
        translation in point3(100.0),
        points in prop::collection::vec(point3(10.0), 3..40),
    ) {
        let truth = Similarity { scale: 10f64.powf(log_scale), rotation, translation: translation.coords };
        let dst: Vec<_> = points.iter().map(|p| truth.apply_point(p)).collect();
        let found = match umeyama(&points, &dst) {
            Ok(found) => found,
            // Random points can be (nearly) collinear: then the error must say so.
            Err(e) => {
                prop_assert!(matches!(e, PoseError::DegeneratePoints { .. }), "{e}");
                return Ok(());
            }
        };
        // Conditioning: skip sets that are close to collinear, where 1e-9 is not attainable.
        let centroid = points.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / points.len() as f64;
        let spread = nalgebra::Matrix3::from_fn(|i, j| {
            points.iter().map(|p| (p[i] - centroid[i]) * (p[j] - centroid[j])).sum::<f64>()
        });
        let eig = nalgebra::SymmetricEigen::new(spread).eigenvalues;
        let mut e = [eig[0], eig[1], eig[2]];
        e.sort_by(|a, b| b.total_cmp(a));
        prop_assume!(e[1] > 1e-3 * e[0]);
        prop_assert!((found.scale / truth.scale - 1.0).abs() < 1e-9);
        prop_assert!(angle_between(&found.rotation, &truth.rotation) < 1e-9);
        let t_scale = truth.translation.norm() + truth.scale * 10.0;
        prop_assert!((found.translation - truth.translation).norm() < 1e-9 * t_scale);
    }

    /// Cameras on a sphere looking at the origin: the centre of attention is the origin, the
    /// mean up is +z-ish, and rescaling reaches the target radius.
    #[test]
    fn statistics_of_an_object_capture(poses in prop::collection::vec(camera_on_sphere(2.0..6.0), 3..30)) {
        let axes_spread = poses.iter().map(|p| p.forward().into_inner()).fold(nalgebra::Matrix3::zeros(), |a, d| a + (nalgebra::Matrix3::identity() - d * d.transpose()));
        prop_assume!(nalgebra::SymmetricEigen::new(axes_spread / poses.len() as f64).eigenvalues.min() > 1e-3);
        let c = centre_of_attention(&poses).unwrap();
        prop_assert!(c.coords.norm() < 1e-9);
        let up = mean_up(&poses).unwrap();
        prop_assert!(up.z > 0.0);
        let s = scale_to_mean_radius(&poses, &c, 4.0).unwrap();
        let mean = poses.iter().map(|p| (p.position() - c).norm() * s).sum::<f64>() / poses.len() as f64;
        prop_assert!((mean - 4.0).abs() < 1e-9);
    }

    /// Cameras on a ring within 20 degrees of the horizon keep their mean up when up to a
    /// fifth of them lie on their side or stand on their head (photos stored turned, as
    /// COLMAP models them): each such camera counts with its axis that points up.
    #[test]
    fn turned_cameras_keep_the_mean_up(
        ring in prop::collection::vec((0.0..std::f64::consts::TAU, -20.0..20.0_f64, 2.0..6.0_f64), 5..30),
        turns in prop::collection::vec(prop::sample::select(vec![0_u8, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1, 2, 3]), 30),
    ) {
        let poses: Vec<CameraToWorld> = ring
            .iter()
            .map(|&(azimuth, elevation, r)| {
                let e = elevation.to_radians();
                let at = Point3::new(r * e.cos() * azimuth.cos(), r * e.cos() * azimuth.sin(), r * e.sin());
                look_at(&at, &Point3::origin(), &Vector3::z()).unwrap()
            })
            .collect();
        let turns = &turns[..poses.len()];
        prop_assume!(5 * turns.iter().filter(|&&k| k > 0).count() <= poses.len());
        let turned: Vec<CameraToWorld> = poses
            .iter()
            .zip(turns)
            .map(|(p, &k)| {
                let roll = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), f64::from(k) * std::f64::consts::FRAC_PI_2);
                CameraToWorld::from_parts(p.rotation() * roll, p.translation())
            })
            .collect();
        let (upright, found) = (mean_up(&poses).unwrap(), mean_up(&turned).unwrap());
        prop_assert!((upright.into_inner() - found.into_inner()).norm() < 1e-9, "{upright:?} against {found:?}");
        // Upright cameras: the plain sum of their up vectors.
        let sum = poses.iter().fold(Vector3::zeros(), |a, p| a + p.up().into_inner());
        prop_assert!((upright.into_inner() - sum.normalize()).norm() < 1e-15);
    }

    /// rotation_aligning maps `from` onto `to`, including opposite vectors.
    #[test]
    fn rotation_aligning_maps_directions(a in prop::array::uniform3(-1.0..1.0_f64), b in prop::array::uniform3(-1.0..1.0_f64), opposite in any::<bool>()) {
        let a = Vector3::from(a);
        let b = if opposite { -a } else { Vector3::from(b) };
        prop_assume!(a.norm() > 1e-3 && b.norm() > 1e-3);
        let (ua, ub) = (nalgebra::Unit::new_normalize(a), nalgebra::Unit::new_normalize(b));
        let r = rotation_aligning(&ua, &ub);
        prop_assert!((r * ua.into_inner() - ub.into_inner()).amax() < 1e-9);
    }

    /// A similarity applied to a pose and then inverted gives the pose back; scales of 1e-6
    /// and 1e6 stay finite and rigid.
    #[test]
    fn similarity_of_poses(c2w in rigid_pose(100.0), q in unit_quaternion(), t in point3(100.0), big in any::<bool>()) {
        let s = Similarity { scale: if big { 1e6 } else { 1e-6 }, rotation: q, translation: t.coords };
        let moved = s.apply_pose(&c2w);
        prop_assert!(moved.is_finite());
        let r = moved.rotation_matrix();
        prop_assert!(nerf_pose::orthonormality_error(&r) < 1e-12);
        let back = s.inverse().apply_pose(&moved);
        prop_assert!((back.position() - c2w.position()).norm() < 1e-6 * (1.0 + c2w.position().coords.norm()));
        prop_assert!(angle_between(&back.rotation(), &c2w.rotation()) < 1e-12);
        let composed = s.inverse().after(&s);
        prop_assert!((composed.scale - 1.0).abs() < 1e-12);
    }

    /// Controller: W moves along -z, A along -x; turning keeps the position.
    #[test]
    fn controller_moves(c2w in rigid_pose(10.0), step in 1e-3..10.0_f64, angle in -3.0..3.0_f64) {
        let w = fly(&c2w, Move::Forward, step);
        prop_assert!((w.position() - (c2w.position() + step * c2w.forward().into_inner())).amax() < 1e-9);
        let a = fly(&c2w, Move::Left, step);
        prop_assert!((a.position() - (c2w.position() - step * c2w.right().into_inner())).amax() < 1e-9);
        // right = view x up
        let right = c2w.forward().cross(&c2w.up());
        prop_assert!((right - c2w.right().into_inner()).amax() < 1e-12);
        let back = fly(&fly(&c2w, Move::Up, step), Move::Down, step);
        prop_assert!((back.position() - c2w.position()).amax() < 1e-9);
        for t in [Turn::Left, Turn::Right, Turn::Up, Turn::Down] {
            let turned = turn(&c2w, t, angle);
            prop_assert!((turned.position() - c2w.position()).amax() < 1e-12);
            prop_assert!((angle_between(&turned.rotation(), &c2w.rotation()) - angle.abs()).abs() < 1e-9);
        }
        // Yaw keeps the camera's up axis; pitch keeps its right axis.
        let yawed = turn(&c2w, Turn::Left, angle);
        prop_assert!((yawed.up().into_inner() - c2w.up().into_inner()).amax() < 1e-9);
        let pitched = turn(&c2w, Turn::Up, angle);
        prop_assert!((pitched.right().into_inner() - c2w.right().into_inner()).amax() < 1e-9);
    }
}

#[test]
fn turning_left_swings_the_view_left() {
    let c2w = look_at(
        &Point3::new(0.0, 0.0, 0.0),
        &Point3::new(0.0, 1.0, 0.0),
        &Vector3::z(),
    )
    .unwrap();
    let left = turn(&c2w, Turn::Left, 0.1);
    // Looking along +y with +z up, the left is -x.
    assert!(left.forward().x < 0.0);
    let up = turn(&c2w, Turn::Up, 0.1);
    assert!(up.forward().z > 0.0);
}

#[test]
fn look_at_degenerate_up_is_a_typed_error() {
    let eye = Point3::new(0.0, 0.0, 5.0);
    for up in [
        Vector3::z(),
        -Vector3::z(),
        Vector3::new(0.0, 0.0, 1e300),
        Vector3::new(0.0, 0.0, -1e-300),
    ] {
        assert_eq!(
            look_at(&eye, &Point3::origin(), &up),
            Err(PoseError::UpParallelToView),
            "up {up:?}"
        );
    }
    assert!(matches!(
        look_at(&eye, &eye, &Vector3::y()),
        Err(PoseError::ZeroVector { .. })
    ));
    assert!(matches!(
        look_at(&eye, &Point3::origin(), &Vector3::zeros()),
        Err(PoseError::ZeroVector { .. })
    ));
    assert!(matches!(
        look_at(
            &Point3::new(f64::MAX, 0.0, 0.0),
            &Point3::new(-f64::MAX, 0.0, 0.0),
            &Vector3::z()
        ),
        Err(PoseError::NonFinite { .. })
    ));
    assert!(matches!(
        look_at(
            &Point3::new(f64::NAN, 0.0, 0.0),
            &Point3::origin(),
            &Vector3::z()
        ),
        Err(PoseError::NonFinite { .. })
    ));
}

#[test]
fn look_at_at_extreme_scales_is_finite() {
    for s in [1e-300, 1e-6, 1e6, 1e300] {
        let c2w = look_at(&Point3::new(s, -s, s), &Point3::origin(), &Vector3::z()).unwrap();
        assert!(c2w.is_finite(), "scale {s}");
        let to_origin = -Vector3::new(1.0, -1.0, 1.0).normalize();
        assert_relative_eq!(c2w.forward().into_inner(), to_origin, epsilon = 1e-12);
    }
}

#[test]
fn matrix_reader_errors() {
    let mut m = Matrix4::identity();
    m[(3, 0)] = 0.5;
    assert!(matches!(
        CameraToWorld::try_from_matrix(&m, 1e-6),
        Err(PoseError::BadBottomRow { .. })
    ));
    let mut m = Matrix4::identity();
    m[(2, 3)] = f64::NAN;
    assert_eq!(
        WorldToCamera::try_from_matrix(&m, 1e-6),
        Err(PoseError::NonFiniteMatrix {
            what: "4x4 pose matrix",
            row: 2,
            col: 3
        })
    );
    let mirror = Matrix4::from_diagonal(&nalgebra::Vector4::new(-1.0, 1.0, 1.0, 1.0));
    assert!(matches!(
        CameraToWorld::try_from_matrix(&mirror, 1e-6),
        Err(PoseError::Reflection { .. })
    ));
    let scaled = Matrix4::from_diagonal(&nalgebra::Vector4::new(2.0, 2.0, 2.0, 1.0));
    assert!(matches!(
        CameraToWorld::from_matrix_reorthonormalized(&scaled, 1e-2),
        Err(PoseError::NotOrthonormal { .. })
    ));
}

#[test]
fn poses_scaled_to_extremes_keep_their_statistics() {
    let poses = orbit(&OrbitConfig::default()).unwrap();
    for scale in [1e-6, 1e6] {
        let s = Similarity::scaling(scale).unwrap();
        let scaled: Vec<_> = poses.iter().map(|p| s.apply_pose(p)).collect();
        let c = centre_of_attention(&scaled).unwrap();
        assert!(c.coords.norm() < 1e-9 * scale, "scale {scale}: {c:?}");
        let k = scale_to_mean_radius(&scaled, &c, 4.0).unwrap();
        assert_relative_eq!(k * scale, 1.0, epsilon = 1e-9);
        // A full orbit's orientations cancel out (no mean rotation); an arc of it has one.
        assert!(matches!(
            average_pose(&scaled),
            Err(PoseError::DegeneratePoints { .. })
        ));
        let avg = average_pose(&scaled[..5]).unwrap();
        assert!(avg.is_finite());
        assert_relative_eq!(
            avg.position(),
            mean_camera_centre(&scaled[..5]).unwrap(),
            epsilon = 1e-12 * scale
        );
        let m = scaled[3].to_matrix();
        let back = CameraToWorld::try_from_matrix(&m, 1e-9).unwrap();
        assert!((back.position() - scaled[3].position()).norm() <= 1e-9 * scale);
    }
    assert!(Similarity::scaling(0.0).is_err());
    assert!(Similarity::scaling(f64::INFINITY).is_err());
}

#[test]
fn statistics_errors() {
    assert!(matches!(
        mean_camera_centre(&[]),
        Err(PoseError::TooFew { .. })
    ));
    // Forward-facing cameras: parallel axes have no centre of attention.
    let poses: Vec<_> = (0..5)
        .map(|i| {
            CameraToWorld::from_parts(UnitQuaternion::identity(), Vector3::new(i as f64, 0.0, 0.0))
        })
        .collect();
    assert_eq!(centre_of_attention(&poses), Err(PoseError::ParallelAxes));
    let c = mean_camera_centre(&poses).unwrap();
    assert_relative_eq!(c, Point3::new(2.0, 0.0, 0.0), epsilon = 1e-12);
    // The average of identical orientations is that orientation.
    let avg = average_pose(&poses).unwrap();
    assert!(avg.rotation().angle() < 1e-12);
    assert!(matches!(
        scale_to_mean_radius(
            &[CameraToWorld::from_parts(
                UnitQuaternion::identity(),
                Vector3::zeros()
            )],
            &Point3::origin(),
            4.0
        ),
        Err(PoseError::DegeneratePoints { .. })
    ));
    let collinear: Vec<_> = (0..5)
        .map(|i| Point3::new(i as f64, 2.0 * i as f64, 0.0))
        .collect();
    assert!(matches!(
        umeyama(&collinear, &collinear),
        Err(PoseError::DegeneratePoints { .. })
    ));
    assert!(matches!(
        umeyama(&collinear[..2], &collinear[..2]),
        Err(PoseError::TooFew { .. })
    ));
    assert!(matches!(
        umeyama(&collinear, &collinear[..3]),
        Err(PoseError::LengthMismatch { .. })
    ));
    let orbit_err = orbit(&OrbitConfig {
        elevation_deg: 90.0,
        ..OrbitConfig::default()
    });
    assert!(matches!(orbit_err, Err(PoseError::InvalidParameter { .. })));
    let orbit_err = orbit(&OrbitConfig {
        radius: f64::NAN,
        ..OrbitConfig::default()
    });
    assert!(matches!(orbit_err, Err(PoseError::InvalidParameter { .. })));
}

#[test]
fn average_pose_of_symmetric_orientations() {
    // Cameras yawed +-20 degrees about +y average to the unyawed camera.
    let base = CameraToWorld::from_parts(UnitQuaternion::identity(), Vector3::zeros());
    let poses = [
        turn(&base, Turn::Left, 0.35),
        turn(&base, Turn::Right, 0.35),
    ];
    let avg = average_pose(&poses).unwrap();
    assert!(avg.rotation().angle() < 1e-12);
}

#[test]
fn spiral_looks_at_its_focus() {
    let centre = look_at(
        &Point3::new(0.0, 0.0, 0.0),
        &Point3::new(0.0, 0.0, -1.0),
        &Vector3::y(),
    )
    .unwrap();
    let config = SpiralConfig {
        centre,
        radii: Vector3::new(0.3, 0.2, 0.1),
        focus_distance: 5.0,
        rotations: 2.0,
        z_rate: 0.5,
        frames: 60,
    };
    let poses = spiral(&config).unwrap();
    assert_eq!(poses.len(), 60);
    let focus = Point3::new(0.0, 0.0, -5.0);
    for p in &poses {
        let to_focus = (focus - p.position()).normalize();
        assert_relative_eq!(p.forward().into_inner(), to_focus, epsilon = 1e-12);
        let offset = p.position().coords;
        assert!(
            offset.x.abs() <= 0.3 + 1e-12
                && offset.y.abs() <= 0.2 + 1e-12
                && offset.z.abs() <= 0.1 + 1e-12
        );
    }
    // The first frame sits at +x amplitude.
    assert_relative_eq!(
        poses[0].position(),
        Point3::new(0.3, 0.0, 0.0),
        epsilon = 1e-12
    );
    assert!(
        spiral(&SpiralConfig {
            frames: 0,
            ..config.clone()
        })
        .is_err()
    );
    assert!(
        spiral(&SpiralConfig {
            focus_distance: -1.0,
            ..config
        })
        .is_err()
    );
}

#[test]
fn colmap_to_nerf_worked_example() {
    // A COLMAP camera 4 units from the origin on the world -y axis, looking at the origin with
    // world +z up. In OpenCV axes its rotation maps world to camera: x_c = x_w, y_c = -z_w,
    // z_c = y_w; that is a quarter turn about x, q = (cos 45, -sin 45, 0, 0) ... checked here
    // against an independent construction through look_at.
    let h = std::f64::consts::FRAC_1_SQRT_2;
    let w2c = WorldToCamera::from_colmap([h, h, 0.0, 0.0], [0.0, 0.0, 4.0]).unwrap();
    let c2w = w2c
        .inverse()
        .convert_axes(CameraAxes::OpenCv, CameraAxes::OpenGl);
    let expected = look_at(
        &Point3::new(0.0, -4.0, 0.0),
        &Point3::origin(),
        &Vector3::z(),
    )
    .unwrap();
    assert_relative_eq!(c2w.to_matrix(), expected.to_matrix(), epsilon = 1e-12);
}

#[test]
fn robust_umeyama_sets_a_gross_outlier_aside() {
    let truth = Similarity {
        scale: 0.7,
        rotation: UnitQuaternion::from_euler_angles(0.3, -0.2, 2.0),
        translation: Vector3::new(0.5, 1.0, -2.0),
    };
    let src: Vec<_> = (0..30)
        .map(|i| {
            let a = i as f64 * 0.7;
            Point3::new(4.0 * a.cos(), 4.0 * a.sin(), (i % 5) as f64 - 2.0)
        })
        .collect();
    let mut dst: Vec<_> = src.iter().map(|p| truth.apply_point(p)).collect();
    dst[7] += Vector3::new(5.0, -3.0, 1.0);
    let plain = umeyama(&src, &dst).unwrap();
    assert!(
        (plain.scale - truth.scale).abs() > 1e-3,
        "the outlier should spoil a plain fit"
    );
    let fit = nerf_pose::umeyama_robust(&src, &dst, 3.0, 1e-9).unwrap();
    assert_eq!(fit.inliers.iter().filter(|k| !**k).count(), 1);
    assert!(!fit.inliers[7]);
    assert!((fit.similarity.scale - truth.scale).abs() < 1e-9);
    assert!(fit.similarity.rotation.angle_to(&truth.rotation) < 1e-9);
}
