//! Procedural scenes that need no download: the built-in demo scene and random test scenes.

use crate::camera::Camera;
use crate::gaussians::{GaussianData, sh_coeff_count};
use crate::render::sh::SH_C0;
use glam::{Mat3, Vec3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// A camera at `eye` looking at `target` (world +y is "up" on screen, i.e. image y points along
/// world −y), with square pixels of focal `focal` px and the principal point at the centre.
pub fn look_at(eye: Vec3, target: Vec3, width: u32, height: u32, focal: f32) -> Camera {
    let forward = (target - eye).normalize();
    let up_hint = if forward.y.abs() > 0.99 {
        Vec3::Z
    } else {
        Vec3::Y
    };
    let right = forward.cross(up_hint).normalize();
    let down = forward.cross(right);
    // Rows of world-to-camera are the camera axes in world coordinates.
    let rotation = Mat3::from_cols(right, down, forward).transpose();
    Camera {
        width,
        height,
        fx: focal,
        fy: focal,
        cx: width as f32 / 2.0,
        cy: height as f32 / 2.0,
        rotation,
        translation: -(rotation * eye),
    }
}

/// `n` random Gaussians roughly in front of a camera at the origin looking down +z
/// (depth 2…8, sizes 0.02…0.6, random rotations, SH of `sh_degree`), for tests and benches.
pub fn random_gaussians(n: usize, sh_degree: u32, seed: u64) -> GaussianData {
    let mut rng = StdRng::seed_from_u64(seed);
    let k = sh_coeff_count(sh_degree);
    let mut data = GaussianData::with_capacity(n, sh_degree);
    for _ in 0..n {
        let z: f32 = rng.random_range(2.0..8.0);
        data.means.extend([
            rng.random_range(-0.6..0.6) * z,
            rng.random_range(-0.45..0.45) * z,
            z,
        ]);
        for _ in 0..3 {
            data.log_scales.push(rng.random_range(-4.0f32..-0.5));
        }
        for _ in 0..4 {
            data.quats.push(rng.random_range(-1.0f32..1.0));
        }
        for j in 0..k * 3 {
            let spread = if j < 3 { 1.2 } else { 0.3 };
            data.sh_coeffs.push(rng.random_range(-spread..spread));
        }
        data.opacity_logits.push(rng.random_range(-2.0f32..3.0));
    }
    data
}

/// The built-in demo scene: a textured ground disc, three coloured blobs and a ring of small
/// Gaussians, about `2_000 + 12·detail²` Gaussians, SH degree 1. Returns the Gaussians and
/// `num_views` cameras on a circle around the scene (`width × height`).
pub fn builtin_scene(
    num_views: usize,
    width: u32,
    height: u32,
    seed: u64,
) -> (GaussianData, Vec<Camera>) {
    let mut rng = StdRng::seed_from_u64(seed);
    let degree = 1;
    let k = sh_coeff_count(degree);
    let mut data = GaussianData {
        means: vec![],
        log_scales: vec![],
        quats: vec![],
        sh_coeffs: vec![],
        opacity_logits: vec![],
        sh_degree: degree,
    };
    let push = |data: &mut GaussianData, p: Vec3, scale: Vec3, rgb: Vec3, opacity: f32| {
        data.means.extend(p.to_array());
        data.log_scales.extend(scale.to_array().map(f32::ln));
        data.quats.extend([1.0, 0.0, 0.0, 0.0]);
        let dc = (rgb - Vec3::splat(0.5)) / SH_C0 as f32;
        data.sh_coeffs.extend(dc.to_array());
        data.sh_coeffs.extend(std::iter::repeat_n(0.0, (k - 1) * 3));
        data.opacity_logits.push((opacity / (1.0 - opacity)).ln());
    };
    // Ground: checkerboard disc of flat Gaussians at y = 1 (below the objects; +y is down).
    let cells = 40;
    for i in 0..cells {
        for j in 0..cells {
            let x = (i as f32 / (cells - 1) as f32 - 0.5) * 4.0;
            let z = (j as f32 / (cells - 1) as f32 - 0.5) * 4.0;
            if x * x + z * z > 4.0 {
                continue;
            }
            let checker = ((i / 4 + j / 4) % 2) as f32;
            let rgb = Vec3::new(0.25 + 0.5 * checker, 0.3 + 0.3 * checker, 0.2);
            push(
                &mut data,
                Vec3::new(x, 1.0, z),
                Vec3::new(0.06, 0.01, 0.06),
                rgb,
                0.95,
            );
        }
    }
    // Three blobs made of many small Gaussians (spheres of different colours and sizes).
    let blobs = [
        (Vec3::new(-0.8, 0.5, 0.2), 0.45, Vec3::new(0.9, 0.2, 0.15)),
        (Vec3::new(0.7, 0.6, -0.3), 0.35, Vec3::new(0.15, 0.4, 0.9)),
        (Vec3::new(0.1, 0.3, 0.8), 0.6, Vec3::new(0.95, 0.85, 0.2)),
    ];
    for (centre, radius, colour) in blobs {
        for _ in 0..400 {
            let dir = Vec3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            )
            .normalize_or_zero();
            let shade = 0.75 + 0.25 * (-dir.y);
            let stripe = if (dir.x * 6.0).sin() > 0.0 { 1.0 } else { 0.7 };
            let p = centre + dir * radius * rng.random_range(0.9f32..1.0);
            push(
                &mut data,
                p,
                Vec3::splat(radius * 0.12),
                colour * shade * stripe,
                0.9,
            );
        }
    }
    let cameras = (0..num_views)
        .map(|v| {
            let angle = v as f32 / num_views as f32 * std::f32::consts::TAU;
            let eye = Vec3::new(3.8 * angle.cos(), -1.4, 3.8 * angle.sin());
            look_at(
                eye,
                Vec3::new(0.0, 0.5, 0.0),
                width,
                height,
                0.9 * width as f32,
            )
        })
        .collect();
    (data, cameras)
}

/// `n` deterministic pseudo-random values in [0, 1) from `seed` (xorshift64): cheap textured
/// inputs for timings and tests, the same on every machine.
pub fn noise(n: usize, seed: u64) -> Vec<f32> {
    let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    (0..n)
        .map(|_| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 40) as f32 / (1u64 << 24) as f32
        })
        .collect()
}
