//! A whole fit as one call: prepare data, train with checkpoints (resumable, Ctrl-C safe),
//! evaluate the test views and write the run folder:
//!
//! ```text
//! OUT/config.toml            effective configuration
//! OUT/checkpoint.safetensors latest checkpoint (atomic)
//! OUT/scene.ply              standard 3DGS PLY
//! OUT/renders/NAME.png       test renders;  OUT/compare/NAME.png  render | ground truth
//! OUT/metrics.json           {"mean": {psnr, ssim, lpips}, "views": [...], "wall_time_s", ...}
//! OUT/curve.svg              training curve;  OUT/report.md  everything together
//! OUT/viewer.html            the scene in the browser;  OUT/report.html  the report + viewer
//! ```

pub mod bootstrap;
pub mod data;
pub mod default_method;
pub mod report;

use crate::lpips::{Lpips, LpipsNet};
use crate::train::eval::{evaluate, evaluate_timed, mean};
use crate::train::{TrainConfig, Trainer, checkpoint};
use anyhow::{Context, Result, bail};
use data::{DataRequest, prepare};
use report::{EvalPoint, History, HistoryPoint, RunMetrics};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

/// Name of the checkpoint file in a run folder.
pub const CHECKPOINT_FILE: &str = "checkpoint.safetensors";

/// Iterations between progress lines when stderr is not a terminal.
const LOG_EVERY: usize = 50;

/// What to fit and where to write it.
pub struct FitOptions {
    /// Scene folder; `None` fits the built-in synthetic scene.
    pub data: Option<PathBuf>,
    /// Configuration.
    pub config: TrainConfig,
    /// Name shown in the report (the preset's file name).
    pub config_name: String,
    /// Run folder.
    pub out: PathBuf,
    /// Continue from `out/checkpoint.safetensors`.
    pub resume: bool,
    /// Train/test split rule.
    pub split: crate::scene::SplitRule,
    /// Image cache folder (`None`: no cache).
    pub cache_dir: Option<PathBuf>,
    /// Show progress bars.
    pub progress: bool,
    /// Set to stop after the current step with a checkpoint (Ctrl-C).
    pub stop: Arc<AtomicBool>,
    /// Stop (with a checkpoint) after this many iterations in total, before the schedule ends
    /// (for tests of resuming; `None` runs the schedule).
    pub stop_after: Option<usize>,
}

/// How a fit ended.
#[derive(Debug)]
pub enum FitOutcome {
    /// The schedule finished; metrics were written.
    Finished(Box<RunMetrics>),
    /// Stopped early (Ctrl-C or `stop_after`); `--resume` continues from this iteration.
    Interrupted {
        /// Iterations done.
        iteration: usize,
    },
}

