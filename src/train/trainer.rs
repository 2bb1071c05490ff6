//! The optimisation loop of vanilla 3DGS: one random training view per step, photometric loss,
//! Adam per parameter group, density control, opacity resets, SH degree ramp, exposure.

use super::config::{DensifyConfig, ExposureMode, TrainConfig};
use super::density::{DensifyReport, DensifyStep, DensityStats, densify_and_prune, reset_opacity};
use super::exposure::Exposure;
use super::harmonize::{self, EventView, HarmonizedView, HarmonizerRunner, harmonize_views};
use super::loss::{masked_photometric_loss, photometric_loss};
use super::params::{GaussianParams, StepRates, gaussian_adam};
use super::profile::StepProfile;
use super::schedule::{linear, log_linear, view_for_iteration};
use super::sizing::{
    BandCheck, Measurement, RunFacts, SizingState, UnpaidGrowth, UpcomingWindows, check_views,
    validation_views,
};
use super::stages::{Method, Stage};
use crate::camera::Camera;
use crate::gaussians::GaussianData;
use crate::mask::mlp::MaskMlpParams;
use crate::mask::reset_recovery::{RecoveryRule, ResetRecovery};
use crate::mask::residual::ResidualHistogram;
use crate::mask::{DistractorMask, Supervision};
use crate::render::{RenderOptions, render_tensors};
use burn::optim::Adam;
use burn::tensor::{Device, Tensor, TensorData, Transaction};
use prisplat_kernels::constants::TILE_SIZE;

/// Under `sizing.sh_holdout` at most one training view in this many is held out of the SH
/// bands' training for the band checks (the bands still learn from the other three quarters).
const SH_HOLDOUT_SHARE: usize = 4;

/// A training view on the device.
#[derive(Clone)]
pub struct TrainView {
    /// View name.
    pub name: String,
    /// Pinhole camera at training resolution.
    pub camera: Camera,
    /// `[H,W,3]` ground truth in [0,1].
    pub image: Tensor<3>,
    /// `[H,W]` in {0, 1}: the pixels the user's own mask lets this view supervise (1 = fit;
    /// [`crate::scene::user_masks`]); `None`: every pixel. Masked methods never un-mask them.
    pub user_mask: Option<Tensor<2>>,
    /// FNV-1a of the image's and the user mask's values (`crate::hash`): what `--resume`
    /// compares so a run never continues on other pixels with the same names and cameras.
    pub content_hash: u64,
}

impl TrainView {
    /// Uploads a host image `[H][W][3]` for `camera`.
    pub fn new(name: &str, camera: Camera, rgb: &[f32], device: &Device) -> Self {
        let (w, h) = (camera.width as usize, camera.height as usize);
        assert_eq!(
            rgb.len(),
            w * h * 3,
            "image of {name} does not match its camera"
        );
        let mut hash = crate::hash::Fnv1a::default();
        hash.write_f32s(rgb);
        Self {
            name: name.to_string(),
            image: crate::gaussians::float_tensor(rgb.to_vec(), [h, w, 3], device),
            camera,
            user_mask: None,
            content_hash: hash.finish(),
        }
    }

    /// A view of an image already on the device (`[H,W,3]` in [0,1]; rendered scenes), read
    /// back once for its [`Self::content_hash`].
    pub fn from_device_image(name: &str, camera: Camera, image: Tensor<3>) -> Self {
        let values = crate::host::to_host(image.clone(), "a view's image")
            .expect("a rendered image reads back");
        let mut hash = crate::hash::Fnv1a::default();
        hash.write_f32s(&values);
        Self {
            name: name.to_string(),
            camera,
            image,
            user_mask: None,
            content_hash: hash.finish(),
        }
    }

    /// This view with the user's mask `[H·W]` (1 = fit, 0 = ignore) uploaded, or without one.
    pub fn with_user_mask(mut self, mask: Option<&[f32]>, device: &Device) -> Self {
        let (w, h) = (self.camera.width as usize, self.camera.height as usize);
        self.user_mask = mask.map(|m| {
            assert_eq!(
                m.len(),
                w * h,
                "mask of {} does not match its camera",
                self.name
            );
            crate::gaussians::float_tensor(m.to_vec(), [h, w], device)
        });
        if let Some(m) = mask {
            let mut hash = crate::hash::Fnv1a::default();
            hash.write(&self.content_hash.to_le_bytes());
            hash.write_f32s(m);
            self.content_hash = hash.finish();
        }
        self
    }

    /// `mask` (`[H,W]`, or every pixel when `None`) with the user's ignored pixels removed.
    pub fn and_user_mask(&self, mask: Option<Tensor<2>>) -> Option<Tensor<2>> {
        match (mask, &self.user_mask) {
            (Some(m), Some(u)) => Some(m * u.clone()),
            (None, Some(u)) => Some(u.clone()),
            (m, None) => m,
        }
    }

    /// [`Self::and_user_mask`] of a mask that exists.
    pub fn masked_by_user(&self, mask: Tensor<2>) -> Tensor<2> {
        match &self.user_mask {
            Some(u) => mask * u.clone(),
            None => mask,
        }
    }
}

