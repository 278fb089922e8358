//! Small rigid corrections of camera poses, learned with a scene (pose refinement): how a
//! correction moves a camera's rays, the gradient of a loss with respect to it, and the
//! removal of the motion that all cameras can share without changing what they see.

use nalgebra::{Matrix3, Rotation3, SMatrix, SVector, UnitQuaternion, Vector3};

use crate::CameraToWorld;

/// A camera's correction: its centre moved by `translation` and its orientation turned by
/// `exp(rotation)` about that centre (axis times angle in radians, world axes). The zero
/// correction leaves the camera as it is.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PoseCorrection {
    /// Axis-angle rotation, world axes.
    pub rotation: Vector3<f64>,
    /// Translation of the camera centre, world units.
    pub translation: Vector3<f64>,
}

/// The gradient of a loss with respect to a [`PoseCorrection`]'s six numbers.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct CorrectionGradient {
    /// `dL/d rotation`.
    pub rotation: Vector3<f64>,
    /// `dL/d translation`.
    pub translation: Vector3<f64>,
}

/// The skew matrix of `w` (`skew(w) v = w x v`).
fn skew(w: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -w.z, w.y, w.z, 0.0, -w.x, -w.y, w.x, 0.0)
}

impl PoseCorrection {
    /// From six numbers: rotation then translation.
    pub fn from_slice(v: &[f32; 6]) -> Self {
        let f = |i: usize| f64::from(v[i]);
        Self {
            rotation: Vector3::new(f(0), f(1), f(2)),
            translation: Vector3::new(f(3), f(4), f(5)),
        }
    }

    /// The rotation matrix `exp(rotation)`.
    pub fn rotation_matrix(&self) -> Matrix3<f64> {
        *Rotation3::new(self.rotation).matrix()
    }

    /// The corrected camera: its orientation turned by `exp(rotation)` and its centre moved
    /// by `translation / scale` (`scale`: the model's units per world unit, where the
    /// correction was learned; 1 for a correction in world units). The rays of the result
    /// are `apply`'s.
    pub fn apply_to_pose(&self, c2w: &CameraToWorld, scale: f64) -> CameraToWorld {
        let turn = UnitQuaternion::from_rotation_matrix(&Rotation3::new(self.rotation));
        CameraToWorld::from_parts(
            turn * c2w.rotation(),
            c2w.position().coords + self.translation / scale,
        )
    }

    /// A ray of the camera, corrected: origin `o + translation`, direction `R d`.
    pub fn apply(&self, origin: [f32; 3], direction: [f32; 3]) -> ([f32; 3], [f32; 3]) {
        let r = self.rotation_matrix();
        let d = r * Vector3::new(
            f64::from(direction[0]),
            f64::from(direction[1]),
            f64::from(direction[2]),
        );
        (
            std::array::from_fn(|i| (f64::from(origin[i]) + self.translation[i]) as f32),
            std::array::from_fn(|i| d[i] as f32),
        )
    }

    /// SO(3)'s left Jacobian at `rotation`: `exp(rotation + e) = exp(J e) exp(rotation)`
    /// to first order in `e`.
    fn left_jacobian(&self) -> Matrix3<f64> {
        let w = self.rotation;
        let theta = w.norm();
        let k = skew(&w);
        // Taylor series below a hundredth of a radian, where the closed form cancels.
        let (a, b) = if theta < 1e-2 {
            let t2 = theta * theta;
            (0.5 - t2 / 24.0, 1.0 / 6.0 - t2 / 120.0)
        } else {
            (
                (1.0 - theta.cos()) / (theta * theta),
                (theta - theta.sin()) / (theta * theta * theta),
            )
        };
        Matrix3::identity() + k * a + k * k * b
    }

    /// The gradient with respect to this correction of a loss whose gradients with respect
    /// to the corrected rays are `rays`: each `(corrected direction, dL/d origin, dL/d
    /// direction)`.
    pub fn gradient(
        &self,
        rays: impl IntoIterator<Item = ([f32; 3], [f32; 3], [f32; 3])>,
    ) -> CorrectionGradient {
        let v = |a: [f32; 3]| Vector3::new(f64::from(a[0]), f64::from(a[1]), f64::from(a[2]));
        let mut translation = Vector3::zeros();
        // With respect to a rotation applied after the correction's (left perturbation).
        let mut turn = Vector3::zeros();
        for (d, g_o, g_d) in rays {
            translation += v(g_o);
            turn += v(d).cross(&v(g_d));
        }
        CorrectionGradient {
            rotation: self.left_jacobian().transpose() * turn,
            translation,
        }
    }
}