/// Fits a scene (see the module docs for what is written).
pub fn fit(options: &FitOptions, device: &burn::tensor::Device) -> Result<FitOutcome> {
    let config = &options.config;
    let out = &options.out;
    let checkpoint_path = out.join(CHECKPOINT_FILE);
    if options.resume && !checkpoint_path.is_file() {
        bail!("--resume: {} does not exist", checkpoint_path.display());
    }
    if !options.resume && checkpoint_path.is_file() {
        bail!(
            "{} already holds a run ({}); pass --resume to continue it or choose another --out",
            out.display(),
            checkpoint_path.display()
        );
    }
    let mut history = History::default();
    let mut elapsed_before = 0.0;
    let mut peak_before: u64 = 0;
    let mut saved_config = None;
    if options.resume {
        let meta = checkpoint::read_metadata(&checkpoint_path)?;
        let saved = meta.get("config").context("checkpoint has no config")?;
        saved_config = Some(TrainConfig::from_toml(
            saved,
            &checkpoint_path.display().to_string(),
        )?);
        if let Some(h) = meta.get("history") {
            history = serde_json::from_str(h).context("checkpoint history is not valid JSON")?;
        }
        elapsed_before = meta
            .get("elapsed_s")
            .and_then(|v| v.parse().ok())
            .unwrap_or(0.0);
        peak_before = meta
            .get(PEAK_MEMORY_KEY)
            .and_then(|v| v.parse().ok())
            .unwrap_or(0);
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    crate::image_io::write_atomic(&out.join("config.toml"), config.to_toml().as_bytes())?;

    let request = DataRequest {
        folder: options.data.as_deref(),
        split: options.split.clone(),
        resolution: config.resolution(),
        cache_dir: options.cache_dir.as_deref(),
        sh_degree: config.model.sh_degree,
        random_count: config.model.random_init_count,
        random_scale: config.model.random_init_scale,
        seed: config.schedule.seed,
        progress: options.progress,
    };
    let mut prepared = prepare(&request, device)?;
    let identity = data_identity(&prepared);
    let bootstraps = bootstrap::runs_first(config, prepared.random_init);
    // The configuration the trainer runs: the bootstrap's steps come out of the masked fit's.
    let fit_config = if bootstraps {
        bootstrap::masked_fit_config(config)
    } else {
        config.clone()
    };
    if let Some(saved) = &saved_config
        && *saved != fit_config
    {
        bail!(
            "{}: the run was started with a different configuration; resume with the same --config (its copy is {})",
            checkpoint_path.display(),
            out.join("config.toml").display()
        );
    }
    if options.resume {
        let meta = checkpoint::read_metadata(&checkpoint_path)?;
        match meta.get(DATA_IDENTITY_KEY) {
            Some(saved) if !identities_agree(saved, &identity) => bail!(
                "{}: the run was fitted to other data than {} ({}): resume it with the data it \
                 was started with, or start a new run in another --out",
                checkpoint_path.display(),
                prepared.source,
                identity_difference(saved, &identity)
            ),
            Some(_) => {}
            None => bail!(
                "{}: the checkpoint does not record which data it was fitted to (written by an \
                 older version); start a new run",
                checkpoint_path.display()
            ),
        }
        // The checkpoint holds the Gaussians; only the report's description is needed.
        if let Some(kind) = checkpoint::read_metadata(&checkpoint_path)?.get("init_kind") {
            prepared.init_kind = kind.clone();
        }
    } else if bootstraps {
        let started = Instant::now();
        if let Some(b) = bootstrap::bootstrap_points(
            config,
            &prepared,
            config.model.point_bootstrap_iterations,
            options.progress,
            device,
        )? {
            prepared.init = b.init;
            prepared.init_kind = b.description;
        }
        // The bootstrap is part of this fit's cost.
        elapsed_before += started.elapsed().as_secs_f64();
    }
    let config = &fit_config;
    let mut trainer = Trainer::new(
        config.clone(),
        &prepared.init,
        prepared.train.clone(),
        prepared.extent,
        device,
    )?;
    if options.resume {
        checkpoint::load(&checkpoint_path, &mut trainer)?;
    }
    if let Some(degree) = trainer.sparse_sh_ceiling() {
        eprintln!(
            "sizing: {} training views are too few to leave validation views out \
             (sizing.validation_min_views = {}): the SH bands follow the ramp up to degree \
             {degree} unchecked (sizing.sparse_sh, sparse_sh_degree)",
            trainer.views.len(),
            options.config.sizing.validation_min_views
        );
    }
    if !trainer.validation_views().is_empty() {
        let names: Vec<&str> = trainer
            .validation_views()
            .iter()
            .map(|&v| trainer.views[v].name.as_str())
            .collect();
        eprintln!(
            "sizing: {} of {} views left out of all training, read for the SH decisions \
             (sizing.validation_views): {}",
            names.len(),
            trainer.views.len(),
            names.join(", ")
        );
    }
    let start = Instant::now();
    let elapsed = |start: &Instant| elapsed_before + start.elapsed().as_secs_f64();
    let save = |trainer: &Trainer, history: &History, elapsed_s: f64| -> Result<()> {
        let mut extra = BTreeMap::new();
        extra.insert("history".to_string(), serde_json::to_string(history)?);
        extra.insert("elapsed_s".to_string(), elapsed_s.to_string());
        extra.insert(
            PEAK_MEMORY_KEY.to_string(),
            peak_before.max(report::peak_memory_bytes()).to_string(),
        );
        extra.insert("init_kind".to_string(), prepared.init_kind.clone());
        extra.insert(DATA_IDENTITY_KEY.to_string(), identity.clone());
        checkpoint::save(&checkpoint_path, trainer, &extra)
    };

    let bar = if options.progress {
        indicatif::ProgressBar::new(trainer.end() as u64)
    } else {
        indicatif::ProgressBar::hidden()
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:30} {pos}/{len} {msg} [{elapsed_precise} < {eta_precise}]",
        )
        .expect("valid template"),
    );
    bar.set_position(trainer.iteration as u64);
    let mut steps_this_run = 0usize;
    // Curve points of the last branch a rewind undid (see `StepResult::restored_branch`).
    let mut parked: (Vec<HistoryPoint>, Vec<EvalPoint>) = Default::default();
    let log_is_terminal = std::io::IsTerminal::is_terminal(&std::io::stderr());
    while !trainer.finished() {
        // In-run evaluation inside the step, before this iteration's density control (an
        // evaluation right after an opacity reset would plot the reset, not the model).
        let every = config.schedule.eval_every;
        let mut evaluation = None;
        let step = trainer.step_then(|t| {
            if every > 0 && t.iteration.is_multiple_of(every) && !prepared.test.is_empty() {
                let views = evaluate(t, &prepared.test, None, |_, _| {});
                evaluation = Some(EvalPoint {
                    iteration: t.iteration,
                    test_psnr: mean(&views).psnr,
                });
            }
        });
        match &step.event {
            Some(Err(e)) => bail!("{e}"),
            Some(Ok(event)) => {
                let s = &event.summary;
                bar.suspend(|| {
                    eprintln!(
                        "harmonised {} of {} training views at iteration {} ({:.1} s; not harmonised: {} without masked pixels, {} without relevant Gaussians, {} with too few supports, {} with a supervised share of masked pixels below harmonize.min_fill_share; {} floater Gaussians left out of the event's renders)",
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
                });
            }
            None => {}
        }
        let t = elapsed(&start);
        history.steps.push(HistoryPoint {
            iteration: step.iteration,
            loss: step.loss,
            train_psnr: step.psnr,
            num_gaussians: step.num_gaussians,
            elapsed_s: t,
        });
        if !step.loss.is_finite() {
            save(&trainer, &history, t)?;
            bail!(
                "the loss became {} at iteration {} (checkpoint written to {})",
                step.loss,
                step.iteration,
                checkpoint_path.display()
            );
        }
        history.evals.extend(evaluation);
        if let Some(at) = step.rewound_to {
            // The undone steps leave the curves (the sizing keeps their measurements, and the
            // wall time their cost): the iterations after `at` are trained again. They are set
            // aside: a shrink trial may put their branch back.
            parked = (
                history.steps.extract_if(.., |p| p.iteration > at).collect(),
                history.evals.extract_if(.., |e| e.iteration > at).collect(),
            );
        }
        if let Some(at) = step.restored_branch {
            // A shrink trial put back the branch that trained first: its steps are the curve's
            // again, the other branch's leave it.
            history.steps.retain(|p| p.iteration <= at);
            history.evals.retain(|e| e.iteration <= at);
            let (steps, evals) = std::mem::take(&mut parked);
            history.steps.extend(steps);
            history.evals.extend(evals);
        }
        steps_this_run += 1;
        let mask_info = step.mask_loss.map_or(String::new(), |l| {
            format!(
                " | mask loss {l:.3}, {:.1} % static",
                100.0 * step.static_fraction
            )
        });
        let message = format!(
            "loss {:.4} | psnr {:.2} dB | {} Gaussians | {:.0} blends/px | {:.2} s/it{mask_info}{}",
            step.loss,
            step.psnr,
            step.num_gaussians,
            step.blends_per_pixel,
            start.elapsed().as_secs_f64() / steps_this_run as f64,
            history
                .evals
                .last()
                .map_or(String::new(), |e| format!(" | test {:.2} dB", e.test_psnr))
        );
        // Without a terminal (logs, CI) the bar is hidden: print a line now and then instead.
        if options.progress && !log_is_terminal && step.iteration.is_multiple_of(LOG_EVERY) {
            eprintln!("[{}/{}] {message}", step.iteration, trainer.end());
        }
        for line in sizing_log(&trainer, &step) {
            bar.suspend(|| eprintln!("{line}"));
        }
        bar.set_length(trainer.end() as u64);
        bar.set_message(message);
        bar.set_position(trainer.iteration as u64);
        let stop_requested = options.stop.load(Ordering::SeqCst);
        let stop_here = options.stop_after.is_some_and(|n| step.iteration >= n);
        let periodic = config.schedule.checkpoint_every > 0
            && step
                .iteration
                .is_multiple_of(config.schedule.checkpoint_every);
        if stop_requested || stop_here || periodic {
            save(&trainer, &history, elapsed(&start))?;
        }
        if stop_requested || stop_here {
            bar.abandon_with_message(format!(
                "stopped at iteration {}; continue with --resume",
                step.iteration
            ));
            return Ok(FitOutcome::Interrupted {
                iteration: step.iteration,
            });
        }
    }
    bar.finish_and_clear();
    if let Some(profile) = trainer.profile.summary() {
        eprint!("{profile}");
    }
    let wall_time_s = elapsed(&start);
    save(&trainer, &history, wall_time_s)?;
    let sized = Instant::now();
    let sizing = crate::train::sizing_final::finalize(&mut trainer, &prepared.test)?;
    if sizing.gaussians.pruned > 0 || !sizing.sh.drops.is_empty() {
        eprintln!(
            "sizing: pruned {} of {} Gaussians (worst training render {} dB vs unpruned, bound {}; training PSNR {} dB lost, bound {}); SH degree {} → {} ({:.1} s: prune {:.1} s, bands {:.1} s, test audit {:.1} s)",
            sizing.gaussians.pruned,
            sizing.gaussians.trained,
            sizing
                .gaussians
                .prune_worst_psnr
                .map_or("-".into(), |p| format!("{p:.1}")),
            sizing.gaussians.prune_min_psnr,
            sizing
                .gaussians
                .prune_loss_db
                .map_or("-".into(), |l| format!("{l:.3}")),
            sizing.gaussians.max_loss_db,
            sizing.sh.trained,
            sizing.sh.written,
            sized.elapsed().as_secs_f64(),
            sizing.seconds.prune,
            sizing.seconds.bands,
            sizing.seconds.audit
        );
    }
    if let Some(a) = &sizing.test_audit {
        eprintln!(
            "sizing audit (test views, reported only): {:.2} dB as trained, {:.2} after the prune; by degree {}",
            a.trained_psnr,
            a.pruned_psnr,
            a.by_degree_text()
        );
    }
    finish(
        options,
        &trainer,
        &prepared,
        &history,
        RunTotals {
            wall_time_s,
            peak_before_bytes: peak_before,
        },
        sizing,
        device,
    )
    .map(|m| FitOutcome::Finished(Box::new(m)))
}

