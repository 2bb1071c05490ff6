//! What the automatic sizing does after the last step ([`super::sizing`]): prune the Gaussians
//! that contribute least, as many as keep every training render within `sizing.prune_min_psnr`
//! of the unpruned one and the training views' PSNR against their photos within
//! `sizing.max_loss_db`, and drop the SH bands whose removal changes no training render by more
//! than `sizing.sh_drop_psnr` (and costs at most `max_loss_db`) or that do not lift the views
//! no band fitted (the validation views, else the held-out SH check views). The bounds are checked by rendering every training view, so they hold by
//! construction, not by a model of the error. When the run has test views, what each step did
//! to them is measured and reported ([`TestAudit`]), never used.

use super::sizing::{
    BandCheck, GrowthStop, Measurement, StopDecision, largest_acceptable, prune_order,
    psnr_difference,
};
use super::trainer::Trainer;
use crate::gaussians::GaussianTensors;
use crate::render::{RenderOptions, render_tensors};
use burn::tensor::Tensor;
use serde::{Deserialize, Serialize};

/// How the Gaussian budget was chosen.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GaussianSizing {
    /// `"auto"` or `"fixed"`.
    pub mode: String,
    /// The hard cap.
    pub cap: usize,
    /// Growth threshold, dB per 1 000 Gaussians (auto).
    pub min_gain_db_per_1k: f64,
    /// The decision that froze the budget (auto; `None`: growth never stopped paying).
    pub growth_stop: Option<GrowthStop>,
    /// Marginal gains of the scored windows, `(window end, dB per 1 000)`.
    pub growth_gains: Vec<(usize, f64)>,
    /// Shrink trials after densification (`sizing.shrink_trials`).
    #[serde(default)]
    pub shrink_trials: Vec<super::sizing::ShrinkTrial>,
    /// Measurements at which growth waited: the reset schedule left no hold window to score
    /// the grow window against ([`super::sizing::SizingState::unscorable_holds`]).
    #[serde(default)]
    pub unscorable_holds: Vec<usize>,
    /// Gaussians when training ended.
    pub trained: usize,
    /// Gaussians removed by the final prune.
    pub pruned: usize,
    /// Gaussians written.
    pub written: usize,
    /// Bound of the final prune: training-render PSNR vs the unpruned render, dB.
    pub prune_min_psnr: f64,
    /// Worst training-view PSNR of the pruned vs the unpruned render, dB (`None`: no prune).
    pub prune_worst_psnr: Option<f64>,
    /// Mean training-view PSNR against the photos lost by the prune, dB (`None`: no prune).
    #[serde(default)]
    pub prune_loss_db: Option<f64>,
    /// Bound on that loss (`sizing.max_loss_db`), dB.
    #[serde(default)]
    pub max_loss_db: f64,
}

/// How the SH degree was chosen.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ShSizing {
    /// `"auto"` or `"fixed"`.
    pub mode: String,
    /// `model.sh_degree`.
    pub configured: u32,
    /// Degree the ramp had reached at the end of training.
    pub trained: u32,
    /// Degree written and evaluated.
    pub written: u32,
    /// Checks at the ramp boundaries.
    pub band_checks: Vec<BandCheck>,
    /// After-fit checks of the top bands, top first.
    pub drops: Vec<BandDrop>,
    /// Names of the views left out of all training and read for the band checks and drops
    /// (`sizing.validation_views`; empty: the held-out SH check views were read, if any).
    #[serde(default)]
    pub validation_views: Vec<String>,
    /// Set on a capture too sparse for validation views under `sizing.sparse_sh = "ramp"`: the
    /// bands followed the ramp up to this degree unchecked, and the after-fit drop read the
    /// training renders only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sparse_degree: Option<u32>,
    /// Bound of the drop, dB.
    pub sh_drop_psnr: f64,
}

