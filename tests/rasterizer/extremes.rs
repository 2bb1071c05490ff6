//! Numerical extremes: nothing may produce NaN/Inf in the image or the gradients.

use crate::common::*;
use prisplat::gaussians::GaussianData;
use prisplat::render::kernel_tuning::KernelTuning;
use prisplat::render::splat::{self, TileGrid};
use prisplat::render::{Rasterizer, RenderOptions, RenderOutput, render};
use prisplat::synthetic::random_gaussians;

/// Renders on the kernel path with autodiff and returns (rgba values, all gradients).
fn render_and_backprop(data: &GaussianData, width: u32, height: u32) -> (Vec<f64>, [Vec<f64>; 5]) {
    let cam = front_camera(width, height);
    let g = upload(data, &wgpu().autodiff());
    let image = values(render(&g, &cam, &RenderOptions::default()).rgba());
    let grads = gradients(&g, &cam, Rasterizer::Kernel, RenderOptions::default());
    (image, grads)
}

fn assert_finite(label: &str, data: &GaussianData, width: u32, height: u32) -> Vec<f64> {
    let (image, grads) = render_and_backprop(data, width, height);
    assert!(all_finite(&image), "{label}: non-finite image");
    for (name, g) in PARAM_NAMES.iter().zip(&grads) {
        assert!(all_finite(g), "{label}: non-finite gradient of {name}");
    }
    image
}

/// A scene of random Gaussians with Gaussian 0 replaced by `edit`.
fn scene_with(edit: impl Fn(&mut GaussianData)) -> GaussianData {
    let mut data = random_gaussians(40, 2, 99);
    edit(&mut data);
    data
}

#[test]
fn positions_behind_near_and_far() {
    for (label, z) in [
        ("behind", -5.0f32),
        ("at the camera", 0.0),
        ("on the near plane", 0.01),
        ("just past near", 0.010_001),
        ("far away", 1e6),
    ] {
        let data = scene_with(|d| {
            d.means[0] = 0.0;
            d.means[1] = 0.0;
            d.means[2] = z;
            d.log_scales[0..3].copy_from_slice(&[0.0, 0.0, 0.0]);
        });
        assert_finite(label, &data, 33, 17);
    }
}

#[test]
fn scales_and_opacities_at_the_limits() {
    for (label, log_scale) in [("scale 1e-7", 1e-7f32.ln()), ("scale 1e4", 1e4f32.ln())] {
        let data = scene_with(|d| {
            for s in d.log_scales.iter_mut().take(30) {
                *s = log_scale;
            }
        });
        assert_finite(label, &data, 33, 17);
    }
    for (label, logit) in [("logit +30", 30.0f32), ("logit -30", -30.0)] {
        let data = scene_with(|d| d.opacity_logits.iter_mut().for_each(|o| *o = logit));
        assert_finite(label, &data, 33, 17);
    }
}

#[test]
fn degenerate_quaternions() {
    let data = scene_with(|d| {
        d.quats[0..4].copy_from_slice(&[0.0, 0.0, 0.0, 0.0]);
        d.quats[4..8].copy_from_slice(&[300.0, -200.0, 100.0, 50.0]);
        d.quats[8..12].copy_from_slice(&[1e-20, 0.0, 0.0, 0.0]);
    });
    assert_finite("zero / unnormalised quaternions", &data, 33, 17);
}

#[test]
fn one_gaussian_covers_the_whole_image() {
    let data = scene_with(|d| {
        d.means[0..3].copy_from_slice(&[0.0, 0.0, 3.0]);
        d.log_scales[0..3].copy_from_slice(&[3.0, 3.0, 3.0]);
        d.opacity_logits[0] = 0.0;
    });
    let image = assert_finite("full-image Gaussian", &data, 64, 48);
    let alpha_min = image.chunks(4).map(|p| p[3]).fold(1.0, f64::min);
    assert!(
        alpha_min > 0.3,
        "the big Gaussian should cover every pixel, min alpha {alpha_min}"
    );
}

#[test]
fn zero_gaussians_render_the_background() {
    let data = random_gaussians(0, 3, 0);
    for rasterizer in [Rasterizer::Kernel, Rasterizer::Reference] {
        let g = upload(&data, &wgpu());
        let out = render_with(&g, &front_camera(9, 5), rasterizer, [0.25, 0.5, 0.75]);
        let rgb = values(out.rgb);
        assert!(
            rgb.chunks(3).all(|p| p == [0.25, 0.5, 0.75]),
            "{rasterizer:?}: background expected"
        );
        assert!(values(out.alpha).iter().all(|&a| a == 0.0));
    }
}

