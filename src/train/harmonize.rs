//! The harmonisation event of docs/method.md §5 (method `prisplat`): once, at `stages.harmonize_at`,
//! freeze every training view's loss mask, pick geometry-aware supports ([`super::support`]),
//! run the trained LaCT harmonizer on [target, supports…] with the distractor pixels hidden, and
//! keep its output Ĥ as the view's pseudo ground truth for the harmonisation window.
//!
//! Group building follows §5 step 3: images stretched to the harmonizer's S² (Lanczos,
//! intrinsics scaled per axis), masks resized nearest and eroded (15×15 at S = 512, scaled with
//! S), the target is context view 0 with its own masked image and the query is its pose. The
//! output is resized back (bicubic) and clamped; by default it replaces the whole image (code),
//! `composite` keeps the real pixels where the frozen mask is static (D5's option).

use super::harmonize_tune::{GroupInputs, SquareRender, SquareView};
use super::support::{
    SupportConfig, SupportStrategy, distractor_gaussians, relevant_gaussians, select_supports,
    supports_by_strategy, view_fisher,
};
use crate::camera::Camera;
use crate::gaussians::Gaussians;
use crate::harmonizer::{ContextView, Harmonizer, HarmonizerInput};
use crate::scene::images::scale_camera;
use anyhow::{Context, Result};
use burn::tensor::{Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Mask erosion before the harmonizer at S = 512, pixels (docs/method.md §5 step 3).
const EROSION_AT_512: usize = 15;
/// The resolution [`EROSION_AT_512`] refers to.
const REFERENCE_SIZE: usize = 512;
/// Rendered opacity above which the geometry counts as present at a pixel: where a masked
/// pixel has neither a valid warp nor this much opacity, the fitted scene has a hole there and
/// Ĥ (the black background of the render) is not trusted (measured: docs/history/notebook-2026-12.md#first-geometry-prisplat, the first
/// prisplat run with the geometry harmonizer fitted such holes to black).
const FILL_MIN_ALPHA: f32 = 0.5;

/// `[harmonize]`: the harmonisation event of method `prisplat`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HarmonizeConfig {
    /// Harmonizer weights: `"shipped"` (the model compiled into the tool,
    /// [`crate::harmonizer::shipped`]) or the `harmonizer.safetensors` of a `train_harmonizer`
    /// folder.
    pub checkpoint: String,
    /// Views per group including the target (K_min = 8 in the paper; the CPU harmonizers were
    /// trained with 4).
    pub views: usize,
    /// Keep the real pixels where the frozen mask is static (docs/method.md D5 option); `false`
    /// replaces the whole image as the reference code does.
    pub composite: bool,
    /// Iterations over which the harmonised views' loss weight ramps 0.2 → 1 (paper 2 000, CPU
    /// schedule 200; D4).
    pub warmup: usize,
    /// Support selection: τ (ρ must exceed it; 0.3). Sparse captures need less: ρ decays with
    /// exp(−distance / (0.2·E)), so cameras 0.25·E apart already score below 0.3.
    pub min_score: f32,
    /// Support selection: candidates need ρ ≥ this × the best candidate's ρ (0.4).
    pub relative_score: f32,
    /// Support selection: τ_min on the distractor Fisher density (0.1).
    pub min_distractor_fisher: f32,
    /// Where the harmonizer runs: `auto` (the CPU backend on a CPU Vulkan driver, as the mask
    /// backbone), `train` or `cpu`.
    pub device: crate::mask::config::FeatureDevice,
    /// The checkpoint is geometry-conditioned (issue 15: the event renders colour and depth of
    /// the target and supports from the current Gaussians and the harmonizer fills the mask
    /// over the warp prior; real pixels outside the mask). `false` = a pure LaCT checkpoint.
    /// A checkpoint of the other kind is refused before training starts.
    pub geometry: bool,
    /// Diagnostic (docs/history/notebook-2026-12.md#what-limits-prisplat): a folder of clean training images
    /// under the views' file names at training resolution (a benchmark's `clean/`). When set, the event skips the
    /// harmonizer and fills every selected view's mask with its clean image — a perfect
    /// harmonizer — so the schedule's share of a result can be told from the harmonizer's.
    /// Empty (the default) runs the harmonizer.
    pub oracle_dir: String,
    /// Geometry models: pieces of evidence (valid warps, the render where opaque) a masked
    /// pixel needs for Ĥ to supervise it in the window (1 = any evidence; pixels without
    /// enough are left out, as in mask-only).
    pub fill_min_agreeing: usize,
    /// Geometry models: the largest spread (RMS std over channels, in [0,1] colour units) of
    /// that evidence for Ĥ to supervise the pixel (`GeometryInput::confident_pixels`).
    pub fill_max_spread: f32,
    /// Geometry models: Gaussians for which a single view's masked pixels hold more than this
    /// share of their Fisher weight over all training views are left out of the event's
    /// renders and warps ([`distractor_gaussians`]: the floaters fitted to one view's
    /// distractors before the mask formed). `1` keeps every Gaussian. The fit keeps them.
    pub floater_share: f32,
    /// Geometry models: a view whose supervised share of masked pixels (`fill`) is below this
    /// is not harmonised and keeps mask-only supervision (the MLP goes on learning from it, no
    /// frozen mask); 0 harmonises every view that has supports.
    pub min_fill_share: f32,
    /// How supports are chosen for the targets the Fisher selection harmonises: `fisher` (the
    /// method), `distance` (nearest cameras) or `random` — the support-selection ablation.
    pub selection: SupportStrategy,
    /// Geometry models: steps of fine-tuning on the scene at the event before the fill
    /// ([`super::harmonize_tune`]: random masks over the frozen masks' static pixels of the
    /// event's own groups); 0 fills with the offline model as it is.
    pub tune_steps: usize,
    /// Learning rate of that fine-tuning (AdamW).
    pub tune_lr: f64,
    /// Weight of its loss inside the random mask beside the loss over every static pixel.
    pub tune_masked_weight: f32,
    /// Its examples replace the target's render inside each random mask by a flat colour
    /// ([`super::harmonize_tune::TuneExample::new`]).
    pub tune_withhold_render: bool,
    /// Diagnostic (issue 42 §2; [`super::harmonize_scores`]): a folder of clean training images
    /// under the views' file names (a benchmark's `clean/`). When set, the event scores each
    /// of the geometry model's fill candidates inside every harmonised view's mask against them
    /// at S and logs it. Empty (the default): no scoring.
    pub score_dir: String,
}

