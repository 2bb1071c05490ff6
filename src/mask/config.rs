//! The `[mask]` section of a preset: feature backbone, MLP and supervision constants
//! (docs/method.md §3; defaults are the reference code's values with the MobileNetV2 fallback).

use serde::{Deserialize, Serialize};

/// Which frozen features feed the mask MLP.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BackboneKind {
    /// ImageNet MobileNetV2 (`weights`), outputs of blocks `taps` (docs/method.md §3 fallback 1–2).
    MobilenetV2,
    /// Frozen random 3-layer CNN (fallback 3), needs no weights.
    RandomCnn,
}

/// Where the mask (frozen backbone, MLP and its training) runs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FeatureDevice {
    /// The CPU tensor backend when training runs on a CPU Vulkan driver (lavapipe, where
    /// convolutions are ~10× slower than on a CPU tensor backend: docs/generated/mask_features.md; Flex, docs/generated/cpu_backends.md), else the training
    /// device.
    #[default]
    Auto,
    /// The training device.
    Train,
    /// The CPU tensor backend ([`crate::device::cpu_device`], Flex).
    Cpu,
}

impl FeatureDevice {
    /// The device this choice means for a run on `train_device`.
    pub fn resolve(self, train_device: &burn::tensor::Device) -> burn::tensor::Device {
        match self {
            Self::Cpu => crate::device::cpu_device(),
            Self::Auto => crate::device::auxiliary_device(train_device),
            Self::Train => train_device.clone(),
        }
    }
}

/// Mask MLP and supervision settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MaskConfig {
    /// Feature backbone. With `mobilenet_v2` and a missing weights file the random CNN is used
    /// with a warning.
    pub backbone: BackboneKind,
    /// MobileNetV2 safetensors file.
    pub weights: String,
    /// Where the mask runs: backbone, cached features, MLP, its loss, backward and Adam (the
    /// loss masks are moved to the training device).
    pub feature_device: FeatureDevice,
    /// MobileNetV2 blocks whose outputs are concatenated (6: 32 ch stride 8, 13: 96 ch stride
    /// 16); shallower taps are average-pooled to the deepest tap's grid.
    pub taps: Vec<usize>,
    /// MobileNetV2 blocks whose features are compared between render and ground truth for the
    /// feature-agreement target τ_f (block 6: 32 ch, stride 8). Shallower than `taps` because
    /// the early, blurry renders of short CPU schedules must still match the sharp photos where
    /// the scene is static (docs/masks.md: cos 0.80–0.87 for a σ = 2 px blurred render with
    /// block 6, 0.61–0.68 with block 13, whose τ_f would be ≈ 0 everywhere).
    pub supervision_taps: Vec<usize>,
    /// Feature grid side of the mask MLP's input and of the fine supervision (DINOv2: 36).
    pub fine_grid: usize,
    /// Feature grid side of the coarse supervision before `stages.bootstrap` (DINOv2: 16).
    pub coarse_grid: usize,
    /// Hidden units of the MLP (16).
    pub hidden: usize,
    /// Adam learning rate of the MLP (1e-3).
    pub lr: f64,
    /// Static where `m > threshold` (0.25).
    pub threshold: f32,
    /// Side of the min-pool that erodes the static mask for the loss (7: grows the MLP's
    /// distractor region by 3 px; 1 = off). Without the residual gate this alone caps a perfect
    /// mask's precision at 0.45–0.68 on the 160-px benchmark; with it, a larger region only
    /// costs the pixels the render does not explain.
    pub erosion: usize,
    /// The residual gate (`mask::gate`): inside the eroded distractor region a pixel stays
    /// excluded only where its view's latest residual exceeds `median + gate·1.4826·MAD` of that
    /// residual map (2: beyond the view's static noise). 0: off, the reference code's mask.
    pub residual_gate: f64,
    /// Hysteresis of the gate, in the same robust deviations (`1.4826·MAD`): pixels within this
    /// many below the gate join the outliers where 4-connected to one above it (0 = off;
    /// `mask::gate::OutlierMap::with_hysteresis`). Distractors partly coloured like the scene
    /// behind them keep only their edges and other colours above the gate.
    pub gate_hysteresis: f64,
    /// Residual percentile below which pixels must be static (0.6).
    pub lower_percentile: f64,
    /// Residual percentile above which pixels may not be static (0.8).
    pub upper_percentile: f64,
    /// 0 (default, the reference code): the upper residual threshold is `upper_percentile`.
    /// A positive factor: it is `median + factor · 1.4826 · MAD` of the running residual
    /// histogram instead (never below the lower threshold), which marks only outliers rather
    /// than a fixed share of every view (`mask::residual::ResidualHistogram::robust_threshold`;
    /// an experiment of issue 42).
    pub upper_mad_factor: f64,
    /// Histogram bins on [0,1] (10 000).
    pub histogram_bins: usize,
    /// Histogram decay per step (0.95).
    pub histogram_decay: f64,
    /// Residuals are computed at 1/`coarse_factor` resolution before `stages.bootstrap` (4).
    pub coarse_factor: usize,
    /// Weight of the feature-agreement term (0.5).
    pub feature_weight: f32,
    /// Weight of the residual hinge term (0.5).
    pub residual_weight: f32,
    /// Weight of the decaying "static" prior `w·exp(−t/prior_decay)·mean(1 − m)` (2).
    pub prior_weight: f32,
}

