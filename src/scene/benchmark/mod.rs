//! The distractor benchmark: scenes with a known clean ground truth and transient distractors
//! composited into the training views only, written in a standard layout so any 3DGS tool can
//! fit exactly the same data.
//!
//! Two sources:
//! - **procedural**: [`procedural::scene_gaussians`] rendered with our rasterizer from training
//!   and test cameras ([`procedural::cameras`]);
//! - **fox**: the real `fox` photos (undistorted and downscaled at load), its 17 suggested
//!   held-out frames stay clean, distractors go into the 50 training frames.
//!
//! Layout written by [`write`] (read back by `fit_scene --data DIR`, which finds the split in
//! the lists and the masks beside the images):
//!
//! ```text
//! DIR/transforms.json      pinhole cameras (distortion already removed), OpenGL c2w
//! DIR/sparse/0/*.txt       procedural: the same cameras as a COLMAP text model with sparse
//!                          points (jittered surface samples; fox has no points)
//! DIR/images/NAME.png      training views with distractors; test views clean
//! DIR/distractor_masks/NAME.png  training views: ground-truth distractor alpha (255 =
//!                          distractor), for scoring only: never read as the user's `masks/`
//! DIR/clean/NAME.png       training views without distractors (reference only)
//! DIR/train_list.txt       names of the training views   (RobustSplat's On-the-go lists)
//! DIR/test_list.txt        names of the clean test views
//! DIR/benchmark.json       the parameters and per-view coverage / exposure gain
//! ```

pub mod distractors;
pub mod procedural;

/// Folder of a benchmark's ground-truth distractor masks (255 = distractor), read only to score
/// predicted masks. Named apart from `masks/`, which holds a user's own masks with the opposite
/// meaning (nerfstudio: 0 = ignore; [`crate::scene::user_masks`]).
pub const GROUND_TRUTH_MASKS: &str = "distractor_masks";
use crate::camera::Camera;
use crate::gaussians::Gaussians;
use crate::render::{RenderOptions, render};
use crate::scene::images::{Resolution, load_view};
use crate::scene::{Split, SplitRule, load_scene};
use anyhow::{Context, Result, bail, ensure};
use burn::tensor::Device;
pub use distractors::{HostImage, MASK_ALPHA_THRESHOLD, TextureSource, add_distractors};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::Serialize;
use std::path::{Path, PathBuf};

/// The fox frames held out as clean test views (`../shared/data/README.md`).
pub const FOX_TEST_FRAMES: [&str; 17] = [
    "0005", "0016", "0017", "0024", "0032", "0051", "0068", "0071", "0075", "0083", "0087", "0088",
    "0093", "0099", "0104", "0106", "0113",
];
/// Longest side of the photos distractor textures are cropped from, pixels.
const TEXTURE_MAX_SIDE: u32 = 256;
/// Largest occluded fraction accepted (beyond it nothing static is left to fit).
pub const MAX_OCCLUSION: f32 = 0.9;

/// Named occlusion levels (fraction of training pixels covered by distractors).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum OcclusionLevel {
    /// About 5 % of training pixels (On-the-go "low": Mountain, Fountain).
    Low,
    /// About 15 % (Corner, Patio).
    Medium,
    /// About 30 % (Spot, Patio-high).
    High,
}

impl OcclusionLevel {
    /// The target fraction of training pixels.
    pub fn fraction(self) -> f32 {
        match self {
            Self::Low => 0.05,
            Self::Medium => 0.15,
            Self::High => 0.30,
        }
    }
}

