//! The forward passes: the trunk, the density and colour heads, inference and training.

use super::*;

impl<T: Scalar> Mlp<T> {
    /// `out = act(x K + b)`.
    pub(super) fn dense(
        &self,
        index: usize,
        x: &ArrayView2<'_, T>,
        out: &mut ArrayViewMut2<'_, T>,
        act: Activation,
    ) -> Result<(), MlpError> {
        let (kernel, bias) = self.layer_params(&self.layers[index]);
        matmul_into(T::one(), x, &kernel, T::zero(), out)?;
        // Bias and activation in one pass over the output (the hot ReLU case specialised).
        let bias = bias
            .as_slice()
            .unwrap_or_else(|| unreachable!("biases are contiguous"));
        match act {
            Activation::Relu => add_bias_then(out, bias, |v: T| v.max(T::zero())),
            Activation::Identity => add_bias_then(out, bias, |v| v),
            _ => add_bias_then(out, bias, |v| act.apply(v)),
        }
        Ok(())
    }

    /// Inference: the outputs for a batch, keeping nothing for a backward pass.
    ///
    /// # Errors
    /// [`MlpError::Shape`] when the inputs do not match the config (`direction` must be given
    /// exactly when the network uses view directions).
    pub fn forward(
        &self,
        position: &ArrayView2<'_, T>,
        direction: Option<&ArrayView2<'_, T>>,
    ) -> Result<MlpOutput<T>, MlpError> {
        let mut cache = ForwardCache::default();
        self.run(position, direction, &mut cache, false)?;
        Ok(MlpOutput {
            rgb: cache.rgb,
            density: cache.density,
        })
    }

    /// Training: the outputs and the cache [`Mlp::backward`] needs.
    ///
    /// # Errors
    /// As [`Mlp::forward`].
    pub fn forward_train(
        &self,
        position: &ArrayView2<'_, T>,
        direction: Option<&ArrayView2<'_, T>>,
    ) -> Result<(MlpOutput<T>, ForwardCache<T>), MlpError> {
        let mut cache = ForwardCache::default();
        self.forward_train_into(position, direction, &mut cache)?;
        let out = MlpOutput {
            rgb: cache.rgb.clone(),
            density: cache.density.clone(),
        };
        Ok((out, cache))
    }

    /// Training, reusing the buffers of `cache` from an earlier step (no allocation when the
    /// batch size is unchanged). The outputs are [`ForwardCache::rgb`] and
    /// [`ForwardCache::density`].
    ///
    /// # Errors
    /// As [`Mlp::forward`].
    pub fn forward_train_into(
        &self,
        position: &ArrayView2<'_, T>,
        direction: Option<&ArrayView2<'_, T>>,
        cache: &mut ForwardCache<T>,
    ) -> Result<(), MlpError> {
        self.run(position, direction, cache, true)
    }

    /// Whether the density comes from its own head before the colour branch, so that
    /// [`Mlp::forward_density`] gives it without the colour.
    pub fn has_separate_density(&self) -> bool {
        matches!(self.heads, Heads::Split { .. })
    }

    /// Inference in two parts, for callers that need colour only where it will be seen: the
    /// density of every sample and the trunk's features, which [`Mlp::forward_colour`] turns
    /// into colour for any subset of the rows. `None` for a network whose one output layer
    /// gives colour and density together (no view directions).
    ///
    /// # Errors
    /// [`MlpError::Shape`] when `position` does not match the config.
    pub fn forward_density(
        &self,
        position: &ArrayView2<'_, T>,
    ) -> Result<Option<DensityAndFeatures<T>>, MlpError> {
        let mut cache = ForwardCache::default();
        Ok(self
            .forward_density_into(position, &mut cache)?
            .map(|(d, f)| (d.to_owned(), f.to_owned())))
    }