impl Default for MaskConfig {
    fn default() -> Self {
        Self {
            backbone: BackboneKind::MobilenetV2,
            weights: "../shared/data/mobilenet_v2/mobilenet_v2.safetensors".into(),
            feature_device: FeatureDevice::Auto,
            taps: vec![6, 13],
            supervision_taps: vec![6],
            fine_grid: 36,
            coarse_grid: 16,
            hidden: 16,
            lr: 1e-3,
            threshold: 0.25,
            erosion: 7,
            residual_gate: 2.0,
            gate_hysteresis: 0.0,
            lower_percentile: 0.6,
            upper_percentile: 0.8,
            upper_mad_factor: 0.0,
            histogram_bins: 10_000,
            histogram_decay: 0.95,
            coarse_factor: 4,
            feature_weight: 0.5,
            residual_weight: 0.5,
            prior_weight: 2.0,
        }
    }
}

impl MaskConfig {
    /// Range checks; the message names the field.
    pub fn validate(&self) -> Result<(), String> {
        let check = |ok: bool, field: &str, why: &str| -> Result<(), String> {
            if ok {
                Ok(())
            } else {
                Err(format!("mask.{field} {why}"))
            }
        };
        check(
            !self.taps.is_empty() && self.taps.iter().all(|&t| t <= 17),
            "taps",
            "must list MobileNetV2 blocks in 0..=17",
        )?;
        check(
            !self.supervision_taps.is_empty() && self.supervision_taps.iter().all(|&t| t <= 17),
            "supervision_taps",
            "must list MobileNetV2 blocks in 0..=17",
        )?;
        check(self.fine_grid >= 2, "fine_grid", "must be at least 2")?;
        check(self.coarse_grid >= 2, "coarse_grid", "must be at least 2")?;
        check(self.hidden >= 1, "hidden", "must be at least 1")?;
        check(
            self.lr > 0.0 && self.lr.is_finite(),
            "lr",
            "must be positive",
        )?;
        check(
            self.threshold > 0.0 && self.threshold < 1.0,
            "threshold",
            "must be in (0,1)",
        )?;
        check(self.erosion % 2 == 1, "erosion", "must be odd (1 = off)")?;
        check(
            self.gate_hysteresis.is_finite()
                && self.gate_hysteresis >= 0.0
                && self.gate_hysteresis <= self.residual_gate,
            "gate_hysteresis",
            "must be in [0, residual_gate]",
        )?;
        check(
            self.residual_gate.is_finite() && self.residual_gate >= 0.0,
            "residual_gate",
            "must be finite and ≥ 0 (0 = off)",
        )?;
        check(
            0.0 < self.lower_percentile
                && self.lower_percentile < self.upper_percentile
                && self.upper_percentile < 1.0,
            "lower_percentile/upper_percentile",
            "must satisfy 0 < lower < upper < 1",
        )?;
        check(
            self.upper_mad_factor.is_finite() && self.upper_mad_factor >= 0.0,
            "upper_mad_factor",
            "must be finite and ≥ 0 (0 = the upper percentile)",
        )?;
        check(
            self.histogram_bins >= 2,
            "histogram_bins",
            "must be at least 2",
        )?;
        check(
            (0.0..=1.0).contains(&self.histogram_decay),
            "histogram_decay",
            "must be in [0,1]",
        )?;
        check(
            self.coarse_factor >= 1,
            "coarse_factor",
            "must be at least 1",
        )?;
        for (field, weight) in [
            ("feature_weight", self.feature_weight),
            ("residual_weight", self.residual_weight),
            ("prior_weight", self.prior_weight),
        ] {
            check(
                weight.is_finite() && weight >= 0.0,
                field,
                "must be finite and ≥ 0",
            )?;
        }
        Ok(())
    }
}