/// The after-fit check of one SH band.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BandDrop {
    /// The band (its degree).
    pub band: u32,
    /// Worst training-view PSNR of the render without the band against the render with it, dB.
    pub worst_render_psnr: f64,
    /// Mean training-view PSNR against the photos with the band minus without it, dB.
    #[serde(default)]
    pub loss_db: f64,
    /// The SH check views' PSNR against their images with the band minus without it, dB:
    /// the validation views' (they trained with nothing) when there are any, else under
    /// `sizing.sh_holdout` the held-out views' (the bands never trained on them).
    pub held_out_gain_db: Option<f64>,
    /// Whether the band was dropped.
    pub dropped: bool,
}

/// How the step count was chosen.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct IterationSizing {
    /// `"auto"` or `"fixed"`.
    pub mode: String,
    /// The hard cap.
    pub cap: usize,
    /// Steps done (the iterations the model reached).
    pub done: usize,
    /// Steps undone by a rewind and spent again ([`super::sizing::UnpaidGrowth::Rewind`]):
    /// the fit ran `done + rewound` steps.
    #[serde(default)]
    pub rewound: usize,
    /// The stop decision (auto; `None`: the proxy never flattened before the cap).
    pub stop: Option<StopDecision>,
    /// Why training ended, in words.
    pub reason: String,
}

/// `metrics.json`'s `"sizing"`: every automatic choice, its evidence and its thresholds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SizingReport {
    /// Gaussian budget.
    pub gaussians: GaussianSizing,
    /// SH degree.
    pub sh: ShSizing,
    /// Steps.
    pub iterations: IterationSizing,
    /// Steps between proxy measurements.
    pub window: usize,
    /// The proxy measurements (check-view PSNR over the run).
    pub measurements: Vec<Measurement>,
    /// What each after-fit choice did to the test views, when the run has them (`None`
    /// otherwise, and in metrics written before it existed).
    #[serde(default)]
    pub test_audit: Option<TestAudit>,
    /// Where the after-fit sizing's time went (zeros in metrics written before it existed).
    #[serde(default)]
    pub seconds: AfterFitSeconds,
}

/// Wall seconds of the after-fit sizing's parts ([`finalize`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct AfterFitSeconds {
    /// The final prune's search (every probe renders the trained views).
    pub prune: f64,
    /// The SH band drop.
    pub bands: f64,
    /// The test views' audit ([`TestAudit`]; reporting only).
    pub audit: f64,
}

/// The test views' mean PSNR at each stage of the after-fit sizing, dB (renders not quantised
/// to 8 bits, so within 0.1 dB of the final evaluation's). Reporting only: no sizing decision
/// reads the test views; this is how a user (and docs/sizing.md) sees what the prune and the
/// band drop cost views the fit never saw, which the training-view bounds cannot show.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TestAudit {
    /// The model as trained: every Gaussian, the trained SH degree.
    pub trained_psnr: f64,
    /// After the final prune, at the trained degree.
    pub pruned_psnr: f64,
    /// After the final prune, at each degree from the trained one down to 0, `(degree, dB)`:
    /// the written degree's entry is the final model's.
    pub by_degree: Vec<(u32, f64)>,
}

impl TestAudit {
    /// `by_degree` as text, top degree first: `"SH 3: 40.14 dB, SH 2: 39.28 dB, …"`.
    pub fn by_degree_text(&self) -> String {
        let parts: Vec<String> = self
            .by_degree
            .iter()
            .map(|(d, p)| format!("SH {d}: {p:.2} dB"))
            .collect();
        parts.join(", ")
    }
}

/// Mean PSNR of `trainer`'s renders at SH degree `degree` against `views`' images, dB.
fn views_psnr_at(trainer: &Trainer, views: &[super::TrainView], degree: u32) -> f64 {
    let total: f64 = views
        .iter()
        .map(|v| crate::metrics::psnr(trainer.render_at(&v.camera, degree), v.image()))
        .sum();
    total / views.len().max(1) as f64
}

