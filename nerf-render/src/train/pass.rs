//! The buffers of one network pass of the training step, and the pass itself.

use super::*;

/// The buffers of one network pass, reused from step to step.
#[derive(Debug, Default)]
pub(super) struct PassBuffers {
    /// The pass's samples; filled (and maybe cut) by the caller before [`PassBuffers::run`].
    pub(super) samples: SampleRows,
    pub(super) direction: Array2<f32>,
    pub(super) cache: ForwardCache<f32>,
    pub(super) raw: Vec<f32>,
    pub(super) d_rgb: Array2<f32>,
    pub(super) d_density: Array1<f32>,
    /// The depth term (times its weight) summed over the rays of the lane's step so far.
    pub(super) depth_sum: f64,
}

/// The colour a training ray's leftover light goes on: a random one drawn from its stream
/// with [`RenderConfig::random_background`], else the configured background.
pub(super) fn ray_background(config: &RenderConfig, rng: &mut ChaCha8Rng) -> [f32; 3] {
    if config.random_background {
        std::array::from_fn(|_| rng.random::<f32>())
    } else {
        config.background
    }
}

pub(super) fn ensure(a: &mut Array2<f32>, shape: (usize, usize)) {
    nerf_mlp::reshape_buffer(a, shape);
}

impl PassBuffers {
    /// Queries `field` at `t` along `rays` (whose samples `self.samples` holds), composites,
    /// adds this pass's loss gradient into `grads` and returns the squared error summed over
    /// rays and channels, and the weights.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn run(
        &mut self,
        field: &Field<'_>,
        rays: &[Ray],
        targets: Targets<'_>,
        t: &[Vec<f32>],
        rngs: &mut [ChaCha8Rng],
        config: &RenderConfig,
        scale: f32,
        first_ray: usize,
        grads: &mut FieldGradients,
        deferred: &mut Deferred,
        steps: Option<&[Vec<f32>]>,
        ray_grads: Option<&mut [RayGradient]>,
    ) -> Result<(f64, Vec<Vec<f32>>), RenderError> {
        let n: usize = t.iter().map(Vec::len).sum();
        if self.samples.len() != n {
            return Err(RenderError::Invalid(format!(
                "a training pass got {} sample rows for {n} samples",
                self.samples.len()
            )));
        }
        if n == 0 {
            // No ray has a sample (all in empty space): each shows the background.
            let se = (0..rays.len())
                .map(|r| {
                    let background = ray_background(config, &mut rngs[r]);
                    let tg = targets.on(r, background, config.background);
                    (0..3)
                        .map(|k| f64::from(background[k] - tg[k]).powi(2))
                        .sum::<f64>()
                })
                .sum();
            return Ok((se, vec![Vec::new(); rays.len()]));
        }
        if let Some(enc) = field.direction_encoding {
            ensure(&mut self.direction, (n, field.direction_dim()));
            encode_directions(
                field,
                enc,
                &self.samples.dirs,
                t,
                first_ray,
                &mut self.direction,
            )?;
        }
        let direction = field
            .direction_encoding
            .is_some()
            .then(|| self.direction.view());
        field.mlp.forward_train_into(
            &self.samples.encoded.view(),
            direction.as_ref(),
            &mut self.cache,
        )?;
        self.raw.clear();
        self.raw.extend(self.cache.density().iter());
        let mut offset = 0;
        for (ts, rng) in t.iter().zip(rngs.iter_mut()) {
            add_raw_noise(
                &mut self.raw[offset..offset + ts.len()],
                config.raw_noise_std,
                rng,
            );
            offset += ts.len();
        }
        ensure(&mut self.d_rgb, (n, 3));
        if self.d_density.len() != n {
            let mut v = std::mem::take(&mut self.d_density)
                .into_raw_vec_and_offset()
                .0;
            v.resize(n, 0.0);
            self.d_density = Array1::from_vec(v);
        }
        let rgb_out = self.cache.rgb();
        let rgb: Vec<[f32; 3]> = rgb_out
            .rows()
            .into_iter()
            .map(|r| [r[0], r[1], r[2]])
            .collect();
        let mut squared_error = 0.0_f64;
        let mut weights = Vec::with_capacity(rays.len());
        let mut offset = 0;
        for (r, (ray, ts)) in rays.iter().zip(t).enumerate() {
            let len = ts.len();
            // Drawn after the ray's samples, so they stay what they were.
            let background = ray_background(config, &mut rngs[r]);
            let target = targets.on(r, background, config.background);
            let samples = RaySamples {
                t: ts,
                raw_density: &self.raw[offset..offset + len],
                rgb: &rgb[offset..offset + len],
                direction_norm: ray.direction_norm(),
                steps: steps.map(|s| s[r].as_slice()),
            };
            let ray_index = first_ray + r;
            let c = composite(&samples, background, config.density_activation, ray_index)?;
            let err: [f32; 3] = std::array::from_fn(|k| c.rgb[k] - target[k]);
            squared_error += err
                .iter()
                .map(|e| f64::from(*e) * f64::from(*e))
                .sum::<f64>();
            let mut d_weights = (config.distortion > 0.0 && len > 1).then(|| {
                let (m, d) = disparity_intervals(ts, samples.steps, config.near, config.far);
                let w: Vec<f64> = c.weights.iter().map(|&w| f64::from(w)).collect();
                let (_, grad) = distortion_loss(&m, &d, &w);
                // The colour loss is a mean over 3 x rays values; this one over rays.
                let k = f64::from(config.distortion) * 3.0 * f64::from(scale);
                grad.into_iter().map(|g| g * k).collect::<Vec<f64>>()
            });
            if let Some(depth) = targets
                .depth
                .map(|d| d[r])
                .filter(|d| config.depth_weight > 0.0 && d.is_finite() && *d > 0.0 && len > 0)
            {
                let w: Vec<f64> = c.weights.iter().map(|&w| f64::from(w)).collect();
                let (loss, grad) = depth_loss(ts, depth, &w);
                let weight = f64::from(config.depth_weight);
                self.depth_sum += weight * loss;
                // A mean over rays, as the distortion loss.
                let k = weight * 3.0 * f64::from(scale);
                let into = d_weights.get_or_insert_with(|| vec![0.0; len]);
                for (a, g) in into.iter_mut().zip(grad) {
                    *a += g * k;
                }
            }
            let g = composite_backward_weights(
                &samples,
                background,
                config.density_activation,
                ray_index,
                err.map(|e| 2.0 * e * scale),
                0.0,
                0.0,
                d_weights.as_deref(),
            )?;
            for i in 0..len {
                for k in 0..3 {
                    self.d_rgb[[offset + i, k]] = g.rgb[i][k];
                }
                self.d_density[offset + i] = g.raw_density[i];
            }
            weights.push(c.weights);
            offset += len;
        }
        let inputs = field.mlp.backward(
            &mut self.cache,
            &self.d_rgb.view(),
            &self.d_density.view(),
            &mut grads.mlp,
        )?;
        if let Some(out) = ray_grads {
            self.ray_gradients(field, rays, t, config, &inputs, out)?;
        }
        if field.position_encoding.num_params() > 0 {
            for (to, from) in [
                (&mut deferred.points, self.samples.points.view()),
                (&mut deferred.grads, inputs.position.view()),
            ] {
                match from.as_slice() {
                    Some(v) => to.extend_from_slice(v),
                    None => to.extend(from.iter()),
                }
            }
        }
        if let (Some(app), Some(d)) = (field.appearance, inputs.direction.as_ref()) {
            let first = d.ncols() - app.dim;
            let mut row = 0;
            for (r, ts) in t.iter().enumerate() {
                let at = app.row(first_ray + r) * app.dim;
                let g = &mut grads.appearance[at..at + app.dim];
                for _ in ts {
                    for (a, v) in g.iter_mut().zip(d.row(row).iter().skip(first)) {
                        *a += v;
                    }
                    row += 1;
                }
            }
        }
        if let (Some(enc), Some(d)) = (field.direction_encoding, inputs.direction.as_ref())
            && enc.num_params() > 0
        {
            let d = d.slice(ndarray::s![.., ..enc.output_dim()]);
            enc.backward(&self.samples.dirs.view(), &d, &mut grads.direction_encoding)?;
        }
        Ok((squared_error, weights))
    }
}

