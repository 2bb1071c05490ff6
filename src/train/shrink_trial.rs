//! Paired shrink trials (`sizing.shrink_trials`, docs/sizing.md): once densification is over, a
//! model that holds growth that paid, or that no window scored, is checked again against a copy
//! shrunk by one growth step.
//!
//! Growth is scored while the model grows, and there a larger model is ahead partly because it
//! fits faster: on fox the growth 300–400 scored +0.020 dB per 1 000 at step 500, and a fixed
//! model of 30 000 tested level with the 99 700 at step 2 000. A trial answers the question on
//! the end point instead, with no trend to model: from one state at a measurement `R`,
//!
//! 1. the shrunk model (lowest accumulated blend weight removed first) trains `R → R + L`;
//! 2. its state and check-view renders are kept, the whole state of `R` comes back (the step
//!    count too: the caller drops the shrunk branch's steps, [`super::StepResult::rewound_to`])
//!    and the whole model trains `R → R + L` on the same views (every random choice is a
//!    function of (seed, iteration));
//! 3. both branches are scored on the same views over the same pixels — the validation views
//!    when the capture has them (no step trained on them, so a larger model's fit of the
//!    training views is not credited to it), else the proxy's check views — and the shrunk
//!    branch is put back ([`super::StepResult::restored_branch`]) when the Gaussians it lacks paid less
//!    than `sizing.min_gain_db_per_1k` per 1 000; then the next trial may start from it, at
//!    the same measurement.
//!
//! The losing branch's `L` steps are the cost ([`super::sizing::SizingState::rewound_steps`]).
//! The branches live in memory: a run resumed during a trial goes on with the model its
//! checkpoint holds and records the trial as abandoned.

use super::sizing::{Measurement, ShrinkTrial, TrialOutcome};
use super::sizing_step::KeptState;
use super::trainer::Trainer;
use anyhow::{Context, Result};
use burn::tensor::Tensor;

/// The branch of a running trial that is not training now.
pub(super) enum TrialBranch {
    /// The shrunk model trains; this is the whole state at the trial's start.
    WholeAtStart(KeptState),
    /// The whole model trains again; this is the shrunk branch at the comparison.
    ShrunkAtEnd(ShrunkEnd),
}

/// The shrunk branch at the comparison.
pub(super) struct ShrunkEnd {
    /// Its whole state.
    state: KeptState,
    /// Its renders `[H,W,3]` of the views the trial is scored on ([`Trainer::proxy_views`]).
    scored: Vec<Tensor<3>>,
    /// Its proxy renders and their iteration (the sizing memory's `check_renders`).
    check_renders: Option<(usize, Vec<Tensor<3>>)>,
}

impl Trainer {
    /// Advances the shrink trial at measurement `m` (already recorded): starts one when it is
    /// due, switches branches at the end of the shrunk one, decides at the end of the whole one.
    /// Returns the trial's start when the shrunk branch was put back.
    pub(super) fn shrink_trial_step(&mut self, m: &Measurement) -> Result<Option<usize>> {
        match self.sizing_memory.trial.take() {
            None => {
                self.start_shrink_trial(m)?;
                Ok(None)
            }
            Some(TrialBranch::WholeAtStart(whole)) => {
                let Some(end) = self.trial_end() else {
                    return Ok(None);
                };
                if m.iteration < end {
                    self.sizing_memory.trial = Some(TrialBranch::WholeAtStart(whole));
                    return Ok(None);
                }
                let shrunk = ShrunkEnd {
                    scored: self.trial_renders(),
                    check_renders: self.sizing_memory.check_renders.clone(),
                    state: self.keep_state(),
                };
                let start = whole.iteration;
                self.restore_state(whole);
                // The whole branch's next gain is scored against its own renders at the start.
                self.refresh_check_renders(start);
                self.sizing_memory.trial = Some(TrialBranch::ShrunkAtEnd(shrunk));
                Ok(None)
            }
            Some(TrialBranch::ShrunkAtEnd(shrunk)) => {
                let Some(end) = self.trial_end() else {
                    return Ok(None);
                };
                if m.iteration < end {
                    self.sizing_memory.trial = Some(TrialBranch::ShrunkAtEnd(shrunk));
                    return Ok(None);
                }
                self.decide_shrink_trial(shrunk)
            }
        }
    }

