//! When the mask MLP may learn again after an opacity reset.
//!
//! An opacity reset clamps every Gaussian to a low opacity: for the steps after it the renders
//! are dark and the residual is large on every pixel, so an MLP trained then learns that the
//! whole view is a distractor and its masks collapse (measured on Sacre Coeur with
//! `configs/fast.toml`: 8.9 dB on the test views with a 10-step pause against 11.7 dB with a
//! 100-step one and 11.2 dB for vanilla; docs/history/notebook-2026-12.md#stage-boundaries).
//! How long the renders take to recover is a number of optimiser steps (the learning
//! rates are the paper's on every schedule), not a share of the run, so a pause scaled with the
//! run is too short on short schedules. The gate here waits for the renders themselves: after a
//! reset the MLP stays paused at least `stages.mlp_pause_after_reset` steps and then until the
//! running mean of the training steps' MSE is back within `stages.mlp_resume_tolerance` of its
//! level before the reset, or until `densify.opacity_reset_interval` steps have passed.

use serde::{Deserialize, Serialize};

/// Weight of one step's MSE in the running mean (about a 10-step window: long enough to
/// average over views of different difficulty, short enough to see the recovery).
pub const MSE_MEAN_WEIGHT: f64 = 0.1;

/// How long the gate waits and how close the renders must come back (all from the config).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RecoveryRule {
    /// Fewest paused steps after a reset (`stages.mlp_pause_after_reset`).
    pub min_pause: usize,
    /// Most paused steps after a reset (`densify.opacity_reset_interval`, at least `min_pause`).
    pub max_pause: usize,
    /// The running MSE may exceed its pre-reset level by this share
    /// (`stages.mlp_resume_tolerance`; 0.1 = 10 %).
    pub tolerance: f64,
}

/// The gate's state: the running mean of the training MSE and the reset being recovered from.
/// Saved in checkpoints so a resumed run pauses as the uninterrupted one would.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ResetRecovery {
    /// Running mean of the steps' MSE since the last reset (`None` right after one).
    mean: Option<f64>,
    /// The running mean just before the reset being recovered from (`None`: not recovering).
    before_reset: Option<f64>,
    /// Iteration of the last reset while recovering.
    reset_at: Option<usize>,
}

impl ResetRecovery {
    /// Records an opacity reset applied at the end of 1-based iteration `it`. A reset while the
    /// renders are still recovering from the previous one keeps that one's level as the target
    /// (the renders before it were not yet representative).
    pub fn reset(&mut self, it: usize) {
        if self.reset_at.is_none() {
            self.before_reset = self.mean;
        }
        self.reset_at = Some(it);
        self.mean = None;
    }

    /// Adds the training MSE of step `it` (a non-finite value is ignored) and ends the
    /// recovery once `rule` says the renders are back.
    pub fn observe(&mut self, it: usize, mse: f32, rule: &RecoveryRule) {
        if mse.is_finite() {
            let mse = f64::from(mse);
            self.mean = Some(match self.mean {
                Some(m) => m + MSE_MEAN_WEIGHT * (mse - m),
                None => mse,
            });
        }
        let Some(at) = self.reset_at else { return };
        let since = it.saturating_sub(at);
        let back = match (self.mean, self.before_reset) {
            (Some(now), Some(before)) => now <= before * (1.0 + rule.tolerance),
            // No level from before the reset (a reset before any step): wait the minimum.
            _ => true,
        };
        if since >= rule.max_pause.max(rule.min_pause) || (since >= rule.min_pause && back) {
            self.reset_at = None;
            self.before_reset = None;
        }
    }

    /// Whether the MLP may train at the next step (no reset being recovered from).
    pub fn recovered(&self) -> bool {
        self.reset_at.is_none()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const RULE: RecoveryRule = RecoveryRule {
        min_pause: 10,
        max_pause: 300,
        tolerance: 0.1,
    };

    /// Steps `from..=to` with MSE `mse(it)`.
    fn run(gate: &mut ResetRecovery, from: usize, to: usize, mse: impl Fn(usize) -> f32) {
        for it in from..=to {
            gate.observe(it, mse(it), &RULE);
        }
    }

    #[test]
    fn the_gate_waits_for_the_renders_not_a_fixed_count() {
        let mut gate = ResetRecovery::default();
        run(&mut gate, 1, 100, |_| 0.01);
        assert!(gate.recovered());
        gate.reset(100);
        assert!(!gate.recovered());
        // Dark renders that recover linearly from 0.2 at step 101 to 0.01 at step 250.
        let recovering = |it: usize| (0.2 - 0.19 * (it - 100) as f32 / 150.0).max(0.01);
        run(&mut gate, 101, 200, recovering);
        assert!(!gate.recovered(), "still 3× the pre-reset MSE at step 200");
        run(&mut gate, 201, 300, recovering);
        assert!(gate.recovered(), "back to the pre-reset level by step 300");
    }

    #[test]
    fn the_minimum_pause_holds_even_when_the_renders_look_recovered() {
        let mut gate = ResetRecovery::default();
        run(&mut gate, 1, 50, |_| 0.01);
        gate.reset(50);
        run(&mut gate, 51, 59, |_| 0.01);
        assert!(!gate.recovered());
        run(&mut gate, 60, 60, |_| 0.01);
        assert!(gate.recovered());
    }

    #[test]
    fn renders_that_never_recover_release_the_mlp_after_the_longest_pause() {
        let mut gate = ResetRecovery::default();
        run(&mut gate, 1, 50, |_| 0.01);
        gate.reset(50);
        run(&mut gate, 51, 349, |_| 0.05);
        assert!(!gate.recovered());
        run(&mut gate, 350, 350, |_| 0.05);
        assert!(gate.recovered());
    }

    #[test]
    fn a_reset_during_a_recovery_keeps_the_level_from_before_the_first() {
        let mut gate = ResetRecovery::default();
        run(&mut gate, 1, 100, |_| 0.01);
        gate.reset(100);
        run(&mut gate, 101, 150, |_| 0.1);
        gate.reset(150);
        // 0.02 would pass against a target taken from the dark renders (0.1), not against 0.01.
        run(&mut gate, 151, 200, |_| 0.02);
        assert!(!gate.recovered());
        run(&mut gate, 201, 260, |_| 0.0105);
        assert!(gate.recovered());
    }

    #[test]
    fn non_finite_errors_do_not_poison_the_running_mean() {
        let mut gate = ResetRecovery::default();
        run(&mut gate, 1, 20, |_| 0.01);
        gate.observe(21, f32::NAN, &RULE);
        gate.reset(21);
        run(&mut gate, 22, 31, |_| 0.0101);
        assert!(gate.recovered());
    }
}