/// What one step measured (read back once per step).
#[derive(Clone, Debug, PartialEq)]
pub struct StepResult {
    /// 1-based iteration just completed.
    pub iteration: usize,
    /// Training view index.
    pub view: usize,
    /// Photometric loss.
    pub loss: f32,
    /// PSNR of the (exposure-corrected) render against the training image, dB.
    pub psnr: f32,
    /// Gaussians after the step.
    pub num_gaussians: usize,
    /// Densification done in this step, if any.
    pub densified: Option<DensifyReport>,
    /// Stage of the step.
    pub stage: Stage,
    /// MLP loss when the mask MLP was trained this step.
    pub mask_loss: Option<f32>,
    /// Fraction of the view's pixels the loss mask kept (1 without a mask).
    pub static_fraction: f32,
    /// Gaussians on a pixel's tile list, averaged over the view's pixels (tile intersections
    /// × 256 / pixels): the blends a pixel evaluates before early termination, the rasterizer's
    /// load per pixel, which oversized splats inflate.
    pub blends_per_pixel: f32,
    /// The sizing proxy measurement taken at this step, if any.
    pub measurement: Option<Measurement>,
    /// The SH-band check run after this step, if any (`sizing.auto_sh`).
    pub band_check: Option<BandCheck>,
    /// Set when this step's sizing decision rewound the run ([`UnpaidGrowth::Rewind`]): the
    /// iteration the trainer is back at (its density control done), whose next step comes
    /// next.
    pub rewound_to: Option<usize>,
    /// Set when this step ended a shrink trial ([`super::shrink_trial`]) by putting back the
    /// branch that trained first: the iteration both branches started from. The steps after
    /// it that the caller dropped at that branch's end ([`Self::rewound_to`]) are the model's
    /// again, and the ones since are undone.
    pub restored_branch: Option<usize>,
    /// The harmonisation event, when it ran in this step: harmonised views and the event's
    /// summary, or why it failed (the caller stops the fit).
    pub event: Option<Result<EventOutcome, String>>,
}

/// What the harmonisation event did ([`Trainer::harmonize`], run inside a step).
#[derive(Clone, Debug, PartialEq)]
pub struct EventOutcome {
    /// Training views harmonised.
    pub harmonized: usize,
    /// Why the others were not, and what the event left out.
    pub summary: harmonize::EventSummary,
    /// Wall time of the event, seconds.
    pub seconds: f64,
}

/// What density control does at one iteration.
struct DensityPlan {
    /// Accumulate view-space gradients this step.
    accumulate: bool,
    /// Densify and prune after this step with these settings.
    densify: Option<DensifyConfig>,
    /// Reset opacities after this step.
    reset_opacity: bool,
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
    /// The mask MLP with its Adam state, the residual histogram and the reset-recovery gate
    /// (masked methods).
    pub(super) mask: Option<(MaskMlpParams, ResidualHistogram, ResetRecovery)>,
    /// Harmonised views.
    pub(super) harmonized: Option<Vec<Option<HarmonizedView>>>,
    /// The sizing decisions up to and including the measurement.
    pub(super) sizing: SizingState,
}

/// Vanilla 3DGS training state. Everything needed to continue lives here (see
/// [`super::checkpoint`]), and every random choice is a function of (seed, iteration), so a
/// resumed run repeats the uninterrupted one.
pub struct Trainer {
    /// Configuration.
    pub config: TrainConfig,
    /// Gaussian parameters and Adam moments.
    pub params: GaussianParams,
    /// Densification statistics since the last densification.
    pub stats: DensityStats,
    /// Per-view exposure.
    pub exposure: Exposure,
    /// Completed iterations.
    pub iteration: usize,
    /// Scene extent E (world units).
    pub extent: f32,
    /// The capture's training views, validation views included (indices match the data's).
    pub views: Vec<TrainView>,
    /// Indices of the views the steps train on: all of [`Self::views`] but the validation
    /// views.
    training: Vec<usize>,
    /// Indices of the views left out of all training for the SH decisions
    /// ([`super::sizing::SizingConfig::validation_views`]; empty when none).
    validation: Vec<usize>,
    /// Distractor mask (methods `mask` and `prisplat`).
    pub mask: Option<DistractorMask>,
    /// Harmonised views, one entry per training view, once the harmonisation event ran
    /// (`None` before it, and always for methods other than `prisplat`).
    pub harmonized: Option<Vec<Option<HarmonizedView>>>,
    /// Automatic sizing decisions so far ([`super::sizing`]).
    pub sizing: SizingState,
    /// The harmonizer (method `prisplat`).
    harmonizer: Option<HarmonizerRunner>,
    /// Per-stage time of the steps ([`StepProfile`]; records only with `schedule.profile_steps`).
    pub profile: StepProfile,
    /// The sizing's check-view renders `[H,W,3]` of its last measurement and that
    /// measurement's iteration: the next measurement scores them and its own renders on the
    /// same pixels ([`Measurement::gain_db`]). Not checkpointed.
    pub(super) check_renders: Option<(usize, Vec<Tensor<3>>)>,
    /// The state at the start of the last `sizing.growth_patience` grow windows: what
    /// [`UnpaidGrowth::Rollback`] and [`UnpaidGrowth::Rewind`] restore when their growth did
    /// not pay. Not checkpointed (a resumed run trims instead).
    growth_starts: Vec<KeptState>,
    /// The other branch of the running shrink trial ([`super::shrink_trial`]). Not
    /// checkpointed (a resumed run abandons the trial).
    pub(super) trial: Option<super::shrink_trial::TrialBranch>,
    adam: Adam,
    device: Device,
}

