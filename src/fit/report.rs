//! What a fit leaves behind for people and scripts: `metrics.json`, the training curve (a
//! labelled SVG) and `report.md` tying the pictures and numbers together.

use crate::train::eval::{MeanMetrics, ViewMetrics};
use anyhow::Result;
use plotters::coord::cartesian::Cartesian2d;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::path::Path;

/// One logged training step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HistoryPoint {
    /// 1-based iteration.
    pub iteration: usize,
    /// Photometric loss.
    pub loss: f32,
    /// Training-view PSNR (dB).
    pub train_psnr: f32,
    /// Gaussians after the step.
    pub num_gaussians: usize,
    /// Seconds since the run (including earlier resumed parts) started.
    pub elapsed_s: f64,
}

/// One periodic evaluation on the test views.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalPoint {
    /// 1-based iteration.
    pub iteration: usize,
    /// Mean test PSNR (dB).
    pub test_psnr: f64,
}

/// Training history (kept in checkpoints so resumed runs plot the whole curve).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct History {
    /// Per-step log (every step).
    pub steps: Vec<HistoryPoint>,
    /// Periodic test evaluations.
    pub evals: Vec<EvalPoint>,
}

/// `metrics.json`. The first six fields are the stable interface scripts read.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunMetrics {
    /// Means over test views.
    pub mean: MeanMetrics,
    /// Per test view.
    pub views: Vec<ViewMetrics>,
    /// Wall time of the whole fit (all resumed parts), seconds.
    pub wall_time_s: f64,
    /// Peak resident memory of the process, bytes (on lavapipe this includes "GPU" buffers;
    /// on a discrete GPU it does not include device memory).
    pub peak_memory_bytes: u64,
    /// Final Gaussian count.
    pub num_gaussians: usize,
    /// Iterations done.
    pub iterations: usize,
    /// Data source.
    pub source: String,
    /// Views the steps trained on.
    pub train_views: usize,
    /// Views of the training split left out of all training for the sizing's SH decisions
    /// (`sizing.validation_views`); not in `train_views`, not in the mask scores.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub validation_views: usize,
    /// Adapter name.
    pub device: String,
    /// How the Gaussians were initialised.
    pub init: String,
    /// Mean seconds per iteration.
    pub seconds_per_iteration: f64,
    /// The method fitted (`vanilla`, `mask`, `prisplat`).
    pub method: crate::train::stages::Method,
    /// Mask backbone (masked methods).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mask_backbone: Option<String>,
    /// Predicted loss masks of the training views against the data's ground-truth distractor
    /// masks (distractor class, all pixels of all training views). Present when the data has
    /// masks; for `vanilla` the prediction is "all static".
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mask: Option<crate::mask::scores::MaskScores>,
    /// Training views given a harmonised pseudo ground truth (method `prisplat`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub harmonized_views: Option<usize>,
    /// Ĥ against the clean training images, when the data folder has them (`clean/`, the
    /// distractor benchmark's): how good the harmonizer's fill was.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub harmonized_fill: Option<FillScores>,
    /// Every sizing choice (Gaussians, SH degree, steps), automatic or fixed, with its
    /// evidence and thresholds ([`crate::train::sizing`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sizing: Option<crate::train::sizing_final::SizingReport>,
}

/// `serde` skip rule: zero counts stay out of `metrics.json`.
fn is_zero(n: &usize) -> bool {
    *n == 0
}

/// Quality of the harmonised pseudo ground truth Ĥ inside the frozen masks, against the clean
/// images (pixels of all harmonised views pooled).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct FillScores {
    /// PSNR of Ĥ inside the frozen masks, dB.
    pub psnr_in_mask: f64,
    /// PSNR of Ĥ on the masked pixels the window supervises (`HarmonizedView::fill`), dB.
    pub psnr_supervised: f64,
    /// Share of the masked pixels the window supervises.
    pub supervised_share: f64,
    /// Masked pixels, all harmonised views.
    pub masked_pixels: usize,
    /// PSNR of the geometric prior's fill inside the same masks, dB (geometry models; the
    /// baseline a fill must beat, measured at the same event).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub prior_psnr_in_mask: Option<f64>,
}