#[test]
fn more_than_65536_intersections_in_one_tile() {
    // 70 000 faint, tiny Gaussians whose footprints all lie inside the first 16×16 tile.
    let n = 70_000;
    let (w, h) = (32u32, 32u32);
    let cam = front_camera(w, h);
    let mut data = random_gaussians(n, 0, 5);
    for i in 0..n {
        let f = i as f32 / n as f32;
        let z = 1.0 + 3.0 * f;
        // Pixel centre (8 ± 2, 8 ± 2): x/z = (u − cx)/fx.
        let u = 8.0 + 2.0 * (i as f32 * 0.37).sin();
        let v = 8.0 + 2.0 * (i as f32 * 0.91).cos();
        let x = (u - cam.cx) / cam.fx * z;
        let y = (v - cam.cy) / cam.fy * z;
        data.means[3 * i..3 * i + 3].copy_from_slice(&[x, y, z]);
        data.log_scales[3 * i..3 * i + 3].copy_from_slice(&[-7.0, -7.0, -7.0]);
        data.opacity_logits[i] = -4.0;
    }
    let g = upload(&data, &wgpu());
    let out = render(&g, &cam, &RenderOptions::default());
    // Every footprint (centre ± radius) must sit inside tile 0 for the test to mean anything.
    let radii = values(out.radii.clone());
    let inside = (0..n)
        .filter(|&i| {
            let z = data.means[3 * i + 2];
            let u = cam.fx * data.means[3 * i] / z + cam.cx;
            let v = cam.fy * data.means[3 * i + 1] / z + cam.cy;
            let r = radii[i] as f32;
            r > 0.0 && u - r >= 0.0 && u + r < 16.0 && v - r >= 0.0 && v + r < 16.0
        })
        .count();
    assert!(
        inside > 65_536,
        "only {inside} Gaussians fall entirely inside tile 0"
    );
    let image = assert_finite("one crowded tile", &data, w, h);
    let reference = values(
        render_with(
            &upload(&data, &cpu64()),
            &cam,
            Rasterizer::Reference,
            [0.0; 3],
        )
        .rgba(),
    );
    let err = max_abs_diff(&image, &reference);
    eprintln!("crowded tile: {inside} Gaussians in tile 0, max error vs reference {err:.2e}");
    assert!(
        err < 1e-4,
        "crowded tile differs from the reference by {err}"
    );
}

#[test]
fn non_finite_inputs_are_masked_out() {
    let clean = random_gaussians(40, 2, 3);
    let cam = front_camera(33, 17);
    let reference_image =
        values(render(&upload(&clean, &wgpu()), &cam, &RenderOptions::default()).rgba());
    // Corrupt Gaussian 0..3 in every field; the image must equal the render without them.
    let mut without = clean.clone();
    for o in &mut without.opacity_logits[0..4] {
        *o = -100.0;
    }
    let expected =
        values(render(&upload(&without, &wgpu()), &cam, &RenderOptions::default()).rgba());
    let mut corrupt = clean.clone();
    corrupt.means[0] = f32::NAN;
    corrupt.log_scales[3] = f32::INFINITY;
    corrupt.quats[8] = f32::NEG_INFINITY;
    corrupt.opacity_logits[3] = f32::NAN;
    assert!(
        corrupt.validate().is_err(),
        "validate() must report the NaN"
    );
    let image = assert_finite("NaN/Inf inputs", &corrupt, 33, 17);
    assert!(
        max_abs_diff(&image, &expected) < 1e-6,
        "corrupt Gaussians must be dropped"
    );
    assert!(
        max_abs_diff(&reference_image, &expected) > 1e-4,
        "test Gaussians should be visible"
    );
}

/// `n` opaque Gaussians at depth 3 on the optical axis, each large enough to cover every tile.
fn covering(n: usize) -> GaussianData {
    let mut data = random_gaussians(n, 0, 5);
    for i in 0..n {
        data.means[3 * i..3 * i + 3].copy_from_slice(&[0.0, 0.0, 3.0 + i as f32 * 1e-5]);
        data.log_scales[3 * i..3 * i + 3].copy_from_slice(&[3.0, 3.0, 3.0]);
        data.opacity_logits[i] = 4.0;
    }
    data
}

/// The first `k` rows of `data`.
fn first_rows(data: &GaussianData, k: usize) -> GaussianData {
    let per = data.sh_coeffs.len() / data.len();
    GaussianData {
        means: data.means[..3 * k].to_vec(),
        log_scales: data.log_scales[..3 * k].to_vec(),
        quats: data.quats[..4 * k].to_vec(),
        sh_coeffs: data.sh_coeffs[..per * k].to_vec(),
        opacity_logits: data.opacity_logits[..k].to_vec(),
        sh_degree: data.sh_degree,
    }
}