impl Default for HarmonizeConfig {
    fn default() -> Self {
        let selection = SupportConfig::default();
        Self {
            checkpoint: crate::harmonizer::shipped::SHIPPED.into(),
            views: selection.supports + 1,
            composite: false,
            // Paper 2 000 of 30 000 steps; the CPU schedule's × 0.1 (docs/method.md §1.1).
            warmup: 200,
            min_score: selection.min_score,
            relative_score: selection.relative_score,
            min_distractor_fisher: selection.min_distractor_fisher,
            device: Default::default(),
            geometry: true,
            oracle_dir: String::new(),
            // Measured over the procedural table with the event before the opacity reset
            // (docs/history/notebook-2026-12.md#agreement-gate): 2 / 0.05 against 3 / 0.02 gave +0.29 dB
            // at high, +0.40 dB with exposure jitter, −0.09 dB at medium. (Before that fix,
            // with the event rendering a reset scene, 3 / 0.02 had measured best.)
            fill_min_agreeing: 2,
            fill_max_spread: 0.05,
            floater_share: 0.5,
            min_fill_share: 0.0,
            selection: SupportStrategy::Fisher,
            tune_steps: 0,
            // A tenth of the offline presets' peak rate (configs/harmonizer-tiny.toml, 1e-3).
            tune_lr: 1e-4,
            // The offline presets' `masked_weight`.
            tune_masked_weight: 1.0,
            tune_withhold_render: true,
            score_dir: String::new(),
        }
    }
}

impl HarmonizeConfig {
    /// The selection thresholds of this configuration.
    pub fn selection(&self) -> SupportConfig {
        SupportConfig {
            min_score: self.min_score,
            relative_score: self.relative_score,
            min_distractor_fisher: self.min_distractor_fisher,
            supports: self.views.saturating_sub(1),
            ..SupportConfig::default()
        }
    }
}

/// Loss weight of a harmonised view at 1-based iteration `it` (docs/method.md §5):
/// `min(1, 0.2 + 0.8·(it − harmonize_at)/warmup)`.
pub fn loss_weight(it: usize, harmonize_at: usize, warmup: usize) -> f32 {
    let progress = it.saturating_sub(harmonize_at) as f32 / warmup.max(1) as f32;
    (0.2 + 0.8 * progress).min(1.0)
}

/// A loaded harmonizer and where it runs.
pub struct HarmonizerRunner {
    /// The model (no gradients).
    pub(super) model: Harmonizer,
    /// Where it runs.
    pub(super) device: Device,
    /// `harmonize.checkpoint`: what [`Self::trainable_copy`] loads again.
    checkpoint: String,
}

/// The harmonizer of `checkpoint` (`"shipped"` or a path) on `device`.
fn load_model(checkpoint: &str, device: &Device) -> Result<Harmonizer> {
    let (model, _) = if checkpoint == crate::harmonizer::shipped::SHIPPED {
        crate::harmonizer::shipped::load(device)?
    } else {
        let path = Path::new(checkpoint);
        anyhow::ensure!(
            path.is_file(),
            "harmonize.checkpoint = {} does not exist (leave it at \"{}\" for the shipped \
             harmonizer, or train one with `cargo run --release --example train_harmonizer \
             -- --config configs/harmonizer-tiny.toml --out DIR` and pass \
             DIR/harmonizer.safetensors)",
            path.display(),
            crate::harmonizer::shipped::SHIPPED
        );
        crate::harmonizer::checkpoint::load(path, device)
            .with_context(|| format!("loading harmonize.checkpoint {}", path.display()))?
    };
    Ok(model)
}

