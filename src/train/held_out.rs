//! The pixels the automatic sizing judges its choices on: **held out** (views no step trains
//! on — the validation views, else the SH check views held out of the bands) and **static by
//! the fit's own account** (docs/sizing.md, "Judged on held-out static pixels").
//!
//! Why: a held-out view of a cluttered capture carries its distractors, which no model fits,
//! so their error sits in every PSNR read on it and dilutes what a band or a prune changes on
//! the scene. On a procedural benchmark scene at low occlusion the validation views read the
//! drop of SH band 2 at −0.016 dB while it cost the clean test views 1.60 dB (issue 40): with
//! a distractor's squared error near 0.1 on a tenth of a view and the static pixels' near
//! 10⁻⁴, a 1.6 dB change of the static error moves the whole view's by about 0.01 dB.
//!
//! A pixel of a held-out view is static when the method's loss mask keeps it
//! ([`Trainer::fitted_pixels`]: the mask MLP's prediction for the masked methods, every pixel
//! for a fit without a mask) **and** some model of the comparison explains it: the smallest of
//! its residuals `mean_c |R − I|` against the compared renders is no outlier of the view's own
//! static noise, `median + sizing.static_outlier_factor · 1.4826 · MAD` over the kept pixels
//! ([`crate::mask::gate::outlier_threshold`]) taken between [`STATIC_RESIDUAL_FLOOR`] and
//! [`STATIC_RESIDUAL_CEILING`], and no neighbour is an outlier (a distractor's soft edge). A distractor in a view no step trained on was
//! never fitted, so no model explains it and its residual stands far above that noise whatever
//! share of the view it takes, as long as static pixels are the majority. The smallest residual
//! and the floor, because the set must not select on which model is better: a set taken from
//! the render with a band keeps the pixels the band happens to fit and drops those it misses.
//! On 16 views with per-view brightness offsets (`tests/training/sizing_held_out.rs`; the band
//! costs novel views 1.7 dB), with one block distractor per validation view, the set cut at
//! 3·MAD of the render with the band read the band at +2.26 dB and the set of the smaller
//! residual at +1.11 dB; with the test's striped distractor the smaller residual's set read
//! +0.32 dB where the distractor-free pixels read −0.11 dB, and with the floor and the
//! dilation −0.07 dB. Each comparison scores both its models on the one set.

use super::Trainer;
use crate::mask::gate::outlier_threshold;
use burn::tensor::{Tensor, TensorData};

/// Residuals up to this (`mean_c |R − I|`, colours in [0,1]) are static whatever the view's
/// noise: the RMSE of a 20 dB fit, the worst rows of the benchmark table (fox). Without a
/// floor the threshold follows the better model of a comparison down to its own noise, and
/// the pixels it misses by more — where the other model may well be right — leave the set
/// (the module docs' measurements). A distractor in a view no step trained on stands above it
/// by its whole contrast.
const STATIC_RESIDUAL_FLOOR: f32 = 0.1;

/// Residuals above this are distractors whatever the view's noise: a quarter of the colour
/// range, which no static pixel of a fit worth sizing misses by. The noise estimate assumes
/// static pixels are most of the view; where distractors are, the median is theirs and the
/// threshold would call them static, and the ceiling takes them out, so that the set is small
/// and `sizing.min_static_share` keeps what it cannot judge.
const STATIC_RESIDUAL_CEILING: f32 = 0.25;

/// Outlier pixels also take their 8 neighbours out of the set: a distractor's soft edge
/// (composited with partial alpha) has residuals between the static noise and its own.
fn dilate_outliers(outlier: &[bool], width: usize, height: usize) -> Vec<bool> {
    let mut out = vec![false; outlier.len()];
    for y in 0..height {
        for x in 0..width {
            if !outlier[y * width + x] {
                continue;
            }
            for ny in y.saturating_sub(1)..(y + 2).min(height) {
                for nx in x.saturating_sub(1)..(x + 2).min(width) {
                    out[ny * width + nx] = true;
                }
            }
        }
    }
    out
}

/// The held-out static pixels of some views, fixed for one decision or a group of them.
#[derive(Clone, Debug)]
pub struct HeldOutPixels {
    /// The views read (indices into [`Trainer::views`]).
    pub views: Vec<usize>,
    /// Per view, `[H,W]` in {0,1}: 1 where the pixel is static by the fit's account.
    pub pixels: Vec<Tensor<2>>,
    /// Share of the views' pixels that are static, in [0,1].
    pub static_share: f64,
    /// Each view's share of static pixels, in [`Self::views`]' order.
    pub view_shares: Vec<f64>,
}

