//! Training and validation data for the harmonizer: posed square views of scenes (the
//! procedural benchmark scene rendered here, real photos stretched to S×S with per-axis
//! intrinsics, method.md D12), view groups of nearest cameras, and masked examples.

use super::masks::random_static_mask;
use super::model::{ContextView, HarmonizerInput};
use crate::camera::Camera;
use crate::gaussians::Gaussians;
use crate::render::{RenderOptions, render};
use crate::scene::benchmark::procedural;
use crate::scene::images::{Resolution, load_view, scale_camera};
use crate::scene::{SplitRule, load_scene};
use anyhow::{Context, Result};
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
}

/// The views of one scene.
#[derive(Clone, Debug)]
pub struct ViewSet {
    /// Scene name.
    pub name: String,
    /// Views.
    pub views: Vec<PosedImage>,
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
            let host = |t: burn::tensor::TensorData| t.convert::<f32>().into_vec().expect("f32");
            let rgb = host(output.rgb.into_data());
            let depth = host(output.depth.into_data());
            PosedImage {
                name: format!("procedural{seed}_{i:02}"),
                camera,
                rgb,
                depth: Some(depth),
                target: true,
                support: true,
            }
        })
        .collect();
    ViewSet {
        name: format!("procedural seed {seed}"),
        views,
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
        });
    }
    Ok(ViewSet {
        name: folder.display().to_string(),
        views,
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
/// with `mask_supports` every support view gets its own random mask too (method.md §4.5 [code]:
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
