//! Test-view evaluation: render, quantise to 8 bits (the PNG protocol of docs/method.md §7), then
//! PSNR, SSIM (valid windows) and LPIPS(AlexNet) against the ground truth.

use super::trainer::{TrainView, Trainer};
use crate::fused_ssim::ssim_value;
use crate::lpips::Lpips;
use crate::metrics::{SsimPadding, psnr};
use burn::tensor::Tensor;
use serde::{Deserialize, Serialize};

/// Metrics of one test view.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ViewMetrics {
    /// View name.
    pub name: String,
    /// PSNR in dB.
    pub psnr: f64,
    /// SSIM (11-tap Gaussian, σ 1.5, valid windows).
    pub ssim: f64,
    /// LPIPS(AlexNet); `None` when the weights were not available.
    pub lpips: Option<f64>,
}

/// Mean of each metric over views (LPIPS only over views that have it).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MeanMetrics {
    /// Mean PSNR.
    pub psnr: f64,
    /// Mean SSIM.
    pub ssim: f64,
    /// Mean LPIPS, `None` without weights.
    pub lpips: Option<f64>,
}

/// Averages per-view metrics.
pub fn mean(views: &[ViewMetrics]) -> MeanMetrics {
    let n = views.len().max(1) as f64;
    let lpips: Vec<f64> = views.iter().filter_map(|v| v.lpips).collect();
    MeanMetrics {
        psnr: views.iter().map(|v| v.psnr).sum::<f64>() / n,
        ssim: views.iter().map(|v| v.ssim).sum::<f64>() / n,
        lpips: (!lpips.is_empty()).then(|| lpips.iter().sum::<f64>() / lpips.len() as f64),
    }
}

/// Rounds to the nearest 8-bit level (what a saved PNG holds).
pub fn quantise(image: Tensor<3>) -> Tensor<3> {
    image
        .clamp(0.0, 1.0)
        .mul_scalar(255.0)
        .round()
        .div_scalar(255.0)
}

/// Renders every view in `views` and scores it; calls `each(view, render)` with the quantised
/// `[H,W,3]` render so callers can save images without rendering twice.
pub fn evaluate(
    trainer: &Trainer,
    views: &[TrainView],
    lpips: Option<&Lpips>,
    mut each: impl FnMut(&TrainView, Tensor<3>),
) -> Vec<ViewMetrics> {
    views
        .iter()
        .map(|view| {
            let render = quantise(trainer.render(&view.camera));
            let metrics = ViewMetrics {
                name: view.name.clone(),
                psnr: psnr(render.clone(), view.image.clone()),
                ssim: ssim_value(render.clone(), view.image.clone(), SsimPadding::Valid),
                lpips: lpips.map(|net| net.distance_value(render.clone(), view.image.clone())),
            };
            each(view, render);
            metrics
        })
        .collect()
}
