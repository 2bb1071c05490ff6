//! Training configuration: TOML presets in `configs/` (`paper.toml`, `cpu.toml`, `tiny.toml`).
//!
//! Every field has a default (the CPU schedule of docs/method.md §1.1: the paper's iteration
//! constants × 0.1, learning rates unchanged), unknown keys are rejected so a typo never
//! silently falls back to a default, and [`TrainConfig::validate`] checks ranges.

use super::sizing::{Count, SizingConfig};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Iteration schedule (1-based iteration numbers, as in the reference code).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScheduleConfig {
    /// Total optimisation steps (one view each). Paper 30 000, CPU 3 000; `"auto"` stops when
    /// the training-view proxy flattens, at most `sizing.iteration_cap` ([`super::sizing`]).
    pub iterations: Count,
    /// Raise the active SH degree by one every this many steps (Inria 1 000; CPU 100).
    pub sh_degree_interval: usize,
    /// Evaluate PSNR on the test views every this many steps for the training curve (0 = never).
    pub eval_every: usize,
    /// Write a checkpoint every this many steps (0 = only at the end and on Ctrl-C).
    pub checkpoint_every: usize,
    /// Seed of view order, random initialisation and split sampling.
    pub seed: u64,
    /// Time each stage of every step (a device sync after each) and print the medians at the
    /// end (`train::profile`; slower, for finding where a step goes).
    pub profile_steps: bool,
}

impl Default for ScheduleConfig {
    fn default() -> Self {
        Self {
            iterations: Count::Fixed(3000),
            sh_degree_interval: 100,
            eval_every: 250,
            checkpoint_every: 500,
            seed: 0,
            profile_steps: false,
        }
    }
}

/// The Gaussian model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelConfig {
    /// Largest SH degree (0–3; 3DGS uses 3).
    pub sh_degree: u32,
    /// Hard cap on the number of Gaussians; densification stops growing at it. `"auto"`: growth
    /// stops when it stops paying, at most `sizing.gaussian_cap` ([`super::sizing`]).
    pub max_gaussians: Count,
    /// Gaussians of the random initialisation used when the scene has no points.
    pub random_init_count: usize,
    /// Factor on the random initialisation's scales (Inria: 1, the RMS distance to the 3
    /// nearest neighbours). In a uniform cloud those scales make every pixel's ray cross
    /// hundreds of splats — 405 blends per pixel on fox at 10 000 Gaussians, against 148 for
    /// SfM-initialised garden Gaussians (docs/generated/training_benchmark.md) — and the overlap grows as
    /// `count^(1/3)`; a factor below 1 cuts the early steps' cost by about its square. Measured
    /// on a whole fit (fox medium, `bench.toml`): 0.5 lost 0.38 dB and was not faster, because
    /// growth fills the budget early (docs/history/notebook-2026-12.md#fit-step-vs-bench).
    /// Points from SfM or the bootstrap are not affected. In (0, 1].
    pub random_init_scale: f32,
    /// Masked methods on data without SfM points: iterations of a vanilla fit from the random
    /// cloud whose opaque Gaussians then stand in for SfM points (0 = start the masked fit from
    /// the random cloud). The mask's feature target needs renders that already resemble the
    /// images; from random Gaussians it is ≈ 0 everywhere and the mask collapses (docs/masks.md).
    pub point_bootstrap_iterations: usize,
    /// Whether the bootstrap's steps count inside `schedule.iterations` (the masked fit then
    /// takes the rest, every stage boundary moved with it; a fit costs about a vanilla fit's
    /// time) or come before a masked fit of the full length (better on fox at `bench.toml`,
    /// 1.38× the vanilla time; docs/results.md, "The robust default on clean captures").
    pub point_bootstrap_in_run: bool,
    /// Gaussian budget of the bootstrap (0 = the fit's own `max_gaussians`). It only makes
    /// stand-in points, so it needs about as many as SfM would give, not the fit's budget; on
    /// fox at `cpu.toml` the full 100 000 made the bootstrap's 900 steps 42 % of a vanilla
    /// fit's time (docs/results.md, "The robust default on clean captures").
    pub point_bootstrap_max_gaussians: usize,
    /// Background colour composited behind the Gaussians (method: black).
    pub background: [f32; 3],
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self {
            sh_degree: 3,
            max_gaussians: Count::Fixed(100_000),
            random_init_count: 20_000,
            random_init_scale: 1.0,
            point_bootstrap_iterations: 0,
            point_bootstrap_in_run: true,
            point_bootstrap_max_gaussians: 0,
            background: [0.0; 3],
        }
    }
}