impl HarmonizerRunner {
    /// Loads `config.checkpoint` for a fit on `train_device`.
    pub fn load(config: &HarmonizeConfig, train_device: &Device) -> Result<Self> {
        let device = config.device.resolve(train_device);
        let model = load_model(&config.checkpoint, &device)?;
        let path = Path::new(&config.checkpoint);
        let kind = |geometry: bool| {
            if geometry {
                "geometry-conditioned (geometry = true)"
            } else {
                "a pure LaCT (geometry = false)"
            }
        };
        anyhow::ensure!(
            model.is_geometry() == config.geometry,
            "harmonize.checkpoint {} is {}, but harmonize.geometry = {} expects {}: set \
             harmonize.geometry = {} or pass a checkpoint of the other kind",
            path.display(),
            kind(model.is_geometry()),
            config.geometry,
            kind(config.geometry),
            model.is_geometry()
        );
        Ok(Self {
            model,
            device,
            checkpoint: config.checkpoint.clone(),
        })
    }

    /// The same weights loaded again on the autodiff form of the runner's device (the
    /// event's fine-tuning, [`super::harmonize_tune`]).
    pub(super) fn trainable_copy(&self) -> Result<(Harmonizer, Device)> {
        let device = self.device.clone().autodiff();
        Ok((load_model(&self.checkpoint, &device)?, device))
    }

    /// The harmonizer's square input size S.
    pub fn image_size(&self) -> usize {
        self.model.image_size()
    }
}

/// A harmonised training view.
#[derive(Clone, Debug)]
pub struct HarmonizedView {
    /// `[H,W,3]` pseudo ground truth Ĥ at training resolution.
    pub image: Tensor<3>,
    /// `[H,W]` the loss mask S^{10k} frozen at the event (1 = static).
    pub frozen_mask: Tensor<2>,
    /// Supports used (training-view indices, descending score).
    pub supports: Vec<usize>,
    /// `[H,W]` 1 where Ĥ is trusted: every static pixel, and the masked pixels whose evidence
    /// agrees (`harmonize.fill_min_agreeing` pieces — valid warps, the render where its opacity
    /// is ≥ [`FILL_MIN_ALPHA`] — within `harmonize.fill_max_spread`); the harmonisation
    /// window's loss skips the others. `None` (pure LaCT, the oracle): every pixel.
    pub fill: Option<Tensor<2>>,
    /// `[S, S·(K+4), 3]` what the event saw and made, at the harmonizer's S (geometry models):
    /// target with its mask blacked out | mask (white = distractor) | each support with its
    /// mask blacked out | warp prior | Ĥ. Report only: not checkpointed (`None` after resume).
    pub panel: Option<Tensor<3>>,
    /// `[H,W,3]` the geometric prior's fill at training resolution, real pixels outside the
    /// frozen mask (geometry models): what the fill is measured against in reports. Report
    /// only: not checkpointed.
    pub prior: Option<Tensor<3>>,
}

/// One training view as the event sees it.
pub struct EventView<'a> {
    /// View name (its image's file name).
    pub name: &'a str,
    /// Camera at training resolution.
    pub camera: &'a Camera,
    /// `[H,W,3]` training image (a device handle; a host-stored view uploads it for the event).
    pub image: Tensor<3>,
    /// `[H,W]` frozen loss mask (1 = static).
    pub static_mask: Tensor<2>,
}

/// What the event did besides Ĥ: why views were not harmonised, and what it left out.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct EventSummary {
    /// Views whose frozen mask has no masked pixel.
    pub unmasked: usize,
    /// Views with masked pixels but no relevant Gaussian (none with `Q > τ_min` centred on them).
    pub no_relevant_gaussians: usize,
    /// Views with fewer passing supports than `views − 1`.
    pub too_few_supports: usize,
    /// Views whose supervised share of masked pixels was below `harmonize.min_fill_share`.
    pub low_fill: usize,
    /// Gaussians left out of the event's renders as distractor floaters
    /// (`harmonize.floater_share`).
    pub floaters: usize,
    /// The fine-tuning before the fill (`harmonize.tune_steps` > 0, geometry models).
    pub tuning: Option<super::harmonize_tune::TuneReport>,
    /// The fill candidates inside the masks against the clean images (`harmonize.score_dir`).
    pub candidates: Option<super::harmonize_scores::CandidateScores>,
}

