//! Numerical extremes: nothing may produce NaN/Inf in the image or the gradients.

use crate::common::*;
use prisplat::gaussians::GaussianData;
use prisplat::render::{Rasterizer, RenderOptions, render};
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

/// Runs this binary's test `name` alone in a child process with `PRISPLAT_EDGE_CHILD=1` (a
/// render that panics cannot poison the device shared by the other tests), asserts that it
/// failed, and returns its output.
fn failed_child_output(name: &str) -> String {
    let out = std::process::Command::new(std::env::current_exe().unwrap())
        .args([name, "--exact", "--test-threads=1", "--include-ignored"])
        .env("PRISPLAT_EDGE_CHILD", "1")
        .output()
        .unwrap();
    let text =
        String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success(),
        "the render should have failed: {text}"
    );
    text
}

/// In the child: renders `n` covering Gaussians at `side`² (2048² = 16 384 tiles).
fn render_covering(n: usize, side: u32) {
    render_covering_with(n, side, RenderOptions::default());
}

fn render_covering_with(n: usize, side: u32, options: RenderOptions) {
    let g = upload(&covering(n), &wgpu());
    let out = render(&g, &front_camera(side, side), &options);
    let _ = values(out.rgb);
}

#[test]
fn the_deterministic_modes_per_intersection_gradients_past_one_binding_are_a_clear_error() {
    let name = "extremes::the_deterministic_modes_per_intersection_gradients_past_one_binding_are_a_clear_error";
    if std::env::var_os("PRISPLAT_EDGE_CHILD").is_some() {
        // 250 × 16 384 = 4 096 000 intersections: 140 MiB of 9-float gradients > 128 MiB.
        let options = RenderOptions {
            kernels: prisplat::render::kernel_tuning::KernelTuning {
                deterministic: true,
                ..Default::default()
            },
            ..RenderOptions::default()
        };
        render_covering_with(250, 2048, options);
        return;
    }
    let text = failed_child_output(name);
    assert!(
        text.contains("4096000 tile intersections") && text.contains("kernels.deterministic"),
        "{text}"
    );
}

#[test]
fn more_intersections_than_one_storage_binding_holds_is_a_clear_error() {
    let name = "extremes::more_intersections_than_one_storage_binding_holds_is_a_clear_error";
    if std::env::var_os("PRISPLAT_EDGE_CHILD").is_some() {
        // 2 100 × 16 384 = 34 406 400 intersections > 33 554 432.
        render_covering(2_100, 2048);
        return;
    }
    let text = failed_child_output(name);
    assert!(
        text.contains("34406400 tile intersections") && text.contains("storage binding"),
        "{text}"
    );
}

#[test]
fn an_intersection_total_past_u32_is_caught_not_wrapped() {
    let name = "extremes::an_intersection_total_past_u32_is_caught_not_wrapped";
    if std::env::var_os("PRISPLAT_EDGE_CHILD").is_some() {
        // 262 244 × 16 384 = 4 296 605 696 = 2³² + 1 638 400: the u32 scan wraps to a total
        // that would fit, and buffers sized from it would be overrun.
        render_covering(262_244, 2048);
        return;
    }
    let text = failed_child_output(name);
    assert!(text.contains("4296605696 tile intersections"), "{text}");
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
