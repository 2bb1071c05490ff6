//! The fit's training loop: steps with in-run evaluations, the progress bar and log lines,
//! the history (loss curve and evaluations, with the steps a sizing rewind undid set aside),
//! periodic and final checkpoints, Ctrl-C and `stop_after`.

use super::FitOptions;
use super::report::{EvalPoint, History, HistoryPoint};
use super::resume::{DATA_IDENTITY_KEY, PEAK_MEMORY_KEY};
use crate::train::eval::{evaluate, mean};
use crate::train::trainer::StepError;
use crate::train::{StepResult, TrainView, Trainer, checkpoint};
use anyhow::{Result, bail};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::time::Instant;

/// Iterations between progress lines when stderr is not a terminal.
pub(super) const LOG_EVERY: usize = 50;

/// Writes the run's checkpoint with what a resume needs besides the trainer.
pub(super) struct RunCheckpoint {
    /// `OUT/checkpoint.safetensors`.
    pub(super) path: PathBuf,
    /// Peak resident memory of the earlier sessions, bytes.
    pub(super) peak_before: u64,
    /// How the initial Gaussians were made (for the report of a resumed run).
    pub(super) init_kind: String,
    /// [`super::resume::data_identity`] of the data.
    pub(super) identity: String,
}

impl RunCheckpoint {
    /// Writes `trainer` with `history` and `elapsed_s` training seconds so far.
    pub(super) fn save(&self, trainer: &Trainer, history: &History, elapsed_s: f64) -> Result<()> {
        let mut extra = BTreeMap::new();
        extra.insert("history".to_string(), serde_json::to_string(history)?);
        extra.insert("elapsed_s".to_string(), elapsed_s.to_string());
        extra.insert(
            PEAK_MEMORY_KEY.to_string(),
            self.peak_before
                .max(super::report::peak_memory_bytes())
                .to_string(),
        );
        extra.insert("init_kind".to_string(), self.init_kind.clone());
        extra.insert(DATA_IDENTITY_KEY.to_string(), self.identity.clone());
        checkpoint::save(&self.path, trainer, &extra)
    }
}

/// How the loop ended.
pub(super) enum LoopEnd {
    /// The schedule finished (checkpoint written); training seconds of all sessions.
    Finished {
        /// Training seconds, earlier sessions included.
        wall_time_s: f64,
    },
    /// Stopped by Ctrl-C or `stop_after` (checkpoint written) after this iteration.
    Interrupted {
        /// Iterations done.
        iteration: usize,
    },
}

/// The loop's running state.
struct LoopState {
    /// Curve points and evaluations.
    history: History,
    /// Curve points of the last branch a rewind undid (see `StepResult::restored_branch`).
    parked: (Vec<HistoryPoint>, Vec<EvalPoint>),
    /// Steps taken in this session.
    steps_this_run: usize,
    /// When this session's training started.
    start: Instant,
    /// Training seconds of the earlier sessions.
    elapsed_before: f64,
}

impl LoopState {
    /// Training seconds so far, earlier sessions included.
    fn elapsed(&self) -> f64 {
        self.elapsed_before + self.start.elapsed().as_secs_f64()
    }
}

