//! Checkpoints: every tensor of a [`Trainer`] (parameters, Adam moments and step counts,
//! densification statistics, exposure) plus run metadata in one safetensors file, written
//! atomically so an interrupted write never replaces a good checkpoint.

use super::params::{GaussianParams, ParamTensor};
use super::trainer::Trainer;
use anyhow::{Context, Result, bail, ensure};
use burn::optim::{AdamState, AdaptiveMomentumState};
use burn::tensor::{Device, Tensor};
use safetensors::{Dtype, SafeTensors, tensor::TensorView};
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

/// Host tensors by name: `(shape, values)`.
type HostMap = BTreeMap<String, (Vec<usize>, Vec<f32>)>;

/// Shape and values of `t` for the file; a failed read-back is an error (an empty tensor
/// written in its place would load as a corrupt run).
fn host<const D: usize>(t: &Tensor<D>) -> Result<(Vec<usize>, Vec<f32>)> {
    Ok((
        t.dims().to_vec(),
        crate::host::to_host(t.clone(), "a checkpoint tensor")?,
    ))
}

fn put<const D: usize>(
    map: &mut HostMap,
    meta: &mut HashMap<String, String>,
    name: &str,
    p: &ParamTensor<D>,
) -> Result<()> {
    map.insert(format!("{name}.value"), host(&p.value)?);
    if let Some(state) = &p.state {
        let m = &state.momentum;
        map.insert(format!("{name}.moment_1"), host(&m.moment_1)?);
        map.insert(format!("{name}.moment_2"), host(&m.moment_2)?);
        meta.insert(format!("{name}.time"), m.time.to_string());
    }
    Ok(())
}

/// The rank-`D` tensor `key` of `map` on `device` (errors name `path` and the key).
fn tensor_at<const D: usize>(
    map: &HostMap,
    key: &str,
    device: &Device,
    path: &Path,
) -> Result<Tensor<D>> {
    let (shape, values) = map
        .get(key)
        .with_context(|| format!("{}: tensor `{key}` is missing", path.display()))?;
    ensure!(
        shape.len() == D,
        "{}: tensor `{key}` has rank {}, expected {D}",
        path.display(),
        shape.len()
    );
    ensure!(
        values.len() == shape.iter().product::<usize>(),
        "{}: tensor `{key}` holds {} values for shape {shape:?}",
        path.display(),
        values.len()
    );
    let dims: [usize; D] = std::array::from_fn(|i| shape[i]);
    Ok(crate::gaussians::float_tensor(values.clone(), dims, device))
}

/// Checks that a loaded tensor `key` has the shape of the one it replaces, `expected` (the
/// trainer built from this run's config), apart from the leading row count when `rows` gives
/// it instead: a checkpoint of another model size fails here, naming the tensor, not later
/// inside a kernel or a matmul.
fn ensure_shape(
    key: &str,
    loaded: &[usize],
    expected: &[usize],
    rows: Option<usize>,
    path: &Path,
) -> Result<()> {
    let mut want = expected.to_vec();
    if let (Some(n), Some(first)) = (rows, want.first_mut()) {
        *first = n;
    }
    ensure!(
        loaded == want.as_slice(),
        "{}: tensor `{key}` has shape {loaded:?}, this run expects {want:?}",
        path.display()
    );
    Ok(())
}

fn get<const D: usize>(
    map: &HostMap,
    meta: &HashMap<String, String>,
    name: &str,
    device: &Device,
    path: &Path,
) -> Result<ParamTensor<D>> {
    let tensor = |key: &str| tensor_at::<D>(map, key, device, path);
    let value = tensor(&format!("{name}.value"))?;
    let state = match meta.get(&format!("{name}.time")) {
        Some(time) => {
            let time: usize = time
                .parse()
                .with_context(|| format!("{}: `{name}.time` is not a count", path.display()))?;
            let m1 = tensor(&format!("{name}.moment_1"))?;
            let m2 = tensor(&format!("{name}.moment_2"))?;
            ensure!(
                m1.dims() == value.dims() && m2.dims() == value.dims(),
                "{}: moments of `{name}` do not match its shape",
                path.display()
            );
            Some(AdamState::new(AdaptiveMomentumState::new(time, m1, m2)))
        }
        None => None,
    };
    Ok(ParamTensor { value, state })
}

