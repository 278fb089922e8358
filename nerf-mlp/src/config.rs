//! One description of a NeRF network, from the original 8x256 model to the tiny one.

use serde::{Deserialize, Serialize};

use crate::{Activation, MlpError};

/// How weights are initialised (biases start at zero).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Init {
    /// Uniform in `+-sqrt(6 / (fan_in + fan_out))`: TensorFlow's Dense default, as the original.
    GlorotUniform,
    /// Uniform in `+-sqrt(6 / fan_in)` (He), for deep ReLU stacks.
    HeUniform,
}

/// The architecture of a NeRF network.
///
/// A trunk of `depth` dense ReLU layers of `width`; after each trunk layer listed in `skips`
/// the encoded position is concatenated in front of its output (`[position, hidden]`), as the
/// original does after layer 4. With view directions (`direction_dim > 0`) the trunk feeds a
/// density head (`width -> 1`) and a colour branch: a linear bottleneck (`width -> width`),
/// concatenated with the encoded direction (`[bottleneck, direction]`), `colour_depth` ReLU
/// layers of `colour_width` (the original: one; instant-ngp's: two), then `rgb` (`-> 3`).
/// Without view directions one layer maps the trunk to `[r, g, b, density]`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct MlpConfig {
    /// Columns of the encoded position input.
    pub position_dim: usize,
    /// Columns of the encoded view direction input; 0 for a network without view directions.
    pub direction_dim: usize,
    /// Width of the trunk layers.
    pub width: usize,
    /// Number of trunk layers.
    pub depth: usize,
    /// Trunk layers after which the position is concatenated in front of the features.
    pub skips: Vec<usize>,
    /// Width of the colour branch's hidden layers (the original: `width / 2`).
    pub colour_width: usize,
    /// Number of ReLU layers in the colour branch (at least 1 with view directions; files
    /// written before it existed have one).
    #[serde(default = "one_colour_layer")]
    pub colour_depth: usize,
    /// Activation of the rgb output (the original: sigmoid).
    pub rgb_activation: Activation,
    /// Activation of the density output. The original leaves it raw here and applies ReLU in
    /// the renderer (after its optional noise), so the default is `Identity`.
    pub density_activation: Activation,
    /// Weight initialisation.
    pub init: Init,
}

fn one_colour_layer() -> usize {
    1
}

impl MlpConfig {
    /// The original NeRF network: 8 x 256, skip after layer 4, view directions, colour
    /// branch of 128. With the original encodings, `position_dim = 63`, `direction_dim = 27`.
    pub fn original(position_dim: usize, direction_dim: usize) -> Self {
        Self {
            position_dim,
            direction_dim,
            width: 256,
            depth: 8,
            skips: vec![4],
            colour_width: 128,
            colour_depth: 1,
            rgb_activation: Activation::Sigmoid,
            density_activation: Activation::Identity,
            init: Init::GlorotUniform,
        }
    }

    /// The "NeRF from Nothing" tutorial's small network: 2 x 128, no skip, with
    /// the view-direction branch (64 wide) when `direction_dim > 0`.
    pub fn small(position_dim: usize, direction_dim: usize) -> Self {
        Self {
            width: 128,
            depth: 2,
            skips: vec![],
            colour_width: 64,
            ..Self::original(position_dim, direction_dim)
        }
    }

    /// A tiny NeRF: three dense layers, two hidden of 256 and the output, no
    /// view directions.
    pub fn tiny(position_dim: usize) -> Self {
        Self {
            depth: 2,
            skips: vec![],
            ..Self::original(position_dim, 0)
        }
    }

    /// Whether the network takes view directions.
    pub fn uses_directions(&self) -> bool {
        self.direction_dim > 0
    }

    /// Checks the description.
    ///
    /// # Errors
    /// [`MlpError::Config`] for a zero dimension, a skip index outside the trunk, or a
    /// colour branch of width 0 with view directions.
    pub fn validate(&self) -> Result<(), MlpError> {
        let fail = |m: String| Err(MlpError::Config(m));
        if self.position_dim == 0 {
            return fail("position_dim is 0".into());
        }
        if self.width == 0 || self.depth == 0 {
            return fail(format!(
                "trunk of depth {} and width {}: both must be at least 1",
                self.depth, self.width
            ));
        }
        if let Some(&s) = self.skips.iter().find(|&&s| s >= self.depth) {
            return fail(format!(
                "skip after layer {s} but the trunk has {} layers (0..{})",
                self.depth, self.depth
            ));
        }
        if self.uses_directions() && self.colour_width == 0 {
            return fail("colour_width is 0 with view directions".into());
        }
        if self.uses_directions() && self.colour_depth == 0 {
            return fail(
                "colour_depth is 0 with view directions: the colour branch needs a layer".into(),
            );
        }
        Ok(())
    }

    /// The number of parameters (weights and biases) of the network this describes, without
    /// building it; `None` when it overflows `usize` (a corrupt description).
    pub fn num_params(&self) -> Option<usize> {
        let dense =
            |fan_in: usize, fan_out: usize| fan_in.checked_mul(fan_out)?.checked_add(fan_out);
        // Trunk layer 0 reads the position; layer l > 0 reads width plus the position when a
        // skip follows layer l - 1.
        let mut skips: Vec<usize> = self.skips.clone();
        skips.sort_unstable();
        skips.dedup();
        let skips_inside = skips
            .iter()
            .filter(|&&s| s.checked_add(1).is_some_and(|n| n < self.depth))
            .count();
        let mut total = dense(self.position_dim, self.width)?;
        let plain = dense(self.width, self.width)?;
        let inner = self.depth.checked_sub(1)?;
        total = total.checked_add(plain.checked_mul(inner)?)?;
        total = total.checked_add(
            self.position_dim
                .checked_mul(self.width)?
                .checked_mul(skips_inside)?,
        )?;
        let trunk = self.width.checked_add(self.skip_extra(self.depth - 1))?;
        let heads = if self.uses_directions() {
            dense(trunk, 1)?
                .checked_add(dense(trunk, self.width)?)?
                .checked_add(dense(
                    self.width.checked_add(self.direction_dim)?,
                    self.colour_width,
                )?)?
                .checked_add(
                    dense(self.colour_width, self.colour_width)?
                        .checked_mul(self.colour_depth.checked_sub(1)?)?,
                )?
                .checked_add(dense(self.colour_width, 3)?)?
        } else {
            dense(trunk, 4)?
        };
        total.checked_add(heads)
    }

    /// The input width of trunk layer `l`.
    pub(crate) fn trunk_input_dim(&self, l: usize) -> usize {
        if l == 0 {
            self.position_dim
        } else {
            self.width + self.skip_extra(l - 1)
        }
    }

    /// Extra columns (the position) in front of the output of trunk layer `l`.
    pub(crate) fn skip_extra(&self, l: usize) -> usize {
        if self.skips.contains(&l) {
            self.position_dim
        } else {
            0
        }
    }

    /// Width of the trunk's final features (after any skip concatenation).
    pub(crate) fn trunk_output_dim(&self) -> usize {
        self.width + self.skip_extra(self.depth - 1)
    }
}
