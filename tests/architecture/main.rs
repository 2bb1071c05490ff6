//! The layer map of `src/` (docs/architecture.md) as a test: every `crate::…` and `super::…`
//! path in a module may only name a module of its own layer or a lower one.
//!
//! | layer | modules |
//! |---|---|
//! | 0 base | hash, host, device, image_io, weights, camera, gaussians, optim, plot, ply, random |
//! | 1 render | render (kernels' host side), fused_ssim, row_order, metrics, lpips, synthetic, init |
//! | 2 data | scene (its loaders, splits, user masks) |
//! | 3 model pieces | mask, harmonizer (the model: config, model, ttt, rays, warp, masks, fill, checkpoint, shipped) |
//! | 4 train | train (trainer, stages, density control, sizing, the event) |
//! | 5 apps | fit, viewer, fixture, scene::benchmark (the generator), harmonizer::{train, session, geometry, data, evaluate, baselines} (its offline training) |
//!
//! Imports that break the map today are listed in [`KNOWN_VIOLATIONS`] (issue 38 removes
//! them): a new one fails the test, and so does a listed one that no longer occurs, so the
//! list can only shrink.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// `(unit, layer)`: a unit is a top-level module of `src/`, or one of the submodules below
/// that sit in another layer than their parent.
const LAYERS: &[(&str, u8)] = &[
    ("hash", 0),
    ("host", 0),
    ("device", 0),
    ("image_io", 0),
    ("weights", 0),
    ("camera", 0),
    ("gaussians", 0),
    ("optim", 0),
    ("plot", 0),
    ("ply", 0),
    ("random", 0),
    ("render", 1),
    ("fused_ssim", 1),
    ("metrics", 1),
    ("lpips", 1),
    ("synthetic", 1),
    ("init", 1),
    ("row_order", 1),
    ("scene", 2),
    ("mask", 3),
    ("harmonizer", 3),
    ("train", 4),
    ("fit", 5),
    ("viewer", 5),
    ("fixture", 5),
    ("scene::benchmark", 5),
    ("harmonizer::train", 5),
    ("harmonizer::session", 5),
    ("harmonizer::geometry", 5),
    ("harmonizer::data", 5),
    ("harmonizer::evaluate", 5),
    ("harmonizer::baselines", 5),
];

/// Submodules that are units of their own (see [`LAYERS`]).
const SPLIT_UNITS: &[&str] = &[
    "scene::benchmark",
    "harmonizer::train",
    "harmonizer::session",
    "harmonizer::geometry",
    "harmonizer::data",
    "harmonizer::evaluate",
    "harmonizer::baselines",
];

/// Imports against the map in the tree today, as `(file under src/, unit it imports)`. Issue
/// 38 (one-way layers) empties this list.
const KNOWN_VIOLATIONS: &[(&str, &str)] = &[];

/// The unit of module path `segments` (`["harmonizer", "geometry", …]`).
fn unit_of(segments: &[String]) -> Option<String> {
    let first = segments.first()?;
    if let Some(second) = segments.get(1) {
        let joined = format!("{first}::{second}");
        if SPLIT_UNITS.contains(&joined.as_str()) {
            return Some(joined);
        }
    }
    Some(first.clone())
}

fn layer_of(unit: &str) -> Option<u8> {
    LAYERS.iter().find(|(u, _)| *u == unit).map(|(_, l)| *l)
}

/// Module path of a file under `src/` (`train/trainer.rs` → `["train", "trainer"]`,
/// `render/mod.rs` → `["render"]`).
fn module_path(relative: &Path) -> Vec<String> {
    let mut parts: Vec<String> = relative
        .iter()
        .map(|p| p.to_string_lossy().to_string())
        .collect();
    let file = parts.pop().expect("a file name");
    let stem = file.trim_end_matches(".rs").to_string();
    if stem != "mod" && stem != "lib" {
        parts.push(stem);
    }
    parts
}

/// Every module path a source text names through `crate::a::b`, `super::a` or `self::a`
/// (one level of `{…}` groups on a line included), resolved against the file's own module path
/// `here`. Comments are skipped. Trailing items (types, functions) stay in the path: only its
/// first segments decide the unit.
fn imported_paths(text: &str, here: &[String]) -> Vec<Vec<String>> {
    let mut found = Vec::new();
    for line in text.lines() {
        let code = line.split("//").next().unwrap_or("");
        let starts = code
            .match_indices("crate::")
            .chain(code.match_indices("super::"))
            .chain(code.match_indices("self::"))
            .map(|(i, _)| i);
        for start in starts {
            // Only at a path's start (not `prisplat_kernels::…` or the middle of one).
            let before = code[..start].chars().last();
            if before.is_some_and(|c| c.is_alphanumeric() || c == '_' || c == ':') {
                continue;
            }
            let rest = &code[start..];
            let (head, group) = match rest.find("::{") {
                Some(g) if !rest[..g].contains(|c: char| c.is_whitespace() || c == ';') => {
                    let inner = &rest[g + 3..];
                    let inner = &inner[..inner.find('}').unwrap_or(inner.len())];
                    (
                        &rest[..g],
                        inner.split(',').map(str::trim).collect::<Vec<_>>(),
                    )
                }
                _ => (rest, vec![""]),
            };
            for item in group {
                let joined = if item.is_empty() {
                    head.to_string()
                } else {
                    format!("{head}::{item}")
                };
                if let Some(path) = resolve(&joined, here) {
                    found.push(path);
                }
            }
        }
    }
    found
}

