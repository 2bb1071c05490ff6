//! Distractor masks (docs/method.md §3): frozen per-pixel features, the RobustSplat mask MLP and its
//! residual-based supervision, and the eroded binary loss mask the 3DGS loss uses.
//!
//! Convention (docs/method.md D13): `S(p) = 1` static / trusted, `0` distractor. Images are `[H,W,3]`,
//! masks `[H,W]`, feature grids `[C,G,G]`.
//!
//! Per training view the features of the ground-truth image are computed once (fine grid for
//! the MLP input and the fine supervision, coarse grid for the coarse supervision).
//!
//! Everything of the mask — backbone, cached features, the MLP, its loss and its backward —
//! runs on the *feature device* (`mask.feature_device`: the CPU tensor backend beside a CPU
//! Vulkan driver, else the training device). Only the render crosses over each step (`[H,W,3]`
//! read back), and the loss mask comes back (`[H,W]`); the MLP's backward is its own, apart from
//! the Gaussians'. Beside lavapipe that cut the mask-method fit of the procedural benchmark
//! from 1.58× to 0.93× vanilla's wall time (docs/history/notebook-2026-12.md#mask-on-flex). Each step
//! [`DistractorMask::supervision_loss`] builds the targets from the detached render:
//! residual masks L/U from a running residual histogram ([`residual`]) and the feature
//! agreement `τ_f = clip(2·cos(F_gt, F_render) − 1, 0, 1)`, and returns
//! `0.5·mean|m − τ_f| + 0.5·mean(relu(m − U) + relu(L − m)) + 2·exp(−t/β)·mean(1 − m)`.
//! The same residual map, thresholded against the view's own static noise, is the loss mask's
//! residual gate ([`gate`]): of the MLP's eroded distractor region only the pixels the render
//! does not explain stay out of the 3DGS loss.

pub mod backbone;
pub mod config;
pub mod gate;
pub mod mlp;
pub mod reset_recovery;
pub mod residual;
pub mod scores;

use anyhow::Result;
use backbone::Backbone;
use burn::optim::{Adam, AdamConfig};
use burn::tensor::module::{avg_pool2d, interpolate, max_pool2d};
use burn::tensor::ops::{
    AvgPoolOptions, InterpolateMode, InterpolateOptions, MaxPoolOptions, PadMode,
};
use burn::tensor::{Device, Tensor, TensorData};
use config::{BackboneKind, MaskConfig};
use mlp::{MaskMlpLeaves, MaskMlpParams};
use residual::{ResidualHistogram, residual_masks};
use std::path::Path;

/// Adam epsilon of the MLP optimiser (PyTorch's default, as in the reference code).
const MLP_ADAM_EPSILON: f32 = 1e-8;

/// Which supervision resolution a step uses (docs/method.md §3: coarse before `bootstrap`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Supervision {
    /// Residuals at 1/`coarse_factor` resolution, coarse feature grid.
    Coarse,
    /// Full-resolution residuals, fine feature grid.
    Fine,
}

/// The MLP loss of one step and the leaves it differentiates, all on the mask's feature device.
pub struct MaskLoss {
    /// Total, one element, differentiable w.r.t. the MLP leaves (its own graph: backward it
    /// apart from the Gaussians' loss, [`DistractorMask::step`]).
    pub total: Tensor<1>,
    /// The leaves whose gradients [`DistractorMask::step`] applies.
    pub leaves: MaskMlpLeaves,
    /// `[H,W]` static probability `m` the loss was computed from (differentiable); its
    /// detached value gives this step's loss mask ([`DistractorMask::loss_mask_of`]) without a
    /// second MLP pass.
    pub probability: Tensor<2>,
}

