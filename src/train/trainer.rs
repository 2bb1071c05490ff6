//! The optimisation loop of vanilla 3DGS: one random training view per step, photometric loss,
//! Adam per parameter group, density control, opacity resets, SH degree ramp, exposure.

use super::config::{ExposureMode, TrainConfig};
use super::density::{DensifyReport, DensifyStep, DensityStats, densify_and_prune, reset_opacity};
use super::exposure::Exposure;
use super::loss::photometric_loss;
use super::params::{GaussianParams, StepRates, gaussian_adam};
use super::schedule::{linear, log_linear, view_for_iteration};
use crate::camera::Camera;
use crate::gaussians::GaussianData;
use crate::render::{RenderOptions, render};
use burn::optim::Adam;
use burn::tensor::{Device, Tensor, TensorData, Transaction};

/// A training view on the device.
#[derive(Clone)]
pub struct TrainView {
    /// View name.
    pub name: String,
    /// Pinhole camera at training resolution.
    pub camera: Camera,
    /// `[H,W,3]` ground truth in [0,1].
    pub image: Tensor<3>,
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
        Self {
            name: name.to_string(),
            image: crate::gaussians::float_tensor(rgb.to_vec(), [h, w, 3], device),
            camera,
        }
    }
}

/// What one step measured (read back once per step).
#[derive(Clone, Copy, Debug, PartialEq)]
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
    /// Training views.
    pub views: Vec<TrainView>,
    adam: Adam,
    device: Device,
}

impl Trainer {
    /// A trainer at iteration 0 starting from `init` (SH degree raised to the config's).
    pub fn new(
        config: TrainConfig,
        init: &GaussianData,
        views: Vec<TrainView>,
        extent: f32,
        device: &Device,
    ) -> Self {
        assert!(!views.is_empty(), "training needs at least one view");
        let init = with_sh_degree(init, config.model.sh_degree);
        let params = GaussianParams::from_data(&init, device);
        let stats = DensityStats::zeros(params.len(), device);
        let exposure = Exposure::new(config.exposure.mode, views.len(), device);
        Self {
            adam: gaussian_adam(config.lr.adam_epsilon),
            config,
            params,
            stats,
            exposure,
            iteration: 0,
            extent,
            views,
            device: device.clone(),
        }
    }

    /// The device the trainer runs on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Active SH degree at 1-based iteration `iteration` (one band more every interval).
    pub fn sh_degree_at(&self, iteration: usize) -> u32 {
        ((iteration / self.config.schedule.sh_degree_interval) as u32)
            .min(self.config.model.sh_degree)
    }

    /// Learning rates of 1-based iteration `iteration`.
    pub fn rates_at(&self, iteration: usize) -> StepRates {
        let lr = &self.config.lr;
        let total = self.config.schedule.iterations;
        let extent = self.extent as f64;
        StepRates {
            means: log_linear(
                lr.means_start * extent,
                lr.means_end * extent,
                iteration,
                total,
            ),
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
        let it = self.iteration + 1;
        let cfg = self.config.clone();
        let v = view_for_iteration(cfg.schedule.seed, it, self.views.len());
        let view = self.views[v].clone();
        let leaves = self.params.leaves();
        let options = RenderOptions {
            background: cfg.model.background,
            sh_degree: self.sh_degree_at(it),
            ..RenderOptions::default()
        };
        let out = render(&leaves.gaussians, &view.camera, &options);
        let exposure_leaf = self
            .exposure_active(it)
            .then(|| self.exposure.views[v].leaf());
        let rgb = match &exposure_leaf {
            Some(leaf) => self.exposure.apply(leaf.clone(), out.rgb.clone()),
            None => out.rgb.clone(),
        };
        let loss = photometric_loss(rgb.clone(), view.image.clone(), cfg.loss.ssim_weight);
        let mse = (rgb.detach().inner() - view.image.clone())
            .powi_scalar(2)
            .mean();
        let grads = loss.backward();

        let densifying = it < cfg.densify.stop;
        if densifying && let Some(g) = out.means2d_grad_holder.grad(&grads) {
            self.stats.add(
                g,
                out.radii.clone().inner(),
                view.camera.width,
                view.camera.height,
            );
        }
        self.params
            .step(&self.adam, self.rates_at(it), &leaves, &grads);
        if let Some(leaf) = &exposure_leaf
            && let Some(g) = leaf.grad(&grads)
        {
            let lr = linear(
                cfg.exposure.lr_start,
                cfg.exposure.lr_end,
                it,
                cfg.schedule.iterations,
            );
            self.exposure.step(v, lr, g);
        }
        let values = Transaction::default()
            .register(loss.inner())
            .register(mse)
            .execute();
        let scalar = |d: &TensorData| {
            d.clone()
                .convert::<f32>()
                .into_vec::<f32>()
                .ok()
                .and_then(|v| v.first().copied())
                .unwrap_or(f32::NAN)
        };
        let (loss_value, mse_value) = (scalar(&values[0]), scalar(&values[1]));

        let mut densified = None;
        if densifying && it > cfg.densify.start && it.is_multiple_of(cfg.densify.interval) {
            let step = DensifyStep {
                config: &cfg.densify,
                extent: self.extent,
                iteration: it,
                max_gaussians: cfg.model.max_gaussians,
                seed: cfg.schedule.seed ^ (it as u64).wrapping_mul(0xD1B5_4A32_D192_ED03),
            };
            densified = Some(densify_and_prune(&mut self.params, &self.stats, &step));
            self.stats = DensityStats::zeros(self.params.len(), &self.device);
        }
        if densifying
            && cfg.densify.opacity_reset_interval > 0
            && it.is_multiple_of(cfg.densify.opacity_reset_interval)
            // A reset needs that many steps to recover; never reset in the schedule's last
            // window (Inria's 30k schedule never does, short runs with `--iterations` would).
            && it + cfg.densify.opacity_reset_interval <= cfg.schedule.iterations
        {
            reset_opacity(&mut self.params);
        }
        self.iteration = it;
        StepResult {
            iteration: it,
            view: v,
            loss: loss_value,
            psnr: (-10.0 * (mse_value as f64).log10()) as f32,
            num_gaussians: self.params.len(),
            densified,
        }
    }

    /// Renders `camera` with the current Gaussians (no exposure, no gradients): `[H,W,3]`.
    pub fn render(&self, camera: &Camera) -> Tensor<3> {
        let options = RenderOptions {
            background: self.config.model.background,
            sh_degree: self
                .config
                .model
                .sh_degree
                .min(self.sh_degree_at(self.iteration.max(1))),
            ..RenderOptions::default()
        };
        render(&self.params.module(), camera, &options).rgb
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
