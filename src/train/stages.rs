//! The staged schedule of PriSplat (docs/method.md §1) as explicit, configured stages, and the
//! RobustSplat density-control changes that go with a mask.
//!
//! | stage | iterations (CPU schedule) | supervision |
//! |---|---|---|
//! | [`Stage::Warmup`] | 1 … `mask_start − 1` | unmasked loss, MLP idle |
//! | [`Stage::Masked`] | `mask_start` … `harmonize_at` | masked loss, MLP trained |
//! | [`Stage::Harmonized`] | `harmonize_at + 1` … `harmonize_end` | harmonised views (slot) |
//! | [`Stage::Refinement`] | `harmonize_end + 1` … end | masked loss |
//!
//! `vanilla` runs every iteration as plain 3DGS; `mask` (RobustSplat, ablation (a)) runs the
//! stages with an empty harmonisation slot; `prisplat` fills the slot with the harmonizer.

use serde::{Deserialize, Serialize};

/// Which row of the paper's tables a fit reproduces.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// Plain 3DGS: no mask, Inria density control.
    Vanilla,
    /// Mask MLP + delayed growth, no harmonizer (RobustSplat-style; Table 2 row a).
    Mask,
    /// The full method: mask + harmonisation window.
    Prisplat,
}

/// Stage of one iteration.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stage {
    /// Full-image warm-up (no mask).
    Warmup,
    /// Masked fitting with the MLP trained.
    Masked,
    /// Harmonised supervision window.
    Harmonized,
    /// Masked refinement.
    Refinement,
}

/// `[stages]`: the method and its stage boundaries (CPU schedule = paper × 0.1).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StagesConfig {
    /// Which method (`fit_scene --method` overrides it).
    pub method: Method,
    /// First iteration of masked fitting and MLP training (`mask_beginning`: 500; CPU 50).
    pub mask_start: usize,
    /// Coarse → fine mask supervision switch (`bootstrap_iter`: 20 000; CPU 2 000).
    pub bootstrap: usize,
    /// Decay constant of the MLP's "static" prior (`beta_reg`: 2 000; CPU 200).
    pub prior_decay: f32,
    /// The harmonisation event (`use_inpaint_iter`: 10 000; CPU 1 000).
    pub harmonize_at: usize,
    /// End of harmonised supervision (`use_inpaint_iter_end`: 20 000; CPU 2 000).
    pub harmonize_end: usize,
    /// The MLP is not trained for this many steps after each regular opacity reset at or after
    /// `robust_densify.reset_start` (300; CPU 30).
    pub mlp_pause_after_reset: usize,
    /// After that minimum the MLP stays paused until the running mean of the training MSE is
    /// within this share of its level before the reset (or `densify.opacity_reset_interval`
    /// steps have passed): the renders, not a step count, say when a reset's dark renders are
    /// over (`mask::reset_recovery`; not in the reference code). 0.1 = within 10 %.
    pub mlp_resume_tolerance: f32,
}

impl Default for StagesConfig {
    fn default() -> Self {
        Self {
            method: Method::Vanilla,
            mask_start: 50,
            bootstrap: 2000,
            prior_decay: 200.0,
            harmonize_at: 1000,
            harmonize_end: 2000,
            mlp_pause_after_reset: 30,
            mlp_resume_tolerance: 0.1,
        }
    }
}

impl StagesConfig {
    /// Stage of 1-based iteration `it` for the configured method.
    pub fn stage_at(&self, it: usize) -> Stage {
        if self.method == Method::Vanilla || it < self.mask_start {
            Stage::Warmup
        } else if it <= self.harmonize_at {
            Stage::Masked
        } else if it <= self.harmonize_end {
            Stage::Harmonized
        } else {
            Stage::Refinement
        }
    }

    /// Whether the mask MLP exists in this method.
    pub fn uses_mask(&self) -> bool {
        self.method != Method::Vanilla
    }
}

/// `[robust_densify]`: density control used instead of `[densify]`'s window and resets when a
/// mask is used (RobustSplat delayed growth + PriSplat's code tweaks, docs/method.md §1.1, D10).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RobustDensifyConfig {
    /// Densify when `start < it < stop` (10 000 / 20 000; CPU 1 000 / 2 000).
    pub start: usize,
    /// See `start`.
    pub stop: usize,
    /// First regular opacity reset (15 000; CPU 1 500); then every `densify.opacity_reset_interval`
    /// while densifying.
    pub reset_start: usize,
    /// Extra opacity resets (10k…14k every 1k and 27k; CPU 1 000…1 400, 2 700).
    pub extra_resets: Vec<usize>,
    /// Iterations `[from, to)` (exclusive of `from` like the code: `from < it < to`) with the
    /// lowered thresholds below (10 000–15 000; CPU 1 000–1 500).
    pub fine_window: [usize; 2],
    /// Gradient threshold inside `fine_window` (1e-4).
    pub fine_grad_threshold: f32,
    /// Prune opacity inside `fine_window` (0.01).
    pub fine_min_opacity: f32,
}

impl Default for RobustDensifyConfig {
    fn default() -> Self {
        Self {
            start: 1000,
            stop: 2000,
            reset_start: 1500,
            extra_resets: vec![1000, 1100, 1200, 1300, 1400, 2700],
            fine_window: [1000, 1500],
            fine_grad_threshold: 1e-4,
            fine_min_opacity: 0.01,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stages_follow_the_boundaries() {
        let mut s = StagesConfig {
            method: Method::Mask,
            ..Default::default()
        };
        assert_eq!(s.stage_at(49), Stage::Warmup);
        assert_eq!(s.stage_at(50), Stage::Masked);
        assert_eq!(s.stage_at(1000), Stage::Masked);
        assert_eq!(s.stage_at(1001), Stage::Harmonized);
        assert_eq!(s.stage_at(2001), Stage::Refinement);
        s.method = Method::Vanilla;
        assert_eq!(s.stage_at(1500), Stage::Warmup);
    }
}
