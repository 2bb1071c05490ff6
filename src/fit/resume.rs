//! What a resumed run must agree with: the data it was fitted to (names, sizes, cameras and
//! pixels of every view, [`data_identity`]) and the state of its earlier sessions (history,
//! wall time, peak memory, configuration) read from the checkpoint.

use super::data;
use super::report::History;
use crate::train::{TrainConfig, checkpoint};
use anyhow::{Context, Result, bail};
use std::path::Path;

/// Checkpoint metadata key: the highest peak resident memory of the run's sessions so far, bytes
/// (a resumed run reports the peak of all its sessions, not of the last alone).
pub(super) const PEAK_MEMORY_KEY: &str = "peak_memory_bytes";

/// What the sessions before this one left in the checkpoint (all empty for a new run).
#[derive(Default)]
pub(super) struct Earlier {
    /// The loss curve and evaluations so far.
    pub(super) history: History,
    /// Training seconds of the earlier sessions.
    pub(super) elapsed_s: f64,
    /// Their peak resident memory, bytes.
    pub(super) peak_bytes: u64,
    /// The configuration the run was started with (`None`: a new run).
    pub(super) config: Option<TrainConfig>,
    /// The checkpoint's metadata (empty for a new run).
    pub(super) meta: std::collections::HashMap<String, String>,
}

impl Earlier {
    /// Reads the earlier sessions of the run at `checkpoint_path` when `resume`; refuses a
    /// resume without a checkpoint and a new run over one.
    pub(super) fn read(checkpoint_path: &Path, out: &Path, resume: bool) -> Result<Self> {
        if resume && !checkpoint_path.is_file() {
            bail!("--resume: {} does not exist", checkpoint_path.display());
        }
        if !resume && checkpoint_path.is_file() {
            bail!(
                "{} already holds a run ({}); pass --resume to continue it or choose another --out",
                out.display(),
                checkpoint_path.display()
            );
        }
        if !resume {
            return Ok(Self::default());
        }
        let meta = checkpoint::read_metadata(checkpoint_path)?;
        let saved = meta.get("config").context("checkpoint has no config")?;
        let mut earlier = Self {
            config: Some(TrainConfig::from_toml(
                saved,
                &checkpoint_path.display().to_string(),
            )?),
            meta: meta.clone(),
            ..Self::default()
        };
        if let Some(h) = meta.get("history") {
            earlier.history =
                serde_json::from_str(h).context("checkpoint history is not valid JSON")?;
        }
        earlier.elapsed_s = meta
            .get("elapsed_s")
            .and_then(|v| v.parse().ok())
            .unwrap_or(0.0);
        earlier.peak_bytes = meta
            .get(PEAK_MEMORY_KEY)
            .and_then(|v| v.parse().ok())
            .unwrap_or(0);
        Ok(earlier)
    }

    /// Refuses to resume with another configuration than `fit_config` (the effective one,
    /// after the bootstrap's share) or on other data than `prepared`'s.
    pub(super) fn check_resume(
        &self,
        fit_config: &TrainConfig,
        prepared: &data::PreparedData,
        checkpoint_path: &Path,
        out: &Path,
    ) -> Result<()> {
        let Some(saved) = &self.config else {
            return Ok(());
        };
        if saved != fit_config {
            bail!(
                "{}: the run was started with a different configuration; resume with the same --config (its copy is {})",
                checkpoint_path.display(),
                out.join("config.toml").display()
            );
        }
        let identity = data_identity(prepared);
        match self.meta.get(DATA_IDENTITY_KEY) {
            Some(saved) if !identities_agree(saved, &identity) => bail!(
                "{}: the run was fitted to other data than {} ({}): resume it with the data it \
                 was started with, or start a new run in another --out",
                checkpoint_path.display(),
                prepared.source,
                identity_difference(saved, &identity)
            ),
            Some(_) => Ok(()),
            None => bail!(
                "{}: the checkpoint does not record which data it was fitted to (written by an \
                 older version); start a new run",
                checkpoint_path.display()
            ),
        }
    }
}

/// Checkpoint metadata key of [`data_identity`].
pub(super) const DATA_IDENTITY_KEY: &str = "data_identity";

/// What identifies the data a run is fitted to: every training and test view's name and size,
/// and a hash of the training cameras (intrinsics and poses, bit for bit), as JSON. A resume on
/// other data — another scene with the same number of views, other poses — is refused.
pub(super) fn data_identity(prepared: &data::PreparedData) -> String {
    let describe = |views: &[crate::train::TrainView]| -> Vec<String> {
        views
            .iter()
            .map(|v| format!("{} {}x{}", v.name, v.camera.width, v.camera.height))
            .collect()
    };
    let mut cameras = crate::hash::Fnv1a::default();
    let mut pixels = crate::hash::Fnv1a::default();
    for v in prepared.train.iter().chain(&prepared.test) {
        let c = &v.camera;
        cameras.write_f32s(&[c.fx, c.fy, c.cx, c.cy]);
        cameras.write_f32s(&c.rotation.to_cols_array());
        cameras.write_f32s(&c.translation.to_array());
        pixels.write(&v.content_hash.to_le_bytes());
    }
    serde_json::json!({
        "train": describe(&prepared.train),
        "test": describe(&prepared.test),
        "camera_hash": format!("{:016x}", cameras.finish()),
        PIXELS_KEY: format!("{:016x}", pixels.finish()),
    })
    .to_string()
}

