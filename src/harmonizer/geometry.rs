//! Fitted-scene geometry for harmonizer training (issue 15): each training scene is fitted once
//! with a cheap 3DGS preset on part of its views, cached as a PLY, and rendered from every view
//! (colour and depth) so that training examples carry the same kind of evidence as the
//! harmonisation event — a geometry with real fitting errors, not the perfect one.
//!
//! Which views are fitted: every other support view (`fitted`); training targets are the views
//! left out of the fit, so their renders are novel views of surfaces the fit saw from elsewhere
//! — at the event the target's masked region was likewise never fitted in that view.

use super::data::ViewSet;
use crate::gaussians::{GaussianData, Gaussians};
use crate::render::{RenderOptions, render};
use crate::train::{TrainConfig, TrainView, Trainer};
use anyhow::{Context, Result};
use burn::tensor::Device;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// What a cached fit records beside its PLY.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct FitRecord {
    /// Scene name.
    pub scene: String,
    /// Names of the fitted views.
    pub fitted_views: Vec<String>,
    /// Camera centres of the fitted views (a cache made with other cameras is refused).
    pub camera_centres: Vec<[f32; 3]>,
    /// How the fit was initialised (`points` or `random`).
    pub init: String,
    /// Iterations run.
    pub iterations: usize,
    /// Gaussians at the end.
    pub gaussians: usize,
    /// Wall time of the fit, seconds.
    pub seconds: f64,
    /// Mean PSNR of the renders of the fitted views, dB.
    pub fitted_psnr: f64,
    /// Mean PSNR of the renders of the views left out of the fit, dB.
    pub held_out_psnr: f64,
    /// Loaded from the cache (not fitted by this call); not stored.
    #[serde(skip)]
    pub cached: bool,
}

/// A file-system-safe name for `scene`.
pub fn slug(scene: &str) -> String {
    scene
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
        .collect::<String>()
        .trim_matches('_')
        .to_string()
}

/// Marks every other support view of `set` as fitted (the rest are left out).
pub fn choose_fitted(set: &mut ViewSet) {
    let mut k = 0;
    for view in &mut set.views {
        view.fitted = view.support && k % 2 == 0;
        if view.support {
            k += 1;
        }
    }
}

/// How [`fit_views`] initialises `set`: from its points when it has them, else randomly.
pub fn init_kind(set: &ViewSet) -> &'static str {
    if set.points.as_ref().is_some_and(|p| !p.positions.is_empty()) {
        "points"
    } else {
        "random"
    }
}

