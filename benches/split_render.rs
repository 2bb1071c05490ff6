//! A render beyond one storage binding (issue 39's evidence): 1.5 M Gaussians from the garden
//! points at 1920×1080, whose tile intersections exceed the 33.5 M `u32` keys one 128 MiB
//! binding holds, rendered in tile-aligned regions (src/render/regions.rs).
//!
//! `cargo bench --bench split_render [-- --gaussians N --grow F --crop X,Y --pass-limit M
//! --count-only]` prints: the passes and
//! intersections at the device's limit, the time of the forward and of forward + backward,
//! the image against the same render at an 8 M-intersection pass limit (more, smaller
//! passes), and on a 32×32 crop the image and the gradients of a loss over the crop against
//! the dense tensor-op reference in f64, computed on the Gaussians whose footprint reaches the
//! crop (every other Gaussian's kernel gradient must be zero).

#![allow(deprecated)]
mod common;
use anyhow::{Context, Result, ensure};
use burn::tensor::{Device, FloatDType, Tensor, TensorData};
use common::{garden_gaussians, load_garden, with_size};
use prisplat::gaussians::{GaussianData, Gaussians};
use prisplat::render::kernel_tuning::KernelTuning;
use prisplat::render::{RenderOptions, project, reference, render};
use std::time::Instant;

/// Gaussians of the default run: 1.5 M (issue 39: "1.5 M Gaussians at 1920×1080").
const DEFAULT_GAUSSIANS: usize = 1_500_000;
/// Footprints grown by this factor (`--grow`): above 138 766 Gaussians the garden's points
/// are replicated with a small jitter and their neighbour-distance scales shrink, so 1.5 M of
/// them cover the 1080p image with fewer intersections than one binding holds; grown 4×, as
/// a fit's splats are before density control shrinks them, they need more.
const DEFAULT_GROW: f32 = 4.0;
/// Side of the crop compared against the reference, pixels (2 × 2 tiles).
const CROP: u32 = 32;
/// How far the colours stay inside [0,1] ([`off_the_clamp`]).
const COLOUR_MARGIN: f32 = 0.02;
/// The second render's pass limit: a quarter of one binding's keys.
const SMALL_PASS: u64 = 8 << 20;

fn flag<T: std::str::FromStr>(args: &[String], name: &str) -> Option<T> {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
}

fn host<const D: usize>(t: Tensor<D>) -> Vec<f64> {
    t.into_data()
        .convert::<f64>()
        .into_vec::<f64>()
        .expect("read back")
}

fn relative_l2(a: &[f64], b: &[f64]) -> f64 {
    let num: f64 = a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum();
    let den: f64 = b.iter().map(|y| y * y).sum();
    (num / den.max(1e-300)).sqrt()
}

/// `[H,W,4]` fixed pseudo-random weights of the crop loss `Σ crop(rgba) · weights`.
fn crop_weights(device: &Device) -> Tensor<3> {
    let n = (CROP * CROP * 4) as usize;
    let v: Vec<f32> = (0..n)
        .map(|i| ((i as f32 * 0.618_034).fract() - 0.5) * 2.0)
        .collect();
    Tensor::from_data(
        TensorData::new(v, [CROP as usize, CROP as usize, 4]),
        device,
    )
}

/// `data` with its colours kept `COLOUR_MARGIN` inside [0,1]: a garden point's black channel
/// puts the SH colour before the clamp at 0 up to rounding, where f32 (kernel) and f64
/// (reference) fall on different sides and one passes that channel's gradient, the other not.
fn off_the_clamp(mut data: GaussianData) -> GaussianData {
    let k = data.sh_coeffs.len() / data.len();
    let c0 = prisplat::render::sh::SH_C0 as f32;
    for i in 0..data.len() {
        for c in 0..3 {
            let dc = &mut data.sh_coeffs[i * k + c];
            let rgb = (*dc * c0 + 0.5).clamp(COLOUR_MARGIN, 1.0 - COLOUR_MARGIN);
            *dc = (rgb - 0.5) / c0;
        }
    }
    data
}

