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
mod resume;
mod sizing_log;
mod train_loop;
mod view_outputs;

use crate::lpips::{Lpips, LpipsNet};
use crate::train::eval::{evaluate_timed, mean};
use crate::train::{TrainConfig, Trainer, checkpoint};
use anyhow::{Context, Result};
use data::{DataRequest, PreparedData, prepare};
use report::{History, RunMetrics};
use resume::Earlier;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Instant;
use train_loop::{LoopEnd, RunCheckpoint};
use view_outputs::{harmonized_fill_scores, sanitize, write_harmonized_views, write_train_views};

/// Name of the checkpoint file in a run folder.
pub const CHECKPOINT_FILE: &str = "checkpoint.safetensors";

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

/// A progress bar of `len` steps showing `label` before the bar (hidden without `show`).
pub(crate) fn progress_bar(len: u64, show: bool, label: &str) -> indicatif::ProgressBar {
    let bar = if show {
        indicatif::ProgressBar::new(len)
    } else {
        indicatif::ProgressBar::hidden()
    };
    let template = format!(
        "{label}{{bar:30}} {{pos}}/{{len}} {{msg}} [{{elapsed_precise}} < {{eta_precise}}]"
    );
    bar.set_style(indicatif::ProgressStyle::with_template(&template).expect("valid template"));
    bar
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

/// Fits a scene (see the module docs for what is written): the data, the point bootstrap when
/// the method needs one, the trainer (or the checkpoint's), the training loop, the after-fit
/// sizing and the outputs.
pub fn fit(options: &FitOptions, device: &burn::tensor::Device) -> Result<FitOutcome> {
    let out = &options.out;
    let checkpoint_path = out.join(CHECKPOINT_FILE);
    let mut earlier = Earlier::read(&checkpoint_path, out, options.resume)?;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let config = &options.config;
    crate::image_io::write_atomic(&out.join("config.toml"), config.to_toml().as_bytes())?;
    let mut prepared = prepare(&data_request(options), device)?;
    let bootstraps = bootstrap::runs_first(config, prepared.random_init);
    // The configuration the trainer runs: the bootstrap's steps come out of the masked fit's.
    let fit_config = if bootstraps {
        bootstrap::masked_fit_config(config)
    } else {
        config.clone()
    };
    earlier.check_resume(&fit_config, &prepared, &checkpoint_path, out)?;
    if options.resume {
        // The checkpoint holds the Gaussians; only the report's description is needed.
        if let Some(kind) = earlier.meta.get("init_kind") {
            prepared.init_kind = kind.clone();
        }
    } else if bootstraps {
        let started = Instant::now();
        let iterations = config.model.point_bootstrap_iterations;
        if let Some(b) =
            bootstrap::bootstrap_points(config, &prepared, iterations, options.progress, device)?
        {
            prepared.init = b.init;
            prepared.init_kind = b.description;
        }
        // The bootstrap is part of this fit's cost.
        earlier.elapsed_s += started.elapsed().as_secs_f64();
    }
    let mut trainer = Trainer::new(
        fit_config,
        &prepared.init,
        prepared.train.clone(),
        prepared.extent,
        device,
    )?;
    if options.resume {
        checkpoint::load(&checkpoint_path, &mut trainer)?;
    }
    announce_held_out_views(&trainer, options);
    let saver = RunCheckpoint {
        path: checkpoint_path,
        peak_before: earlier.peak_bytes,
        init_kind: prepared.init_kind.clone(),
        identity: resume::data_identity(&prepared),
    };
    let mut history = std::mem::take(&mut earlier.history);
    let end = train_loop::train(
        &mut trainer,
        &mut history,
        earlier.elapsed_s,
        &prepared.test,
        &saver,
        options,
    )?;
    let wall_time_s = match end {
        LoopEnd::Finished { wall_time_s } => wall_time_s,
        LoopEnd::Interrupted { iteration } => return Ok(FitOutcome::Interrupted { iteration }),
    };
    let sizing = finish_sizing(&mut trainer, &prepared)?;
    let totals = RunTotals {
        wall_time_s,
        peak_before_bytes: earlier.peak_bytes,
    };
    finish(
        options, &trainer, &prepared, &history, totals, sizing, device,
    )
    .map(|m| FitOutcome::Finished(Box::new(m)))
}

/// The data request of `options`.
fn data_request(options: &FitOptions) -> DataRequest<'_> {
    DataRequest {
        split: options.split.clone(),
        cache_dir: options.cache_dir.as_deref(),
        progress: options.progress,
        ..DataRequest::from_config(options.data.as_deref(), &options.config)
    }
}

/// Says which views the sizing holds out, and when the capture is too sparse to.
fn announce_held_out_views(trainer: &Trainer, options: &FitOptions) {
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
}

/// The after-fit sizing ([`crate::train::sizing_final::finalize`]) with its log lines.
fn finish_sizing(
    trainer: &mut Trainer,
    prepared: &PreparedData,
) -> Result<crate::train::sizing_final::SizingReport> {
    let sized = Instant::now();
    let sizing = crate::train::sizing_final::finalize(trainer, &prepared.test)?;
    if sizing.gaussians.pruned > 0 || !sizing.sh.drops.is_empty() {
        eprintln!(
            "sizing: pruned {} of {} Gaussians (worst training render {} dB vs unpruned, bound {}; training PSNR {} dB lost, bound {}; validation views' static pixels {} dB lost, bound {}); SH degree {} → {} ({:.1} s: prune {:.1} s, bands {:.1} s, test audit {:.1} s)",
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
            sizing
                .gaussians
                .prune_held_out_loss_db
                .map_or("-".into(), |l| format!("{l:.4}")),
            sizing
                .gaussians
                .prune_allowed_loss_db
                .map_or("-".into(), |l| format!("{l:.4}")),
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
    Ok(sizing)
}

/// What a run cost before its outputs: training seconds (resumed runs: all their sessions) and
/// the peak memory of the sessions before this one (read from the checkpoint).
struct RunTotals {
    wall_time_s: f64,
    peak_before_bytes: u64,
}

/// Final evaluation and every output file.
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
            let side_by_side = burn::tensor::Tensor::cat(vec![render.clone(), view.image()], 1);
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
        mask_backbone: trainer.method().mask_backbone().map(str::to_string),
        mask: mask_scores,
        harmonized_views: trainer
            .method()
            .harmonized()
            .map(|all| all.iter().flatten().count()),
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
