//! Training the harmonizer on synthetic masked views (docs/method.md §4.5, CPU proposal): random
//! masks on the target (context view 0), supervision with the clean target over the whole view
//! and inside the mask, AdamW with warm-up and cosine decay, periodic validation on held-out
//! scenes, atomic checkpoints and exact resume.

use super::baselines;
use super::checkpoint;
use super::config::HarmonizerConfig;
use super::data::{
    AppearanceJitter, Example, GeometryExample, ViewSet, group_for, make_example,
    make_geometry_example,
};
use super::model::Harmonizer;
use super::ttt::TokenWeighting;
use anyhow::{Context, Result};
use burn::module::{Module, ModuleMapper, Param, ParamId};
use burn::optim::{AdamWConfig, GradientsAccumulator, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};
use rand::SeedableRng;
use rand::rngs::StdRng;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// `[training]` of a harmonizer preset.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainingConfig {
    /// Optimiser steps (one example each, one per device with [`Self::devices`]).
    pub steps: usize,
    /// Peak AdamW learning rate (docs/method.md CPU proposal: 1e-3).
    pub lr: f64,
    /// Linear warm-up steps, then cosine decay to 0.
    pub warmup: usize,
    /// Decoupled weight decay (0.05), on matrices only, as the reference fine-tuning does.
    pub weight_decay: f32,
    /// Gradient-norm clip (1.0).
    pub grad_clip: f32,
    /// Views per group including the target (4 context views in the reference fine-tuning).
    pub context_views: usize,
    /// Weight of the MSE inside the mask, added to the whole-view MSE.
    pub masked_weight: f32,
    /// Give every support view its own random mask as well (docs/method.md §4.5 [code]; supports are
    /// masked at inference too). `false` = only the target is masked.
    pub mask_supports: bool,
    /// Procedural training scenes (geometry seeds 0..n).
    pub procedural_scenes: usize,
    /// Views per procedural scene.
    pub views_per_scene: usize,
    /// Photo scene trained on (its held-out frames are validation targets); empty = none.
    pub photos: String,
    /// Validation examples per held-out scene.
    pub validation_examples: usize,
    /// Validate every this many steps.
    pub validate_every: usize,
    /// Checkpoint every this many steps.
    pub checkpoint_every: usize,
    /// Seed of the example sampling and of the initial weights.
    pub seed: u64,
    /// Geometry models: the 3DGS preset of the cheap fit that gives each training scene its
    /// geometry (fitted once, cached under the run folder or `--geometry DIR`).
    pub geometry_fit: String,
    /// Geometry models: per-view exposure gain half-range (target and supports; 0 = off).
    pub exposure_jitter: f32,
    /// Geometry models: per-view, per-channel white-balance gain half-range (0 = off).
    pub white_balance_jitter: f32,
    /// Data-parallel devices (names as [`crate::device::named_device`] reads them: `cpu`,
    /// `wgpu`, `wgpu:cpu`, `wgpu:discrete:N`, `wgpu:integrated:N`): each step trains one
    /// example per device on a copy of the model there, the gradients are averaged on the
    /// first device, which holds the optimiser, and one step is taken. A step then sees as
    /// many examples as devices (step `s`'s are `s·K … s·K + K − 1`). Empty (default): the
    /// one device of `--device`.
    pub devices: Vec<String>,
}

impl TrainingConfig {
    /// The appearance changes of the examples.
    pub fn jitter(&self) -> AppearanceJitter {
        AppearanceJitter {
            exposure: self.exposure_jitter,
            white_balance: self.white_balance_jitter,
        }
    }
}

impl Default for TrainingConfig {
    fn default() -> Self {
        Self {
            steps: 2000,
            lr: 1e-3,
            warmup: 200,
            weight_decay: 0.05,
            grad_clip: 1.0,
            context_views: 4,
            masked_weight: 1.0,
            mask_supports: true,
            procedural_scenes: 6,
            views_per_scene: 24,
            photos: "../shared/data/fox".into(),
            validation_examples: 12,
            validate_every: 250,
            checkpoint_every: 250,
            seed: 0,
            geometry_fit: "configs/geometry-fit.toml".into(),
            exposure_jitter: 0.0,
            white_balance_jitter: 0.0,
            devices: Vec::new(),
        }
    }
}