/// The report's "Sizing" section: what was chosen and why.
fn write_sizing(md: &mut String, s: &crate::train::sizing_final::SizingReport) {
    let _ = writeln!(
        md,
        "## Sizing\n\n| choice | mode | result | why |\n|---|---|---|---|"
    );
    write_gaussians_row(md, &s.gaussians);
    write_sh_row(md, &s.sh);
    write_steps_row(md, s);
}

/// The Sizing table's Gaussians row: growth, its scores, shrink trials, the prune.
fn write_gaussians_row(md: &mut String, g: &crate::train::sizing_final::GaussianSizing) {
    let growth = match &g.growth_stop {
        Some(stop) => format!(
            "growth stopped at {} Gaussians (iteration {}: {:.4} dB per 1 000 added < {}; the \
             {} its unpaid windows added were removed: {})",
            stop.gaussians,
            stop.iteration,
            stop.gain_db_per_1k,
            g.min_gain_db_per_1k,
            stop.gaussians_at_decision.saturating_sub(stop.gaussians),
            stop.removal.as_deref().unwrap_or("nothing to remove")
        ),
        None if g.mode == "auto" && g.growth_gains.is_empty() => {
            "no grow window was scored: the model kept what the initial windows grew".to_string()
        }
        None if g.mode == "auto" => format!(
            "growth paid until densification ended (≥ {} dB per 1 000)",
            g.min_gain_db_per_1k
        ),
        None => format!("fixed budget {}", g.cap),
    };
    let scores: Vec<String> = g
        .growth_gains
        .iter()
        .map(|(at, gain)| format!("{gain:+.3} at {at}"))
        .collect();
    let growth = if scores.is_empty() {
        growth
    } else {
        format!(
            "{growth}; growth scores (dB per 1 000) {}",
            scores.join(", ")
        )
    };
    let growth = if g.unscorable_holds.is_empty() {
        growth
    } else {
        let at: Vec<String> = g.unscorable_holds.iter().map(|i| i.to_string()).collect();
        format!(
            "{growth}; growth waited at {} (no hold window could score a grow window there)",
            at.join(", ")
        )
    };
    let trials = shrink_trials_text(&g.shrink_trials);
    let growth = if trials.is_empty() {
        growth
    } else {
        format!("{growth}; shrink trials {}", trials.join("; "))
    };
    let held_out = match (g.prune_held_out_loss_db, g.prune_allowed_loss_db) {
        (Some(loss), Some(allowed)) => {
            format!("; validation views' static pixels {loss:.4} dB lost, bound {allowed:.4}")
        }
        _ => String::new(),
    };
    let prune = match g.prune_worst_psnr {
        Some(p) => format!(
            "; pruned {} (worst training render {p:.1} dB from the unpruned, bound {}; \
             training PSNR {:.3} dB lost, bound {}{held_out})",
            g.pruned,
            g.prune_min_psnr,
            g.prune_loss_db.unwrap_or(f64::NAN),
            g.max_loss_db
        ),
        None => match g.held_out_static_share {
            Some(share) if g.pruned == 0 => format!(
                "; nothing pruned (validation views {:.0} % static)",
                100.0 * share
            ),
            _ => String::new(),
        },
    };
    let _ = writeln!(
        md,
        "| Gaussians | {} | {} written ({} trained) | {growth}{prune} |",
        g.mode, g.written, g.trained
    );
}

/// One line per shrink trial: sizes, steps, what the removed Gaussians paid, the outcome.
fn shrink_trials_text(trials: &[crate::train::sizing::ShrinkTrial]) -> Vec<String> {
    trials
        .iter()
        .map(|t| {
            let outcome = match t.outcome {
                crate::train::sizing::TrialOutcome::Shrunk => "shrunk",
                crate::train::sizing::TrialOutcome::Kept => "kept whole",
                crate::train::sizing::TrialOutcome::Abandoned => "abandoned (resumed)",
                crate::train::sizing::TrialOutcome::Running => "running",
            };
            match t.gain_db_per_1k {
                Some(gain) => format!(
                    "{} → {} at {}–{}: the removed paid {gain:+.4} dB per 1 000, {outcome}",
                    t.gaussians,
                    t.shrunk_to,
                    t.iteration,
                    t.iteration + t.steps
                ),
                None => format!(
                    "{} → {} at {}: {outcome}",
                    t.gaussians, t.shrunk_to, t.iteration
                ),
            }
        })
        .collect()
}