/// Trains `trainer` to the end of its schedule (or a stop), evaluating `test` every
/// `schedule.eval_every` steps, extending `history`, writing checkpoints through `saver`.
pub(super) fn train(
    trainer: &mut Trainer,
    history: &mut History,
    elapsed_before: f64,
    test: &[TrainView],
    saver: &RunCheckpoint,
    options: &FitOptions,
) -> Result<LoopEnd> {
    let bar = progress_bar(trainer, options.progress);
    let mut state = LoopState {
        history: std::mem::take(history),
        parked: Default::default(),
        steps_this_run: 0,
        start: Instant::now(),
        elapsed_before,
    };
    let log_is_terminal = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let result = loop {
        if trainer.finished() {
            bar.finish_and_clear();
            break Ok(LoopEnd::Finished {
                wall_time_s: state.elapsed(),
            });
        }
        let (step, evaluation) = match step_with_evaluation(trainer, test) {
            Ok(done) => done,
            Err(e) => break Err(failed_step(trainer, &state, saver, e)),
        };
        if let Some(event) = &step.event {
            bar.suspend(|| eprintln!("{}", event_log(trainer, &step, event)));
        }
        if let Err(e) = record(&mut state, trainer, &step, evaluation, saver) {
            break Err(e);
        }
        let message = progress_message(&state, &step);
        // Without a terminal (logs, CI) the bar is hidden: print a line now and then instead.
        if options.progress && !log_is_terminal && step.iteration.is_multiple_of(LOG_EVERY) {
            eprintln!("[{}/{}] {message}", step.iteration, trainer.end());
        }
        for line in super::sizing_log::sizing_log(trainer, &step) {
            bar.suspend(|| eprintln!("{line}"));
        }
        bar.set_length(trainer.end() as u64);
        bar.set_message(message);
        bar.set_position(trainer.iteration as u64);
        let stop_requested = options.stop.load(Ordering::SeqCst);
        let stop_here = options.stop_after.is_some_and(|n| step.iteration >= n);
        let every = trainer.config.schedule.checkpoint_every;
        let periodic = every > 0 && step.iteration.is_multiple_of(every);
        if (stop_requested || stop_here || periodic)
            && let Err(e) = saver.save(trainer, &state.history, state.elapsed())
        {
            break Err(e);
        }
        if stop_requested || stop_here {
            bar.abandon_with_message(format!(
                "stopped at iteration {}; continue with --resume",
                step.iteration
            ));
            break Ok(LoopEnd::Interrupted {
                iteration: step.iteration,
            });
        }
    };
    *history = state.history;
    if let Ok(LoopEnd::Finished { wall_time_s }) = result {
        if let Some(profile) = trainer.profile.summary() {
            eprint!("{profile}");
        }
        saver.save(trainer, history, wall_time_s)?;
    }
    result
}

/// The loop's progress bar (hidden without `progress`), at the trainer's iteration.
fn progress_bar(trainer: &Trainer, progress: bool) -> indicatif::ProgressBar {
    let bar = super::progress_bar(trainer.end() as u64, progress, "");
    bar.set_position(trainer.iteration as u64);
    bar
}

/// One step, with the in-run evaluation of `test` inside it when due: before this iteration's
/// density control (an evaluation right after an opacity reset would plot the reset, not the
/// model).
fn step_with_evaluation(
    trainer: &mut Trainer,
    test: &[TrainView],
) -> Result<(StepResult, Option<EvalPoint>), StepError> {
    let every = trainer.config.schedule.eval_every;
    let mut evaluation = None;
    let step = trainer.step_then(|t| {
        if every > 0 && t.iteration.is_multiple_of(every) && !test.is_empty() {
            let views = evaluate(t, test, None, |_, _| {});
            evaluation = Some(EvalPoint {
                iteration: t.iteration,
                test_psnr: mean(&views).psnr,
            });
        }
    })?;
    Ok((step, evaluation))
}

/// The fit's error for a failed step: the trainer, back at the state before the step, is
/// checkpointed so `--resume` runs the step again once the cause is fixed (the last periodic
/// checkpoint stays when the step could not go back).
fn failed_step(
    trainer: &Trainer,
    state: &LoopState,
    saver: &RunCheckpoint,
    error: StepError,
) -> anyhow::Error {
    let path = saver.path.display();
    if !error.restored {
        return anyhow::anyhow!(
            "{error}; the last periodic checkpoint ({path}) is where --resume continues"
        );
    }
    match saver.save(trainer, &state.history, state.elapsed()) {
        Ok(()) => anyhow::anyhow!(
            "{error}; checkpoint of iteration {} (the state before the step) written to {path}: \
             fix the cause and continue with --resume",
            trainer.iteration
        ),
        Err(e) => anyhow::anyhow!("{error}; writing the checkpoint {path} failed too: {e:#}"),
    }
}