/// A harmonizer preset (`configs/harmonizer-*.toml`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HarmonizerPreset {
    /// Architecture.
    pub model: HarmonizerConfig,
    /// Training.
    #[serde(default)]
    pub training: TrainingConfig,
}

impl HarmonizerPreset {
    /// Reads and validates a preset; errors name the file and key.
    pub fn load(path: &Path) -> Result<Self> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let preset: Self =
            toml::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        preset
            .model
            .validate()
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        anyhow::ensure!(
            preset.training.context_views >= 2,
            "{}: training.context_views must be at least 2 (target + one support)",
            path.display()
        );
        let t = &preset.training;
        for (key, value) in [
            ("training.exposure_jitter", t.exposure_jitter),
            ("training.white_balance_jitter", t.white_balance_jitter),
        ] {
            anyhow::ensure!(
                value.is_finite() && (0.0..0.9).contains(&value),
                "{}: {key} = {value} must be in [0, 0.9)",
                path.display()
            );
        }
        for (key, value) in [
            ("training.weight_decay", t.weight_decay as f64),
            ("training.masked_weight", t.masked_weight as f64),
        ] {
            anyhow::ensure!(
                value.is_finite() && value >= 0.0,
                "{}: {key} = {value} must be finite and ≥ 0",
                path.display()
            );
        }
        anyhow::ensure!(
            t.grad_clip.is_finite() && t.grad_clip > 0.0,
            "{}: training.grad_clip = {} must be positive (the gradient norm is clipped to it)",
            path.display(),
            t.grad_clip
        );
        anyhow::ensure!(
            t.lr.is_finite() && t.lr > 0.0,
            "{}: training.lr = {} must be positive",
            path.display(),
            t.lr
        );
        anyhow::ensure!(
            t.steps > 0 && t.validate_every > 0 && t.checkpoint_every > 0,
            "{}: training.steps, validate_every and checkpoint_every must be positive",
            path.display()
        );
        Ok(preset)
    }
}

/// Gives every parameter an id from a counter in visiting order, so a model rebuilt from the
/// same config in another process has the same ids and a saved optimiser state applies to it.
struct StableIds(u64);

impl ModuleMapper for StableIds {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let (_, value, mapper) = param.consume();
        self.0 += 1;
        Param::from_mapped_value(ParamId::from(self.0), value, mapper)
    }
}

/// Decoupled weight decay on matrices only (docs/method.md §4.5 [code]: "weight decay 0.05 on ≥2-D
/// tensors only"): multiplies every parameter of rank ≥ 2 by `keep` = 1 − lr·decay and leaves
/// the norm gains, RMSNorm gains and biases (rank 1) alone. burn's AdamW decays every tensor, so
/// the optimiser runs with decay 0 and this mapper applies it, before the Adam update as AdamW
/// does.
struct DecayMatrices {
    keep: f32,
}

impl ModuleMapper for DecayMatrices {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        if D < 2 {
            return param;
        }
        let keep = self.keep;
        param.map(|value| checkpoint::replaced_value(value, |v| v.mul_scalar(keep)))
    }
}

/// A model with [`StableIds`].
pub fn with_stable_ids(model: Harmonizer) -> Harmonizer {
    model.map(&mut StableIds(0))
}

/// Learning rate at 0-based `step`: linear warm-up then cosine decay.
pub fn learning_rate(config: &TrainingConfig, step: usize) -> f64 {
    if step < config.warmup {
        return config.lr * (step + 1) as f64 / config.warmup as f64;
    }
    let progress = (step - config.warmup) as f64 / (config.steps - config.warmup).max(1) as f64;
    config.lr * 0.5 * (1.0 + (std::f64::consts::PI * progress.min(1.0)).cos())
}

/// `[S,S,3]` tensor of a host image.
fn image_tensor(rgb: &[f32], size: usize, device: &Device) -> Tensor<3> {
    Tensor::from_data(TensorData::new(rgb.to_vec(), [size, size, 3]), device)
}

