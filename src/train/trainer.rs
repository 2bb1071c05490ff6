//! The optimisation loop: one random training view per step, render → the method's target →
//! photometric loss → backward → Adam, then the method's and the sizing's hooks and density
//! control. What a method adds lives in its strategy ([`super::strategy`]), density control in
//! [`super::density_control`], automatic sizing's hooks in [`super::sizing_step`].

use super::config::ExposureMode;
use super::config::TrainConfig;
use super::density::{DensifyReport, DensifyStep, DensityStats, densify_and_prune, reset_opacity};
use super::density_control::{DensityControl, DensityPlan};
use super::exposure::Exposure;
use super::loss::{masked_photometric_loss, photometric_loss};
use super::params::{GaussianParams, Leaves, StepRates, gaussian_adam};
use super::profile::StepProfile;
use super::schedule::{linear, log_linear, view_for_iteration};
use super::sizing::{BandCheck, Measurement, SizingState, validation_views};
use super::sizing_step::SizingMemory;
use super::stages::Stage;
use super::strategy::{MethodStrategy, StepTarget, TargetInput, UpdateContext};
use crate::camera::Camera;
use crate::gaussians::GaussianData;
use crate::render::{RenderOptions, RenderOutput, render_tensors};
use burn::optim::Adam;
use burn::tensor::{Device, Tensor, TensorData, Transaction};
use prisplat_kernels::constants::TILE_SIZE;

pub use super::strategy::EventOutcome;
pub use super::view::TrainView;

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
    /// summary.
    pub event: Option<EventOutcome>,
}

/// A step that failed: which stage, at which iteration, why. When `restored` the trainer is
/// back at the state before the step (iteration `iteration − 1`, every strategy's state with
/// it): a checkpoint of it resumes the run exactly there.
#[derive(Debug)]
pub struct StepError {
    /// The stage that failed (`"harmonisation event"`, `"automatic sizing"`).
    pub stage: &'static str,
    /// 1-based iteration of the step.
    pub iteration: usize,
    /// Whether the trainer was put back to the state before the step.
    pub restored: bool,
    /// The cause.
    pub cause: anyhow::Error,
}

impl std::fmt::Display for StepError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} failed at iteration {}: {:#}",
            self.stage, self.iteration, self.cause
        )
    }
}

impl std::error::Error for StepError {}

/// The forward half of a step: what its backward, update and read-back need.
struct Forward {
    /// Index of the step's training view.
    view: usize,
    /// The Gaussians' leaves the render differentiated.
    leaves: Leaves,
    /// The render (its view-space gradient holder, radii and intersection count).
    out: RenderOutput,
    /// The view's exposure leaf when exposure is fitted this step.
    exposure_leaf: Option<Tensor<1>>,
    /// `[H,W,3]` the render with exposure applied.
    rgb: Tensor<3>,
    /// The method's target (its pixels and own loss are read back).
    target: StepTarget,
    /// The weighted photometric loss.
    loss: Tensor<1>,
}

/// What the step's one read-back returned.
struct ReadBack {
    /// Photometric loss.
    loss: f32,
    /// MSE of the render with exposure against the photo, every pixel.
    mse: f32,
    /// Share of the view's pixels the loss counted (1 without a mask).
    static_fraction: f32,
    /// The method's own loss, when it had one.
    own_loss: Option<f32>,
}

/// Training state. Everything needed to continue lives here (see [`super::checkpoint`]), and
/// every random choice is a function of (seed, iteration), so a resumed run repeats the
/// uninterrupted one.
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
    /// What the method adds to the step ([`super::strategy`]).
    method: Box<dyn MethodStrategy>,
    /// The method's density-control schedule.
    density: Box<dyn DensityControl>,
    /// Automatic sizing decisions so far ([`super::sizing`]).
    pub sizing: SizingState,
    /// What the sizing keeps in memory between measurements (not checkpointed).
    pub(super) sizing_memory: SizingMemory,
    /// Per-stage time of the steps ([`StepProfile`]; records only with `schedule.profile_steps`).
    pub profile: StepProfile,
    adam: Adam,
    device: Device,
}

impl Trainer {
    /// A trainer at iteration 0 starting from `init` (SH degree raised to the config's), with
    /// the strategy of the config's method (errors: unreadable mask backbone or harmonizer
    /// weights).
    pub fn new(
        config: TrainConfig,
        init: &GaussianData,
        views: Vec<TrainView>,
        extent: f32,
        device: &Device,
    ) -> anyhow::Result<Self> {
        let method = super::strategy::for_config(&config, &views, device)?;
        Self::with_strategy(config, method, init, views, extent, device)
    }