/// `data` with anisotropic, rotated footprints (the garden's are round and unrotated, where
/// the rotation's gradient vanishes and could not be compared): per Gaussian the log-scales
/// spread by ±0.4 and a fixed pseudo-random rotation, the volume kept.
fn anisotropic(mut data: GaussianData) -> GaussianData {
    for i in 0..data.len() {
        let t = i as f32 * 0.754_877_7;
        let spread = [0.4 * t.sin(), 0.4 * t.cos(), -0.4 * (t.sin() + t.cos())];
        for (j, s) in spread.iter().enumerate() {
            data.log_scales[3 * i + j] += s;
        }
        let q = glam::Quat::from_xyzw(0.3 * (2.0 * t).sin(), 0.3 * (3.0 * t).cos(), 0.2, 1.0)
            .normalize();
        data.quats[4 * i..4 * i + 4].copy_from_slice(&[q.w, q.x, q.y, q.z]);
    }
    data
}

/// The rows of `data` at `rows`.
fn rows_of(data: &GaussianData, rows: &[usize]) -> GaussianData {
    let k = data.sh_coeffs.len() / data.len();
    let mut out = GaussianData::with_capacity(rows.len(), data.sh_degree);
    for &i in rows {
        out.means.extend_from_slice(&data.means[3 * i..3 * i + 3]);
        out.log_scales
            .extend_from_slice(&data.log_scales[3 * i..3 * i + 3]);
        out.quats.extend_from_slice(&data.quats[4 * i..4 * i + 4]);
        out.sh_coeffs
            .extend_from_slice(&data.sh_coeffs[k * i..k * (i + 1)]);
        out.opacity_logits.push(data.opacity_logits[i]);
    }
    out
}

/// The five parameter gradients of `g` for `grads`, flattened.
fn gradients_of(g: &Gaussians, grads: &burn::tensor::Gradients) -> [Vec<f64>; 5] {
    [
        host(g.means.grad(grads).expect("means grad")),
        host(g.log_scales.grad(grads).expect("log_scales grad")),
        host(g.quats.grad(grads).expect("quats grad")),
        host(g.sh_coeffs_grad(grads).expect("sh grad")),
        host(g.opacity_logits.grad(grads).expect("opacity grad")),
    ]
}