/// Log lines of the sizing decisions `step` took (growth frozen, schedule end decided, SH
/// band checked).
fn sizing_log(trainer: &Trainer, step: &crate::train::StepResult) -> Vec<String> {
    let mut lines = Vec::new();
    let s = &trainer.sizing;
    if let Some(m) = &step.measurement {
        // After a rewind the steps up to the decision run again: their measurements do not
        // decide again, and the log does not repeat the decision.
        let replayed = step.rewound_to.is_none()
            && s.growth_stop
                .as_ref()
                .is_some_and(|g| g.rewound_steps > 0 && m.iteration <= g.iteration);
        let score = s
            .growth_gains
            .last()
            .filter(|(at, _)| *at == m.iteration && !replayed)
            .map_or(String::new(), |(_, g)| {
                format!(", growth scored {g:+.4} dB per 1 000 added")
            });
        lines.push(format!(
            "sizing: check views {:.2} dB at iteration {} with {} Gaussians{}{score}",
            m.psnr,
            m.iteration,
            m.gaussians,
            if m.recovering {
                " (recovering from a reset: not scored)"
            } else {
                ""
            }
        ));
        if s.unscorable_holds.last() == Some(&m.iteration) && !replayed {
            let w = trainer.config.sizing.window;
            lines.push(format!(
                "sizing: growth waits: no hold window beside {}–{} resets as it would, so its \
                 growth could not be scored; the count holds",
                m.iteration,
                m.iteration + w
            ));
        }
        if let Some(g) = s
            .growth_stop
            .as_ref()
            .filter(|g| g.iteration == m.iteration && !replayed)
        {
            lines.push(format!(
                "sizing: growth stops at {} Gaussians (iteration {}: {:.4} dB per 1 000 added, threshold {}); {}",
                g.gaussians,
                g.iteration,
                g.gain_db_per_1k,
                trainer.config.sizing.min_gain_db_per_1k,
                g.removal.clone().unwrap_or_else(|| "nothing to remove".into())
            ));
        }
        // A decision that shrinks starts the next trial at the same measurement: the last two
        // trials may both have news.
        let recent = s.shrink_trials.len().saturating_sub(2);
        for t in &s.shrink_trials[recent..] {
            lines.extend(shrink_trial_log(trainer, step, m, t));
        }
        if let Some(stop) = s.stop.as_ref().filter(|d| d.iteration == m.iteration) {
            lines.push(format!(
                "sizing: training ends at iteration {}: {}",
                stop.end, stop.reason
            ));
        }
    }
    if let Some(c) = &step.band_check {
        lines.push(format!(
            "sizing: SH band {} {} ({:+.3} dB on the check views, threshold {})",
            c.band,
            if c.raised {
                "pays: the next band may rise"
            } else {
                "does not pay yet: the degree waits"
            },
            c.gain_db,
            trainer.config.sizing.sh_min_gain_db
        ));
    }
    lines
}