/// Writes `trainer` and `extra` metadata (e.g. the loss history as JSON) to `path`.
pub fn save(path: &Path, trainer: &Trainer, extra: &BTreeMap<String, String>) -> Result<()> {
    let mut map = HostMap::new();
    let mut meta: HashMap<String, String> =
        extra.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    let p = &trainer.params;
    put(&mut map, &mut meta, "means", &p.means)?;
    put(&mut map, &mut meta, "log_scales", &p.log_scales)?;
    put(&mut map, &mut meta, "quats", &p.quats)?;
    put(&mut map, &mut meta, "sh_dc", &p.sh_dc)?;
    if let Some(rest) = &p.sh_rest {
        put(&mut map, &mut meta, "sh_rest", rest)?;
    }
    put(&mut map, &mut meta, "opacity_logits", &p.opacity_logits)?;
    map.insert("stats.grad_sum".into(), host(&trainer.stats.grad_sum)?);
    map.insert(
        "stats.visible_count".into(),
        host(&trainer.stats.visible_count)?,
    );
    map.insert("stats.max_radius".into(), host(&trainer.stats.max_radius)?);
    for (i, view) in trainer.exposure.views.iter().enumerate() {
        put(&mut map, &mut meta, &format!("exposure.{i}"), view)?;
    }
    if let Some(mask) = &trainer.mask {
        let mlp = &mask.mlp;
        put(
            &mut map,
            &mut meta,
            "mask.hidden_weight",
            &mlp.hidden_weight,
        )?;
        put(&mut map, &mut meta, "mask.hidden_bias", &mlp.hidden_bias)?;
        put(
            &mut map,
            &mut meta,
            "mask.output_weight",
            &mlp.output_weight,
        )?;
        put(&mut map, &mut meta, "mask.output_bias", &mlp.output_bias)?;
        // f64 bins as JSON metadata: exact, so a resumed run repeats the uninterrupted one.
        meta.insert(
            "mask.histogram".into(),
            serde_json::to_string(&mask.histogram.bins).expect("numbers serialise"),
        );
        meta.insert(
            "mask.reset_recovery".into(),
            serde_json::to_string(&mask.recovery).expect("the gate's state serialises"),
        );
    }
    if let Some(all) = &trainer.harmonized {
        // Supports per view (null = not harmonised); Ĥ and S^{10k} as tensors.
        let supports: Vec<Option<&Vec<usize>>> = all
            .iter()
            .map(|h| h.as_ref().map(|h| &h.supports))
            .collect();
        meta.insert(
            "harmonized".into(),
            serde_json::to_string(&supports).expect("indices serialise"),
        );
        for (i, h) in all.iter().enumerate() {
            if let Some(h) = h {
                map.insert(format!("harmonized.{i}.image"), host(&h.image)?);
                map.insert(format!("harmonized.{i}.mask"), host(&h.frozen_mask)?);
                if let Some(fill) = &h.fill {
                    map.insert(format!("harmonized.{i}.fill"), host(fill)?);
                }
            }
        }
    }
    meta.insert("iteration".into(), trainer.iteration.to_string());
    meta.insert(
        "sizing".into(),
        serde_json::to_string(&trainer.sizing).expect("sizing state serialises"),
    );
    meta.insert("config".into(), trainer.config.to_toml());
    meta.insert("num_views".into(), trainer.views.len().to_string());
    let bytes: Vec<(String, Vec<u8>, Vec<usize>)> = map
        .into_iter()
        .map(|(k, (shape, values))| {
            (
                k,
                values.iter().flat_map(|v| v.to_le_bytes()).collect(),
                shape,
            )
        })
        .collect();
    let views: Vec<(String, TensorView)> = bytes
        .iter()
        .map(|(k, b, s)| Ok((k.clone(), TensorView::new(Dtype::F32, s.clone(), b)?)))
        .collect::<Result<_, safetensors::SafeTensorError>>()?;
    let data = safetensors::serialize(views, Some(meta))?;
    crate::image_io::write_atomic(path, &data)
}

