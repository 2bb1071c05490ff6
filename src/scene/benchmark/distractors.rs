//! Transient distractors composited into training images: textured blobs, superellipses,
//! upright "person-like" shapes and thin occluders, with soft (anti-aliased) edges.
//!
//! Shapes are drawn as a coverage function `alpha(x, y) ∈ [0,1]` in pixel units and composited
//! over the image as `I ← (1 − α)·I + α·T` with a texture `T`. The union of the alphas is the
//! ground-truth distractor mask (1 = distractor, the complement of the static mask S).

use rand::Rng;
use rand::rngs::StdRng;

/// Width of the soft edge, pixels: alpha ramps from 1 to 0 over this distance across a shape
/// boundary (about the blur of a real photo's object edge at these sizes).
const EDGE_SOFTNESS_PX: f32 = 1.5;
/// Most shapes added to one view while its coverage is below target.
const MAX_SHAPES_PER_VIEW: usize = 60;
/// A view's coverage target is the requested fraction × a uniform factor in this range, so
/// views differ as in real captures while the mean stays on target.
const COVERAGE_SPREAD: (f32, f32) = (0.6, 1.4);
/// Pixels with alpha above this count as distractor in the ground-truth mask.
pub const MASK_ALPHA_THRESHOLD: f32 = 0.5;

/// An `[H][W][3]` image in [0,1] on the host.
#[derive(Clone, Debug, PartialEq)]
pub struct HostImage {
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// Row-major RGB values.
    pub rgb: Vec<f32>,
}

impl HostImage {
    /// Bilinear sample at pixel coordinates (`x` right, `y` down; pixel centres at `i + 0.5`),
    /// clamped at the border.
    pub fn sample(&self, x: f32, y: f32) -> [f32; 3] {
        let fx = (x - 0.5).clamp(0.0, (self.width - 1) as f32);
        let fy = (y - 0.5).clamp(0.0, (self.height - 1) as f32);
        let (x0, y0) = (fx.floor() as usize, fy.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(self.width - 1), (y0 + 1).min(self.height - 1));
        let (tx, ty) = (fx - x0 as f32, fy - y0 as f32);
        let px = |x: usize, y: usize, c: usize| self.rgb[(y * self.width + x) * 3 + c];
        std::array::from_fn(|c| {
            let top = px(x0, y0, c) * (1.0 - tx) + px(x1, y0, c) * tx;
            let bottom = px(x0, y1, c) * (1.0 - tx) + px(x1, y1, c) * tx;
            top * (1.0 - ty) + bottom * ty
        })
    }
}

/// Where distractor textures come from.
#[derive(Clone, Debug)]
pub enum TextureSource {
    /// Crops of real photos (downscaled), e.g. `../shared/data/sacre_coeur/images`.
    Photos(Vec<HostImage>),
    /// Procedural textures: stripes and value noise in random colours.
    Procedural,
}

/// The kinds of shapes (docs/method.md §4.5 lists the same families for the harmonizer's masks).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ShapeKind {
    /// A round blob with a wavy boundary.
    Blob,
    /// `|x/a|^n + |y/b|^n ≤ 1`, rotated, n from pinched to boxy.
    Superellipse,
    /// Head, torso and two legs, upright, standing low in the frame.
    Person,
    /// A long thin bar (pole, cable, branch), rotated.
    Thin,
}

/// One shape in pixel coordinates.
#[derive(Clone, Debug)]
struct Shape {
    kind: ShapeKind,
    /// Centre, pixels.
    centre: (f32, f32),
    /// Size, pixels (half-extents; meaning depends on `kind`).
    size: (f32, f32),
    /// Rotation, radians.
    angle: f32,
    /// Superellipse exponent, or the blob's wobble amplitude.
    shape_param: f32,
    /// Blob boundary phases.
    phases: [f32; 3],
}

/// Signed distance-like value (pixels, negative inside) of a point to the shape's boundary.
fn signed_distance(shape: &Shape, x: f32, y: f32) -> f32 {
    let (dx, dy) = (x - shape.centre.0, y - shape.centre.1);
    let (s, c) = shape.angle.sin_cos();
    let (u, v) = (c * dx + s * dy, -s * dx + c * dy);
    match shape.kind {
        ShapeKind::Blob => {
            let r = (u * u + v * v).sqrt();
            let theta = v.atan2(u);
            let [p0, p1, p2] = shape.phases;
            let wobble = 1.0
                + shape.shape_param
                    * (0.5 * (3.0 * theta + p0).sin()
                        + 0.3 * (5.0 * theta + p1).sin()
                        + 0.2 * (2.0 * theta + p2).sin());
            r - shape.size.0 * wobble
        }
        ShapeKind::Superellipse => {
            let n = shape.shape_param;
            let (a, b) = shape.size;
            let level = ((u / a).abs().powf(n) + (v / b).abs().powf(n)).powf(1.0 / n);
            // Scale the level set to pixels with the mean radius.
            (level - 1.0) * a.min(b)
        }
        ShapeKind::Thin => {
            let (half_length, half_width) = shape.size;
            let outside_u = u.abs() - half_length;
            let outside_v = v.abs() - half_width;
            outside_u.max(0.0).hypot(outside_v.max(0.0)) + outside_u.max(outside_v).min(0.0)
        }
        ShapeKind::Person => {
            // Upright: no rotation; `size.1` is half the height, `centre` the body centre.
            let (dx, dy) = (x - shape.centre.0, y - shape.centre.1);
            let h = shape.size.1;
            let w = shape.size.0;
            let head = ((dx).hypot(dy + 0.75 * h)) - 0.16 * h;
            let torso = rounded_box(dx, dy + 0.2 * h, w, 0.38 * h, 0.3 * w);
            let leg =
                |offset: f32| rounded_box(dx - offset, dy - 0.6 * h, 0.28 * w, 0.4 * h, 0.1 * w);
            head.min(torso).min(leg(-0.45 * w)).min(leg(0.45 * w))
        }
    }
}