    /// [`Self::new`] with the method's strategy given (a method of the caller's own).
    pub fn with_strategy(
        config: TrainConfig,
        method: Box<dyn MethodStrategy>,
        init: &GaussianData,
        views: Vec<TrainView>,
        extent: f32,
        device: &Device,
    ) -> anyhow::Result<Self> {
        anyhow::ensure!(!views.is_empty(), "training needs at least one view");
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
        let validation = validation_views(&config.sizing, views.len());
        let training = (0..views.len())
            .filter(|v| !validation.contains(v))
            .collect();
        Ok(Self {
            sizing,
            training,
            validation,
            adam: gaussian_adam(config.lr.adam_epsilon),
            density: super::density_control::for_config(&config),
            profile: StepProfile::new(config.schedule.profile_steps),
            config,
            params,
            stats,
            exposure,
            iteration: 0,
            extent,
            views,
            method,
            sizing_memory: SizingMemory::default(),
            device: device.clone(),
        })
    }

    /// The method's strategy.
    pub fn method(&self) -> &dyn MethodStrategy {
        self.method.as_ref()
    }

    /// The method's strategy, mutable (checkpoint loading).
    pub fn method_mut(&mut self) -> &mut dyn MethodStrategy {
        self.method.as_mut()
    }

    /// The method's strategy as its own type `S` (`None` for another method's).
    pub fn strategy<S: 'static>(&self) -> Option<&S> {
        self.method.as_any().downcast_ref::<S>()
    }

    /// [`Self::strategy`], mutable.
    pub fn strategy_mut<S: 'static>(&mut self) -> Option<&mut S> {
        self.method.as_any_mut().downcast_mut::<S>()
    }

    /// Density control at 1-based iteration `it` ([`super::density_control`]).
    pub(super) fn density_plan(&self, it: usize) -> DensityPlan {
        self.density.plan(it, self.end())
    }

    /// `(start, stop)` of the method's growth ([`DensityControl::growth_span`]).
    pub(super) fn growth_span(&self) -> (usize, usize) {
        self.density.growth_span()
    }

    /// Whether density control resets opacities after 1-based iteration `it`.
    pub fn resets_opacity_at(&self, it: usize) -> bool {
        self.density_plan(it).reset_opacity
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
    pub fn step(&mut self) -> Result<StepResult, StepError> {
        self.step_then(|_| ())
    }

    /// [`Self::step`] that calls `before_density_control` after the parameter update and before
    /// densification and the opacity reset of this iteration (with `self.iteration` already
    /// the new iteration): in-run evaluations go there, so one that falls on a reset iteration
    /// measures the model, not the reset's transparent scene.
    ///
    /// Errors: a fallible stage (the method's event, a sizing decision) failed; the trainer is
    /// then back at the state before the step ([`StepError::restored`]).
    pub fn step_then(
        &mut self,
        before_density_control: impl FnOnce(&Trainer),
    ) -> Result<StepResult, StepError> {
        let it = self.iteration + 1;
        let stage = self.config.stages.stage_at(it);
        let seed = self.config.schedule.seed;
        let v = self.training[view_for_iteration(seed, it, self.training.len())];
        // Only steps with a fallible stage keep their start (tensors shared until replaced).
        let fallible = self.method.may_fail_after(it) || self.sizing_may_fail_at(it);
        let mut start = fallible.then(|| self.keep_state());
        self.profile.begin_step(&self.device);
        let forward = self.forward(v, it, stage);
        let plan = self.density_plan(it);
        let (read, blends_per_pixel) = self.backward_and_update(it, &plan, forward);
        self.method.observe(it, read.mse);

        self.iteration = it;
        before_density_control(self);
        let context = UpdateContext {
            iteration: it,
            params: &self.params,
            views: &self.views,
            sh_degree: self.sh_degree_at(it.max(1)),
            extent: self.extent,
        };
        let event = match self.method.after_update(context) {
            Ok(event) => event,
            Err(cause) => return Err(self.failed(start.take(), "harmonisation event", it, cause)),
        };
        self.profile.mark("in-run evaluation + event", &self.device);
        let sizing = match self.sizing_after_update(it, plan.accumulate) {
            Ok(sizing) => sizing,
            Err(cause) => return Err(self.failed(start.take(), "automatic sizing", it, cause)),
        };
        // After a rewind the density control due is that of the iteration rewound to (its
        // state was kept before it ran), at the frozen budget.
        let (control_it, plan) = match sizing.rewound_to {
            Some(at) => (at, self.density_plan(at)),
            None => (it, plan),
        };
        let densified = self.density_control(control_it, &plan);
        let band_check = match self.check_band() {
            Ok(check) => check,
            Err(cause) => return Err(self.failed(start.take(), "automatic sizing", it, cause)),
        };
        self.profile.mark("sizing + density control", &self.device);
        Ok(StepResult {
            blends_per_pixel,
            measurement: sizing.measurement,
            band_check,
            rewound_to: sizing.rewound_to,
            restored_branch: sizing.restored_branch,
            iteration: it,
            view: v,
            loss: read.loss,
            psnr: (-10.0 * (read.mse as f64).log10()) as f32,
            num_gaussians: self.params.len(),
            densified,
            stage,
            mask_loss: read.own_loss,
            static_fraction: read.static_fraction,
            event,
        })
    }

    /// The error of a step of iteration `it` whose `stage` failed, after putting back the
    /// state the step kept at its start (when it kept one).
    fn failed(
        &mut self,
        start: Option<super::sizing_step::KeptState>,
        stage: &'static str,
        it: usize,
        cause: anyhow::Error,
    ) -> StepError {
        let restored = start.is_some();
        if let Some(kept) = start {
            self.restore_state(kept);
        }
        StepError {
            stage,
            iteration: it,
            restored,
            cause,
        }
    }

    /// Renders training view `v` at 1-based iteration `it`, applies its exposure, asks the
    /// method for the target and takes the photometric loss.
    fn forward(&mut self, v: usize, it: usize, stage: Stage) -> Forward {
        let view = &self.views[v];
        let leaves = self.params.leaves();
        let options = RenderOptions {
            background: self.config.model.background,
            sh_degree: self.training_sh_degree(v, it),
            kernels: self.config.kernels.clone(),
            ..RenderOptions::default()
        };
        let out = if self.sh_held_out(v) {
            // The SH bands 1.. get no gradient from this view, and a band not yet found to pay
            // is left out of its render (`sizing.sh_holdout`), so nothing else fits this view
            // around that band: the band's check then compares its prediction for a view it
            // never saw with the render the view trained on.
            let input = Leaves {
                sh_rest: leaves.sh_rest.as_ref().map(|rest| rest.clone().detach()),
                ..leaves.clone()
            };
            render_tensors(&input, &view.camera, &options)
        } else {
            render_tensors(&leaves, &view.camera, &options)
        };
        self.profile.mark("render forward", &self.device);
        let exposure_leaf = self
            .exposure_active(it)
            .then(|| self.exposure.views[v].leaf());
        let rgb = match &exposure_leaf {
            Some(leaf) => self.exposure.apply(leaf.clone(), out.rgb.clone()),
            None => out.rgb.clone(),
        };
        let target = self.method.target(TargetInput {
            iteration: it,
            stage,
            view_index: v,
            view,
            render: &rgb,
            profile: &mut self.profile,
            device: &self.device,
        });
        let (ssim_weight, kernels) = (self.config.loss.ssim_weight, &self.config.kernels);
        let loss = match &target.pixels {
            Some(s) => masked_photometric_loss(
                rgb.clone(),
                target.image.clone(),
                s.clone(),
                ssim_weight,
                kernels,
            ),
            None => photometric_loss(rgb.clone(), target.image.clone(), ssim_weight, kernels),
        };
        let loss = if target.weight == 1.0 {
            loss
        } else {
            loss.mul_scalar(target.weight)
        };
        self.profile.mark("loss forward", &self.device);
        Forward {
            view: v,
            leaves,
            out,
            exposure_leaf,
            rgb,
            target,
            loss,
        }
    }

    /// Backpropagates `forward`'s loss, accumulates the density statistics when `plan` says so,
    /// steps Adam on the Gaussians and the exposure, and reads the step's values back once.
    /// Returns them with the render's blends per pixel.
    fn backward_and_update(
        &mut self,
        it: usize,
        plan: &DensityPlan,
        forward: Forward,
    ) -> (ReadBack, f32) {
        let Forward {
            view: v,
            leaves,
            out,
            exposure_leaf,
            rgb,
            target,
            loss,
        } = forward;
        let camera = &self.views[v].camera;
        let mse = (rgb.detach().inner() - self.views[v].image())
            .powi_scalar(2)
            .mean();
        let grads = loss.backward();
        self.profile.mark("backward", &self.device);
        if plan.accumulate
            && let Some(g) = out.means2d_grad_holder.grad(&grads)
        {
            self.stats
                .add(g, out.radii.clone().inner(), camera.width, camera.height);
        }
        self.profile.mark("density statistics", &self.device);
        self.params
            .step(&self.adam, self.rates_at(it), &leaves, &grads);
        self.profile.mark("Adam (Gaussians)", &self.device);
        if let Some(leaf) = &exposure_leaf
            && let Some(g) = leaf.grad(&grads)
        {
            let e = &self.config.exposure;
            let lr = linear(e.lr_start, e.lr_end, it.min(self.end()), self.end());
            self.exposure.step(v, lr, g);
        }
        let blends_per_pixel = (out.intersections * (TILE_SIZE * TILE_SIZE) as u64) as f32
            / (camera.width as usize * camera.height as usize).max(1) as f32;
        let read = self.read_back(loss.inner(), mse, &target);
        self.profile.mark("exposure + read-back", &self.device);
        (read, blends_per_pixel)
    }

    /// The step's loss, MSE, loss-mask share and the method's own loss in one read-back.
    fn read_back(&self, loss: Tensor<1>, mse: Tensor<1>, target: &StepTarget) -> ReadBack {
        let mut transaction = Transaction::default().register(loss).register(mse);
        if let Some(s) = &target.pixels {
            transaction = transaction.register(s.clone().mean());
        }
        // The method's loss joins the one read-back when it lives on the training device (a
        // GPU); beside lavapipe the mask's is on the CPU backend, already computed.
        let own = target.own_loss.clone().map(|total| {
            if total.device() == self.device {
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
        let own_index = 2 + usize::from(target.pixels.is_some());
        ReadBack {
            loss: scalar(&values[0]),
            mse: scalar(&values[1]),
            static_fraction: target.pixels.as_ref().map_or(1.0, |_| scalar(&values[2])),
            own_loss: own.map(|read| read.unwrap_or_else(|| scalar(&values[own_index]))),
        }
    }

    /// Runs `plan`'s densification and opacity reset for iteration `it`.
    fn density_control(&mut self, it: usize, plan: &DensityPlan) -> Option<DensifyReport> {
        let mut densified = None;
        if let Some(config) = &plan.densify {
            let step = DensifyStep {
                config,
                extent: self.extent,
                iteration: it,
                max_gaussians: self.gaussian_budget(),
                seed: self.config.schedule.seed ^ (it as u64).wrapping_mul(0xD1B5_4A32_D192_ED03),
            };
            densified = Some(densify_and_prune(&mut self.params, &self.stats, &step));
            self.stats = DensityStats::zeros(self.params.len(), &self.device);
        }
        if plan.reset_opacity {
            reset_opacity(&mut self.params);
            self.method.opacity_reset(it);
        }
        densified
    }

    /// Indices of the views the steps train on (every view but the validation views).
    pub fn training_views(&self) -> &[usize] {
        &self.training
    }

    /// Indices of the views left out of all training, on which the sizing reads its proxy
    /// (growth, stop, shrink trials), the SH decisions and the after-fit removals (empty when
    /// the config or the capture leaves none out).
    pub fn validation_views(&self) -> &[usize] {
        &self.validation
    }

    /// The pixels of training view `view` the fit learns from, `[H,W]` in {0,1}
    /// ([`MethodStrategy::fitted_pixels`]: the loss mask `S'`, a harmonised view's times its
    /// frozen mask; `None` for a fit without a mask, every pixel). The sizing proxy and the
    /// after-fit checks score renders on these pixels only: a masked fit does not fit the
    /// distractors, and their error swamped the proxy (procedural medium, mask method: check
    /// views flat at 18.2–18.4 dB over steps 200–600 while the test views rose from 27.8 to
    /// 31.9 dB, so growth scored −0.009 dB per 1 000 and stopped at the initial 3 462 points;
    /// docs/sizing.md).
    pub fn fitted_pixels(&self, view: usize) -> Option<Tensor<2>> {
        self.method.fitted_pixels(view, &self.views[view])
    }

    /// Predicted static probability `m` `[H,W]` and loss mask `S'` `[H,W]` of training view
    /// `view` (`None` without a mask); for a harmonised view the loss mask is `S'·S^{10k}`.
    pub fn predicted_mask(&self, view: usize) -> Option<(Tensor<2>, Tensor<2>)> {
        self.method.predicted_mask(view, &self.views[view])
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