/// Which clean scene the distractors go into.
#[derive(Clone, Debug, PartialEq)]
pub enum BenchmarkSource {
    /// The procedural scene at `width × height`, with that many training and test cameras.
    Procedural {
        /// Image width, pixels.
        width: u32,
        /// Image height, pixels.
        height: u32,
        /// Training views.
        train_views: usize,
        /// Clean test views.
        test_views: usize,
    },
    /// A real posed photo set (transforms.json or COLMAP) and its clean test frames.
    Photos {
        /// Scene folder (e.g. `../shared/data/fox`).
        folder: PathBuf,
        /// Names of the test frames (the rest are training frames).
        test_names: Vec<String>,
        /// Resolution the photos are loaded at.
        resolution: Resolution,
    },
}

/// Everything that determines a benchmark (same spec → same bytes).
#[derive(Clone, Debug, PartialEq)]
pub struct BenchmarkSpec {
    /// The clean scene.
    pub source: BenchmarkSource,
    /// Target fraction of training pixels covered by distractors, in (0, [`MAX_OCCLUSION`]].
    pub occlusion: f32,
    /// Per-view exposure change: each training image is scaled by a gain drawn uniformly from
    /// `[1 − e, 1 + e]` (0 = off). Test views keep gain 1.
    pub exposure_jitter: f32,
    /// Seed of every random choice.
    pub seed: u64,
    /// Folder of photos to crop distractor textures from (`None` or missing: procedural).
    pub texture_photos: Option<PathBuf>,
}

impl BenchmarkSpec {
    /// Checks the parameters; errors name the field.
    pub fn validate(&self) -> Result<()> {
        ensure!(
            self.occlusion.is_finite() && self.occlusion > 0.0 && self.occlusion <= MAX_OCCLUSION,
            "benchmark occlusion {} is outside (0, {MAX_OCCLUSION}] (a fraction of training pixels; 1.0 would hide the whole scene)",
            self.occlusion
        );
        ensure!(
            self.exposure_jitter.is_finite() && (0.0..0.9).contains(&self.exposure_jitter),
            "benchmark exposure jitter {} is outside [0, 0.9)",
            self.exposure_jitter
        );
        if let BenchmarkSource::Procedural {
            width,
            height,
            train_views,
            test_views,
        } = &self.source
        {
            ensure!(
                *train_views > 0,
                "benchmark train views = 0: at least one training view is needed"
            );
            ensure!(
                *test_views > 0,
                "benchmark test views = 0: at least one clean test view is needed"
            );
            ensure!(
                *width >= 16 && *height >= 16,
                "benchmark image size {width}x{height} is below 16x16"
            );
        }
        Ok(())
    }
}

/// One view of a generated benchmark.
#[derive(Clone, Debug)]
pub struct BenchmarkView {
    /// File stem (`train_000`, or the photo's stem).
    pub name: String,
    /// Pinhole camera.
    pub camera: Camera,
    /// Train or test.
    pub split: Split,
    /// What the view shows: with distractors (train) or clean (test).
    pub image: HostImage,
    /// The view without distractors (same as `image` for test views).
    pub clean: HostImage,
    /// Distractor alpha `[H][W]` (1 = distractor; all 0 for test views).
    pub distractor_alpha: Vec<f32>,
    /// Exposure gain applied.
    pub gain: f32,
}

impl BenchmarkView {
    /// Fraction of pixels whose distractor alpha exceeds [`MASK_ALPHA_THRESHOLD`].
    pub fn coverage(&self) -> f32 {
        self.distractor_alpha
            .iter()
            .filter(|&&a| a > MASK_ALPHA_THRESHOLD)
            .count() as f32
            / self.distractor_alpha.len().max(1) as f32
    }
}

/// A generated benchmark.
#[derive(Clone, Debug)]
pub struct Benchmark {
    /// Parameters.
    pub spec: BenchmarkSpec,
    /// Views, training first.
    pub views: Vec<BenchmarkView>,
    /// Sparse "SfM" points (procedural scenes: jittered surface samples of the clean scene),
    /// written as a COLMAP text model so fits start from points as they would on real data.
    pub points: Option<crate::scene::PointCloud>,
}

