//! Automatic sizing's hooks in the step ([`super::sizing`] decides; this runs the decisions on
//! the trainer): the proxy measurement after the update, the removal of growth that did not
//! pay (trim, rollback or rewind), the shrink trials ([`super::shrink_trial`]) and the SH-band
//! checks after density control; and the state they keep and restore.

use super::density::DensityStats;
use super::exposure::Exposure;
use super::params::GaussianParams;
use super::sizing::{
    BandCheck, Measurement, RunFacts, SizingState, UnpaidGrowth, UpcomingWindows, check_views,
};
use super::strategy::KeptMethodState;
use super::trainer::Trainer;
use anyhow::{Context, Result};
use burn::tensor::Tensor;

/// Under `sizing.sh_holdout` at most one training view in this many is held out of the SH
/// bands' training for the band checks (the bands still learn from the other three quarters).
const SH_HOLDOUT_SHARE: usize = 4;

/// What the sizing keeps in memory between its measurements; none of it is checkpointed.
#[derive(Default)]
pub(super) struct SizingMemory {
    /// The proxy views' renders `[H,W,3]` of the last measurement ([`Trainer::proxy_views`])
    /// and that measurement's iteration: the next measurement scores them and its own renders
    /// on the same pixels ([`Measurement::gain_db`]).
    pub(super) check_renders: Option<(usize, Vec<Tensor<3>>)>,
    /// The state at the start of the last `sizing.growth_patience` grow windows: what
    /// [`UnpaidGrowth::Rollback`] and [`UnpaidGrowth::Rewind`] restore when their growth did
    /// not pay (a resumed run trims instead).
    pub(super) growth_starts: Vec<KeptState>,
    /// The other branch of the running shrink trial ([`super::shrink_trial`]; a resumed run
    /// abandons the trial).
    pub(super) trial: Option<super::shrink_trial::TrialBranch>,
}

/// The scores of one sizing measurement ([`Trainer::check_view_scores`]).
pub(super) struct ProxyScores {
    /// Mean PSNR of the proxy's views, dB ([`Measurement::psnr`]).
    pub(super) psnr: f64,
    /// The gain over the previous measurement's renders on the same pixels, dB, and that
    /// measurement's iteration ([`Measurement::gain_db`], [`Measurement::gain_from`]).
    pub(super) gain: Option<(f64, usize)>,
    /// The smallest view's share of held-out static pixels, in [0,1] (`None`: read on
    /// training views, [`Measurement::static_share`]).
    pub(super) static_share: Option<f64>,
}

/// What the sizing did after a step's update.
pub(super) struct SizingOutcome {
    /// The proxy measurement taken, if one was due.
    pub(super) measurement: Option<Measurement>,
    /// The iteration a rewind went back to ([`super::StepResult::rewound_to`]).
    pub(super) rewound_to: Option<usize>,
    /// The start of a shrink trial whose first branch was put back
    /// ([`super::StepResult::restored_branch`]).
    pub(super) restored_branch: Option<usize>,
}

/// The trainer's whole state at a proxy measurement (after that step's update, before its
/// density control). Kept at the start of a grow window, it is what
/// [`UnpaidGrowth::Rollback`] (the Gaussians) and [`UnpaidGrowth::Rewind`] (all of it, and the
/// step count) restore when the window's growth did not pay; a shrink trial keeps one per
/// branch ([`super::shrink_trial`]). Tensors are shared with the live state until it changes
/// them, so keeping one costs the memory of the tensors the steps since replaced.
pub(super) struct KeptState {
    /// Iteration of the measurement.
    pub(super) iteration: usize,
    /// Gaussian values and Adam moments.
    pub(super) params: GaussianParams,
    /// Densification statistics since the last densification (the step's density control
    /// still uses them).
    pub(super) stats: DensityStats,
    /// Per-view exposure with its Adam state.
    pub(super) exposure: Exposure,
    /// The method's own state ([`MethodStrategy::keep`]: the mask MLP with its Adam state,
    /// the residual histogram and the reset gate, the harmonised views).
    pub(super) method: KeptMethodState,
    /// The sizing decisions up to and including the measurement.
    pub(super) sizing: SizingState,
}