/// The log lines of a shrink trial at measurement `m` (`sizing.shrink_trials`): its start, the
/// switch of branches, its decision.
fn shrink_trial_log(
    trainer: &Trainer,
    step: &crate::train::StepResult,
    m: &crate::train::sizing::Measurement,
    t: &crate::train::sizing::ShrinkTrial,
) -> Option<String> {
    use crate::train::sizing::TrialOutcome;
    let end = t.iteration + t.steps;
    match t.outcome {
        TrialOutcome::Running if step.rewound_to == Some(t.iteration) => Some(format!(
            "sizing: shrink trial: the {} Gaussians reached {:.2} dB at iteration {end}; the whole \
             model ({}) trains {}–{end} again",
            t.shrunk_to, m.psnr, t.gaussians, t.iteration
        )),
        TrialOutcome::Running if m.iteration == t.iteration => Some(format!(
            "sizing: shrink trial from iteration {}: {} → {} Gaussians (lowest blend weight \
             first), then the whole model, each {} steps",
            t.iteration, t.gaussians, t.shrunk_to, t.steps
        )),
        TrialOutcome::Shrunk | TrialOutcome::Kept if m.iteration == end => Some(format!(
            "sizing: shrink trial: whole {:.2} dB, shrunk {:.2} dB: the {} removed paid {:+.4} dB \
             per 1 000 (threshold {}): the {} model goes on",
            t.full_psnr.unwrap_or(f64::NAN),
            t.shrunk_psnr.unwrap_or(f64::NAN),
            t.gaussians.saturating_sub(t.shrunk_to),
            t.gain_db_per_1k.unwrap_or(f64::NAN),
            trainer.config.sizing.min_gain_db_per_1k,
            if t.outcome == TrialOutcome::Shrunk {
                format!("shrunk {}", t.shrunk_to)
            } else {
                format!("whole {}", t.gaussians)
            }
        )),
        TrialOutcome::Abandoned if t.abandoned_at == Some(m.iteration) => Some(
            "sizing: shrink trial abandoned: the run resumed during it (its other branch was \
             in memory); the checkpoint's model goes on"
                .to_string(),
        ),
        _ => None,
    }
}

