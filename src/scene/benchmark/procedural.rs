//! The procedural benchmark scene: textured objects on a textured ground disc inside a textured
//! cylindrical backdrop, all made of flat or round Gaussians, with texture frequencies from
//! coarse checks to fine stripes so both low and high frequencies are tested.
//!
//! World axes as in [`crate::synthetic`]: +y points down (cameras look slightly down onto the
//! ground at y = 1).

use crate::camera::Camera;
use crate::gaussians::{GaussianData, sh_coeff_count};
use crate::render::sh::SH_C0;
use crate::synthetic::look_at;
use glam::{Quat, Vec3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// Height of the ground plane (world y; +y is down).
const GROUND_Y: f32 = 1.0;
/// Radius of the ground disc.
const GROUND_RADIUS: f32 = 3.0;
/// Radius of the backdrop cylinder (just outside the ground).
const BACKDROP_RADIUS: f32 = 3.3;
/// Top of the backdrop (world y).
const BACKDROP_TOP: f32 = -1.6;
/// Radius of the camera circle.
const CAMERA_RADIUS: f32 = 2.7;
/// Camera height (world y; negative is above the ground).
const CAMERA_Y: f32 = -0.6;
/// The point all cameras look at.
const LOOK_AT: Vec3 = Vec3::new(0.0, 0.6, 0.0);
/// Focal length as a fraction of the image width (about 75° horizontal field of view).
const FOCAL_PER_WIDTH: f32 = 0.65;

/// Appends one Gaussian.
struct Builder {
    data: GaussianData,
}

impl Builder {
    fn new() -> Self {
        Self {
            data: GaussianData {
                means: vec![],
                log_scales: vec![],
                quats: vec![],
                sh_coeffs: vec![],
                opacity_logits: vec![],
                sh_degree: 0,
            },
        }
    }

    fn push(&mut self, position: Vec3, scale: Vec3, rotation: Quat, rgb: Vec3, opacity: f32) {
        let d = &mut self.data;
        d.means.extend(position.to_array());
        d.log_scales.extend(scale.to_array().map(f32::ln));
        d.quats
            .extend([rotation.w, rotation.x, rotation.y, rotation.z]);
        let dc = (rgb.clamp(Vec3::ZERO, Vec3::ONE) - Vec3::splat(0.5)) / SH_C0 as f32;
        d.sh_coeffs.extend(dc.to_array());
        d.sh_coeffs
            .extend(std::iter::repeat_n(0.0, (sh_coeff_count(0) - 1) * 3));
        d.opacity_logits.push((opacity / (1.0 - opacity)).ln());
    }
}

/// Smooth pseudo-random value in [0,1] (sum of incommensurate sines; deterministic).
fn wobble(x: f32, y: f32) -> f32 {
    0.5 + 0.25 * (1.7 * x + 0.3 * y).sin() * (1.3 * y - 0.9 * x).cos()
        + 0.25 * (5.1 * x + 3.7 * y).sin() * (4.3 * y + 2.9 * x).sin()
}

/// The scene's Gaussians (SH degree 0, about 14k).
pub fn scene_gaussians(seed: u64) -> GaussianData {
    let mut rng = StdRng::seed_from_u64(seed);
    let mut b = Builder::new();
    // Ground: coarse checker × a fine stripe pattern × smooth variation.
    let cells = 64;
    let spacing = 2.0 * GROUND_RADIUS / cells as f32;
    for i in 0..cells {
        for j in 0..cells {
            let x = (i as f32 + 0.5) * spacing - GROUND_RADIUS;
            let z = (j as f32 + 0.5) * spacing - GROUND_RADIUS;
            if x * x + z * z > GROUND_RADIUS * GROUND_RADIUS {
                continue;
            }
            let checker = ((i / 8 + j / 8) % 2) as f32;
            let stripes = 0.85 + 0.15 * (x * 9.0).sin().signum();
            let tone = wobble(x, z);
            let rgb = Vec3::new(
                0.35 + 0.35 * checker,
                0.3 + 0.2 * tone,
                0.18 + 0.1 * checker,
            ) * stripes;
            b.push(
                Vec3::new(x, GROUND_Y, z),
                Vec3::new(0.6 * spacing, 0.01, 0.6 * spacing),
                Quat::IDENTITY,
                rgb,
                0.97,
            );
        }
    }
    // Backdrop: a cylinder of flat Gaussians facing the centre; vertical stripes whose
    // frequency changes around the circle, horizontal bands and smooth colour variation.
    let around = 180;
    let rows = 34;
    let row_step = (GROUND_Y - BACKDROP_TOP) / rows as f32;
    let arc_step = std::f32::consts::TAU * BACKDROP_RADIUS / around as f32;
    for a in 0..around {
        let angle = a as f32 / around as f32 * std::f32::consts::TAU;
        let (sin, cos) = angle.sin_cos();
        // Local z (the flat axis) points along the radius.
        let rotation = Quat::from_rotation_y(std::f32::consts::FRAC_PI_2 - angle);
        let frequency = 2.0 + 6.0 * (0.5 + 0.5 * (2.0 * angle).sin());
        for r in 0..rows {
            let y = BACKDROP_TOP + (r as f32 + 0.5) * row_step;
            let stripe = 0.5 + 0.5 * (angle * frequency * 6.0).sin();
            let band = if (r / 5) % 2 == 0 { 1.0 } else { 0.75 };
            let tone = wobble(3.0 * angle, y);
            let rgb = Vec3::new(
                0.2 + 0.5 * stripe * tone,
                0.35 + 0.3 * tone,
                0.55 - 0.25 * stripe,
            ) * band;
            b.push(
                Vec3::new(BACKDROP_RADIUS * cos, y, BACKDROP_RADIUS * sin),
                Vec3::new(0.65 * arc_step, 0.65 * row_step, 0.01),
                rotation,
                rgb,
                0.98,
            );
        }
    }
    // Objects: textured spheres of different sizes and stripe frequencies.
    let objects = [
        (
            Vec3::new(-0.9, 0.7, 0.3),
            0.3,
            Vec3::new(0.9, 0.25, 0.15),
            4.0,
        ),
        (
            Vec3::new(0.8, 0.75, -0.4),
            0.25,
            Vec3::new(0.2, 0.45, 0.9),
            10.0,
        ),
        (
            Vec3::new(0.15, 0.6, 0.9),
            0.4,
            Vec3::new(0.95, 0.85, 0.25),
            3.0,
        ),
        (
            Vec3::new(0.2, 0.8, -1.2),
            0.2,
            Vec3::new(0.85, 0.85, 0.85),
            12.0,
        ),
        (
            Vec3::new(-0.5, 0.82, -0.7),
            0.18,
            Vec3::new(0.3, 0.8, 0.35),
            7.0,
        ),
    ];
    for (centre, radius, colour, frequency) in objects {
        for _ in 0..900 {
            let dir = Vec3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            )
            .normalize_or_zero();
            let shade = 0.7 + 0.3 * (-dir.y);
            let stripe = if (dir.x * frequency + dir.z * 0.5 * frequency).sin() > 0.0 {
                1.0
            } else {
                0.55
            };
            let p = centre + dir * radius * rng.random_range(0.93f32..1.0);
            b.push(
                p,
                Vec3::splat(radius * 0.07),
                Quat::IDENTITY,
                colour * shade * stripe,
                0.92,
            );
        }
    }
    b.data
}