fn mode(auto: bool) -> String {
    if auto { "auto" } else { "fixed" }.into()
}

/// The render options of the after-fit checks: the fit's background, SH degree `degree`, the
/// rasterizer's per-Gaussian statistics when `stats`.
fn after_fit_options(trainer: &Trainer, degree: u32, stats: bool) -> RenderOptions {
    RenderOptions {
        background: trainer.config.model.background,
        sh_degree: degree,
        accumulate_stats: stats,
        ..RenderOptions::default()
    }
}

/// Renders every view the steps trained on ([`Trainer::training_views`], in that order) from
/// `gaussians` at SH degree `degree`: `[H,W,3]` each, plus each Gaussian's `Σ (α·T)²` summed
/// over the views when `stats` (else `None`). Validation views are not among them: the bounds
/// of the after-fit choices are bounds on what the fit fitted.
fn render_views(
    trainer: &Trainer,
    gaussians: &GaussianTensors,
    degree: u32,
    stats: bool,
) -> (Vec<Tensor<3>>, Option<Tensor<1>>) {
    let options = after_fit_options(trainer, degree, stats);
    let mut weight: Option<Tensor<1>> = None;
    let renders = trainer
        .training_views()
        .iter()
        .map(|&v| {
            let out = render_tensors(gaussians, &trainer.views[v].camera, &options);
            if stats {
                weight = Some(match weight.take() {
                    Some(w) => w + out.weight_sq.clone(),
                    None => out.weight_sq.clone(),
                });
            }
            out.rgb
        })
        .collect();
    (renders, weight)
}

/// Renders the trained views ([`render_views`]' order) from `gaussians` one at a time and
/// compares each with its `reference` render: `None` at the first whose PSNR against it is below
/// `bound` dB, else every render and the worst PSNR. The views are tried in `first_views`' order
/// (positions in `reference`), and a view that failed moves to its front: a prune that fails the
/// bound usually fails it on the view that failed the last one, so a failing probe of the final
/// prune's search costs about one render instead of one per view (the decisions are those of
/// rendering every view).
fn renders_within(
    trainer: &Trainer,
    gaussians: &GaussianTensors,
    degree: u32,
    reference: &[Tensor<3>],
    bound: f64,
    first_views: &mut [usize],
) -> Option<(Vec<Tensor<3>>, f64)> {
    let options = after_fit_options(trainer, degree, false);
    let views = trainer.training_views();
    let mut renders: Vec<Option<Tensor<3>>> = vec![None; reference.len()];
    let mut worst = f64::INFINITY;
    for at in 0..first_views.len() {
        let i = first_views[at];
        let render = render_tensors(gaussians, &trainer.views[views[i]].camera, &options).rgb;
        let psnr = crate::metrics::psnr(render.clone(), reference[i].clone());
        if psnr < bound {
            first_views[..=at].rotate_right(1);
            return None;
        }
        worst = worst.min(psnr);
        renders[i] = Some(render);
    }
    Some((renders.into_iter().flatten().collect(), worst))
}

fn worst_psnr(a: &[Tensor<3>], b: &[Tensor<3>]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| crate::metrics::psnr(x.clone(), y.clone()))
        .fold(f64::INFINITY, f64::min)
}

/// The pixels each trained view's fit learns from ([`Trainer::fitted_pixels`]), in the order
/// of [`render_views`], computed once for the many scorings of one after-fit check.
fn fitted_pixels(trainer: &Trainer) -> Vec<Option<Tensor<2>>> {
    trainer
        .training_views()
        .iter()
        .map(|&v| trainer.fitted_pixels(v))
        .collect()
}

/// Mean PSNR of `renders` (from [`render_views`]) against the views' photos over the pixels
/// the fit learns from (`pixels`, from [`fitted_pixels`]), dB.
fn photo_psnr(trainer: &Trainer, renders: &[Tensor<3>], pixels: &[Option<Tensor<2>>]) -> f64 {
    trainer.mean_photo_psnr(trainer.training_views(), renders, pixels)
}

