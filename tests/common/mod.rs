//! Helpers shared by the integration-test binaries.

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
