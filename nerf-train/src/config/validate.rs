//! The check of a configuration, and the typed error naming the setting that fails it.

use crate::TrainConfig;

/// A setting that does not read or does not fit: its key (`section.key`, or as given), the
/// value (as written; empty where there is none) and why.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{}{reason}", self.prefix())]
pub struct ConfigError {
    /// The setting.
    pub key: String,
    /// Its value, as written.
    pub value: String,
    /// What is wrong.
    pub reason: String,
}

impl ConfigError {
    /// `key = value: reason`.
    pub fn new(
        key: impl Into<String>,
        value: impl Into<String>,
        reason: impl Into<String>,
    ) -> Self {
        Self {
            key: key.into(),
            value: value.into(),
            reason: reason.into(),
        }
    }

    /// The error with `value` as the setting's value.
    pub fn with_value(mut self, value: impl Into<String>) -> Self {
        self.value = value.into();
        self
    }

    /// The error with `context` (a file, the overrides given) before its reason.
    pub fn within(mut self, context: impl std::fmt::Display) -> Self {
        self.reason = format!("{} ({context})", self.reason);
        self
    }

    fn prefix(&self) -> String {
        match (self.key.is_empty(), self.value.is_empty()) {
            (true, _) => String::new(),
            // An unknown key's reason names it already.
            (false, _) if self.reason.starts_with("unknown setting") => String::new(),
            (false, true) => format!("{}: ", self.key),
            (false, false) => format!("{} = {}: ", self.key, self.value),
        }
    }
}

/// `Err` naming `key` and its value unless `ok`.
fn need(
    ok: bool,
    key: &str,
    value: impl std::fmt::Display,
    reason: &str,
) -> Result<(), ConfigError> {
    match ok {
        true => Ok(()),
        false => Err(ConfigError::new(key, value.to_string(), reason)),
    }
}

/// A configuration that passed [`TrainConfig::validate`], as [`crate::Trainer::new`] takes it:
/// checked where it is made (from a preset, a file, overrides and flags), not again where it
/// is used.
#[derive(Debug, Clone, PartialEq)]
pub struct CheckedConfig(TrainConfig);

impl CheckedConfig {
    /// The configuration.
    pub fn into_inner(self) -> TrainConfig {
        self.0
    }
}

impl std::ops::Deref for CheckedConfig {
    type Target = TrainConfig;
    fn deref(&self) -> &TrainConfig {
        &self.0
    }
}

impl TryFrom<TrainConfig> for CheckedConfig {
    type Error = ConfigError;
    fn try_from(config: TrainConfig) -> Result<Self, ConfigError> {
        config.validate()?;
        Ok(Self(config))
    }
}

impl TrainConfig {
    /// The configuration, checked ([`TrainConfig::validate`]).
    ///
    /// # Errors
    /// [`ConfigError`] naming the first setting that does not fit.
    pub fn check(self) -> Result<CheckedConfig, ConfigError> {
        CheckedConfig::try_from(self)
    }