/// Metadata of a checkpoint file (iteration, config, and what the writer added).
pub fn read_metadata(path: &Path) -> Result<HashMap<String, String>> {
    let bytes =
        std::fs::read(path).with_context(|| format!("reading checkpoint {}", path.display()))?;
    let (_, meta) = SafeTensors::read_metadata(&bytes)
        .map_err(|e| anyhow::anyhow!("{}: not a checkpoint: {e}", path.display()))?;
    Ok(meta.metadata().clone().unwrap_or_default())
}

/// Restores `trainer` (built with the same views and config) from `path`.
pub fn load(path: &Path, trainer: &mut Trainer) -> Result<()> {
    let bytes =
        std::fs::read(path).with_context(|| format!("reading checkpoint {}", path.display()))?;
    let file = SafeTensors::deserialize(&bytes)
        .map_err(|e| anyhow::anyhow!("{}: not a checkpoint: {e}", path.display()))?;
    let (_, header) = SafeTensors::read_metadata(&bytes)
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let meta = header.metadata().clone().unwrap_or_default();
    let mut map = HostMap::new();
    for (name, view) in file.tensors() {
        if view.dtype() != Dtype::F32 {
            bail!("{}: tensor `{name}` is not F32", path.display());
        }
        let values = view
            .data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        map.insert(name, (view.shape().to_vec(), values));
    }
    let views: usize = meta
        .get("num_views")
        .and_then(|v| v.parse().ok())
        .context("checkpoint has no `num_views`")?;
    ensure!(
        views == trainer.views.len(),
        "{}: checkpoint was written for {views} training views, this run has {}",
        path.display(),
        trainer.views.len()
    );
    let device = trainer.device().clone();
    let params = GaussianParams {
        means: get(&map, &meta, "means", &device, path)?,
        log_scales: get(&map, &meta, "log_scales", &device, path)?,
        quats: get(&map, &meta, "quats", &device, path)?,
        sh_dc: get(&map, &meta, "sh_dc", &device, path)?,
        sh_rest: if map.contains_key("sh_rest.value") {
            Some(get(&map, &meta, "sh_rest", &device, path)?)
        } else {
            None
        },
        opacity_logits: get(&map, &meta, "opacity_logits", &device, path)?,
    };
    ensure!(
        params.sh_degree() == trainer.config.model.sh_degree,
        "{}: checkpoint has SH degree {}, the config asks for {}",
        path.display(),
        params.sh_degree(),
        trainer.config.model.sh_degree
    );
    // Every Gaussian tensor has the same row count and the widths this config gives.
    let rows = params.means.value.dims()[0];
    let old = &trainer.params;
    let mut shapes: Vec<(&str, Vec<usize>, Vec<usize>)> = vec![
        (
            "means",
            params.means.value.dims().to_vec(),
            old.means.value.dims().to_vec(),
        ),
        (
            "log_scales",
            params.log_scales.value.dims().to_vec(),
            old.log_scales.value.dims().to_vec(),
        ),
        (
            "quats",
            params.quats.value.dims().to_vec(),
            old.quats.value.dims().to_vec(),
        ),
        (
            "sh_dc",
            params.sh_dc.value.dims().to_vec(),
            old.sh_dc.value.dims().to_vec(),
        ),
        (
            "opacity_logits",
            params.opacity_logits.value.dims().to_vec(),
            old.opacity_logits.value.dims().to_vec(),
        ),
    ];
    if let (Some(new), Some(old)) = (&params.sh_rest, &old.sh_rest) {
        shapes.push((
            "sh_rest",
            new.value.dims().to_vec(),
            old.value.dims().to_vec(),
        ));
    }
    for (key, loaded, expected) in &shapes {
        ensure_shape(key, loaded, expected, Some(rows), path)?;
    }
    let stat = |key: &str| -> Result<Tensor<1>> {
        let t = tensor_at::<1>(&map, key, &device, path)?;
        ensure_shape(key, &t.dims(), &[rows], None, path)?;
        Ok(t)
    };
    trainer.stats.grad_sum = stat("stats.grad_sum")?;
    trainer.stats.visible_count = stat("stats.visible_count")?;
    trainer.stats.max_radius = stat("stats.max_radius")?;
    for i in 0..trainer.exposure.views.len() {
        let key = format!("exposure.{i}");
        let loaded = get(&map, &meta, &key, &device, path)?;
        let expected = trainer.exposure.views[i].value.dims();
        ensure_shape(&key, &loaded.value.dims(), &expected, None, path)?;
        trainer.exposure.views[i] = loaded;
    }
    if let Some(mask) = &mut trainer.mask {
        // The MLP lives on the mask's feature device (the CPU tensor backend beside lavapipe).
        let fd = mask.feature_device.clone();
        let mlp = &mut mask.mlp;
        macro_rules! load_same_shape {
            ($field:ident, $key:literal) => {{
                let loaded = get(&map, &meta, $key, &fd, path)?;
                ensure_shape(
                    $key,
                    &loaded.value.dims(),
                    &mlp.$field.value.dims(),
                    None,
                    path,
                )?;
                mlp.$field = loaded;
            }};
        }
        load_same_shape!(hidden_weight, "mask.hidden_weight");
        load_same_shape!(hidden_bias, "mask.hidden_bias");
        load_same_shape!(output_weight, "mask.output_weight");
        load_same_shape!(output_bias, "mask.output_bias");
        let bins: Vec<f64> = meta
            .get("mask.histogram")
            .and_then(|h| serde_json::from_str(h).ok())
            .with_context(|| {
                format!("{}: `mask.histogram` is missing or invalid", path.display())
            })?;
        ensure!(
            bins.len() == mask.histogram.bins.len(),
            "{}: `mask.histogram` has {} bins, the config asks for {}",
            path.display(),
            bins.len(),
            mask.histogram.bins.len()
        );
        mask.histogram.bins = bins;
        // Absent in checkpoints from before the gate: not recovering from a reset.
        if let Some(text) = meta.get("mask.reset_recovery") {
            mask.recovery = serde_json::from_str(text).with_context(|| {
                format!("{}: `mask.reset_recovery` is not valid", path.display())
            })?;
        }
    }
    if let Some(text) = meta.get("harmonized") {
        let supports: Vec<Option<Vec<usize>>> = serde_json::from_str(text)
            .with_context(|| format!("{}: `harmonized` is not valid JSON", path.display()))?;
        ensure!(
            supports.len() == trainer.views.len(),
            "{}: `harmonized` lists {} views, this run has {}",
            path.display(),
            supports.len(),
            trainer.views.len()
        );
        let mut views = Vec::with_capacity(supports.len());
        for (i, s) in supports.into_iter().enumerate() {
            views.push(match s {
                None => None,
                Some(supports) => {
                    let image =
                        tensor_at::<3>(&map, &format!("harmonized.{i}.image"), &device, path)?;
                    let frozen_mask =
                        tensor_at::<2>(&map, &format!("harmonized.{i}.mask"), &device, path)?;
                    let fill_key = format!("harmonized.{i}.fill");
                    let fill = map
                        .contains_key(&fill_key)
                        .then(|| tensor_at::<2>(&map, &fill_key, &device, path))
                        .transpose()?;
                    Some(super::harmonize::HarmonizedView {
                        image,
                        frozen_mask,
                        supports,
                        fill,
                        panel: None,
                    })
                }
            });
        }
        trainer.set_harmonized(views);
    }
    trainer.params = params;
    // Checkpoints from before automatic sizing hold no decisions: a fixed run has none.
    if let Some(text) = meta.get("sizing") {
        trainer.sizing = serde_json::from_str(text)
            .with_context(|| format!("{}: `sizing` is not valid JSON", path.display()))?;
    }
    trainer.iteration = meta
        .get("iteration")
        .and_then(|v| v.parse().ok())
        .context("checkpoint has no `iteration`")?;
    Ok(())
}