/// Key of the images' (and user masks') hash in [`data_identity`]; checkpoints from before it
/// lack it and are compared without it.
const PIXELS_KEY: &str = "pixel_hash";

/// Whether a checkpoint's saved [`data_identity`] and the data's agree (the pixel hash only
/// where the checkpoint recorded one).
fn identities_agree(saved: &str, now: &str) -> bool {
    let parse = |s: &str| serde_json::from_str::<serde_json::Value>(s).ok();
    match (parse(saved), parse(now)) {
        (Some(a), Some(mut b)) => {
            if a.get(PIXELS_KEY).is_none()
                && let Some(object) = b.as_object_mut()
            {
                object.remove(PIXELS_KEY);
            }
            a == b
        }
        _ => saved == now,
    }
}

/// A short description of how two [`data_identity`] values differ.
fn identity_difference(saved: &str, now: &str) -> String {
    let parse = |s: &str| serde_json::from_str::<serde_json::Value>(s).unwrap_or_default();
    let (a, b) = (parse(saved), parse(now));
    for key in ["train", "test"] {
        let (x, y) = (&a[key], &b[key]);
        if x != y {
            let first = x
                .as_array()
                .zip(y.as_array())
                .and_then(|(x, y)| x.iter().zip(y).find(|(p, q)| p != q))
                .map(|(p, q)| format!("; first difference: {p} vs {q}"))
                .unwrap_or_default();
            return format!(
                "{key} views differ ({} then, {} now{first})",
                x.as_array().map_or(0, Vec::len),
                y.as_array().map_or(0, Vec::len)
            );
        }
    }
    if a["camera_hash"] != b["camera_hash"] {
        return "same views, other camera poses or intrinsics".into();
    }
    "same views and cameras, other pixels (images or masks/ changed)".into()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::TrainView;

    fn prepared(names: &[&str], shift: f32) -> data::PreparedData {
        prepared_with(names, shift, 0.5)
    }

    /// [`prepared`] with every pixel of every image at `grey`.
    fn prepared_with(names: &[&str], shift: f32, grey: f32) -> data::PreparedData {
        let device = crate::device::cpu_device();
        let view = |i: usize, name: &str| {
            let camera = crate::synthetic::look_at(
                glam::Vec3::new(i as f32 + shift, 0.0, -3.0),
                glam::Vec3::ZERO,
                4,
                3,
                4.0,
            );
            TrainView::new(name, camera, &[grey; 36], &device)
        };
        data::PreparedData {
            source: "test".into(),
            train: names.iter().enumerate().map(|(i, n)| view(i, n)).collect(),
            test: vec![],
            init: crate::gaussians::GaussianData::with_capacity(0, 0),
            init_kind: String::new(),
            random_init: false,
            extent: 1.0,
            train_masks: vec![],
        }
    }

    #[test]
    fn the_data_identity_tells_other_scenes_and_poses_apart() {
        let a = data_identity(&prepared(&["a", "b"], 0.0));
        assert_eq!(a, data_identity(&prepared(&["a", "b"], 0.0)));
        let other_scene = data_identity(&prepared(&["c", "d"], 0.0));
        assert_ne!(a, other_scene, "same count, other names");
        assert!(identity_difference(&a, &other_scene).contains("train views differ"));
        let moved = data_identity(&prepared(&["a", "b"], 0.01));
        assert_ne!(a, moved, "same names, other poses");
        assert!(identity_difference(&a, &moved).contains("poses"));
        assert!(identities_agree(&a, &a));
        assert!(!identities_agree(&a, &moved));
    }

    #[test]
    fn the_data_identity_tells_other_pixels_apart_and_reads_old_checkpoints() {
        let a = data_identity(&prepared(&["a", "b"], 0.0));
        let repainted = data_identity(&prepared_with(&["a", "b"], 0.0, 0.25));
        assert!(!identities_agree(&a, &repainted), "same names and cameras");
        assert!(identity_difference(&a, &repainted).contains("other pixels"));
        // A user mask changes what is fitted: another identity.
        let mut masked = prepared(&["a", "b"], 0.0);
        let device = crate::device::cpu_device();
        masked.train[0] = masked.train[0]
            .clone()
            .with_user_mask(Some(&[1.0; 12]), &device);
        assert!(!identities_agree(&a, &data_identity(&masked)));
        // A checkpoint from before the pixel hash is compared on names and cameras only.
        let mut old: serde_json::Value = serde_json::from_str(&a).unwrap();
        old.as_object_mut().unwrap().remove(PIXELS_KEY);
        let old = old.to_string();
        assert!(identities_agree(&old, &repainted));
        assert!(!identities_agree(
            &old,
            &data_identity(&prepared(&["a", "b"], 0.01))
        ));
    }
}