/// Runs the event over `views`: one entry per view, `None` for views without masked pixels or
/// with too few supports (they keep masked supervision; counted in [`EventSummary`]). `sh_degree` is
/// the active degree, `extent` the scene extent E, `seed` that of the fine-tuning's random masks
/// (`harmonize.tune_steps`).
pub fn harmonize_views(
    runner: &HarmonizerRunner,
    gaussians: &Gaussians,
    views: &[EventView],
    sh_degree: u32,
    extent: f32,
    config: &HarmonizeConfig,
    seed: u64,
) -> Result<(Vec<Option<HarmonizedView>>, EventSummary)> {
    let mut summary = EventSummary::default();
    let fishers: Vec<_> = views
        .iter()
        .map(|v| view_fisher(gaussians, v.camera, v.static_mask.clone(), sh_degree))
        .collect();
    // The scene a geometry event renders: without the floaters (the fit keeps them).
    let floaters = distractor_gaussians(&fishers, config.floater_share);
    if runner.model.is_geometry() {
        summary.floaters = floaters.iter().filter(|&&f| f).count();
    }
    let s = runner.image_size();
    let mut event = Event {
        model: runner.model.clone(),
        device: runner.device.clone(),
        views,
        scene: if summary.floaters == 0 {
            gaussians.clone()
        } else {
            without_floaters(gaussians, &floaters)
        },
        cameras: views.iter().map(|v| v.camera.clone()).collect(),
        host_masks: views.iter().map(|v| host(v.static_mask.clone())).collect(),
        fishers,
        size: s,
        erosion: odd_at_least_1(EROSION_AT_512 * s / REFERENCE_SIZE),
        sh_degree,
        extent,
        config,
        scores: std::cell::RefCell::new(
            (!config.score_dir.is_empty()).then(super::harmonize_scores::CandidateScores::default),
        ),
    };
    let plans: Vec<Plan> = (0..views.len())
        .map(|t| event.plan(t))
        .collect::<Result<_>>()?;
    if event.model.is_geometry() && config.tune_steps > 0 && config.oracle_dir.is_empty() {
        let groups: Vec<GroupInputs> = plans
            .iter()
            .filter_map(|p| match p {
                Plan::Fill { inputs, .. } => inputs.clone(),
                Plan::Skip(_) => None,
            })
            .collect();
        // Nothing to tune on when no view has a fill to make (the event harmonises nothing).
        if !groups.is_empty() {
            let (trainable, device) = runner.trainable_copy()?;
            let settings = super::harmonize_tune::TuneSettings {
                steps: config.tune_steps,
                lr: config.tune_lr,
                masked_weight: config.tune_masked_weight,
                seed,
                withhold_render: config.tune_withhold_render,
            };
            let (tuned, report) =
                super::harmonize_tune::tune(trainable, &device, &groups, &settings)?;
            event.model = tuned;
            summary.tuning = Some(report);
        }
    }
    let mut out = Vec::with_capacity(views.len());
    for (t, plan) in plans.into_iter().enumerate() {
        out.push(match event.fill(t, plan)? {
            ViewOutcome::Harmonized(h) => Some(*h),
            ViewOutcome::Unmasked => {
                summary.unmasked += 1;
                None
            }
            ViewOutcome::NoRelevantGaussians => {
                summary.no_relevant_gaussians += 1;
                None
            }
            ViewOutcome::TooFewSupports => {
                summary.too_few_supports += 1;
                None
            }
            ViewOutcome::LowFill => {
                summary.low_fill += 1;
                None
            }
        });
    }
    summary.candidates = event.scores.into_inner();
    Ok((out, summary))
}

/// `gaussians` without the rows `floaters` marks.
fn without_floaters(gaussians: &Gaussians, floaters: &[bool]) -> Gaussians {
    let keep: Vec<i64> = (0..floaters.len() as i64)
        .filter(|&k| !floaters[k as usize])
        .collect();
    let n = keep.len();
    let rows = Tensor::<1, burn::tensor::Int>::from_data(
        TensorData::new(keep, [n]),
        &gaussians.means.val().device(),
    );
    crate::gaussians::GaussianTensors::from_module(gaussians)
        .select_rows(&rows)
        .to_module()
}

/// What the event did with one view.
enum ViewOutcome {
    /// Harmonised.
    Harmonized(Box<HarmonizedView>),
    /// Its frozen mask has no masked pixel.
    Unmasked,
    /// No Gaussian relevant to its masked pixels.
    NoRelevantGaussians,
    /// Too few supports passed the selection.
    TooFewSupports,
    /// The supervised share of its masked pixels is below `harmonize.min_fill_share`.
    LowFill,
}

/// A geometry model's fill of one view.
struct GeometryFill {
    /// `[H,W,3]` Ĥ, real pixels outside the frozen mask.
    image: Tensor<3>,
    /// `[H,W]` the pixels Ĥ is trusted on (every static pixel among them).
    fill: Tensor<2>,
    /// The event's panel ([`HarmonizedView::panel`]).
    panel: Tensor<3>,
    /// `[H,W,3]` the geometric prior's fill, real pixels outside the frozen mask.
    prior: Tensor<3>,
}

