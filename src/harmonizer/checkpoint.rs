//! Harmonizer checkpoints: the weights in safetensors (burn-store) with the configuration as
//! JSON in the file's metadata, written atomically.

use super::config::HarmonizerConfig;
use super::model::Harmonizer;
use anyhow::{Context, Result, bail};
use burn::module::{Module, ModuleMapper, Param};
use burn::store::{ModuleSnapshot, SafetensorsStore};
use burn::tensor::{Device, FloatDType, Tensor};
use std::collections::BTreeMap;
use std::path::Path;

/// Metadata key holding the configuration.
const CONFIG_KEY: &str = "harmonizer_config";

/// Writes `model` (built from `config`) and `extra` metadata to `path` atomically.
pub fn save_with(
    model: &Harmonizer,
    config: &HarmonizerConfig,
    extra: &BTreeMap<String, String>,
    path: &Path,
) -> Result<()> {
    let mut store =
        SafetensorsStore::from_bytes(None).metadata(CONFIG_KEY, serde_json::to_string(config)?);
    for (k, v) in extra {
        store = store.metadata(k.clone(), v.clone());
    }
    model
        .save_into(&mut store)
        .map_err(|e| anyhow::anyhow!("serialising the harmonizer: {e:?}"))?;
    let bytes = store
        .get_bytes()
        .map_err(|e| anyhow::anyhow!("serialising the harmonizer: {e:?}"))?;
    crate::image_io::write_atomic(path, &bytes)
}

/// [`save_with`] without extra metadata.
pub fn save(model: &Harmonizer, config: &HarmonizerConfig, path: &Path) -> Result<()> {
    save_with(model, config, &BTreeMap::new(), path)
}

/// All metadata of a checkpoint.
pub fn metadata(path: &Path) -> Result<std::collections::HashMap<String, String>> {
    let bytes = std::fs::read(path)
        .with_context(|| format!("reading harmonizer checkpoint {}", path.display()))?;
    metadata_of(&bytes, &path.display().to_string())
}

/// [`metadata`] of a checkpoint's bytes; `name` names it in errors.
pub fn metadata_of(bytes: &[u8], name: &str) -> Result<std::collections::HashMap<String, String>> {
    let (_, header) = safetensors::SafeTensors::read_metadata(bytes)
        .map_err(|e| anyhow::anyhow!("{name}: not a safetensors file: {e}"))?;
    Ok(header.metadata().clone().unwrap_or_default())
}

/// Loads a checkpoint: builds the model from the stored configuration and applies the weights,
/// cast to `device`'s default float dtype.
pub fn load(path: &Path, device: &Device) -> Result<(Harmonizer, HarmonizerConfig)> {
    let bytes = std::fs::read(path)
        .with_context(|| format!("reading harmonizer checkpoint {}", path.display()))?;
    load_bytes(bytes, &path.display().to_string(), device)
}

/// [`load`] of a checkpoint's bytes (the shipped model is compiled in); `name` names it in
/// errors.
pub fn load_bytes(
    bytes: Vec<u8>,
    name: &str,
    device: &Device,
) -> Result<(Harmonizer, HarmonizerConfig)> {
    let meta = metadata_of(&bytes, name)?;
    let config: HarmonizerConfig =
        serde_json::from_str(meta.get(CONFIG_KEY).with_context(|| {
            format!("{name}: no `{CONFIG_KEY}` metadata (not a harmonizer checkpoint)")
        })?)
        .with_context(|| format!("{name}: `{CONFIG_KEY}` is not a valid configuration"))?;
    let mut model = Harmonizer::new(&config, device)?;
    let mut store = SafetensorsStore::from_bytes(Some(bytes));
    let result = model
        .load_from(&mut store)
        .map_err(|e| anyhow::anyhow!("{name}: {e:?}"))?;
    if !result.is_success() || !result.missing.is_empty() {
        bail!("{name}: weights do not fit the configuration: {result:?}");
    }
    // The store keeps the file's dtype; the device computes in its own default.
    let model = model.map(&mut CastFloats(device.settings().float_dtype));
    Ok((model, config))
}

/// Casts every float parameter to one dtype (the loading device's default), so a checkpoint
/// written at another precision (the tests' f64 oracle writes f64) runs on any device instead
/// of failing at the first op that mixes it with the device's inputs.
struct CastFloats(FloatDType);

impl ModuleMapper for CastFloats {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let dtype = self.0;
        param.map(|value| {
            if value.dtype() == dtype.into() {
                value
            } else {
                replaced_value(value, |v| v.cast(dtype))
            }
        })
    }
}

/// `f(value)` as a fresh leaf that requires a gradient exactly when `value` did: how the
/// module mappers that rewrite parameter values (this dtype cast, the trainer's weight decay)
/// keep a trainable parameter trainable without recording `f` in its graph.
pub(crate) fn replaced_value<const D: usize>(
    value: Tensor<D>,
    f: impl FnOnce(Tensor<D>) -> Tensor<D>,
) -> Tensor<D> {
    let tracked = value.is_require_grad();
    let replaced = f(value).detach();
    if tracked {
        replaced.require_grad()
    } else {
        replaced
    }
}
