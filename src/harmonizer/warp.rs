//! Depth-based warping of support views into a target's pixel grid, and the geometric prior
//! built from the warps (issue 15: the geometry-conditioned harmonizer).
//!
//! Every target pixel with a rendered depth is unprojected to a world point, projected into the
//! support, and sampled there bilinearly from the taps that pass two tests: the support's own
//! rendered depth agrees with the point's depth (within [`WARP_DEPTH_TOLERANCE`] relative; an
//! occluded point fails it), and the support's distractor mask is static there. A pixel whose
//! passing taps carry less than [`MIN_VALID_TAP_WEIGHT`] of the bilinear weight is flagged
//! invalid, never guessed. Shared by harmonizer training, the harmonisation event and the
//! baselines, so all three see the same evidence.
//!
//! Conventions: images `[H][W][3]` in [0,1] row-major, per-pixel maps `[H][W]`; depths are
//! camera-space z (OpenCV, +z forward) of the render (expected depth, 0 where nothing is hit).

use crate::camera::Camera;
use anyhow::{Result, bail};
use glam::Vec3;

/// Largest relative disagreement `|z_support − z_point| / z_point` for a support tap to see the
/// same surface. Expected depth is soft at silhouettes; 5 % keeps occluded surfaces out on the
/// procedural scenes (depth range ≈ 1.5–4) and matches the reprojection oracle's tolerance.
pub const WARP_DEPTH_TOLERANCE: f32 = 0.05;

/// Share of the bilinear weight that must come from passing taps for a warped pixel to be
/// valid (the rest is renormalised away).
pub const MIN_VALID_TAP_WEIGHT: f32 = 0.5;

/// Smallest camera-space depth a point may have to be projected (world units).
const MIN_PROJECTION_DEPTH: f32 = 1e-6;

/// One view with the geometry the fitted scene gives it.
#[derive(Clone, Copy, Debug)]
pub struct GeometryView<'a> {
    /// Name (for errors).
    pub name: &'a str,
    /// Camera; its size is the grid of every map below.
    pub camera: &'a Camera,
    /// `[H][W][3]` colour in [0,1] (the photo for supports).
    pub rgb: &'a [f32],
    /// `[H][W]` rendered camera-space depth (0 = nothing rendered).
    pub depth: &'a [f32],
    /// `[H][W]` static mask (1 = trusted, 0 = distractor).
    pub static_mask: &'a [f32],
}

impl GeometryView<'_> {
    /// Checks buffer sizes and values; errors name the view and field.
    pub fn validate(&self) -> Result<()> {
        let n = self.camera.num_pixels();
        let fields: [(&str, usize, &[f32]); 3] = [
            ("rgb", 3 * n, self.rgb),
            ("depth", n, self.depth),
            ("static_mask", n, self.static_mask),
        ];
        for (field, expected, values) in fields {
            if values.len() != expected {
                bail!(
                    "view {}: {field} has {} values, its {}x{} camera needs {expected}",
                    self.name,
                    values.len(),
                    self.camera.width,
                    self.camera.height
                );
            }
            if let Some(i) = values.iter().position(|v| !v.is_finite()) {
                bail!(
                    "view {}: {field} holds {} at index {i}",
                    self.name,
                    values[i]
                );
            }
        }
        if let Some(i) = self.depth.iter().position(|&z| z < 0.0) {
            bail!(
                "view {}: depth is negative ({}) at pixel {i}",
                self.name,
                self.depth[i]
            );
        }
        Ok(())
    }
}

/// A support warped into the target grid.
#[derive(Clone, Debug, PartialEq)]
pub struct Warp {
    /// `[H][W][3]` warped colour (0 where invalid).
    pub rgb: Vec<f32>,
    /// `[H][W]` 1 where the support sees the target's surface unmasked, else 0.
    pub valid: Vec<f32>,
}

impl Warp {
    /// Fraction of target pixels the warp covers.
    pub fn coverage(&self) -> f32 {
        self.valid.iter().sum::<f32>() / self.valid.len().max(1) as f32
    }
}

/// World point seen at pixel (`u`, `v`) (centre at +0.5) of `camera` with camera-space depth
/// `z`; `None` where nothing was rendered (`z ≤ 0`).
pub fn unproject(camera: &Camera, u: usize, v: usize, z: f32) -> Option<Vec3> {
    if !(z > 0.0 && z.is_finite()) {
        return None;
    }
    let in_camera = Vec3::new(
        (u as f32 + 0.5 - camera.cx) / camera.fx * z,
        (v as f32 + 0.5 - camera.cy) / camera.fy * z,
        z,
    );
    Some(camera.rotation.transpose() * (in_camera - camera.translation))
}