/// Learning rates (docs/method.md §2, Inria defaults). Position rates are multiplied by the scene
/// extent E and decay log-linearly from `means_start` to `means_end` over all iterations.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LearningRateConfig {
    /// Initial position LR (× E).
    pub means_start: f64,
    /// Final position LR (× E).
    pub means_end: f64,
    /// SH DC LR.
    pub sh_dc: f64,
    /// Higher SH bands LR (Inria: DC / 20).
    pub sh_rest: f64,
    /// Opacity-logit LR (Inria current: 0.025).
    pub opacity: f64,
    /// Log-scale LR.
    pub scaling: f64,
    /// Quaternion LR.
    pub rotation: f64,
    /// Adam epsilon (Inria 1e-15; burn's default 1e-5 would damp small gradients).
    pub adam_epsilon: f32,
}

impl Default for LearningRateConfig {
    fn default() -> Self {
        Self {
            means_start: 1.6e-4,
            means_end: 1.6e-6,
            sh_dc: 2.5e-3,
            sh_rest: 1.25e-4,
            opacity: 0.025,
            scaling: 5e-3,
            rotation: 1e-3,
            adam_epsilon: 1e-15,
        }
    }
}

/// Adaptive density control (docs/method.md §2). Bounds are exclusive like the reference code:
/// densify when `start < it < stop` and `it % interval == 0`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DensifyConfig {
    /// Densify after this iteration (Inria 500; CPU 50).
    pub start: usize,
    /// Stop densifying at this iteration (Inria 15 000; CPU 1 500).
    pub stop: usize,
    /// Steps between densifications (Inria 100; CPU 10).
    pub interval: usize,
    /// Mean NDC-space positional gradient that triggers clone/split (Inria 2e-4).
    pub grad_threshold: f32,
    /// Prune Gaussians below this opacity (Inria 0.005).
    pub min_opacity: f32,
    /// Clone if the largest scale ≤ this fraction of E, else split (Inria 0.01).
    pub percent_dense: f32,
    /// Reset opacities every this many steps while densifying (Inria 3 000; CPU 300; 0 = off).
    pub opacity_reset_interval: usize,
    /// Inria also prunes Gaussians wider than 20 px on screen or 0.1·E in the world after the
    /// first reset; RobustSplat/PriSplat switch it off.
    pub prune_large: bool,
}

impl Default for DensifyConfig {
    fn default() -> Self {
        Self {
            start: 50,
            stop: 1500,
            interval: 10,
            grad_threshold: 2e-4,
            min_opacity: 0.005,
            percent_dense: 0.01,
            opacity_reset_interval: 300,
            prune_large: true,
        }
    }
}

/// Photometric loss `(1 − λ)·L1 + λ·(1 − SSIM)`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LossConfig {
    /// λ (method: 0.2).
    pub ssim_weight: f32,
}

impl Default for LossConfig {
    fn default() -> Self {
        Self { ssim_weight: 0.2 }
    }
}

/// Per-view colour correction of training renders (never applied to test views).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ExposureMode {
    /// No correction.
    Off,
    /// One scalar gain per view (the method's exposure, docs/method.md D7).
    Gain,
    /// A 3×3 colour matrix plus offset per view (appearance correction).
    Affine,
}

/// Per-view exposure / appearance correction.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExposureConfig {
    /// Which correction.
    pub mode: ExposureMode,
    /// Enabled from this iteration on (method 3 000; CPU 300).
    pub start: usize,
    /// LR at the first iteration (method 5e-3), decaying linearly to `lr_end` at the last.
    pub lr_start: f64,
    /// LR at the last iteration (method 1e-3).
    pub lr_end: f64,
}

impl Default for ExposureConfig {
    fn default() -> Self {
        Self {
            mode: ExposureMode::Affine,
            start: 300,
            lr_start: 5e-3,
            lr_end: 1e-3,
        }
    }
}

