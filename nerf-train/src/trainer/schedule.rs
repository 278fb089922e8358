//! How long a run trains ([`Budget`]) and the learning rate over it: exponential decay by
//! steps (or over the budget), and the cooldown over the budget's last fraction.
//!
//! A step's learning rate is a function of its step number and of what the checkpoint
//! keeps: with a step budget the cooldown starts at a fixed step; with a time budget the
//! step at which it starts, and the step it is planned to end at, are fixed when the run
//! first reaches it ([`CooldownPlan`], kept in [`crate::TrainState`]), so that a run resumed
//! inside its cooldown takes the uninterrupted run's rates.

use nerf_mlp::ExponentialDecay;
use serde::{Deserialize, Serialize};

use super::Trainer;
use crate::TrainConfig;

/// How long [`Trainer::run`] trains: steps since the (re)start and training seconds (each 0
/// for no limit; at least one must be set).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Budget {
    /// Steps.
    pub steps: u64,
    /// Training seconds (steps only; evaluations and checkpoints come on top).
    pub seconds: f64,
}

impl Budget {
    /// The configuration's `steps` and `minutes`.
    pub fn of(config: &TrainConfig) -> Self {
        Self {
            steps: config.schedule.steps,
            seconds: config.schedule.minutes * 60.0,
        }
    }

    /// How much of the budget `step` steps and `seconds` training seconds have spent, in
    /// [0, 1]: the larger of the two fractions (whichever limit ends the run first); 0 for a
    /// budget with neither limit.
    pub fn progress(&self, step: u64, seconds: f64) -> f64 {
        let by_steps = match self.steps {
            0 => 0.0,
            n => step as f64 / n as f64,
        };
        let by_seconds = match self.seconds {
            s if s > 0.0 && seconds.is_finite() => seconds / s,
            _ => 0.0,
        };
        by_steps.max(by_seconds).clamp(0.0, 1.0)
    }
}

/// The cooldown's factor on the learning rate at `progress` through the budget: 1 before
/// the last `cooldown` of it, then falling exponentially to 0.1 at its end.
fn cooldown_factor(cooldown: f64, progress: f64) -> f64 {
    if cooldown <= 0.0 {
        return 1.0;
    }
    let into = ((progress - (1.0 - cooldown)) / cooldown).clamp(0.0, 1.0);
    0.1_f64.powf(into)
}

/// Where a time budget's cooldown lies in steps (since the (re)start): fixed at the first
/// step that reaches the cooldown's share of the budget, with the step the budget is
/// expected to end at from the rate of the steps so far. The rate then falls from its
/// value at `start` to a tenth of it at `end` (and stays there should the run go on).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CooldownPlan {
    /// The budget it was planned for: a run given another budget plans again.
    pub budget: Budget,
    /// The cooldown's first step.
    pub start: u64,
    /// The step at which the rate reaches a tenth (`> start`).
    pub end: u64,
}

impl CooldownPlan {
    /// The factor on the learning rate at `step`: 1 up to `start`, then exponentially
    /// down to 0.1 at `end`.
    pub fn factor(&self, step: u64) -> f64 {
        let span = self.end.saturating_sub(self.start).max(1);
        let into = step.saturating_sub(self.start) as f64 / span as f64;
        0.1_f64.powf(into.clamp(0.0, 1.0))
    }
}

/// Steps and seconds trained by this process since the (re)start.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(super) struct Timing {
    pub(super) steps: u64,
    pub(super) seconds: f64,
}

impl Budget {
    /// Whether the budget has a time limit (its cooldown is then planned in steps when
    /// the run reaches it, [`CooldownPlan`]).
    fn timed(&self) -> bool {
        self.seconds > 0.0 && self.seconds.is_finite()
    }
}

