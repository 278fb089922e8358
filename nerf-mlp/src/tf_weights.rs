//! The original NeRF's trained weights as exported to `shapes.txt` + one little-endian f32
//! `.bin` per tensor (TensorFlow Dense kernels, `[in, out]`).

use std::path::Path;

use crate::{Activation, Init, Mlp, MlpConfig, MlpError, Scalar};

struct Tensor {
    name: String,
    shape: Vec<usize>,
}

fn read_shapes(dir: &Path) -> Result<Vec<Tensor>, MlpError> {
    let path = dir.join("shapes.txt");
    let text = std::fs::read_to_string(&path).map_err(|e| MlpError::io(&path, e))?;
    let mut tensors = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let mut parts = line.split_whitespace();
        let Some(name) = parts.next() else { continue };
        let shape = parts
            .map(|p| p.parse::<usize>())
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| MlpError::bad_file(&path, format!("line {}: {e}", i + 1)))?;
        tensors.push(Tensor {
            name: name.to_owned(),
            shape,
        });
    }
    Ok(tensors)
}

fn read_f32(path: &Path, len: usize) -> Result<Vec<f32>, MlpError> {
    let bytes = std::fs::read(path).map_err(|e| MlpError::io(path, e))?;
    if bytes.len() != 4 * len {
        return Err(MlpError::bad_file(
            path,
            format!(
                "{} bytes, expected {} for {len} f32 values",
                bytes.len(),
                4 * len
            ),
        ));
    }
    Ok(bytes
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect())
}

impl<T: Scalar> Mlp<T> {
    /// Loads a network exported from the original NeRF (`dense{i}`, `alpha`, `bottleneck`,
    /// `viewdirs`, `rgb` tensors, or `output` for one without view directions). The
    /// architecture is read from the shapes: depth, width, skips (a layer whose input is
    /// `width + position_dim` wide follows a skip), and the colour branch. rgb gets a sigmoid
    /// and density stays raw (the original applies ReLU in the renderer).
    ///
    /// # Errors
    /// [`MlpError::Io`] for unreadable files, [`MlpError::BadFile`] for tensors missing, of the
    /// wrong size, or shaped unlike a NeRF network.
    pub fn from_tf_weights(dir: &Path) -> Result<Self, MlpError> {
        let tensors = read_shapes(dir)?;
        let shapes_path = dir.join("shapes.txt");
        let bad = |m: String| MlpError::bad_file(&shapes_path, m);
        let shape_of = |name: &str| {
            tensors
                .iter()
                .find(|t| t.name == name)
                .map(|t| t.shape.clone())
        };
        let kernel = |name: &str| -> Result<(usize, usize), MlpError> {
            match shape_of(&format!("{name}_kernel")).as_deref() {
                Some(&[i, o]) => Ok((i, o)),
                Some(s) => Err(bad(format!(
                    "{name}_kernel has shape {s:?}, expected [in, out]"
                ))),
                None => Err(bad(format!("no tensor {name}_kernel"))),
            }
        };
        let (position_dim, width) = kernel("dense0")?;
        let depth = (0..)
            .take_while(|i| shape_of(&format!("dense{i}_kernel")).is_some())
            .count();
        let mut skips = Vec::new();
        for l in 1..depth {
            let (fan_in, _) = kernel(&format!("dense{l}"))?;
            if fan_in == width + position_dim {
                skips.push(l - 1);
            } else if fan_in != width {
                return Err(bad(format!(
                    "dense{l} takes {fan_in} inputs: neither {width} nor {width} + {position_dim}"
                )));
            }
        }
        let (direction_dim, colour_width) = if shape_of("viewdirs_kernel").is_some() {
            let (fan_in, colour_width) = kernel("viewdirs")?;
            let (_, bottleneck) = kernel("bottleneck")?;
            (
                fan_in
                    .checked_sub(bottleneck)
                    .ok_or_else(|| bad("viewdirs is narrower than the bottleneck".into()))?,
                colour_width,
            )
        } else {
            (0, width / 2)
        };
        let config = MlpConfig {
            position_dim,
            direction_dim,
            width,
            depth,
            skips,
            colour_width,
            colour_depth: 1,
            rgb_activation: Activation::Sigmoid,
            density_activation: Activation::Identity,
            init: Init::GlorotUniform,
        };
        let mut mlp = Mlp::<T>::zeros(config).map_err(|e| bad(e.to_string()))?;
        for index in 0..mlp.layers().len() {
            let layer = mlp.layers()[index].clone();
            let expect = [vec![layer.fan_in, layer.fan_out], vec![layer.fan_out]];
            for (suffix, want) in ["kernel", "bias"].iter().zip(expect) {
                let name = format!("{}_{suffix}", layer.name);
                let got = shape_of(&name).ok_or_else(|| bad(format!("no tensor {name}")))?;
                if got != want {
                    return Err(bad(format!(
                        "{name} has shape {got:?}, the architecture needs {want:?}"
                    )));
                }
                let values = read_f32(&dir.join(format!("{name}.bin")), want.iter().product())?;
                let (mut kernel, mut bias) = mlp.layer_params_mut(index);
                let cast = |v: f32| T::from(v).unwrap_or_else(T::zero);
                if *suffix == "kernel" {
                    kernel
                        .iter_mut()
                        .zip(values)
                        .for_each(|(d, s)| *d = cast(s));
                } else {
                    bias.iter_mut().zip(values).for_each(|(d, s)| *d = cast(s));
                }
            }
        }
        Ok(mlp)
    }
}
