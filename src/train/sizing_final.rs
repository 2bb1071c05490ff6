//! What the automatic sizing does after the last step ([`super::sizing`]): prune the Gaussians
//! that contribute least, as many as keep every training render within `sizing.prune_min_psnr`
//! of the unpruned one, the training views' PSNR against their photos within
//! `sizing.max_loss_db`, and — on captures with validation views — the held-out static pixels'
//! PSNR within what the pruned Gaussians bought ([`super::held_out`]); and drop the SH bands
//! whose removal gives back, on the held-out static pixels, at most `sizing.max_drop_share` of
//! what the band bought and at most `max_loss_db` — or, where no held-out view can judge,
//! that change no training render by more than `sizing.sh_drop_psnr` (costing at most
//! `max_loss_db`). A prune the held-out evidence cannot judge (too few static pixels,
//! `sizing.min_static_share`) is not taken. The bounds are checked by rendering the views, so they hold by construction, not by
//! a model of the error. When the run has test views, what each step did to them is measured
//! and reported ([`TestAudit`]), never used.

use super::held_out::HeldOutPixels;
use super::sizing::{
    BandCheck, GrowthStop, Measurement, StopDecision, largest_acceptable, prune_order,
    psnr_difference,
};
use super::trainer::Trainer;
use crate::gaussians::GaussianTensors;
use crate::render::{RenderOptions, render_tensors};
use anyhow::Context;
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
    /// Mean PSNR the prune lost on the validation views' static pixels, dB (`None`: no prune,
    /// or no validation views to read).
    #[serde(default)]
    pub prune_held_out_loss_db: Option<f64>,
    /// The bound of that loss for the Gaussians pruned: `min(max_loss_db, max_drop_share ·
    /// min_gain_db_per_1k · pruned / 1 000)`, dB.
    #[serde(default)]
    pub prune_allowed_loss_db: Option<f64>,
    /// Share of the validation views' pixels that were static by the fit's account (`None`:
    /// no validation views); below `sizing.min_static_share` nothing is pruned.
    #[serde(default)]
    pub held_out_static_share: Option<f64>,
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
    /// The SH check views' PSNR against their images with the band minus without it, over
    /// their static pixels ([`super::held_out`]), dB: the validation views' (they trained
    /// with nothing) when there are any, else under `sizing.sh_holdout` the held-out views'
    /// (the bands never trained on them).
    pub held_out_gain_db: Option<f64>,
    /// What the band bought when it was added, dB: its gain at its ramp check, or for a band
    /// never checked there (the top band) its gain on the training views (`loss_db`).
    #[serde(default)]
    pub bought_db: f64,
    /// The most the drop may give back on the held-out static pixels: `min(max_loss_db,
    /// max_drop_share · max(bought_db, sh_min_gain_db))`, dB.
    #[serde(default)]
    pub allowed_loss_db: f64,
    /// Share of the held-out views' pixels that were static (`None`: no held-out views).
    #[serde(default)]
    pub static_share: Option<f64>,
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

/// Renders `[H,W,3]` of views `views` from `gaussians` at SH degree `degree`.
fn renders_of(
    trainer: &Trainer,
    gaussians: &GaussianTensors,
    degree: u32,
    views: &[usize],
) -> Vec<Tensor<3>> {
    let options = after_fit_options(trainer, degree, false);
    views
        .iter()
        .map(|&v| render_tensors(gaussians, &trainer.views[v].camera, &options).rgb)
        .collect()
}

