//! The density-only pass that finds where marched training rays turn opaque.

use super::*;

/// Buffers of the density-only pass that finds where marched rays turn opaque (and which
/// samples are all but empty), kept from chunk to chunk.
#[derive(Debug, Default)]
pub(super) struct StopBuffers {
    pub(super) density: ForwardCache<f32>,
    /// The densities of the rows of a round.
    pub(super) raw: Vec<f32>,
    /// Where the kept rows are gathered.
    pub(super) kept: SampleRows,
    /// The kept rows, in ray order.
    pub(super) rows: Vec<usize>,
}

impl StopBuffers {
    /// Marches `rays` (each drawing its jitter from its `rngs`) and keeps each ray's
    /// samples up to where its transmittance falls below `config.train_stop_transmittance`,
    /// less those before with an opacity below `config.train_min_alpha`, by the density of
    /// every sample (no colour, no gradient). Returns the kept depths and steps of each ray,
    /// with `samples` holding their rows, encoded (the training pass encodes nothing again).
    ///
    /// The rays are marched in rounds ([`MARCH_ROUND`] samples, then as many again, then twice the
    /// last, up to 32 times), and a ray that has turned opaque is not marched on, so the samples
    /// behind a surface are neither marched nor encoded. The samples and their densities are those
    /// of marching every ray to its end, so the samples kept are the same too (except that a NaN
    /// density behind the point where a ray turned opaque is not looked at; one before it keeps the
    /// whole ray, for the training pass to report).
    pub(super) fn march_and_cut(
        &mut self,
        field: &Field<'_>,
        marcher: &Marcher,
        rays: &[Ray],
        rngs: &mut [ChaCha8Rng],
        config: &RenderConfig,
        samples: &mut SampleRows,
    ) -> Result<PlannedSamples, RenderError> {
        let n = rays.len();
        let mut states: Vec<MarchState> = rays
            .iter()
            .zip(rngs.iter_mut())
            .map(|(ray, rng)| {
                marcher.start(ray, config.near, config.far, config.perturb.then_some(rng))
            })
            .collect();
        let mut t = vec![Vec::new(); n];
        let mut dts = vec![Vec::new(); n];
        // Each ray's densities, and its rows in `samples` as (first, count) per round.
        let mut raw = vec![Vec::new(); n];
        let mut segments: Vec<Vec<(usize, usize)>> = vec![Vec::new(); n];
        let stop = config.train_stop_transmittance;
        let mut scans: Vec<OpacityScan> = rays
            .iter()
            .map(|ray| OpacityScan::new(ray.direction_norm(), config.density_activation, stop))
            .collect();
        samples.clear(field);
        let mut alive: Vec<usize> = (0..n).collect();
        // Rounds of 16, 16, 32, 64... samples: few rounds for the long rays that stay clear.
        let mut round = 0_u32;
        while !alive.is_empty() {
            let limit = MARCH_ROUND << round.saturating_sub(1).min(5);
            round += 1;
            let mut round_t = vec![Vec::new(); alive.len()];
            let mut round_dts = vec![Vec::new(); alive.len()];
            for ((&r, ts), ds) in alive.iter().zip(&mut round_t).zip(&mut round_dts) {
                marcher.advance(&rays[r], &mut states[r], limit, ts, ds);
            }
            let round_rays: Vec<Ray> = alive.iter().map(|&r| rays[r]).collect();
            let mut row = samples.append(field, &round_rays, &round_t, config)?;
            densities(field, samples, row, &mut self.density, &mut self.raw)?;
            let mut at = 0;
            let mut next = Vec::with_capacity(alive.len());
            for ((&r, ts), ds) in alive.iter().zip(&round_t).zip(&round_dts) {
                let len = ts.len();
                if len == 0 {
                    continue;
                }
                segments[r].push((row, len));
                raw[r].extend_from_slice(&self.raw[at..at + len]);
                t[r].extend_from_slice(ts);
                dts[r].extend_from_slice(ds);
                row += len;
                at += len;
                scans[r].extend(&self.raw[at - len..at], ds);
                if !scans[r].opaque() && !states[r].done() {
                    next.push(r);
                }
            }
            alive = next;
        }

        // alpha < a  <=>  sigma dl < -ln(1 - a).
        let min_depth = -(1.0 - f64::from(config.train_min_alpha)).ln();
        self.rows.clear();
        for (r, ray) in rays.iter().enumerate() {
            let (ts, ds, raw) = (&mut t[r], &mut dts[r], &raw[r]);
            let keep = scans[r].kept(raw.len());
            let norm = f64::from(ray.direction_norm());
            let rows = segments[r]
                .iter()
                .flat_map(|&(first, len)| first..first + len);
            let mut kept = 0;
            for (i, row) in rows.take(keep).enumerate() {
                if min_depth > 0.0 {
                    let depth = config.density_activation.apply(f64::from(raw[i]))
                        * f64::from(ds[i]).max(0.0)
                        * norm;
                    // NaN is kept, for the training pass to report.
                    if !(depth.is_nan() || depth >= min_depth) {
                        continue;
                    }
                }
                self.rows.push(row);
                ts[kept] = ts[i];
                ds[kept] = ds[i];
                kept += 1;
            }
            ts.truncate(kept);
            ds.truncate(kept);
        }
        self.kept.gather(samples, &self.rows);
        std::mem::swap(samples, &mut self.kept);
        Ok(PlannedSamples {
            t,
            steps: Some(dts),
        })
    }
}

/// The density of each of `samples`' rows from `first` on into `out`.
pub(super) fn densities(
    field: &Field<'_>,
    samples: &SampleRows,
    first: usize,
    cache: &mut ForwardCache<f32>,
    out: &mut Vec<f32>,
) -> Result<(), RenderError> {
    out.clear();
    if samples.len() <= first {
        return Ok(());
    }
    let Some((density, _)) = field
        .mlp
        .forward_density_into(&samples.encoded.slice(s![first.., ..]), cache)?
    else {
        return Err(RenderError::Invalid(
            "a density-only pass needs a network whose density has its own head".into(),
        ));
    };
    out.extend(density.iter());
    Ok(())
}
