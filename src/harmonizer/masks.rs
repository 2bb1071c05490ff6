//! Random masks for harmonizer training (docs/method.md §4.5, the reference generator): 1–3
//! superellipse blobs with random area, aspect, exponent and angle, minus 1–2 holes with
//! probability 0.9, blurred with a 3-tap Gaussian (σ 0.6) and thresholded at 0.5.
//! Returned as a static mask `[S][S]` (1 = visible, 0 = hidden).

use rand::Rng;
use rand::rngs::StdRng;

/// Blob area segments (fractions of the image, before the per-step factor A).
const AREA_SEGMENTS: [(f64, f64); 4] = [
    (0.002, 0.004),
    (0.004, 0.008),
    (0.008, 0.015),
    (0.015, 0.03),
];
/// Aspect-ratio segments.
const ASPECT_SEGMENTS: [(f64, f64); 4] = [(0.5, 0.8), (0.8, 1.2), (1.2, 1.8), (1.8, 2.5)];
/// Range of the per-step area factor A.
const AREA_FACTOR: (f64, f64) = (2.5, 7.0);
/// Probability of cutting holes into the blobs.
const HOLE_PROBABILITY: f64 = 0.9;
/// 3-tap Gaussian (σ = 0.6) weights, normalised.
fn blur_weights() -> [f32; 3] {
    let side = (-1.0f32 / (2.0 * 0.36)).exp();
    let sum = 1.0 + 2.0 * side;
    [side / sum, 1.0 / sum, side / sum]
}

struct Superellipse {
    centre: (f64, f64),
    semi_axes: (f64, f64),
    exponent: f64,
    angle: f64,
}

impl Superellipse {
    fn contains(&self, x: f64, y: f64) -> bool {
        let (dx, dy) = (x - self.centre.0, y - self.centre.1);
        let (s, c) = self.angle.sin_cos();
        let (u, v) = (c * dx + s * dy, -s * dx + c * dy);
        (u / self.semi_axes.0).abs().powf(self.exponent)
            + (v / self.semi_axes.1).abs().powf(self.exponent)
            <= 1.0
    }
}

fn random_shape(
    rng: &mut StdRng,
    size: f64,
    area: f64,
    min_aspect: f64,
    exponent: (f64, f64),
    margin: bool,
) -> Superellipse {
    let (lo, hi) = ASPECT_SEGMENTS[rng.random_range(0..ASPECT_SEGMENTS.len())];
    let aspect = rng.random_range(lo..hi).max(min_aspect);
    let b = (area / (std::f64::consts::PI * aspect)).sqrt();
    let a = aspect * b;
    let pick = |rng: &mut StdRng, half: f64| {
        if margin && size > 2.0 * (half + 2.0) {
            rng.random_range(half + 2.0..size - half - 2.0)
        } else {
            rng.random_range(0.0..size)
        }
    };
    Superellipse {
        centre: (pick(rng, a), pick(rng, b)),
        semi_axes: (a, b),
        exponent: rng.random_range(exponent.0..exponent.1),
        angle: rng.random_range(0.0..std::f64::consts::PI),
    }
}

/// A random static mask of `size × size` pixels.
pub fn random_static_mask(size: usize, rng: &mut StdRng) -> Vec<f32> {
    let s = size as f64;
    let pixels = s * s;
    let factor = rng.random_range(AREA_FACTOR.0..AREA_FACTOR.1);
    let blobs: Vec<Superellipse> = (0..rng.random_range(1..=3))
        .map(|_| {
            let (lo, hi) = AREA_SEGMENTS[rng.random_range(0..AREA_SEGMENTS.len())];
            let area = rng.random_range(lo..hi).max(1e-4) * factor * pixels;
            random_shape(rng, s, area, 0.2, (1.8, 3.5), true)
        })
        .collect();
    let holes: Vec<Superellipse> = if rng.random_bool(HOLE_PROBABILITY) {
        let count = if rng.random_bool(0.8) { 1 } else { 2 };
        (0..count)
            .map(|_| {
                let (lo, hi) = AREA_SEGMENTS[rng.random_range(0..AREA_SEGMENTS.len())];
                let area = (0.5 * rng.random_range(lo..hi)).max(5e-5) * factor * pixels;
                random_shape(rng, s, area, 0.3, (2.0, 4.0), false)
            })
            .collect()
    } else {
        vec![]
    };
    let mut hidden = vec![0.0f32; size * size];
    for y in 0..size {
        for x in 0..size {
            let (px, py) = (x as f64 + 0.5, y as f64 + 0.5);
            let inside = blobs.iter().any(|b| b.contains(px, py))
                && !holes.iter().any(|h| h.contains(px, py));
            hidden[y * size + x] = if inside { 1.0 } else { 0.0 };
        }
    }
    // Separable 3-tap blur with reflect padding, then threshold.
    let w = blur_weights();
    let reflect = |i: isize| -> usize {
        if i < 0 {
            (-i) as usize
        } else if i as usize >= size {
            2 * size - 2 - i as usize
        } else {
            i as usize
        }
        .min(size - 1)
    };
    let mut rows = vec![0.0f32; size * size];
    for y in 0..size {
        for x in 0..size {
            rows[y * size + x] = (0..3)
                .map(|k| w[k] * hidden[y * size + reflect(x as isize + k as isize - 1)])
                .sum();
        }
    }
    let mut out = vec![0.0f32; size * size];
    for y in 0..size {
        for x in 0..size {
            let v: f32 = (0..3)
                .map(|k| w[k] * rows[reflect(y as isize + k as isize - 1) * size + x])
                .sum();
            out[y * size + x] = if v > 0.5 { 0.0 } else { 1.0 };
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn masks_hide_a_plausible_fraction() {
        let mut rng = StdRng::seed_from_u64(0);
        let mut total = 0.0;
        for _ in 0..50 {
            let m = random_static_mask(128, &mut rng);
            assert!(m.iter().all(|&v| v == 0.0 || v == 1.0));
            total += m.iter().filter(|&&v| v == 0.0).count() as f64 / m.len() as f64;
        }
        let mean = total / 50.0;
        // 1–3 blobs of 0.5–21 % each (area × factor 2.5–7), minus holes.
        assert!((0.02..0.35).contains(&mean), "mean hidden fraction {mean}");
    }
}