/// Mask state of one scene: backbone, cached ground-truth features, MLP and histogram.
pub struct DistractorMask {
    /// Settings.
    pub config: MaskConfig,
    /// Frozen feature extractor.
    pub backbone: Backbone,
    /// What the backbone is, for reports (`mobilenet_v2 blocks [6, 13]` / `random_cnn`).
    pub backbone_name: String,
    /// Frozen extractor of the feature-agreement target (`supervision_taps`).
    pub supervision_backbone: Backbone,
    /// `[C,Gf,Gf]` MLP-input features of each training image (fine grid), feature device.
    fine: Vec<Tensor<3>>,
    /// `[C',Gf,Gf]` supervision features of each training image (fine grid), feature device.
    target_fine: Vec<Tensor<3>>,
    /// `[C',Gc,Gc]` supervision features of each training image (coarse grid), feature device.
    target_coarse: Vec<Tensor<3>>,
    /// The MLP with its Adam moments, on the feature device.
    pub mlp: MaskMlpParams,
    /// Device the backbone, the MLP and its loss run on.
    pub feature_device: Device,
    /// The training device: where the masks handed out ([`Self::probability`],
    /// [`Self::loss_mask`], [`Self::loss_mask_of`]) live.
    train_device: Device,
    /// Running residual histogram.
    pub histogram: ResidualHistogram,
    /// When the MLP may learn again after an opacity reset (training state, checkpointed).
    pub recovery: reset_recovery::ResetRecovery,
    /// Each view's latest residual outliers, the loss mask's gate (training state,
    /// checkpointed; `mask.residual_gate`).
    pub outliers: gate::OutlierMaps,
    adam: Adam,
}

/// Bilinear resize of `[N,C,h,w]` to `[N,C,H,W]` (half-pixel centres).
pub(crate) fn resize(x: Tensor<4>, height: usize, width: usize) -> Tensor<4> {
    interpolate(
        x,
        InterpolateOptions::new(InterpolateMode::Bilinear)
            .with_align_corners(false)
            .with_output_size([height, width]),
    )
}

/// `[output, input]` weights of 1-D bilinear resampling with half-pixel centres
/// (`align_corners = false`, source clamped to the input): the weights of [`resize`] along one
/// axis, as a matrix, so that a resize can be a matmul — differentiable on every backend
/// (burn's wgpu backend has no bilinear-interpolation backward).
pub(crate) fn bilinear_weights(input: usize, output: usize) -> Vec<f32> {
    let mut m = vec![0f32; output * input];
    let scale = input as f32 / output as f32;
    for o in 0..output {
        let f = ((o as f32 + 0.5) * scale - 0.5).clamp(0.0, (input - 1) as f32);
        let i0 = f.floor() as usize;
        let i1 = (i0 + 1).min(input - 1);
        let t = f - i0 as f32;
        m[o * input + i0] += 1.0 - t;
        m[o * input + i1] += t;
    }
    m
}

/// A `[h,w]` host map as a `[H,W]` tensor, bilinearly upsampled.
fn upload_map(
    values: Vec<f32>,
    h: usize,
    w: usize,
    height: usize,
    width: usize,
    device: &Device,
) -> Tensor<2> {
    let t = Tensor::<4>::from_data(TensorData::new(values, [1, 1, h, w]), device);
    resize(t, height, width).reshape([height, width])
}

/// `[H,W,3]` → `[1,3,H,W]`.
fn channels_first(image: Tensor<3>) -> Tensor<4> {
    image.permute([2, 0, 1]).unsqueeze_dim(0)
}

/// Erodes a binary static mask `[H,W]` with a `size × size` min-pool (stride 1, borders
/// replicated so the image edge does not count as distractor).
pub fn erode(mask: Tensor<2>, size: usize) -> Tensor<2> {
    if size <= 1 {
        return mask;
    }
    let [h, w] = mask.dims();
    let r = size / 2;
    let x = mask
        .neg()
        .reshape([1, 1, h, w])
        .pad([(r, r), (r, r)], PadMode::Edge);
    max_pool2d(x, MaxPoolOptions::new([size, size]).with_stride([1, 1]))
        .neg()
        .reshape([h, w])
}

/// `tensor` on `device` (a copy through the host when it lives elsewhere).
fn moved<const D: usize>(tensor: Tensor<D>, device: &Device) -> Tensor<D> {
    if tensor.device() == *device {
        tensor
    } else {
        Tensor::from_data(tensor.into_data(), device)
    }
}

