//! Camera tokens of the harmonizer (docs/method.md §4.1): joint pose normalisation of a view group,
//! per-pixel Plücker rays (o, d, o×d) and colour, patchified into raw tokens.

use crate::camera::Camera;
use glam::{Mat3, Vec3};

/// Camera-to-world rotations and centres of `cameras`, normalised jointly: the mean camera
/// becomes the origin with the mean forward axis as +z, and centres are scaled into [−1, 1].
pub fn normalised_poses(cameras: &[&Camera]) -> Vec<(Mat3, Vec3)> {
    let c2w: Vec<(Mat3, Vec3)> = cameras
        .iter()
        .map(|c| (c.rotation.transpose(), c.center()))
        .collect();
    let n = c2w.len().max(1) as f32;
    let centre = c2w.iter().map(|(_, c)| *c).sum::<Vec3>() / n;
    let z = c2w
        .iter()
        .map(|(r, _)| r.col(2))
        .sum::<Vec3>()
        .normalize_or(Vec3::Z);
    let y = c2w.iter().map(|(r, _)| r.col(1)).sum::<Vec3>();
    let x = y.cross(z).normalize_or(Vec3::X);
    let y = z.cross(x).normalize_or(Vec3::Y);
    let frame = Mat3::from_cols(x, y, z); // world_from_mean_camera rotation
    let to_frame = frame.transpose();
    let moved: Vec<(Mat3, Vec3)> = c2w
        .iter()
        .map(|(r, c)| (to_frame * *r, to_frame * (*c - centre)))
        .collect();
    let scale = moved
        .iter()
        .map(|(_, c)| c.abs().max_element())
        .fold(0.0f32, f32::max);
    let scale = if scale > 1e-8 { scale } else { 1.0 };
    moved.into_iter().map(|(r, c)| (r, c / scale)).collect()
}

/// Channels of the pose part of a token pixel: o (3), d (3), o×d (3).
pub const RAY_CHANNELS: usize = 9;

/// Per-pixel Plücker rays of `camera` (at S×S) under the normalised `pose`: `[S·S][9]`
/// (o, d, o×d), pixel centres at +0.5.
pub fn ray_channels(camera: &Camera, pose: (Mat3, Vec3), size: usize) -> Vec<[f32; RAY_CHANNELS]> {
    let (rotation, origin) = pose;
    (0..size * size)
        .map(|p| {
            let (u, v) = (p % size, p / size);
            let local = Vec3::new(
                (u as f32 + 0.5 - camera.cx) / camera.fx,
                (v as f32 + 0.5 - camera.cy) / camera.fy,
                1.0,
            );
            let d = (rotation * local).normalize();
            let m = origin.cross(d);
            let mut out = [0.0f32; RAY_CHANNELS];
            out[..3].copy_from_slice(&origin.to_array());
            out[3..6].copy_from_slice(&d.to_array());
            out[6..].copy_from_slice(&m.to_array());
            out
        })
        .collect()
}

/// Patchifies a per-pixel map `[S][S][channels]` into raw tokens `[T][channels·p²]`: tokens in
/// (patch-row, patch-col) order, each token's values in (row-in-patch, col-in-patch, channel)
/// order with the channel fastest.
pub fn patchify(pixels: &[f32], size: usize, patch: usize, channels: usize) -> Vec<f32> {
    let per_side = size / patch;
    let token_len = channels * patch * patch;
    let mut out = vec![0.0f32; per_side * per_side * token_len];
    for py in 0..per_side {
        for px in 0..per_side {
            let token = (py * per_side + px) * token_len;
            for dy in 0..patch {
                for dx in 0..patch {
                    let (u, v) = (px * patch + dx, py * patch + dy);
                    let at = token + (dy * patch + dx) * channels;
                    let from = (v * size + u) * channels;
                    out[at..at + channels].copy_from_slice(&pixels[from..from + channels]);
                }
            }
        }
    }
    out
}

