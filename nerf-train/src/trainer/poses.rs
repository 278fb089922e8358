//! Pose refinement: each training image's pose correction, its gradient from the step's
//! rays, its Adam step, and the refined cameras as a `transforms.json`.

use nerf_render::Ray;

use super::Trainer;
use crate::TrainError;

impl Trainer {
    /// The training cameras with their learned corrections, as a `transforms.json` in the
    /// dataset's frame and units (each frame with its image path and its intrinsics at the
    /// training resolution); `None` without pose refinement.
    pub fn refined_cameras(&self) -> Option<nerf_colmap::TransformsJson> {
        if self.model.pose_corrections().is_empty() {
            return None;
        }
        let frames = self
            .split
            .train
            .iter()
            .enumerate()
            .map(|(image, &v)| {
                let view = &self.data.views[v];
                let m = self.model.refined_pose(image, &view.c2w).to_matrix();
                nerf_colmap::TransformsFrame {
                    file_path: view.path.to_string_lossy().into_owned(),
                    transform_matrix: std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)])),
                    camera: nerf_colmap::CameraFields::from_intrinsics(&view.intrinsics),
                    near: view.near,
                    far: view.far,
                }
            })
            .collect();
        Some(nerf_colmap::TransformsJson {
            camera: nerf_colmap::CameraFields::default(),
            aabb_scale: None,
            frames,
            nerf_rs: Some(serde_json::json!({
                "source": "pose refinement",
                "steps": self.state.step,
            })),
        })
    }

    /// The gradient of the step's loss with respect to each training image's pose
    /// correction: the sum over its rays in the batch (`rays` as corrected, from `images`);
    /// empty without pose refinement.
    ///
    /// # Errors
    /// [`TrainError::Config`] for a gradient that is not finite.
    pub(super) fn pose_gradient(
        &self,
        rays: &[Ray],
        images: &[u32],
    ) -> Result<Vec<f32>, TrainError> {
        let n = self.model.pose_corrections().len() / 6;
        if n == 0 {
            return Ok(Vec::new());
        }
        let mut by_image: Vec<Vec<usize>> = vec![Vec::new(); n];
        for (i, &image) in images.iter().enumerate() {
            if let Some(b) = by_image.get_mut(image as usize) {
                b.push(i);
            }
        }
        let grads = &self.workspace.rays;
        let mut gradient = vec![0.0_f32; n * 6];
        for (image, rows) in by_image.iter().enumerate() {
            let Some(c) = self.model.pose_correction(image) else {
                continue;
            };
            if rows.is_empty() {
                continue;
            }
            let g = c.gradient(rows.iter().filter_map(|&i| {
                let g = grads.get(i)?;
                Some((rays[i].direction, g.origin, g.direction))
            }));
            for k in 0..3 {
                gradient[image * 6 + k] = g.rotation[k] as f32;
                gradient[image * 6 + 3 + k] = g.translation[k] as f32;
            }
        }
        if !gradient.iter().all(|g| g.is_finite()) {
            return Err(TrainError::Config(
                "a pose correction's gradient is not finite".into(),
            ));
        }
        Ok(gradient)
    }

    /// Pose refinement's step: Adam on the corrections with `gradient` (from
    /// [`Trainer::pose_gradient`]) at `pose_learning_rate`, decayed as `lr`, then the motion
    /// all cameras share is removed ([`nerf_pose::remove_common_motion`]). Nothing without
    /// pose refinement.
    pub(super) fn refine_poses(&mut self, lr: f64, gradient: &[f32]) -> Result<(), TrainError> {
        let Some(adam) = self.optimizers.poses.as_mut() else {
            return Ok(());
        };
        let n = self.model.pose_corrections().len() / 6;
        let o = &self.state.config.optimizer;
        let pose_lr = o.pose_learning_rate * lr / o.learning_rate;
        adam.step_sparse(self.model.pose_corrections_mut(), gradient, pose_lr)?;
        let centres: Vec<_> = self
            .split
            .train
            .iter()
            .map(|&v| {
                self.model
                    .to_model(&self.data.views[v].c2w)
                    .position()
                    .coords
            })
            .collect();
        let mut corrections: Vec<_> = (0..n)
            .filter_map(|i| self.model.pose_correction(i))
            .collect();
        nerf_pose::remove_common_motion(&mut corrections, &centres);
        for (slot, c) in self
            .model
            .pose_corrections_mut()
            .chunks_exact_mut(6)
            .zip(&corrections)
        {
            for k in 0..3 {
                slot[k] = c.rotation[k] as f32;
                slot[3 + k] = c.translation[k] as f32;
            }
        }
        Ok(())
    }
}
