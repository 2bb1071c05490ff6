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

/// The tensors and metadata of a checkpoint on their way to the file: the trainer writes its
/// own, each strategy its state ([`super::strategy::MethodStrategy::save`]).
#[derive(Default)]
pub struct CheckpointWriter {
    /// Tensors read back to the host.
    map: HostMap,
    /// String metadata (JSON for structured values).
    meta: HashMap<String, String>,
}

impl CheckpointWriter {
    /// Writes `t` as tensor `key`.
    pub fn tensor<const D: usize>(&mut self, key: &str, t: &Tensor<D>) -> Result<()> {
        self.map.insert(key.to_string(), host(t)?);
        Ok(())
    }

    /// Writes the optimised tensor `name`: `NAME.value`, and with Adam state
    /// `NAME.moment_1`, `NAME.moment_2` and the step count as metadata `NAME.time`.
    pub fn param<const D: usize>(&mut self, name: &str, p: &ParamTensor<D>) -> Result<()> {
        self.tensor(&format!("{name}.value"), &p.value)?;
        if let Some(state) = &p.state {
            let m = &state.momentum;
            self.tensor(&format!("{name}.moment_1"), &m.moment_1)?;
            self.tensor(&format!("{name}.moment_2"), &m.moment_2)?;
            self.meta(&format!("{name}.time"), m.time.to_string());
        }
        Ok(())
    }

    /// Writes host values as the 1-D tensor `key` (state kept on the host, e.g. packed masks).
    pub fn values(&mut self, key: &str, values: Vec<f32>) {
        self.map
            .insert(key.to_string(), (vec![values.len()], values));
    }

    /// Writes metadata `key`.
    pub fn meta(&mut self, key: &str, value: String) {
        self.meta.insert(key.to_string(), value);
    }

    /// Writes the file at `path` atomically.
    fn write(self, path: &Path) -> Result<()> {
        let bytes: Vec<(String, Vec<u8>, Vec<usize>)> = self
            .map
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
        let data = safetensors::serialize(views, Some(self.meta))?;
        crate::image_io::write_atomic(path, &data)
    }
}

/// A checkpoint file's tensors and metadata, read for loading; every error names the file and
/// the tensor or key.
pub struct CheckpointReader<'a> {
    /// Tensors on the host.
    map: HostMap,
    /// String metadata.
    meta: HashMap<String, String>,
    /// The file, for errors.
    path: &'a Path,
}

impl<'a> CheckpointReader<'a> {
    /// Reads the file at `path`.
    pub fn open(path: &'a Path) -> Result<Self> {
        let bytes = std::fs::read(path)
            .with_context(|| format!("reading checkpoint {}", path.display()))?;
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
        Ok(Self { map, meta, path })
    }

    /// The file read.
    pub fn path(&self) -> &Path {
        self.path
    }

    /// Metadata `key`, if present.
    pub fn meta(&self, key: &str) -> Option<&String> {
        self.meta.get(key)
    }

    /// Metadata `key` parsed as JSON; `None` when absent (errors: present but invalid).
    pub fn meta_json<T: serde::de::DeserializeOwned>(&self, key: &str) -> Result<Option<T>> {
        self.meta
            .get(key)
            .map(|text| {
                serde_json::from_str(text)
                    .with_context(|| format!("{}: `{key}` is not valid", self.path.display()))
            })
            .transpose()
    }

    /// Whether tensor `key` is present.
    pub fn has(&self, key: &str) -> bool {
        self.map.contains_key(key)
    }

    /// The values of tensor `key` ([`CheckpointWriter::values`]) on the host, any rank.
    pub fn values(&self, key: &str) -> Result<&[f32]> {
        let (_, values) = self
            .map
            .get(key)
            .with_context(|| format!("{}: tensor `{key}` is missing", self.path.display()))?;
        Ok(values)
    }