    /// [`Mlp::forward_density`] into `cache`'s buffers, reused from call to call (nothing is
    /// allocated once the largest batch has been seen): views of the density and the
    /// features in `cache`.
    ///
    /// # Errors
    /// As [`Mlp::forward_density`].
    pub fn forward_density_into<'c>(
        &self,
        position: &ArrayView2<'_, T>,
        cache: &'c mut ForwardCache<T>,
    ) -> Result<Option<DensityAndFeaturesView<'c, T>>, MlpError> {
        let Heads::Split { alpha, .. } = self.heads else {
            return Ok(None);
        };
        self.check_position(position)?;
        let at = self.run_trunk(position, cache, false)?;
        let n = position.nrows();
        let density = ensure(&mut cache.joint, (n, 1));
        self.dense(
            alpha,
            &cache.trunk[at].view(),
            &mut density.view_mut(),
            self.config.density_activation,
        )?;
        Ok(Some((cache.joint.column(0), cache.trunk[at].view())))
    }

    /// The activated colour (`N x 3`) from trunk features of [`Mlp::forward_density`] and
    /// the direction input (given exactly when the network uses view directions).
    ///
    /// # Errors
    /// [`MlpError::Shape`] when the inputs do not match, or for a network without a separate
    /// colour branch.
    pub fn forward_colour(
        &self,
        features: &ArrayView2<'_, T>,
        direction: Option<&ArrayView2<'_, T>>,
    ) -> Result<Array2<T>, MlpError> {
        let mut cache = ForwardCache::default();
        self.forward_colour_into(features, direction, &mut cache)?;
        Ok(cache.rgb)
    }

    /// [`Mlp::forward_colour`] into `cache`'s buffers (reused from call to call); the colour
    /// is [`ForwardCache::rgb`].
    ///
    /// # Errors
    /// As [`Mlp::forward_colour`].
    pub fn forward_colour_into(
        &self,
        features: &ArrayView2<'_, T>,
        direction: Option<&ArrayView2<'_, T>>,
        cache: &mut ForwardCache<T>,
    ) -> Result<(), MlpError> {
        let n = features.nrows();
        let c = &self.config;
        if !matches!(self.heads, Heads::Split { .. }) {
            return Err(shape_err(
                "colour branch (network has none)",
                (n, 0),
                (n, 0),
            ));
        }
        if features.ncols() != c.trunk_output_dim() {
            return Err(shape_err(
                "trunk features",
                (n, c.trunk_output_dim()),
                features.dim(),
            ));
        }
        self.check_direction(n, direction)?;
        self.colour_branch(features, direction, cache)
    }

    /// Inference into `cache`'s buffers, reused from call to call (nothing is allocated once
    /// the largest batch has been seen); the outputs are [`ForwardCache::rgb`] and
    /// [`ForwardCache::density`].
    ///
    /// # Errors
    /// As [`Mlp::forward`].
    pub fn forward_into(
        &self,
        position: &ArrayView2<'_, T>,
        direction: Option<&ArrayView2<'_, T>>,
        cache: &mut ForwardCache<T>,
    ) -> Result<(), MlpError> {
        self.run(position, direction, cache, false)
    }

    /// The trunk into `cache.trunk`; returns the slot holding its output. With `keep`, every
    /// trunk output stays (slot `l + 1`); without, two slots alternate.
    pub(super) fn run_trunk(
        &self,
        position: &ArrayView2<'_, T>,
        cache: &mut ForwardCache<T>,
        keep: bool,
    ) -> Result<usize, MlpError> {
        let n = position.nrows();
        let c = &self.config;
        let p = c.position_dim;
        let slot = |i: usize| if keep { i } else { i % 2 };
        let slots = if keep { c.depth + 1 } else { 2 };
        cache.trunk.resize_with(slots, || Array2::zeros((0, 0)));
        cache.trunk.truncate(slots);
        cache.keeps_trunk = keep;
        ensure(&mut cache.trunk[0], (n, p)).assign(position);
        for l in 0..c.depth {
            let extra = c.skip_extra(l);
            let (input, output) = two_slots(&mut cache.trunk, slot(l), slot(l + 1));
            let out = ensure(output, (n, extra + c.width));
            if extra > 0 {
                out.slice_mut(s![.., ..p]).assign(position);
            }
            self.dense(
                l,
                &input.view(),
                &mut out.slice_mut(s![.., extra..]),
                Activation::Relu,
            )?;
        }
        Ok(slot(c.depth))
    }

    /// The split heads' colour: bottleneck, then `[bottleneck, direction]` through the colour
    /// layers and the rgb layer, into `cache.concat`, `cache.hidden` and `cache.rgb`.
    pub(super) fn colour_branch(
        &self,
        features: &ArrayView2<'_, T>,
        direction: Option<&ArrayView2<'_, T>>,
        cache: &mut ForwardCache<T>,
    ) -> Result<(), MlpError> {
        let Heads::Split {
            bottleneck,
            colour,
            rgb,
            ..
        } = self.heads
        else {
            unreachable!("only split heads have a colour branch")
        };
        let c = &self.config;
        let n = features.nrows();
        let concat = ensure(&mut cache.concat, (n, c.width + c.direction_dim));
        self.dense(
            bottleneck,
            features,
            &mut concat.slice_mut(s![.., ..c.width]),
            Activation::Identity,
        )?;
        if let Some(d) = direction {
            concat.slice_mut(s![.., c.width..]).assign(d);
        }
        let layers = rgb - colour;
        cache.hidden.resize_with(layers, || Array2::zeros((0, 0)));
        let first = ensure(&mut cache.hidden[0], (n, c.colour_width));
        self.dense(
            colour,
            &cache.concat.view(),
            &mut first.view_mut(),
            Activation::Relu,
        )?;
        for k in 1..layers {
            let (input, output) = two_slots(&mut cache.hidden, k - 1, k);
            let output = ensure(output, (n, c.colour_width));
            self.dense(
                colour + k,
                &input.view(),
                &mut output.view_mut(),
                Activation::Relu,
            )?;
        }
        let out_rgb = ensure(&mut cache.rgb, (n, 3));
        self.dense(
            rgb,
            &cache.hidden[layers - 1].view(),
            &mut out_rgb.view_mut(),
            c.rgb_activation,
        )
    }

    /// The forward pass into `cache` (every trunk output kept with `keep`).
    pub(super) fn run(
        &self,
        position: &ArrayView2<'_, T>,
        direction: Option<&ArrayView2<'_, T>>,
        cache: &mut ForwardCache<T>,
        keep: bool,
    ) -> Result<(), MlpError> {
        self.check_inputs(position, direction)?;
        let n = position.nrows();
        let c = &self.config;
        let at = self.run_trunk(position, cache, keep)?;
        match self.heads {
            Heads::Split { alpha, .. } => {
                let features = std::mem::replace(&mut cache.trunk[at], Array2::zeros((0, 0)));
                let dens = ensure(&mut cache.joint, (n, 1));
                self.dense(
                    alpha,
                    &features.view(),
                    &mut dens.view_mut(),
                    c.density_activation,
                )?;
                let done = self.colour_branch(&features.view(), direction, cache);
                cache.trunk[at] = features;
                done?;
                if cache.density.len() == n {
                    cache.density.assign(&cache.joint.column(0));
                } else {
                    cache.density = cache.joint.column(0).to_owned();
                }
            }
            Heads::Joint { output } => {
                let features = cache.trunk[at].view();
                let out = ensure(&mut cache.joint, (n, 4));
                self.dense(output, &features, &mut out.view_mut(), Activation::Identity)?;
                cache.rgb = cache
                    .joint
                    .slice(s![.., ..3])
                    .mapv(|v| c.rgb_activation.apply(v));
                cache.density = cache
                    .joint
                    .column(3)
                    .mapv(|v| c.density_activation.apply(v));
            }
        }
        Ok(())
    }
}