impl DistractorMask {
    /// Builds the backbone (MobileNetV2 from `config.weights`, or the random CNN — also when the
    /// weights file is missing, with a warning) and caches features of the training `images`
    /// (`[H,W,3]` each). `seed` initialises the MLP.
    pub fn new(
        config: &MaskConfig,
        images: &[Tensor<3>],
        seed: u64,
        device: &Device,
    ) -> Result<Self> {
        let weights = Path::new(&config.weights);
        let feature_device = config.feature_device.resolve(device);
        let fd = &feature_device;
        let (backbone, supervision_backbone, backbone_name) = match config.backbone {
            BackboneKind::MobilenetV2 if weights.is_file() => (
                Backbone::mobilenet_v2(weights, &config.taps, fd)?,
                Backbone::mobilenet_v2(weights, &config.supervision_taps, fd)?,
                format!(
                    "mobilenet_v2 blocks {:?} (τ_f from blocks {:?})",
                    config.taps, config.supervision_taps
                ),
            ),
            BackboneKind::MobilenetV2 => {
                eprintln!(
                    "warning: MobileNetV2 weights {} not found; the mask MLP uses the frozen random CNN features instead (weaker masks)",
                    weights.display()
                );
                (
                    Backbone::random_cnn(fd),
                    Backbone::random_cnn(fd),
                    "random_cnn (fallback)".to_string(),
                )
            }
            BackboneKind::RandomCnn => (
                Backbone::random_cnn(fd),
                Backbone::random_cnn(fd),
                "random_cnn".to_string(),
            ),
        };
        let extract = |net: &Backbone, grid: usize| -> Vec<Tensor<3>> {
            images
                .iter()
                .map(|i| net.features(i.clone(), grid))
                .collect()
        };
        let fine = extract(&backbone, config.fine_grid);
        let target_fine = extract(&supervision_backbone, config.fine_grid);
        let target_coarse = extract(&supervision_backbone, config.coarse_grid);
        let mlp = MaskMlpParams::init(backbone.channels(), config.hidden, seed, fd);
        Ok(Self {
            config: config.clone(),
            histogram: ResidualHistogram::new(config.histogram_bins, config.histogram_decay),
            recovery: reset_recovery::ResetRecovery::default(),
            outliers: gate::OutlierMaps::new(images.len()),
            adam: AdamConfig::new().with_epsilon(MLP_ADAM_EPSILON).build(),
            backbone,
            backbone_name: if feature_device == *device {
                backbone_name
            } else {
                format!("{backbone_name} on the CPU backend")
            },
            feature_device,
            train_device: device.clone(),
            supervision_backbone,
            fine,
            target_fine,
            target_coarse,
            mlp,
        })
    }

    /// Replaces the cached features of training view `view` (MLP input and supervision
    /// targets) by those of `image` `[H,W,3]` — a harmonised view's Ĥ (docs/method.md §5 step 4).
    pub fn replace_features(&mut self, view: usize, image: &Tensor<3>) {
        let image = moved(image.clone(), &self.feature_device);
        let g = (self.config.fine_grid, self.config.coarse_grid);
        self.fine[view] = self.backbone.features(image.clone(), g.0);
        let sup = &self.supervision_backbone;
        self.target_fine[view] = sup.features(image.clone(), g.0);
        self.target_coarse[view] = sup.features(image, g.1);
    }

    /// Number of training views whose features are cached.
    pub fn view_count(&self) -> usize {
        self.fine.len()
    }

    /// The training device, where the masks handed out live.
    pub fn train_device(&self) -> &Device {
        &self.train_device
    }

    /// Empties the residual histogram (right after the harmonisation event, docs/method.md §3).
    pub fn reset_histogram(&mut self) {
        self.histogram =
            ResidualHistogram::new(self.config.histogram_bins, self.config.histogram_decay);
    }

    /// Static probability `m` of training view `view` at `[H,W]` on the feature device.
    fn probability_here(&self, view: usize, height: usize, width: usize) -> Tensor<2> {
        self.mlp
            .module()
            .forward_grid(self.fine[view].clone(), height, width)
    }

    /// Static probability `m` of training view `view` at `[H,W]` (no gradients), on the
    /// training device.
    pub fn probability(&self, view: usize, height: usize, width: usize) -> Tensor<2> {
        moved(
            self.probability_here(view, height, width),
            &self.train_device,
        )
    }

