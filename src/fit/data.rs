//! Turning a data folder (or nothing: the built-in synthetic scene) into device-resident
//! training and test views plus initial Gaussians.

use crate::gaussians::{GaussianData, Gaussians};
use crate::init::gaussians_from_points;
use crate::render::{RenderOptions, render};
use crate::scene::images::{Resolution, load_view};
use crate::scene::{Split, SplitRule, load_scene};
use crate::synthetic::builtin_scene;
use crate::train::TrainView;
use crate::train::config::ImageStorage;
use crate::train::view::DeviceImageCache;
use anyhow::{Context, Result};
use burn::tensor::Device;
use glam::Vec3;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use std::path::Path;

/// Views of the built-in scene (every 8th is a test view).
pub const BUILTIN_VIEWS: usize = 24;
/// Image size of the built-in scene, pixels (width, height).
pub const BUILTIN_SIZE: (u32, u32) = (160, 120);
/// Half-size of the random-initialisation cube around the cameras' focus point, as a fraction
/// of the mean camera distance to it.
pub const RANDOM_INIT_HALF_SIZE: f32 = 0.5;
/// Opacity of random-initialisation Gaussians (Inria's point init uses 0.1 as well).
const RANDOM_INIT_OPACITY: f32 = 0.1;

/// Everything a fit needs besides the configuration.
pub struct PreparedData {
    /// Where the data came from (a folder, or `builtin`).
    pub source: String,
    /// Training views.
    pub train: Vec<TrainView>,
    /// Held-out views.
    pub test: Vec<TrainView>,
    /// Initial Gaussians.
    pub init: GaussianData,
    /// How they were initialised (for the report).
    pub init_kind: String,
    /// `init` is a random cloud (the data has no points), not SfM points.
    pub random_init: bool,
    /// Scene extent E.
    pub extent: f32,
    /// Ground-truth distractor mask of each training view, from the benchmark layout's
    /// `distractor_masks/NAME.png`, for scoring only; `None` where the data has none.
    pub train_masks: Vec<Option<TruthMask>>,
}

/// A benchmark view's ground-truth distractor mask: read (so a bad file fails the load, not
/// the end of the fit) and kept as its file, read again when the fit's masks are scored, so a
/// large capture does not hold a float per pixel for scoring.
#[derive(Clone, Debug)]
pub struct TruthMask {
    /// The mask's PNG.
    pub path: std::path::PathBuf,
    /// Fitting resolution, pixels.
    pub width: u32,
    /// Fitting resolution, pixels.
    pub height: u32,
}

impl TruthMask {
    /// The distractor alpha `[H·W]` at fitting resolution (1 = distractor).
    pub fn values(&self) -> Result<Vec<f32>> {
        crate::scene::benchmark::read_mask(&self.path, self.width, self.height)
    }
}

/// Loads the scene at `folder` with `rule` at `resolution`; images are cached in `cache_dir`.
/// `sh_degree` and `random_count` shape the initial Gaussians; `seed` drives the random init.
pub struct DataRequest<'a> {
    /// Scene folder; `None` for the built-in scene.
    pub folder: Option<&'a Path>,
    /// Train/test split rule.
    pub split: SplitRule,
    /// Fitting resolution.
    pub resolution: Resolution,
    /// Image cache folder.
    pub cache_dir: Option<&'a Path>,
    /// SH degree of the initial Gaussians.
    pub sh_degree: u32,
    /// Gaussians of a random initialisation.
    pub random_count: usize,
    /// Factor on a random initialisation's scales (`model.random_init_scale`).
    pub random_scale: f32,
    /// Seed of the random initialisation.
    pub seed: u64,
    /// Show a progress bar while loading images.
    pub progress: bool,
    /// Where the photos are kept (`data.image_storage`).
    pub storage: crate::train::config::ImageStorage,
    /// Device copies a host-stored capture keeps (`data.image_cache_views`).
    pub cache_views: usize,
}

impl<'a> DataRequest<'a> {
    /// The request `config` makes for `folder` (the built-in scene when `None`): its
    /// resolution, initialisation and image storage; the layout's own split, no image cache,
    /// no progress bar.
    pub fn from_config(folder: Option<&'a Path>, config: &crate::train::TrainConfig) -> Self {
        Self {
            folder,
            split: SplitRule::default(),
            resolution: config.resolution(),
            cache_dir: None,
            sh_degree: config.model.sh_degree,
            random_count: config.model.random_init_count,
            random_scale: config.model.random_init_scale,
            seed: config.schedule.seed,
            progress: false,
            storage: config.data.image_storage,
            cache_views: config.data.image_cache_views,
        }
    }
}