/// What the event will do with one view once every view is planned.
enum Plan {
    /// Nothing: why.
    Skip(ViewOutcome),
    /// Fill from these supports (descending score); geometry models carry the group's inputs
    /// at S (the fine-tuning trains on them, the fill reuses them).
    Fill {
        /// Training-view indices of the supports.
        supports: Vec<usize>,
        /// The target and supports at S with the event's renders (geometry models).
        inputs: Option<GroupInputs>,
    },
}

/// One event's inputs, shared by its views.
struct Event<'a> {
    /// The harmonizer (fine-tuned on the scene when `harmonize.tune_steps` > 0).
    model: Harmonizer,
    /// Where it runs.
    device: Device,
    /// Every training view with its frozen mask.
    views: &'a [EventView<'a>],
    /// The scene a geometry event renders (the floaters left out).
    scene: Gaussians,
    /// The views' cameras.
    cameras: Vec<Camera>,
    /// `[H·W]` frozen masks on the host.
    host_masks: Vec<Vec<f32>>,
    /// Per-view Fisher scores of the Gaussians ([`view_fisher`]).
    fishers: Vec<super::support::ViewFisher>,
    /// The harmonizer's square input size S.
    size: usize,
    /// Erosion of the masks at S (odd, pixels).
    erosion: usize,
    /// The active SH degree.
    sh_degree: u32,
    /// Scene extent E.
    extent: f32,
    /// `[harmonize]`.
    config: &'a HarmonizeConfig,
    /// The candidates' scores so far (`harmonize.score_dir` set).
    scores: std::cell::RefCell<Option<super::harmonize_scores::CandidateScores>>,
}