/// Mean PSNR against their photos of views `views` rendered from `gaussians` at SH degree
/// `degree`, over the pixels the fit learns from, dB: the SH check views' reading of a band.
fn views_photo_psnr(
    trainer: &Trainer,
    gaussians: &GaussianTensors,
    degree: u32,
    views: &[usize],
) -> f64 {
    let options = after_fit_options(trainer, degree, false);
    let renders: Vec<Tensor<3>> = views
        .iter()
        .map(|&v| render_tensors(gaussians, &trainer.views[v].camera, &options).rgb)
        .collect();
    let pixels: Vec<Option<Tensor<2>>> = views.iter().map(|&v| trainer.fitted_pixels(v)).collect();
    trainer.mean_photo_psnr(views, &renders, &pixels)
}

/// Renders of every training view at the trainer's current SH degree and each Gaussian's
/// accumulated `Σ (α·T)²` over them (host, one per Gaussian).
fn renders_and_weights(
    trainer: &Trainer,
    gaussians: &GaussianTensors,
    degree: u32,
) -> anyhow::Result<(Vec<Tensor<3>>, Vec<f32>)> {
    let (renders, weight) = render_views(trainer, gaussians, degree, true);
    let weight = crate::host::to_host(
        weight.expect("stats were accumulated"),
        "the Gaussians' accumulated blend weights",
    )?;
    Ok((renders, weight))
}

/// Removes Gaussians of `trainer`, lowest accumulated blend weight over the training views
/// first, until `keep` remain (the automatic budget going back after growth that did not pay,
/// [`super::sizing`]); moments and density statistics follow. Returns how many were removed.
pub fn trim_to(trainer: &mut Trainer, keep: usize) -> anyhow::Result<usize> {
    let n = trainer.params.len();
    if n <= keep {
        return Ok(0);
    }
    let degree = trainer.sh_degree_at(trainer.iteration.max(1));
    let (_, weight) = renders_and_weights(trainer, &trainer.params.tensors(), degree)?;
    let order = prune_order(&weight, 1.0);
    let mut removed = vec![false; n];
    for &i in &order[..n - keep] {
        removed[i as usize] = true;
    }
    let rows: Vec<u32> = (0..n as u32).filter(|&i| !removed[i as usize]).collect();
    trainer.params.select_rows(&rows);
    let device = trainer.device().clone();
    trainer.stats = super::density::DensityStats::zeros(trainer.params.len(), &device);
    Ok(n - keep)
}

/// What the final prune did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pruned {
    /// Gaussians removed.
    pub count: usize,
    /// Worst training-view PSNR of the pruned vs the unpruned render, dB (`None`: none removed).
    pub worst_psnr: Option<f64>,
    /// Mean training-view PSNR against the photos lost, dB (`None`: none removed).
    pub loss_db: Option<f64>,
}

