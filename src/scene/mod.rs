//! Posed photo collections: one [`Scene`] type out of COLMAP models and NeRF `transforms.json`
//! files, with the train/test split rules of the On-the-go and RobustNeRF layouts.
//!
//! Conventions: cameras are OpenCV (x right, y down, z forward) world-to-camera poses at the
//! photos' full resolution; lens distortion is kept per view and removed when images are loaded
//! ([`images`]); images are RGB f32 in [0,1].

pub mod benchmark;
pub mod colmap;
pub mod distortion;
pub mod images;
pub mod nerf;
pub mod split;
pub mod user_masks;

use crate::camera::Camera;
pub use distortion::Distortion;
use glam::Vec3;
pub use split::SplitRule;
use std::path::{Path, PathBuf};

/// Why a scene could not be loaded. Every variant names the file and, where there is one, the
/// entry (camera id, image name, JSON field) at fault.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    /// A file could not be opened or read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A file was read but its content is malformed or out of range.
    #[error("{path}: {entry}: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// Which record or field (`camera 3`, `image IMG_01.jpg`, `frames[4].transform_matrix`).
        entry: String,
        /// What is wrong.
        message: String,
    },
    /// The folder holds no layout this crate reads.
    #[error(
        "{path}: no scene found (expected sparse/0/cameras.bin|txt, sparse/cameras.bin|txt or transforms.json)"
    )]
    NoLayout {
        /// The folder.
        path: PathBuf,
    },
}

impl SceneError {
    /// Shorthand for [`SceneError::Invalid`].
    pub fn invalid(path: &Path, entry: impl Into<String>, message: impl Into<String>) -> Self {
        Self::Invalid {
            path: path.to_path_buf(),
            entry: entry.into(),
            message: message.into(),
        }
    }

    /// Shorthand for [`SceneError::Io`].
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        Self::Io {
            path: path.to_path_buf(),
            source,
        }
    }
}

/// Whether a view is fitted or held out for evaluation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    /// Used for fitting.
    Train,
    /// Held out; only rendered for metrics.
    Test,
}

/// One posed photo.
#[derive(Clone, Debug)]
pub struct SceneView {
    /// Name as written in the model (relative image path), unique in a scene.
    pub name: String,
    /// Image file on disk.
    pub image_path: PathBuf,
    /// Pinhole camera at the photo's full resolution (distortion removed at load).
    pub camera: Camera,
    /// Lens distortion of the photo.
    pub distortion: Distortion,
    /// Train or test.
    pub split: Split,
}

impl SceneView {
    /// The name's file stem (`images/0005.jpg` → `0005`), used to match split lists.
    pub fn stem(&self) -> &str {
        let file = self.name.rsplit('/').next().unwrap_or(&self.name);
        file.rsplit_once('.').map_or(file, |(stem, _)| stem)
    }
}

/// Sparse points from structure-from-motion: world positions and colours in [0,1].
#[derive(Clone, Debug, Default)]
pub struct PointCloud {
    /// `[N][3]` world positions.
    pub positions: Vec<[f32; 3]>,
    /// `[N][3]` RGB in [0,1].
    pub colors: Vec<[f32; 3]>,
}

/// A loaded scene: views in file order (sorted by name) and optional SfM points.
#[derive(Clone, Debug)]
pub struct Scene {
    /// The folder the scene came from.
    pub root: PathBuf,
    /// Every view, train and test.
    pub views: Vec<SceneView>,
    /// SfM points when the model has them (COLMAP); `None` for transforms.json.
    pub points: Option<PointCloud>,
}

/// Factor of the NeRF++ "radius" normalisation (3DGS `getNerfppNorm`: 1.1 × the largest camera
/// distance from the mean centre).
const EXTENT_MARGIN: f32 = 1.1;

impl Scene {
    /// Views used for fitting.
    pub fn train_views(&self) -> impl Iterator<Item = &SceneView> {
        self.views.iter().filter(|v| v.split == Split::Train)
    }

    /// Held-out views.
    pub fn test_views(&self) -> impl Iterator<Item = &SceneView> {
        self.views.iter().filter(|v| v.split == Split::Test)
    }

    /// 3DGS `cameras_extent` E in world units: 1.1 × the largest distance of a training camera
    /// centre from their mean (all views when there are no training views). Learning rates and
    /// densification thresholds scale with it.
    pub fn camera_extent(&self) -> f32 {
        let train: Vec<&Camera> = self.train_views().map(|v| &v.camera).collect();
        if train.is_empty() {
            extent_of(&self.views.iter().map(|v| &v.camera).collect::<Vec<_>>())
        } else {
            extent_of(&train)
        }
    }

    /// Mean of the camera centres (world units), the centre of random initialisation.
    pub fn camera_centroid(&self) -> Vec3 {
        let n = self.views.len().max(1) as f32;
        self.views.iter().map(|v| v.camera.center()).sum::<Vec3>() / n
    }

