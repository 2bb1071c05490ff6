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

/// `metrics.json` without what measures the machine rather than the fit: wall times, seconds
/// of any stage, peak memory.
pub fn fit_figures(run: &Path) -> serde_json::Value {
    fn strip(v: &mut serde_json::Value) {
        match v {
            serde_json::Value::Object(map) => {
                map.retain(|k, _| {
                    !(k.ends_with("_s") || k.starts_with("seconds") || k == "peak_memory_bytes")
                });
                map.values_mut().for_each(strip);
            }
            serde_json::Value::Array(items) => items.iter_mut().for_each(strip),
            _ => {}
        }
    }
    let text = std::fs::read_to_string(run.join("metrics.json")).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    strip(&mut v);
    v
}

/// `n` deterministic pseudo-random 64-bit states from `seed` (Knuth's MMIX LCG), so a test's
/// inputs need no RNG crate and are the same on every machine.
pub fn lcg_states(n: usize, seed: u64) -> impl Iterator<Item = u64> {
    let step = |s: u64| {
        s.wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407)
    };
    let mut state = step(seed);
    (0..n).map(move |_| {
        state = step(state);
        state
    })
}