impl Trainer {
    /// A trainer at iteration 0 starting from `init` (SH degree raised to the config's). With
    /// a masked method the mask backbone is loaded and the training images' features cached
    /// (errors: unreadable backbone weights).
    pub fn new(
        config: TrainConfig,
        init: &GaussianData,
        views: Vec<TrainView>,
        extent: f32,
        device: &Device,
    ) -> anyhow::Result<Self> {
        anyhow::ensure!(!views.is_empty(), "training needs at least one view");
        let mask = if config.stages.uses_mask() {
            let images: Vec<_> = views.iter().map(|v| v.image.clone()).collect();
            Some(DistractorMask::new(
                &config.mask,
                &images,
                config.schedule.seed,
                device,
            )?)
        } else {
            None
        };
        let harmonizer = if config.stages.method == Method::Prisplat {
            Some(HarmonizerRunner::load(&config.harmonize, device)?)
        } else {
            None
        };
        let init = with_sh_degree(init, config.model.sh_degree);
        let params = GaussianParams::from_data(&init, device);
        let stats = DensityStats::zeros(params.len(), device);
        let exposure = Exposure::new(config.exposure.mode, views.len(), device);
        let sizing = SizingState::new(
            &config.sizing,
            config.model.sh_degree,
            views.len(),
            config
                .model
                .max_gaussians
                .is_auto()
                .then_some((init.len(), config.gaussian_cap())),
        );
        let profile = StepProfile::new(config.schedule.profile_steps);
        let validation = validation_views(&config.sizing, views.len());
        let training = (0..views.len())
            .filter(|v| !validation.contains(v))
            .collect();
        Ok(Self {
            sizing,
            training,
            validation,
            adam: gaussian_adam(config.lr.adam_epsilon),
            config,
            params,
            stats,
            exposure,
            iteration: 0,
            extent,
            views,
            mask,
            harmonized: None,
            harmonizer,
            profile,
            check_renders: None,
            growth_starts: Vec::new(),
            trial: None,
            device: device.clone(),
        })
    }