impl Trainer {
    /// The learning rate of the current step: `learning_rate * lr_decay_rate^(step /
    /// lr_decay_steps)`, or with `lr_decay_steps = 0` the rate reached at the end of the
    /// budget (`learning_rate * lr_decay_rate^progress`, [`Budget::progress`]).
    ///
    /// Over the last `cooldown` of the budget it falls a further tenfold by the end: with a
    /// step budget times `0.1^((progress - (1 - cooldown)) / cooldown)`, with a time budget
    /// by the steps of its [`CooldownPlan`] (none before the run reaches it).
    ///
    /// With `lr_decay_steps = 0` and a time budget the decay itself follows the seconds
    /// spent, so only that setting makes a step's rate depend on the clock.
    pub fn learning_rate(&self) -> f64 {
        let o = &self.state.config.optimizer;
        let progress = || self.budget.progress(self.state.step, self.state.seconds);
        let rate = if o.lr_decay_steps == 0.0 {
            o.learning_rate * o.lr_decay_rate.powf(progress())
        } else {
            ExponentialDecay {
                initial: o.learning_rate,
                rate: o.lr_decay_rate,
                decay_steps: o.lr_decay_steps,
            }
            .learning_rate(self.state.step)
        };
        let cool = if o.cooldown <= 0.0 {
            1.0
        } else if self.budget.timed() {
            match self.state.cooldown {
                Some(plan) if plan.budget == self.budget => plan.factor(self.state.step),
                _ => 1.0,
            }
        } else {
            cooldown_factor(o.cooldown, progress())
        };
        rate * cool
    }

    /// With a time budget, fixes the cooldown's steps ([`CooldownPlan`]) at the first step
    /// that reaches it: the end is where the budget's seconds left run out at the rate of
    /// this process's steps so far (or of the whole run's, before any), and no later than
    /// the budget's steps. Called before each step's learning rate; a plan for another
    /// budget is dropped.
    pub(super) fn plan_cooldown(&mut self) {
        let cooldown = self.state.config.optimizer.cooldown;
        let budget = self.budget;
        if cooldown <= 0.0 || !budget.timed() {
            return;
        }
        if self.state.cooldown.is_some_and(|p| p.budget == budget) {
            return;
        }
        self.state.cooldown = None;
        let (step, seconds) = (self.state.step, self.state.seconds);
        if budget.progress(step, seconds) < 1.0 - cooldown {
            return;
        }
        let rate = match self.timing {
            Timing { steps, seconds } if steps > 0 && seconds > 0.0 => steps as f64 / seconds,
            _ if seconds > 0.0 => step as f64 / seconds,
            _ => 0.0,
        };
        let left = (budget.seconds - seconds).max(0.0);
        let mut end = step.saturating_add((rate * left).ceil() as u64);
        if budget.steps > 0 {
            end = end.min(budget.steps);
        }
        self.state.cooldown = Some(CooldownPlan {
            budget,
            start: step,
            end: end.max(step + 1),
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The cooldown leaves the rate alone until its last fraction of the budget, then
    /// falls without a jump, monotonically, to a tenth at the end.
    #[test]
    fn the_cooldown_falls_tenfold_over_the_last_fraction() {
        for p in [0.0, 0.5, 1.0] {
            assert_eq!(cooldown_factor(0.0, p), 1.0);
        }
        assert_eq!(cooldown_factor(0.1, 0.9), 1.0);
        assert_eq!(cooldown_factor(0.1, 0.2), 1.0);
        assert!((cooldown_factor(0.1, 1.0) - 0.1).abs() < 1e-12);
        assert!((cooldown_factor(0.1, 0.95) - 0.1_f64.sqrt()).abs() < 1e-12);
        let mut last = 1.0;
        for i in 0..=1000 {
            let f = cooldown_factor(0.25, f64::from(i) / 1000.0);
            assert!(f <= last && last - f < 0.01, "step {i}: {last} -> {f}");
            last = f;
        }
    }

    #[test]
    fn progress_is_the_larger_spent_fraction_of_the_budget() {
        let both = Budget {
            steps: 100,
            seconds: 60.0,
        };
        assert_eq!(both.progress(25, 30.0), 0.5);
        assert_eq!(both.progress(75, 30.0), 0.75);
        assert_eq!(both.progress(500, 0.0), 1.0);
        let steps = Budget {
            steps: 100,
            seconds: 0.0,
        };
        assert_eq!(steps.progress(10, 1e9), 0.1);
        let seconds = Budget {
            steps: 0,
            seconds: 60.0,
        };
        assert_eq!(seconds.progress(1000, 15.0), 0.25);
        assert_eq!(seconds.progress(1000, f64::NAN), 0.0);
        let none = Budget {
            steps: 0,
            seconds: 0.0,
        };
        assert_eq!(none.progress(1000, 1000.0), 0.0);
    }
}