/// Distance to a box of half-size (hx, hy) with corner radius r, centred at the origin.
fn rounded_box(x: f32, y: f32, hx: f32, hy: f32, r: f32) -> f32 {
    let qx = x.abs() - hx + r;
    let qy = y.abs() - hy + r;
    qx.max(0.0).hypot(qy.max(0.0)) + qx.max(qy).min(0.0) - r
}

fn alpha_of(distance: f32) -> f32 {
    (0.5 - distance / EDGE_SOFTNESS_PX).clamp(0.0, 1.0)
}

/// A random shape whose area is roughly `area` px² in a `width × height` image.
fn random_shape(rng: &mut StdRng, width: f32, height: f32, area: f32) -> Shape {
    let kind = match rng.random_range(0..10) {
        0..=2 => ShapeKind::Blob,
        3..=5 => ShapeKind::Superellipse,
        6..=7 => ShapeKind::Person,
        _ => ShapeKind::Thin,
    };
    let centre = (rng.random_range(0.0..width), rng.random_range(0.0..height));
    let angle = rng.random_range(0.0..std::f32::consts::PI);
    let phases = std::array::from_fn(|_| rng.random_range(0.0..std::f32::consts::TAU));
    match kind {
        ShapeKind::Blob => Shape {
            kind,
            centre,
            size: ((area / std::f32::consts::PI).sqrt(), 0.0),
            angle,
            shape_param: rng.random_range(0.05..0.3),
            phases,
        },
        ShapeKind::Superellipse => {
            let aspect: f32 = rng.random_range(0.4..2.5);
            let a = (area / (3.2 * aspect)).sqrt();
            Shape {
                kind,
                centre,
                size: (a, a * aspect),
                angle,
                shape_param: rng.random_range(0.8..4.0),
                phases,
            }
        }
        ShapeKind::Person => {
            // Area of the silhouette ≈ 0.55 · (2w)·(2h) with w ≈ 0.3 h.
            let h = (area / (0.55 * 4.0 * 0.3)).sqrt();
            let y = rng.random_range(0.45 * height..height);
            Shape {
                kind,
                centre: (centre.0, y),
                size: (0.3 * h, h),
                angle: 0.0,
                shape_param: 0.0,
                phases,
            }
        }
        ShapeKind::Thin => {
            let half_width = rng.random_range(1.0..3.5);
            let half_length = (area / (4.0 * half_width)).min(0.9 * width.max(height));
            Shape {
                kind,
                centre,
                size: (half_length, half_width),
                angle,
                shape_param: 0.0,
                phases,
            }
        }
    }
}

/// A texture lookup for one shape.
enum Texture<'a> {
    Crop {
        photo: &'a HostImage,
        offset: (f32, f32),
        scale: f32,
        gain: [f32; 3],
    },
    Stripes {
        base: [f32; 3],
        other: [f32; 3],
        frequency: f32,
        angle: f32,
        noise_seed: u32,
    },
}

impl Texture<'_> {
    fn at(&self, x: f32, y: f32) -> [f32; 3] {
        match self {
            Texture::Crop {
                photo,
                offset,
                scale,
                gain,
            } => {
                let c = photo.sample(offset.0 + x * scale, offset.1 + y * scale);
                std::array::from_fn(|k| (c[k] * gain[k]).clamp(0.0, 1.0))
            }
            Texture::Stripes {
                base,
                other,
                frequency,
                angle,
                noise_seed,
            } => {
                let (s, c) = angle.sin_cos();
                let t = 0.5 + 0.5 * ((c * x + s * y) * frequency).sin();
                let n = value_noise(x * 0.15, y * 0.15, *noise_seed);
                std::array::from_fn(|k| {
                    ((base[k] * (1.0 - t) + other[k] * t) * (0.75 + 0.5 * n)).clamp(0.0, 1.0)
                })
            }
        }
    }
}

