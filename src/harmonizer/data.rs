//! Training and validation data for the harmonizer: posed square views of scenes (the
//! procedural benchmark scene rendered here, real photos stretched to S×S with per-axis
//! intrinsics, docs/method.md D12), view groups of nearest cameras, and masked examples.

use super::masks::random_static_mask;
use super::model::{ContextView, GeometryInput, HarmonizerInput};
use super::warp::{GeometryView, composite, warp_support};
use crate::camera::Camera;
use crate::gaussians::Gaussians;
use crate::render::{RenderOptions, render};
use crate::scene::benchmark::procedural;
use crate::scene::images::{Resolution, load_view, scale_camera};
use crate::scene::{SplitRule, load_scene};
use anyhow::{Context, Result, bail};
use burn::tensor::Device;
use glam::Vec3;
use rand::Rng;
use rand::rngs::StdRng;
use std::path::Path;

/// Longest side photos are decoded at before stretching to S×S (keeps loading fast).
const PHOTO_DECODE_SIDE: u32 = 480;

/// One square view.
#[derive(Clone, Debug)]
pub struct PosedImage {
    /// Name (for logs).
    pub name: String,
    /// Camera at S×S.
    pub camera: Camera,
    /// `[S][S][3]` in [0,1].
    pub rgb: Vec<f32>,
    /// `[S][S]` camera-space depth (expected depth of the render, 0 where nothing is hit);
    /// known for rendered scenes only (`None` for photos).
    pub depth: Option<Vec<f32>>,
    /// Whether the view may serve as a target (held-out frames of a validation scene).
    pub target: bool,
    /// Whether the view may serve as a support.
    pub support: bool,
    /// Whether the geometry fit saw this view ([`super::geometry`]); training targets of the
    /// geometry-conditioned harmonizer are views it did not see.
    pub fitted: bool,
    /// `[S][S][3]` render of the fitted geometry from this view (geometry training only).
    pub render: Option<Vec<f32>>,
    /// `[S][S]` depth of the fitted geometry from this view (geometry training only).
    pub fitted_depth: Option<Vec<f32>>,
}

/// The views of one scene.
#[derive(Clone, Debug)]
pub struct ViewSet {
    /// Scene name.
    pub name: String,
    /// Views.
    pub views: Vec<PosedImage>,
    /// Sparse structure-from-motion-like points, when the scene has them: the geometry fit
    /// starts from them, as a fit of that scene's benchmark would.
    pub points: Option<crate::scene::PointCloud>,
}

/// The procedural benchmark scene with geometry seed `seed`, seen by `count` cameras on a
/// jittered circle (angle offset and radius from `rng`), rendered at `size²` on `device`.
pub fn procedural_scene(
    seed: u64,
    count: usize,
    size: usize,
    rng: &mut StdRng,
    device: &Device,
) -> ViewSet {
    let gaussians = Gaussians::from_data(&procedural::scene_gaussians(seed), device);
    let offset: f32 = rng.random_range(0.0..std::f32::consts::TAU);
    let views = (0..count)
        .map(|i| {
            let angle = offset + i as f32 / count as f32 * std::f32::consts::TAU;
            let radius = 2.7 * rng.random_range(0.9f32..1.05);
            let eye = Vec3::new(
                radius * angle.cos(),
                -0.6 + rng.random_range(-0.2f32..0.2),
                radius * angle.sin(),
            );
            let target = Vec3::new(
                rng.random_range(-0.3f32..0.3),
                0.6,
                rng.random_range(-0.3f32..0.3),
            );
            let s = size as u32;
            let camera = crate::synthetic::look_at(eye, target, s, s, 0.65 * size as f32);
            let output = render(&gaussians, &camera, &RenderOptions::default());
            let host =
                |t: burn::tensor::TensorData| t.convert::<f32>().try_into_vec().expect("f32");
            let rgb = host(output.rgb.into_data());
            let depth = host(output.depth.into_data());
            PosedImage {
                name: format!("procedural{seed}_{i:02}"),
                camera,
                rgb,
                depth: Some(depth),
                target: true,
                support: true,
                fitted: false,
                render: None,
                fitted_depth: None,
            }
        })
        .collect();
    ViewSet {
        name: format!("procedural seed {seed}"),
        views,
        points: Some(procedural::sparse_points(seed)),
    }
}