impl HeldOutPixels {
    /// Whether the set is large enough to decide on: at least one view, and at least
    /// `min_share` of every view's pixels (`sizing.min_static_share`; a view with none would
    /// be read on its whole image, [`crate::metrics::masked_psnr`]). Where it is not, the
    /// decisions that remove something keep it (docs/sizing.md).
    pub fn enough(&self, min_share: f64) -> bool {
        !self.views.is_empty() && self.view_shares.iter().all(|&s| s >= min_share)
    }

    /// Mean PSNR of `renders` (`[H,W,3]`, one per [`Self::views`], in order) against the
    /// views' photos over the static pixels, dB.
    pub fn psnr(&self, trainer: &Trainer, renders: &[Tensor<3>]) -> f64 {
        assert_eq!(
            renders.len(),
            self.views.len(),
            "one render per held-out view"
        );
        let pixels: Vec<Option<Tensor<2>>> = self.pixels.iter().cloned().map(Some).collect();
        trainer.mean_photo_psnr(&self.views, renders, &pixels)
    }

    /// The reading of the decisions on the Gaussian count: [`Self::colour_fitted_psnr`] under
    /// `sizing.held_out_colour_fit`, else [`Self::psnr`].
    pub fn count_psnr(&self, trainer: &Trainer, renders: &[Tensor<3>]) -> f64 {
        if trainer.config.sizing.held_out_colour_fit {
            self.colour_fitted_psnr(trainer, renders)
        } else {
            self.psnr(trainer, renders)
        }
    }

    /// Mean PSNR of `renders` (as in [`Self::psnr`]) after each view's own least-squares
    /// affine colour fit `a_c · R + b_c` per channel over its static pixels, dB: what the
    /// render shows up to the view's exposure and white balance, which no step fitted. Each
    /// render gets its own fit, so two models are compared each at its best colour match.
    pub fn colour_fitted_psnr(&self, trainer: &Trainer, renders: &[Tensor<3>]) -> f64 {
        assert_eq!(
            renders.len(),
            self.views.len(),
            "one render per held-out view"
        );
        let total: f64 = self
            .views
            .iter()
            .zip(renders)
            .zip(&self.pixels)
            .map(|((&v, render), mask)| {
                colour_fitted_view_psnr(render.clone(), trainer.views[v].image(), mask.clone())
            })
            .sum();
        total / self.views.len().max(1) as f64
    }
}

/// PSNR of `render` against `photo` (`[H,W,3]`) over `mask` (`[H,W]` in {0,1}) after the
/// least-squares affine fit per channel of the render to the photo over the mask, dB. Fewer
/// than 2 pixels: the plain masked PSNR.
fn colour_fitted_view_psnr(render: Tensor<3>, photo: Tensor<3>, mask: Tensor<2>) -> f64 {
    let [h, w, c] = render.dims();
    let m = mask.reshape([h, w, 1]);
    let count = m.clone().sum().into_scalar::<f32>() as f64;
    if count < 2.0 {
        return crate::metrics::masked_psnr(render, photo, m.reshape([h, w]));
    }
    let n = count as f32;
    // Per-channel means, centred products and the fit `a = cov / var`, `b = m_p − a·m_r`.
    let mean = |t: Tensor<3>| (t * m.clone()).sum_dim(0).sum_dim(1).div_scalar(n);
    let (mr, mp) = (mean(render.clone()), mean(photo.clone()));
    let (dr, dp) = (render.clone() - mr.clone(), photo.clone() - mp.clone());
    let var = mean(dr.clone() * dr.clone());
    let cov = mean(dr * dp);
    let a = cov / var.clamp_min(COLOUR_FIT_MIN_VARIANCE);
    let b = mp - a.clone() * mr;
    let fitted = render * a + b;
    let se = ((fitted - photo).powi_scalar(2) * m)
        .sum()
        .into_scalar::<f32>() as f64;
    -10.0 * (se / (count * c as f64)).max(1e-20).log10()
}

/// Smallest render variance per channel a colour fit divides by: a flat render channel gets
/// a gain near 0 and its photo's mean, not a division by 0.
const COLOUR_FIT_MIN_VARIANCE: f32 = 1e-8;

