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

mod backward;
mod forward;