/// Warps `support` into the grid of `target` (its camera and rendered depth; `target.rgb` and
/// `target.static_mask` are not used). Errors name the view and field of a bad buffer.
pub fn warp_support(target: &GeometryView, support: &GeometryView) -> Result<Warp> {
    target.validate()?;
    support.validate()?;
    let (tw, th) = (target.camera.width as usize, target.camera.height as usize);
    let (sw, sh) = (
        support.camera.width as usize,
        support.camera.height as usize,
    );
    let mut rgb = vec![0.0f32; tw * th * 3];
    let mut valid = vec![0.0f32; tw * th];
    let cam = support.camera;
    for p in 0..tw * th {
        let Some(world) = unproject(target.camera, p % tw, p / tw, target.depth[p]) else {
            continue;
        };
        let local = cam.rotation * world + cam.translation;
        if local.z <= MIN_PROJECTION_DEPTH {
            continue;
        }
        // Continuous pixel coordinates with pixel centres at integers.
        let x = cam.fx * local.x / local.z + cam.cx - 0.5;
        let y = cam.fy * local.y / local.z + cam.cy - 0.5;
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = (x - x0, y - y0);
        let mut sum = [0.0f32; 3];
        let mut weight = 0.0f32;
        for (dx, dy, w) in [
            (0, 0, (1.0 - fx) * (1.0 - fy)),
            (1, 0, fx * (1.0 - fy)),
            (0, 1, (1.0 - fx) * fy),
            (1, 1, fx * fy),
        ] {
            let (tx, ty) = (x0 as i64 + dx, y0 as i64 + dy);
            if w <= 0.0 || tx < 0 || ty < 0 || tx >= sw as i64 || ty >= sh as i64 {
                continue;
            }
            let q = ty as usize * sw + tx as usize;
            let zs = support.depth[q];
            let agrees = zs > 0.0 && (zs - local.z).abs() <= WARP_DEPTH_TOLERANCE * local.z;
            if agrees && support.static_mask[q] >= 0.5 {
                for (c, s) in sum.iter_mut().enumerate() {
                    *s += w * support.rgb[q * 3 + c];
                }
                weight += w;
            }
        }
        if weight >= MIN_VALID_TAP_WEIGHT {
            valid[p] = 1.0;
            for c in 0..3 {
                rgb[p * 3 + c] = sum[c] / weight;
            }
        }
    }
    Ok(Warp { rgb, valid })
}

/// The geometric prior of a target: where at least one warp is valid, the mean of the valid
/// warps; elsewhere the target's render.
#[derive(Clone, Debug, PartialEq)]
pub struct Prior {
    /// `[H][W][3]` prior colour.
    pub rgb: Vec<f32>,
    /// `[H][W]` fraction of the warps valid at the pixel (0 = the render is used).
    pub coverage: Vec<f32>,
    /// `[H][W]` disagreement of the valid warps: RMS over channels of their standard deviation
    /// (0 with fewer than two).
    pub spread: Vec<f32>,
}

/// Builds the [`Prior`] from the target's `render` `[H][W][3]` and its warps (same grid).
pub fn geometric_prior(render: &[f32], warps: &[Warp]) -> Prior {
    let n = render.len() / 3;
    let mut rgb = render.to_vec();
    let mut coverage = vec![0.0f32; n];
    let mut spread = vec![0.0f32; n];
    for p in 0..n {
        let valid: Vec<&Warp> = warps.iter().filter(|w| w.valid[p] > 0.5).collect();
        if valid.is_empty() {
            continue;
        }
        let k = valid.len() as f32;
        coverage[p] = k / warps.len() as f32;
        let mut variance = 0.0f32;
        for c in 0..3 {
            let mean = valid.iter().map(|w| w.rgb[p * 3 + c]).sum::<f32>() / k;
            variance += valid
                .iter()
                .map(|w| (w.rgb[p * 3 + c] - mean).powi(2))
                .sum::<f32>()
                / k;
            rgb[p * 3 + c] = mean;
        }
        spread[p] = (variance / 3.0).sqrt();
    }
    Prior {
        rgb,
        coverage,
        spread,
    }
}

/// Fewest shared pixels for an [`appearance_gain`] estimate; with fewer the gain is 1.
pub const MIN_GAIN_PIXELS: f32 = 64.0;
/// Range an [`appearance_gain`] is clamped to (exposure changes of the data are within it).
pub const GAIN_RANGE: (f32, f32) = (0.5, 2.0);