impl Benchmark {
    /// Mean coverage over the training views.
    pub fn mean_coverage(&self) -> f32 {
        let train: Vec<f32> = self
            .views
            .iter()
            .filter(|v| v.split == Split::Train)
            .map(BenchmarkView::coverage)
            .collect();
        train.iter().sum::<f32>() / train.len().max(1) as f32
    }
}

/// Generates a benchmark (rendering on `device` for the procedural source).
pub fn generate(spec: &BenchmarkSpec, device: &Device) -> Result<Benchmark> {
    spec.validate()?;
    let textures = load_textures(spec.texture_photos.as_deref())?;
    let clean = match &spec.source {
        BenchmarkSource::Procedural {
            width,
            height,
            train_views,
            test_views,
        } => render_procedural(
            *width,
            *height,
            *train_views,
            *test_views,
            spec.seed,
            device,
        ),
        BenchmarkSource::Photos {
            folder,
            test_names,
            resolution,
        } => load_photos(folder, test_names, *resolution)?,
    };
    ensure!(
        clean.iter().any(|(_, _, s, _)| *s == Split::Train),
        "the benchmark has no training views"
    );
    let mut views = Vec::with_capacity(clean.len());
    for (index, (name, camera, split, image)) in clean.into_iter().enumerate() {
        // One generator per view: a view's distractors do not depend on the other views.
        let mut rng = StdRng::seed_from_u64(
            spec.seed ^ (index as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15),
        );
        let (mut shown, alpha, gain) = if split == Split::Train {
            let mut shown = image.clone();
            let alpha = add_distractors(&mut shown, spec.occlusion, &textures, &mut rng);
            let gain = if spec.exposure_jitter > 0.0 {
                rng.random_range(1.0 - spec.exposure_jitter..=1.0 + spec.exposure_jitter)
            } else {
                1.0
            };
            (shown, alpha, gain)
        } else {
            (image.clone(), vec![0.0; image.width * image.height], 1.0)
        };
        if gain != 1.0 {
            shown.rgb.iter_mut().for_each(|v| *v = (*v * gain).min(1.0));
        }
        views.push(BenchmarkView {
            name,
            camera,
            split,
            image: quantised(shown),
            clean: quantised(image),
            distractor_alpha: alpha
                .into_iter()
                .map(|a| (a * 255.0).round() / 255.0)
                .collect(),
            gain,
        });
    }
    views.sort_by_key(|v| (v.split == Split::Test, v.name.clone()));
    let points = match &spec.source {
        BenchmarkSource::Procedural { .. } => Some(procedural::sparse_points(spec.seed)),
        BenchmarkSource::Photos { .. } => None,
    };
    Ok(Benchmark {
        spec: spec.clone(),
        views,
        points,
    })
}

/// 8-bit quantisation (what the PNG on disk holds), so in-memory and on-disk data agree.
fn quantised(mut image: HostImage) -> HostImage {
    image
        .rgb
        .iter_mut()
        .for_each(|v| *v = (v.clamp(0.0, 1.0) * 255.0).round() / 255.0);
    image
}

type CleanView = (String, Camera, Split, HostImage);

fn render_procedural(
    width: u32,
    height: u32,
    train: usize,
    test: usize,
    seed: u64,
    device: &Device,
) -> Vec<CleanView> {
    let gaussians = Gaussians::from_data(&procedural::scene_gaussians(seed), device);
    let (train_cams, test_cams) = procedural::cameras(train, test, width, height);
    let options = RenderOptions::default();
    let mut out = Vec::new();
    let labelled = train_cams
        .into_iter()
        .enumerate()
        .map(|(i, c)| (format!("train_{i:03}"), c, Split::Train))
        .chain(
            test_cams
                .into_iter()
                .enumerate()
                .map(|(i, c)| (format!("test_{i:03}"), c, Split::Test)),
        );
    for (name, camera, split) in labelled {
        let rgb: Vec<f32> = render(&gaussians, &camera, &options)
            .rgb
            .into_data()
            .convert::<f32>()
            .try_into_vec()
            .expect("f32 render");
        let image = HostImage {
            width: width as usize,
            height: height as usize,
            rgb,
        };
        out.push((name, camera, split, image));
    }
    out
}