impl PassBuffers {
    /// Adds this pass's [`RayGradient`]s into `out` (one per ray), from the network's input
    /// gradients: through the encodings, the contraction, and `x = o + t d`.
    pub(super) fn ray_gradients(
        &self,
        field: &Field<'_>,
        rays: &[Ray],
        t: &[Vec<f32>],
        config: &RenderConfig,
        inputs: &nerf_mlp::InputGradients<f32>,
        out: &mut [RayGradient],
    ) -> Result<(), RenderError> {
        let dx = field
            .position_encoding
            .backward_input(&self.samples.points.view(), &inputs.position.view())?;
        let du = match (field.direction_encoding, inputs.direction.as_ref()) {
            (Some(enc), Some(d)) => Some(enc.backward_input(
                &self.samples.dirs.view(),
                &d.slice(ndarray::s![.., ..enc.output_dim()]),
            )?),
            _ => None,
        };
        let contraction = config.march.as_ref().and_then(|m| m.contraction().copied());
        let mut row = 0;
        for ((ray, ts), g) in rays.iter().zip(t).zip(out.iter_mut()) {
            let unit = ray.unit_direction();
            let norm = ray.direction_norm();
            let mut d = [0.0_f32; 3];
            for &ti in ts {
                let gx = [dx[[row, 0]], dx[[row, 1]], dx[[row, 2]]];
                let gp = contraction.map_or(gx, |c| c.backward(ray.at(ti), gx));
                for k in 0..3 {
                    g.origin[k] += gp[k];
                    d[k] += ti * gp[k];
                }
                if let Some(du) = &du {
                    for k in 0..3 {
                        d[k] += du[[row, k]] / norm;
                    }
                }
                row += 1;
            }
            let along: f32 = (0..3).map(|k| d[k] * unit[k]).sum();
            for k in 0..3 {
                g.direction[k] += d[k] - along * unit[k];
            }
        }
        Ok(())
    }
}