    /// The loss mask `S'` of training view `view`, `[H,W]` in {0,1}, on the training device
    /// ([`Self::loss_mask_of`] of the MLP's probability now).
    pub fn loss_mask(&self, view: usize, height: usize, width: usize) -> Tensor<2> {
        self.loss_mask_of(view, self.probability_here(view, height, width))
    }

    /// The loss mask `S'` of training view `view` from its static probability `[H,W]` on any
    /// device (e.g. the detached [`MaskLoss::probability`] of this step):
    /// `1 − (1 − erode(m > threshold))·outlier` with the view's residual-gate map ([`gate`];
    /// without one, or with `mask.residual_gate = 0`, `erode(m > threshold)` as in the reference
    /// code). Computed on the feature device, returned on the training device.
    pub fn loss_mask_of(&self, view: usize, probability: Tensor<2>) -> Tensor<2> {
        self.gated(view, self.region_of(probability))
    }

    /// The MLP's static region `erode(m > threshold)` of training view `view` now, `[H,W]`, on
    /// the training device: the loss mask without the residual gate.
    pub fn region(&self, view: usize, height: usize, width: usize) -> Tensor<2> {
        let region = self.region_of(self.probability_here(view, height, width));
        moved(region, &self.train_device)
    }

    /// The MLP's static region `erode(m > threshold)` of a static probability `[H,W]` on any
    /// device, on the feature device: the loss mask without the residual gate.
    pub fn region_of(&self, probability: Tensor<2>) -> Tensor<2> {
        let probability = moved(probability, &self.feature_device);
        erode(
            probability.greater_elem(self.config.threshold).float(),
            self.config.erosion,
        )
    }

    /// `region` `[H,W]` (1 static, any device) with view `view`'s residual gate:
    /// `1 − (1 − region)·O`, only pixels the render does not explain stay excluded (the region
    /// itself without a map or with `mask.residual_gate = 0`). On the training device.
    pub fn gated(&self, view: usize, region: Tensor<2>) -> Tensor<2> {
        let region = moved(region, &self.feature_device);
        let [height, width] = region.dims();
        let gated = match &self.outliers.maps[view] {
            Some(map) if self.config.residual_gate > 0.0 => {
                let outlier = upload_map(
                    map.values(),
                    map.height,
                    map.width,
                    height,
                    width,
                    &self.feature_device,
                )
                .greater_elem(0.5)
                .float();
                (region.neg().add_scalar(1.0) * outlier)
                    .neg()
                    .add_scalar(1.0)
            }
            _ => region,
        };
        moved(gated, &self.train_device)
    }

    /// The residual `r = mean_c |I − R|` of `render` against `image` (both `[H,W,3]`, on one
    /// device) read back as `([h][w] values, w, h)`: full resolution, or average-pooled by
    /// `mask.coarse_factor` first for [`Supervision::Coarse`].
    fn residual_map(
        &self,
        render: Tensor<3>,
        image: Tensor<3>,
        supervision: Supervision,
    ) -> (Vec<f32>, usize, usize) {
        let [height, width, _] = image.dims();
        let factor = match supervision {
            Supervision::Coarse => self.config.coarse_factor.min(height).min(width).max(1),
            Supervision::Fine => 1,
        };
        let pool = |x: Tensor<4>| {
            if factor > 1 {
                avg_pool2d(
                    x,
                    AvgPoolOptions::new([factor, factor]).with_stride([factor, factor]),
                )
            } else {
                x
            }
        };
        let residual = (pool(channels_first(image)) - pool(channels_first(render)))
            .abs()
            .mean_dim(1);
        let [_, _, h, w] = residual.dims();
        let values = residual
            .into_data()
            .convert::<f32>()
            .try_into_vec()
            .expect("f32 residuals");
        (values, w, h)
    }

    /// Renews view `view`'s residual-gate map from `render` against `image` (`[H,W,3]`)
    /// without training the MLP: harmonised views, whose masks the MLP no longer learns, keep
    /// a live gate (no-op with `mask.residual_gate = 0`).
    pub fn update_gate(
        &mut self,
        view: usize,
        render: Tensor<3>,
        image: Tensor<3>,
        supervision: Supervision,
    ) {
        if self.config.residual_gate > 0.0 {
            let (residual, w, h) = self.residual_map(render, image, supervision);
            self.store_gate(view, &residual, w, h);
        }
    }

