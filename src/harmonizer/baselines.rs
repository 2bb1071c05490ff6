//! Simple fills of a masked target view, the baselines the harmonizer must beat (issue 5):
//! the mean colour of the visible pixels, and a copy from the nearest support view — by depth
//! reprojection where the scene has depth (rendered scenes), else from the same image position.

use super::data::Example;
use super::warp::unproject;
use crate::camera::Camera;
use glam::Vec3;

/// Largest relative depth disagreement of a reprojected pixel: the warp's tolerance.
pub const REPROJECTION_DEPTH_TOLERANCE: f32 = super::warp::WARP_DEPTH_TOLERANCE;

/// Mean RGB of the target's visible pixels (`static_mask ≥ 0.5`); mid grey when none is.
pub fn visible_mean(example: &Example) -> [f32; 3] {
    let target = &example.input.context[0];
    visible_mean_of(&target.rgb, &target.static_mask)
}

/// Mean RGB of `rgb` `[H][W][3]` where `static_mask ≥ 0.5`; mid grey when nowhere.
pub fn visible_mean_of(rgb: &[f32], static_mask: &[f32]) -> [f32; 3] {
    let mut sum = [0.0f64; 3];
    let mut count = 0.0f64;
    for (i, &s) in static_mask.iter().enumerate() {
        if s >= 0.5 {
            for (c, v) in sum.iter_mut().enumerate() {
                *v += rgb[i * 3 + c] as f64;
            }
            count += 1.0;
        }
    }
    if count == 0.0 {
        return [0.5; 3];
    }
    sum.map(|v| (v / count) as f32)
}

/// The target with its hidden pixels (`[S·S]` index `p`) replaced by `source(p)` (`[S·S·3]`).
fn fill_hidden(example: &Example, source: impl Fn(usize) -> [f32; 3]) -> Vec<f32> {
    let target = &example.input.context[0];
    let mut out = target.rgb.clone();
    for (p, &s) in target.static_mask.iter().enumerate() {
        if s < 0.5 {
            out[p * 3..p * 3 + 3].copy_from_slice(&source(p));
        }
    }
    out
}

/// Hidden pixels filled with the visible mean colour.
pub fn mean_fill(example: &Example) -> Vec<f32> {
    let mean = visible_mean(example);
    fill_hidden(example, |_| mean)
}

/// Hidden pixels copied from the nearest support (supports are in descending nearness) that
/// sees them: by depth reprojection when the example has depth, else from the same image
/// position; the visible mean where no support does.
pub fn nearest_view_fill(example: &Example) -> Vec<f32> {
    let mean = visible_mean(example);
    let context = &example.input.context;
    let size = context[0].camera.width as usize;
    match &example.depths {
        Some(depths) => fill_hidden(example, |p| {
            let point = unproject(&context[0].camera, p % size, p / size, depths[0][p]);
            point
                .and_then(|x| {
                    context[1..]
                        .iter()
                        .zip(&depths[1..])
                        .find_map(|(view, depth)| {
                            let q = reproject(&view.camera, depth, x)?;
                            (view.static_mask[q] >= 0.5)
                                .then(|| [0, 1, 2].map(|c| view.rgb[q * 3 + c]))
                        })
                })
                .unwrap_or(mean)
        }),
        None => fill_hidden(example, |p| {
            context[1..]
                .iter()
                .find(|v| v.static_mask[p] >= 0.5)
                .map_or(mean, |v| [0, 1, 2].map(|c| v.rgb[p * 3 + c]))
        }),
    }
}

/// Index of the pixel of `camera` (with `depth [H·W]`) that sees `world` unoccluded, if any.
fn reproject(camera: &Camera, depth: &[f32], world: Vec3) -> Option<usize> {
    let (q, z) = camera.pixel_of(world, 1e-6)?;
    ((depth[q] - z).abs() <= REPROJECTION_DEPTH_TOLERANCE * z).then_some(q)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::harmonizer::model::{ContextView, HarmonizerInput};

    /// Two cameras looking at a fronto-parallel plane at z = 2, the second shifted by one
    /// pixel's worth of world units along x.
    fn plane_example(shift_pixels: f32) -> Example {
        let size = 8usize;
        let focal = 8.0;
        let depth = 2.0;
        let camera = |x: f32| {
            crate::synthetic::look_at(
                Vec3::new(x, 0.0, -depth),
                Vec3::new(x, 0.0, 0.0),
                size as u32,
                size as u32,
                focal,
            )
        };
        let target_camera = camera(0.0);
        let support_camera = camera(shift_pixels * depth / focal);
        // The support's colour encodes its column so a copy reveals where it came from.
        let rgb: Vec<f32> = (0..size * size)
            .flat_map(|p| [(p % size) as f32 / size as f32, 0.0, 0.0])
            .collect();
        let mut mask = vec![1.0; size * size];
        mask[3 * size + 4] = 0.0;
        Example {
            input: HarmonizerInput {
                context: vec![
                    ContextView {
                        camera: target_camera.clone(),
                        rgb: vec![0.9; size * size * 3],
                        static_mask: mask.clone(),
                    },
                    ContextView {
                        camera: support_camera,
                        rgb,
                        static_mask: vec![1.0; size * size],
                    },
                ],
                queries: vec![target_camera],
            },
            target_rgb: vec![0.0; size * size * 3],
            hidden: mask.iter().map(|m| 1.0 - m).collect(),
            depths: Some(vec![vec![depth; size * size]; 2]),
            scene: "plane".into(),
        }
    }

    #[test]
    fn reprojection_copies_the_pixel_that_sees_the_same_point() {
        let example = plane_example(2.0);
        let out = nearest_view_fill(&example);
        let p = 3 * 8 + 4;
        // look_at's image x axis runs along −world x or +world x; either way the copied
        // column is 2 pixels away from column 4, not column 4 itself.
        let column = (out[p * 3] * 8.0).round() as i32;
        assert_eq!((column - 4).abs(), 2, "copied column {column}");
        assert_eq!(out[0], 0.9, "visible pixels are kept");
    }

    #[test]
    fn without_depth_the_same_position_is_copied_and_the_mean_fills_the_rest() {
        let mut example = plane_example(2.0);
        example.depths = None;
        let p = 3 * 8 + 4;
        assert_eq!(nearest_view_fill(&example)[p * 3], 4.0 / 8.0);
        example.input.context[1].static_mask[p] = 0.0;
        assert!((nearest_view_fill(&example)[p * 3] - 0.9).abs() < 1e-6);
        assert!((mean_fill(&example)[p * 3] - 0.9).abs() < 1e-6);
    }
}
