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

/// Where an evaluation's time went, seconds summed over its views. Each metric reads its
/// value back, so the parts need no extra device syncs.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct EvalTiming {
    /// Views evaluated.
    pub views: usize,
    /// Rendering and quantising.
    pub render_s: f64,
    /// PSNR and SSIM.
    pub psnr_ssim_s: f64,
    /// LPIPS (zero without weights).
    pub lpips_s: f64,
    /// The caller's `each` (saving images).
    pub each_s: f64,
}

impl EvalTiming {
    /// Total seconds.
    pub fn total_s(&self) -> f64 {
        self.render_s + self.psnr_ssim_s + self.lpips_s + self.each_s
    }

    /// One line for logs: `9 views in 12.3 s (render …, PSNR+SSIM …, LPIPS …, images …)`.
    pub fn summary(&self) -> String {
        format!(
            "{} views in {:.1} s (render {:.1} s, PSNR+SSIM {:.1} s, LPIPS {:.1} s, images {:.1} s)",
            self.views,
            self.total_s(),
            self.render_s,
            self.psnr_ssim_s,
            self.lpips_s,
            self.each_s
        )
    }
}

/// Renders every view in `views` and scores it; calls `each(view, render)` with the quantised
/// `[H,W,3]` render so callers can save images without rendering twice.
pub fn evaluate(
    trainer: &Trainer,
    views: &[TrainView],
    lpips: Option<&Lpips>,
    each: impl FnMut(&TrainView, Tensor<3>),
) -> Vec<ViewMetrics> {
    evaluate_timed(trainer, views, lpips, each).0
}

/// [`evaluate`], also returning where its time went.
pub fn evaluate_timed(
    trainer: &Trainer,
    views: &[TrainView],
    lpips: Option<&Lpips>,
    mut each: impl FnMut(&TrainView, Tensor<3>),
) -> (Vec<ViewMetrics>, EvalTiming) {
    let mut timing = EvalTiming {
        views: views.len(),
        ..EvalTiming::default()
    };
    let lap = |t: &mut std::time::Instant| {
        let s = t.elapsed().as_secs_f64();
        *t = std::time::Instant::now();
        s
    };
    let metrics = views
        .iter()
        .map(|view| {
            let mut t = std::time::Instant::now();
            let render = quantise(trainer.render(&view.camera));
            let psnr = psnr(render.clone(), view.image());
            // PSNR's read-back waited for the render: charge it there.
            timing.render_s += lap(&mut t);
            let ssim = ssim_value(render.clone(), view.image(), SsimPadding::Valid);
            timing.psnr_ssim_s += lap(&mut t);
            let lpips = lpips.map(|net| net.distance_value(render.clone(), view.image()));
            timing.lpips_s += lap(&mut t);
            each(view, render);
            timing.each_s += lap(&mut t);
            ViewMetrics {
                name: view.name.clone(),
                psnr,
                ssim,
                lpips,
            }
        })
        .collect();
    (metrics, timing)
}