/// The Sizing table's SH row: band checks in the fit and drops after it.
fn write_sh_row(md: &mut String, sh: &crate::train::sizing_final::ShSizing) {
    let unseen = if sh.validation_views.is_empty() {
        "held-out views"
    } else {
        "validation views"
    };
    let mut checks: Vec<String> = sh
        .band_checks
        .iter()
        .map(|c| format!("band {} at {}: {:+.3} dB", c.band, c.iteration, c.gain_db))
        .chain(sh.drops.iter().map(|d| {
            let held_out = d.held_out_gain_db.map_or(String::new(), |g| {
                format!(
                    ", {g:+.3} dB on the static pixels of the {unseen} ({:.0} % of them; \
                     bought {:+.3} dB, may give back {:.3})",
                    100.0 * d.static_share.unwrap_or(f64::NAN),
                    d.bought_db,
                    d.allowed_loss_db
                )
            });
            format!(
                "band {} after the fit: renders {:.1} dB from those without it, {:+.3} dB on \
                 the training views{held_out} ({})",
                d.band,
                d.worst_render_psnr,
                d.loss_db,
                if d.dropped { "dropped" } else { "kept" }
            )
        }))
        .collect();
    if let Some(d) = sh.sparse_degree {
        checks.insert(
            0,
            format!(
                "a capture too sparse for validation views: the bands followed the ramp up to \
                 {d} unchecked (sizing.sparse_sh)"
            ),
        );
    }
    let _ = writeln!(
        md,
        "| SH degree | {} | {} (configured {}) | {} |",
        sh.mode,
        sh.written,
        sh.configured,
        if checks.is_empty() {
            "-".to_string()
        } else {
            checks.join("; ")
        }
    );
}

/// The Sizing table's steps row and the test audit's sentence.
fn write_steps_row(md: &mut String, s: &crate::train::sizing_final::SizingReport) {
    let it = &s.iterations;
    let rewound = if it.rewound > 0 {
        format!(
            "; {} more were run and undone (the rewind of unpaid growth, the losing branches \
             of shrink trials)",
            it.rewound
        )
    } else {
        String::new()
    };
    let _ = writeln!(
        md,
        "| steps | {} | {} (cap {}) | {}{rewound} |\n",
        it.mode, it.done, it.cap, it.reason
    );
    if let Some(a) = &s.test_audit {
        let _ = writeln!(
            md,
            "What the after-fit sizing did to the test views (reported only, never used by a \
             choice): {:.2} dB as trained, {:.2} dB after the prune; after the prune by SH degree \
             {}.\n",
            a.trained_psnr,
            a.pruned_psnr,
            a.by_degree_text()
        );
    }
}

/// Peak resident set size of this process (`VmHWM`), bytes; 0 where /proc is unavailable.
pub fn peak_memory_bytes() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines().find(|l| l.starts_with("VmHWM:")).and_then(|l| {
                l.split_whitespace()
                    .nth(1)
                    .and_then(|kb| kb.parse::<u64>().ok())
            })
        })
        .map_or(0, |kb| kb * 1024)
}

/// Chart size in pixels.
const CHART_SIZE: (u32, u32) = (900, 420);