/// Per-channel gain `g` that maps `source` onto `target` in the least-squares sense over the
/// pixels where the target is visible (`static_mask ≥ 0.5`) and `valid` (when given) is set:
/// `g_c = Σ t·s / Σ s²`. It estimates how the target's exposure and white balance differ from a
/// support's (or from the render's average appearance), from the pixels both see.
pub fn appearance_gain(
    target: &[f32],
    static_mask: &[f32],
    source: &[f32],
    valid: Option<&[f32]>,
) -> [f32; 3] {
    let mut ts = [0.0f64; 3];
    let mut ss = [0.0f64; 3];
    let mut count = 0.0f32;
    for (p, &m) in static_mask.iter().enumerate() {
        if m < 0.5 || valid.is_some_and(|v| v[p] < 0.5) {
            continue;
        }
        count += 1.0;
        for c in 0..3 {
            let (t, s) = (target[p * 3 + c] as f64, source[p * 3 + c] as f64);
            ts[c] += t * s;
            ss[c] += s * s;
        }
    }
    if count < MIN_GAIN_PIXELS {
        return [1.0; 3];
    }
    [0, 1, 2].map(|c| {
        if ss[c] > 0.0 {
            ((ts[c] / ss[c]) as f32).clamp(GAIN_RANGE.0, GAIN_RANGE.1)
        } else {
            1.0
        }
    })
}

/// `rgb` `[..][3]` times per-channel `gain`, clamped to [0, 1].
pub fn apply_gain(rgb: &[f32], gain: [f32; 3]) -> Vec<f32> {
    rgb.iter()
        .enumerate()
        .map(|(i, &c)| (c * gain[i % 3]).clamp(0.0, 1.0))
        .collect()
}

