//! Renders whose tile intersections exceed one binning pass are split into tile-aligned
//! regions (src/render/regions.rs): the same image, statistics and gradients as one pass, on
//! both backward paths (atomic and deterministic), and against the tensor-op reference.

use crate::common::*;
use burn::tensor::Tensor;
use prisplat::render::kernel_tuning::KernelTuning;
use prisplat::render::{Rasterizer, RenderOptions, render};
use prisplat::synthetic::random_gaussians;

/// A 123×82 view (8 × 6 tiles, partial tiles on both edges) of 400 random Gaussians.
fn scene() -> (prisplat::gaussians::GaussianData, prisplat::camera::Camera) {
    (random_gaussians(400, 3, 31), front_camera(123, 82))
}

/// Options with `max_intersections` per pass (0: the device's limit).
fn options(max_intersections: u64, deterministic: bool) -> RenderOptions {
    RenderOptions {
        background: [0.1, 0.2, 0.3],
        kernels: KernelTuning {
            max_intersections,
            deterministic,
            ..KernelTuning::default()
        },
        ..RenderOptions::default()
    }
}

fn relative_l2(a: &[f64], b: &[f64]) -> f64 {
    let num: f64 = a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f64>();
    let den: f64 = b.iter().map(|y| y * y).sum::<f64>();
    (num / den.max(1e-24)).sqrt()
}

#[test]
fn a_render_split_into_regions_matches_one_pass_forward_and_backward() {
    let (data, cam) = scene();
    let device = wgpu();
    let g = upload(&data, &device);
    let whole = render(&g, &cam, &options(0, false));
    assert_eq!(whole.passes, 1);
    let total = whole.intersections;
    // A fifth of the total per pass: several regions, some split twice.
    let split = render(&g, &cam, &options(total / 5, false));
    eprintln!(
        "{total} intersections: {} passes at {} per pass",
        split.passes,
        total / 5
    );
    assert!(split.passes >= 5, "{} passes", split.passes);
    assert_eq!(split.intersections, total, "the tiles partition the image");
    let image_error = max_abs_diff(&values(split.rgba()), &values(whole.rgba()));
    assert!(image_error < 1e-5, "image differs by {image_error:.2e}");
    assert_eq!(values(split.radii.clone()), values(whole.radii.clone()));

    for deterministic in [false, true] {
        let ad = device.clone().autodiff();
        let one_pass = gradients(
            &upload(&data, &ad),
            &cam,
            Rasterizer::Kernel,
            options(0, deterministic),
        );
        let regions = gradients(
            &upload(&data, &ad),
            &cam,
            Rasterizer::Kernel,
            options(total / 5, deterministic),
        );
        let reference = gradients(
            &upload(&data, &cpu64().autodiff()),
            &cam,
            Rasterizer::Reference,
            options(0, false),
        );
        for (i, name) in PARAM_NAMES.iter().enumerate() {
            let against_one = relative_l2(&regions[i], &one_pass[i]);
            let against_reference = relative_l2(&regions[i], &reference[i]);
            eprintln!(
                "deterministic {deterministic} {name}: split vs one pass {against_one:.2e}, \
                 vs the reference {against_reference:.2e}"
            );
            assert!(all_finite(&regions[i]), "{name}");
            assert!(against_one <= 1e-5, "{name}: {against_one:.3e}");
            assert!(against_reference <= 1e-4, "{name}: {against_reference:.3e}");
        }
    }
}

#[test]
fn split_statistics_and_positional_gradients_add_up_to_one_pass() {
    let (data, cam) = scene();
    let ad = wgpu().autodiff();
    let (h, w) = (cam.height as usize, cam.width as usize);
    // A stats mask that is not uniform, so a region reading the wrong crop would show.
    let mask: Vec<f32> = (0..h * w).map(|i| ((i % 7) as f32) / 6.0).collect();
    let mask = Tensor::<2>::from_data(burn::tensor::TensorData::new(mask, [h, w]), &ad);
    let run = |max_intersections: u64| {
        let g = upload(&data, &ad);
        let out = render(
            &g,
            &cam,
            &RenderOptions {
                accumulate_stats: true,
                stats_mask: Some(mask.clone()),
                ..options(max_intersections, false)
            },
        );
        let weights = loss_weights(h, w, &ad);
        let grads = (out.rgba() * weights).sum().backward();
        let means2d = values(out.means2d_grad_holder.grad(&grads).expect("means2d grad"));
        (
            values(out.pixel_counts.clone()),
            values(out.weight_sq.clone()),
            means2d,
            out.intersections,
            out.passes,
        )
    };
    let (counts, wsq, means2d, total, _) = run(0);
    let (split_counts, split_wsq, split_means2d, split_total, passes) = run(total / 4);
    assert!(passes >= 4, "{passes} passes");
    assert_eq!(split_total, total);
    assert_eq!(split_counts, counts, "pixel counts per Gaussian");
    assert!(max_abs_diff(&split_wsq, &wsq) <= 1e-6 * max_abs(&wsq).max(1.0));
    let rel = relative_l2(&split_means2d, &means2d);
    assert!(rel <= 1e-5, "∂L/∂μ_2D differs by {rel:.3e}");
}

#[test]
fn a_tile_above_the_configured_limit_goes_at_the_devices_own() {
    // One intersection per pass cannot hold any tile: each tile alone is binned at the
    // device's limit instead, and the image is the one-pass image.
    let (data, cam) = scene();
    let g = upload(&data, &wgpu());
    let whole = render(&g, &cam, &options(0, false));
    let tiny = render(&g, &cam, &options(1, false));
    assert_eq!(tiny.intersections, whole.intersections);
    assert!(
        tiny.passes > 8,
        "passes of a tile or a few: {}",
        tiny.passes
    );
    let error = max_abs_diff(&values(tiny.rgba()), &values(whole.rgba()));
    assert!(error < 1e-5, "{error:.2e}");
}