impl Trainer {
    /// The sizing's hook after the update of the step of iteration `it` (before density
    /// control): the measurement when one is due (`densifying`: the step accumulated density
    /// statistics), the removal of unpaid growth when decided, the shrink trial's next move.
    pub(super) fn sizing_after_update(
        &mut self,
        it: usize,
        densifying: bool,
    ) -> Result<SizingOutcome> {
        let measurement = self.measure(densifying)?;
        if self.sizing.trim_pending {
            self.remove_unpaid_growth()?;
        }
        let restored_branch = match &measurement {
            Some(m) if self.iteration == it => self.shrink_trial_step(m)?,
            _ => None,
        };
        Ok(SizingOutcome {
            measurement,
            rewound_to: (self.iteration != it).then_some(self.iteration),
            restored_branch,
        })
    }

    /// Whether the sizing may take a decision that can fail after the update of iteration
    /// `it` (a measurement is due there): the step then keeps its starting state to fall back
    /// to.
    pub(super) fn sizing_may_fail_at(&self, it: usize) -> bool {
        SizingState::measurement_due(&self.config.sizing, &self.run_facts(), it)
            || self.sizing.trim_pending
    }

    /// What the sizing decides within: window length, automatic choices, earliest stop.
    pub fn run_facts(&self) -> RunFacts {
        let cfg = &self.config;
        let stages_end = self.growth_span().1.max(self.method().stages_end());
        RunFacts {
            auto_gaussians: cfg.model.max_gaussians.is_auto(),
            auto_iterations: cfg.schedule.iterations.is_auto(),
            earliest_stop: stages_end.max(cfg.sizing.min_iterations),
            iteration_cap: cfg.iteration_cap(),
            gaussian_cap: cfg.gaussian_cap(),
        }
    }

    /// Whether density control could add Gaussians in the `sizing.window` steps that end at
    /// 1-based iteration `it`: they overlap the method's densification steps
    /// (`densify.start < step < densify.stop` for `vanilla`, `robust_densify` for the masked
    /// methods, whose statistics accumulate from step 1 but whose growth starts at
    /// `robust_densify.start`). A sizing measurement records it ([`Measurement::could_grow`]).
    fn could_grow_before(&self, it: usize) -> bool {
        let cfg = &self.config;
        let (start, stop) = self.growth_span();
        start < it && it.saturating_sub(cfg.sizing.window) + 1 < stop
    }

    /// PSNR of `render` (`[H,W,3]`) against training view `view`'s photo over `pixels`
    /// (`[H,W]`, from [`Self::fitted_pixels`]; every pixel when `None`), dB.
    pub fn photo_psnr(&self, view: usize, render: Tensor<3>, pixels: Option<&Tensor<2>>) -> f64 {
        let image = self.views[view].image();
        match pixels {
            Some(mask) => crate::metrics::masked_psnr(render, image, mask.clone()),
            None => crate::metrics::psnr(render, image),
        }
    }

    /// The whole state now, with the iteration, for a later [`Self::restore_state`].
    pub(super) fn keep_state(&self) -> KeptState {
        KeptState {
            iteration: self.iteration,
            params: self.params.clone(),
            stats: self.stats.clone(),
            exposure: self.exposure.clone(),
            method: self.method().keep(),
            sizing: self.sizing.clone(),
        }
    }

    /// Puts back a state from [`Self::keep_state`], the iteration and the sizing decisions
    /// included.
    pub(super) fn restore_state(&mut self, kept: KeptState) {
        self.iteration = kept.iteration;
        self.params = kept.params;
        self.stats = kept.stats;
        self.exposure = kept.exposure;
        self.method_mut().restore(kept.method);
        self.sizing = kept.sizing;
    }

    /// Whether a measurement at iteration `it` falls within `sizing.reset_recovery` steps after
    /// an opacity reset (not scored).
    fn recovering_at(&self, it: usize) -> bool {
        (it.saturating_sub(self.config.sizing.reset_recovery).max(1)..it)
            .any(|r| self.resets_opacity_at(r))
    }

    /// The opacity resets of the window of `sizing.window` steps starting at iteration `start`,
    /// as offsets from it ([`Measurement::window_resets`]).
    fn resets_in_window(&self, start: usize) -> Vec<usize> {
        (start.max(1)..start + self.config.sizing.window)
            .filter(|&r| self.resets_opacity_at(r))
            .map(|r| r - start)
            .collect()
    }

    /// The reset schedule of the two windows after a measurement at `it`
    /// ([`SizingState::record_scheduled`]).
    fn upcoming_windows(&self, it: usize) -> UpcomingWindows {
        let w = self.config.sizing.window;
        UpcomingWindows {
            resets: [self.resets_in_window(it), self.resets_in_window(it + w)],
            recovering: [self.recovering_at(it + w), self.recovering_at(it + 2 * w)],
        }
    }