    /// Checks every setting.
    ///
    /// # Errors
    /// [`ConfigError`] naming the first setting that does not fit.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let positive = [
            ("network.width", self.network.width),
            ("network.depth", self.network.depth),
            ("sampling.coarse_samples", self.sampling.coarse_samples),
            ("optimizer.rays_per_step", self.optimizer.rays_per_step),
            ("compute.chunk_rays", self.compute.chunk_rays),
            ("schedule.downscale", self.schedule.downscale as usize),
        ];
        for (key, v) in positive {
            need(v > 0, key, v, "must be at least 1")?;
        }
        let app = self.network.appearance;
        need(
            app <= nerf_model::MAX_APPEARANCE_DIM && (app == 0 || self.network.view_directions),
            "network.appearance",
            app,
            &format!(
                "need at most {} and view_directions = true (the colour branch takes the codes)",
                nerf_model::MAX_APPEARANCE_DIM
            ),
        )?;
        let o = &self.optimizer;
        let positive = |v: f64| v.is_finite() && v > 0.0;
        let at_least_0 = |v: f64| v.is_finite() && v >= 0.0;
        need(
            positive(o.learning_rate),
            "optimizer.learning_rate",
            o.learning_rate,
            "must be positive",
        )?;
        need(
            positive(o.lr_decay_rate),
            "optimizer.lr_decay_rate",
            o.lr_decay_rate,
            "must be positive",
        )?;
        need(
            o.cooldown.is_finite() && (0.0..=1.0).contains(&o.cooldown),
            "optimizer.cooldown",
            o.cooldown,
            "need a fraction of the budget in [0, 1] (0: none)",
        )?;
        need(
            at_least_0(o.lr_decay_steps),
            "optimizer.lr_decay_steps",
            o.lr_decay_steps,
            "must be >= 0 (0: decay over the budget)",
        )?;
        need(
            at_least_0(o.pose_learning_rate),
            "optimizer.pose_learning_rate",
            o.pose_learning_rate,
            "must be >= 0 (0: no pose refinement)",
        )?;
        let s = &self.schedule;
        need(
            at_least_0(s.minutes),
            "schedule.minutes",
            s.minutes,
            "must be >= 0",
        )?;
        need(
            0.0 < s.centre_crop_fraction && s.centre_crop_fraction <= 1.0,
            "schedule.centre_crop_fraction",
            s.centre_crop_fraction,
            "must lie in (0, 1]",
        )?;
        let p = &self.sampling;
        need(
            p.near >= 0.0 && p.far >= 0.0 && (p.far == 0.0 || p.far > p.near),
            "sampling.near",
            format!("{} (far {})", p.near, p.far),
            "need 0 <= near < far (0 = from the data)",
        )?;
        let oc = &self.occupancy;
        need(
            !oc.enabled || oc.max_samples > 0,
            "occupancy.max_samples",
            oc.max_samples,
            "must be at least 1",
        )?;
        need(
            !oc.enabled || (1..=nerf_render::MAX_OCCUPANCY_RESOLUTION).contains(&oc.resolution),
            "occupancy.resolution",
            oc.resolution,
            &format!(
                "need 1 to {} cells per side",
                nerf_render::MAX_OCCUPANCY_RESOLUTION
            ),
        )?;
        let f = f64::from;
        need(
            at_least_0(f(p.depth_loss)),
            "sampling.depth_loss",
            p.depth_loss,
            "need a finite number >= 0 (0: off)",
        )?;
        need(
            positive(f(p.depth_rays)) && p.depth_rays <= 1.0,
            "sampling.depth_rays",
            p.depth_rays,
            "need a fraction in (0, 1]",
        )?;
        need(
            at_least_0(f(p.distortion)),
            "sampling.distortion",
            p.distortion,
            "need a finite number >= 0",
        )?;
        let below_1 = |v: f32| v.is_finite() && (0.0..1.0).contains(&v);
        need(
            below_1(oc.stop_transmittance),
            "occupancy.stop_transmittance",
            oc.stop_transmittance,
            "need 0 <= value < 1 (0 keeps every sample)",
        )?;
        need(
            below_1(oc.min_alpha),
            "occupancy.min_alpha",
            oc.min_alpha,
            "need 0 <= value < 1 (0 keeps every sample)",
        )?;
        need(
            positive(f(oc.decay)) && oc.decay <= 1.0,
            "occupancy.decay",
            oc.decay,
            "need 0 < decay <= 1",
        )?;
        need(
            positive(f(oc.cone)) && oc.cone <= 1.0,
            "occupancy.cone",
            oc.cone,
            "need 0 < cone <= 1",
        )?;
        let e = &self.encoding;
        need(
            e.position_frequencies > 0 || e.include_input,
            "encoding.position_frequencies",
            e.position_frequencies,
            "0 needs include_input = true (the unencoded model)",
        )?;
        need(
            (1..=4).contains(&e.sh_degree),
            "encoding.sh_degree",
            e.sh_degree,
            "need 1 to 4 bands (1, 4, 9 or 16 values)",
        )?;
        Ok(())
    }
}