/// A photo scene (COLMAP or transforms.json) stretched to `size²`. Views named in
/// `held_out` are targets only (`validation`) or left out (training); the others are supports
/// (and targets in training).
pub fn photo_scene(
    folder: &Path,
    held_out: &[String],
    size: usize,
    validation: bool,
) -> Result<ViewSet> {
    let scene = load_scene(folder, &SplitRule::TestNames(held_out.to_vec()))?;
    let mut views = Vec::new();
    for view in &scene.views {
        let is_held_out = view.split == crate::scene::Split::Test;
        if is_held_out && !validation {
            continue;
        }
        let loaded = load_view(view, Resolution::MaxSide(PHOTO_DECODE_SIDE), None)
            .with_context(|| format!("loading {}", view.image_path.display()))?;
        let (w, h) = (loaded.camera.width, loaded.camera.height);
        let buffer = image::Rgb32FImage::from_raw(w, h, loaded.rgb).context("image buffer size")?;
        let s = size as u32;
        let rgb = image::imageops::resize(&buffer, s, s, image::imageops::FilterType::Triangle)
            .into_raw();
        views.push(PosedImage {
            name: view.stem().to_string(),
            camera: scale_camera(&loaded.camera, s, s),
            rgb,
            depth: None,
            target: if validation { is_held_out } else { true },
            support: !is_held_out,
            fitted: false,
            render: None,
            fitted_depth: None,
        });
    }
    Ok(ViewSet {
        name: folder.display().to_string(),
        views,
        points: scene.points.clone(),
    })
}

/// `target` and its `count − 1` nearest supports under position distance / median +
/// (1 − cos of forward axes) / median (the reference code's ordering), target first.
pub fn group_for(set: &ViewSet, target: usize, count: usize) -> Vec<usize> {
    let t = &set.views[target].camera;
    let candidates: Vec<(usize, f32, f32)> = set
        .views
        .iter()
        .enumerate()
        .filter(|(i, v)| *i != target && v.support)
        .map(|(i, v)| {
            (
                i,
                (v.camera.center() - t.center()).length(),
                1.0 - v.camera.forward().dot(t.forward()),
            )
        })
        .collect();
    let median = |mut values: Vec<f32>| {
        values.sort_by(f32::total_cmp);
        values
            .get(values.len() / 2)
            .copied()
            .unwrap_or(1.0)
            .max(1e-6)
    };
    let dm = median(candidates.iter().map(|c| c.1).collect());
    let am = median(candidates.iter().map(|c| c.2).collect());
    let mut scored: Vec<(usize, f32)> = candidates
        .iter()
        .map(|&(i, d, a)| (i, d / dm + a / am))
        .collect();
    scored.sort_by(|a, b| a.1.total_cmp(&b.1));
    std::iter::once(target)
        .chain(
            scored
                .into_iter()
                .take(count.saturating_sub(1))
                .map(|s| s.0),
        )
        .collect()
}

/// One masked example: the input (target = context view 0 with a random mask hidden; supports
/// whole, or each with its own random mask as in the reference fine-tuning; query = the target's
/// camera), the clean target and its hidden pixels.
#[derive(Clone, Debug)]
pub struct Example {
    /// Model input.
    pub input: HarmonizerInput,
    /// `[S][S][3]` clean target.
    pub target_rgb: Vec<f32>,
    /// `[S][S]` 1 where the target is hidden.
    pub hidden: Vec<f32>,
    /// `[S][S]` depth of each context view (same order), when the scene has depth.
    pub depths: Option<Vec<Vec<f32>>>,
    /// Name of the scene the example comes from (validation is reported per scene).
    pub scene: String,
}

/// Builds an example for `group` (target first) with a random mask on the target from `rng`;
/// with `mask_supports` every support view gets its own random mask too (docs/method.md §4.5 [code]:
/// each context view is masked, as the supports are at inference, §5 step 3).
pub fn make_example(
    set: &ViewSet,
    group: &[usize],
    size: usize,
    mask_supports: bool,
    rng: &mut StdRng,
) -> Example {
    let target = &set.views[group[0]];
    let static_mask = random_static_mask(size, rng);
    let hidden = static_mask.iter().map(|s| 1.0 - s).collect();
    let context = group
        .iter()
        .enumerate()
        .map(|(k, &i)| ContextView {
            camera: set.views[i].camera.clone(),
            rgb: set.views[i].rgb.clone(),
            static_mask: if k == 0 {
                static_mask.clone()
            } else if mask_supports {
                random_static_mask(size, rng)
            } else {
                vec![1.0; size * size]
            },
        })
        .collect();
    Example {
        input: HarmonizerInput {
            context,
            queries: vec![target.camera.clone()],
        },
        target_rgb: target.rgb.clone(),
        hidden,
        depths: group.iter().map(|&i| set.views[i].depth.clone()).collect(),
        scene: set.name.clone(),
    }
}