    /// The sizing proxy measurement of this iteration, when one is due (after the update,
    /// before density control); recorded in [`Self::sizing`], which takes its decisions.
    fn measure(&mut self, densifying: bool) -> Result<Option<Measurement>> {
        let run = self.run_facts();
        let cfg = &self.config.sizing;
        let it = self.iteration;
        if !SizingState::measurement_due(cfg, &run, it) {
            return Ok(None);
        }
        let recovering = self.recovering_at(it);
        let window_resets = self.resets_in_window(it.saturating_sub(cfg.window));
        let scores = self.check_view_scores(it)?;
        let m = Measurement {
            iteration: it,
            psnr: scores.psnr,
            gaussians: self.params.len(),
            recovering,
            densifying,
            could_grow: self.could_grow_before(it),
            window_resets,
            gain_db: scores.gain.map(|(gain, _)| gain),
            gain_from: scores.gain.map(|(_, from)| from),
            static_share: scores.static_share,
        };
        let config = self.config.sizing.clone();
        let upcoming = self.upcoming_windows(it);
        self.sizing
            .record_scheduled(&config, &run, m.clone(), Some(&upcoming));
        if self.sizing.grow_window_starts_at(it) && config.unpaid_growth != UnpaidGrowth::Trim {
            let kept = self.keep_state();
            self.sizing_memory.growth_starts.push(kept);
            let excess = self
                .sizing_memory
                .growth_starts
                .len()
                .saturating_sub(config.growth_patience);
            self.sizing_memory.growth_starts.drain(..excess);
        }
        Ok(Some(m))
    }

    /// Removes the growth that did not pay (the budget went back below the count,
    /// [`SizingState::trim_pending`]): restores the model kept at the start of the first unpaid
    /// grow window under [`UnpaidGrowth::Rollback`], or that window's whole state and step
    /// count under [`UnpaidGrowth::Rewind`], when it is there; else removes the excess
    /// Gaussians lowest blend weight first. Records which in the growth stop.
    ///
    /// A step calls this itself when the decision comes. Called outside a step under
    /// [`UnpaidGrowth::Rewind`], it restores the state and the step count only: the density
    /// control of the iteration it went back to, which a step runs after the rewind at the
    /// frozen budget, is left to the caller.
    pub fn remove_unpaid_growth(&mut self) -> Result<()> {
        let keep = self.gaussian_budget();
        let before = self.params.len();
        let decided_at = self.iteration;
        let from = self
            .sizing
            .growth_stop
            .as_ref()
            .and_then(|s| s.from_iteration);
        let kept = from
            .and_then(|at| {
                self.sizing_memory
                    .growth_starts
                    .iter()
                    .position(|g| g.iteration == at)
            })
            .map(|i| self.sizing_memory.growth_starts.swap_remove(i));
        let mode = self.config.sizing.unpaid_growth;
        let removal = match (mode, kept) {
            (UnpaidGrowth::Rollback, Some(start)) if start.params.len() == keep => {
                self.params = start.params;
                self.stats = DensityStats::zeros(self.params.len(), self.device());
                format!(
                    "rolled back to the model of iteration {} ({keep} Gaussians, {before} before)",
                    start.iteration
                )
            }
            (UnpaidGrowth::Rewind, Some(start)) if start.params.len() == keep => {
                let at = start.iteration;
                let sizing = self.sizing.rewound_to(&start.sizing);
                self.restore_state(start);
                self.sizing = sizing;
                format!(
                    "rewound to iteration {at} ({keep} Gaussians, {before} before): the model, \
                     its optimiser, statistics and the sizing as they were then; the {} steps \
                     since are spent again at the frozen budget",
                    decided_at - at
                )
            }
            (mode, kept) => {
                super::sizing_final::trim_to(self, keep)
                    .context("sizing: removing the growth that did not pay")?;
                let why = match (mode, kept) {
                    (UnpaidGrowth::Trim, _) => String::new(),
                    (_, None) => {
                        " (no model kept at the window's start: the run resumed after it)".into()
                    }
                    (_, Some(start)) => format!(
                        " (the model kept at iteration {} has {} Gaussians, not {keep})",
                        start.iteration,
                        start.params.len()
                    ),
                };
                format!(
                    "trimmed {} of {before} Gaussians, lowest blend weight first{why}",
                    before - self.params.len()
                )
            }
        };
        self.sizing_memory.growth_starts.clear();
        // The next measurement's gain is the restored model's, not the removal's.
        let it = self.iteration;
        self.refresh_check_renders(it);
        if let Some(stop) = self.sizing.growth_stop.as_mut() {
            stop.removal = Some(removal);
        }
        self.sizing.trim_pending = false;
        Ok(())
    }