/// Mean of a per-pixel scalar map `[S][S]` over each patch: `[T]` in token order.
pub fn patch_means(values: &[f32], size: usize, patch: usize) -> Vec<f32> {
    let per_side = size / patch;
    (0..per_side * per_side)
        .map(|t| {
            let (py, px) = (t / per_side, t % per_side);
            let mut sum = 0.0f32;
            for dy in 0..patch {
                for dx in 0..patch {
                    sum += values[(py * patch + dy) * size + px * patch + dx];
                }
            }
            sum / (patch * patch) as f32
        })
        .collect()
}

/// Raw tokens of one view of the pure LaCT: `[T][12·p²]` ([`patchify`] order). Channels: o (3),
/// d (3), o×d (3), colour 2·I − 1 (3; zeros for query views, `rgb = None`). `rgb` is
/// `[S][S][3]` in [0,1]; `camera` is at S×S.
pub fn view_tokens(
    camera: &Camera,
    pose: (Mat3, Vec3),
    rgb: Option<&[f32]>,
    size: usize,
    patch: usize,
) -> Vec<f32> {
    const CHANNELS: usize = RAY_CHANNELS + 3;
    let rays = ray_channels(camera, pose, size);
    let mut pixels = vec![0.0f32; size * size * CHANNELS];
    for (p, ray) in rays.iter().enumerate() {
        let at = p * CHANNELS;
        pixels[at..at + RAY_CHANNELS].copy_from_slice(ray);
        if let Some(rgb) = rgb {
            for c in 0..3 {
                pixels[at + RAY_CHANNELS + c] = 2.0 * rgb[p * 3 + c] - 1.0;
            }
        }
    }
    patchify(&pixels, size, patch, CHANNELS)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::look_at;

    #[test]
    fn poses_are_centred_and_scaled() {
        let a = look_at(Vec3::new(3.0, 0.0, 0.0), Vec3::ZERO, 16, 16, 16.0);
        let b = look_at(Vec3::new(0.0, 0.0, 3.0), Vec3::ZERO, 16, 16, 16.0);
        let poses = normalised_poses(&[&a, &b]);
        let mean = (poses[0].1 + poses[1].1) / 2.0;
        assert!(mean.length() < 1e-5);
        let largest = poses
            .iter()
            .map(|(_, c)| c.abs().max_element())
            .fold(0.0, f32::max);
        assert!((largest - 1.0).abs() < 1e-5);
        for (r, _) in &poses {
            assert!((r.determinant() - 1.0).abs() < 1e-4);
        }
    }

    #[test]
    fn centre_ray_points_forward() {
        let cam = look_at(Vec3::new(0.0, 0.0, -2.0), Vec3::ZERO, 16, 16, 16.0);
        let tokens = view_tokens(&cam, (cam.rotation.transpose(), cam.center()), None, 16, 8);
        // Pixel (8,8) is the first pixel of token 3 (patch row 1, col 1); its ray ≈ +z.
        let at = 3 * 12 * 64;
        let d = Vec3::new(tokens[at + 3], tokens[at + 4], tokens[at + 5]);
        assert!((d - Vec3::Z).length() < 0.05, "{d}");
        assert!(
            tokens[at + 9..at + 12].iter().all(|&c| c == 0.0),
            "query colour is zero"
        );
    }

    #[test]
    fn patchify_orders_tokens_and_pixels_and_patch_means_average() {
        // 4×4 map, 2 channels (value = pixel index, −pixel index), 2×2 patches.
        let pixels: Vec<f32> = (0..16).flat_map(|p| [p as f32, -(p as f32)]).collect();
        let tokens = patchify(&pixels, 4, 2, 2);
        // Token 1 = patch row 0, col 1: pixels 2, 3, 6, 7.
        assert_eq!(
            &tokens[8..16],
            &[2.0, -2.0, 3.0, -3.0, 6.0, -6.0, 7.0, -7.0]
        );
        let scalar: Vec<f32> = (0..16).map(|p| p as f32).collect();
        assert_eq!(patch_means(&scalar, 4, 2), vec![2.5, 4.5, 10.5, 12.5]);
    }
}
