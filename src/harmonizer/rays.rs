//! Camera tokens of the harmonizer (method.md §4.1): joint pose normalisation of a view group,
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

/// Raw tokens of one view: `[T][12·p²]` row-major, tokens in (patch-row, patch-col) order, each
/// token's values in (row-in-patch, col-in-patch, channel) order with the channel fastest.
/// Channels: o (3), d (3), o×d (3), colour 2·I − 1 (3; zeros for query views, `rgb = None`).
/// `rgb` is `[S][S][3]` in [0,1]; `camera` is at S×S.
pub fn view_tokens(
    camera: &Camera,
    pose: (Mat3, Vec3),
    rgb: Option<&[f32]>,
    size: usize,
    patch: usize,
) -> Vec<f32> {
    let (rotation, origin) = pose;
    let per_side = size / patch;
    let token_len = 12 * patch * patch;
    let mut out = vec![0.0f32; per_side * per_side * token_len];
    for py in 0..per_side {
        for px in 0..per_side {
            let token = (py * per_side + px) * token_len;
            for dy in 0..patch {
                for dx in 0..patch {
                    let (u, v) = (px * patch + dx, py * patch + dy);
                    let local = Vec3::new(
                        (u as f32 + 0.5 - camera.cx) / camera.fx,
                        (v as f32 + 0.5 - camera.cy) / camera.fy,
                        1.0,
                    );
                    let d = (rotation * local).normalize();
                    let m = origin.cross(d);
                    let at = token + (dy * patch + dx) * 12;
                    out[at..at + 3].copy_from_slice(&origin.to_array());
                    out[at + 3..at + 6].copy_from_slice(&d.to_array());
                    out[at + 6..at + 9].copy_from_slice(&m.to_array());
                    if let Some(rgb) = rgb {
                        let p = (v * size + u) * 3;
                        for c in 0..3 {
                            out[at + 9 + c] = 2.0 * rgb[p + c] - 1.0;
                        }
                    }
                }
            }
        }
    }
    out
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
}