/// Final evaluation and every output file.
/// What a run cost before its outputs: training seconds (resumed runs: all their sessions) and
/// the peak memory of the sessions before this one (read from the checkpoint).
struct RunTotals {
    wall_time_s: f64,
    peak_before_bytes: u64,
}

/// Checkpoint metadata key: the highest peak resident memory of the run's sessions so far, bytes
/// (a resumed run reports the peak of all its sessions, not of the last alone).
const PEAK_MEMORY_KEY: &str = "peak_memory_bytes";

fn finish(
    options: &FitOptions,
    trainer: &Trainer,
    prepared: &data::PreparedData,
    history: &History,
    totals: RunTotals,
    sizing: crate::train::sizing_final::SizingReport,
    device: &burn::tensor::Device,
) -> Result<RunMetrics> {
    let out = &options.out;
    let weights = Path::new(&options.config.eval.lpips_weights);
    let lpips = if weights.is_file() {
        // On a CPU Vulkan driver AlexNet runs on the CPU tensor backend (30 s → about 1 s
        // per 480×270 view, docs/history/notebook-2026-12.md#speed-of-a-fits-end).
        let lpips_device = crate::device::auxiliary_device(device);
        Some(Lpips::load(weights, LpipsNet::Alex, &lpips_device)?)
    } else {
        eprintln!(
            "warning: LPIPS weights {} not found; LPIPS is left out of the metrics",
            weights.display()
        );
        None
    };
    let mut compare = Vec::new();
    let mut save_error = None;
    let (views, timing) =
        evaluate_timed(trainer, &prepared.test, lpips.as_ref(), |view, render| {
            let file = format!("{}.png", sanitize(&view.name));
            let side_by_side =
                burn::tensor::Tensor::cat(vec![render.clone(), view.image.clone()], 1);
            let r1 = crate::image_io::save_png(render, &out.join("renders").join(&file));
            let r2 = crate::image_io::save_png(side_by_side, &out.join("compare").join(&file));
            if let Err(e) = r1.and(r2) {
                save_error.get_or_insert(e);
            }
            compare.push((view.name.clone(), format!("compare/{file}")));
        });
    if let Some(e) = save_error {
        return Err(e);
    }
    let panels_started = Instant::now();
    let (mask_scores, train_panels) = write_train_views(out, trainer, prepared)?;
    let panels_s = panels_started.elapsed().as_secs_f64();
    let rest_started = Instant::now();
    let mut data = trainer.params.to_data();
    if options.config.sizing.auto_sh {
        // The PLY records the degree the sizing kept (its f_rest count).
        data = crate::train::trainer::with_sh_degree(&data, sizing.sh.written);
    }
    let ply = crate::ply::to_ply_bytes(&data);
    crate::image_io::write_atomic(&out.join("scene.ply"), &ply)?;
    write_viewer(out, &ply, trainer, prepared)?;
    let wall_time_s = totals.wall_time_s;
    let metrics = RunMetrics {
        mean: mean(&views),
        views,
        wall_time_s,
        peak_memory_bytes: totals.peak_before_bytes.max(report::peak_memory_bytes()),
        num_gaussians: data.len(),
        iterations: trainer.iteration,
        source: prepared.source.clone(),
        train_views: trainer.training_views().len(),
        validation_views: trainer.validation_views().len(),
        device: crate::device::adapter_name(device),
        init: prepared.init_kind.clone(),
        // Steps run: a rewind's undone steps cost time too.
        seconds_per_iteration: wall_time_s
            / (trainer.iteration + trainer.sizing.rewound_steps()).max(1) as f64,
        method: options.config.stages.method,
        mask_backbone: trainer.mask.as_ref().map(|m| m.backbone_name.clone()),
        mask: mask_scores,
        harmonized_views: trainer
            .harmonized
            .as_ref()
            .map(|_| trainer.harmonized_count()),
        harmonized_fill: match &options.data {
            Some(folder) => harmonized_fill_scores(trainer, &folder.join("clean"))?,
            None => None,
        },
        sizing: Some(sizing),
    };
    crate::image_io::write_atomic(
        &out.join("metrics.json"),
        serde_json::to_string_pretty(&metrics)?.as_bytes(),
    )?;
    report::write_curves(out, history)?;
    let harmonized_panels = write_harmonized_views(out, trainer)?;
    report::write_report(
        out,
        &metrics,
        &options.config_name,
        &compare,
        &train_panels,
        &harmonized_panels,
    )?;
    eprintln!(
        "outputs: test views {}; training-view panels {panels_s:.1} s; PLY, scores and report {:.1} s",
        timing.summary(),
        rest_started.elapsed().as_secs_f64()
    );
    Ok(metrics)
}