/// Per-view appearance changes of a geometry example (issue 15): every view of the example
/// (target and supports) gets its own exposure gain in `[1 − exposure, 1 + exposure]` (the
/// distractor benchmark's `--exposure-jitter` kind) times a per-channel white-balance gain in
/// `[1 − white_balance, 1 + white_balance]`, so the fill must carry the target's appearance
/// rather than the supports' or the fit's average.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AppearanceJitter {
    /// Half-width of the exposure gain range (0 = off).
    pub exposure: f32,
    /// Half-width of the per-channel white-balance gain range (0 = off).
    pub white_balance: f32,
}

impl AppearanceJitter {
    /// Per-channel gains of one view.
    pub fn draw(&self, rng: &mut StdRng) -> [f32; 3] {
        let mut uniform = |half: f32| {
            if half > 0.0 {
                rng.random_range(1.0 - half..=1.0 + half)
            } else {
                1.0
            }
        };
        let exposure = uniform(self.exposure);
        [0, 1, 2].map(|_| exposure * uniform(self.white_balance))
    }
}

/// One example of the geometry-conditioned harmonizer: the evidence, the truth and, on
/// rendered scenes, the perfect-depth oracle.
#[derive(Clone, Debug)]
pub struct GeometryExample {
    /// Model input (warps through the fitted depth).
    pub input: GeometryInput,
    /// `[S][S][3]` the target photo as the example shows it (after its appearance change).
    pub target_rgb: Vec<f32>,
    /// `[S][S]` 1 where the target is hidden.
    pub hidden: Vec<f32>,
    /// `nearest_view` baseline: each hidden pixel from the first support that sees it through
    /// the *true* depth (rendered scenes only; `None` for photos), real pixels elsewhere.
    pub oracle: Option<Vec<f32>>,
    /// Scene name.
    pub scene: String,
}

/// Builds a geometry example for `group` (target first): a random mask on the target (and on
/// every support with `mask_supports`), per-view appearance changes from `jitter`, and the
/// supports warped through the fitted depth. Errors name the scene and view without geometry.
pub fn make_geometry_example(
    set: &ViewSet,
    group: &[usize],
    size: usize,
    mask_supports: bool,
    jitter: AppearanceJitter,
    rng: &mut StdRng,
) -> Result<GeometryExample> {
    let n = size * size;
    let mut photos = Vec::with_capacity(group.len());
    let mut masks = Vec::with_capacity(group.len());
    for (k, &i) in group.iter().enumerate() {
        let view = &set.views[i];
        if view.fitted_depth.is_none() || view.render.is_none() {
            bail!(
                "scene {}: view {} has no fitted geometry (run the geometry fit first)",
                set.name,
                view.name
            );
        }
        photos.push(super::warp::apply_gain(&view.rgb, jitter.draw(rng)));
        masks.push(if k == 0 || mask_supports {
            random_static_mask(size, rng)
        } else {
            vec![1.0; n]
        });
    }
    let fitted = |k: usize| {
        set.views[group[k]]
            .fitted_depth
            .as_deref()
            .expect("checked")
    };
    let gview = |k: usize, depth| example_view(set, group[k], &photos[k], &masks[k], depth);
    let supports: Vec<GeometryView> = (1..group.len()).map(|k| gview(k, fitted(k))).collect();
    let target = gview(0, fitted(0));
    let render = set.views[group[0]].render.as_deref().expect("checked");
    let input = GeometryInput::build(&target, render, &supports)?;
    let oracle = match group
        .iter()
        .map(|&i| set.views[i].depth.as_deref())
        .collect::<Option<Vec<&[f32]>>>()
    {
        Some(true_depths) => {
            let target = gview(0, true_depths[0]);
            let warps = (1..group.len())
                .map(|k| warp_support(&target, &gview(k, true_depths[k])))
                .collect::<Result<Vec<_>>>()?;
            let mean = super::baselines::visible_mean_of(&photos[0], &masks[0]);
            let fill: Vec<f32> = (0..n)
                .flat_map(|p| {
                    warps
                        .iter()
                        .find(|w| w.valid[p] > 0.5)
                        .map_or(mean, |w| [0, 1, 2].map(|c| w.rgb[p * 3 + c]))
                })
                .collect();
            Some(composite(&photos[0], &masks[0], &fill))
        }
        None => None,
    };
    Ok(GeometryExample {
        input,
        hidden: masks[0].iter().map(|s| 1.0 - s).collect(),
        target_rgb: photos.swap_remove(0),
        oracle,
        scene: set.name.clone(),
    })
}

/// View `index` of `set` with `rgb`, `mask` and `depth` as a [`GeometryView`].
fn example_view<'a>(
    set: &'a ViewSet,
    index: usize,
    rgb: &'a [f32],
    mask: &'a [f32],
    depth: &'a [f32],
) -> GeometryView<'a> {
    let view = &set.views[index];
    GeometryView {
        name: &view.name,
        camera: &view.camera,
        rgb,
        depth,
        static_mask: mask,
    }
}