/// The held-out static pixels of `views` for a comparison of `gaussians` at the degrees
/// `degrees` (`None` without views), with each degree's renders of the views.
fn held_out_evidence(
    trainer: &Trainer,
    gaussians: &GaussianTensors,
    degrees: &[u32],
    views: &[usize],
) -> anyhow::Result<Option<(HeldOutPixels, Vec<Vec<Tensor<3>>>)>> {
    if views.is_empty() {
        return Ok(None);
    }
    let renders: Vec<Vec<Tensor<3>>> = degrees
        .iter()
        .map(|&d| renders_of(trainer, gaussians, d, views))
        .collect();
    let references: Vec<&[Tensor<3>]> = renders.iter().map(|r| r.as_slice()).collect();
    let pixels = trainer
        .held_out_static_pixels(views, &references)
        .context("sizing: the held-out views' static pixels")?;
    Ok(Some((pixels, renders)))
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
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Pruned {
    /// Gaussians removed.
    pub count: usize,
    /// Worst training-view PSNR of the pruned vs the unpruned render, dB (`None`: none removed).
    pub worst_psnr: Option<f64>,
    /// Mean training-view PSNR against the photos lost, dB (`None`: none removed).
    pub loss_db: Option<f64>,
    /// Mean PSNR lost on the validation views' static pixels, dB (`None`: none removed, or no
    /// validation views).
    pub held_out_loss_db: Option<f64>,
    /// Its bound for the Gaussians removed, dB ([`allowed_prune_loss`]).
    pub allowed_loss_db: Option<f64>,
    /// Share of the validation views' pixels that were static (`None`: none).
    pub static_share: Option<f64>,
}

/// The most a prune of `count` Gaussians may lose on the held-out static pixels, dB:
/// `max_drop_share` of what they bought when added, priced at the growth threshold
/// (`min_gain_db_per_1k` per 1 000: growth that paid less was undone), and at most
/// `max_loss_db`.
pub fn allowed_prune_loss(config: &super::sizing::SizingConfig, count: usize) -> f64 {
    let bought = config.min_gain_db_per_1k * count as f64 / 1000.0;
    config.max_loss_db.min(config.max_drop_share * bought)
}

/// The most dropping an SH band may lose on the held-out static pixels, dB:
/// `max_drop_share` of what the band bought (`bought_db`, at least `sh_min_gain_db`, the gain
/// that admits a band), and at most `max_loss_db`.
pub fn allowed_band_loss(config: &super::sizing::SizingConfig, bought_db: f64) -> f64 {
    config
        .max_loss_db
        .min(config.max_drop_share * bought_db.max(config.sh_min_gain_db))
}

/// Prunes `trainer`'s Gaussians (see the module docs). The search assumes that a prefix that
/// passes every bound has passing prefixes below it; the held-out bound grows with the count
/// ([`allowed_prune_loss`]), so where that fails the count found is one that passed, not
/// always the largest.
pub fn final_prune(trainer: &mut Trainer) -> anyhow::Result<Pruned> {
    let n = trainer.params.len();
    if n == 0 {
        return Ok(Pruned::default());
    }
    let degree = trainer.sh_degree_at(trainer.iteration.max(1));
    let full = trainer.params.tensors();
    let cfg = trainer.config.sizing.clone();
    // The validation views: no step trained on them (the SH check views held out of the
    // bands still trained every Gaussian).
    // The static pixels are those the whole model explains: a prune only removes, so the
    // pruned model explains no static pixel the whole one misses, beyond noise.
    let validation = trainer.validation_views().to_vec();
    let evidence = held_out_evidence(trainer, &full, &[degree], &validation)?;
    let static_share = evidence.as_ref().map(|(h, _)| h.static_share);
    if evidence
        .as_ref()
        .is_some_and(|(h, _)| !h.enough(cfg.min_static_share))
    {
        // Too few static pixels to tell a harmless prune from a costly one: keep.
        return Ok(Pruned {
            static_share,
            ..Pruned::default()
        });
    }
    let held_out_reference = evidence
        .as_ref()
        .map(|(h, renders)| h.count_psnr(trainer, &renders[0]));
    let held_out = evidence.map(|(h, _)| h);
    let (reference, weight) = renders_and_weights(trainer, &full, degree)?;
    let order = prune_order(&weight, cfg.prune_max_fraction);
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
    let mut found = Pruned::default();
    let mut first_views: Vec<usize> = (0..reference.len()).collect();
    let k = largest_acceptable(order.len(), |k| {
        let rows = super::params::row_index(&keep_without(k), &device);
        let candidate = full.select_rows(&rows);
        // The held-out static pixels first: two views, and the bound that binds first.
        let allowed = allowed_prune_loss(&cfg, k);
        let held_out_loss = match (&held_out, held_out_reference) {
            (Some(h), Some(before)) => {
                let after =
                    h.count_psnr(trainer, &renders_of(trainer, &candidate, degree, &h.views));
                let loss = psnr_difference(before, after);
                // NaN (a broken render) fails the bound.
                if loss.is_nan() || loss > allowed {
                    return false;
                }
                Some(loss)
            }
            _ => None,
        };
        let Some((renders, w)) = renders_within(
            trainer,
            &candidate,
            degree,
            &reference,
            cfg.prune_min_psnr,
            &mut first_views,
        ) else {
            return false;
        };
        let loss = psnr_difference(reference_photo_psnr, photo_psnr(trainer, &renders, &pixels));
        let ok = w >= cfg.prune_min_psnr && loss <= cfg.max_loss_db;
        if ok {
            found = Pruned {
                count: k,
                worst_psnr: Some(w),
                loss_db: Some(loss),
                held_out_loss_db: held_out_loss,
                allowed_loss_db: held_out_loss.map(|_| allowed),
                static_share,
            };
        }
        ok
    });
    if k == 0 {
        return Ok(Pruned {
            static_share,
            ..Pruned::default()
        });
    }
    trainer.params.select_rows(&keep_without(k));
    trainer.stats = super::density::DensityStats::zeros(trainer.params.len(), &device);
    Ok(Pruned { count: k, ..found })
}

/// Drops the top SH bands that carry nothing (see the module docs): lowers the trainer's SH
/// limit. A band goes when its removal gives back at most [`allowed_band_loss`] on the views no
/// band fitted — the validation views, else under `sizing.sh_holdout` the held-out SH check
/// views — over their static pixels ([`super::held_out`]: those the renders with or without
/// the band explain). Where there are none, or too few static pixels
/// (`sizing.min_static_share`), a band goes only when the renders without it stay
/// `sh_drop_psnr` from the renders with it on every training view, costing at most
/// `max_loss_db` against the photos. Returns the checks, top band first.
pub fn drop_bands(trainer: &mut Trainer) -> anyhow::Result<Vec<BandDrop>> {
    let mut degree = trainer.sh_degree_at(trainer.iteration.max(1));
    let tensors = trainer.params.tensors();
    let cfg = trainer.config.sizing.clone();
    let held_out_views = trainer.held_out_views();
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
        // This comparison's static pixels: those the renders with or without the band explain.
        let evidence =
            held_out_evidence(trainer, &tensors, &[degree, degree - 1], &held_out_views)?;
        let held_out_gain_db = evidence.as_ref().map(|(h, renders)| {
            psnr_difference(h.psnr(trainer, &renders[0]), h.psnr(trainer, &renders[1]))
        });
        let static_share = evidence.as_ref().map(|(h, _)| h.static_share);
        // What the band bought when it was added: its last check at the ramp, else (the top
        // band, never checked there) what it buys the views it trained on.
        let bought_db = trainer
            .sizing
            .band_checks
            .iter()
            .rev()
            .find(|c| c.band == degree)
            .map_or(loss_db, |c| c.gain_db);
        let allowed_loss_db = allowed_band_loss(&cfg, bought_db);
        let carries_nothing = worst_render_psnr >= cfg.sh_drop_psnr && loss_db <= cfg.max_loss_db;
        let judged = evidence
            .as_ref()
            .filter(|(h, _)| h.enough(cfg.min_static_share))
            .and(held_out_gain_db);
        // The held-out static pixels decide where they can; the training renders only where
        // no held-out evidence can (a band that carries nothing there).
        let dropped = match judged {
            Some(gain) => gain <= allowed_loss_db,
            None => carries_nothing,
        };
        checks.push(BandDrop {
            band: degree,
            worst_render_psnr,
            loss_db,
            held_out_gain_db,
            bought_db,
            allowed_loss_db,
            static_share,
            dropped,
        });
        if !dropped {
            break;
        }
        degree -= 1;
        with_band = without;
    }
    trainer.sizing.sh_limit = Some(degree);
    Ok(checks)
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
        Pruned::default()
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
        drop_bands(trainer)?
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
            prune_held_out_loss_db: pruned.held_out_loss_db,
            prune_allowed_loss_db: pruned.allowed_loss_db,
            held_out_static_share: pruned.static_share,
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