impl Event<'_> {
    /// Whether and from which supports view `t` is filled; with a geometry model the group's
    /// inputs at S.
    fn plan(&self, t: usize) -> Result<Plan> {
        if self.host_masks[t].iter().all(|&m| m >= 0.5) {
            return Ok(Plan::Skip(ViewOutcome::Unmasked));
        }
        let selection = self.config.selection();
        if relevant_gaussians(&self.fishers[t], &selection).is_empty() {
            return Ok(Plan::Skip(ViewOutcome::NoRelevantGaussians));
        }
        let (cameras, extent) = (&self.cameras, self.extent);
        let supports = select_supports(t, &self.fishers, cameras, extent, &selection);
        let supports = supports_by_strategy(
            self.config.selection,
            t,
            supports,
            cameras,
            extent,
            &selection,
        );
        if supports.is_empty() {
            return Ok(Plan::Skip(ViewOutcome::TooFewSupports));
        }
        let supports: Vec<usize> = supports.iter().map(|s| s.view).collect();
        let geometry = self.model.is_geometry() && self.config.oracle_dir.is_empty();
        let inputs = geometry.then(|| {
            let group: Vec<usize> = std::iter::once(t).chain(supports.clone()).collect();
            self.group_inputs(&group)
        });
        Ok(Plan::Fill { supports, inputs })
    }

    /// Fills view `t` as `plan` says.
    fn fill(&self, t: usize, plan: Plan) -> Result<ViewOutcome> {
        let (supports, inputs) = match plan {
            Plan::Skip(outcome) => return Ok(outcome),
            Plan::Fill { supports, inputs } => (supports, inputs),
        };
        let view = &self.views[t];
        let harmonized = |image, fill, panel, prior| {
            Ok(ViewOutcome::Harmonized(Box::new(HarmonizedView {
                image,
                frozen_mask: view.static_mask.clone(),
                supports: supports.clone(),
                fill,
                panel,
                prior,
            })))
        };
        if !self.config.oracle_dir.is_empty() {
            let clean = oracle_image(Path::new(&self.config.oracle_dir), view)?;
            let keep = view.static_mask.clone().unsqueeze_dim::<3>(2);
            let image = view.image.clone() * keep.clone() + clean * keep.neg().add_scalar(1.0);
            return harmonized(image, None, None, None);
        }
        if let Some(inputs) = inputs {
            return match self.geometry_fill(t, &inputs)? {
                Some(g) => harmonized(g.image, Some(g.fill), Some(g.panel), Some(g.prior)),
                None => Ok(ViewOutcome::LowFill),
            };
        }
        let s = self.size;
        let context = std::iter::once(t)
            .chain(supports.iter().copied())
            .map(|i| {
                let square = self.square(i);
                ContextView {
                    camera: square.camera,
                    rgb: square.rgb,
                    static_mask: square.mask,
                }
            })
            .collect();
        let input = HarmonizerInput {
            context,
            queries: vec![scale_camera(view.camera, s as u32, s as u32)],
        };
        let predicted = host(self.model.forward(&input, &self.device)?);
        let image = back_to_training_resolution(predicted, s, view, self.config.composite);
        harmonized(image, None, None, None)
    }

    /// The views of `group` (target first) at S with the event's renders of colour, depth and
    /// opacity.
    fn group_inputs(&self, group: &[usize]) -> GroupInputs {
        let squares: Vec<SquareView> = group.iter().map(|&i| self.square(i)).collect();
        let options = crate::render::RenderOptions {
            sh_degree: self.sh_degree,
            ..Default::default()
        };
        let renders = squares
            .iter()
            .map(|square| {
                let out = crate::render::render(&self.scene, &square.camera, &options);
                SquareRender {
                    rgb: host(out.rgb),
                    depth: host(out.depth),
                    alpha: host(out.alpha),
                }
            })
            .collect();
        GroupInputs { squares, renders }
    }

    /// View `i` at the harmonizer's S×S: camera, `[S·S·3]` image, `[S·S]` eroded frozen mask.
    fn square(&self, i: usize) -> SquareView {
        let (c, s) = (&self.cameras[i], self.size);
        let (w, h) = (c.width, c.height);
        let mask = resize_nearest(&self.host_masks[i], w as usize, h as usize, s);
        let mask = host(crate::mask::erode(
            Tensor::from_data(TensorData::new(mask, [s, s]), &self.device),
            self.erosion,
        ));
        let rgb = resize_rgb(
            host(self.views[i].image.clone()),
            w,
            h,
            s as u32,
            s as u32,
            image::imageops::FilterType::Lanczos3,
        );
        SquareView {
            camera: scale_camera(c, s as u32, s as u32),
            rgb,
            mask,
        }
    }

    /// The geometry harmonizer's fill of view `t` from its group's `inputs`; `None` when the
    /// trusted share of the masked pixels is below `harmonize.min_fill_share`.
    fn geometry_fill(&self, t: usize, inputs: &GroupInputs) -> Result<Option<GeometryFill>> {
        let (view, s) = (&self.views[t], self.size);
        let input = inputs.input(&inputs.squares[0].mask)?;
        let target_alpha = &inputs.renders[0].alpha;
        let predicted = host(self.model.forward_geometry(&input, &self.device)?);
        // Real pixels outside the mask (the geometry model's output is a fill, not a view).
        let image = back_to_training_resolution(predicted.clone(), s, view, true);
        let prior = back_to_training_resolution(input.prior_composited(), s, view, true);
        let panel = event_panel(
            &input,
            &inputs.squares,
            predicted.clone(),
            s,
            &view.image.device(),
        );
        let fillable = input.confident_pixels(
            target_alpha,
            FILL_MIN_ALPHA,
            self.config.fill_min_agreeing,
            self.config.fill_max_spread,
        );
        let (w, h) = (view.camera.width as usize, view.camera.height as usize);
        let fill = resize_nearest_rect(&fillable, s, s, w, h);
        if fill_share(&fill, &self.host_masks[t]) < self.config.min_fill_share {
            return Ok(None);
        }
        if let Some(scores) = self.scores.borrow_mut().as_mut() {
            let clean = clean_image(
                Path::new(&self.config.score_dir),
                view.name,
                view.camera.width,
                view.camera.height,
            )
            .context("harmonize.score_dir")?;
            let (w, h) = (view.camera.width, view.camera.height);
            let clean = resize_rgb(
                clean,
                w,
                h,
                s as u32,
                s as u32,
                image::imageops::FilterType::Lanczos3,
            );
            scores.add(&input, &predicted, &clean, &inputs.squares[0].mask);
        }
        // Static pixels of the frozen mask are always trusted (real pixels there).
        let fill = Tensor::<2>::from_data(TensorData::new(fill, [h, w]), &view.image.device())
            .max_pair(view.static_mask.clone());
        Ok(Some(GeometryFill {
            image,
            fill,
            panel,
            prior,
        }))
    }
}

/// Share of the masked pixels of `static_mask` (`< 0.5`) that `fill` (`≥ 0.5`) supervises;
/// 0 without masked pixels. Both at training resolution, `[H·W]`.
fn fill_share(fill: &[f32], static_mask: &[f32]) -> f32 {
    let (mut masked, mut filled) = (0usize, 0usize);
    for (&f, &m) in fill.iter().zip(static_mask) {
        if m < 0.5 {
            masked += 1;
            filled += usize::from(f >= 0.5);
        }
    }
    if masked == 0 {
        0.0
    } else {
        filled as f32 / masked as f32
    }
}

/// The clean image `dir/NAME.png` of `view` (`harmonize.oracle_dir`), `[H,W,3]` in [0,1];
/// errors name the file when it is missing, unreadable or not the view's size.
fn oracle_image(dir: &Path, view: &EventView) -> Result<Tensor<3>> {
    let (w, h) = (view.camera.width, view.camera.height);
    let rgb = clean_image(dir, view.name, w, h).context("harmonize.oracle_dir")?;
    Ok(Tensor::<3>::from_data(
        TensorData::new(rgb, [h as usize, w as usize, 3]),
        &view.image.device(),
    ))
}