/// Prepares data for a fit (see [`DataRequest`]).
pub fn prepare(request: &DataRequest, device: &Device) -> Result<PreparedData> {
    match request.folder {
        None => Ok(builtin(request, device)),
        Some(folder) => from_folder(folder, request, device),
    }
}

/// Random Gaussians uniformly inside the cube `centre ± half_size`, random colours, scales
/// from the 3 nearest neighbours times `scale` (`model.random_init_scale`).
pub fn random_init(
    count: usize,
    centre: Vec3,
    half_size: f32,
    scale: f32,
    sh_degree: u32,
    seed: u64,
) -> GaussianData {
    let mut rng = StdRng::seed_from_u64(seed);
    let points: Vec<[f32; 3]> = (0..count)
        .map(|_| {
            (centre
                + Vec3::new(
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                ) * half_size)
                .to_array()
        })
        .collect();
    let colors: Vec<[f32; 3]> = (0..count)
        .map(|_| [rng.random(), rng.random(), rng.random()])
        .collect();
    let mut data = gaussians_from_points(&points, &colors, sh_degree);
    let logit = (RANDOM_INIT_OPACITY / (1.0 - RANDOM_INIT_OPACITY)).ln();
    data.opacity_logits.iter_mut().for_each(|o| *o = logit);
    let log_factor = scale.ln();
    data.log_scales.iter_mut().for_each(|s| *s += log_factor);
    data
}

fn builtin(request: &DataRequest, device: &Device) -> PreparedData {
    let (w, h) = BUILTIN_SIZE;
    let (truth, cameras) = builtin_scene(BUILTIN_VIEWS, w, h, 0);
    let gaussians = Gaussians::from_data(&truth, device);
    let options = RenderOptions::default();
    let mut train = Vec::new();
    let mut test = Vec::new();
    for (i, camera) in cameras.into_iter().enumerate() {
        let image = render(&gaussians, &camera, &options).rgb;
        let image = crate::train::eval::quantise(image);
        let view = TrainView::from_device_image(&format!("view_{i:02}"), camera, image);
        if i % crate::scene::split::DEFAULT_TEST_EVERY == 0 {
            test.push(view)
        } else {
            train.push(view)
        }
    }
    let cameras: Vec<&crate::camera::Camera> = train.iter().map(|v| &v.camera).collect();
    let extent = crate::scene::extent_of(&cameras);
    let (centre, distance) = crate::scene::focus_or_centroid(&cameras);
    let half = RANDOM_INIT_HALF_SIZE * distance;
    PreparedData {
        source: "builtin".into(),
        init: random_init(
            request.random_count,
            centre,
            half,
            request.random_scale,
            request.sh_degree,
            request.seed,
        ),
        init_kind: format!(
            "random ({} Gaussians in a cube of half-size {half:.2} around the cameras' focus)",
            request.random_count
        ),
        random_init: true,
        train_masks: vec![None; train.len()],
        train,
        test,
        extent,
    }
}