/// Where images come from and at which resolution they are fitted.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DataConfig {
    /// Divide photo sides by this factor (ignored when `max_side` is set).
    pub downscale: f32,
    /// When > 0, scale so the longer side is at most this many pixels.
    pub max_side: u32,
    /// Where the photos are kept during the fit.
    pub image_storage: ImageStorage,
    /// With host storage: how many views' device copies are kept (the step's view and the
    /// few a stage reads beside it), ≥ 1.
    pub image_cache_views: usize,
}

impl Default for DataConfig {
    fn default() -> Self {
        Self {
            downscale: 4.0,
            max_side: 0,
            image_storage: ImageStorage::Auto,
            image_cache_views: DEFAULT_IMAGE_CACHE_VIEWS,
        }
    }
}

/// Device copies a host-stored capture keeps by default: the step's view, its neighbours in
/// a stage (the mask's residual, the sizing's checks) and one spare.
pub const DEFAULT_IMAGE_CACHE_VIEWS: usize = 4;

/// Largest capture (all views' images as f32 at the fitting resolution, bytes) that
/// [`ImageStorage::Auto`] keeps on the device: 1 GiB, e.g. 180 photos at 1280×720; fox at 1/4
/// (67 views at 480×270, 104 MB) and every benchmark stay there as before.
pub const AUTO_DEVICE_IMAGE_BYTES: u64 = 1 << 30;

/// Where a fit keeps its photos (`data.image_storage`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ImageStorage {
    /// `device` when the capture's images take at most [`AUTO_DEVICE_IMAGE_BYTES`] as f32,
    /// else `host`.
    #[default]
    Auto,
    /// Every image as `[H,W,3]` f32 on the device: no upload per step, memory grows with the
    /// capture (4 bytes per channel).
    Device,
    /// 8-bit RGB on the host (exact for photos), uploaded per step through a cache of
    /// `image_cache_views` views: device memory grows with the batch, host memory by 1 byte
    /// per channel.
    Host,
    /// Nothing kept: each step decodes its view from the image cache's 8-bit PNG (the same
    /// values) into a cache of `image_cache_views` device copies, so memory does not grow with
    /// the capture at all; needs the image cache (not `--no-cache`), costs a PNG decode per
    /// step that misses the cache.
    Disk,
}

impl ImageStorage {
    /// What `auto` means for a capture whose images take `f32_bytes` as f32 (other values
    /// are returned as they are).
    pub fn resolve(self, f32_bytes: u64) -> Self {
        match self {
            ImageStorage::Auto if f32_bytes > AUTO_DEVICE_IMAGE_BYTES => ImageStorage::Host,
            ImageStorage::Auto => ImageStorage::Device,
            chosen => chosen,
        }
    }
}

/// Evaluation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvalConfig {
    /// LPIPS(AlexNet) weights (safetensors); LPIPS is skipped with a warning when missing.
    pub lpips_weights: String,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            lpips_weights: "../shared/data/lpips/alex.safetensors".into(),
        }
    }
}

/// The whole configuration, one TOML file.
#[derive(Clone, Debug, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Iteration schedule.
    pub schedule: ScheduleConfig,
    /// Gaussian model.
    pub model: ModelConfig,
    /// Learning rates.
    pub lr: LearningRateConfig,
    /// Density control.
    pub densify: DensifyConfig,
    /// Loss weights.
    pub loss: LossConfig,
    /// Exposure correction.
    pub exposure: ExposureConfig,
    /// Data loading.
    pub data: DataConfig,
    /// Evaluation.
    pub eval: EvalConfig,
    /// Method and stage boundaries.
    pub stages: super::stages::StagesConfig,
    /// Density control of the masked methods.
    pub robust_densify: super::stages::RobustDensifyConfig,
    /// Mask MLP and its supervision.
    pub mask: crate::mask::config::MaskConfig,
    /// The harmonisation event (method `prisplat`).
    pub harmonize: super::harmonize::HarmonizeConfig,
    /// Thresholds and caps of the automatic sizing (`"auto"` counts, `sizing.auto_sh`).
    pub sizing: SizingConfig,
    /// Kernel refinements, rows per thread and the stage timer of the renders the steps make
    /// (A/B runs of one binary; everything on by default).
    pub kernels: crate::render::kernel_tuning::KernelTuning,
}