/// The clean image of training view `name` in `dir` (a benchmark's `clean/`), `[H][W][3]` in
/// [0,1]: the file is `name`'s file name (view names are image file names, `train_000.png`,
/// possibly under a folder, `images/0001.png`), or `name.png` for a bare stem. A clean image
/// at the photo's size of a view fitted at a lower resolution (`--downscale`) is shrunk as the
/// photos are ([`crate::scene::images::load_view`]: triangle filter; the clean images are
/// taken as pinhole, as the benchmark writes them).
/// Errors name the file when it is missing, unreadable, smaller than `width × height` or of
/// another aspect ratio.
pub fn clean_image(dir: &Path, name: &str, width: u32, height: u32) -> Result<Vec<f32>> {
    // View names may carry the folder of their photo (`images/0001.png` in a transforms.json);
    // the benchmark writes `clean/` flat, under the file names.
    let file = Path::new(name)
        .file_name()
        .map_or(name.into(), |f| f.to_string_lossy());
    let path = if Path::new(file.as_ref()).extension().is_some() {
        dir.join(file.as_ref())
    } else {
        dir.join(format!("{file}.png"))
    };
    let (rgb, w, h) = crate::scene::images::read_rgb(&path)?;
    if (w, h) == (width, height) {
        return Ok(rgb);
    }
    // The same rounding as `Resolution::target_size`: a downscale by w / width must give height.
    let factor = w as f32 / width as f32;
    let same_shape = (h as f32 / factor).round() as u32 == height;
    anyhow::ensure!(
        w > width && same_shape,
        "{} is {w}x{h}, view {name} trains at {width}x{height} (not a downscale of it)",
        path.display()
    );
    Ok(resize_rgb(
        rgb,
        w,
        h,
        width,
        height,
        image::imageops::FilterType::Triangle,
    ))
}

/// A harmonizer output `[S][S][3]` resized (Catmull–Rom) to `view`'s training resolution and
/// clamped; with `composite`, the real pixels where the view's frozen mask is static.
fn back_to_training_resolution(
    predicted: Vec<f32>,
    s: usize,
    view: &EventView,
    composite: bool,
) -> Tensor<3> {
    let (w, h) = (view.camera.width, view.camera.height);
    let mut image = resize_rgb(
        predicted,
        s as u32,
        s as u32,
        w,
        h,
        image::imageops::FilterType::CatmullRom,
    );
    image.iter_mut().for_each(|v| *v = v.clamp(0.0, 1.0));
    let device = view.image.device();
    let image =
        Tensor::<3>::from_data(TensorData::new(image, [h as usize, w as usize, 3]), &device);
    if !composite {
        return image;
    }
    let keep = view.static_mask.clone().unsqueeze_dim::<3>(2);
    view.image.clone() * keep.clone() + image * keep.neg().add_scalar(1.0)
}

/// The report panel of one geometry harmonisation at S: target with its mask blacked out |
/// mask (white = distractor) | each support with its mask blacked out | warp prior | Ĥ.
fn event_panel(
    input: &crate::harmonizer::GeometryInput,
    squares: &[SquareView],
    predicted: Vec<f32>,
    s: usize,
    device: &Device,
) -> Tensor<3> {
    let mut strips: Vec<Vec<f32>> = vec![
        input.target_rgb.clone(),
        squares[0].mask.iter().flat_map(|&m| [1.0 - m; 3]).collect(),
    ];
    for square in &squares[1..] {
        strips.push(crate::harmonizer::warp::composite(
            &square.rgb,
            &square.mask,
            &vec![0.0; square.rgb.len()],
        ));
    }
    strips.push(input.prior_composited());
    strips.push(predicted);
    Tensor::cat(
        strips
            .into_iter()
            .map(|v| Tensor::<3>::from_data(TensorData::new(v, [s, s, 3]), device))
            .collect(),
        1,
    )
}

fn host<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec()
        .expect("f32 tensor")
}

/// The smallest odd number ≥ `n` (at least 1): a min-filter window with a centre pixel.
fn odd_at_least_1(n: usize) -> usize {
    n.max(1) | 1
}

/// `[h][w]` values resized to `[s][s]` by nearest neighbour (pixel centres).
fn resize_nearest(values: &[f32], w: usize, h: usize, s: usize) -> Vec<f32> {
    resize_nearest_rect(values, w, h, s, s)
}

