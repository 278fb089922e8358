//! The network: parameters in one flat buffer, a forward pass that keeps what the backward
//! pass needs, and the manual backward pass.

use ndarray::{Array1, Array2, ArrayView1, ArrayView2, ArrayViewMut1, ArrayViewMut2, Axis, Zip, s};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::{Activation, Init, MlpConfig, MlpError, Scalar, matmul_into};

/// One dense layer's place in the flat parameter buffer: the kernel (`fan_in x fan_out`,
/// row-major, TensorFlow's `[in, out]` layout: `y = x K + b`) then the bias.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LayerSpec {
    /// The layer's name (`dense0`..., `alpha`, `bottleneck`, `viewdirs`, `rgb`, or `output`),
    /// as the original's weights name them; a colour branch deeper than the original's adds
    /// `colour1`... after `viewdirs`.
    pub name: String,
    /// Input width.
    pub fan_in: usize,
    /// Output width.
    pub fan_out: usize,
    /// Offset of the kernel in the parameter buffer; the bias follows it.
    pub offset: usize,
}

impl LayerSpec {
    /// Number of parameters (kernel and bias).
    pub fn len(&self) -> usize {
        self.fan_in * self.fan_out + self.fan_out
    }

    /// Whether the layer has no parameters (never, for a valid network).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Indices of the head layers in [`Mlp::layers`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Heads {
    /// Density from the trunk; colour from bottleneck + direction -> hidden layers -> rgb.
    /// The colour branch's hidden layers are `colour..rgb`, in order.
    Split {
        alpha: usize,
        bottleneck: usize,
        colour: usize,
        rgb: usize,
    },
    /// One layer from the trunk to `[r, g, b, density]`.
    Joint { output: usize },
}

/// The network's outputs for a batch: activated rgb (`N x 3`) and density (`N`).
#[derive(Debug, Clone, PartialEq)]
pub struct MlpOutput<T> {
    /// Colour per sample.
    pub rgb: Array2<T>,
    /// Density per sample (raw unless the config gives it an activation).
    pub density: Array1<T>,
}

/// What the forward pass keeps for the backward pass, and the backward pass's scratch
/// buffers. Reuse one across training steps ([`Mlp::forward_train_into`]) to avoid
/// allocating (and page-faulting) hundreds of MiB per step.
#[derive(Debug, Clone)]
pub struct ForwardCache<T> {
    /// `[0]`: the position input; `[l + 1]`: the output of trunk layer `l`, with the position
    /// in front where layer `l` has a skip.
    trunk: Vec<Array2<T>>,
    /// Whether `trunk` holds every layer (a training pass).
    keeps_trunk: bool,
    /// `[bottleneck, direction]`.
    concat: Array2<T>,
    /// The colour branch's hidden outputs, one per layer.
    hidden: Vec<Array2<T>>,
    /// The density head's raw output, or the joint layer's `[r, g, b, density]`.
    joint: Array2<T>,
    /// Activated rgb (`N x 3`) and density (`N`).
    rgb: Array2<T>,
    density: Array1<T>,
    /// Backward scratch: trunk-level gradients (ping-pong) and the colour branch's.
    scratch: [Array2<T>; 2],
    d_concat: Array2<T>,
    d_hidden: [Array2<T>; 2],
}

impl<T> Default for ForwardCache<T> {
    fn default() -> Self {
        let empty =
            || Array2::from_shape_vec((0, 0), Vec::new()).unwrap_or_else(|_| unreachable!());
        Self {
            trunk: Vec::new(),
            keeps_trunk: false,
            concat: empty(),
            hidden: Vec::new(),
            joint: empty(),
            rgb: empty(),
            density: Array1::from_vec(Vec::new()),
            scratch: [empty(), empty()],
            d_concat: empty(),
            d_hidden: [empty(), empty()],
        }
    }
}

impl<T> ForwardCache<T> {
    /// The activated rgb of the last forward pass (`N x 3`).
    pub fn rgb(&self) -> ArrayView2<'_, T> {
        self.rgb.view()
    }

    /// The density of the last forward pass (`N`).
    pub fn density(&self) -> ArrayView1<'_, T> {
        self.density.view()
    }
}

/// `slot`, reallocated (zeroed) only when its shape differs from `shape`.
fn ensure<T: Scalar>(slot: &mut Array2<T>, shape: (usize, usize)) -> &mut Array2<T> {
    crate::linalg::reshape_buffer(slot, shape)
}

/// Disjoint references to two different elements of `v`.
fn two_slots<A>(v: &mut [A], read: usize, write: usize) -> (&A, &mut A) {
    if read < write {
        let (a, b) = v.split_at_mut(write);
        (&a[read], &mut b[0])
    } else {
        let (a, b) = v.split_at_mut(read);
        (&b[0], &mut a[write])
    }
}

/// Gradients of the loss with respect to the network's inputs.
#[derive(Debug, Clone, PartialEq)]
pub struct InputGradients<T> {
    /// `dL / d(encoded position)`, `N x position_dim`.
    pub position: Array2<T>,
    /// `dL / d(encoded direction)`, `N x direction_dim`, for networks with view directions.
    pub direction: Option<Array2<T>>,
}