/// `mean((pred − target)²)` over all pixels plus `masked_weight ×` the mean inside `hidden`
/// (`target_rgb` `[S][S][3]`, `hidden` `[S][S]`).
pub fn reconstruction_loss(
    prediction: Tensor<3>,
    target_rgb: &[f32],
    hidden: &[f32],
    masked_weight: f32,
    size: usize,
    device: &Device,
) -> Tensor<1> {
    let target = image_tensor(target_rgb, size, device);
    let hidden_t =
        Tensor::<3>::from_data(TensorData::new(hidden.to_vec(), [size, size, 1]), device);
    let squared = (prediction - target).powi_scalar(2);
    let full = squared.clone().mean();
    let count: f32 = hidden.iter().sum::<f32>().max(1.0);
    let masked = (squared * hidden_t).sum().div_scalar(3.0 * count);
    full + masked.mul_scalar(masked_weight)
}

/// The training state.
pub struct HarmonizerTrainer {
    /// Preset.
    pub preset: HarmonizerPreset,
    /// The model (on the autodiff device).
    pub model: Harmonizer,
    /// AdamW.
    pub optimizer: ModuleOptimizer,
    /// Steps done.
    pub step: usize,
    /// Training scenes.
    pub scenes: Vec<ViewSet>,
    device: Device,
    /// The other data-parallel devices (autodiff), [`TrainingConfig::devices`] after the
    /// first; empty on one device.
    replicas: Vec<Device>,
}

impl HarmonizerTrainer {
    /// A fresh model on `device` (autodiff is added here).
    pub fn new(preset: HarmonizerPreset, scenes: Vec<ViewSet>, device: &Device) -> Result<Self> {
        anyhow::ensure!(
            scenes
                .iter()
                .any(|s| s.views.len() >= preset.training.context_views),
            "no training scene has {} views",
            preset.training.context_views
        );
        let device = device.clone().autodiff();
        // Seeds the backend's generator (globally on some backends) so the initial weights are a
        // function of the preset's seed, like the examples.
        device.seed(preset.training.seed);
        let model = with_stable_ids(Harmonizer::new(&preset.model, &device)?);
        let t = &preset.training;
        let optimizer = AdamWConfig::new()
            .with_beta_2(0.95)
            // Decay is applied by `DecayMatrices` (matrices only), not by AdamW (every tensor).
            .with_weight_decay(0.0)
            .with_grad_clipping(Some(burn::grad_clipping::GradientClippingConfig::Norm(
                t.grad_clip,
            )))
            .init();
        Ok(Self {
            preset,
            model,
            optimizer,
            step: 0,
            scenes,
            device,
            replicas: Vec::new(),
        })
    }

    /// This trainer with data-parallel replicas on `devices` besides its own
    /// ([`TrainingConfig::devices`]): each step then trains `1 + devices.len()` examples.
    pub fn with_replicas(mut self, devices: &[Device]) -> Self {
        self.replicas = devices.iter().map(|d| d.clone().autodiff()).collect();
        self
    }

    /// Examples each step trains: one per device.
    pub fn examples_per_step(&self) -> usize {
        1 + self.replicas.len()
    }

    /// The example of 0-based `step` (a function of the seed and step, so resumed runs repeat).
    pub fn example_at(&self, step: usize) -> Example {
        let mut rng = StdRng::seed_from_u64(
            self.preset.training.seed ^ (step as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15),
        );
        let usable: Vec<&ViewSet> = self
            .scenes
            .iter()
            .filter(|s| s.views.len() >= self.preset.training.context_views)
            .collect();
        use rand::Rng;
        let set = usable[rng.random_range(0..usable.len())];
        let targets: Vec<usize> = (0..set.views.len())
            .filter(|&i| set.views[i].target)
            .collect();
        let target = targets[rng.random_range(0..targets.len())];
        let group = group_for(set, target, self.preset.training.context_views);
        make_example(
            set,
            &group,
            self.preset.model.image_size,
            self.preset.training.mask_supports,
            &mut rng,
        )
    }

