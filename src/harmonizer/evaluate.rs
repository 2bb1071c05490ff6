//! Held-out evaluation of the harmonizer: [`evaluate_lact`] for the pure LaCT (the model, its
//! plain update, mean fill, nearest-support copy, composited model) and [`evaluate_geometry`]
//! for the geometry-conditioned harmonizer (issue 15): the model beside its
//! baselines — `mean_fill`, `render` (the target's render alone), `warp_prior` (the prior
//! alone), `nearest_view` (the perfect-depth oracle, rendered scenes only) and `plain_update`
//! (same weights, β ≡ 1), and for information `uncorrected_prior` (the prior without its
//! per-view exposure correction) and the hand-made candidates of the mixing head,
//! `local_render` (the corrected render shifted by the target's error around the hole) and
//! `candidate_mean` (mean of the corrected render and valid corrected warps) — per held-out scene, with PSNR inside the mask, whole-view PSNR and
//! whole-view LPIPS (every prediction keeps the real pixels outside the mask), and the bar the
//! issue sets: inside the mask the model beats both `render` and `warp_prior` by ≥ 1 dB PSNR and
//! has lower LPIPS, on every scene.

use super::data::{Example, GeometryExample};
use super::model::Harmonizer;
use super::train::{geometry_predictions, predictions, weighted_psnr};
use crate::lpips::Lpips;
use anyhow::Result;
use burn::tensor::{Device, Tensor, TensorData};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;

/// PSNR margin over `render` and `warp_prior` inside the mask the model must reach (issue 15).
pub const REQUIRED_MARGIN_DB: f64 = 1.0;

/// Names of the predictions, in the order of [`ExampleRow`].
pub const PREDICTIONS: [&str; 9] = [
    "model",
    "plain_update",
    "render",
    "warp_prior",
    "mean_fill",
    "nearest_view",
    "uncorrected_prior",
    "local_render",
    "candidate_mean",
];

/// Mean scores of one prediction over some examples.
#[derive(Clone, Debug, Default, Serialize, PartialEq)]
pub struct Scores {
    /// PSNR inside the mask, dB.
    pub psnr_masked: f64,
    /// PSNR of the whole view, dB.
    pub psnr_full: f64,
    /// LPIPS (AlexNet) of the whole view, when the weights were given.
    pub lpips_full: Option<f64>,
    /// Examples scored.
    pub examples: usize,
}

/// Whether a scene passes the bar, and by how much.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Bar {
    /// Model − best of (`render`, `warp_prior`) PSNR inside the mask, dB.
    pub margin_db: f64,
    /// Model LPIPS − best of their LPIPS (negative = better), when measured.
    pub lpips_margin: Option<f64>,
    /// `margin_db ≥ 1` and `lpips_margin < 0`.
    pub passes: bool,
}

/// The evaluation of one model on held-out examples.
#[derive(Clone, Debug, Serialize)]
pub struct GeometryEvaluation {
    /// All examples: prediction name → scores.
    pub overall: BTreeMap<String, Scores>,
    /// Per scene: prediction name → scores.
    pub by_scene: BTreeMap<String, BTreeMap<String, Scores>>,
    /// Per scene: the bar.
    pub bar: BTreeMap<String, Bar>,
    /// Forward seconds per target view (mean over the examples).
    pub seconds_per_target_view: f64,
}

impl GeometryEvaluation {
    /// Whether every scene passes the bar.
    pub fn passes(&self) -> bool {
        !self.bar.is_empty() && self.bar.values().all(|b| b.passes)
    }
}

/// Names of the pure-LaCT predictions, in the order [`evaluate_lact`] scores them.
pub const LACT_PREDICTIONS: [&str; 5] = [
    "model",
    "plain_update",
    "mean_fill",
    "nearest_view",
    "model_composited",
];

/// (PSNR inside the mask, whole-view PSNR, whole-view LPIPS) of one prediction of one example.
type ExampleScore = (f64, f64, Option<f64>);
/// Every prediction's score of one example, in the order of its names (`None`: not available).
type ExampleRow = Vec<Option<ExampleScore>>;

/// Per-prediction mean scores of `rows` (scene, row), over all rows and per scene.
type ScoreTables = (
    BTreeMap<String, Scores>,
    BTreeMap<String, BTreeMap<String, Scores>>,
);

