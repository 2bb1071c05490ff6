//! The harmonizer that ships with the tool, so `--method prisplat` needs nothing trained first.
//!
//! It is the tiny geometry-conditioned harmonizer (`configs/harmonizer-tiny.toml`: d 64, two
//! blocks at 128², mixing head), trained by the project's own command; `shipped/SOURCE.md`
//! names the command and commit, `shipped/eval.json` holds its evaluation against the
//! baselines it must beat. The weights are compiled into the library (about 1.5 MB), so the
//! default works from any folder; `harmonize.checkpoint = "shipped"` (the default) selects it,
//! a path selects a `train_harmonizer` output instead.

use super::checkpoint;
use super::config::HarmonizerConfig;
use super::model::Harmonizer;
use anyhow::Result;
use burn::tensor::Device;

/// `harmonize.checkpoint` value naming the shipped model.
pub const SHIPPED: &str = "shipped";

/// The shipped checkpoint's bytes (safetensors with the configuration in its metadata).
pub const WEIGHTS: &[u8] = include_bytes!("shipped/harmonizer.safetensors");

/// The shipped model's `eval.json` (`train_harmonizer`'s evaluation on held-out scenes).
pub const EVAL_JSON: &str = include_str!("shipped/eval.json");

/// Loads the shipped model onto `device`.
pub fn load(device: &Device) -> Result<(Harmonizer, HarmonizerConfig)> {
    checkpoint::load_bytes(WEIGHTS.to_vec(), "the shipped harmonizer", device)
}