/// [`Mlp::forward_density`]'s result: the density per sample (`N`) and the trunk's features
/// (`N x` trunk width) for [`Mlp::forward_colour`].
pub type DensityAndFeatures<T> = (Array1<T>, Array2<T>);

/// [`Mlp::forward_density_into`]'s result: views of the density and the features in the
/// caller's cache.
pub type DensityAndFeaturesView<'c, T> = (ArrayView1<'c, T>, ArrayView2<'c, T>);

/// A NeRF MLP (see [`MlpConfig`]) with its parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct Mlp<T> {
    config: MlpConfig,
    layers: Vec<LayerSpec>,
    heads: Heads,
    params: Vec<T>,
}

fn shape_err(what: &'static str, expected: (usize, usize), got: (usize, usize)) -> MlpError {
    MlpError::Shape {
        what,
        expected,
        got,
    }
}

impl<T: Scalar> Mlp<T> {
    /// The layer layout of `config`, with zeroed parameters.
    ///
    /// # Errors
    /// [`MlpError::Config`] for an invalid config.
    pub fn zeros(config: MlpConfig) -> Result<Self, MlpError> {
        config.validate()?;
        let mut layers = Vec::new();
        let mut offset = 0;
        let mut push = |name: String, fan_in: usize, fan_out: usize| {
            layers.push(LayerSpec {
                name,
                fan_in,
                fan_out,
                offset,
            });
            offset += fan_in * fan_out + fan_out;
            layers.len() - 1
        };
        for l in 0..config.depth {
            push(format!("dense{l}"), config.trunk_input_dim(l), config.width);
        }
        let trunk = config.trunk_output_dim();
        let heads = if config.uses_directions() {
            // In parameter order: alpha, bottleneck, the colour layers, rgb.
            let alpha = push("alpha".into(), trunk, 1);
            let bottleneck = push("bottleneck".into(), trunk, config.width);
            let colour = push(
                "viewdirs".into(),
                config.width + config.direction_dim,
                config.colour_width,
            );
            for k in 1..config.colour_depth {
                let w = config.colour_width;
                push(format!("colour{k}"), w, w);
            }
            Heads::Split {
                alpha,
                bottleneck,
                colour,
                rgb: push("rgb".into(), config.colour_width, 3),
            }
        } else {
            Heads::Joint {
                output: push("output".into(), trunk, 4),
            }
        };
        Ok(Self {
            config,
            layers,
            heads,
            params: vec![T::zero(); offset],
        })
    }

    /// A freshly initialised network (weights per `config.init`, zero biases), deterministic
    /// for a given `seed`.
    ///
    /// # Errors
    /// [`MlpError::Config`] for an invalid config.
    pub fn new(config: MlpConfig, seed: u64) -> Result<Self, MlpError> {
        let mut mlp = Self::zeros(config)?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for layer in &mlp.layers {
            let limit = match mlp.config.init {
                Init::GlorotUniform => (6.0 / (layer.fan_in + layer.fan_out) as f64).sqrt(),
                Init::HeUniform => (6.0 / layer.fan_in as f64).sqrt(),
            };
            let kernel = &mut mlp.params[layer.offset..layer.offset + layer.fan_in * layer.fan_out];
            for w in kernel {
                *w = T::from(rng.random_range(-limit..limit)).unwrap_or_else(T::zero);
            }
        }
        Ok(mlp)
    }

    /// The architecture.
    pub fn config(&self) -> &MlpConfig {
        &self.config
    }

    /// The dense layers in parameter order.
    pub fn layers(&self) -> &[LayerSpec] {
        &self.layers
    }

    /// All parameters, flat (kernels and biases in layer order).
    pub fn params(&self) -> &[T] {
        &self.params
    }

    /// All parameters, writable (for an optimizer).
    pub fn params_mut(&mut self) -> &mut [T] {
        &mut self.params
    }

    /// The number of parameters.
    pub fn num_params(&self) -> usize {
        self.params.len()
    }

    /// Multiply-adds per sample of one forward pass (two FLOPs each).
    pub fn macs_per_sample(&self) -> usize {
        self.layers.iter().map(|l| l.fan_in * l.fan_out).sum()
    }

    /// The kernel and bias of a layer.
    pub fn layer_params(&self, layer: &LayerSpec) -> (ArrayView2<'_, T>, ArrayView1<'_, T>) {
        let k = layer.fan_in * layer.fan_out;
        let kernel = &self.params[layer.offset..layer.offset + k];
        let bias = &self.params[layer.offset + k..layer.offset + layer.len()];
        (
            ArrayView2::from_shape((layer.fan_in, layer.fan_out), kernel)
                .unwrap_or_else(|_| unreachable!("layer layout is consistent")),
            ArrayView1::from(bias),
        )
    }