/// Renders `data` at `side`² (2048² = 16 384 tiles) with `options` on the kernel path, and the
/// 20 nearest of its Gaussians in one pass: at opacity σ(4) each, they leave a transmittance
/// of 10⁻³⁵ behind them, so both images must be the same. Returns the first render.
fn render_against_the_nearest(
    data: &GaussianData,
    side: u32,
    options: RenderOptions,
) -> RenderOutput {
    let cam = front_camera(side, side);
    let out = render(&upload(data, &wgpu()), &cam, &options);
    let nearest = render(
        &upload(&first_rows(data, 20), &wgpu()),
        &cam,
        &RenderOptions::default(),
    );
    assert_eq!(nearest.passes, 1);
    let error = max_abs_diff(&values(out.rgba()), &values(nearest.rgba()));
    assert!(
        error < 1e-5,
        "image differs from the nearest Gaussians' by {error:.2e}"
    );
    out
}

/// The tile grid of a 2048² image (16 384 tiles).
fn grid_2048(deterministic: bool) -> TileGrid {
    TileGrid {
        width: 2048,
        height: 2048,
        profile_stages: false,
        deterministic,
    }
}

#[test]
fn more_intersections_than_one_storage_binding_holds_are_rendered_in_passes() {
    // 2 100 × 16 384 = 34 406 400 intersections, more than the 33 554 432 keys of one 128 MiB
    // binding (the pass limit is set to that binding on every device).
    let options = RenderOptions {
        kernels: KernelTuning {
            max_intersections: prisplat::render::splat::MAX_INTERSECTIONS,
            ..KernelTuning::default()
        },
        ..RenderOptions::default()
    };
    let out = render_against_the_nearest(&covering(2_100), 2048, options);
    eprintln!(
        "{} intersections in {} passes",
        out.intersections, out.passes
    );
    assert_eq!(out.intersections, 34_406_400);
    assert!(out.passes >= 2, "{} passes", out.passes);
}

#[test]
fn the_deterministic_modes_gradients_past_one_binding_are_rendered_in_passes() {
    // 250 × 16 384 = 4 096 000 intersections: 140 MiB of 9-float gradients, more than one
    // 128 MiB binding (the device's own limit decides how many passes).
    let options = RenderOptions {
        kernels: KernelTuning {
            deterministic: true,
            ..KernelTuning::default()
        },
        ..RenderOptions::default()
    };
    let grid = grid_2048(true);
    let limit = splat::pass_limit(&wgpu(), &grid, 0);
    let out = render_against_the_nearest(&covering(250), 2048, options);
    eprintln!(
        "{} intersections in {} passes of at most {limit}",
        out.intersections, out.passes
    );
    assert_eq!(out.intersections, 4_096_000);
    assert!(out.passes as u64 >= 4_096_000u64.div_ceil(limit));
}

#[test]
fn an_intersection_total_past_u32_is_counted_exactly_not_wrapped() {
    // 262 244 × 16 384 = 4 296 605 696 = 2³² + 1 638 400: the u32 scan wraps to a total that
    // would fit one pass, and buffers sized from it would be overrun.
    let data = covering(262_244);
    let g = upload(&data, &wgpu());
    let cam = front_camera(2048, 2048);
    let packed = splat::project_packed(
        &prisplat::gaussians::GaussianTensors::from_module(&g),
        prisplat::render::project_config(&cam, 0),
    );
    let inputs = splat::SplatInputs::from_packed(packed);
    let grid = grid_2048(false);
    let limit = splat::pass_limit(&wgpu(), &grid, 0);
    let overflow = splat::try_bin(&inputs, grid, limit)
        .err()
        .expect("more than one pass holds");
    assert_eq!(overflow.needed, 4_296_605_696);
    assert_eq!(overflow.limit, limit);
}

#[test]
fn a_huge_projected_variance_keeps_the_gaussian_instead_of_dropping_it() {
    // Near the near plane with a large focal length and log-scales at their limit, J Σ Jᵀ
    // overflows f32; the shrink must still leave a finite, visible Gaussian.
    let mut data = random_gaussians(1, 0, 9);
    data.means.copy_from_slice(&[0.0, 0.0, 0.02]);
    data.log_scales.copy_from_slice(&[29.0, 29.0, 29.0]);
    data.opacity_logits[0] = 4.0;
    let cam = {
        let mut c = front_camera(32, 32);
        c.fx = 1e5;
        c.fy = 1e5;
        c
    };
    let g = upload(&data, &wgpu());
    let out = render(&g, &cam, &RenderOptions::default());
    let alpha = values(out.alpha);
    let radii = values(out.radii);
    assert!(alpha.iter().all(|a| a.is_finite()), "non-finite alpha");
    assert!(
        radii[0] > 0.0,
        "the Gaussian was dropped (radius {})",
        radii[0]
    );
    assert!(
        alpha.iter().any(|&a| a > 0.5),
        "the Gaussian is not visible"
    );
}