/// Training cameras on a circle (slight height and radius variation) and test cameras between
/// them, `width × height` pixels.
pub fn cameras(train: usize, test: usize, width: u32, height: u32) -> (Vec<Camera>, Vec<Camera>) {
    let camera = |angle: f32, radius_factor: f32, lift: f32| {
        let eye = Vec3::new(
            CAMERA_RADIUS * radius_factor * angle.cos(),
            CAMERA_Y + lift,
            CAMERA_RADIUS * radius_factor * angle.sin(),
        );
        look_at(eye, LOOK_AT, width, height, FOCAL_PER_WIDTH * width as f32)
    };
    let train_cams = (0..train)
        .map(|i| {
            let angle = i as f32 / train as f32 * std::f32::consts::TAU;
            camera(
                angle,
                1.0 + 0.06 * (3.0 * angle).sin(),
                0.2 * (2.0 * angle).cos(),
            )
        })
        .collect();
    let test_cams = (0..test)
        .map(|i| {
            let angle = (i as f32 + 0.37) / test as f32 * std::f32::consts::TAU;
            camera(angle, 0.95, 0.1)
        })
        .collect();
    (train_cams, test_cams)
}

/// Sparse points standing in for structure-from-motion (which would find points on the
/// textured surfaces): every `SPARSE_POINT_STRIDE`-th Gaussian centre of the clean scene,
/// jittered by N(0, `SPARSE_POINT_JITTER`²) per axis, with its colour.
pub fn sparse_points(seed: u64) -> crate::scene::PointCloud {
    let data = scene_gaussians(seed);
    let mut rng = StdRng::seed_from_u64(seed ^ 0x5FA_C0DE);
    let mut normal = || crate::random::standard_normal(&mut rng);
    let k = sh_coeff_count(data.sh_degree) * 3;
    let mut cloud = crate::scene::PointCloud::default();
    for i in (0..data.len()).step_by(SPARSE_POINT_STRIDE) {
        let p = [0, 1, 2].map(|a| data.means[i * 3 + a] + SPARSE_POINT_JITTER * normal());
        let rgb =
            [0, 1, 2].map(|c| (data.sh_coeffs[i * k + c] * SH_C0 as f32 + 0.5).clamp(0.0, 1.0));
        cloud.positions.push(p);
        cloud.colors.push(rgb);
    }
    cloud
}

/// Keep every this-many-th Gaussian centre as a sparse point (≈ 3 500 points).
const SPARSE_POINT_STRIDE: usize = 4;
/// Standard deviation of the point jitter, world units (SfM triangulation noise; the scene is
/// about 6.6 units across).
const SPARSE_POINT_JITTER: f32 = 0.01;