/// Writes `viewer.html` (the scene in the browser, every training and test camera a frustum).
fn write_viewer(
    out: &Path,
    ply: &[u8],
    trainer: &Trainer,
    prepared: &data::PreparedData,
) -> Result<()> {
    use crate::scene::Split;
    use crate::viewer::ViewerCamera;
    let cameras: Vec<ViewerCamera> = (trainer.views.iter().map(|v| (v, Split::Train)))
        .chain(prepared.test.iter().map(|v| (v, Split::Test)))
        .map(|(v, split)| ViewerCamera {
            name: &v.name,
            split,
            camera: &v.camera,
        })
        .collect();
    let title = out
        .file_name()
        .map_or("scene".to_string(), |n| n.to_string_lossy().into_owned());
    crate::viewer::write_viewer(out, ply, &cameras, &title)
}

/// Checkpoint metadata key of [`data_identity`].
const DATA_IDENTITY_KEY: &str = "data_identity";

/// What identifies the data a run is fitted to: every training and test view's name and size,
/// and a hash of the training cameras (intrinsics and poses, bit for bit), as JSON. A resume on
/// other data — another scene with the same number of views, other poses — is refused.
fn data_identity(prepared: &data::PreparedData) -> String {
    let describe = |views: &[crate::train::TrainView]| -> Vec<String> {
        views
            .iter()
            .map(|v| format!("{} {}x{}", v.name, v.camera.width, v.camera.height))
            .collect()
    };
    let mut cameras = crate::hash::Fnv1a::default();
    let mut pixels = crate::hash::Fnv1a::default();
    for v in prepared.train.iter().chain(&prepared.test) {
        let c = &v.camera;
        cameras.write_f32s(&[c.fx, c.fy, c.cx, c.cy]);
        cameras.write_f32s(&c.rotation.to_cols_array());
        cameras.write_f32s(&c.translation.to_array());
        pixels.write(&v.content_hash.to_le_bytes());
    }
    serde_json::json!({
        "train": describe(&prepared.train),
        "test": describe(&prepared.test),
        "camera_hash": format!("{:016x}", cameras.finish()),
        PIXELS_KEY: format!("{:016x}", pixels.finish()),
    })
    .to_string()
}

/// Key of the images' (and user masks') hash in [`data_identity`]; checkpoints from before it
/// lack it and are compared without it.
const PIXELS_KEY: &str = "pixel_hash";

/// Whether a checkpoint's saved [`data_identity`] and the data's agree (the pixel hash only
/// where the checkpoint recorded one).
fn identities_agree(saved: &str, now: &str) -> bool {
    let parse = |s: &str| serde_json::from_str::<serde_json::Value>(s).ok();
    match (parse(saved), parse(now)) {
        (Some(a), Some(mut b)) => {
            if a.get(PIXELS_KEY).is_none()
                && let Some(object) = b.as_object_mut()
            {
                object.remove(PIXELS_KEY);
            }
            a == b
        }
        _ => saved == now,
    }
}

/// A short description of how two [`data_identity`] values differ.
fn identity_difference(saved: &str, now: &str) -> String {
    let parse = |s: &str| serde_json::from_str::<serde_json::Value>(s).unwrap_or_default();
    let (a, b) = (parse(saved), parse(now));
    for key in ["train", "test"] {
        let (x, y) = (&a[key], &b[key]);
        if x != y {
            let first = x
                .as_array()
                .zip(y.as_array())
                .and_then(|(x, y)| x.iter().zip(y).find(|(p, q)| p != q))
                .map(|(p, q)| format!("; first difference: {p} vs {q}"))
                .unwrap_or_default();
            return format!(
                "{key} views differ ({} then, {} now{first})",
                x.as_array().map_or(0, Vec::len),
                y.as_array().map_or(0, Vec::len)
            );
        }
    }
    if a["camera_hash"] != b["camera_hash"] {
        return "same views, other camera poses or intrinsics".into();
    }
    "same views and cameras, other pixels (images or masks/ changed)".into()
}

