//! The per-view outputs of a fit besides the test renders: the harmonised views' panels and
//! fill scores, the predicted masks, the training-view panels and the mask scores.

use super::data;
use super::report;
use crate::train::Trainer;
use anyhow::Result;
use std::path::Path;

/// Writes `harmonized/NAME.png` for every harmonised view — the event's own panel when it made
/// one (geometry harmonizer: input | mask | supports | warp prior | Ĥ, at the harmonizer's S),
/// else training image with the frozen mask's distractor pixels black | Ĥ — and returns
/// `(view name, panel file)` pairs for the report.
pub(super) fn write_harmonized_views(
    out: &Path,
    trainer: &Trainer,
) -> Result<Vec<(String, String)>> {
    let Some(all) = trainer.method().harmonized() else {
        return Ok(Vec::new());
    };
    let mut panels = Vec::new();
    for (view, h) in trainer.views.iter().zip(all) {
        let Some(h) = h else { continue };
        let file = format!("harmonized/{}.png", sanitize(&view.name));
        let panel = match &h.panel {
            Some(panel) => panel.clone(),
            None => {
                let hidden = view.image() * h.frozen_mask.clone().unsqueeze_dim::<3>(2);
                burn::tensor::Tensor::cat(vec![hidden, h.image.clone()], 1)
            }
        };
        crate::image_io::save_png(panel, &out.join(&file))?;
        panels.push((view.name.clone(), file));
    }
    Ok(panels)
}

/// Ĥ against `clean/NAME` for every harmonised view whose clean image exists at its training
/// size (the distractor benchmark writes them); `None` without harmonised views or clean images.
pub(super) fn harmonized_fill_scores(
    trainer: &Trainer,
    clean_dir: &Path,
) -> Result<Option<report::FillScores>> {
    let Some(all) = trainer.method().harmonized() else {
        return Ok(None);
    };
    let (mut masked, mut supervised) = (0usize, 0usize);
    let (mut se_masked, mut se_supervised, mut se_prior) = (0.0, 0.0, 0.0);
    let mut priors = true;
    for (view, h) in trainer.views.iter().zip(all) {
        let Some(h) = h else { continue };
        // Not every data folder is a benchmark: views without a clean image are not scored.
        let Ok(clean) = crate::train::harmonize::clean_image(
            clean_dir,
            &view.name,
            view.camera.width,
            view.camera.height,
        ) else {
            continue;
        };
        let fill = crate::host::to_host(h.image.clone(), "a harmonised view")?;
        let prior = match &h.prior {
            Some(p) => Some(crate::host::to_host(p.clone(), "a prior fill")?),
            None => None,
        };
        priors &= prior.is_some();
        let frozen = crate::host::to_host(h.frozen_mask.clone(), "a frozen mask")?;
        let trusted = match &h.fill {
            Some(f) => crate::host::to_host(f.clone(), "a fill mask")?,
            None => vec![1.0; frozen.len()],
        };
        let error = |image: &[f32], p: usize| {
            (0..3)
                .map(|c| ((image[p * 3 + c] - clean[p * 3 + c]) as f64).powi(2))
                .sum::<f64>()
                / 3.0
        };
        for (p, &m) in frozen.iter().enumerate() {
            if m >= 0.5 {
                continue;
            }
            let se = error(&fill, p);
            masked += 1;
            se_masked += se;
            if let Some(prior) = &prior {
                se_prior += error(prior, p);
            }
            if trusted[p] >= 0.5 {
                supervised += 1;
                se_supervised += se;
            }
        }
    }
    if masked == 0 {
        return Ok(None);
    }
    let psnr = |se: f64, n: usize| -10.0 * (se / n.max(1) as f64).max(1e-12).log10();
    Ok(Some(report::FillScores {
        psnr_in_mask: psnr(se_masked, masked),
        psnr_supervised: psnr(se_supervised, supervised),
        supervised_share: supervised as f64 / masked as f64,
        masked_pixels: masked,
        prior_psnr_in_mask: priors.then(|| psnr(se_prior, masked)),
    }))
}