/// `image` `[H][W][3]` with the pixels where `static_mask < 0.5` taken from `fill`: real
/// pixels outside the mask, `fill` inside it.
pub fn composite(image: &[f32], static_mask: &[f32], fill: &[f32]) -> Vec<f32> {
    image
        .iter()
        .zip(fill)
        .enumerate()
        .map(|(i, (&real, &f))| if static_mask[i / 3] >= 0.5 { real } else { f })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::look_at;

    const SIZE: usize = 16;
    const FOCAL: f32 = 16.0;
    const PLANE: f32 = 2.0;

    /// A camera at `x` looking down +z at the fronto-parallel plane z = 0 from z = −2.
    fn camera(x: f32) -> Camera {
        look_at(
            Vec3::new(x, 0.0, -PLANE),
            Vec3::new(x, 0.0, 0.0),
            SIZE as u32,
            SIZE as u32,
            FOCAL,
        )
    }

    /// A texture on the plane, world x → red, world y → green, seen by `camera`.
    fn plane_image(camera: &Camera) -> Vec<f32> {
        (0..SIZE * SIZE)
            .flat_map(|p| {
                let w = unproject(camera, p % SIZE, p / SIZE, PLANE).expect("on the plane");
                [0.5 + 0.2 * w.x, 0.5 + 0.2 * w.y, 0.3]
            })
            .collect()
    }

    fn view<'a>(
        name: &'a str,
        camera: &'a Camera,
        rgb: &'a [f32],
        depth: &'a [f32],
        mask: &'a [f32],
    ) -> GeometryView<'a> {
        GeometryView {
            name,
            camera,
            rgb,
            depth,
            static_mask: mask,
        }
    }

    #[test]
    fn a_plane_warps_onto_the_target_where_both_see_it() {
        let (t, s) = (camera(0.0), camera(0.25));
        let (trgb, srgb) = (plane_image(&t), plane_image(&s));
        let depth = vec![PLANE; SIZE * SIZE];
        let ones = vec![1.0; SIZE * SIZE];
        let warp = warp_support(
            &view("t", &t, &trgb, &depth, &ones),
            &view("s", &s, &srgb, &depth, &ones),
        )
        .expect("warp");
        // The support is shifted by 2 px: the two border columns on one side fall outside.
        assert!(
            (warp.coverage() - 14.0 / 16.0).abs() < 1.5 / 16.0,
            "{}",
            warp.coverage()
        );
        let mut worst = 0.0f32;
        for p in 0..SIZE * SIZE {
            if warp.valid[p] > 0.5 {
                for c in 0..3 {
                    worst = worst.max((warp.rgb[p * 3 + c] - trgb[p * 3 + c]).abs());
                }
            }
        }
        // A linear texture is reproduced exactly by bilinear sampling (up to rounding).
        assert!(worst < 1e-4, "largest error {worst}");
    }

    #[test]
    fn the_depth_test_rejects_occluded_pixels_and_the_mask_hides_distractors() {
        let (t, s) = (camera(0.0), camera(0.25));
        let (trgb, srgb) = (plane_image(&t), plane_image(&s));
        let depth = vec![PLANE; SIZE * SIZE];
        // An occluder in front of the support's left half: its depth there is 1.
        let occluded: Vec<f32> = (0..SIZE * SIZE)
            .map(|q| if q % SIZE < SIZE / 2 { 1.0 } else { PLANE })
            .collect();
        let ones = vec![1.0; SIZE * SIZE];
        let target = view("t", &t, &trgb, &depth, &ones);
        let warp = warp_support(&target, &view("s", &s, &srgb, &occluded, &ones)).expect("warp");
        let clear = warp_support(&target, &view("s", &s, &srgb, &depth, &ones)).expect("warp");
        assert!(
            warp.coverage() < 0.6 * clear.coverage(),
            "occluded pixels rejected"
        );
        // Masking the support's right half instead removes the other side.
        let mask: Vec<f32> = (0..SIZE * SIZE)
            .map(|q| if q % SIZE < SIZE / 2 { 1.0 } else { 0.0 })
            .collect();
        let masked = warp_support(&target, &view("s", &s, &srgb, &depth, &mask)).expect("warp");
        for p in 0..SIZE * SIZE {
            assert!(
                !(warp.valid[p] > 0.5 && masked.valid[p] > 0.5),
                "pixel {p} valid in both halves"
            );
        }
    }

    #[test]
    fn pixels_without_depth_stay_invalid() {
        let (t, s) = (camera(0.0), camera(0.1));
        let (trgb, srgb) = (plane_image(&t), plane_image(&s));
        let mut depth = vec![PLANE; SIZE * SIZE];
        depth[5] = 0.0;
        let ones = vec![1.0; SIZE * SIZE];
        let warp = warp_support(
            &view("t", &t, &trgb, &depth, &ones),
            &view("s", &s, &srgb, &vec![PLANE; SIZE * SIZE], &ones),
        )
        .expect("warp");
        assert_eq!(warp.valid[5], 0.0);
        assert_eq!(&warp.rgb[15..18], &[0.0; 3]);
    }

    #[test]
    fn bad_buffers_are_errors_naming_the_view_and_field() {
        let t = camera(0.0);
        let rgb = plane_image(&t);
        let ones = vec![1.0; SIZE * SIZE];
        let short = vec![PLANE; 10];
        let err = warp_support(
            &view("t", &t, &rgb, &vec![PLANE; SIZE * SIZE], &ones),
            &view("support_3", &t, &rgb, &short, &ones),
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains("support_3") && err.contains("depth"), "{err}");
        let mut nan = vec![PLANE; SIZE * SIZE];
        nan[7] = f32::NAN;
        let err = warp_support(
            &view("target_9", &t, &rgb, &nan, &ones),
            &view("s", &t, &rgb, &vec![PLANE; SIZE * SIZE], &ones),
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains("target_9") && err.contains("NaN"), "{err}");
    }

    #[test]
    fn the_prior_averages_valid_warps_and_falls_back_to_the_render() {
        let render = vec![0.1; 2 * 3];
        let warps = [
            Warp {
                rgb: vec![0.4, 0.4, 0.4, 0.0, 0.0, 0.0],
                valid: vec![1.0, 0.0],
            },
            Warp {
                rgb: vec![0.6, 0.6, 0.6, 0.0, 0.0, 0.0],
                valid: vec![1.0, 0.0],
            },
        ];
        let prior = geometric_prior(&render, &warps);
        assert!((prior.rgb[0] - 0.5).abs() < 1e-6);
        assert_eq!(prior.rgb[3], 0.1, "no valid warp: the render");
        assert_eq!(prior.coverage, vec![1.0, 0.0]);
        assert!((prior.spread[0] - 0.1).abs() < 1e-6);
        let out = composite(&[0.9; 6], &[1.0, 0.0], &prior.rgb);
        assert_eq!(&out[..3], &[0.9; 3], "static pixels stay real");
        assert_eq!(out[3], 0.1);
    }

    #[test]
    fn the_appearance_gain_recovers_an_exposure_change_from_shared_pixels() {
        let n = 100;
        let source: Vec<f32> = (0..n * 3)
            .map(|i| 0.2 + 0.5 * ((i * 7) % 13) as f32 / 13.0)
            .collect();
        let target = apply_gain(&source, [1.2, 0.9, 1.05]);
        let visible = vec![1.0; n];
        let g = appearance_gain(&target, &visible, &source, None);
        for (c, want) in [1.2, 0.9, 1.05].iter().enumerate() {
            assert!(
                (g[c] - want).abs() < 1e-3,
                "channel {c}: {} vs {want}",
                g[c]
            );
        }
        // Too few shared pixels: no correction.
        let few: Vec<f32> = (0..n).map(|p| (p < 10) as u8 as f32).collect();
        assert_eq!(appearance_gain(&target, &few, &source, None), [1.0; 3]);
    }
}