/// Writes `harmonized/NAME.png` for every harmonised view — the event's own panel when it made
/// one (geometry harmonizer: input | mask | supports | warp prior | Ĥ, at the harmonizer's S),
/// else training image with the frozen mask's distractor pixels black | Ĥ — and returns
/// `(view name, panel file)` pairs for the report.
fn write_harmonized_views(out: &Path, trainer: &Trainer) -> Result<Vec<(String, String)>> {
    let Some(all) = &trainer.harmonized else {
        return Ok(Vec::new());
    };
    let mut panels = Vec::new();
    for (view, h) in trainer.views.iter().zip(all) {
        let Some(h) = h else { continue };
        let file = format!("harmonized/{}.png", sanitize(&view.name));
        let panel = match &h.panel {
            Some(panel) => panel.clone(),
            None => {
                let hidden = view.image.clone() * h.frozen_mask.clone().unsqueeze_dim::<3>(2);
                burn::tensor::Tensor::cat(vec![hidden, h.image.clone()], 1)
            }
        };
        crate::image_io::save_png(panel, &out.join(&file))?;
        panels.push((view.name.clone(), file));
    }
    Ok(panels)
}

/// Ĥ against `clean/NAME` for every harmonised view whose clean image exists at its training
/// size (the distractor benchmark writes them); `None` without harmonised views or clean images.
fn harmonized_fill_scores(
    trainer: &Trainer,
    clean_dir: &Path,
) -> Result<Option<report::FillScores>> {
    let Some(all) = &trainer.harmonized else {
        return Ok(None);
    };
    let (mut masked, mut supervised, mut se_masked, mut se_supervised) = (0usize, 0usize, 0.0, 0.0);
    for (view, h) in trainer.views.iter().zip(all) {
        let Some(h) = h else { continue };
        // Not every data folder is a benchmark: views without a clean image are not scored.
        let Ok(clean) = crate::train::harmonize::clean_image(
            clean_dir,
            &view.name,
            view.camera.width,
            view.camera.height,
        ) else {
            continue;
        };
        let fill = crate::host::to_host(h.image.clone(), "a harmonised view")?;
        let frozen = crate::host::to_host(h.frozen_mask.clone(), "a frozen mask")?;
        let trusted = match &h.fill {
            Some(f) => crate::host::to_host(f.clone(), "a fill mask")?,
            None => vec![1.0; frozen.len()],
        };
        for (p, &m) in frozen.iter().enumerate() {
            if m >= 0.5 {
                continue;
            }
            let se = (0..3)
                .map(|c| ((fill[p * 3 + c] - clean[p * 3 + c]) as f64).powi(2))
                .sum::<f64>()
                / 3.0;
            masked += 1;
            se_masked += se;
            if trusted[p] >= 0.5 {
                supervised += 1;
                se_supervised += se;
            }
        }
    }
    if masked == 0 {
        return Ok(None);
    }
    let psnr = |se: f64, n: usize| -10.0 * (se / n.max(1) as f64).max(1e-12).log10();
    Ok(Some(report::FillScores {
        psnr_in_mask: psnr(se_masked, masked),
        psnr_supervised: psnr(se_supervised, supervised),
        supervised_share: supervised as f64 / masked as f64,
        masked_pixels: masked,
    }))
}

/// Mask scores (when the data has ground-truth masks) and `(view name, panel file)` pairs.
type TrainViewOutputs = (
    Option<crate::mask::scores::MaskScores>,
    Vec<(String, String)>,
);

/// Training views shown as panels in the report.
const REPORT_TRAIN_PANELS: usize = 6;