fn score_tables(names: &[&str], rows: &[(String, ExampleRow)]) -> ScoreTables {
    let table = |chosen: Vec<&ExampleRow>| -> BTreeMap<String, Scores> {
        names
            .iter()
            .enumerate()
            .map(|(j, name)| (name.to_string(), mean(&chosen, j)))
            .filter(|(_, s)| s.examples > 0)
            .collect()
    };
    let overall = table(rows.iter().map(|r| &r.1).collect());
    let mut scenes: Vec<&String> = rows.iter().map(|r| &r.0).collect();
    scenes.sort();
    scenes.dedup();
    let by_scene = scenes
        .into_iter()
        .map(|scene| {
            let chosen = rows
                .iter()
                .filter(|r| &r.0 == scene)
                .map(|r| &r.1)
                .collect();
            (scene.clone(), table(chosen))
        })
        .collect();
    (overall, by_scene)
}

/// The score of `prediction` `[S][S][3]` against `truth` (`hidden` `[S][S]`: 1 inside the
/// mask), with LPIPS when `lpips` is given.
fn score_prediction(
    prediction: &[f32],
    truth: &[f32],
    hidden: &[f32],
    s: usize,
    lpips: Option<(&Lpips, &Device)>,
) -> Result<ExampleScore> {
    let lp = match lpips {
        Some((net, dev)) => {
            let t = |v: &[f32]| Tensor::<3>::from_data(TensorData::new(v.to_vec(), [s, s, 3]), dev);
            Some(crate::host::to_host(net.distance(t(prediction), t(truth)), "LPIPS")?[0] as f64)
        }
        None => None,
    };
    Ok((
        weighted_psnr(prediction, truth, Some(hidden)),
        weighted_psnr(prediction, truth, None),
        lp,
    ))
}

/// Writes `path`: the `[S][S][3]` images side by side.
fn save_panel(images: &[&[f32]], s: usize, device: &Device, path: &Path) -> Result<()> {
    let row: Vec<Tensor<3>> = images
        .iter()
        .map(|v| Tensor::<3>::from_data(TensorData::new(v.to_vec(), [s, s, 3]), device))
        .collect();
    crate::image_io::save_png(Tensor::cat(row, 1), path)
}

fn mean(rows: &[&ExampleRow], j: usize) -> Scores {
    let chosen: Vec<ExampleScore> = rows.iter().filter_map(|r| r[j]).collect();
    let n = chosen.len().max(1) as f64;
    let lpips: Option<Vec<f64>> = chosen.iter().map(|c| c.2).collect();
    Scores {
        psnr_masked: chosen.iter().map(|c| c.0).sum::<f64>() / n,
        psnr_full: chosen.iter().map(|c| c.1).sum::<f64>() / n,
        lpips_full: lpips
            .filter(|l| !l.is_empty())
            .map(|l| l.iter().sum::<f64>() / n),
        examples: chosen.len(),
    }
}

fn bar_of(scores: &BTreeMap<String, Scores>) -> Bar {
    let model = &scores["model"];
    let (render, prior) = (&scores["render"], &scores["warp_prior"]);
    let margin_db = model.psnr_masked - render.psnr_masked.max(prior.psnr_masked);
    let lpips_margin = match (model.lpips_full, render.lpips_full, prior.lpips_full) {
        (Some(m), Some(r), Some(p)) => Some(m - r.min(p)),
        _ => None,
    };
    Bar {
        margin_db,
        lpips_margin,
        passes: margin_db >= REQUIRED_MARGIN_DB && lpips_margin.is_none_or(|l| l < 0.0),
    }
}

/// Scores `model` and the baselines on `examples`; with `lpips` (on its own device) the
/// whole-view LPIPS too; with `panels`, writes `panels/K.png` for the first `panel_count`
/// examples (masked target | render | warp prior | model | truth).
pub fn evaluate_geometry(
    model: &Harmonizer,
    examples: &[GeometryExample],
    device: &Device,
    lpips: Option<(&Lpips, &Device)>,
    panels: Option<(&Path, usize)>,
) -> Result<GeometryEvaluation> {
    let s = model.image_size();
    let mut rows = Vec::with_capacity(examples.len());
    let mut seconds = 0.0;
    for (k, ex) in examples.iter().enumerate() {
        let timer = std::time::Instant::now();
        let p = geometry_predictions(model, ex, device)?;
        // Two network passes (configured + plain update); the baselines cost nothing.
        seconds += timer.elapsed().as_secs_f64() / 2.0;
        let all: [Option<&Vec<f32>>; PREDICTIONS.len()] = [
            Some(&p.model),
            Some(&p.plain_update),
            Some(&p.render),
            Some(&p.warp_prior),
            Some(&p.mean_fill),
            p.nearest_view.as_ref(),
            Some(&p.uncorrected_prior),
            Some(&p.local_render),
            Some(&p.candidate_mean),
        ];
        let row = all
            .iter()
            .map(|prediction| {
                prediction
                    .map(|v| score_prediction(v, &ex.target_rgb, &ex.hidden, s, lpips))
                    .transpose()
            })
            .collect::<Result<ExampleRow>>()?;
        rows.push((ex.scene.clone(), row));
        if let Some((dir, count)) = panels
            && k < count
        {
            let images: [&[f32]; 5] = [
                &ex.input.target_rgb,
                &p.render,
                &p.warp_prior,
                &p.model,
                &ex.target_rgb,
            ];
            save_panel(&images, s, device, &dir.join(format!("{k}.png")))?;
        }
    }
    let (overall, by_scene) = score_tables(&PREDICTIONS, &rows);
    let bar = by_scene
        .iter()
        .map(|(scene, scores)| (scene.clone(), bar_of(scores)))
        .collect();
    Ok(GeometryEvaluation {
        overall,
        by_scene,
        bar,
        seconds_per_target_view: seconds / examples.len().max(1) as f64,
    })
}