fn load_photos(
    folder: &Path,
    test_names: &[String],
    resolution: Resolution,
) -> Result<Vec<CleanView>> {
    let scene = load_scene(folder, &SplitRule::TestNames(test_names.to_vec()))?;
    let mut out = Vec::new();
    for view in &scene.views {
        let loaded = load_view(view, resolution, None)
            .with_context(|| format!("loading {}", view.image_path.display()))?;
        let image = HostImage {
            width: loaded.camera.width as usize,
            height: loaded.camera.height as usize,
            rgb: loaded.rgb,
        };
        out.push((view.stem().to_string(), loaded.camera, loaded.split, image));
    }
    Ok(out)
}

/// Photos to crop textures from, downscaled; procedural textures when `folder` is `None` or
/// holds no readable image (with a warning).
fn load_textures(folder: Option<&Path>) -> Result<TextureSource> {
    let Some(folder) = folder else {
        return Ok(TextureSource::Procedural);
    };
    let mut files: Vec<PathBuf> = match std::fs::read_dir(folder) {
        Ok(entries) => entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p.extension().and_then(|e| e.to_str()).is_some_and(|e| {
                    matches!(e.to_ascii_lowercase().as_str(), "jpg" | "jpeg" | "png")
                })
            })
            .collect(),
        Err(_) => vec![],
    };
    files.sort();
    let mut photos = Vec::new();
    for file in &files {
        let image = image::open(file)
            .with_context(|| format!("reading texture photo {}", file.display()))?
            .thumbnail(TEXTURE_MAX_SIDE, TEXTURE_MAX_SIDE)
            .to_rgb32f();
        photos.push(HostImage {
            width: image.width() as usize,
            height: image.height() as usize,
            rgb: image.into_raw(),
        });
    }
    if photos.is_empty() {
        eprintln!(
            "warning: no photos in {} for distractor textures; using procedural textures",
            folder.display()
        );
        return Ok(TextureSource::Procedural);
    }
    Ok(TextureSource::Photos(photos))
}

/// Per-view record of `benchmark.json`.
#[derive(Serialize)]
struct ViewRecord<'a> {
    name: &'a str,
    split: &'a str,
    coverage: f32,
    exposure_gain: f32,
}

