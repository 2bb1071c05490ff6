//! Helpers shared by the integration-test binaries.
#![allow(dead_code)] // each binary uses a subset

use std::path::{Path, PathBuf};

/// `../shared/data/REL` when present; otherwise prints why the caller skips and returns `None`.
pub fn shared(rel: &str) -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data")
        .join(rel);
    if p.exists() {
        Some(p)
    } else {
        println!("skipped: {} is absent", p.display());
        None
    }
}

/// An empty per-process temporary folder `prisplat_{binary}_{tag}_{pid}` (removed first).
pub fn temp_dir(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!(
        "prisplat_{}_{tag}_{}",
        env!("CARGO_CRATE_NAME"),
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

/// Fit options for tests: no cache, no progress bars, never interrupted.
pub fn fit_options(
    data: Option<&Path>,
    out: &Path,
    config: prisplat::train::TrainConfig,
) -> prisplat::fit::FitOptions {
    prisplat::fit::FitOptions {
        data: data.map(Path::to_path_buf),
        config,
        config_name: "test".into(),
        out: out.to_path_buf(),
        resume: false,
        split: Default::default(),
        cache_dir: None,
        progress: false,
        stop: std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false)),
        stop_after: None,
    }
}

/// Gaussian counts of a resumed and an uninterrupted run agree within 1 %: float atomics in the
/// rasterizer backward add in a nondeterministic order, so gradients differ in the last bits and
/// a densification threshold can flip for a Gaussian or two.
pub fn assert_similar_gaussian_counts(a: usize, b: usize) {
    let (na, nb) = (a as f64, b as f64);
    assert!((na - nb).abs() <= 0.01 * na, "{na} vs {nb} Gaussians");
}