/// The log line of a harmonisation event.
fn event_log(
    trainer: &Trainer,
    step: &StepResult,
    event: &crate::train::trainer::EventOutcome,
) -> String {
    let s = &event.summary;
    let tuning = s.tuning.as_ref().map_or(String::new(), |t| {
        format!(
            "; fine-tuned {} steps on {} groups first ({:.1} s, loss {:.5} → {:.5})",
            t.steps, t.groups, t.seconds, t.first_loss, t.last_loss
        )
    });
    let candidates = s.candidates.as_ref().map_or(String::new(), |c| {
        format!("\nharmonize.score_dir: fill candidates {}", c.summary())
    });
    format!(
        "harmonised {} of {} training views at iteration {} ({:.1} s; not harmonised: {} without masked pixels, {} without relevant Gaussians, {} with too few supports, {} with a supervised share of masked pixels below harmonize.min_fill_share; {} floater Gaussians left out of the event's renders{tuning}){candidates}",
        event.harmonized,
        trainer.views.len(),
        step.iteration,
        event.seconds,
        s.unmasked,
        s.no_relevant_gaussians,
        s.too_few_supports,
        s.low_fill,
        s.floaters
    )
}

/// Adds `step` and its evaluation to the history: a rewind's undone steps are set aside, a
/// restored branch's put back. A loss that is not finite writes a checkpoint and stops.
fn record(
    state: &mut LoopState,
    trainer: &Trainer,
    step: &StepResult,
    evaluation: Option<EvalPoint>,
    saver: &RunCheckpoint,
) -> Result<()> {
    let t = state.elapsed();
    let history = &mut state.history;
    history.steps.push(HistoryPoint {
        iteration: step.iteration,
        loss: step.loss,
        train_psnr: step.psnr,
        num_gaussians: step.num_gaussians,
        elapsed_s: t,
    });
    if !step.loss.is_finite() {
        saver.save(trainer, history, t)?;
        bail!(
            "the loss became {} at iteration {} (checkpoint written to {})",
            step.loss,
            step.iteration,
            saver.path.display()
        );
    }
    history.evals.extend(evaluation);
    if let Some(at) = step.rewound_to {
        // The undone steps leave the curves (the sizing keeps their measurements, and the
        // wall time their cost): the iterations after `at` are trained again. They are set
        // aside: a shrink trial may put their branch back.
        state.parked = (
            history.steps.extract_if(.., |p| p.iteration > at).collect(),
            history.evals.extract_if(.., |e| e.iteration > at).collect(),
        );
    }
    if let Some(at) = step.restored_branch {
        // A shrink trial put back the branch that trained first: its steps are the curve's
        // again, the other branch's leave it.
        history.steps.retain(|p| p.iteration <= at);
        history.evals.retain(|e| e.iteration <= at);
        let (steps, evals) = std::mem::take(&mut state.parked);
        history.steps.extend(steps);
        history.evals.extend(evals);
    }
    state.steps_this_run += 1;
    Ok(())
}

/// The progress bar's message after `step`.
fn progress_message(state: &LoopState, step: &StepResult) -> String {
    let mask_info = step.mask_loss.map_or(String::new(), |l| {
        format!(
            " | mask loss {l:.3}, {:.1} % static",
            100.0 * step.static_fraction
        )
    });
    format!(
        "loss {:.4} | psnr {:.2} dB | {} Gaussians | {:.0} blends/px | {:.2} s/it{mask_info}{}",
        step.loss,
        step.psnr,
        step.num_gaussians,
        step.blends_per_pixel,
        state.start.elapsed().as_secs_f64() / state.steps_this_run.max(1) as f64,
        state
            .history
            .evals
            .last()
            .map_or(String::new(), |e| format!(" | test {:.2} dB", e.test_psnr))
    )
}