fn from_folder(folder: &Path, request: &DataRequest, device: &Device) -> Result<PreparedData> {
    let scene = load_scene(folder, &request.split)?;
    refuse_old_benchmark_masks(folder)?;
    anyhow::ensure!(
        scene.train_views().next().is_some(),
        "{}: the split leaves no training views",
        folder.display()
    );
    let bar = if request.progress {
        indicatif::ProgressBar::new(scene.views.len() as u64).with_message("loading images")
    } else {
        indicatif::ProgressBar::hidden()
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template("{msg} {bar:30} {pos}/{len} {elapsed}")
            .expect("valid template"),
    );
    let f32_bytes: u64 = scene
        .views
        .iter()
        .map(|v| {
            let (w, h) = request
                .resolution
                .target_size(v.camera.width, v.camera.height);
            w as u64 * h as u64 * 3 * 4
        })
        .sum();
    let storage = request.storage.resolve(f32_bytes);
    anyhow::ensure!(
        storage != ImageStorage::Disk || request.cache_dir.is_some(),
        "data.image_storage = \"disk\" reads each step's photo from the image cache: drop \
         --no-cache (or pick \"host\")"
    );
    let cache =
        (storage != ImageStorage::Device).then(|| DeviceImageCache::new(request.cache_views));
    match storage {
        ImageStorage::Host => eprintln!(
            "images: {} views kept 8-bit on the host ({:.0} MB; {:.0} MB as f32 on the device), \
             {} uploaded at a time (data.image_storage, data.image_cache_views)",
            scene.views.len(),
            f32_bytes as f64 / 4.0 / 1e6,
            f32_bytes as f64 / 1e6,
            request.cache_views.max(1)
        ),
        ImageStorage::Disk => eprintln!(
            "images: {} views read from the image cache per step ({:.0} MB as f32 on the \
             device otherwise), {} kept at a time (data.image_storage, data.image_cache_views)",
            scene.views.len(),
            f32_bytes as f64 / 1e6,
            request.cache_views.max(1)
        ),
        _ => {}
    }
    let mut train = Vec::new();
    let mut test = Vec::new();
    let mut train_masks = Vec::new();
    for view in &scene.views {
        let loaded = load_view(view, request.resolution, request.cache_dir)
            .with_context(|| format!("loading view {}", view.name))?;
        let mask_file = folder
            .join(crate::scene::benchmark::GROUND_TRUTH_MASKS)
            .join(format!("{}.png", view.stem()));
        let tv = match (&cache, storage, &loaded.cached) {
            (Some(cache), ImageStorage::Disk, Some(file)) => TrainView::new_on_disk(
                &loaded.name,
                loaded.camera.clone(),
                &loaded.rgb,
                file,
                cache,
                device,
            ),
            // A view whose cache file could not be written stays on the host.
            (Some(cache), _, _) => TrainView::new_on_host(
                &loaded.name,
                loaded.camera.clone(),
                &loaded.rgb,
                cache,
                device,
            ),
            (None, _, _) => {
                TrainView::new(&loaded.name, loaded.camera.clone(), &loaded.rgb, device)
            }
        };
        match loaded.split {
            Split::Train => {
                let user_mask = crate::scene::user_masks::load(folder, view, &loaded.camera)?;
                train.push(tv.with_user_mask(user_mask.as_deref(), device));
                train_masks.push(if mask_file.is_file() {
                    let truth = TruthMask {
                        path: mask_file,
                        width: loaded.camera.width,
                        height: loaded.camera.height,
                    };
                    truth.values()?;
                    Some(truth)
                } else {
                    None
                });
            }
            Split::Test => test.push(tv),
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    let extent = scene.camera_extent();
    let (init, init_kind, random_init) = match &scene.points {
        Some(points) if !points.positions.is_empty() => (
            gaussians_from_points(&points.positions, &points.colors, request.sh_degree),
            format!("{} SfM points", points.positions.len()),
            false,
        ),
        _ => (
            {
                let (centre, distance) = scene.camera_focus();
                random_init(
                    request.random_count,
                    centre,
                    RANDOM_INIT_HALF_SIZE * distance,
                    request.random_scale,
                    request.sh_degree,
                    request.seed,
                )
            },
            format!(
                "random ({} Gaussians; the scene has no points)",
                request.random_count
            ),
            true,
        ),
    };
    Ok(PreparedData {
        train_masks,
        source: folder.display().to_string(),
        train,
        test,
        init,
        init_kind,
        random_init,
        extent,
    })
}

/// A benchmark written before its ground-truth masks moved to
/// [`crate::scene::benchmark::GROUND_TRUTH_MASKS`] keeps them in `masks/`, where they would be
/// read as the user's masks with the opposite meaning (255 = distractor, not 255 = fit).
fn refuse_old_benchmark_masks(folder: &Path) -> Result<()> {
    let summary = folder.join("benchmark.json");
    let Ok(text) = std::fs::read_to_string(&summary) else {
        return Ok(());
    };
    let convention: Option<String> = serde_json::from_str::<serde_json::Value>(&text)
        .ok()
        .and_then(|v| v["mask_convention"].as_str().map(str::to_string));
    if convention.is_some_and(|c| c.starts_with("masks/")) {
        anyhow::bail!(
            "{}: this benchmark keeps its ground-truth distractor masks in masks/ (255 = \
             distractor), where they would be read as your own masks (0 = ignore); regenerate \
             it with make_benchmark, which writes them to {}/",
            summary.display(),
            crate::scene::benchmark::GROUND_TRUTH_MASKS
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_random_init_scale_shrinks_every_splat_and_moves_none() {
        let full = random_init(500, Vec3::ZERO, 2.0, 1.0, 1, 7);
        let half = random_init(500, Vec3::ZERO, 2.0, 0.5, 1, 7);
        assert_eq!(full.means, half.means);
        assert_eq!(full.opacity_logits, half.opacity_logits);
        for (a, b) in full.log_scales.iter().zip(&half.log_scales) {
            assert!((b - (a + 0.5f32.ln())).abs() < 1e-6, "{a} {b}");
        }
    }
}