/// The evaluation of a pure-LaCT model on held-out examples.
#[derive(Clone, Debug, Serialize)]
pub struct LactEvaluation {
    /// All examples: prediction name ([`LACT_PREDICTIONS`]) → scores.
    pub overall: BTreeMap<String, Scores>,
    /// Per scene: prediction name → scores.
    pub by_scene: BTreeMap<String, BTreeMap<String, Scores>>,
    /// Forward seconds per target view (mean over the examples).
    pub seconds_per_target_view: f64,
    /// Examples whose `nearest_view` used depth reprojection (rendered scenes); the others
    /// copied the same image position (photos).
    pub nearest_view_with_depth: usize,
}

/// Scores a pure-LaCT `model` on `examples`: the model (mask-aware), the same weights with the
/// plain update, the mean-colour fill, the nearest-support copy, and the model with the real
/// pixels outside the mask (`model_composited`, docs/method.md D5); with `lpips` the whole-view
/// LPIPS; with `panels`, `panels/K.png` for the first `panel_count` examples (masked target |
/// model | plain update | mean fill | truth).
pub fn evaluate_lact(
    model: &Harmonizer,
    examples: &[Example],
    device: &Device,
    lpips: Option<(&Lpips, &Device)>,
    panels: Option<(&Path, usize)>,
) -> Result<LactEvaluation> {
    let s = model.image_size();
    let mut rows = Vec::with_capacity(examples.len());
    let mut seconds = 0.0;
    for (k, ex) in examples.iter().enumerate() {
        let timer = std::time::Instant::now();
        let [aware, plain, mean_fill, nearest] = predictions(model, ex, device)?;
        seconds += timer.elapsed().as_secs_f64() / 2.0; // two network passes (aware + plain)
        let visible: Vec<f32> = ex.hidden.iter().map(|h| 1.0 - h).collect();
        let composited = super::warp::composite(&ex.target_rgb, &visible, &aware);
        let all = [&aware, &plain, &mean_fill, &nearest, &composited];
        let row = all
            .iter()
            .map(|v| score_prediction(v, &ex.target_rgb, &ex.hidden, s, lpips).map(Some))
            .collect::<Result<ExampleRow>>()?;
        rows.push((ex.scene.clone(), row));
        if let Some((dir, count)) = panels
            && k < count
        {
            let masked = super::warp::composite(&ex.target_rgb, &visible, &vec![0.0; 3 * s * s]);
            let images: [&[f32]; 5] = [&masked, &aware, &plain, &mean_fill, &ex.target_rgb];
            save_panel(&images, s, device, &dir.join(format!("{k}.png")))?;
        }
    }
    let (overall, by_scene) = score_tables(&LACT_PREDICTIONS, &rows);
    Ok(LactEvaluation {
        overall,
        by_scene,
        seconds_per_target_view: seconds / examples.len().max(1) as f64,
        nearest_view_with_depth: examples.iter().filter(|e| e.depths.is_some()).count(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scores(psnr_masked: f64, lpips: f64) -> Scores {
        Scores {
            psnr_masked,
            psnr_full: 30.0,
            lpips_full: Some(lpips),
            examples: 1,
        }
    }

    #[test]
    fn the_bar_needs_a_db_over_the_better_baseline_and_lower_lpips() {
        let table = |m: f64, ml: f64| {
            BTreeMap::from([
                ("model".to_string(), scores(m, ml)),
                ("render".to_string(), scores(20.0, 0.10)),
                ("warp_prior".to_string(), scores(24.0, 0.08)),
            ])
        };
        assert!(bar_of(&table(25.1, 0.07)).passes);
        assert!(!bar_of(&table(24.9, 0.07)).passes, "0.9 dB is not enough");
        assert!(!bar_of(&table(26.0, 0.09)).passes, "LPIPS must be lower");
        assert!((bar_of(&table(25.5, 0.07)).margin_db - 1.5).abs() < 1e-9);
    }
}