/// Prunes `trainer`'s Gaussians (see the module docs).
pub fn final_prune(trainer: &mut Trainer) -> anyhow::Result<Pruned> {
    let n = trainer.params.len();
    let none = Pruned {
        count: 0,
        worst_psnr: None,
        loss_db: None,
    };
    if n == 0 {
        return Ok(none);
    }
    let degree = trainer.sh_degree_at(trainer.iteration.max(1));
    let full = trainer.params.tensors();
    let (reference, weight) = renders_and_weights(trainer, &full, degree)?;
    let order = prune_order(&weight, trainer.config.sizing.prune_max_fraction);
    let bound = trainer.config.sizing.prune_min_psnr;
    let max_loss = trainer.config.sizing.max_loss_db;
    let pixels = fitted_pixels(trainer);
    let reference_photo_psnr = photo_psnr(trainer, &reference, &pixels);
    let device = trainer.device().clone();
    let keep_without = |k: usize| -> Vec<u32> {
        let mut removed = vec![false; n];
        for &i in &order[..k] {
            removed[i as usize] = true;
        }
        (0..n as u32).filter(|&i| !removed[i as usize]).collect()
    };
    let mut found = none;
    let mut first_views: Vec<usize> = (0..reference.len()).collect();
    let k = largest_acceptable(order.len(), |k| {
        let rows = super::params::row_index(&keep_without(k), &device);
        let candidate = full.select_rows(&rows);
        let Some((renders, w)) = renders_within(
            trainer,
            &candidate,
            degree,
            &reference,
            bound,
            &mut first_views,
        ) else {
            return false;
        };
        let loss = psnr_difference(reference_photo_psnr, photo_psnr(trainer, &renders, &pixels));
        let ok = w >= bound && loss <= max_loss;
        if ok {
            found = Pruned {
                count: k,
                worst_psnr: Some(w),
                loss_db: Some(loss),
            };
        }
        ok
    });
    if k == 0 {
        return Ok(none);
    }
    trainer.params.select_rows(&keep_without(k));
    trainer.stats = super::density::DensityStats::zeros(trainer.params.len(), &device);
    Ok(Pruned { count: k, ..found })
}

/// Drops the top SH bands that carry nothing (see the module docs): lowers the trainer's SH
/// limit. A band goes when the renders without it stay `sh_drop_psnr` from the renders with it
/// on every training view, or when it lifts the views no band fitted — the validation views,
/// else under `sizing.sh_holdout` the held-out SH check views — by less than `sh_min_gain_db`
/// (view dependence that does not carry over to views the bands did not fit is per-view
/// residual). Returns the checks, top band first.
pub fn drop_bands(trainer: &mut Trainer) -> Vec<BandDrop> {
    let mut degree = trainer.sh_degree_at(trainer.iteration.max(1));
    let tensors = trainer.params.tensors();
    let cfg = trainer.config.sizing.clone();
    // Views no band fitted: the validation views (they train with nothing), else under
    // `sh_holdout` the held-out SH check views; none on a sparse capture whose bands followed
    // the ramp (`sparse_sh = "ramp"`: no view was held out).
    let held_out = ((cfg.sh_holdout && trainer.sparse_sh_ceiling().is_none())
        || !trainer.validation_views().is_empty())
    .then(|| trainer.sh_check_views());
    let pixels = fitted_pixels(trainer);
    let mut checks = Vec::new();
    let mut with_band = render_views(trainer, &tensors, degree, false).0;
    while degree > 0 {
        let without = render_views(trainer, &tensors, degree - 1, false).0;
        let worst_render_psnr = worst_psnr(&without, &with_band);
        let loss_db = psnr_difference(
            photo_psnr(trainer, &with_band, &pixels),
            photo_psnr(trainer, &without, &pixels),
        );
        let held_out_gain_db = held_out.as_ref().map(|views| {
            psnr_difference(
                views_photo_psnr(trainer, &tensors, degree, views),
                views_photo_psnr(trainer, &tensors, degree - 1, views),
            )
        });
        let dropped = (worst_render_psnr >= cfg.sh_drop_psnr && loss_db <= cfg.max_loss_db)
            || held_out_gain_db.is_some_and(|g| g < cfg.sh_min_gain_db);
        checks.push(BandDrop {
            band: degree,
            worst_render_psnr,
            loss_db,
            held_out_gain_db,
            dropped,
        });
        if !dropped {
            break;
        }
        degree -= 1;
        with_band = without;
    }
    trainer.sizing.sh_limit = Some(degree);
    checks
}