    /// Density control at 1-based iteration `it`: Inria's window and resets for `vanilla`,
    /// RobustSplat's delayed growth with PriSplat's tweaks for the masked methods.
    fn density_plan(&self, it: usize) -> DensityPlan {
        let cfg = &self.config;
        let d = &cfg.densify;
        let end = self.end();
        let last_window_ok = |it: usize| it + d.opacity_reset_interval <= end;
        let on_interval = |it: usize| d.interval > 0 && it.is_multiple_of(d.interval);
        if cfg.stages.method == Method::Vanilla {
            let densifying = it < d.stop;
            return DensityPlan {
                accumulate: densifying,
                densify: (densifying && it > d.start && on_interval(it)).then(|| d.clone()),
                // A reset needs that many steps to recover; never reset in the schedule's last
                // window (Inria's 30k schedule never does, short runs with `--iterations` would).
                reset_opacity: densifying
                    && d.opacity_reset_interval > 0
                    && it.is_multiple_of(d.opacity_reset_interval)
                    && last_window_ok(it),
            };
        }
        let r = &cfg.robust_densify;
        let densifying = it < r.stop;
        let densify = (densifying && it > r.start && on_interval(it)).then(|| {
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
            reset_opacity: (regular || r.extra_resets.contains(&it)) && last_window_ok(it),
        }
    }

    /// Whether density control could add Gaussians in the `sizing.window` steps that end at
    /// 1-based iteration `it`: they overlap the method's densification steps
    /// (`densify.start < step < densify.stop` for `vanilla`, `robust_densify` for the masked
    /// methods, whose statistics accumulate from step 1 but whose growth starts at
    /// `robust_densify.start`). A sizing measurement records it ([`Measurement::could_grow`]).
    fn could_grow_before(&self, it: usize) -> bool {
        let cfg = &self.config;
        let (start, stop) = if cfg.stages.method == Method::Vanilla {
            (cfg.densify.start, cfg.densify.stop)
        } else {
            (cfg.robust_densify.start, cfg.robust_densify.stop)
        };
        start < it && it.saturating_sub(cfg.sizing.window) + 1 < stop
    }

    /// Whether the mask MLP is trained at `it`: from `mask_start` on, except while the renders
    /// recover from an opacity reset (`mask::reset_recovery`: at least `mlp_pause_after_reset`
    /// steps, then until the training MSE is back to its level before the reset). The
    /// reference code pauses a fixed count after its regular resets; here every reset pauses
    /// it, extra ones included, because a reset's dark renders would otherwise teach the MLP
    /// that everything is a distractor.
    fn mlp_trains_at(&self, it: usize) -> bool {
        it >= self.config.stages.mask_start
            && self.mask.as_ref().is_some_and(|m| m.recovery.recovered())
    }

    /// The reset-recovery gate's rule from the config.
    fn recovery_rule(&self) -> RecoveryRule {
        let c = &self.config;
        RecoveryRule {
            min_pause: c.stages.mlp_pause_after_reset,
            max_pause: c.densify.opacity_reset_interval,
            tolerance: f64::from(c.stages.mlp_resume_tolerance),
        }
    }

    /// The device the trainer runs on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Active SH degree at 1-based iteration `iteration` (one band more every interval, held
    /// where `sizing.auto_sh` found the last band does not pay).
    pub fn sh_degree_at(&self, iteration: usize) -> u32 {
        let ramp = ((iteration / self.config.schedule.sh_degree_interval) as u32)
            .min(self.config.model.sh_degree);
        self.sizing.sh_limit.map_or(ramp, |limit| ramp.min(limit))
    }

    /// Last iteration of the run: `schedule.iterations`, or under `"auto"` the decided end
    /// (the cap until the proxy flattens).
    pub fn end(&self) -> usize {
        let cap = self.config.iteration_cap();
        if self.config.schedule.iterations.is_auto() {
            self.sizing.end(cap)
        } else {
            cap
        }
    }

    /// Whether the run has taken all its steps.
    pub fn finished(&self) -> bool {
        self.iteration >= self.end()
    }

    /// The Gaussian budget of densification now (the cap, or the automatic budget).
    pub fn gaussian_budget(&self) -> usize {
        self.sizing.gaussian_budget(self.config.gaussian_cap())
    }

    /// What the sizing decides within: window length, automatic choices, earliest stop.
    pub fn run_facts(&self) -> RunFacts {
        let cfg = &self.config;
        let stages_end = match cfg.stages.method {
            Method::Vanilla => cfg.densify.stop,
            Method::Mask => cfg.robust_densify.stop,
            Method::Prisplat => cfg.robust_densify.stop.max(cfg.stages.harmonize_end),
        };
        RunFacts {
            auto_gaussians: cfg.model.max_gaussians.is_auto(),
            auto_iterations: cfg.schedule.iterations.is_auto(),
            earliest_stop: stages_end.max(cfg.sizing.min_iterations),
            iteration_cap: cfg.iteration_cap(),
            gaussian_cap: cfg.gaussian_cap(),
        }
    }

    /// Learning rates of 1-based iteration `iteration`. The position rate decays log-linearly
    /// over the run; after an automatic stop decision at `s` it decays from its value at `s` to
    /// the final rate over the cool-down.
    pub fn rates_at(&self, iteration: usize) -> StepRates {
        let lr = &self.config.lr;
        let total = self.config.iteration_cap();
        let extent = self.extent as f64;
        let (start, end) = (lr.means_start * extent, lr.means_end * extent);
        let means = match &self.sizing.stop {
            Some(stop) if iteration > stop.iteration && stop.end > stop.iteration => log_linear(
                log_linear(start, end, stop.iteration, total),
                end,
                iteration - stop.iteration,
                stop.end - stop.iteration,
            ),
            _ => log_linear(start, end, iteration.min(total), total),
        };
        StepRates {
            means,
            scaling: lr.scaling,
            rotation: lr.rotation,
            sh_dc: lr.sh_dc,
            sh_rest: lr.sh_rest,
            opacity: lr.opacity,
        }
    }

    /// Whether exposure correction is fitted at `iteration`.
    fn exposure_active(&self, iteration: usize) -> bool {
        self.config.exposure.mode != ExposureMode::Off && iteration >= self.config.exposure.start
    }

    /// One optimisation step.
    pub fn step(&mut self) -> StepResult {
        self.step_then(|_| ())
    }

    /// [`Self::step`] that calls `before_density_control` after the parameter update and before
    /// densification and the opacity reset of this iteration (with `self.iteration` already
    /// the new iteration): in-run evaluations go there, so one that falls on a reset iteration
    /// measures the model, not the reset's transparent scene.
    pub fn step_then(&mut self, before_density_control: impl FnOnce(&Trainer)) -> StepResult {
        let it = self.iteration + 1;
        let cfg = self.config.clone();
        let stage = cfg.stages.stage_at(it);
        let v = self.training[view_for_iteration(cfg.schedule.seed, it, self.training.len())];
        let view = self.views[v].clone();
        let (width, height) = (view.camera.width as usize, view.camera.height as usize);
        let device = self.device.clone();
        self.profile.begin_step(&device);
        let leaves = self.params.leaves();
        let options = RenderOptions {
            background: cfg.model.background,
            sh_degree: self.training_sh_degree(v, it),
            kernels: cfg.kernels.clone(),
            ..RenderOptions::default()
        };
        let out = if self.sh_held_out(v) {
            // The SH bands 1.. get no gradient from this view, and a band not yet found to pay
            // is left out of its render (`sizing.sh_holdout`), so nothing else fits this view
            // around that band: the band's check then compares its prediction for a view it
            // never saw with the render the view trained on.
            let input = super::params::Leaves {
                sh_rest: leaves.sh_rest.as_ref().map(|rest| rest.clone().detach()),
                ..leaves.clone()
            };
            render_tensors(&input, &view.camera, &options)
        } else {
            render_tensors(&leaves, &view.camera, &options)
        };
        self.profile.mark("render forward", &device);
        let exposure_leaf = self
            .exposure_active(it)
            .then(|| self.exposure.views[v].leaf());
        let rgb = match &exposure_leaf {
            Some(leaf) => self.exposure.apply(leaf.clone(), out.rgb.clone()),
            None => out.rgb.clone(),
        };
        let masked = stage != Stage::Warmup;
        // Harmonised views (docs/method.md §5): Ĥ under the MLP's mask of Ĥ with a ramped weight in
        // the window, then the real image under S'·S^{10k}; the MLP no longer learns from them.
        let harmonized = self
            .harmonized
            .as_ref()
            .and_then(|all| all[v].as_ref())
            .cloned();
        let train_mlp = masked && self.mlp_trains_at(it) && harmonized.is_none();
        let supervision = if it > cfg.stages.bootstrap {
            Supervision::Fine
        } else {
            Supervision::Coarse
        };
        let mask_loss = match (&mut self.mask, train_mlp) {
            (Some(mask), true) => Some(mask.supervision_loss(
                v,
                rgb.clone().detach().inner(),
                view.image.clone(),
                it,
                cfg.stages.prior_decay,
                supervision,
            )),
            _ => None,
        };
        // The MLP's loss is its own graph on the mask's feature device (docs/method.md §3: it
        // sees only the detached render): backward and step it here.
        let mask_total = match (&mut self.mask, &mask_loss) {
            (Some(mask), Some(m)) => {
                let grads = m.total.backward();
                mask.step(&m.leaves, &grads);
                Some(m.total.clone().inner())
            }
            _ => None,
        };
        self.profile.mark("mask: loss, backward, Adam", &device);
        // The loss mask of this step: from the MLP pass the supervision already made, else one
        // pass without gradients.
        let static_mask = match (&self.mask, masked, &mask_loss) {
            (Some(mask), true, Some(m)) => {
                Some(mask.loss_mask_of(m.probability.clone().detach().inner()))
            }
            (Some(mask), true, None) => Some(mask.loss_mask(v, height, width)),
            _ => None,
        };
        self.profile.mark("mask: loss mask", &device);
        let (target, static_mask, weight) = match (&harmonized, stage, static_mask) {
            (Some(h), Stage::Harmonized, Some(s)) => (
                h.image.clone(),
                // Pixels the geometry could not fill are left out (`HarmonizedView::fill`).
                Some(match &h.fill {
                    Some(fill) => s * fill.clone(),
                    None => s,
                }),
                harmonize::loss_weight(it, cfg.stages.harmonize_at, cfg.harmonize.warmup),
            ),
            // The frozen mask already holds the user's mask (the event froze `S'·user`).
            (Some(h), Stage::Refinement, Some(s)) => {
                (view.image.clone(), Some(s * h.frozen_mask.clone()), 1.0)
            }
            (_, _, s) => (view.image.clone(), view.and_user_mask(s), 1.0),
        };
        let loss = match &static_mask {
            Some(s) => masked_photometric_loss(
                rgb.clone(),
                target,
                s.clone(),
                cfg.loss.ssim_weight,
                &cfg.kernels,
            ),
            None => photometric_loss(rgb.clone(), target, cfg.loss.ssim_weight, &cfg.kernels),
        };
        let loss = if weight == 1.0 {
            loss
        } else {
            loss.mul_scalar(weight)
        };
        self.profile.mark("loss forward", &device);
        let mse = (rgb.clone().detach().inner() - view.image.clone())
            .powi_scalar(2)
            .mean();
        let grads = loss.backward();
        self.profile.mark("backward", &device);

        let plan = self.density_plan(it);
        if plan.accumulate
            && let Some(g) = out.means2d_grad_holder.grad(&grads)
        {
            self.stats.add(
                g,
                out.radii.clone().inner(),
                view.camera.width,
                view.camera.height,
            );
        }
        self.profile.mark("density statistics", &device);
        self.params
            .step(&self.adam, self.rates_at(it), &leaves, &grads);
        self.profile.mark("Adam (Gaussians)", &device);
        if let Some(leaf) = &exposure_leaf
            && let Some(g) = leaf.grad(&grads)
        {
            let lr = linear(
                cfg.exposure.lr_start,
                cfg.exposure.lr_end,
                it.min(self.end()),
                self.end(),
            );
            self.exposure.step(v, lr, g);
        }
        let mut transaction = Transaction::default().register(loss.inner()).register(mse);
        if let Some(s) = &static_mask {
            transaction = transaction.register(s.clone().mean());
        }
        // The MLP's loss joins the one read-back when it lives on the training device (a GPU);
        // beside lavapipe it is on the CPU backend, already computed.
        let mask_total = mask_total.map(|total| {
            if total.device() == device {
                transaction = std::mem::take(&mut transaction).register(total);
                None
            } else {
                Some(total.into_scalar::<f32>())
            }
        });
        let values = transaction.execute();
        let scalar = |d: &TensorData| {
            d.clone()
                .convert::<f32>()
                .try_into_vec::<f32>()
                .ok()
                .and_then(|v| v.first().copied())
                .unwrap_or(f32::NAN)
        };
        let (loss_value, mse_value) = (scalar(&values[0]), scalar(&values[1]));
        let static_fraction = static_mask.as_ref().map_or(1.0, |_| scalar(&values[2]));
        let mask_index = 2 + usize::from(static_mask.is_some());
        let mask_loss_value =
            mask_total.map(|read| read.unwrap_or_else(|| scalar(&values[mask_index])));
        self.profile.mark("exposure + read-back", &device);
        let rule = self.recovery_rule();
        if let Some(mask) = &mut self.mask {
            mask.recovery.observe(it, mse_value, &rule);
        }

        self.iteration = it;
        before_density_control(self);
        // The event sees the model after this step's update and before its density control:
        // when an opacity reset falls on `harmonize_at` (bench.toml: `reset_start` 500), an
        // event after it rendered a transparent scene — blurred depths, dark renders, Ĥ at
        // 15 dB inside the masks (docs/history/notebook-2026-12.md#event-after-reset).
        let event = self.harmonization_due().then(|| {
            let started = std::time::Instant::now();
            self.harmonize()
                .map(|(harmonized, summary)| EventOutcome {
                    harmonized,
                    summary,
                    seconds: started.elapsed().as_secs_f64(),
                })
                .map_err(|e| format!("harmonisation event at iteration {it}: {e:#}"))
        });
        self.profile.mark("in-run evaluation + event", &device);
        let measurement = self.measure(plan.accumulate);
        if self.sizing.trim_pending {
            self.remove_unpaid_growth();
        }
        let restored_branch = match &measurement {
            Some(m) if self.iteration == it => self.shrink_trial_step(m),
            _ => None,
        };
        // After a rewind the density control due is that of the iteration rewound to (its
        // state was kept before it ran), at the frozen budget.
        let rewound_to = (self.iteration != it).then_some(self.iteration);
        let (control_it, plan) = match rewound_to {
            Some(at) => (at, self.density_plan(at)),
            None => (it, plan),
        };
        let mut densified = None;
        if let Some(densify_config) = &plan.densify {
            let step = DensifyStep {
                config: densify_config,
                extent: self.extent,
                iteration: control_it,
                max_gaussians: self.gaussian_budget(),
                seed: cfg.schedule.seed ^ (control_it as u64).wrapping_mul(0xD1B5_4A32_D192_ED03),
            };
            densified = Some(densify_and_prune(&mut self.params, &self.stats, &step));
            self.stats = DensityStats::zeros(self.params.len(), &self.device);
        }
        if plan.reset_opacity {
            reset_opacity(&mut self.params);
            if let Some(mask) = &mut self.mask {
                mask.recovery.reset(control_it);
            }
        }
        let band_check = self.check_band();
        self.profile.mark("sizing + density control", &device);
        StepResult {
            blends_per_pixel: (out.intersections * (TILE_SIZE * TILE_SIZE) as u64) as f32
                / (width * height).max(1) as f32,
            measurement,
            band_check,
            rewound_to,
            restored_branch,
            iteration: it,
            view: v,
            loss: loss_value,
            psnr: (-10.0 * (mse_value as f64).log10()) as f32,
            num_gaussians: self.params.len(),
            densified,
            stage,
            mask_loss: mask_loss_value,
            static_fraction,
            event,
        }
    }

    /// The sizing measurement's scores at iteration `it`: the check views' mean PSNR over the
    /// pixels the fit learns from now, and the gain over the renders kept from the previous
    /// measurement on those same pixels with that measurement's iteration (`None` without
    /// one). Keeps this measurement's renders for the next.
    pub(super) fn check_view_scores(&mut self, it: usize) -> (f64, Option<f64>, Option<usize>) {
        let views = self.proxy_views();
        let degree = self.sh_degree_at(it);
        let renders: Vec<Tensor<3>> = views
            .iter()
            .map(|&v| self.render_at(&self.views[v].camera, degree))
            .collect();
        let pixels: Vec<Option<Tensor<2>>> = views.iter().map(|&v| self.fitted_pixels(v)).collect();
        let psnr = self.mean_photo_psnr(&views, &renders, &pixels);
        let (gain_db, gain_from) = match &self.check_renders {
            Some((from, previous)) if previous.len() == renders.len() => (
                Some(psnr - self.mean_photo_psnr(&views, previous, &pixels)),
                Some(*from),
            ),
            _ => (None, None),
        };
        self.check_renders = Some((it, renders));
        (psnr, gain_db, gain_from)
    }

    /// Indices of the views the steps train on (every view but the validation views).
    pub fn training_views(&self) -> &[usize] {
        &self.training
    }

    /// Indices of the views left out of all training for the SH decisions (empty when the
    /// config or the capture leaves none out).
    pub fn validation_views(&self) -> &[usize] {
        &self.validation
    }

    /// The sizing proxy's check views: `sizing.check_views` of the views the steps train on,
    /// spread evenly.
    pub(super) fn proxy_views(&self) -> Vec<usize> {
        check_views(self.training.len(), self.config.sizing.check_views)
            .into_iter()
            .map(|i| self.training[i])
            .collect()
    }

    /// The views the SH-band checks render: the validation views when there are any (they
    /// train with nothing), else training views, which under `sizing.sh_holdout` are left out
    /// of the bands' training, so at most a quarter of the views (at least one) are used.
    pub fn sh_check_views(&self) -> Vec<usize> {
        if !self.validation.is_empty() {
            return self.validation.clone();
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
            && self.validation.is_empty()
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

    /// Mean PSNR of training views `views` against their images at SH degree `degree`, over
    /// the pixels the fit learns from ([`Self::fitted_pixels`]).
    fn views_psnr(&self, views: &[usize], degree: u32) -> f64 {
        let renders: Vec<Tensor<3>> = views
            .iter()
            .map(|&v| self.render_at(&self.views[v].camera, degree))
            .collect();
        let pixels: Vec<Option<Tensor<2>>> = views.iter().map(|&v| self.fitted_pixels(v)).collect();
        self.mean_photo_psnr(views, &renders, &pixels)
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

    /// The pixels of training view `view` the fit learns from, `[H,W]` in {0,1}: its loss mask
    /// `S'` (a harmonised view's times its frozen mask), or `None` for a fit without a mask
    /// (every pixel). The sizing proxy and the after-fit checks score renders on these pixels
    /// only: a masked fit does not fit the distractors, and their error swamped the proxy
    /// (procedural medium, mask method: check views flat at 18.2–18.4 dB over steps 200–600
    /// while the test views rose from 27.8 to 31.9 dB, so growth scored −0.009 dB per 1 000
    /// and stopped at the initial 3 462 points; docs/sizing.md).
    pub fn fitted_pixels(&self, view: usize) -> Option<Tensor<2>> {
        let v = &self.views[view];
        let Some(mask) = self.mask.as_ref() else {
            return v.and_user_mask(None);
        };
        let c = &v.camera;
        let loss_mask = mask.loss_mask(view, c.height as usize, c.width as usize);
        Some(self.with_frozen_mask(view, loss_mask))
    }

    /// `loss_mask` (`[H,W]`) of training view `view` without the user's ignored pixels, times
    /// its frozen mask when the view was harmonised: after the window the loss mask is
    /// `S'·S^{10k}` (docs/method.md §5).
    fn with_frozen_mask(&self, view: usize, loss_mask: Tensor<2>) -> Tensor<2> {
        let loss_mask = self.views[view].masked_by_user(loss_mask);
        match self.harmonized.as_ref().and_then(|all| all[view].as_ref()) {
            Some(hv) => loss_mask * hv.frozen_mask.clone(),
            None => loss_mask,
        }
    }

    /// PSNR of `render` (`[H,W,3]`) against training view `view`'s photo over `pixels`
    /// (`[H,W]`, from [`Self::fitted_pixels`]; every pixel when `None`), dB.
    pub fn photo_psnr(&self, view: usize, render: Tensor<3>, pixels: Option<&Tensor<2>>) -> f64 {
        let image = self.views[view].image.clone();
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
            mask: self
                .mask
                .as_ref()
                .map(|m| (m.mlp.clone(), m.histogram.clone(), m.recovery.clone())),
            harmonized: self.harmonized.clone(),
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
        if let (Some(mask), Some((mlp, histogram, recovery))) = (self.mask.as_mut(), kept.mask) {
            mask.mlp = mlp;
            mask.histogram = histogram;
            mask.recovery = recovery;
        }
        self.harmonized = kept.harmonized;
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
    fn measure(&mut self, densifying: bool) -> Option<Measurement> {
        let run = self.run_facts();
        let cfg = &self.config.sizing;
        let it = self.iteration;
        if !SizingState::measurement_due(cfg, &run, it) {
            return None;
        }
        let recovering = self.recovering_at(it);
        let window_resets = self.resets_in_window(it.saturating_sub(cfg.window));
        let (psnr, gain_db, gain_from) = self.check_view_scores(it);
        let m = Measurement {
            iteration: it,
            psnr,
            gaussians: self.params.len(),
            recovering,
            densifying,
            could_grow: self.could_grow_before(it),
            window_resets,
            gain_db,
            gain_from,
        };
        let config = self.config.sizing.clone();
        let upcoming = self.upcoming_windows(it);
        self.sizing
            .record_scheduled(&config, &run, m.clone(), Some(&upcoming));
        if self.sizing.grow_window_starts_at(it) && config.unpaid_growth != UnpaidGrowth::Trim {
            let kept = self.keep_state();
            self.growth_starts.push(kept);
            let excess = self
                .growth_starts
                .len()
                .saturating_sub(config.growth_patience);
            self.growth_starts.drain(..excess);
        }
        Some(m)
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
    pub fn remove_unpaid_growth(&mut self) {
        let keep = self.gaussian_budget();
        let before = self.params.len();
        let decided_at = self.iteration;
        let from = self
            .sizing
            .growth_stop
            .as_ref()
            .and_then(|s| s.from_iteration);
        let kept = from
            .and_then(|at| self.growth_starts.iter().position(|g| g.iteration == at))
            .map(|i| self.growth_starts.swap_remove(i));
        let mode = self.config.sizing.unpaid_growth;
        let removal = match (mode, kept) {
            (UnpaidGrowth::Rollback, Some(start)) if start.params.len() == keep => {
                self.params = start.params;
                self.stats = DensityStats::zeros(self.params.len(), &self.device);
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
                if let Err(e) = super::sizing_final::trim_to(self, keep) {
                    panic!("sizing: removing the growth that did not pay: {e:#}");
                }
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
        self.growth_starts.clear();
        // The next measurement's gain is the restored model's, not the removal's.
        let it = self.iteration;
        self.check_view_scores(it);
        if let Some(stop) = self.sizing.growth_stop.as_mut() {
            stop.removal = Some(removal);
        }
        self.sizing.trim_pending = false;
    }

    /// `sizing.auto_sh`: at the step before a ramp boundary, whether the current band pays
    /// (the SH check views' PSNR with it minus without it ≥ `sizing.sh_min_gain_db`; views the
    /// band did not train on under `sizing.sh_holdout`); if so the next band may be raised,
    /// else the degree waits for the next boundary.
    fn check_band(&mut self) -> Option<BandCheck> {
        let limit = self.sizing.sh_limit?;
        if self.sparse_sh_ceiling().is_some() {
            return None;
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
            return None;
        }
        let views = self.sh_check_views();
        let gain_db = super::sizing::psnr_difference(
            self.views_psnr(&views, band),
            self.views_psnr(&views, band - 1),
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
        Some(check)
    }

    /// Whether density control resets opacities after 1-based iteration `it`.
    pub fn resets_opacity_at(&self, it: usize) -> bool {
        self.density_plan(it).reset_opacity
    }

    /// Whether the harmonisation event is due: method `prisplat`, `stages.harmonize_at`
    /// iterations done, not yet run. [`Self::step`] runs it when due, before that step's
    /// density control, and reports it in [`StepResult::event`].
    pub fn harmonization_due(&self) -> bool {
        self.harmonizer.is_some()
            && self.harmonized.is_none()
            && self.iteration >= self.config.stages.harmonize_at
    }

    /// The harmonisation event (docs/method.md §5, once): freezes every view's loss mask S^{10k},
    /// selects supports from the current Gaussians, runs the harmonizer and keeps Ĥ for the
    /// views that pass; their cached mask features become Ĥ's and the residual histogram is
    /// reset. Returns the number of harmonised views (0 without a harmonizer) and why the
    /// others were not.
    pub fn harmonize(&mut self) -> anyhow::Result<(usize, harmonize::EventSummary)> {
        let (Some(runner), Some(mask)) = (&self.harmonizer, &self.mask) else {
            self.harmonized = Some(vec![None; self.views.len()]);
            return Ok((0, Default::default()));
        };
        let views: Vec<EventView> = self
            .views
            .iter()
            .enumerate()
            .map(|(i, v)| {
                let (w, h) = (v.camera.width as usize, v.camera.height as usize);
                EventView {
                    name: &v.name,
                    camera: &v.camera,
                    image: &v.image,
                    // The user's ignored pixels are filled like distractors.
                    static_mask: v.masked_by_user(mask.loss_mask(i, h, w)),
                }
            })
            .collect();
        let (result, skipped) = harmonize_views(
            runner,
            &self.params.module(),
            &views,
            self.sh_degree_at(self.iteration.max(1)),
            self.extent,
            &self.config.harmonize,
        )?;
        self.set_harmonized(result);
        if let Some(mask) = &mut self.mask {
            mask.reset_histogram();
        }
        Ok((self.harmonized_count(), skipped))
    }

    /// Installs harmonised views (from the event or a checkpoint): the mask's cached features
    /// of each harmonised view become those of its Ĥ.
    pub fn set_harmonized(&mut self, views: Vec<Option<HarmonizedView>>) {
        if let Some(mask) = &mut self.mask {
            for (i, h) in views.iter().enumerate() {
                if let Some(h) = h {
                    mask.replace_features(i, &h.image);
                }
            }
        }
        self.harmonized = Some(views);
    }

    /// Number of harmonised training views (0 before the event).
    pub fn harmonized_count(&self) -> usize {
        self.harmonized
            .as_ref()
            .map_or(0, |all| all.iter().flatten().count())
    }

    /// Predicted static probability `m` `[H,W]` and loss mask `S'` `[H,W]` of training view
    /// `view` (`None` without a mask); for a harmonised view the loss mask is `S'·S^{10k}`.
    pub fn predicted_mask(&self, view: usize) -> Option<(Tensor<2>, Tensor<2>)> {
        let mask = self.mask.as_ref()?;
        let c = &self.views[view].camera;
        let probability = mask.probability(view, c.height as usize, c.width as usize);
        let loss_mask = self.with_frozen_mask(view, mask.loss_mask_of(probability.clone()));
        Some((probability, loss_mask))
    }

    /// Renders `camera` with the current Gaussians (no exposure, no gradients): `[H,W,3]`.
    pub fn render(&self, camera: &Camera) -> Tensor<3> {
        self.render_at(camera, self.sh_degree_at(self.iteration.max(1)))
    }

    /// [`Self::render`] at SH degree `degree` (at most the model's).
    pub fn render_at(&self, camera: &Camera, degree: u32) -> Tensor<3> {
        let options = RenderOptions {
            background: self.config.model.background,
            sh_degree: self.config.model.sh_degree.min(degree),
            ..RenderOptions::default()
        };
        render_tensors(&self.params.tensors(), camera, &options).rgb
    }
}

/// `data` with its SH coefficients padded with zeros (or truncated) to `degree`.
pub fn with_sh_degree(data: &GaussianData, degree: u32) -> GaussianData {
    use crate::gaussians::sh_coeff_count;
    if data.sh_degree == degree {
        return data.clone();
    }
    let (from, to) = (sh_coeff_count(data.sh_degree), sh_coeff_count(degree));
    let mut sh = Vec::with_capacity(data.len() * to * 3);
    for i in 0..data.len() {
        let row = &data.sh_coeffs[i * from * 3..(i + 1) * from * 3];
        sh.extend_from_slice(&row[..from.min(to) * 3]);
        sh.extend(std::iter::repeat_n(0.0, to.saturating_sub(from) * 3));
    }
    GaussianData {
        sh_coeffs: sh,
        sh_degree: degree,
        ..data.clone()
    }
}