fn random_texture<'a>(rng: &mut StdRng, source: &'a TextureSource) -> Texture<'a> {
    let colour = |rng: &mut StdRng| -> [f32; 3] { std::array::from_fn(|_| rng.random()) };
    match source {
        TextureSource::Photos(photos) if !photos.is_empty() => {
            let photo = &photos[rng.random_range(0..photos.len())];
            Texture::Crop {
                photo,
                offset: (
                    rng.random_range(0.0..photo.width as f32),
                    rng.random_range(0.0..photo.height as f32),
                ),
                scale: rng.random_range(0.5..1.5),
                gain: std::array::from_fn(|_| rng.random_range(0.7..1.3)),
            }
        }
        _ => Texture::Stripes {
            base: colour(rng),
            other: colour(rng),
            frequency: rng.random_range(0.1..1.2),
            angle: rng.random_range(0.0..std::f32::consts::PI),
            noise_seed: rng.random(),
        },
    }
}

/// Smooth value noise in [0,1] on the integer lattice.
fn value_noise(x: f32, y: f32, seed: u32) -> f32 {
    let hash = |i: i32, j: i32| -> f32 {
        let mut h = (i as u32).wrapping_mul(0x8da6_b343)
            ^ (j as u32).wrapping_mul(0xd816_3841)
            ^ seed.wrapping_mul(0xcb1a_b31f);
        h ^= h >> 13;
        h = h.wrapping_mul(0x5bd1_e995);
        h ^= h >> 15;
        (h & 0xffff) as f32 / 65535.0
    };
    let (i, j) = (x.floor() as i32, y.floor() as i32);
    let (tx, ty) = (x - x.floor(), y - y.floor());
    let (sx, sy) = (tx * tx * (3.0 - 2.0 * tx), ty * ty * (3.0 - 2.0 * ty));
    let top = hash(i, j) * (1.0 - sx) + hash(i + 1, j) * sx;
    let bottom = hash(i, j + 1) * (1.0 - sx) + hash(i + 1, j + 1) * sx;
    top * (1.0 - sy) + bottom * sy
}

/// Composites random distractors into `image` until about `fraction × COVERAGE_SPREAD` of its
/// pixels are covered. Returns the distractor alpha `[H][W]` (1 = distractor).
pub fn add_distractors(
    image: &mut HostImage,
    fraction: f32,
    textures: &TextureSource,
    rng: &mut StdRng,
) -> Vec<f32> {
    let (w, h) = (image.width, image.height);
    let mut alpha = vec![0.0f32; w * h];
    if fraction <= 0.0 {
        return alpha;
    }
    let target = (fraction * rng.random_range(COVERAGE_SPREAD.0..COVERAGE_SPREAD.1)).min(0.95);
    let pixels = (w * h) as f32;
    let mut covered = 0usize;
    for _ in 0..MAX_SHAPES_PER_VIEW {
        if covered as f32 >= target * pixels {
            break;
        }
        // Each shape covers a share of what is missing (2–6 shapes per view on average).
        let missing = target * pixels - covered as f32;
        let area = (missing * rng.random_range(0.3..0.7))
            .max(0.004 * pixels)
            .max(30.0);
        let shape = random_shape(rng, w as f32, h as f32, area);
        let texture = random_texture(rng, textures);
        for y in 0..h {
            for x in 0..w {
                let (px, py) = (x as f32 + 0.5, y as f32 + 0.5);
                let a = alpha_of(signed_distance(&shape, px, py));
                if a <= 0.0 {
                    continue;
                }
                let t = texture.at(px, py);
                let i = y * w + x;
                for (c, tc) in t.iter().enumerate() {
                    let v = &mut image.rgb[i * 3 + c];
                    *v = (1.0 - a) * *v + a * tc;
                }
                // Union of soft coverages: 1 − Π(1 − a_k), the weight of all shapes in the pixel.
                alpha[i] = alpha[i] + a - alpha[i] * a;
            }
        }
        covered = alpha.iter().filter(|&&a| a > MASK_ALPHA_THRESHOLD).count();
    }
    alpha
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn grey(w: usize, h: usize) -> HostImage {
        HostImage {
            width: w,
            height: h,
            rgb: vec![0.5; w * h * 3],
        }
    }

    #[test]
    fn coverage_follows_the_requested_fraction() {
        for fraction in [0.05f32, 0.15, 0.3] {
            let mut total = 0.0;
            for seed in 0..12 {
                let mut image = grey(96, 72);
                let mut rng = StdRng::seed_from_u64(seed);
                let alpha =
                    add_distractors(&mut image, fraction, &TextureSource::Procedural, &mut rng);
                total += alpha.iter().filter(|&&a| a > MASK_ALPHA_THRESHOLD).count() as f32
                    / alpha.len() as f32;
            }
            let mean = total / 12.0;
            assert!(
                (mean - fraction).abs() < 0.5 * fraction,
                "asked {fraction}, got {mean}"
            );
        }
    }

    #[test]
    fn pixels_outside_the_mask_are_untouched() {
        let mut image = grey(64, 48);
        let mut rng = StdRng::seed_from_u64(3);
        let alpha = add_distractors(&mut image, 0.2, &TextureSource::Procedural, &mut rng);
        for (i, &a) in alpha.iter().enumerate() {
            if a == 0.0 {
                assert_eq!(&image.rgb[i * 3..i * 3 + 3], &[0.5, 0.5, 0.5]);
            }
        }
        assert!(alpha.iter().any(|&a| a > 0.0 && a < 1.0), "edges are soft");
    }
}