    /// `sizing.auto_sh`: at the step before a ramp boundary, whether the current band pays
    /// (the SH check views' PSNR with it minus without it ≥ `sizing.sh_min_gain_db`; views the
    /// band did not train on under `sizing.sh_holdout`), read on their static pixels
    /// ([`Trainer::held_out_static_pixels`] of the renders with and without it); if so the next band
    /// may be raised, else the degree waits for the next boundary.
    pub(super) fn check_band(&mut self) -> Result<Option<BandCheck>> {
        let Some(limit) = self.sizing.sh_limit else {
            return Ok(None);
        };
        if self.sparse_sh_ceiling().is_some() {
            return Ok(None);
        }
        let next = self.iteration + 1;
        let interval = self.config.schedule.sh_degree_interval;
        let band = self.sh_degree_at(self.iteration.max(1));
        if !next.is_multiple_of(interval)
            || band == 0
            || band != limit
            || band >= self.config.model.sh_degree
            || (next / interval) as u32 <= band
        {
            return Ok(None);
        }
        let views = self.sh_check_views();
        let with_band = self.views_renders(&views, band);
        let without = self.views_renders(&views, band - 1);
        let pixels = self
            .held_out_static_pixels(&views, &[&with_band, &without])
            .context("sizing: the SH check views' static pixels")?;
        let gain_db = super::sizing::psnr_difference(
            pixels.psnr(self, &with_band),
            pixels.psnr(self, &without),
        );
        let raised = gain_db >= self.config.sizing.sh_min_gain_db;
        if raised {
            self.sizing.sh_limit = Some(band + 1);
        }
        let check = BandCheck {
            iteration: self.iteration,
            band,
            gain_db,
            raised,
        };
        self.sizing.band_checks.push(check.clone());
        Ok(Some(check))
    }

    /// The sizing measurement's scores at iteration `it` on the proxy's views
    /// ([`Self::proxy_views`]): their mean PSNR, and the gain over the renders kept from the
    /// previous measurement scored on the same pixels, with that measurement's iteration
    /// (`None` without one). Keeps this measurement's renders for the next.
    ///
    /// On validation views the pixels are their held-out static pixels for the comparison of
    /// the two renders ([`Self::held_out_static_pixels`]: a distractor on a view no step
    /// trains on is fitted by neither and would dilute the gain), and the scores carry the
    /// smallest view's static share. Without validation views (a capture too sparse to spare
    /// them) the training check views are read over the pixels the fit learns from now.
    pub(super) fn check_view_scores(&mut self, it: usize) -> Result<ProxyScores> {
        let views = self.proxy_views();
        let renders = self.views_renders(&views, self.sh_degree_at(it));
        let previous = match &self.sizing_memory.check_renders {
            Some((from, previous)) if previous.len() == renders.len() => {
                Some((*from, previous.clone()))
            }
            _ => None,
        };
        let scores = if self.validation_views().is_empty() {
            let pixels: Vec<Option<Tensor<2>>> =
                views.iter().map(|&v| self.fitted_pixels(v)).collect();
            let psnr = self.mean_photo_psnr(&views, &renders, &pixels);
            ProxyScores {
                psnr,
                gain: previous.map(|(from, previous)| {
                    (
                        psnr - self.mean_photo_psnr(&views, &previous, &pixels),
                        from,
                    )
                }),
                static_share: None,
            }
        } else {
            let mut references: Vec<&[Tensor<3>]> = vec![&renders];
            if let Some((_, previous)) = &previous {
                references.push(previous);
            }
            let pixels = self
                .held_out_static_pixels(&views, &references)
                .context("sizing: the proxy measurement's static pixels")?;
            let psnr = pixels.count_psnr(self, &renders);
            ProxyScores {
                psnr,
                gain: previous
                    .as_ref()
                    .map(|(from, previous)| (psnr - pixels.count_psnr(self, previous), *from)),
                static_share: Some(pixels.view_shares.iter().copied().fold(1.0, f64::min)),
            }
        };
        self.sizing_memory.check_renders = Some((it, renders));
        Ok(scores)
    }

    /// Renders the proxy's views now and keeps them as the renders the next measurement's
    /// gain is scored against (after a removal, a restore or a branch switch: the next gain
    /// is the model's own, not the change's).
    pub(super) fn refresh_check_renders(&mut self, it: usize) {
        let views = self.proxy_views();
        let renders = self.views_renders(&views, self.sh_degree_at(it));
        self.sizing_memory.check_renders = Some((it, renders));
    }