    /// Stores view `view`'s residual-gate map from its `[h][w]` residuals (no-op with
    /// `mask.residual_gate = 0`).
    fn store_gate(&mut self, view: usize, residual: &[f32], w: usize, h: usize) {
        if self.config.residual_gate > 0.0 {
            let gate = self.config.residual_gate;
            let threshold = gate::outlier_threshold(residual, gate);
            let low = gate::outlier_threshold(residual, gate - self.config.gate_hysteresis);
            self.outliers.maps[view] = Some(gate::OutlierMap::with_hysteresis(
                residual, w, h, threshold, low,
            ));
        }
    }

    /// The MLP loss of one step for view `view` with ground truth `image` and the detached
    /// `render` (both `[H,W,3]`, on any device), at 1-based iteration `iteration` (drives the
    /// prior's decay `exp(−t / prior_decay)`). The MLP runs on the view's cached fine features.
    /// The residual map is computed where `image` and `render` live; everything after it on
    /// the feature device (one read-back of `render` when it lives elsewhere). Updates the
    /// residual histogram.
    pub fn supervision_loss(
        &mut self,
        view: usize,
        render: Tensor<3>,
        image: Tensor<3>,
        iteration: usize,
        prior_decay: f32,
        supervision: Supervision,
    ) -> MaskLoss {
        let [height, width, _] = image.dims();
        let device = self.feature_device.clone();
        // 1. Residual masks L (θ_lo) and U (θ_hi), from a residual map computed where the photo
        //    and the render live (the map is read back for the histogram either way).
        let (residual, w, h) = self.residual_map(render.clone(), image, supervision);
        self.store_gate(view, &residual, w, h);
        let cfg = &self.config;
        let rule = residual::ThresholdRule {
            lower: cfg.lower_percentile,
            upper: cfg.upper_percentile,
            upper_mad_factor: cfg.upper_mad_factor,
        };
        let (lower, upper) = residual_masks(&mut self.histogram, &residual, w, h, &rule);
        let lower = upload_map(lower, h, w, height, width, &device);
        let upper = upload_map(upper, h, w, height, width, &device);
        // 2. Feature agreement on the supervision grid.
        let (grid, gt) = match supervision {
            Supervision::Coarse => (cfg.coarse_grid, &self.target_coarse[view]),
            Supervision::Fine => (cfg.fine_grid, &self.target_fine[view]),
        };
        // The backbone moves the render to the feature device.
        let rendered = self.supervision_backbone.features(render, grid);
        let cosine = (gt.clone() * rendered).sum_dim(0); // [1,G,G]
        let target = cosine.mul_scalar(2.0).sub_scalar(1.0).clamp(0.0, 1.0);
        let target = resize(target.unsqueeze_dim(0), height, width).reshape([height, width]);
        // 3. The MLP on the fine ground-truth features.
        let leaves = self.mlp.leaves();
        let m = leaves
            .module
            .forward_grid(self.fine[view].clone(), height, width);
        let feature_term = (m.clone() - target).abs().mean();
        let hinge =
            ((m.clone() - upper).clamp_min(0.0) + (lower - m.clone()).clamp_min(0.0)).mean();
        let prior = (-(iteration as f32) / prior_decay).exp();
        let prior_term = m.clone().neg().add_scalar(1.0).mean();
        let total = feature_term.mul_scalar(cfg.feature_weight)
            + hinge.mul_scalar(cfg.residual_weight)
            + prior_term.mul_scalar(cfg.prior_weight * prior);
        MaskLoss {
            total,
            leaves,
            probability: m,
        }
    }

    /// Applies the MLP's Adam step from `grads` (of [`MaskLoss::total`]'s own backward).
    pub fn step(&mut self, leaves: &MaskMlpLeaves, grads: &burn::tensor::Gradients) {
        self.mlp.step(&self.adam, self.config.lr, leaves, grads);
    }
}