    /// The point the cameras look at: least-squares closest point to every optical axis, with
    /// the mean camera-to-point distance. Falls back to the camera centroid (and the extent)
    /// when the axes are near parallel (forward-facing captures).
    pub fn camera_focus(&self) -> (Vec3, f32) {
        let cameras: Vec<&Camera> = self.views.iter().map(|v| &v.camera).collect();
        focus_of(&cameras).unwrap_or((self.camera_centroid(), self.camera_extent()))
    }

    /// Checks every camera (finite pose, proper rotation, positive focal lengths).
    pub fn validate(&self, source: &Path) -> Result<(), SceneError> {
        for view in &self.views {
            view.camera.validate().map_err(|e| {
                SceneError::invalid(source, format!("image {}", view.name), e.to_string())
            })?;
            if !view.distortion.is_finite() {
                return Err(SceneError::invalid(
                    source,
                    format!("image {}", view.name),
                    "distortion coefficients are not finite",
                ));
            }
        }
        if let Some(points) = &self.points
            && let Some(i) = points
                .positions
                .iter()
                .position(|p| !p.iter().all(|v| v.is_finite()))
        {
            return Err(SceneError::invalid(
                source,
                format!("point {i}"),
                "position is not finite",
            ));
        }
        Ok(())
    }
}

/// Smallest eigen-like conditioning accepted for the focus solve (determinant of the mean
/// projector, 1 for mutually orthogonal axes, 0 for parallel ones).
const FOCUS_MIN_DETERMINANT: f32 = 1e-3;

/// 3DGS `cameras_extent` of `cameras`: 1.1 × the largest distance of a camera centre from their
/// mean (1 for no camera or coincident cameras).
pub fn extent_of(cameras: &[&Camera]) -> f32 {
    if cameras.is_empty() {
        return 1.0;
    }
    let centres: Vec<Vec3> = cameras.iter().map(|c| c.center()).collect();
    let mean = centres.iter().copied().sum::<Vec3>() / centres.len() as f32;
    let radius = centres
        .iter()
        .map(|c| c.distance(mean))
        .fold(0.0f32, f32::max);
    // One camera (or coincident ones): fall back to unit extent rather than zero.
    if radius > 0.0 {
        radius * EXTENT_MARGIN
    } else {
        1.0
    }
}

/// [`focus_of`], or the centroid and extent of `cameras` when their axes are near parallel.
pub fn focus_or_centroid(cameras: &[&Camera]) -> (Vec3, f32) {
    focus_of(cameras).unwrap_or_else(|| {
        let n = cameras.len().max(1) as f32;
        (
            cameras.iter().map(|c| c.center()).sum::<Vec3>() / n,
            extent_of(cameras),
        )
    })
}

/// See [`Scene::camera_focus`].
pub fn focus_of(cameras: &[&Camera]) -> Option<(Vec3, f32)> {
    if cameras.len() < 2 {
        return None;
    }
    let mut a = glam::Mat3::ZERO;
    let mut b = Vec3::ZERO;
    for cam in cameras {
        let d = cam.forward();
        let projector = glam::Mat3::IDENTITY - glam::Mat3::from_cols(d * d.x, d * d.y, d * d.z);
        a += projector;
        b += projector * cam.center();
    }
    let n = cameras.len() as f32;
    if (a * (1.0 / n)).determinant() < FOCUS_MIN_DETERMINANT {
        return None;
    }
    let focus = a.inverse() * b;
    let distance = cameras
        .iter()
        .map(|c| c.center().distance(focus))
        .sum::<f32>()
        / n;
    (focus.is_finite() && distance.is_finite()).then_some((focus, distance))
}

/// Loads the scene in `folder`: a COLMAP model (`sparse/0/` or `sparse/`, binary or text, images
/// in `images/`) when present, else `transforms.json`. The split follows `rule`.
pub fn load_scene(folder: &Path, rule: &SplitRule) -> Result<Scene, SceneError> {
    if !folder.is_dir() {
        return Err(SceneError::io(
            folder,
            std::io::Error::new(std::io::ErrorKind::NotFound, "scene folder not found"),
        ));
    }
    let mut scene = if let Some(model) = colmap::find_model(folder) {
        colmap::load(&model, &folder.join("images"), folder)?
    } else if folder.join("transforms.json").is_file() {
        nerf::load(&folder.join("transforms.json"))?
    } else {
        return Err(SceneError::NoLayout {
            path: folder.to_path_buf(),
        });
    };
    scene.views.sort_by(|a, b| a.name.cmp(&b.name));
    // Two views of one name would share a cache entry, a mask file, an output panel and a
    // test-list line: refuse the model instead of fitting one view twice.
    if let Some(pair) = scene.views.windows(2).find(|p| p[0].name == p[1].name) {
        return Err(SceneError::invalid(
            folder,
            format!("image {}", pair[0].name),
            format!(
                "two views of the model have this name ({} and {}); give each view its own image name",
                pair[0].image_path.display(),
                pair[1].image_path.display()
            ),
        ));
    }
    split::apply(&mut scene, rule)?;
    for view in &scene.views {
        if !view.image_path.is_file() {
            return Err(SceneError::invalid(
                &view.image_path,
                format!("image {}", view.name),
                "image file not found",
            ));
        }
    }
    Ok(scene)
}