    /// The kernel and bias of a layer, writable.
    pub fn layer_params_mut(
        &mut self,
        index: usize,
    ) -> (ArrayViewMut2<'_, T>, ArrayViewMut1<'_, T>) {
        let layer = &self.layers[index];
        split_layer_mut(&mut self.params, layer)
    }

    fn check_inputs(
        &self,
        position: &ArrayView2<'_, T>,
        direction: Option<&ArrayView2<'_, T>>,
    ) -> Result<(), MlpError> {
        self.check_position(position)?;
        self.check_direction(position.nrows(), direction)
    }

    /// The position input's width.
    fn check_position(&self, position: &ArrayView2<'_, T>) -> Result<(), MlpError> {
        if position.ncols() != self.config.position_dim {
            return Err(shape_err(
                "position input",
                (position.nrows(), self.config.position_dim),
                position.dim(),
            ));
        }
        Ok(())
    }

    /// The direction input of `n` rows: given, of the config's width, exactly when the
    /// network uses view directions.
    fn check_direction(
        &self,
        n: usize,
        direction: Option<&ArrayView2<'_, T>>,
    ) -> Result<(), MlpError> {
        match (direction, self.config.uses_directions()) {
            (Some(d), true) if d.dim() == (n, self.config.direction_dim) => Ok(()),
            (Some(d), true) => Err(shape_err(
                "direction input",
                (n, self.config.direction_dim),
                d.dim(),
            )),
            (None, true) => Err(shape_err(
                "direction input",
                (n, self.config.direction_dim),
                (0, 0),
            )),
            (Some(d), false) => Err(shape_err(
                "direction input (network has none)",
                (n, 0),
                d.dim(),
            )),
            (None, false) => Ok(()),
        }
    }

    /// `out = act(x K + b)`.
    fn dense(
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
    fn run_trunk(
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
    fn colour_branch(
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
    fn run(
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
    fn accumulate_param_grads(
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
    fn dense_backward(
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

/// `out[r][c] = f(out[r][c] + bias[c])`, over contiguous rows where possible (vectorised).
fn add_bias_then<T: Scalar>(out: &mut ArrayViewMut2<'_, T>, bias: &[T], f: impl Fn(T) -> T) {
    for mut row in out.rows_mut() {
        match row.as_slice_mut() {
            Some(r) => r.iter_mut().zip(bias).for_each(|(v, &b)| *v = f(*v + b)),
            None => row.iter_mut().zip(bias).for_each(|(v, &b)| *v = f(*v + b)),
        }
    }
}

fn split_layer_mut<'a, T>(
    buffer: &'a mut [T],
    layer: &LayerSpec,
) -> (ArrayViewMut2<'a, T>, ArrayViewMut1<'a, T>) {
    let k = layer.fan_in * layer.fan_out;
    let (kernel, bias) = buffer[layer.offset..layer.offset + layer.len()].split_at_mut(k);
    (
        ArrayViewMut2::from_shape((layer.fan_in, layer.fan_out), kernel)
            .unwrap_or_else(|_| unreachable!("layer layout is consistent")),
        ArrayViewMut1::from(bias),
    )
}

/// `d_in = d_out * f'(y)`.
fn scale_by_derivative<T: Scalar>(
    d_out: &ArrayView2<'_, T>,
    y: &ArrayView2<'_, T>,
    act: Activation,
) -> Array2<T> {
    let mut g = d_out.to_owned();
    if act != Activation::Identity {
        Zip::from(&mut g)
            .and(y)
            .for_each(|g, &y| *g *= act.derivative_from_output(y));
    }
    g
}

/// Zeroes the gradient where the ReLU output was zero.
fn relu_backward<T: Scalar>(d: &mut Array2<T>, y: &ArrayView2<'_, T>) {
    Zip::from(d).and(y).for_each(|d, &y| {
        if y <= T::zero() {
            *d = T::zero();
        }
    });
}

/// [`relu_backward`] and the bias gradient (`db += sum_rows d`) in one pass.
fn relu_backward_with_bias_grad<T: Scalar>(
    d: &mut ArrayViewMut2<'_, T>,
    y: &ArrayView2<'_, T>,
    bias_grad: &mut ArrayViewMut1<'_, T>,
) {
    let Some(bias_grad) = bias_grad.as_slice_mut() else {
        unreachable!("bias gradients are contiguous")
    };
    for (mut d_row, y_row) in d.rows_mut().into_iter().zip(y.rows()) {
        match (d_row.as_slice_mut(), y_row.as_slice()) {
            // Contiguous rows (always, for our caches): a branch-free loop that vectorises.
            (Some(dr), Some(yr)) => {
                for ((d, &y), g) in dr.iter_mut().zip(yr).zip(bias_grad.iter_mut()) {
                    *d = if y > T::zero() { *d } else { T::zero() };
                    *g += *d;
                }
            }
            _ => {
                for ((d, &y), g) in d_row.iter_mut().zip(y_row).zip(bias_grad.iter_mut()) {
                    *d = if y > T::zero() { *d } else { T::zero() };
                    *g += *d;
                }
            }
        }
    }
}
