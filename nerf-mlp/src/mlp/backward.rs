//! The manual backward pass through the heads and the trunk.

use super::*;

impl<T: Scalar> Mlp<T> {
    /// Backward pass. Given the cache of [`Mlp::forward_train`] (or
    /// [`Mlp::forward_train_into`]) and the loss gradients with respect to the outputs
    /// (`d_rgb`: `N x 3`, `d_density`: `N`), adds the gradient of every parameter into `grads`
    /// (same layout as [`Mlp::params`]) and returns the gradients with respect to the inputs.
    /// The cache also holds the backward pass's scratch buffers, reused from call to call.
    ///
    /// # Errors
    /// [`MlpError::Shape`] when the gradients or `grads` do not match, or when `cache` does not
    /// come from a training forward pass of this network.
    pub fn backward(
        &self,
        cache: &mut ForwardCache<T>,
        d_rgb: &ArrayView2<'_, T>,
        d_density: &ArrayView1<'_, T>,
        grads: &mut [T],
    ) -> Result<InputGradients<T>, MlpError> {
        let c = &self.config;
        let n = cache.rgb.nrows();
        if grads.len() != self.params.len() {
            return Err(shape_err(
                "parameter gradients",
                (self.params.len(), 1),
                (grads.len(), 1),
            ));
        }
        if d_rgb.dim() != (n, 3) {
            return Err(shape_err("rgb gradient", (n, 3), d_rgb.dim()));
        }
        if d_density.len() != n {
            return Err(shape_err("density gradient", (n, 1), (d_density.len(), 1)));
        }
        if !cache.keeps_trunk
            || cache.trunk.len() != c.depth + 1
            || cache.trunk[0].dim() != (n, c.position_dim)
        {
            return Err(shape_err(
                "forward cache (use forward_train with this network)",
                (n, c.depth + 1),
                (
                    cache.trunk.first().map_or(0, |a| a.nrows()),
                    cache.trunk.len(),
                ),
            ));
        }
        let g_rgb = scale_by_derivative(d_rgb, &cache.rgb.view(), c.rgb_activation);
        let g_density = scale_by_derivative(
            &d_density.view().insert_axis(Axis(1)),
            &cache.density.view().insert_axis(Axis(1)),
            c.density_activation,
        );
        // Two ping-pong buffers wide enough for every trunk-level gradient.
        let widest = self
            .layers
            .iter()
            .map(|l| l.fan_in)
            .max()
            .unwrap_or(0)
            .max(c.trunk_output_dim());
        let ForwardCache {
            trunk,
            concat,
            hidden,
            scratch,
            d_concat,
            d_hidden,
            ..
        } = cache;
        ensure(&mut scratch[0], (n, widest));
        ensure(&mut scratch[1], (n, widest));
        let [front, back] = scratch;
        let features = trunk[c.depth].view();
        let trunk_out = c.trunk_output_dim();
        let mut d_features = front.slice_mut(s![.., ..trunk_out]);
        let d_direction = match self.heads {
            Heads::Split {
                alpha,
                bottleneck,
                colour,
                rgb,
            } => {
                let layers = rgb - colour;
                if hidden.len() != layers {
                    return Err(shape_err(
                        "forward cache's colour layers",
                        (n, layers),
                        (n, hidden.len()),
                    ));
                }
                let [d_a, d_b] = d_hidden;
                let (mut d_out, mut d_in) = (
                    ensure(d_a, (n, c.colour_width)),
                    ensure(d_b, (n, c.colour_width)),
                );
                let last = &hidden[layers - 1];
                self.dense_backward(
                    rgb,
                    &last.view(),
                    &g_rgb.view(),
                    grads,
                    &mut d_out.view_mut(),
                )?;
                relu_backward(d_out, &last.view());
                for k in (1..layers).rev() {
                    let x = &hidden[k - 1];
                    self.dense_backward(
                        colour + k,
                        &x.view(),
                        &d_out.view(),
                        grads,
                        &mut d_in.view_mut(),
                    )?;
                    relu_backward(d_in, &x.view());
                    std::mem::swap(&mut d_out, &mut d_in);
                }
                let d_concat = ensure(d_concat, (n, c.width + c.direction_dim));
                self.dense_backward(
                    colour,
                    &concat.view(),
                    &d_out.view(),
                    grads,
                    &mut d_concat.view_mut(),
                )?;
                let d_bottleneck = d_concat.slice(s![.., ..c.width]);
                self.dense_backward(bottleneck, &features, &d_bottleneck, grads, &mut d_features)?;
                let (alpha_kernel, _) = self.layer_params(&self.layers[alpha]);
                self.accumulate_param_grads(alpha, &features, &g_density.view(), grads)?;
                matmul_into(
                    T::one(),
                    &g_density.view(),
                    &alpha_kernel.t(),
                    T::one(),
                    &mut d_features,
                )?;
                Some(d_concat.slice(s![.., c.width..]).to_owned())
            }
            Heads::Joint { output } => {
                let mut g = Array2::zeros((n, 4));
                g.slice_mut(s![.., ..3]).assign(&g_rgb);
                g.slice_mut(s![.., 3..]).assign(&g_density);
                self.dense_backward(output, &features, &g.view(), grads, &mut d_features)?;
                None
            }
        };
        let p = c.position_dim;
        let mut d_position = Array2::zeros((n, p));
        let (mut current, mut other) = (front, back);
        for l in (0..c.depth).rev() {
            let extra = c.skip_extra(l);
            let width = extra + c.width;
            if extra > 0 {
                d_position += &current.slice(s![.., ..p]);
            }
            let mut d_out = current.slice_mut(s![.., extra..width]);
            let (mut gk, mut gb) = split_layer_mut(grads, &self.layers[l]);
            relu_backward_with_bias_grad(&mut d_out, &trunk[l + 1].slice(s![.., extra..]), &mut gb);
            matmul_into(T::one(), &trunk[l].t(), &d_out.view(), T::one(), &mut gk)?;
            let (kernel, _) = self.layer_params(&self.layers[l]);
            let mut dx = other.slice_mut(s![.., ..kernel.nrows()]);
            matmul_into(T::one(), &d_out.view(), &kernel.t(), T::zero(), &mut dx)?;
            std::mem::swap(&mut current, &mut other);
        }
        d_position += &current.slice(s![.., ..p]);
        Ok(InputGradients {
            position: d_position,
            direction: d_direction,
        })
    }

    /// `dK += x^T dy`, `db += sum_rows dy`.
    pub(super) fn accumulate_param_grads(
        &self,
        index: usize,
        x: &ArrayView2<'_, T>,
        dy: &ArrayView2<'_, T>,
        grads: &mut [T],
    ) -> Result<(), MlpError> {
        let (mut gk, mut gb) = split_layer_mut(grads, &self.layers[index]);
        matmul_into(T::one(), &x.t(), dy, T::one(), &mut gk)?;
        gb += &dy.sum_axis(Axis(0));
        Ok(())
    }

    /// Parameter gradients of a dense layer, and `dx = dy K^T` into `dx`.
    pub(super) fn dense_backward(
        &self,
        index: usize,
        x: &ArrayView2<'_, T>,
        dy: &ArrayView2<'_, T>,
        grads: &mut [T],
        dx: &mut ArrayViewMut2<'_, T>,
    ) -> Result<(), MlpError> {
        self.accumulate_param_grads(index, x, dy, grads)?;
        let (kernel, _) = self.layer_params(&self.layers[index]);
        matmul_into(T::one(), dy, &kernel.t(), T::zero(), dx)
    }
}