    /// The sizing proxy's views: the validation views when there are any (they train with
    /// nothing, so a gain read there is one on novel views), else `sizing.check_views` of the
    /// views the steps train on, spread evenly.
    pub(super) fn proxy_views(&self) -> Vec<usize> {
        if !self.validation_views().is_empty() {
            return self.validation_views().to_vec();
        }
        check_views(self.training_views().len(), self.config.sizing.check_views)
            .into_iter()
            .map(|i| self.training_views()[i])
            .collect()
    }

    /// The views the SH-band checks render: the validation views when there are any (they
    /// train with nothing), else training views, which under `sizing.sh_holdout` are left out
    /// of the bands' training, so at most a quarter of the views (at least one) are used.
    pub fn sh_check_views(&self) -> Vec<usize> {
        if !self.validation_views().is_empty() {
            return self.validation_views().to_vec();
        }
        let (n, cfg) = (self.views.len(), &self.config.sizing);
        let count = if cfg.sh_holdout {
            cfg.check_views.min(n / SH_HOLDOUT_SHARE).max(1)
        } else {
            cfg.check_views
        };
        check_views(n, count)
    }

    /// SH degree training view `v` is rendered at in the step of 1-based iteration `it`: the
    /// ramp's ([`Self::sh_degree_at`]), or for an SH check view held out of the bands
    /// ([`Self::sh_held_out`]) at most the confirmed degree. Rendered at the ramp's degree
    /// with the bands merely detached, a held-out view still fitted its DC colour and geometry
    /// around the untested band, which then "paid" on it: on 8 sparse views band 3 kept
    /// 7.2 dB of held-out PSNR after the fit and stayed, and a fixed SH 3 fit tests 0.6 dB
    /// below SH 1 there (docs/sizing.md).
    pub fn training_sh_degree(&self, v: usize, it: usize) -> u32 {
        let ramp = self.sh_degree_at(it);
        if self.sh_held_out(v) {
            ramp.min(self.sizing.confirmed_sh_degree())
        } else {
            ramp
        }
    }

    /// Whether training view `v` gives the SH bands 1.. no gradient and trains at the
    /// confirmed degree only ([`SizingState::confirmed_sh_degree`]): `sizing.auto_sh` and
    /// `sizing.sh_holdout`, and `v` is an SH check view (for the whole fit: the after-fit band
    /// drop checks the bands on these views too). Never with validation views: those are the
    /// SH check views then, and they train with nothing.
    pub fn sh_held_out(&self, v: usize) -> bool {
        let cfg = &self.config.sizing;
        cfg.auto_sh
            && cfg.sh_holdout
            && self.validation_views().is_empty()
            && self.sparse_sh_ceiling().is_none()
            && self.sh_check_views().contains(&v)
    }

    /// Under `sizing.auto_sh` on a capture too sparse for validation views with
    /// `sizing.sparse_sh = "ramp"`: the degree the bands ramp up to unchecked
    /// ([`super::sizing::sparse_sh_ceiling`]). `None` where the bands are checked.
    pub fn sparse_sh_ceiling(&self) -> Option<u32> {
        super::sizing::sparse_sh_ceiling(
            &self.config.sizing,
            self.views.len(),
            self.config.model.sh_degree,
        )
    }

    /// Renders `[H,W,3]` of views `views` by the model now at SH degree `degree`.
    pub(super) fn views_renders(&self, views: &[usize], degree: u32) -> Vec<Tensor<3>> {
        views
            .iter()
            .map(|&v| self.render_at(&self.views[v].camera, degree))
            .collect()
    }

    /// Mean of [`Self::photo_psnr`] over training views `views`, with `renders[i]` (`[H,W,3]`)
    /// and `pixels[i]` (`[H,W]`, `None`: every pixel) those of `views[i]`, dB. The one average
    /// behind the sizing proxy, its one-mask gains and the SH-band checks.
    pub fn mean_photo_psnr(
        &self,
        views: &[usize],
        renders: &[Tensor<3>],
        pixels: &[Option<Tensor<2>>],
    ) -> f64 {
        let total: f64 = views
            .iter()
            .zip(renders)
            .zip(pixels)
            .map(|((&v, r), p)| self.photo_psnr(v, r.clone(), p.as_ref()))
            .sum();
        total / views.len().max(1) as f64
    }
}