/// Fits `set`'s fitted views with `config` from its points (the 3DGS point initialisation) or,
/// without points, from a random initialisation in the cameras' focus cube (seed `seed`), on
/// `device`; shows a progress bar when `progress`.
pub fn fit_views(
    set: &ViewSet,
    config: &TrainConfig,
    seed: u64,
    progress: bool,
    device: &Device,
) -> Result<GaussianData> {
    let views: Vec<TrainView> = set
        .views
        .iter()
        .filter(|v| v.fitted)
        .map(|v| TrainView::new(&v.name, v.camera.clone(), &v.rgb, device))
        .collect();
    anyhow::ensure!(
        views.len() >= 2,
        "scene {}: {} fitted views, a geometry fit needs at least 2",
        set.name,
        views.len()
    );
    let cameras: Vec<&crate::camera::Camera> = views.iter().map(|v| &v.camera).collect();
    let extent = crate::scene::extent_of(&cameras);
    let (centre, distance) = crate::scene::focus_or_centroid(&cameras);
    let init = match &set.points {
        Some(points) if !points.positions.is_empty() => crate::init::gaussians_from_points(
            &points.positions,
            &points.colors,
            config.model.sh_degree,
        ),
        _ => crate::fit::data::random_init(
            config.model.random_init_count,
            centre,
            crate::fit::data::RANDOM_INIT_HALF_SIZE * distance,
            config.model.random_init_scale,
            config.model.sh_degree,
            seed,
        ),
    };
    let mut trainer = Trainer::new(config.clone(), &init, views, extent, device)?;
    let bar = if progress {
        indicatif::ProgressBar::new(trainer.end() as u64)
    } else {
        indicatif::ProgressBar::hidden()
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template("  fit {msg} {bar:30} {pos}/{len} [{eta}]")
            .expect("template"),
    );
    bar.set_message(set.name.clone());
    while !trainer.finished() {
        trainer
            .step()
            .map_err(|e| anyhow::anyhow!("the geometry fit of {}: {e}", set.name))?;
        bar.set_length(trainer.end() as u64);
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok(trainer.params.to_data())
}

/// Renders `gaussians` from every view of `set` into its `render` and `fitted_depth`, and
/// returns the mean PSNR of (fitted, left-out) views against their images.
pub fn attach_renders(
    set: &mut ViewSet,
    gaussians: &GaussianData,
    device: &Device,
) -> Result<(f64, f64)> {
    let module = Gaussians::from_data(gaussians, device);
    let options = RenderOptions {
        sh_degree: gaussians.sh_degree,
        ..RenderOptions::default()
    };
    let (mut fitted, mut held) = (Vec::new(), Vec::new());
    for view in &mut set.views {
        let out = render(&module, &view.camera, &options);
        let host = |t: burn::tensor::TensorData| -> Result<Vec<f32>> {
            t.convert::<f32>()
                .try_into_vec()
                .map_err(|e| anyhow::anyhow!("reading a render of {}: {e:?}", view.name))
        };
        let rgb = host(out.rgb.into_data())?;
        let depth = host(out.depth.into_data())?;
        let score = crate::metrics::psnr_host(&rgb, &view.rgb);
        if view.fitted {
            fitted.push(score)
        } else {
            held.push(score)
        }
        view.render = Some(rgb);
        view.fitted_depth = Some(depth);
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    Ok((mean(&fitted), mean(&held)))
}

/// Gives `set` its fitted geometry: loads `DIR/NAME.ply` + `DIR/NAME.json` when they exist
/// (and were fitted on the same views), else fits and writes them (atomically); then renders
/// every view. Returns the record.
pub fn ensure_geometry(
    set: &mut ViewSet,
    dir: &Path,
    config: &TrainConfig,
    seed: u64,
    progress: bool,
    device: &Device,
) -> Result<FitRecord> {
    choose_fitted(set);
    let name = slug(&set.name);
    let ply: PathBuf = dir.join(format!("{name}.ply"));
    let json: PathBuf = dir.join(format!("{name}.json"));
    let fitted_views: Vec<String> = set
        .views
        .iter()
        .filter(|v| v.fitted)
        .map(|v| v.name.clone())
        .collect();
    let camera_centres: Vec<[f32; 3]> = set
        .views
        .iter()
        .filter(|v| v.fitted)
        .map(|v| v.camera.center().to_array())
        .collect();
    if ply.is_file() && json.is_file() {
        let text = std::fs::read_to_string(&json)
            .with_context(|| format!("reading {}", json.display()))?;
        let record: FitRecord = serde_json::from_str(&text)
            .with_context(|| format!("{}: not a geometry fit record", json.display()))?;
        let same_cameras = record.camera_centres.len() == camera_centres.len()
            && record
                .camera_centres
                .iter()
                .zip(&camera_centres)
                .all(|(a, b)| (0..3).all(|k| (a[k] - b[k]).abs() <= 1e-4 * (1.0 + b[k].abs())));
        anyhow::ensure!(
            record.fitted_views == fitted_views && same_cameras && record.init == init_kind(set),
            "{}: the cached fit used other views, cameras or initialisation than this scene's fit ({} vs {} views); delete it or pass another --geometry",
            json.display(),
            record.fitted_views.len(),
            fitted_views.len()
        );
        let data = crate::ply::read_ply(&ply)?;
        attach_renders(set, &data, device)?;
        return Ok(FitRecord {
            cached: true,
            ..record
        });
    }
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let timer = Instant::now();
    let data = fit_views(set, config, seed, progress, device)?;
    let seconds = timer.elapsed().as_secs_f64();
    let (fitted_psnr, held_out_psnr) = attach_renders(set, &data, device)?;
    let record = FitRecord {
        scene: set.name.clone(),
        fitted_views,
        camera_centres,
        init: init_kind(set).to_string(),
        iterations: config.iteration_cap(),
        gaussians: data.len(),
        seconds,
        fitted_psnr,
        held_out_psnr,
        cached: false,
    };
    crate::ply::write_ply(&ply, &data)?;
    crate::image_io::write_atomic(&json, serde_json::to_string_pretty(&record)?.as_bytes())?;
    Ok(record)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slugs_are_file_names() {
        assert_eq!(slug("../shared/data/fox"), "shared_data_fox");
        assert_eq!(slug("procedural seed 3"), "procedural_seed_3");
    }
}