const NAMES: [&str; 5] = [
    "means",
    "log_scales",
    "quats",
    "sh_coeffs",
    "opacity_logits",
];
/// Values per Gaussian of each gradient in [`gradients_of`], given `k` SH values per row.
fn widths(k: usize) -> [usize; 5] {
    [3, 3, 4, k, 1]
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let n: usize = flag(&args, "--gaussians").unwrap_or(DEFAULT_GAUSSIANS);
    let device = prisplat::device::wgpu_device();
    let garden =
        load_garden().context("../shared/data/garden_points is required for this benchmark")?;
    let camera = with_size(&garden.camera, 1920, 1080);
    let crop: (u32, u32) = args
        .iter()
        .position(|a| a == "--crop")
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.split_once(','))
        .and_then(|(x, y)| Some((x.parse().ok()?, y.parse().ok()?)))
        .unwrap_or((960, 528));
    ensure!(
        crop.0.is_multiple_of(16)
            && crop.1.is_multiple_of(16)
            && crop.0 + CROP <= 1920
            && crop.1 + CROP <= 1080,
        "--crop X,Y: a tile corner (multiples of 16) with the {CROP}-pixel crop inside 1920×1080"
    );
    let grow: f32 = flag(&args, "--grow").unwrap_or(DEFAULT_GROW);
    let mut data = off_the_clamp(anisotropic(garden_gaussians(&garden, n)));
    data.log_scales.iter_mut().for_each(|s| *s += grow.ln());
    println!(
        "{n} garden Gaussians (SH degree {}) at 1920×1080 on {}",
        data.sh_degree,
        prisplat::device::adapter_name(&device)
    );
    // `--pass-limit N`: the first render's limit too (0: the device's).
    let pass_limit: u64 = flag(&args, "--pass-limit").unwrap_or(0);
    let options = |max_intersections: u64| RenderOptions {
        kernels: KernelTuning {
            max_intersections: if max_intersections == 0 {
                pass_limit
            } else {
                max_intersections
            },
            ..KernelTuning::default()
        },
        ..RenderOptions::default()
    };

    // 1. The forward at the device's limit, and at a smaller one.
    let plain = Gaussians::from_data(&data, &device);
    let start = Instant::now();
    let whole = render(&plain, &camera, &options(0));
    device.sync()?;
    let forward_s = start.elapsed().as_secs_f64();
    println!(
        "forward: {} intersections in {} passes, {forward_s:.1} s (first call: kernels compile)",
        whole.intersections, whole.passes
    );
    let small = render(&plain, &camera, &options(SMALL_PASS));
    let image_error = host(small.rgba())
        .iter()
        .zip(host(whole.rgba()))
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    println!(
        "at {SMALL_PASS} intersections per pass: {} passes, {} intersections, image max |Δ| {image_error:.2e}",
        small.passes, small.intersections
    );
    ensure!(
        small.intersections == whole.intersections,
        "the regions must partition the tiles"
    );
    if args.iter().any(|a| a == "--count-only") {
        return Ok(());
    }

    // 2. The Gaussians whose footprint reaches the crop: radius from the render, centre from
    // the tensor-op projection (same camera).
    let radii = host(whole.radii.clone());
    let centres = host(project::project(&plain, &camera, data.sh_degree).means2d);
    drop((whole, small, plain));
    let (x0, y0) = (crop.0 as f64, crop.1 as f64);
    let (x1, y1) = (x0 + CROP as f64, y0 + CROP as f64);
    let touching: Vec<usize> = (0..n)
        .filter(|&i| {
            let (r, x, y) = (radii[i], centres[2 * i], centres[2 * i + 1]);
            r > 0.0 && x + r >= x0 && x - r <= x1 && y + r >= y0 && y - r <= y1
        })
        .collect();
    println!(
        "crop ({}, {})–({x1}, {y1}): {} Gaussians reach it",
        crop.0,
        crop.1,
        touching.len()
    );

    // 3. Kernel: forward + backward of the crop loss over every Gaussian.
    let ad = device.clone().autodiff();
    let tracked = Gaussians::from_data(&data, &ad);
    let start = Instant::now();
    let out = render(&tracked, &camera, &options(0));
    let (cx, cy) = (crop.0 as usize, crop.1 as usize);
    let kernel_crop = out
        .rgba()
        .slice([cy..cy + CROP as usize, cx..cx + CROP as usize, 0..4]);
    let loss = (kernel_crop.clone() * crop_weights(&ad)).sum();
    let grads = loss.backward();
    let kernel_grads = gradients_of(&tracked, &grads);
    device.sync()?;
    println!(
        "forward + backward: {} passes, {:.1} s",
        out.passes,
        start.elapsed().as_secs_f64()
    );
    let kernel_crop = host(kernel_crop);
    drop((out, grads, tracked));

    // 4. Reference in f64 on the Gaussians that reach the crop, projected with the whole
    // camera (its frustum clamp) and blended over the crop alone.
    let mut cpu64 = prisplat::device::cpu_device();
    cpu64.configure(FloatDType::F64)?;
    let cpu64 = cpu64.autodiff();
    let subset = Gaussians::from_data(&rows_of(&data, &touching), &cpu64);
    let mut projected = project::project(&subset, &camera, data.sh_degree);
    let shift = Tensor::<2>::from_data(
        TensorData::new(vec![-(crop.0 as f64), -(crop.1 as f64)], [1, 2]),
        &cpu64,
    );
    projected.means2d = projected.means2d + shift;
    let reference = reference::rasterize_reference(&projected, CROP, CROP, [0.0; 3], None);
    let [h, w, _] = reference.image.dims();
    let rgba = reference.image.slice([0..h, 0..w, 0..4]);
    let loss = (rgba.clone() * crop_weights(&cpu64)).sum();
    let grads = loss.backward();
    let reference_grads = gradients_of(&subset, &grads);
    let reference_crop = host(rgba);
    let crop_error = kernel_crop
        .iter()
        .zip(&reference_crop)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    println!("crop image against the reference: max |Δ| {crop_error:.2e}");
    let k = data.sh_coeffs.len() / n;
    let mut in_subset = vec![false; n];
    touching.iter().for_each(|&i| in_subset[i] = true);
    for ((name, width), (kernel, reference)) in NAMES
        .iter()
        .zip(widths(k))
        .zip(kernel_grads.iter().zip(&reference_grads))
    {
        let picked: Vec<f64> = touching
            .iter()
            .flat_map(|&i| kernel[width * i..width * (i + 1)].iter().copied())
            .collect();
        let outside = (0..n)
            .filter(|&i| !in_subset[i])
            .flat_map(|i| kernel[width * i..width * (i + 1)].iter())
            .fold(0.0f64, |m, v| m.max(v.abs()));
        let norm = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
        println!(
            "{name}: relative L2 against the reference {:.2e} (|reference| {:.3e}, |kernel| {:.3e}, {} vs {} values); largest gradient outside the crop's Gaussians {outside:.1e}",
            relative_l2(&picked, reference),
            norm(reference),
            norm(&picked),
            reference.len(),
            picked.len()
        );
    }
    Ok(())
}