/// `[h][w]` values resized to `[nh][nw]` by nearest neighbour (pixel centres).
fn resize_nearest_rect(values: &[f32], w: usize, h: usize, nw: usize, nh: usize) -> Vec<f32> {
    (0..nw * nh)
        .map(|p| {
            let (x, y) = (p % nw, p / nw);
            let sx = ((x as f32 + 0.5) * w as f32 / nw as f32) as usize;
            let sy = ((y as f32 + 0.5) * h as f32 / nh as f32) as usize;
            values[sy.min(h - 1) * w + sx.min(w - 1)]
        })
        .collect()
}

/// `[h][w][3]` RGB resized (stretched) to `[nh][nw][3]` with `filter`.
fn resize_rgb(
    rgb: Vec<f32>,
    w: u32,
    h: u32,
    nw: u32,
    nh: u32,
    filter: image::imageops::FilterType,
) -> Vec<f32> {
    let buffer = image::Rgb32FImage::from_raw(w, h, rgb).expect("buffer matches its size");
    image::imageops::resize(&buffer, nw, nh, filter).into_raw()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_oracle_image_is_read_by_view_name_and_checked() {
        let device = crate::device::cpu_device();
        let dir = std::env::temp_dir().join(format!("prisplat_oracle_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let camera =
            crate::synthetic::look_at(glam::Vec3::new(0.0, 0.0, -3.0), glam::Vec3::ZERO, 4, 2, 4.0);
        let image = Tensor::<3>::zeros([2, 4, 3], &device);
        let view = |name| EventView {
            name,
            camera: &camera,
            image: image.clone(),
            static_mask: Tensor::ones([2, 4], &device),
        };
        let mut png = image::RgbImage::new(4, 2);
        png.put_pixel(1, 0, image::Rgb([255, 0, 0]));
        png.save(dir.join("a.png")).unwrap();
        image::RgbImage::new(3, 2)
            .save(dir.join("small.png"))
            .unwrap();
        let read = host(oracle_image(&dir, &view("a.png")).unwrap());
        assert_eq!(&read[3..6], &[1.0, 0.0, 0.0]);
        assert_eq!(
            host(oracle_image(&dir, &view("a")).unwrap()),
            read,
            "bare stem"
        );
        let missing = format!("{:#}", oracle_image(&dir, &view("b.png")).unwrap_err());
        assert!(missing.contains("b.png"), "{missing}");
        let wrong = format!("{:#}", oracle_image(&dir, &view("small.png")).unwrap_err());
        assert!(
            wrong.contains("small.png") && wrong.contains("3x2"),
            "{wrong}"
        );
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_clean_photo_of_a_downscaled_view_is_shrunk_like_the_photos() {
        let dir = std::env::temp_dir().join(format!("prisplat_clean_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // 8×4 photo: left half white, right half black; the view trains at 4×2.
        let mut png = image::RgbImage::new(8, 4);
        for y in 0..4 {
            for x in 0..4 {
                png.put_pixel(x, y, image::Rgb([255, 255, 255]));
            }
        }
        png.save(dir.join("p.png")).unwrap();
        let rgb = clean_image(&dir, "p.png", 4, 2).unwrap();
        assert_eq!(rgb.len(), 4 * 2 * 3);
        let under_folder = clean_image(&dir, "images/p.png", 4, 2).unwrap();
        assert_eq!(under_folder, rgb, "a view name with its photo's folder");
        assert!(rgb[0] > 0.99 && rgb[3 * 3] < 0.01, "{rgb:?}");
        let other = format!("{:#}", clean_image(&dir, "p.png", 4, 4).unwrap_err());
        assert!(other.contains("p.png") && other.contains("8x4"), "{other}");
        let larger = format!("{:#}", clean_image(&dir, "p.png", 16, 8).unwrap_err());
        assert!(larger.contains("not a downscale"), "{larger}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn the_loss_weight_ramps_from_0_2_to_1_over_the_warm_up() {
        assert_eq!(loss_weight(100, 100, 50), 0.2);
        assert!((loss_weight(125, 100, 50) - 0.6).abs() < 1e-6);
        assert_eq!(loss_weight(150, 100, 50), 1.0);
        assert_eq!(loss_weight(400, 100, 50), 1.0);
    }

    #[test]
    fn erosion_scales_with_the_harmonizer_size_and_stays_odd() {
        assert_eq!(odd_at_least_1(EROSION_AT_512 * 512 / REFERENCE_SIZE), 15);
        assert_eq!(odd_at_least_1(EROSION_AT_512 * 128 / REFERENCE_SIZE), 3);
        assert_eq!(odd_at_least_1(0), 1);
    }

    #[test]
    fn nearest_resize_keeps_blocks() {
        let values = vec![0.0, 1.0, 2.0, 3.0]; // 2×2
        let out = resize_nearest(&values, 2, 2, 4);
        assert_eq!(
            out,
            vec![
                0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 1.0, 1.0, 2.0, 2.0, 3.0, 3.0, 2.0, 2.0, 3.0, 3.0
            ]
        );
    }
}
