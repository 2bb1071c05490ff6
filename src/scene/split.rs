//! Which views are fitted and which are held out.
//!
//! [`SplitRule::Auto`] recognises, in this order:
//! 1. **On-the-go** (nerfbaselines layout): `split.json` with `"clutter"` (train) and `"extra"`
//!    (test) lists of indices into the name-sorted images.
//! 2. **Explicit lists** (RobustSplat's On-the-go release): `train_list.txt` and `test_list.txt`,
//!    one image name per line.
//! 3. **RobustNeRF**: image names containing `clutter` are train, `extra` are test (others,
//!    such as `clean`, are dropped).
//! 4. Otherwise every 8th view (index 0, 8, 16, … of the sorted names) is a test view, the
//!    LLFF / Mip-NeRF 360 convention.

use super::{Scene, SceneError, Split};
use std::collections::HashSet;
use std::path::Path;

/// Default hold-out stride of rule 4 (Mip-NeRF 360 `llffhold = 8`).
pub const DEFAULT_TEST_EVERY: usize = 8;

/// How to split a scene's views.
#[derive(Clone, Debug, PartialEq, Eq, Default)]
pub enum SplitRule {
    /// Detect the layout's own rule (see the module docs).
    #[default]
    Auto,
    /// Every n-th view (indices 0, n, 2n, …) is a test view.
    EveryNth(usize),
    /// Views whose file stem (or full name) is listed are test views; all others train.
    TestNames(Vec<String>),
    /// No test views.
    AllTrain,
}

impl SplitRule {
    /// Reads a test list: a file with one name per line (`#` comments allowed) or, when `spec`
    /// is not a file, a comma-separated list of names.
    pub fn test_names_from(spec: &str) -> Result<Self, SceneError> {
        let path = Path::new(spec);
        let names: Vec<String> = if path.is_file() {
            std::fs::read_to_string(path)
                .map_err(|e| SceneError::io(path, e))?
                .lines()
                .map(|l| l.split('#').next().unwrap_or("").trim().to_string())
                .filter(|l| !l.is_empty())
                .collect()
        } else {
            spec.split(',')
                .map(|s| s.trim().to_string())
                .filter(|s| !s.is_empty())
                .collect()
        };
        if names.is_empty() {
            return Err(SceneError::invalid(path, "test list", "names no views"));
        }
        Ok(Self::TestNames(names))
    }
}

/// Applies `rule` to `scene` (views sorted by name), dropping views the layout marks unused.
/// Named views that do not exist are an error.
pub fn apply(scene: &mut Scene, rule: &SplitRule) -> Result<(), SceneError> {
    match rule {
        SplitRule::Auto => apply_auto(scene),
        SplitRule::EveryNth(n) => {
            let n = (*n).max(1);
            for (i, view) in scene.views.iter_mut().enumerate() {
                view.split = if i % n == 0 {
                    Split::Test
                } else {
                    Split::Train
                };
            }
            Ok(())
        }
        SplitRule::TestNames(names) => {
            let root = scene.root.clone();
            mark_tests(scene, names, &root.join("test list"))
        }
        SplitRule::AllTrain => {
            scene.views.iter_mut().for_each(|v| v.split = Split::Train);
            Ok(())
        }
    }
}

fn mark_tests(scene: &mut Scene, names: &[String], source: &Path) -> Result<(), SceneError> {
    let wanted: HashSet<&str> = names.iter().map(String::as_str).collect();
    let mut found = HashSet::new();
    for view in &mut scene.views {
        let hit = [view.name.as_str(), view.stem()]
            .into_iter()
            .find(|n| wanted.contains(n))
            .map(str::to_string);
        view.split = if let Some(n) = hit {
            found.insert(n);
            Split::Test
        } else {
            Split::Train
        };
    }
    if let Some(missing) = names.iter().find(|n| !found.contains(n.as_str())) {
        return Err(SceneError::invalid(
            source,
            format!("view {missing}"),
            "is not an image of the scene",
        ));
    }
    Ok(())
}

fn apply_auto(scene: &mut Scene) -> Result<(), SceneError> {
    let split_json = scene.root.join("split.json");
    if split_json.is_file() {
        return apply_split_json(scene, &split_json);
    }
    let (train_list, test_list) = (
        scene.root.join("train_list.txt"),
        scene.root.join("test_list.txt"),
    );
    if train_list.is_file() && test_list.is_file() {
        let read = |p: &Path| -> Result<Vec<String>, SceneError> {
            Ok(std::fs::read_to_string(p)
                .map_err(|e| SceneError::io(p, e))?
                .lines()
                .map(|l| l.trim().to_string())
                .filter(|l| !l.is_empty())
                .collect())
        };
        let train: HashSet<String> = read(&train_list)?.into_iter().collect();
        let test = read(&test_list)?;
        mark_tests(scene, &test, &test_list)?;
        scene.views.retain(|v| {
            v.split == Split::Test || train.contains(&v.name) || train.contains(v.stem())
        });
        return Ok(());
    }
    let robustnerf = scene.views.iter().any(|v| v.stem().contains("clutter"))
        && scene.views.iter().any(|v| v.stem().contains("extra"));
    if robustnerf {
        scene
            .views
            .retain(|v| v.stem().contains("clutter") || v.stem().contains("extra"));
        for view in &mut scene.views {
            view.split = if view.stem().contains("extra") {
                Split::Test
            } else {
                Split::Train
            };
        }
        return Ok(());
    }
    apply(scene, &SplitRule::EveryNth(DEFAULT_TEST_EVERY))
}

fn apply_split_json(scene: &mut Scene, path: &Path) -> Result<(), SceneError> {
    let text = std::fs::read_to_string(path).map_err(|e| SceneError::io(path, e))?;
    let json: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| SceneError::invalid(path, "json", e.to_string()))?;
    let indices = |key: &str| -> Result<Vec<usize>, SceneError> {
        json.get(key)
            .and_then(|v| v.as_array())
            .ok_or_else(|| SceneError::invalid(path, key, "missing or not a list"))?
            .iter()
            .map(|v| {
                v.as_u64()
                    .map(|i| i as usize)
                    .filter(|&i| i < scene.views.len())
                    .ok_or_else(|| {
                        SceneError::invalid(
                            path,
                            key,
                            format!("`{v}` is not an index below {}", scene.views.len()),
                        )
                    })
            })
            .collect()
    };
    let train: HashSet<usize> = indices("clutter")?.into_iter().collect();
    let test: HashSet<usize> = indices("extra")?.into_iter().collect();
    let mut keep = Vec::new();
    for (i, mut view) in std::mem::take(&mut scene.views).into_iter().enumerate() {
        if test.contains(&i) {
            view.split = Split::Test;
            keep.push(view);
        } else if train.contains(&i) {
            view.split = Split::Train;
            keep.push(view);
        }
    }
    scene.views = keep;
    Ok(())
}