    /// The rank-`D` tensor `key` on `device`.
    pub fn tensor<const D: usize>(&self, key: &str, device: &Device) -> Result<Tensor<D>> {
        let path = self.path;
        let (shape, values) = self
            .map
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

    /// The optimised tensor `name` ([`CheckpointWriter::param`]) on `device`.
    pub fn param<const D: usize>(&self, name: &str, device: &Device) -> Result<ParamTensor<D>> {
        let path = self.path;
        let value = self.tensor::<D>(&format!("{name}.value"), device)?;
        let state = match self.meta.get(&format!("{name}.time")) {
            Some(time) => {
                let time: usize = time
                    .parse()
                    .with_context(|| format!("{}: `{name}.time` is not a count", path.display()))?;
                let m1 = self.tensor::<D>(&format!("{name}.moment_1"), device)?;
                let m2 = self.tensor::<D>(&format!("{name}.moment_2"), device)?;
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

    /// [`Self::param`] that must have the shape of `like` (the tensor it replaces).
    pub fn param_like<const D: usize>(
        &self,
        name: &str,
        like: &ParamTensor<D>,
        device: &Device,
    ) -> Result<ParamTensor<D>> {
        let loaded = self.param::<D>(name, device)?;
        self.ensure_shape(name, &loaded.value.dims(), &like.value.dims(), None)?;
        Ok(loaded)
    }

    /// Checks that a loaded tensor `key` has the shape of the one it replaces, `expected` (the
    /// trainer built from this run's config), apart from the leading row count when `rows`
    /// gives it instead: a checkpoint of another model size fails here, naming the tensor,
    /// not later inside a kernel or a matmul.
    pub fn ensure_shape(
        &self,
        key: &str,
        loaded: &[usize],
        expected: &[usize],
        rows: Option<usize>,
    ) -> Result<()> {
        let mut want = expected.to_vec();
        if let (Some(n), Some(first)) = (rows, want.first_mut()) {
            *first = n;
        }
        ensure!(
            loaded == want.as_slice(),
            "{}: tensor `{key}` has shape {loaded:?}, this run expects {want:?}",
            self.path.display()
        );
        Ok(())
    }
}

/// Writes `trainer` and `extra` metadata (e.g. the loss history as JSON) to `path`.
pub fn save(path: &Path, trainer: &Trainer, extra: &BTreeMap<String, String>) -> Result<()> {
    let mut w = CheckpointWriter::default();
    for (k, v) in extra {
        w.meta(k, v.clone());
    }
    let p = &trainer.params;
    w.param("means", &p.means)?;
    w.param("log_scales", &p.log_scales)?;
    w.param("quats", &p.quats)?;
    w.param("sh_dc", &p.sh_dc)?;
    if let Some(rest) = &p.sh_rest {
        w.param("sh_rest", rest)?;
    }
    w.param("opacity_logits", &p.opacity_logits)?;
    w.tensor("stats.grad_sum", &trainer.stats.grad_sum)?;
    w.tensor("stats.visible_count", &trainer.stats.visible_count)?;
    w.tensor("stats.max_radius", &trainer.stats.max_radius)?;
    for (i, view) in trainer.exposure.views.iter().enumerate() {
        w.param(&format!("exposure.{i}"), view)?;
    }
    trainer.method().save(&mut w)?;
    w.meta("iteration", trainer.iteration.to_string());
    w.meta(
        "sizing",
        serde_json::to_string(&trainer.sizing).expect("sizing state serialises"),
    );
    w.meta("config", trainer.config.to_toml());
    w.meta("num_views", trainer.views.len().to_string());
    w.write(path)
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
    let r = CheckpointReader::open(path)?;
    let views: usize = r
        .meta("num_views")
        .and_then(|v| v.parse().ok())
        .context("checkpoint has no `num_views`")?;
    ensure!(
        views == trainer.views.len(),
        "{}: checkpoint was written for {views} training views, this run has {}",
        path.display(),
        trainer.views.len()
    );
    let device = trainer.device().clone();
    let params = load_params(&r, &trainer.params, trainer.config.model.sh_degree, &device)?;
    let rows = params.means.value.dims()[0];
    let stat = |key: &str| -> Result<Tensor<1>> {
        let t = r.tensor::<1>(key, &device)?;
        r.ensure_shape(key, &t.dims(), &[rows], None)?;
        Ok(t)
    };
    trainer.stats.grad_sum = stat("stats.grad_sum")?;
    trainer.stats.visible_count = stat("stats.visible_count")?;
    trainer.stats.max_radius = stat("stats.max_radius")?;
    for i in 0..trainer.exposure.views.len() {
        let key = format!("exposure.{i}");
        trainer.exposure.views[i] = r.param_like(&key, &trainer.exposure.views[i], &device)?;
    }
    trainer.method_mut().load(&r)?;
    trainer.params = params;
    // Checkpoints from before automatic sizing hold no decisions: a fixed run has none.
    if let Some(sizing) = r.meta_json("sizing")? {
        trainer.sizing = sizing;
    }
    trainer.iteration = r
        .meta("iteration")
        .and_then(|v| v.parse().ok())
        .context("checkpoint has no `iteration`")?;
    Ok(())
}

/// The Gaussians of checkpoint `r`, checked against `old` (the trainer's, built from this
/// run's config): every tensor has one row count and the widths of `degree`.
fn load_params(
    r: &CheckpointReader,
    old: &GaussianParams,
    degree: u32,
    device: &Device,
) -> Result<GaussianParams> {
    let params = GaussianParams {
        means: r.param("means", device)?,
        log_scales: r.param("log_scales", device)?,
        quats: r.param("quats", device)?,
        sh_dc: r.param("sh_dc", device)?,
        sh_rest: if r.has("sh_rest.value") {
            Some(r.param("sh_rest", device)?)
        } else {
            None
        },
        opacity_logits: r.param("opacity_logits", device)?,
    };
    ensure!(
        params.sh_degree() == degree,
        "{}: checkpoint has SH degree {}, the config asks for {degree}",
        r.path().display(),
        params.sh_degree(),
    );
    let rows = params.means.value.dims()[0];
    let pairs = |new: &GaussianParams| -> Vec<(&'static str, Vec<usize>)> {
        let mut v = vec![
            ("means", new.means.value.dims().to_vec()),
            ("log_scales", new.log_scales.value.dims().to_vec()),
            ("quats", new.quats.value.dims().to_vec()),
            ("sh_dc", new.sh_dc.value.dims().to_vec()),
            ("opacity_logits", new.opacity_logits.value.dims().to_vec()),
        ];
        if let Some(rest) = &new.sh_rest {
            v.push(("sh_rest", rest.value.dims().to_vec()));
        }
        v
    };
    for ((key, loaded), (_, expected)) in pairs(&params).iter().zip(pairs(old)) {
        r.ensure_shape(key, loaded, &expected, Some(rows))?;
    }
    Ok(params)
}
