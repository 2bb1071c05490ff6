//! Helpers shared by the integration-test binaries.
#![allow(dead_code)] // each binary uses a subset

use std::path::{Path, PathBuf};

/// `../shared/data/REL` when present. When absent: under `CI=true` (as `.ci/run` runs) the
/// test fails, since CI has the data and a silent skip would pass a test that never ran;
/// elsewhere the caller skips, with a line written straight to the terminal's stderr (past the
/// harness's output capture) so the skip is seen.
pub fn shared(rel: &str) -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data")
        .join(rel);
    if p.exists() {
        return Some(p);
    }
    missing_data(&p);
    None
}

/// Fails under `CI=true`, else reports the skip visibly (see [`shared`]).
pub fn missing_data(path: &Path) {
    if std::env::var("CI").is_ok_and(|v| v == "true") {
        panic!(
            "{} is absent: under CI=true the shared test data is required",
            path.display()
        );
    }
    use std::io::Write;
    let _ = writeln!(
        std::io::stderr().lock(),
        "SKIPPED ({}): {} is absent",
        std::thread::current().name().unwrap_or("a test"),
        path.display()
    );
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
