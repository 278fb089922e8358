//! The position encoding's parameter backward, deferred until every lane has run, and the
//! disparity intervals of the distortion loss.

use super::*;

/// A lane's sample positions and the gradients of the position encoding's outputs, rows in
/// ray order, kept for the encoding's parameter backward until every lane has run. That
/// pass then runs once over all lanes' samples, in parallel over the encoding's parameter
/// parts (a hash grid's levels), into the step's gradient: no lane keeps (zeroes, sums) a
/// copy of a table of millions of entries, and each entry sums its contributions in ray
/// order whatever the lane count.
#[derive(Debug, Default)]
pub(super) struct Deferred {
    pub(super) points: Vec<f32>,
    pub(super) grads: Vec<f32>,
}

impl Deferred {
    pub(super) fn clear(&mut self) {
        self.points.clear();
        self.grads.clear();
    }
}

/// The deferred parameter backward of `encoding` over `deferred` (in order) into `d`, in
/// parallel over contiguous groups of its parameter parts, one group per thread.
pub(super) fn scatter_deferred<'a>(
    encoding: &dyn nerf_encoding::Encoding<f32>,
    deferred: impl Iterator<Item = &'a Deferred>,
    d: &mut [f32],
) -> Result<(), RenderError> {
    if encoding.num_params() == 0 {
        return Ok(());
    }
    let width = encoding.output_dim();
    let views = deferred
        .filter(|b| !b.points.is_empty())
        .map(|b| {
            let n = b.points.len() / 3;
            Ok((
                ArrayView2::from_shape((n, 3), &b.points[..])?,
                ArrayView2::from_shape((n, width), &b.grads[..])?,
            ))
        })
        .collect::<Result<Vec<_>, ndarray::ShapeError>>()
        .map_err(|e| RenderError::Invalid(format!("deferred encoding gradients: {e}")))?;
    let parts = encoding.param_parts();
    let per_group = parts.len().div_ceil(rayon::current_num_threads().max(1));
    let mut groups = Vec::new();
    let mut rest = d;
    let mut at = 0;
    for first in (0..parts.len()).step_by(per_group.max(1)) {
        let range = first..(first + per_group).min(parts.len());
        let end = parts[range.end - 1].end;
        let (head, tail) = rest.split_at_mut(end - at);
        groups.push((range, head));
        rest = tail;
        at = end;
    }
    groups.into_par_iter().try_for_each(|(range, slice)| {
        views
            .iter()
            .try_for_each(|(x, g)| encoding.backward_params_parts(x, g, range.clone(), slice))
    })?;
    Ok(())
}

/// The samples of one ray in normalised disparity, `(1/near - 1/t) / (1/near - 1/far)`:
/// midpoints and widths (from the marched intervals, else the differences of `t`).
pub(super) fn disparity_intervals(
    t: &[f32],
    steps: Option<&[f32]>,
    near: f32,
    far: f32,
) -> (Vec<f64>, Vec<f64>) {
    let (near, far) = (f64::from(near), f64::from(far));
    let span = (1.0 / near - 1.0 / far).max(f64::MIN_POSITIVE);
    let m = t
        .iter()
        .map(|&t| (1.0 / near - 1.0 / f64::from(t).max(near)) / span)
        .collect();
    let d = (0..t.len())
        .map(|i| {
            let dt = match steps {
                Some(s) => f64::from(s[i]),
                None if i + 1 < t.len() => f64::from(t[i + 1] - t[i]),
                None => f64::from(t[i] - t[i.saturating_sub(1)]),
            };
            let ti = f64::from(t[i]).max(near);
            dt.max(0.0) / (ti * ti * span)
        })
        .collect();
    (m, d)
}