/// One chart panel of the training curve: `caption` and axes (iterations `0..x_max` across,
/// `y_range` up, `y_label_width` pixels for the y tick labels) drawn into `area`.
fn panel<'a, DB: DrawingBackend>(
    area: &'a DrawingArea<DB, plotters::coord::Shift>,
    caption: &str,
    y_label_width: u32,
    (x_max, y_range): (f64, std::ops::Range<f64>),
) -> Result<ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>, String>
where
    DB::ErrorType: 'static,
{
    let mut builder = ChartBuilder::on(area);
    builder
        .margin(12)
        .x_label_area_size(32)
        .y_label_area_size(y_label_width)
        .caption(caption, ("sans-serif", 16));
    let mut chart = builder
        .build_cartesian_2d(0f64..x_max, y_range)
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .x_desc("iteration")
        .draw()
        .map_err(|e| e.to_string())?;
    Ok(chart)
}

fn draw<DB: DrawingBackend>(
    root: DrawingArea<DB, plotters::coord::Shift>,
    history: &History,
) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let (left, right) = root.split_horizontally(CHART_SIZE.0 / 2);
    let last = history.steps.last().map_or(1, |p| p.iteration).max(1);
    // Left: PSNR (train, smoothed over a window, and test evaluations).
    let window = (history.steps.len() / 50).max(1);
    let smooth: Vec<(f64, f64)> = history
        .steps
        .chunks(window)
        .map(|c| {
            let it = c.last().map_or(0, |p| p.iteration) as f64;
            let psnr = c
                .iter()
                .map(|p| p.train_psnr as f64)
                .filter(|v| v.is_finite())
                .sum::<f64>()
                / c.len() as f64;
            (it, psnr)
        })
        .collect();
    let test: Vec<(f64, f64)> = history
        .evals
        .iter()
        .map(|e| (e.iteration as f64, e.test_psnr))
        .collect();
    let values = smooth
        .iter()
        .chain(&test)
        .map(|p| p.1)
        .filter(|v| v.is_finite());
    let (lo, hi) = values.fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(v), b.max(v)));
    let (lo, hi) = if lo < hi {
        (lo - 0.5, hi + 0.5)
    } else {
        (0.0, 40.0)
    };
    let mut chart = panel(
        &left,
        "PSNR (dB): train (blue), test (red)",
        44,
        (last as f64, lo..hi),
    )?;
    chart
        .draw_series(LineSeries::new(smooth, &BLUE))
        .map_err(|e| e.to_string())?;
    chart
        .draw_series(LineSeries::new(test.clone(), RED.stroke_width(2)))
        .map_err(|e| e.to_string())?;
    chart
        .draw_series(test.iter().map(|p| Circle::new(*p, 3, RED.filled())))
        .map_err(|e| e.to_string())?;
    // Right: Gaussian count.
    let counts: Vec<(f64, f64)> = history
        .steps
        .iter()
        .map(|p| (p.iteration as f64, p.num_gaussians as f64))
        .collect();
    let max_count = counts.iter().map(|p| p.1).fold(1.0, f64::max) * 1.05;
    let mut chart = panel(&right, "Gaussians", 60, (last as f64, 0f64..max_count))?;
    chart
        .draw_series(LineSeries::new(counts, &BLACK))
        .map_err(|e| e.to_string())?;
    root.present().map_err(|e| e.to_string())?;
    Ok(())
}

/// Writes `curve.svg` (PSNR and Gaussian count over iterations, labelled) into `dir`. No PNG:
/// plotters' bitmap backend has no bundled font, and a chart without axis text misleads.
pub fn write_curves(dir: &Path, history: &History) -> Result<()> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, CHART_SIZE).into_drawing_area();
        draw(root, history).map_err(|e| anyhow::anyhow!("drawing curve.svg: {e}"))?;
    }
    crate::image_io::write_atomic(&dir.join("curve.svg"), svg.as_bytes())
}