/// Runs the after-fit sizing the configuration asks for and reports every choice, with what
/// each did to `test_views` ([`TestAudit`]; skipped when empty or when nothing is automatic).
pub fn finalize(
    trainer: &mut Trainer,
    test_views: &[super::TrainView],
) -> anyhow::Result<SizingReport> {
    let cfg = trainer.config.clone();
    let trained_gaussians = trainer.params.len();
    let trained_degree = trainer.sh_degree_at(trainer.iteration.max(1));
    let auto_gaussians = cfg.model.max_gaussians.is_auto();
    let audit = !test_views.is_empty() && (auto_gaussians || cfg.sizing.auto_sh);
    let mut seconds = AfterFitSeconds::default();
    let clock = std::time::Instant::now();
    let trained_psnr = audit.then(|| views_psnr_at(trainer, test_views, trained_degree));
    seconds.audit += clock.elapsed().as_secs_f64();
    let clock = std::time::Instant::now();
    let pruned = if auto_gaussians && cfg.sizing.final_prune {
        final_prune(trainer)?
    } else {
        Pruned {
            count: 0,
            worst_psnr: None,
            loss_db: None,
        }
    };
    seconds.prune = clock.elapsed().as_secs_f64();
    let clock = std::time::Instant::now();
    let test_audit = trained_psnr.map(|trained_psnr| {
        let by_degree: Vec<(u32, f64)> = (0..=trained_degree)
            .rev()
            .map(|d| (d, views_psnr_at(trainer, test_views, d)))
            .collect();
        TestAudit {
            trained_psnr,
            pruned_psnr: by_degree[0].1,
            by_degree,
        }
    });
    seconds.audit += clock.elapsed().as_secs_f64();
    let clock = std::time::Instant::now();
    let drops = if cfg.sizing.auto_sh {
        drop_bands(trainer)
    } else {
        Vec::new()
    };
    seconds.bands = clock.elapsed().as_secs_f64();
    let run = trainer.run_facts();
    let stop = trainer.sizing.stop.clone();
    let reason = match (&stop, cfg.schedule.iterations.is_auto()) {
        (Some(s), true) => format!("stopped at {}: {}", s.iteration, s.reason),
        (None, true) => format!(
            "reached the cap of {} steps before the proxy flattened",
            run.iteration_cap
        ),
        (_, false) => format!("the fixed schedule of {} steps", run.iteration_cap),
    };
    Ok(SizingReport {
        gaussians: GaussianSizing {
            mode: mode(auto_gaussians),
            cap: cfg.gaussian_cap(),
            min_gain_db_per_1k: cfg.sizing.min_gain_db_per_1k,
            growth_stop: trainer.sizing.growth_stop.clone(),
            growth_gains: trainer.sizing.growth_gains.clone(),
            shrink_trials: trainer.sizing.shrink_trials.clone(),
            unscorable_holds: trainer.sizing.unscorable_holds.clone(),
            trained: trained_gaussians,
            pruned: pruned.count,
            written: trainer.params.len(),
            prune_min_psnr: cfg.sizing.prune_min_psnr,
            prune_worst_psnr: pruned.worst_psnr,
            prune_loss_db: pruned.loss_db,
            max_loss_db: cfg.sizing.max_loss_db,
        },
        sh: ShSizing {
            mode: mode(cfg.sizing.auto_sh),
            configured: cfg.model.sh_degree,
            trained: trained_degree,
            written: trainer.sh_degree_at(trainer.iteration.max(1)),
            band_checks: trainer.sizing.band_checks.clone(),
            drops,
            validation_views: trainer
                .validation_views()
                .iter()
                .map(|&v| trainer.views[v].name.clone())
                .collect(),
            sparse_degree: trainer.sparse_sh_ceiling(),
            sh_drop_psnr: cfg.sizing.sh_drop_psnr,
        },
        iterations: IterationSizing {
            mode: mode(cfg.schedule.iterations.is_auto()),
            cap: run.iteration_cap,
            done: trainer.iteration,
            rewound: trainer.sizing.rewound_steps(),
            stop,
            reason,
        },
        window: cfg.sizing.window,
        measurements: trainer.sizing.measurements.clone(),
        test_audit,
        seconds,
    })
}
