//! Density control as a strategy: when the step accumulates view-space gradients, densifies
//! and prunes, and resets opacities. [`InriaDensity`] is vanilla 3DGS's window; [`RobustDensity`]
//! is RobustSplat's delayed growth with PriSplat's tweaks (docs/method.md §2), which the masked
//! methods use. The trainer asks [`DensityControl::plan`] once per step and runs the plan; the
//! sizing asks for the reset schedule and the growth span it judges growth within.

use super::config::{DensifyConfig, TrainConfig};
use super::stages::{Method, RobustDensifyConfig};

/// What density control does at one iteration.
#[derive(Clone, Debug, PartialEq)]
pub struct DensityPlan {
    /// Accumulate view-space gradients this step.
    pub accumulate: bool,
    /// Densify and prune after this step with these settings.
    pub densify: Option<DensifyConfig>,
    /// Reset opacities after this step.
    pub reset_opacity: bool,
}

/// A density-control schedule (one per method family).
pub trait DensityControl: Send {
    /// The plan of 1-based iteration `it` in a run whose last iteration is `end` (no reset in
    /// the run's last `densify.opacity_reset_interval` steps: a reset needs them to recover).
    fn plan(&self, it: usize, end: usize) -> DensityPlan;

    /// `(start, stop)`: densification may add Gaussians at steps strictly between them
    /// (statistics may accumulate earlier).
    fn growth_span(&self) -> (usize, usize);
}

/// The schedule `config`'s method uses: [`InriaDensity`] for `vanilla`, [`RobustDensity`] for
/// the masked methods.
pub fn for_config(config: &TrainConfig) -> Box<dyn DensityControl> {
    match config.stages.method {
        Method::Vanilla => Box::new(InriaDensity {
            densify: config.densify.clone(),
        }),
        Method::Mask | Method::Prisplat => Box::new(RobustDensity {
            densify: config.densify.clone(),
            robust: config.robust_densify.clone(),
        }),
    }
}

/// Whether `it` falls on the densification interval.
fn on_interval(d: &DensifyConfig, it: usize) -> bool {
    d.interval > 0 && it.is_multiple_of(d.interval)
}

/// Whether a reset at `it` leaves a whole reset interval before the run's end `end` (Inria's
/// 30k schedule never resets in its last window; short runs with `--iterations` would).
fn reset_recovers(d: &DensifyConfig, it: usize, end: usize) -> bool {
    it + d.opacity_reset_interval <= end
}

/// Inria's density control: densify every `densify.interval` steps in
/// `densify.start < it < densify.stop`, reset opacities every `densify.opacity_reset_interval`.
pub struct InriaDensity {
    /// `[densify]`.
    pub densify: DensifyConfig,
}

impl DensityControl for InriaDensity {
    fn plan(&self, it: usize, end: usize) -> DensityPlan {
        let d = &self.densify;
        let densifying = it < d.stop;
        DensityPlan {
            accumulate: densifying,
            densify: (densifying && it > d.start && on_interval(d, it)).then(|| d.clone()),
            reset_opacity: densifying
                && d.opacity_reset_interval > 0
                && it.is_multiple_of(d.opacity_reset_interval)
                && reset_recovers(d, it, end),
        }
    }

    fn growth_span(&self) -> (usize, usize) {
        (self.densify.start, self.densify.stop)
    }
}

/// RobustSplat's delayed growth: statistics from step 1, growth in
/// `robust_densify.start < it < robust_densify.stop` with finer thresholds inside
/// `robust_densify.fine_window`, no screen-size limit, regular resets from
/// `robust_densify.reset_start` plus `robust_densify.extra_resets`.
pub struct RobustDensity {
    /// `[densify]` (thresholds outside the fine window, interval, reset interval).
    pub densify: DensifyConfig,
    /// `[robust_densify]`.
    pub robust: RobustDensifyConfig,
}

impl DensityControl for RobustDensity {
    fn plan(&self, it: usize, end: usize) -> DensityPlan {
        let (d, r) = (&self.densify, &self.robust);
        let densifying = it < r.stop;
        let densify = (densifying && it > r.start && on_interval(d, it)).then(|| {
            let fine = r.fine_window[0] < it && it < r.fine_window[1];
            DensifyConfig {
                grad_threshold: if fine {
                    r.fine_grad_threshold
                } else {
                    d.grad_threshold
                },
                min_opacity: if fine {
                    r.fine_min_opacity
                } else {
                    d.min_opacity
                },
                // RobustSplat / PriSplat pass no screen-size limit (docs/method.md §2).
                prune_large: false,
                ..d.clone()
            }
        });
        let regular = densifying
            && d.opacity_reset_interval > 0
            && it >= r.reset_start
            && (it - r.reset_start).is_multiple_of(d.opacity_reset_interval);
        DensityPlan {
            accumulate: densifying,
            densify,
            reset_opacity: (regular || r.extra_resets.contains(&it)) && reset_recovers(d, it, end),
        }
    }

    fn growth_span(&self) -> (usize, usize) {
        (self.robust.start, self.robust.stop)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inria_densifies_on_its_interval_and_never_resets_in_the_last_window() {
        let d = DensifyConfig {
            start: 50,
            stop: 500,
            interval: 10,
            opacity_reset_interval: 100,
            ..DensifyConfig::default()
        };
        let c = InriaDensity { densify: d };
        assert!(c.plan(60, 1000).densify.is_some());
        assert!(c.plan(61, 1000).densify.is_none());
        assert!(c.plan(50, 1000).densify.is_none(), "start is exclusive");
        assert!(c.plan(200, 1000).reset_opacity);
        assert!(!c.plan(200, 250).reset_opacity, "no time left to recover");
        assert!(!c.plan(500, 1000).accumulate);
        assert_eq!(c.growth_span(), (50, 500));
    }

    #[test]
    fn robust_uses_fine_thresholds_inside_its_window_and_its_extra_resets() {
        let d = DensifyConfig {
            interval: 10,
            opacity_reset_interval: 100,
            grad_threshold: 2e-4,
            ..DensifyConfig::default()
        };
        let r = RobustDensifyConfig {
            start: 100,
            stop: 200,
            reset_start: 150,
            extra_resets: vec![120],
            fine_window: [100, 150],
            fine_grad_threshold: 1e-4,
            fine_min_opacity: 0.01,
        };
        let c = RobustDensity {
            densify: d,
            robust: r,
        };
        let fine = c.plan(110, 1000).densify.expect("densifies at 110");
        assert_eq!(fine.grad_threshold, 1e-4);
        assert!(!fine.prune_large);
        let coarse = c.plan(160, 1000).densify.expect("densifies at 160");
        assert_eq!(coarse.grad_threshold, 2e-4);
        assert!(c.plan(120, 1000).reset_opacity, "an extra reset");
        assert!(c.plan(150, 1000).reset_opacity, "the regular reset");
        assert!(!c.plan(130, 1000).reset_opacity);
        assert!(c.plan(1, 1000).accumulate, "statistics from step 1");
        assert!(c.plan(90, 1000).densify.is_none(), "growth is delayed");
    }
}