/// Writes `report.md`: summary, per-view table with render-vs-truth pictures, the curve; and
/// `report.html`, the same with the scene viewer.
pub fn write_report(
    dir: &Path,
    metrics: &RunMetrics,
    config_name: &str,
    compare_images: &[(String, String)],
    train_panels: &[(String, String)],
    harmonized_panels: &[(String, String)],
) -> Result<()> {
    let mut md = String::new();
    let lpips = |v: Option<f64>| v.map_or("–".to_string(), |v| format!("{v:.4}"));
    let _ = writeln!(md, "# Fit report\n");
    let _ = writeln!(md, "| | |\n|---|---|");
    let _ = writeln!(md, "| data | `{}` |", metrics.source);
    let _ = writeln!(md, "| config | `{config_name}` |");
    let _ = writeln!(md, "| device | {} |", metrics.device);
    let _ = writeln!(md, "| initialisation | {} |", metrics.init);
    if metrics.validation_views > 0 {
        let _ = writeln!(
            md,
            "| train / validation / test views | {} / {} / {} (validation views never trained: \
             they decided the SH bands) |",
            metrics.train_views,
            metrics.validation_views,
            metrics.views.len()
        );
    } else {
        let _ = writeln!(
            md,
            "| train / test views | {} / {} |",
            metrics.train_views,
            metrics.views.len()
        );
    }
    let _ = writeln!(md, "| method | {:?} |", metrics.method);
    if let Some(b) = &metrics.mask_backbone {
        let _ = writeln!(md, "| mask features | {b} |");
    }
    if let Some(m) = &metrics.mask {
        let _ = writeln!(
            md,
            "| mask IoU / precision / recall | {:.3} / {:.3} / {:.3} |",
            m.iou, m.precision, m.recall
        );
    }
    let _ = writeln!(md, "| iterations | {} |", metrics.iterations);
    let _ = writeln!(md, "| Gaussians | {} |", metrics.num_gaussians);
    let _ = writeln!(
        md,
        "| wall time | {:.1} s ({:.3} s/it) |",
        metrics.wall_time_s, metrics.seconds_per_iteration
    );
    let _ = writeln!(
        md,
        "| peak memory | {:.2} GiB |",
        metrics.peak_memory_bytes as f64 / (1u64 << 30) as f64
    );
    let _ = writeln!(
        md,
        "| **test PSNR / SSIM / LPIPS** | **{:.2} / {:.4} / {}** |\n",
        metrics.mean.psnr,
        metrics.mean.ssim,
        lpips(metrics.mean.lpips)
    );
    if let Some(sizing) = &metrics.sizing {
        write_sizing(&mut md, sizing);
    }
    let _ = writeln!(
        md,
        "## Training curve\n\nLeft: PSNR in dB over iterations (blue: training view, smoothed; red: mean over test views). Right: number of Gaussians.\n\n![training curve](curve.svg)\n"
    );
    let _ = writeln!(
        md,
        "## Test views (render | ground truth)\n\n| view | PSNR | SSIM | LPIPS |\n|---|---|---|---|"
    );
    for v in &metrics.views {
        let _ = writeln!(
            md,
            "| {} | {:.2} | {:.4} | {} |",
            v.name,
            v.psnr,
            v.ssim,
            lpips(v.lpips)
        );
    }
    let _ = writeln!(md);
    for (name, file) in compare_images {
        let _ = writeln!(md, "**{name}**\n\n![{name}]({file})\n");
    }
    if !train_panels.is_empty() {
        let _ = writeln!(
            md,
            "## Training views\n\nTraining image | ground-truth distractor mask (white = distractor; black when the data has none) | predicted loss mask (red = excluded from the loss) | render.\n"
        );
        for (name, file) in train_panels {
            let _ = writeln!(md, "**{name}**\n\n![{name}]({file})\n");
        }
    }
    if !harmonized_panels.is_empty() {
        let _ = writeln!(
            md,
            "## Harmonised views\n\nGeometry harmonizer, at its input size: target with the frozen distractor mask blacked out | the mask (white = distractor) | each chosen support with its own mask blacked out | warp prior (supports warped through the fitted depth, render where none sees the pixel) | Ĥ, the pseudo ground truth of the harmonisation window. (Pure LaCT, or after a resume: target as the harmonizer sees it | Ĥ at training resolution.)\n"
        );
        for (name, file) in harmonized_panels {
            let _ = writeln!(md, "**{name}**\n\n![{name}]({file})\n");
        }
    }
    crate::image_io::write_atomic(&dir.join("report.md"), md.as_bytes())?;
    crate::viewer::write_report_html(dir, &md)
}