/// Writes `masks/NAME.png` (predicted distractor probability `1 − m`, white = distractor) for
/// every training view of a masked method and `train_views/NAME.png` panels (image | truth |
/// loss mask overlay | render) for the first few; scores the loss masks against the data's
/// ground-truth masks (all-static for `vanilla`). Validation views (`sizing.validation_views`)
/// never trained: their panels are labelled so, and they are left out of the mask scores.
fn write_train_views(
    out: &Path,
    trainer: &Trainer,
    prepared: &data::PreparedData,
) -> Result<TrainViewOutputs> {
    use burn::tensor::Tensor;
    let mut counts = crate::mask::scores::MaskCounts::default();
    let has_truth = prepared.train_masks.iter().any(Option::is_some);
    let mut panels = Vec::new();
    let host = |t: Tensor<2>| crate::host::to_host(t, "a training view's mask");
    let validation = trainer.validation_views();
    for (i, view) in trainer.views.iter().enumerate() {
        let trained = !validation.contains(&i);
        let (w, h) = (view.camera.width as usize, view.camera.height as usize);
        let device = view.image.device();
        let predicted = trainer.predicted_mask(i);
        let loss_mask = match &predicted {
            Some((probability, loss_mask)) => {
                let file = out
                    .join("masks")
                    .join(format!("{}.png", sanitize(&view.name)));
                crate::scene::benchmark::save_gray(
                    &host(probability.clone().neg().add_scalar(1.0))?,
                    w,
                    h,
                    &file,
                )?;
                host(loss_mask.clone())?
            }
            None => vec![1.0; w * h],
        };
        if let (true, Some(Some(truth))) = (trained, prepared.train_masks.get(i)) {
            counts.add(&loss_mask, truth);
        }
        if i < REPORT_TRAIN_PANELS {
            let truth = prepared
                .train_masks
                .get(i)
                .cloned()
                .flatten()
                .unwrap_or(vec![0.0; w * h]);
            let grey = |v: Vec<f32>| {
                Tensor::<3>::from_data(burn::tensor::TensorData::new(v, [h, w, 1]), &device)
                    .repeat_dim(2, 3)
            };
            let keep = Tensor::<3>::from_data(
                burn::tensor::TensorData::new(loss_mask, [h, w, 1]),
                &device,
            );
            let red = Tensor::<1>::from_floats([1.0, 0.0, 0.0], &device).reshape([1, 1, 3]);
            let overlay = view.image.clone() * keep.clone()
                + (view.image.clone().mul_scalar(0.4) + red.mul_scalar(0.6))
                    * keep.neg().add_scalar(1.0);
            let render = crate::train::eval::quantise(trainer.render(&view.camera));
            let panel = Tensor::cat(vec![view.image.clone(), grey(truth), overlay, render], 1);
            let file = format!("train_views/{}.png", sanitize(&view.name));
            crate::image_io::save_png(panel, &out.join(&file))?;
            let label = if trained {
                view.name.clone()
            } else {
                format!("{} (validation view: never trained)", view.name)
            };
            panels.push((label, file));
        }
    }
    Ok((has_truth.then(|| counts.scores()), panels))
}

/// A view name as a file name (`images/0005.jpg` → `images_0005`).
fn sanitize(name: &str) -> String {
    let stem = name.rsplit_once('.').map_or(name, |(s, _)| s);
    stem.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::TrainView;

    fn prepared(names: &[&str], shift: f32) -> data::PreparedData {
        prepared_with(names, shift, 0.5)
    }

    /// [`prepared`] with every pixel of every image at `grey`.
    fn prepared_with(names: &[&str], shift: f32, grey: f32) -> data::PreparedData {
        let device = crate::device::cpu_device();
        let view = |i: usize, name: &str| {
            let camera = crate::synthetic::look_at(
                glam::Vec3::new(i as f32 + shift, 0.0, -3.0),
                glam::Vec3::ZERO,
                4,
                3,
                4.0,
            );
            TrainView::new(name, camera, &[grey; 36], &device)
        };
        data::PreparedData {
            source: "test".into(),
            train: names.iter().enumerate().map(|(i, n)| view(i, n)).collect(),
            test: vec![],
            init: crate::gaussians::GaussianData::with_capacity(0, 0),
            init_kind: String::new(),
            random_init: false,
            extent: 1.0,
            train_masks: vec![],
        }
    }

    #[test]
    fn the_data_identity_tells_other_scenes_and_poses_apart() {
        let a = data_identity(&prepared(&["a", "b"], 0.0));
        assert_eq!(a, data_identity(&prepared(&["a", "b"], 0.0)));
        let other_scene = data_identity(&prepared(&["c", "d"], 0.0));
        assert_ne!(a, other_scene, "same count, other names");
        assert!(identity_difference(&a, &other_scene).contains("train views differ"));
        let moved = data_identity(&prepared(&["a", "b"], 0.01));
        assert_ne!(a, moved, "same names, other poses");
        assert!(identity_difference(&a, &moved).contains("poses"));
        assert!(identities_agree(&a, &a));
        assert!(!identities_agree(&a, &moved));
    }

    #[test]
    fn the_data_identity_tells_other_pixels_apart_and_reads_old_checkpoints() {
        let a = data_identity(&prepared(&["a", "b"], 0.0));
        let repainted = data_identity(&prepared_with(&["a", "b"], 0.0, 0.25));
        assert!(!identities_agree(&a, &repainted), "same names and cameras");
        assert!(identity_difference(&a, &repainted).contains("other pixels"));
        // A user mask changes what is fitted: another identity.
        let mut masked = prepared(&["a", "b"], 0.0);
        let device = crate::device::cpu_device();
        masked.train[0] = masked.train[0]
            .clone()
            .with_user_mask(Some(&[1.0; 12]), &device);
        assert!(!identities_agree(&a, &data_identity(&masked)));
        // A checkpoint from before the pixel hash is compared on names and cameras only.
        let mut old: serde_json::Value = serde_json::from_str(&a).unwrap();
        old.as_object_mut().unwrap().remove(PIXELS_KEY);
        let old = old.to_string();
        assert!(identities_agree(&old, &repainted));
        assert!(!identities_agree(
            &old,
            &data_identity(&prepared(&["a", "b"], 0.01))
        ));
    }
}