/// Why a configuration was rejected.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// TOML syntax, an unknown key or a wrongly typed value (the message names the key).
    #[error("{path}: {message}")]
    Parse {
        /// The file.
        path: String,
        /// The parser's message, naming the key and line.
        message: String,
    },
    /// A value outside its range, in a section that explains itself.
    #[error("{path}: {message}")]
    Invalid {
        /// The file.
        path: String,
        /// The message, naming the key.
        message: String,
    },
    /// A value outside its range.
    #[error("{path}: `{key}` = {value}: {reason}")]
    Range {
        /// The file.
        path: String,
        /// Dotted key (`densify.interval`).
        key: &'static str,
        /// The value.
        value: String,
        /// The allowed range.
        reason: &'static str,
    },
}

impl TrainConfig {
    /// Reads and validates a TOML file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: name.clone(),
            source,
        })?;
        Self::from_toml(&text, &name)
    }

    /// Parses and validates TOML text; `source` names it in errors.
    /// Stage boundaries the text leaves out take their CPU-schedule default at the same fraction
    /// of the text's run ([`super::run_length`]).
    pub fn from_toml(text: &str, source: &str) -> Result<Self, ConfigError> {
        let config = Self::parse(text, source)?;
        config.validate(source)?;
        Ok(config)
    }

    /// [`Self::from_toml`] without the range checks.
    fn parse(text: &str, source: &str) -> Result<Self, ConfigError> {
        let parse_error = |e: toml::de::Error| ConfigError::Parse {
            path: source.to_string(),
            message: e.to_string(),
        };
        // Parsed twice: once as a table (which keys the text sets), once as the struct straight
        // from the text, so errors keep their line and column (a `Value` has no spans).
        let table: toml::Table = toml::from_str(text).map_err(parse_error)?;
        let mut config: Self = toml::from_str(text).map_err(parse_error)?;
        super::run_length::fill_unset(&mut config, |key| {
            let (section, field) = key.split_once('.').expect("dotted key");
            table
                .get(section)
                .and_then(toml::Value::as_table)
                .is_some_and(|t| t.contains_key(field))
        });
        Ok(config)
    }

    /// This configuration over a run of `iterations` steps with every stage boundary moved in
    /// proportion (the same recipe, shorter or longer: [`super::run_length::rescale`]).
    pub fn with_iterations(&self, iterations: super::sizing::Count) -> Self {
        let mut config = self.clone();
        let from = super::run_length::nominal_length(self);
        config.schedule.iterations = iterations;
        let to = super::run_length::nominal_length(&config);
        super::run_length::rescale(&mut config, from, to);
        config
    }

    /// This configuration with one `section.key=value` assignment applied (`value` in TOML
    /// syntax: `true`, `0.05`, `"text"`, `[1, 2]`; a bare word is taken as a string), checked
    /// like a file: unknown keys and out-of-range values are errors naming the assignment.
    pub fn with_override(&self, assignment: &str) -> Result<Self, ConfigError> {
        let source = format!("--set {assignment}");
        let invalid = |message: String| ConfigError::Invalid {
            path: source.clone(),
            message,
        };
        let (key, value) = assignment
            .split_once('=')
            .ok_or_else(|| invalid("expected section.key=value".into()))?;
        let (section, field) = key
            .trim()
            .split_once('.')
            .ok_or_else(|| invalid(format!("`{key}` is not of the form section.key")))?;
        let value = value.trim();
        let parsed: toml::Value = toml::from_str::<toml::Table>(&format!("v = {value}"))
            .ok()
            .and_then(|mut t| t.remove("v"))
            .unwrap_or_else(|| toml::Value::String(value.to_string()));
        let mut table: toml::Table = toml::from_str(&self.to_toml()).expect("own TOML parses");
        let entry = table
            .entry(section.to_string())
            .or_insert_with(|| toml::Value::Table(Default::default()));
        let toml::Value::Table(section_table) = entry else {
            return Err(invalid(format!("`{section}` is not a section")));
        };
        section_table.insert(field.to_string(), parsed);
        let text = toml::to_string(&table).expect("table serialises");
        let mut config = Self::parse(&text, &source)?;
        // A new run length moves the stage boundaries with it, as `--iterations` does.
        let (from, to) = (
            super::run_length::nominal_length(self),
            super::run_length::nominal_length(&config),
        );
        super::run_length::rescale(&mut config, from, to);
        config.validate(&source)?;
        Ok(config)
    }

    /// The configuration as TOML (written into every run folder).
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("config serialises")
    }

    /// Checks value ranges; the first value out of range is the error, naming `source` and
    /// the key.
    pub fn validate(&self, source: &str) -> Result<(), ConfigError> {
        self.check_counts(source)?;
        self.check_harmonize(source)?;
        self.check_values(source)?;
        self.check_sections(source)
    }

    /// An out-of-range error of `source`.
    fn range_error(
        source: &str,
        key: &'static str,
        value: String,
        reason: &'static str,
    ) -> ConfigError {
        ConfigError::Range {
            path: source.to_string(),
            key,
            value,
            reason,
        }
    }

    /// Counts and sizes: iterations, SH degree and interval, Gaussian cap, the random
    /// initialisation's scale, the densification interval.
    fn check_counts(&self, source: &str) -> Result<(), ConfigError> {
        let range = |key, value, reason| Self::range_error(source, key, value, reason);
        let s = &self.schedule;
        if s.iterations == Count::Fixed(0) {
            return Err(range(
                "schedule.iterations",
                "0".into(),
                "must be ≥ 1 or \"auto\"",
            ));
        }
        if s.sh_degree_interval == 0 {
            return Err(range(
                "schedule.sh_degree_interval",
                "0".into(),
                "must be ≥ 1",
            ));
        }
        if self.model.sh_degree > crate::gaussians::MAX_SH_DEGREE {
            return Err(range(
                "model.sh_degree",
                self.model.sh_degree.to_string(),
                "must be 0–3",
            ));
        }
        if self.model.max_gaussians == Count::Fixed(0) {
            return Err(range(
                "model.max_gaussians",
                "0".into(),
                "must be ≥ 1 or \"auto\"",
            ));
        }
        let limit = crate::render::splat::MAX_GAUSSIANS;
        for (key, count) in [
            (
                "model.max_gaussians",
                match self.model.max_gaussians {
                    Count::Fixed(n) => n,
                    Count::Auto => 0,
                },
            ),
            ("sizing.gaussian_cap", self.sizing.gaussian_cap),
            ("model.random_init_count", self.model.random_init_count),
            (
                "model.point_bootstrap_max_gaussians",
                self.model.point_bootstrap_max_gaussians,
            ),
        ] {
            if count > limit {
                return Err(range(
                    key,
                    count.to_string(),
                    "must be at most 67 107 840 (one render's scan over the Gaussians: \
                     65 535 blocks of 1 024)",
                ));
            }
        }
        let scale = self.model.random_init_scale;
        if !(scale.is_finite() && scale > 0.0 && scale <= 1.0) {
            return Err(range(
                "model.random_init_scale",
                scale.to_string(),
                "must be in (0, 1]",
            ));
        }
        if self.densify.interval == 0 {
            return Err(range("densify.interval", "0".into(), "must be ≥ 1"));
        }
        Ok(())
    }

    /// `[harmonize]`'s counts and shares.
    fn check_harmonize(&self, source: &str) -> Result<(), ConfigError> {
        let range = |key, value, reason| Self::range_error(source, key, value, reason);
        let h = &self.harmonize;
        if h.views < 2 {
            return Err(range(
                "harmonize.views",
                h.views.to_string(),
                "must be ≥ 2 (the target and at least one support)",
            ));
        }
        if h.warmup == 0 {
            return Err(range("harmonize.warmup", "0".into(), "must be ≥ 1"));
        }
        if !(h.fill_max_spread.is_finite() && h.fill_max_spread >= 0.0) {
            return Err(range(
                "harmonize.fill_max_spread",
                h.fill_max_spread.to_string(),
                "must be a number ≥ 0 (colour units, [0, 1])",
            ));
        }
        if !(h.floater_share > 0.0 && h.floater_share <= 1.0) {
            return Err(range(
                "harmonize.floater_share",
                h.floater_share.to_string(),
                "must be in (0, 1] (1 keeps every Gaussian in the event's renders)",
            ));
        }
        if !(h.min_fill_share >= 0.0 && h.min_fill_share <= 1.0) {
            return Err(range(
                "harmonize.min_fill_share",
                h.min_fill_share.to_string(),
                "must be in [0, 1] (a share of each view's masked pixels)",
            ));
        }
        if !(h.min_score.is_finite() && h.min_score >= 0.0) {
            return Err(range(
                "harmonize.min_score",
                h.min_score.to_string(),
                "must be a number ≥ 0",
            ));
        }
        Ok(())
    }

    /// Loss weights, data scale, background, learning rates and every remaining float: finite
    /// and in range.
    fn check_values(&self, source: &str) -> Result<(), ConfigError> {
        let range = |key, value, reason| Self::range_error(source, key, value, reason);
        if !(0.0..=1.0).contains(&self.loss.ssim_weight) {
            return Err(range(
                "loss.ssim_weight",
                self.loss.ssim_weight.to_string(),
                "must be in [0, 1]",
            ));
        }
        if !(self.data.downscale.is_finite() && self.data.downscale >= 1.0) {
            return Err(range(
                "data.downscale",
                self.data.downscale.to_string(),
                "must be ≥ 1",
            ));
        }
        if self
            .model
            .background
            .iter()
            .any(|c| !(0.0..=1.0).contains(c))
        {
            return Err(range(
                "model.background",
                format!("{:?}", self.model.background),
                "each channel in [0, 1]",
            ));
        }
        let lrs = [
            ("lr.means_start", self.lr.means_start),
            ("lr.means_end", self.lr.means_end),
            ("lr.sh_dc", self.lr.sh_dc),
            ("lr.sh_rest", self.lr.sh_rest),
            ("lr.opacity", self.lr.opacity),
            ("lr.scaling", self.lr.scaling),
            ("lr.rotation", self.lr.rotation),
            ("exposure.lr_start", self.exposure.lr_start),
            ("exposure.lr_end", self.exposure.lr_end),
        ];
        for (key, value) in lrs {
            if !(value.is_finite() && value >= 0.0) {
                return Err(range(key, value.to_string(), "must be finite and ≥ 0"));
            }
        }
        self.check_floats(source)?;
        if self.lr.means_start > 0.0 && self.lr.means_end <= 0.0 {
            return Err(range(
                "lr.means_end",
                self.lr.means_end.to_string(),
                "must be > 0 for the log-linear decay",
            ));
        }
        Ok(())
    }

    /// Thresholds, shares and tolerances: finite and in range (a NaN threshold would silently
    /// switch densification or pruning off; a zero Adam epsilon divides by zero on the first
    /// step).
    fn check_floats(&self, source: &str) -> Result<(), ConfigError> {
        let d = &self.densify;
        let rd = &self.robust_densify;
        let floats: [(&'static str, f64, f64, f64, &'static str); 11] = [
            (
                "lr.adam_epsilon",
                self.lr.adam_epsilon as f64,
                f64::MIN_POSITIVE,
                1.0,
                "must be in (0, 1]",
            ),
            (
                "densify.grad_threshold",
                d.grad_threshold as f64,
                f64::MIN_POSITIVE,
                f64::MAX,
                "must be finite and > 0",
            ),
            (
                "densify.min_opacity",
                d.min_opacity as f64,
                0.0,
                0.999,
                "must be in [0, 1)",
            ),
            (
                "densify.percent_dense",
                d.percent_dense as f64,
                f64::MIN_POSITIVE,
                f64::MAX,
                "must be finite and > 0",
            ),
            (
                "robust_densify.fine_grad_threshold",
                rd.fine_grad_threshold as f64,
                f64::MIN_POSITIVE,
                f64::MAX,
                "must be finite and > 0",
            ),
            (
                "robust_densify.fine_min_opacity",
                rd.fine_min_opacity as f64,
                0.0,
                0.999,
                "must be in [0, 1)",
            ),
            (
                "harmonize.relative_score",
                self.harmonize.relative_score as f64,
                0.0,
                1.0,
                "must be in [0, 1]",
            ),
            (
                "harmonize.min_distractor_fisher",
                self.harmonize.min_distractor_fisher as f64,
                0.0,
                f64::MAX,
                "must be finite and ≥ 0",
            ),
            (
                "harmonize.tune_lr",
                self.harmonize.tune_lr,
                0.0,
                1.0,
                "must be in [0, 1]",
            ),
            (
                "harmonize.tune_masked_weight",
                self.harmonize.tune_masked_weight as f64,
                0.0,
                f64::MAX,
                "must be finite and ≥ 0",
            ),
            (
                "stages.mlp_resume_tolerance",
                self.stages.mlp_resume_tolerance as f64,
                0.0,
                f64::MAX,
                "must be finite and ≥ 0",
            ),
        ];
        for (key, value, low, high, reason) in floats {
            if !(value.is_finite() && value >= low && value <= high) {
                return Err(Self::range_error(source, key, value.to_string(), reason));
            }
        }
        Ok(())
    }

    /// The sections with rules of their own (mask, sizing, kernels), the stage boundaries and
    /// the run length.
    fn check_sections(&self, source: &str) -> Result<(), ConfigError> {
        let invalid = |message: String| ConfigError::Invalid {
            path: source.to_string(),
            message,
        };
        self.mask.validate().map_err(invalid)?;
        self.sizing.validate().map_err(invalid)?;
        self.kernels.validate().map_err(invalid)?;
        let st = &self.stages;
        if st.harmonize_end < st.harmonize_at {
            return Err(invalid(format!(
                "stages.harmonize_end {} is before stages.harmonize_at {}",
                st.harmonize_end, st.harmonize_at
            )));
        }
        if !(st.prior_decay > 0.0 && st.prior_decay.is_finite()) {
            return Err(invalid(format!(
                "stages.prior_decay {} must be positive",
                st.prior_decay
            )));
        }
        let rd = &self.robust_densify;
        if rd.fine_window[1] < rd.fine_window[0] {
            return Err(invalid(format!(
                "robust_densify.fine_window {:?} must be [from, to] with from ≤ to",
                rd.fine_window
            )));
        }
        super::run_length::check(self).map_err(invalid)?;
        Ok(())
    }

    /// Most steps this run may take: `schedule.iterations`, or `sizing.iteration_cap` when
    /// automatic.
    pub fn iteration_cap(&self) -> usize {
        self.schedule.iterations.or_cap(self.sizing.iteration_cap)
    }

    /// Most Gaussians this run may hold: `model.max_gaussians`, or `sizing.gaussian_cap` when
    /// automatic.
    pub fn gaussian_cap(&self) -> usize {
        self.model.max_gaussians.or_cap(self.sizing.gaussian_cap)
    }

    /// Image resolution the data section asks for.
    pub fn resolution(&self) -> crate::scene::images::Resolution {
        use crate::scene::images::Resolution;
        if self.data.max_side > 0 {
            Resolution::MaxSide(self.data.max_side)
        } else if self.data.downscale > 1.0 {
            Resolution::Downscale(self.data.downscale)
        } else {
            Resolution::Full
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn non_finite_or_out_of_range_floats_are_config_errors_naming_the_key() {
        let base = TrainConfig::default();
        for (assignment, key) in [
            ("lr.adam_epsilon=0.0", "lr.adam_epsilon"),
            ("densify.grad_threshold=nan", "densify.grad_threshold"),
            ("densify.min_opacity=nan", "densify.min_opacity"),
            ("densify.min_opacity=1.5", "densify.min_opacity"),
            ("densify.percent_dense=inf", "densify.percent_dense"),
            (
                "robust_densify.fine_grad_threshold=nan",
                "robust_densify.fine_grad_threshold",
            ),
            (
                "robust_densify.fine_min_opacity=-0.1",
                "robust_densify.fine_min_opacity",
            ),
            ("model.random_init_scale=0", "model.random_init_scale"),
            ("model.random_init_scale=1.5", "model.random_init_scale"),
            ("model.random_init_scale=nan", "model.random_init_scale"),
            ("harmonize.relative_score=nan", "harmonize.relative_score"),
            ("harmonize.fill_max_spread=nan", "harmonize.fill_max_spread"),
            ("harmonize.floater_share=0", "harmonize.floater_share"),
            ("harmonize.min_fill_share=1.5", "harmonize.min_fill_share"),
            (
                "harmonize.min_distractor_fisher=nan",
                "harmonize.min_distractor_fisher",
            ),
            ("mask.feature_weight=nan", "mask.feature_weight"),
            ("mask.residual_weight=-1", "mask.residual_weight"),
            ("mask.prior_weight=inf", "mask.prior_weight"),
        ] {
            let err = base
                .with_override(assignment)
                .err()
                .unwrap_or_else(|| panic!("{assignment} was accepted"))
                .to_string();
            assert!(err.contains(key), "{assignment}: {err}");
        }
        assert!(base.with_override("densify.min_opacity=0.01").is_ok());
        assert!(base.with_override("model.random_init_scale=0.5").is_ok());
    }

    #[test]
    fn unknown_keys_are_rejected_with_their_name() {
        let err = TrainConfig::from_toml("[densify]\nintervall = 3\n", "x.toml").unwrap_err();
        let text = err.to_string();
        assert!(
            text.contains("intervall") && text.contains("x.toml"),
            "{text}"
        );
    }

    #[test]
    fn gaussian_budgets_above_one_renders_scan_are_refused_naming_the_key() {
        for key in [
            "model.max_gaussians",
            "sizing.gaussian_cap",
            "model.random_init_count",
            "model.point_bootstrap_max_gaussians",
        ] {
            let mut config = TrainConfig::default();
            let over = crate::render::splat::MAX_GAUSSIANS + 1;
            match key {
                "model.max_gaussians" => config.model.max_gaussians = Count::Fixed(over),
                "sizing.gaussian_cap" => config.sizing.gaussian_cap = over,
                "model.random_init_count" => config.model.random_init_count = over,
                _ => config.model.point_bootstrap_max_gaussians = over,
            }
            let err = config.validate("big.toml").unwrap_err().to_string();
            assert!(err.contains(key) && err.contains("67 107 840"), "{err}");
        }
    }

    #[test]
    fn ranges_are_checked() {
        let err = TrainConfig::from_toml("[densify]\ninterval = 0\n", "y.toml").unwrap_err();
        assert!(err.to_string().contains("densify.interval"), "{err}");
    }

    #[test]
    fn the_cpu_preset_is_the_default_configuration_plus_the_point_bootstrap() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/cpu.toml");
        let text = std::fs::read_to_string(path).unwrap();
        let mut preset = TrainConfig::from_toml(&text, path).unwrap();
        assert_eq!(preset.model.point_bootstrap_iterations, 900);
        preset.model.point_bootstrap_iterations = 0;
        assert_eq!(preset.model.point_bootstrap_max_gaussians, 30_000);
        preset.model.point_bootstrap_max_gaussians = 0;
        assert_eq!(preset, TrainConfig::default());
    }

    #[test]
    fn defaults_round_trip_through_toml() {
        let config = TrainConfig::default();
        let back = TrainConfig::from_toml(&config.to_toml(), "default").unwrap();
        assert_eq!(back, config);
    }

    #[test]
    fn overrides_set_values_and_reject_unknown_keys() {
        let config = TrainConfig::default()
            .with_override("harmonize.composite=true")
            .unwrap()
            .with_override("harmonize.checkpoint=runs/h/harmonizer.safetensors")
            .unwrap()
            .with_override("schedule.iterations = 500")
            .unwrap();
        assert!(config.harmonize.composite);
        assert_eq!(config.harmonize.checkpoint, "runs/h/harmonizer.safetensors");
        assert_eq!(config.schedule.iterations, Count::Fixed(500));
        let auto = TrainConfig::default()
            .with_override("schedule.iterations=auto")
            .unwrap()
            .with_override("model.max_gaussians=\"auto\"")
            .unwrap();
        assert_eq!(auto.iteration_cap(), auto.sizing.iteration_cap);
        assert_eq!(auto.gaussian_cap(), auto.sizing.gaussian_cap);
        let back = TrainConfig::from_toml(&auto.to_toml(), "auto").unwrap();
        assert_eq!(back, auto);
        for bad in [
            "harmonize.compsite=true",
            "schedule.iterations=0",
            "schedule.iterations=automatic",
            "sizing.prune_min_psnr=nan",
            "noequals",
            "nodot=1",
        ] {
            let err = TrainConfig::default()
                .with_override(bad)
                .unwrap_err()
                .to_string();
            assert!(err.contains(bad), "{bad}: {err}");
        }
    }
}