impl Trainer {
    /// The held-out static pixels of `views` (see the module docs) for a comparison of the
    /// models that rendered `references` (each `[H,W,3]` renders of `views`, in order): the
    /// method's fitted pixels without the outliers of each view's smallest residual over the
    /// references.
    pub fn held_out_static_pixels(
        &self,
        views: &[usize],
        references: &[&[Tensor<3>]],
    ) -> anyhow::Result<HeldOutPixels> {
        assert!(
            references.iter().all(|r| r.len() == views.len()),
            "one reference render per view"
        );
        let factor = self.config.sizing.static_outlier_factor;
        let (mut kept, mut total) = (0.0f64, 0.0f64);
        let mut pixels = Vec::with_capacity(views.len());
        let mut view_shares = Vec::with_capacity(views.len());
        for (i, &v) in views.iter().enumerate() {
            let image = self.views[v].image();
            let [h, w, _] = image.dims();
            let smallest = references
                .iter()
                .map(|r| (r[i].clone() - image.clone()).abs().mean_dim(2))
                .reduce(|a, b| a.min_pair(b))
                .expect("at least one reference");
            let residual =
                crate::host::to_host(smallest.reshape([h * w]), "a held-out view's residual map")?;
            let base = match self.fitted_pixels(v) {
                Some(mask) => {
                    crate::host::to_host(mask.reshape([h * w]), "a held-out view's fitted pixels")?
                }
                None => vec![1.0; h * w],
            };
            let static_residuals: Vec<f32> = residual
                .iter()
                .zip(&base)
                .filter(|&(_, &b)| b >= 0.5)
                .map(|(&r, _)| r)
                .collect();
            let threshold = outlier_threshold(&static_residuals, factor)
                .clamp(STATIC_RESIDUAL_FLOOR, STATIC_RESIDUAL_CEILING);
            // NaN counts as an outlier: a broken render explains nothing.
            let outlier: Vec<bool> = residual
                .iter()
                .map(|&r| r.is_nan() || r > threshold)
                .collect();
            let outlier = dilate_outliers(&outlier, w, h);
            let mask: Vec<f32> = outlier
                .iter()
                .zip(&base)
                .map(|(&o, &b)| f32::from(b >= 0.5 && !o))
                .collect();
            let view_kept = mask.iter().map(|&m| f64::from(m)).sum::<f64>();
            view_shares.push(view_kept / (h * w).max(1) as f64);
            kept += view_kept;
            total += (h * w) as f64;
            pixels.push(Tensor::<2>::from_data(
                TensorData::new(mask, [h, w]),
                self.device(),
            ));
        }
        Ok(HeldOutPixels {
            views: views.to_vec(),
            pixels,
            static_share: if total > 0.0 { kept / total } else { 0.0 },
            view_shares,
        })
    }

    /// The views the after-fit choices and the SH checks read as held out: the validation
    /// views (they train with nothing), else under `sizing.sh_holdout` the SH check views
    /// held out of the bands; none on a sparse capture whose bands followed the ramp (no view
    /// was held out) or with neither.
    pub fn held_out_views(&self) -> Vec<usize> {
        let cfg = &self.config.sizing;
        if !self.validation_views().is_empty() {
            return self.validation_views().to_vec();
        }
        if cfg.auto_sh && cfg.sh_holdout && self.sparse_sh_ceiling().is_none() {
            return self.sh_check_views();
        }
        Vec::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image(values: Vec<f32>, device: &burn::tensor::Device) -> Tensor<3> {
        let n = values.len() / 3;
        Tensor::from_data(TensorData::new(values, [1, n, 3]), device)
    }

    #[test]
    fn the_colour_fit_removes_a_views_exposure_and_keeps_what_it_cannot_fit() {
        let device = crate::device::cpu_device();
        let n = 200;
        let photo: Vec<f32> = (0..3 * n)
            .map(|i| 0.1 + 0.8 * ((i as f32 * 0.618_034).fract()))
            .collect();
        // The same scene under another exposure and white balance: gain and offset per channel.
        let exposed: Vec<f32> = photo
            .iter()
            .enumerate()
            .map(|(i, &p)| [0.8, 0.9, 1.1][i % 3] * p + [0.05, -0.02, 0.01][i % 3])
            .collect();
        let mask = Tensor::<2>::ones([1, n], &device);
        let (p, e) = (image(photo.clone(), &device), image(exposed, &device));
        let plain = crate::metrics::masked_psnr(e.clone(), p.clone(), mask.clone());
        let fitted = colour_fitted_view_psnr(e, p.clone(), mask.clone());
        assert!(
            plain < 30.0 && fitted > 60.0,
            "plain {plain:.1}, fitted {fitted:.1} dB"
        );
        // Per-pixel errors no affine map removes stay: noise of ±0.05 reads about the same.
        let noisy: Vec<f32> = photo
            .iter()
            .enumerate()
            .map(|(i, &x)| x + 0.05 * if (i * 7919) % 2 == 0 { 1.0 } else { -1.0 })
            .collect();
        let noisy = image(noisy, &device);
        let plain = crate::metrics::masked_psnr(noisy.clone(), p.clone(), mask.clone());
        let fitted = colour_fitted_view_psnr(noisy, p, mask);
        assert!(
            (fitted - plain).abs() < 0.5,
            "plain {plain:.2}, fitted {fitted:.2} dB"
        );
    }
}