    /// Renders `[H,W,3]` of the proxy's views ([`Trainer::proxy_views`]: the validation views
    /// when there are any), which a trial is scored on, by the model now at its SH degree:
    /// this iteration's measurement has just made them ([`Trainer::check_view_scores`], same
    /// degree), and those are reused.
    fn trial_renders(&self) -> Vec<Tensor<3>> {
        if let Some((it, renders)) = &self.sizing_memory.check_renders
            && *it == self.iteration
        {
            return renders.clone();
        }
        self.views_renders(
            &self.proxy_views(),
            self.sh_degree_at(self.iteration.max(1)),
        )
    }

    /// Last iteration of the running trial's branches (`None`: no running trial).
    fn trial_end(&self) -> Option<usize> {
        self.sizing
            .shrink_trials
            .last()
            .filter(|t| t.outcome == TrialOutcome::Running)
            .map(|t| t.iteration + t.steps)
    }

    /// Starts a trial at `m` when one is due; marks a running trial without branches (the run
    /// resumed during it) abandoned.
    fn start_shrink_trial(&mut self, m: &Measurement) -> Result<()> {
        if let Some(t) = self
            .sizing
            .shrink_trials
            .last_mut()
            .filter(|t| t.outcome == TrialOutcome::Running)
        {
            t.outcome = TrialOutcome::Abandoned;
            t.abandoned_at = Some(m.iteration);
            return Ok(());
        }
        let config = self.config.sizing.clone();
        let run = self.run_facts();
        let Some(target) = self.sizing.shrink_trial_due(&config, &run, m, self.end()) else {
            return Ok(());
        };
        self.sizing.shrink_trials.push(ShrinkTrial {
            iteration: m.iteration,
            steps: config.shrink_steps,
            gaussians: self.params.len(),
            shrunk_to: target,
            full_psnr: None,
            shrunk_psnr: None,
            gain_db_per_1k: None,
            validation: !self.validation_views().is_empty(),
            outcome: TrialOutcome::Running,
            undone_measurements: Vec::new(),
            abandoned_at: None,
        });
        let whole = self.keep_state();
        super::sizing_final::trim_to(self, target)
            .context("sizing: shrinking the model for a shrink trial")?;
        self.sizing.budget = Some(target);
        // The shrunk branch's next gain is scored against the shrunk model, not the removal.
        self.refresh_check_renders(m.iteration);
        self.sizing_memory.trial = Some(TrialBranch::WholeAtStart(whole));
        Ok(())
    }

    /// Compares the whole branch (live) with the shrunk one on the same views and pixels and
    /// goes on with the winner. Returns the trial's start when the shrunk branch was put back.
    fn decide_shrink_trial(&mut self, shrunk: ShrunkEnd) -> Result<Option<usize>> {
        // Both branches on the static pixels of the views: a distractor on a validation view
        // is fitted by neither, and its error would dilute the difference
        // (src/train/held_out.rs).
        let views = self.proxy_views();
        let full_renders = self.trial_renders();
        let pixels = self
            .held_out_static_pixels(&views, &[&full_renders, &shrunk.scored])
            .context("sizing: the shrink trial's static pixels")?;
        let full_psnr = pixels.count_psnr(self, &full_renders);
        let shrunk_psnr = pixels.count_psnr(self, &shrunk.scored);
        let config = self.config.sizing.clone();
        // Too few static pixels to tell what the removed Gaussians paid: keep the whole model
        // (the trial is still recorded with its readings).
        let shrink = self.sizing.decide_shrink_trial(
            &config,
            full_psnr,
            shrunk_psnr,
            pixels.enough(config.min_static_share),
        );
        let Some(mut record) = self.sizing.shrink_trials.last().cloned() else {
            return Ok(None);
        };
        let start = record.iteration;
        let after_start = |ms: &[Measurement]| -> Vec<Measurement> {
            ms.iter().filter(|m| m.iteration > start).cloned().collect()
        };
        if shrink {
            record.undone_measurements = after_start(&self.sizing.measurements);
            self.restore_state(shrunk.state);
            if let Some(last) = self.sizing.shrink_trials.last_mut() {
                *last = record;
            }
            self.sizing_memory.check_renders = shrunk.check_renders;
            // The shrunk model's own measurement here may start the next trial.
            if let Some(m) = self.sizing.measurements.last().cloned() {
                self.start_shrink_trial(&m)?;
            }
            Ok(Some(start))
        } else {
            let undone = after_start(&shrunk.state.sizing.measurements);
            if let Some(last) = self.sizing.shrink_trials.last_mut() {
                last.undone_measurements = undone;
            }
            Ok(None)
        }
    }
}