/// The module path `text` (`crate::a::b…`, `super::…`, `self::…`) names from module `here`.
fn resolve(text: &str, here: &[String]) -> Option<Vec<String>> {
    let mut path: Vec<String> = Vec::new();
    for (i, raw) in text.split("::").enumerate() {
        let segment = raw
            .split(|c: char| !(c.is_alphanumeric() || c == '_'))
            .next()
            .unwrap_or("");
        match (i, segment) {
            (0, "crate") => {}
            (0, "super") | (0, "self") => {
                path = here.to_vec();
                if segment == "super" {
                    path.pop();
                }
            }
            (_, "super") => {
                path.pop();
            }
            (_, "") => break,
            (_, s) => path.push(s.to_string()),
        }
        // A segment that ends the path (`random_init(1)`, `Type {`).
        if raw.len() != segment.len() && i > 0 {
            break;
        }
    }
    (!path.is_empty()).then_some(path)
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// `(file, unit imported)` for every import against the map.
fn violations() -> BTreeSet<(String, String)> {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    let mut out = BTreeSet::new();
    for file in files {
        let relative = file.strip_prefix(&src).unwrap().to_path_buf();
        if relative == Path::new("lib.rs") {
            continue;
        }
        let here = module_path(&relative);
        let unit = unit_of(&here).unwrap();
        let layer = layer_of(&unit).unwrap_or_else(|| {
            panic!(
                "src/{}: module `{unit}` has no layer in LAYERS",
                relative.display()
            )
        });
        let text = std::fs::read_to_string(&file).unwrap();
        // Unit tests may reach anywhere.
        let text = text.split("#[cfg(test)]").next().unwrap_or("");
        for path in imported_paths(text, &here) {
            let Some(target) = unit_of(&path) else {
                continue;
            };
            let Some(target_layer) = layer_of(&target) else {
                continue; // a type or function at the crate root
            };
            if target_layer > layer {
                out.insert((relative.display().to_string(), target));
            }
        }
    }
    out
}

#[test]
fn modules_import_only_their_own_layer_or_below() {
    let found = violations();
    let known: BTreeSet<(String, String)> = KNOWN_VIOLATIONS
        .iter()
        .map(|(f, u)| (f.to_string(), u.to_string()))
        .collect();
    let new: Vec<_> = found.difference(&known).collect();
    let gone: Vec<_> = known.difference(&found).collect();
    assert!(
        new.is_empty(),
        "imports against the layer map (docs/architecture.md): {new:?}"
    );
    assert!(
        gone.is_empty(),
        "fixed, remove from KNOWN_VIOLATIONS: {gone:?}"
    );
}

#[test]
fn the_path_reader_resolves_crate_super_and_grouped_paths() {
    let here = vec!["train".to_string(), "trainer".to_string()];
    let units = |text: &str, here: &[String]| -> Vec<String> {
        imported_paths(text, here)
            .iter()
            .filter_map(|p| unit_of(p))
            .collect()
    };
    assert_eq!(
        units(
            "use crate::harmonizer::geometry::fit_geometry;\nuse super::stages::Method; // crate::fit\nlet x = crate::fit::data::random_init(1);",
            &here
        ),
        vec!["harmonizer::geometry", "train", "fit"]
    );
    // A module file's `super` is its parent: `render/mod.rs` reaching `camera`.
    assert_eq!(
        units("use super::camera::Camera;", &["render".into()]),
        vec!["camera"]
    );
    assert_eq!(
        units("use crate::{scene::benchmark::x, mask::Y};", &here),
        vec!["scene::benchmark", "mask"]
    );
    // Paths inside other crates' paths are not ours.
    assert!(units("use prisplat_kernels::constants::TILE;", &here).is_empty());
    assert_eq!(
        unit_of(&["harmonizer".into(), "geometry".into()]).unwrap(),
        "harmonizer::geometry"
    );
    assert_eq!(
        unit_of(&["harmonizer".into(), "model".into()]).unwrap(),
        "harmonizer"
    );
}

/// Names in code that belong to one method: the loop and the density-control schedule reach a
/// method only through its strategy (`train::strategy`).
const METHOD_NAMES: &[&str] = &[
    "Method::",
    "crate::mask",
    "harmoniz",
    "Harmoniz",
    "DistractorMask",
    "stages.method",
];

/// `text` without its `//` comments (doc comments included).
fn code_only(text: &str) -> String {
    text.lines()
        .map(|line| line.split("//").next().unwrap_or(""))
        .collect::<Vec<_>>()
        .join("\n")
}

#[test]
fn the_training_loop_names_no_method() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src/train");
    for file in ["trainer.rs", "sizing_step.rs", "shrink_trial.rs"] {
        let path = src.join(file);
        let text = std::fs::read_to_string(&path).expect("the loop's source reads");
        let code = code_only(&text);
        let named: Vec<&str> = METHOD_NAMES
            .iter()
            .copied()
            .filter(|name| code.contains(name))
            .collect();
        assert!(
            named.is_empty(),
            "{} names {named:?}: a method's part of the step belongs in its strategy \
             (src/train/strategy/)",
            path.display()
        );
    }
    // The check itself sees a method's name.
    assert!(code_only("let m = Method::Mask; // Method::Vanilla").contains("Method::"));
    assert!(!code_only("/// Method::Mask").contains("Method::"));
}