/// Removes from `corrections` (one per camera, cameras centred at `centres`) the motion all
/// cameras can share without changing what they see against each other: to first order a
/// common rotation and scaling about the cameras' centroid and a common translation. It is
/// the least-squares fit of that motion, subtracted; without it a scene and all its cameras
/// may drift together, and views that were not refined (held out) would no longer line up.
/// Fewer than two cameras have nothing to keep: their corrections are zeroed.
pub fn remove_common_motion(corrections: &mut [PoseCorrection], centres: &[Vector3<f64>]) {
    let n = corrections.len().min(centres.len());
    if n < 2 {
        corrections
            .iter_mut()
            .for_each(|c| *c = PoseCorrection::default());
        return;
    }
    let centroid = centres[..n].iter().sum::<Vector3<f64>>() / n as f64;
    // Unknowns x = (psi, tau, lambda): camera k moves by rotation psi and by
    // translation psi x r_k + tau + lambda r_k, r_k = centre_k - centroid.
    let mut ata = SMatrix::<f64, 7, 7>::zeros();
    let mut atb = SVector::<f64, 7>::zeros();
    for (c, p) in corrections[..n].iter().zip(centres) {
        let r = p - centroid;
        // Six rows: the rotation's three, then the translation's three.
        let mut a = SMatrix::<f64, 6, 7>::zeros();
        a.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&Matrix3::identity());
        a.fixed_view_mut::<3, 3>(3, 0).copy_from(&(-skew(&r)));
        a.fixed_view_mut::<3, 3>(3, 3)
            .copy_from(&Matrix3::identity());
        a.fixed_view_mut::<3, 1>(3, 6).copy_from(&r);
        let mut b = SVector::<f64, 6>::zeros();
        b.fixed_rows_mut::<3>(0).copy_from(&c.rotation);
        b.fixed_rows_mut::<3>(3).copy_from(&c.translation);
        ata += a.transpose() * a;
        atb += a.transpose() * b;
    }
    // Cameras in a line leave the rotation about it free: a ridge a trillionth of the
    // system's scale keeps it solvable and takes the smallest such motion.
    let ridge = 1e-12 * ata.trace() / 7.0 + f64::MIN_POSITIVE;
    let Some(solver) = (ata + SMatrix::<f64, 7, 7>::identity() * ridge).cholesky() else {
        return;
    };
    let x = solver.solve(&atb);
    let psi = Vector3::new(x[0], x[1], x[2]);
    let tau = Vector3::new(x[3], x[4], x[5]);
    for (c, p) in corrections[..n].iter_mut().zip(centres) {
        let r = p - centroid;
        c.rotation -= psi;
        c.translation -= psi.cross(&r) + tau + r * x[6];
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn correction() -> PoseCorrection {
        PoseCorrection {
            rotation: Vector3::new(0.03, -0.2, 0.11),
            translation: Vector3::new(0.1, 0.0, -0.3),
        }
    }
    /// `apply` is a rigid motion of the ray about the camera centre.
    #[test]
    fn apply_turns_the_direction_and_moves_the_origin() {
        let c = correction();
        let (o, d) = c.apply([1.0, 2.0, 3.0], [0.0, 0.0, -2.0]);
        assert_relative_eq!(o[0], 1.1, epsilon = 1e-6);
        assert_relative_eq!(o[2], 2.7, epsilon = 1e-6);
        let norm = d.iter().map(|v| v * v).sum::<f32>().sqrt();
        assert_relative_eq!(norm, 2.0, epsilon = 1e-6);
        let zero = PoseCorrection::default().apply([1.0, 2.0, 3.0], [0.5, 0.0, -2.0]);
        assert_eq!(zero, ([1.0, 2.0, 3.0], [0.5, 0.0, -2.0]));
    }

    /// The corrected pose's rays are the corrected rays (at scale 1; a scale divides the
    /// centre's move).
    #[test]
    fn the_corrected_pose_has_the_corrected_rays() {
        let c = correction();
        let pose = CameraToWorld::from_parts(
            UnitQuaternion::from_euler_angles(0.3, -0.7, 1.2),
            Vector3::new(1.0, 2.0, 3.0),
        );
        let local = Vector3::new(0.2, -0.1, -1.0);
        let ray = |p: &CameraToWorld| {
            let d = p.rotation_matrix() * local;
            let o = p.position().coords;
            (
                [o.x as f32, o.y as f32, o.z as f32],
                [d.x as f32, d.y as f32, d.z as f32],
            )
        };
        let (o, d) = ray(&pose);
        let (expected_o, expected_d) = c.apply(o, d);
        let (got_o, got_d) = ray(&c.apply_to_pose(&pose, 1.0));
        for i in 0..3 {
            assert_relative_eq!(got_o[i], expected_o[i], epsilon = 1e-6);
            assert_relative_eq!(got_d[i], expected_d[i], epsilon = 1e-6);
        }
        let half = c.apply_to_pose(&pose, 2.0).position() - pose.position();
        assert_relative_eq!(half, c.translation / 2.0, epsilon = 1e-12);
    }

    /// The gradient of `L = sum a . o' + b . d'` over a few rays against central
    /// differences of each of the six numbers, at a large and a tiny rotation.
    #[test]
    fn gradient_matches_central_differences() {
        let rays = [
            ([0.2_f32, 0.5, 1.0], [0.3_f32, -1.0, 0.4]),
            ([-1.0, 0.0, 2.0], [0.0, 0.2, -1.0]),
        ];
        let (a, b) = ([0.7_f64, -0.2, 0.4], [-0.5_f64, 0.9, 0.3]);
        let loss = |c: &PoseCorrection| -> f64 {
            let r = c.rotation_matrix();
            rays.iter()
                .map(|(o, d)| {
                    let d = r * Vector3::new(f64::from(d[0]), f64::from(d[1]), f64::from(d[2]));
                    (0..3)
                        .map(|i| a[i] * (f64::from(o[i]) + c.translation[i]) + b[i] * d[i])
                        .sum::<f64>()
                })
                .sum()
        };
        for base in [
            correction(),
            PoseCorrection {
                rotation: Vector3::new(1e-4, 2e-3, -5e-4),
                translation: Vector3::zeros(),
            },
        ] {
            let g = base.gradient(rays.iter().map(|(o, d)| {
                let (_, d) = base.apply(*o, *d);
                (d, a.map(|v| v as f32), b.map(|v| v as f32))
            }));
            let analytic: Vec<f64> = g
                .rotation
                .iter()
                .chain(g.translation.iter())
                .copied()
                .collect();
            let moved = |k: usize, delta: f64| {
                let mut c = base;
                match k {
                    0..3 => c.rotation[k] += delta,
                    _ => c.translation[k - 3] += delta,
                }
                loss(&c)
            };
            // The ray directions went through f32.
            let tolerance = nerf_gradcheck::Tolerance::new(1e-5, 1e-5);
            nerf_gradcheck::check(&analytic, 1e-6, tolerance, moved).unwrap();
        }
    }

    /// A motion every camera shares is removed entirely; what is left of any set of
    /// corrections has no shared part (removing again changes nothing), and differences
    /// between cameras survive.
    #[test]
    fn common_motion_is_removed_and_relative_motion_kept() {
        let centres: Vec<Vector3<f64>> = (0..8)
            .map(|i| {
                let a = i as f64 * 0.8;
                Vector3::new(3.0 * a.cos(), 3.0 * a.sin(), 0.5 * (i % 3) as f64)
            })
            .collect();
        let centroid = centres.iter().sum::<Vector3<f64>>() / 8.0;
        let (psi, tau, lambda) = (
            Vector3::new(0.01, -0.02, 0.03),
            Vector3::new(0.2, 0.1, -0.1),
            0.05,
        );
        let mut shared: Vec<PoseCorrection> = centres
            .iter()
            .map(|p| PoseCorrection {
                rotation: psi,
                translation: psi.cross(&(p - centroid)) + tau + (p - centroid) * lambda,
            })
            .collect();
        remove_common_motion(&mut shared, &centres);
        for c in &shared {
            assert!(
                c.rotation.norm() < 1e-10 && c.translation.norm() < 1e-10,
                "{c:?}"
            );
        }
        let mut own: Vec<PoseCorrection> = (0..8)
            .map(|i| PoseCorrection {
                rotation: Vector3::new(0.01 * i as f64, 0.0, -0.004 * (i * i) as f64),
                translation: Vector3::new(0.0, 0.03 * ((i * 5) % 7) as f64, 0.01),
            })
            .collect();
        remove_common_motion(&mut own, &centres);
        let once = own.clone();
        remove_common_motion(&mut own, &centres);
        for (a, b) in once.iter().zip(&own) {
            assert_relative_eq!(a.rotation, b.rotation, epsilon = 1e-10);
            assert_relative_eq!(a.translation, b.translation, epsilon = 1e-10);
        }
        assert!(once.iter().any(|c| c.rotation.norm() > 1e-3));
        let mut one = vec![correction()];
        remove_common_motion(&mut one, &centres[..1]);
        assert_eq!(one[0], PoseCorrection::default());
    }
}