    /// The geometry example of 0-based `step`: a target the geometry fit did not see, its
    /// nearest supports, random masks and appearance changes (a function of seed and step).
    pub fn geometry_example_at(&self, step: usize) -> Result<GeometryExample> {
        use rand::Rng;
        let t = &self.preset.training;
        let mut rng =
            StdRng::seed_from_u64(t.seed ^ (step as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let usable: Vec<(&ViewSet, Vec<usize>)> = self
            .scenes
            .iter()
            .filter(|s| s.views.len() >= t.context_views)
            .map(|s| {
                let targets = (0..s.views.len())
                    .filter(|&i| s.views[i].target && !s.views[i].fitted)
                    .collect();
                (s, targets)
            })
            .filter(|(_, targets): &(_, Vec<usize>)| !targets.is_empty())
            .collect();
        anyhow::ensure!(
            !usable.is_empty(),
            "no training scene has a target view outside its geometry fit"
        );
        let (set, targets) = &usable[rng.random_range(0..usable.len())];
        let target = targets[rng.random_range(0..targets.len())];
        let group = group_for(set, target, t.context_views);
        make_geometry_example(
            set,
            &group,
            self.preset.model.image_size,
            t.mask_supports,
            t.jitter(),
            &mut rng,
        )
    }

    /// The loss of example `index` for `model` on `device` (autodiff), scaled by `scale`.
    fn example_loss(
        &self,
        model: &Harmonizer,
        index: usize,
        device: &Device,
        scale: f32,
    ) -> Result<Tensor<1>> {
        let s = self.preset.model.image_size;
        let masked_weight = self.preset.training.masked_weight;
        let loss = if self.preset.model.geometry {
            let example = self.geometry_example_at(index)?;
            let prediction = model.forward_geometry(&example.input, device)?;
            reconstruction_loss(
                prediction,
                &example.target_rgb,
                &example.hidden,
                masked_weight,
                s,
                device,
            )
        } else {
            let example = self.example_at(index);
            let prediction = model.forward(&example.input, device)?;
            reconstruction_loss(
                prediction.reshape([s, s, 3]),
                &example.target_rgb,
                &example.hidden,
                masked_weight,
                s,
                device,
            )
        };
        Ok(loss.mul_scalar(scale))
    }

    /// One optimisation step; returns the loss (the mean over the step's examples).
    ///
    /// With data-parallel replicas ([`Self::with_replicas`]) the step's examples are
    /// `step·K + d` for the K devices: device `d` trains its own on a copy of the model
    /// ([`Module::fork`]), its gradients (of the loss divided by K) come to the first device,
    /// where [`GradientsAccumulator`] sums them in device order, and the optimiser takes one
    /// step there. burn 0.22's collective `all_reduce` would keep every replica's optimiser
    /// instead, but it runs on CUDA and the CubeCL CPU runtime only (wgpu answers "no device
    /// transport", Flex has none: docs/harmonizer.md).
    pub fn train_step(&mut self) -> Result<f32> {
        let k = self.examples_per_step();
        let scale = 1.0 / k as f32;
        let read = |loss: &Tensor<1>| -> Result<f32> {
            Ok(loss
                .clone()
                .into_data()
                .convert::<f32>()
                .try_into_vec::<f32>()
                .map_err(|e| anyhow::anyhow!("{e:?}"))?[0]
                / scale)
        };
        // Every device's forward and backward are queued first; the gradients move to the
        // first device afterwards (a move syncs the device it leaves), so the devices overlap.
        let mut losses = Vec::with_capacity(k);
        let mut per_device = Vec::with_capacity(k);
        for d in 0..k {
            let index = self.step * k + d;
            let (device, model) = if d == 0 {
                (self.device.clone(), self.model.clone())
            } else {
                let device = self.replicas[d - 1].clone();
                (device.clone(), self.model.clone().fork(&device))
            };
            let loss = self.example_loss(&model, index, &device, scale)?;
            per_device.push((GradientsParams::from_grads(loss.backward(), &model), model));
            losses.push(loss);
        }
        let mut accumulator = GradientsAccumulator::<Harmonizer>::new();
        for (d, (grads, model)) in per_device.into_iter().enumerate() {
            let grads = if d == 0 {
                grads
            } else {
                grads.to_device(&self.device, &model)
            };
            accumulator.accumulate(&self.model, grads);
        }
        let mut total = 0.0f32;
        for loss in &losses {
            total += read(loss)?;
        }
        let grads = accumulator.grads();
        let lr = learning_rate(&self.preset.training, self.step);
        let decayed = self.model.clone().map(&mut DecayMatrices {
            keep: (1.0 - lr * self.preset.training.weight_decay as f64) as f32,
        });
        self.model = self.optimizer.step(lr, decayed, grads);
        self.step += 1;
        Ok(total / k as f32)
    }

    /// Writes the optimiser state (`DIR/optimizer.HASH.bin`) and then the model
    /// (`DIR/harmonizer.safetensors`, with the step, `extra` metadata and the optimiser file's
    /// name and stamp), each atomically, then removes older optimiser files. A crash at any
    /// point leaves a model whose optimiser file exists: the last complete pair resumes.
    pub fn save(
        &self,
        dir: &Path,
        extra: &std::collections::BTreeMap<String, String>,
    ) -> Result<()> {
        let mut meta = extra.clone();
        meta.insert("step".into(), self.step.to_string());
        meta.insert("preset".into(), toml::to_string(&self.preset)?);
        let record = self
            .optimizer
            .to_record()
            .into_bytes()
            .map_err(|e| anyhow::anyhow!("serialising the optimiser: {e:?}"))?;
        // The model records the optimiser file's name, length and checksum; the optimiser goes
        // first under a name of its own, so the previous model's file survives until the new
        // model replaces it (a pair edited by hand is still refused by the stamp).
        let optimizer_file = optimizer_file_name(&record);
        meta.insert("optimizer_stamp".into(), stamp(&record));
        meta.insert(OPTIMIZER_FILE_KEY.into(), optimizer_file.clone());
        crate::image_io::write_atomic(&dir.join(&optimizer_file), &record)?;
        checkpoint::save_with(
            &self.model.valid(),
            &self.preset.model,
            &meta,
            &dir.join(MODEL_FILE),
        )?;
        remove_other_optimizer_files(dir, &optimizer_file)
    }

    /// Restores the state written by [`Self::save`] (same preset).
    pub fn resume(&mut self, dir: &Path) -> Result<std::collections::HashMap<String, String>> {
        let path = dir.join(MODEL_FILE);
        let meta = checkpoint::metadata(&path)?;
        let saved: HarmonizerPreset =
            toml::from_str(meta.get("preset").context("checkpoint has no preset")?)?;
        anyhow::ensure!(
            saved == self.preset,
            "{}: the run was started with a different preset; resume with the same --config",
            path.display()
        );
        let mut store = burn::store::SafetensorsStore::from_file(&path);
        use burn::store::ModuleSnapshot;
        let mut model = self.model.clone();
        let result = model
            .load_from(&mut store)
            .map_err(|e| anyhow::anyhow!("{}: {e:?}", path.display()))?;
        anyhow::ensure!(
            result.missing.is_empty(),
            "{}: missing tensors {:?}",
            path.display(),
            result.missing
        );
        self.model = model;
        // Older runs wrote one `optimizer.bin`.
        let optimizer_path = dir.join(
            meta.get(OPTIMIZER_FILE_KEY)
                .map_or(OPTIMIZER_FILE, |s| s.as_str()),
        );
        let step = meta.get("step").map_or("?", |s| s.as_str());
        let bytes = std::fs::read(&optimizer_path).with_context(|| {
            format!(
                "reading {}, the optimiser state of {} (step {step}): the pair was torn (the file was removed or never written); resume from a consistent copy",
                optimizer_path.display(),
                path.display()
            )
        })?;
        let expected = meta
            .get("optimizer_stamp")
            .context("checkpoint has no optimizer_stamp (written by an older version)")?;
        anyhow::ensure!(
            *expected == stamp(&bytes),
            "{} does not belong to {} (step {step}): the pair was torn; resume from a consistent copy",
            optimizer_path.display(),
            path.display(),
        );
        let record =
            burn::optim::OptimizerRecord::from_bytes(burn::tensor::Bytes::from_bytes_vec(bytes))
                .map_err(|e| anyhow::anyhow!("{}: {e:?}", optimizer_path.display()))?;
        self.optimizer = self.optimizer.clone().load_record(record);
        self.step = meta
            .get("step")
            .and_then(|s| s.parse().ok())
            .context("checkpoint has no step")?;
        Ok(meta)
    }
}

/// `LEN:FNV-1a-64` of `bytes`: identifies the optimiser file a model file was saved with.
fn stamp(bytes: &[u8]) -> String {
    let hash = crate::hash::fnv1a(bytes);
    format!("{}:{hash:016x}", bytes.len())
}

/// Model file in a training folder (what `fit_scene` loads).
pub const MODEL_FILE: &str = "harmonizer.safetensors";
/// Optimiser state file of runs written before the files were named by their content (the
/// model's `optimizer_file` metadata names today's, `optimizer.HASH.bin`).
pub const OPTIMIZER_FILE: &str = "optimizer.bin";
/// Model metadata key naming its optimiser file.
const OPTIMIZER_FILE_KEY: &str = "optimizer_file";

/// `optimizer.HASH.bin`: the optimiser file of `record`, named by its content.
fn optimizer_file_name(record: &[u8]) -> String {
    format!("optimizer.{:016x}.bin", crate::hash::fnv1a(record))
}

/// Removes the optimiser files in `dir` other than `keep` (the pairs that are no longer the
/// model's).
fn remove_other_optimizer_files(dir: &Path, keep: &str) -> Result<()> {
    let entries = std::fs::read_dir(dir).with_context(|| format!("listing {}", dir.display()))?;
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().to_string();
        let is_optimizer =
            name == OPTIMIZER_FILE || (name.starts_with("optimizer.") && name.ends_with(".bin"));
        if is_optimizer && name != keep {
            std::fs::remove_file(entry.path())
                .with_context(|| format!("removing {}", entry.path().display()))?;
        }
    }
    Ok(())
}

/// PSNR of `prediction` vs `truth` over the pixels where `weights` is 1 (`[S·S]`), dB.
pub fn weighted_psnr(prediction: &[f32], truth: &[f32], weights: Option<&[f32]>) -> f64 {
    let mut se = 0.0f64;
    let mut n = 0.0f64;
    for (i, (p, t)) in prediction.iter().zip(truth).enumerate() {
        let w = weights.map_or(1.0, |w| w[i / 3] as f64);
        se += w * ((p - t) as f64).powi(2);
        n += w;
    }
    if n == 0.0 {
        return f64::NAN;
    }
    -10.0 * (se / n).max(1e-12).log10()
}

/// The four predictions of one validation example: the model (mask-aware), the same weights
/// with the plain update, and the [`baselines`] mean-colour fill and nearest-support copy.
pub fn predictions(
    model: &Harmonizer,
    example: &Example,
    device: &Device,
) -> Result<[Vec<f32>; 4]> {
    let host = |t: Tensor<4>| crate::host::to_host(t, "a harmonizer output");
    let aware = host(model.forward_with(&example.input, TokenWeighting::MaskAware, device)?)?;
    let plain = host(model.forward_with(&example.input, TokenWeighting::Plain, device)?)?;
    Ok([
        aware,
        plain,
        baselines::mean_fill(example),
        baselines::nearest_view_fill(example),
    ])
}

/// Every prediction of one geometry validation example (`[S][S][3]` each).
pub struct GeometryPredictions {
    /// The model with its configured update.
    pub model: Vec<f32>,
    /// The same weights with the plain update (β ≡ 1, no coverage weights either).
    pub plain_update: Vec<f32>,
    /// The target's render of the fitted scene (real pixels outside the mask).
    pub render: Vec<f32>,
    /// The geometric prior alone.
    pub warp_prior: Vec<f32>,
    /// The mean visible colour.
    pub mean_fill: Vec<f32>,
    /// The perfect-depth oracle, where the scene has true depth.
    pub nearest_view: Option<Vec<f32>>,
    /// The prior without its appearance correction (information: what the exposure
    /// correction is worth).
    pub uncorrected_prior: Vec<f32>,
    /// The locally corrected render ([`super::fill::local_correction`]), a hand-made candidate.
    pub local_render: Vec<f32>,
    /// Mean of the corrected render and the valid corrected warps, a hand-made candidate.
    pub candidate_mean: Vec<f32>,
}

/// Runs the model and every baseline on `example`.
pub fn geometry_predictions(
    model: &Harmonizer,
    example: &GeometryExample,
    device: &Device,
) -> Result<GeometryPredictions> {
    let host = |t: Tensor<3>| crate::host::to_host(t, "a harmonizer output");
    let input = &example.input;
    let mean = baselines::visible_mean_of(&input.target_rgb, &input.target_static);
    let n = input.target_static.len();
    let mean_image: Vec<f32> = (0..n).flat_map(|_| mean).collect();
    Ok(GeometryPredictions {
        model: host(model.forward_geometry(input, device)?)?,
        plain_update: host(model.forward_geometry_plain(input, device)?)?,
        render: input.render_composited(),
        warp_prior: input.prior_composited(),
        mean_fill: super::warp::composite(&input.target_rgb, &input.target_static, &mean_image),
        nearest_view: example.oracle.clone(),
        uncorrected_prior: input.uncorrected_prior_composited(),
        local_render: input.local_render_composited(),
        candidate_mean: input.candidate_mean_composited(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::harmonizer::config::HarmonizerConfig;

    fn values<const D: usize>(tensor: Tensor<D>) -> Vec<f32> {
        tensor
            .into_data()
            .convert::<f32>()
            .try_into_vec()
            .expect("f32")
    }

    #[test]
    fn non_finite_training_weights_are_errors_naming_the_key() {
        let preset = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/harmonizer-tiny.toml");
        let text = std::fs::read_to_string(&preset).unwrap();
        let dir = std::env::temp_dir().join(format!("prisplat_preset_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for (line, key) in [
            ("weight_decay = nan", "training.weight_decay"),
            ("grad_clip = 0.0", "training.grad_clip"),
            ("masked_weight = -1.0", "training.masked_weight"),
        ] {
            let field = line.split(' ').next().unwrap();
            let edited: String = text
                .lines()
                .map(|l| {
                    if l.starts_with(&format!("{field} ")) {
                        line.to_string()
                    } else {
                        l.to_string()
                    }
                })
                .collect::<Vec<_>>()
                .join("\n");
            let file = dir.join(format!("{field}.toml"));
            std::fs::write(&file, edited).unwrap();
            let err = HarmonizerPreset::load(&file).unwrap_err().to_string();
            assert!(err.contains(key), "{line}: {err}");
        }
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn weight_decay_scales_matrices_and_leaves_gains_alone() {
        let device = crate::device::cpu_device();
        let model = Harmonizer::new(&HarmonizerConfig::test_size(), &device).expect("model");
        let decayed = model.clone().map(&mut DecayMatrices { keep: 0.5 });
        let halved: Vec<f32> = values(model.embed.weight.val())
            .iter()
            .map(|v| v * 0.5)
            .collect();
        assert_eq!(values(decayed.embed.weight.val()), halved);
        assert_eq!(
            values(decayed.embed_norm.gamma.val()),
            values(model.embed_norm.gamma.val()),
            "rank-1 gains are not decayed"
        );
        assert_eq!(
            decayed.embed.weight.id, model.embed.weight.id,
            "ids are kept, so the optimiser state still applies"
        );
    }

    /// Six views of a colour-gradient "scene" on a circle, S = 16 (no rendering needed).
    fn gradient_scene() -> ViewSet {
        let size = 16usize;
        let views = (0..6)
            .map(|i| {
                let angle = i as f32 * 0.3;
                let position = glam::Vec3::new(angle.sin() * 3.0, 0.0, -angle.cos() * 3.0);
                let camera = crate::synthetic::look_at(
                    position,
                    glam::Vec3::ZERO,
                    size as u32,
                    size as u32,
                    16.0,
                );
                let rgb = (0..size * size)
                    .flat_map(|p| {
                        let (x, y) = ((p % size) as f32, (p / size) as f32);
                        [x / size as f32, y / size as f32, (i as f32 + 1.0) / 7.0]
                    })
                    .collect();
                crate::harmonizer::data::PosedImage {
                    name: format!("view{i}"),
                    camera,
                    rgb,
                    depth: None,
                    target: true,
                    support: true,
                    fitted: false,
                    render: None,
                    fitted_depth: None,
                }
            })
            .collect();
        ViewSet {
            name: "gradient".into(),
            views,
            points: None,
        }
    }

    #[test]
    fn two_devices_train_as_one_device_with_both_examples() {
        // Data-parallel on two devices (the CPU backend and the wgpu adapter) against the same
        // two examples per step on the CPU backend alone: the same model up to the two
        // backends' float rounding; one example per step trains another model.
        let preset = HarmonizerPreset {
            model: HarmonizerConfig::test_size(),
            training: TrainingConfig {
                steps: 2,
                warmup: 1,
                context_views: 3,
                ..TrainingConfig::default()
            },
        };
        let main = crate::device::named_device("cpu").expect("cpu");
        let second = crate::device::named_device("wgpu").expect("wgpu");
        let trained = |replicas: &[Device]| {
            let mut t = HarmonizerTrainer::new(preset.clone(), vec![gradient_scene()], &main)
                .expect("trainer")
                .with_replicas(replicas);
            let losses: Vec<f32> = (0..2).map(|_| t.train_step().expect("step")).collect();
            (losses, values(t.model.embed.weight.val()))
        };
        let (parallel_losses, parallel) = trained(std::slice::from_ref(&second));
        let (serial_losses, serial) = trained(std::slice::from_ref(&main));
        let (_, alone) = trained(&[]);
        let largest = |a: &[f32], b: &[f32]| {
            a.iter()
                .zip(b)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0f32, f32::max)
        };
        let differ = largest(&parallel, &serial);
        let moved = largest(&alone, &serial);
        eprintln!(
            "two devices vs one: weights {differ:.2e} apart; one example per step: {moved:.2e}; \
             losses {parallel_losses:?} vs {serial_losses:?}"
        );
        assert!(differ <= 1e-5, "weights differ by {differ:.2e}");
        assert!(
            moved > 100.0 * differ.max(1e-7),
            "one example per step: {moved:.2e}"
        );
        for (p, s) in parallel_losses.iter().zip(&serial_losses) {
            assert!((p - s).abs() <= 1e-5 * s.abs().max(1.0), "{p} vs {s}");
        }
        assert!(crate::device::named_device("wgpu:gpu").is_err());
        assert!(crate::device::named_device("cpu:discrete:0").is_err());
        assert!(
            crate::device::named_device("wgpu:discrete:x")
                .unwrap_err()
                .contains("adapter index")
        );
    }

    #[test]
    fn a_resumed_run_repeats_the_uninterrupted_one() {
        let device = crate::device::cpu_device();
        let preset = HarmonizerPreset {
            model: HarmonizerConfig::test_size(),
            training: TrainingConfig {
                steps: 3,
                warmup: 1,
                context_views: 3,
                ..TrainingConfig::default()
            },
        };
        let trainer = || {
            HarmonizerTrainer::new(preset.clone(), vec![gradient_scene()], &device)
                .expect("trainer")
        };
        let dir = std::env::temp_dir().join(format!("prisplat_harm_resume_{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let mut straight = trainer();
        straight.train_step().expect("step");
        straight.save(&dir, &Default::default()).expect("save");
        let losses: Vec<f32> = (0..2)
            .map(|_| straight.train_step().expect("step"))
            .collect();
        assert!(losses.iter().all(|l| l.is_finite()), "losses {losses:?}");

        // A fresh trainer (other random init) continues from the checkpoint of step 1.
        let mut resumed = trainer();
        resumed.resume(&dir).expect("resume");
        assert_eq!(resumed.step, 1);
        let resumed_losses: Vec<f32> = (0..2)
            .map(|_| resumed.train_step().expect("step"))
            .collect();
        assert_eq!(resumed_losses, losses, "losses after resume");
        assert_eq!(
            values(resumed.model.embed.weight.val()),
            values(straight.model.embed.weight.val()),
            "weights after resume"
        );
        // A crash after the optimiser file but before the model: the last pair still resumes.
        std::fs::write(dir.join("optimizer.00000000deadbeef.bin"), b"half a save").unwrap();
        let mut after_crash = trainer();
        after_crash.resume(&dir).expect("the previous pair resumes");
        assert_eq!(after_crash.step, 1);
        // A torn pair (the optimiser file of another step) is refused.
        straight.save(&dir, &Default::default()).expect("save");
        assert!(
            !dir.join("optimizer.00000000deadbeef.bin").exists(),
            "a save removes the optimiser files no model names"
        );
        let model_of_step_3 = std::fs::read(dir.join(MODEL_FILE)).unwrap();
        let mut other = trainer();
        other.train_step().expect("step");
        other.save(&dir, &Default::default()).expect("save");
        std::fs::write(dir.join(MODEL_FILE), model_of_step_3).unwrap();
        let err = trainer().resume(&dir).unwrap_err().to_string();
        std::fs::remove_dir_all(&dir).ok();
        assert!(err.contains("torn"), "{err}");
    }
}