/// Mask scores (when the data has ground-truth masks) and `(view name, panel file)` pairs.
pub(super) type TrainViewOutputs = (
    Option<crate::mask::scores::MaskScores>,
    Vec<(String, String)>,
);

/// Training views shown as panels in the report.
const REPORT_TRAIN_PANELS: usize = 6;

/// Writes `masks/NAME.png` (predicted distractor probability `1 − m`, white = distractor) for
/// every training view of a masked method and `train_views/NAME.png` panels (image | truth |
/// loss mask overlay | render) for the first few; scores the loss masks against the data's
/// ground-truth masks (all-static for `vanilla`). Validation views (`sizing.validation_views`)
/// never trained: their panels are labelled so, and they are left out of the mask scores.
pub(super) fn write_train_views(
    out: &Path,
    trainer: &Trainer,
    prepared: &data::PreparedData,
) -> Result<TrainViewOutputs> {
    use burn::tensor::Tensor;
    let mut counts = crate::mask::scores::MaskCounts::default();
    let has_truth = prepared.train_masks.iter().any(Option::is_some);
    let mut panels = Vec::new();
    let host = |t: Tensor<2>| crate::host::to_host(t, "a training view's mask");
    let validation = trainer.validation_views();
    for (i, view) in trainer.views.iter().enumerate() {
        let trained = !validation.contains(&i);
        let (w, h) = (view.camera.width as usize, view.camera.height as usize);
        let device = view.device();
        let predicted = trainer.predicted_mask(i);
        let loss_mask = match &predicted {
            Some((probability, loss_mask)) => {
                let file = out
                    .join("masks")
                    .join(format!("{}.png", sanitize(&view.name)));
                crate::scene::benchmark::save_gray(
                    &host(probability.clone().neg().add_scalar(1.0))?,
                    w,
                    h,
                    &file,
                )?;
                host(loss_mask.clone())?
            }
            None => vec![1.0; w * h],
        };
        let truth = match prepared.train_masks.get(i) {
            Some(Some(truth)) => Some(truth.values()?),
            _ => None,
        };
        if let (true, Some(truth)) = (trained, &truth) {
            counts.add(&loss_mask, truth);
        }
        if i < REPORT_TRAIN_PANELS {
            let truth = truth.unwrap_or(vec![0.0; w * h]);
            let grey = |v: Vec<f32>| {
                Tensor::<3>::from_data(burn::tensor::TensorData::new(v, [h, w, 1]), &device)
                    .repeat_dim(2, 3)
            };
            let keep = Tensor::<3>::from_data(
                burn::tensor::TensorData::new(loss_mask, [h, w, 1]),
                &device,
            );
            let red = Tensor::<1>::from_floats([1.0, 0.0, 0.0], &device).reshape([1, 1, 3]);
            let overlay = view.image() * keep.clone()
                + (view.image().mul_scalar(0.4) + red.mul_scalar(0.6)) * keep.neg().add_scalar(1.0);
            let render = crate::train::eval::quantise(trainer.render(&view.camera));
            let panel = Tensor::cat(vec![view.image(), grey(truth), overlay, render], 1);
            let file = format!("train_views/{}.png", sanitize(&view.name));
            crate::image_io::save_png(panel, &out.join(&file))?;
            let label = if trained {
                view.name.clone()
            } else {
                format!("{} (validation view: never trained)", view.name)
            };
            panels.push((label, file));
        }
    }
    Ok((has_truth.then(|| counts.scores()), panels))
}

/// A view name as a file name (`images/0005.jpg` → `images_0005`).
pub(super) fn sanitize(name: &str) -> String {
    let stem = name.rsplit_once('.').map_or(name, |(s, _)| s);
    stem.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}