/// Writes `benchmark` to `out` in the layout of the module docs. Files are written atomically;
/// an existing benchmark folder is refused unless `overwrite`.
pub fn write(benchmark: &Benchmark, out: &Path, overwrite: bool) -> Result<()> {
    let transforms = out.join("transforms.json");
    if transforms.exists() && !overwrite {
        bail!(
            "{} already holds a benchmark; pass --overwrite or choose another --out",
            out.display()
        );
    }
    for dir in ["images", GROUND_TRUTH_MASKS, "clean"] {
        std::fs::create_dir_all(out.join(dir))
            .with_context(|| format!("creating {}", out.join(dir).display()))?;
    }
    let mut cameras = Vec::new();
    let mut train_list = String::new();
    let mut test_list = String::new();
    let mut records = Vec::new();
    for view in &benchmark.views {
        let file = format!("images/{}.png", view.name);
        save_rgb(&view.image, &out.join(&file))?;
        cameras.push((file, view.camera.clone()));
        let split = match view.split {
            Split::Train => {
                save_gray(
                    &view.distractor_alpha,
                    view.image.width,
                    view.image.height,
                    &out.join(GROUND_TRUTH_MASKS)
                        .join(format!("{}.png", view.name)),
                )?;
                save_rgb(&view.clean, &out.join(format!("clean/{}.png", view.name)))?;
                train_list.push_str(&format!("{}\n", view.name));
                "train"
            }
            Split::Test => {
                test_list.push_str(&format!("{}\n", view.name));
                "test"
            }
        };
        records.push(ViewRecord {
            name: &view.name,
            split,
            coverage: view.coverage(),
            exposure_gain: view.gain,
        });
    }
    crate::image_io::write_atomic(&out.join("train_list.txt"), train_list.as_bytes())?;
    crate::image_io::write_atomic(&out.join("test_list.txt"), test_list.as_bytes())?;
    let source = match &benchmark.spec.source {
        BenchmarkSource::Procedural { .. } => "procedural".to_string(),
        BenchmarkSource::Photos { folder, .. } => folder.display().to_string(),
    };
    let summary = serde_json::json!({
        "source": source,
        "occlusion_target": benchmark.spec.occlusion,
        "occlusion_mean": benchmark.mean_coverage(),
        "exposure_jitter": benchmark.spec.exposure_jitter,
        "seed": benchmark.spec.seed,
        "mask_convention": format!("{GROUND_TRUTH_MASKS}/NAME.png: 255 = distractor (alpha), 0 = static"),
        "views": records,
    });
    crate::image_io::write_atomic(
        &out.join("benchmark.json"),
        serde_json::to_string_pretty(&summary)?.as_bytes(),
    )?;
    if let Some(points) = &benchmark.points {
        let named: Vec<(String, Camera)> = benchmark
            .views
            .iter()
            .map(|v| (format!("{}.png", v.name), v.camera.clone()))
            .collect();
        crate::scene::colmap::write_text_model(&out.join("sparse/0"), &named, points)
            .with_context(|| format!("writing {}", out.join("sparse/0").display()))?;
    }
    // transforms.json last: its presence marks a complete benchmark.
    let tmp = out.join(".transforms.json.tmp");
    crate::scene::nerf::write(&tmp, &cameras)
        .with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, &transforms)
        .with_context(|| format!("renaming into {}", transforms.display()))?;
    Ok(())
}

fn save_rgb(image: &HostImage, path: &Path) -> Result<()> {
    let bytes: Vec<u8> = image
        .rgb
        .iter()
        .map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
        .collect();
    let png = image::RgbImage::from_raw(image.width as u32, image.height as u32, bytes)
        .context("image buffer does not match its size")?;
    encode_and_write(&image::DynamicImage::ImageRgb8(png), path)
}

/// Saves a `[H][W]` map in [0,1] as an 8-bit grey PNG.
pub fn save_gray(values: &[f32], width: usize, height: usize, path: &Path) -> Result<()> {
    let bytes: Vec<u8> = values
        .iter()
        .map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
        .collect();
    let png = image::GrayImage::from_raw(width as u32, height as u32, bytes)
        .context("mask buffer does not match its size")?;
    encode_and_write(&image::DynamicImage::ImageLuma8(png), path)
}

fn encode_and_write(image: &image::DynamicImage, path: &Path) -> Result<()> {
    let mut bytes = Vec::new();
    image
        .write_to(
            &mut std::io::Cursor::new(&mut bytes),
            image::ImageFormat::Png,
        )
        .with_context(|| format!("encoding {}", path.display()))?;
    crate::image_io::write_atomic(path, &bytes)
}

/// Reads a ground-truth distractor mask PNG as `[H][W]` alpha in [0,1] (1 = distractor),
/// resized (triangle filter) to `width × height` when it differs.
pub fn read_mask(path: &Path, width: u32, height: u32) -> Result<Vec<f32>> {
    let image = image::open(path)
        .with_context(|| format!("reading mask {}", path.display()))?
        .to_luma32f();
    let image = if image.dimensions() == (width, height) {
        image
    } else {
        image::imageops::resize(&image, width, height, image::imageops::FilterType::Triangle)
    };
    Ok(image.into_raw())
}
