//! Training: metrics against references, density control invariants (counts and optimiser
//! state), checkpoints and resume, the PLY round trip, and a small end-to-end fit that must
//! reach a PSNR floor on the built-in scene.

#![allow(deprecated)] // TensorData::into_vec, as in the library

#[path = "../common/mod.rs"]
mod common;
mod density;
mod sizing;
mod sizing_held_out;
use burn::tensor::{Device, Tensor, TensorData};
use common::{fit_figures, fit_options, shared, temp_dir};
use prisplat::fit::{FitOutcome, fit};
use prisplat::fused_ssim::ssim_value;
use prisplat::lpips::{Lpips, LpipsNet};
use prisplat::metrics::{SsimPadding, psnr};
use prisplat::train::TrainConfig;
use prisplat::train::density::{DensifyStep, DensityStats, densify_and_prune, reset_opacity};
use prisplat::train::params::{GaussianParams, StepRates, gaussian_adam};
use std::path::Path;

fn device() -> Device {
    prisplat::device::wgpu_device()
}

fn png(path: &Path, device: &Device) -> Tensor<3> {
    let img = image::open(path).unwrap().to_rgb8();
    let (w, h) = img.dimensions();
    let values: Vec<f32> = img
        .into_raw()
        .into_iter()
        .map(|v| v as f32 / 255.0)
        .collect();
    Tensor::from_data(TensorData::new(values, [h as usize, w as usize, 3]), device)
}

fn host<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().convert::<f32>().into_vec().unwrap()
}

/// The fit scores LPIPS on the CPU tensor backend beside lavapipe (`device::auxiliary_device`)
/// with renders that live on the wgpu device: the network moves them and matches the reference.
#[test]
fn lpips_on_the_cpu_backend_scores_images_from_the_wgpu_device() {
    let Some(dir) = shared("lpips") else { return };
    let device = device();
    let expected: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("expected.json")).unwrap()).unwrap();
    let lpips = Lpips::load(
        &dir.join("alex.safetensors"),
        LpipsNet::Alex,
        &prisplat::device::cpu_device(),
    )
    .unwrap();
    assert_eq!(lpips.device(), prisplat::device::cpu_device());
    let reference = png(&dir.join("ex_ref.png"), &device);
    for p in ["p0", "p1"] {
        let other = png(&dir.join(format!("ex_{p}.png")), &device);
        let want = expected["alex"][format!("d_ref_{p}")].as_f64().unwrap();
        let d = lpips.distance_value(reference.clone(), other);
        assert!((d - want).abs() < 1e-3, "alex {p}: {d} vs {want}");
    }
}

#[test]
fn lpips_weights_of_the_wrong_shape_are_errors_naming_the_tensor() {
    use prisplat::weights::{HostTensor, read_safetensors, write_safetensors};
    let Some(dir) = shared("lpips") else { return };
    let good = read_safetensors(&dir.join("alex.safetensors")).unwrap();
    let out = common::temp_dir("lpips_shapes");
    std::fs::create_dir_all(&out).unwrap();
    // A head of the wrong width, a conv fed the wrong number of channels, a missing tensor.
    let narrowed = |name: &str, shape: Vec<usize>| {
        let mut t = good.clone();
        let n = shape.iter().product();
        let values = t[name].values[..n].to_vec();
        t.insert(name.to_string(), HostTensor { shape, values });
        t
    };
    let mut missing = good.clone();
    missing.remove("lin4.weight");
    for (tensors, needle) in [
        (narrowed("lin2.weight", vec![1, 100, 1, 1]), "lin2.weight"),
        (
            narrowed("features.3.weight", vec![192, 32, 5, 5]),
            "features.3.weight",
        ),
        (missing, "lin4.weight"),
    ] {
        let path = out.join("alex.safetensors");
        write_safetensors(&path, &tensors).unwrap();
        let err = match Lpips::load(&path, LpipsNet::Alex, &device()) {
            Ok(_) => panic!("{needle}: loaded"),
            Err(e) => format!("{e:#}"),
        };
        assert!(
            err.contains(needle) && err.contains("alex.safetensors"),
            "{err}"
        );
    }
    std::fs::remove_dir_all(out).ok();
}

#[test]
fn lpips_reproduces_the_reference_distances() {
    let Some(dir) = shared("lpips") else { return };
    let device = device();
    let expected: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("expected.json")).unwrap()).unwrap();
    let reference = png(&dir.join("ex_ref.png"), &device);
    for (net, file, key) in [
        (LpipsNet::Alex, "alex.safetensors", "alex"),
        (LpipsNet::Vgg16, "vgg16.safetensors", "vgg16"),
    ] {
        let lpips = Lpips::load(&dir.join(file), net, &device).unwrap();
        for p in ["p0", "p1"] {
            let other = png(&dir.join(format!("ex_{p}.png")), &device);
            let terms: Vec<f64> = lpips
                .layer_terms(reference.clone(), other.clone())
                .into_iter()
                .map(|t| t.into_scalar::<f32>() as f64)
                .collect();
            let want = expected[key][format!("d_ref_{p}")].as_f64().unwrap();
            let d = lpips.distance_value(reference.clone(), other);
            println!("LPIPS {key} ref-{p}: {d:.5} (expected {want})");
            assert!((d - want).abs() < 1e-3, "{key} {p}: {d} vs {want}");
            for (l, t) in terms.iter().enumerate() {
                let w = expected[key][format!("layers_ref_{p}")][l]
                    .as_f64()
                    .unwrap();
                assert!((t - w).abs() < 1e-3, "{key} {p} layer {l}: {t} vs {w}");
            }
        }
    }
    // A missing tensor is named.
    let err = Lpips::load(&dir.join("alex.safetensors"), LpipsNet::Vgg16, &device)
        .err()
        .unwrap();
    assert!(
        format!("{err:#}").contains("features.0.weight")
            || format!("{err:#}").contains("features.2"),
        "{err:#}"
    );
}

#[test]
fn ssim_and_psnr_match_a_numpy_reference() {
    let Some(dir) = shared("lpips") else { return };
    let device = device();
    let a = png(&dir.join("ex_ref.png"), &device);
    let b = png(&dir.join("ex_p0.png"), &device);
    // Values from a float64 numpy implementation of the same definitions (see docs/history/notebook-2026-12.md#tests-that-pin-numbers).
    let valid = ssim_value(a.clone(), b.clone(), SsimPadding::Valid);
    let zero = ssim_value(a.clone(), b.clone(), SsimPadding::Zero);
    let p = psnr(a.clone(), b);
    assert!((valid - 0.436_746).abs() < 1e-4, "valid SSIM {valid}");
    assert!((zero - 0.527_240).abs() < 1e-4, "zero-padded SSIM {zero}");
    assert!((p - 18.045_54).abs() < 1e-3, "PSNR {p}");
    assert!((ssim_value(a.clone(), a.clone(), SsimPadding::Valid) - 1.0).abs() < 1e-5);
    // The tensor-op path (used off CubeCL devices) gives the same numbers.
    let b = png(&dir.join("ex_p0.png"), &device);
    let tensor_valid = prisplat::metrics::ssim(a.clone(), b.clone(), SsimPadding::Valid)
        .into_scalar::<f32>() as f64;
    let tensor_zero = prisplat::metrics::ssim(a, b, SsimPadding::Zero).into_scalar::<f32>() as f64;
    assert!((tensor_valid - 0.436_746).abs() < 1e-4 && (tensor_zero - 0.527_240).abs() < 1e-4);
}

#[test]
fn fused_ssim_matches_the_tensor_op_ssim_and_its_gradient() {
    let device = device();
    for (h, w, seed) in [(7usize, 9usize, 1u64), (37, 50, 2), (64, 48, 3)] {
        let noise = |s: u64| {
            let mut x = s.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
            (0..h * w * 3)
                .map(|_| {
                    x ^= x << 13;
                    x ^= x >> 7;
                    x ^= x << 17;
                    (x % 10_000) as f32 / 10_000.0
                })
                .collect::<Vec<f32>>()
        };
        let a = Tensor::<3>::from_data(TensorData::new(noise(seed), [h, w, 3]), &device);
        let b = Tensor::<3>::from_data(TensorData::new(noise(seed + 7), [h, w, 3]), &device);
        let b = (a.clone() * 0.6 + b * 0.4).clamp(0.0, 1.0);
        let weights = Tensor::<3>::from_data(TensorData::new(noise(seed + 11), [h, w, 3]), &device);
        let run = |fused: bool| {
            let leaf = a.clone().autodiff().require_grad();
            let map = if fused {
                prisplat::fused_ssim::ssim_map_zero_padded(
                    leaf.clone(),
                    b.clone(),
                    &Default::default(),
                )
            } else {
                let m = prisplat::metrics::ssim_map(leaf.clone(), b.clone(), SsimPadding::Zero);
                m.reshape([3, h, w]).permute([1, 2, 0])
            };
            let loss = (map.clone() * weights.clone()).sum();
            let grads = loss.backward();
            (host(map.inner()), host(leaf.grad(&grads).unwrap()))
        };
        let (map_f, grad_f) = run(true);
        let (map_t, grad_t) = run(false);
        let max_diff = |x: &[f32], y: &[f32]| {
            x.iter()
                .zip(y)
                .map(|(p, q)| (p - q).abs())
                .fold(0.0f32, f32::max)
        };
        let scale = grad_t.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        println!(
            "fused SSIM {h}x{w}: map max diff {:.2e}, grad max diff {:.2e} (|grad|∞ {scale:.2e})",
            max_diff(&map_f, &map_t),
            max_diff(&grad_f, &grad_t)
        );
        assert!(max_diff(&map_f, &map_t) < 1e-4);
        assert!(max_diff(&grad_f, &grad_t) < 1e-3 * scale.max(1e-3));
    }
}

/// Params with one Adam step taken (so moments are non-zero).
fn params_with_moments(
    data: &prisplat::gaussians::GaussianData,
    device: &Device,
) -> GaussianParams {
    let mut params = GaussianParams::from_data(data, device);
    let leaves = params.leaves();
    let g = &leaves;
    let loss = g.means.clone().sum()
        + g.log_scales.clone().sum()
        + g.quats.clone().powi_scalar(2).sum()
        + g.sh_coeffs().sum()
        + g.opacity_logits.clone().sum();
    let grads = loss.backward();
    let rates = StepRates {
        means: 0.01,
        scaling: 0.01,
        rotation: 0.01,
        sh_dc: 0.01,
        sh_rest: 0.01,
        opacity: 0.01,
    };
    params.step(&gaussian_adam(1e-15), rates, &leaves, &grads);
    params
}

#[test]
fn densification_counts_and_optimizer_state_are_consistent() {
    let device = device();
    let n = 6;
    let mut data = prisplat::synthetic::random_gaussians(n, 1, 3);
    // Rows 0,1 small (clone), 2,3 large (split), 4 faint (prune), 5 untouched.
    for (i, s) in [-6.0f32, -6.0, 0.0, 0.0, -6.0, -6.0].iter().enumerate() {
        data.log_scales[i * 3..i * 3 + 3].copy_from_slice(&[*s; 3]);
    }
    data.opacity_logits = vec![2.0, 2.0, 2.0, 2.0, -8.0, 2.0];
    let mut params = params_with_moments(&data, &device);
    let m1_before = host(params.means.state.clone().unwrap().momentum.moment_1);
    let mut stats = DensityStats::zeros(n, &device);
    let f = |v: Vec<f32>| Tensor::<1>::from_data(TensorData::new(v, [n]), &device);
    stats.grad_sum = f(vec![1e-3, 1e-3, 1e-3, 1e-3, 0.0, 1e-5]);
    stats.visible_count = f(vec![1.0; n]);
    let config = prisplat::train::config::DensifyConfig {
        prune_large: false,
        ..Default::default()
    };
    let step = DensifyStep {
        config: &config,
        extent: 1.0,
        iteration: 100,
        max_gaussians: 1000,
        seed: 1,
    };
    let before = params.to_data();
    let report = densify_and_prune(&mut params, &stats, &step);
    assert_eq!(
        (report.cloned, report.split, report.pruned),
        (2, 2, 1),
        "{report:?}"
    );
    // 6 + 2 clones + 4 children − 2 split parents − 1 pruned = 9.
    assert_eq!(report.after, 9);
    assert_eq!(params.len(), 9);
    let m1 = host(params.means.state.clone().unwrap().momentum.moment_1);
    let m2 = host(
        params
            .opacity_logits
            .state
            .clone()
            .unwrap()
            .momentum
            .moment_2,
    );
    assert_eq!(m1.len(), 27);
    assert_eq!(m2.len(), 9);
    // Survivors in order: rows 0, 1, 5, then clones of 0 and 1, then 4 children.
    for (new_row, old_row) in [(0usize, 0usize), (1, 1), (2, 5)] {
        assert_eq!(
            &m1[new_row * 3..new_row * 3 + 3],
            &m1_before[old_row * 3..old_row * 3 + 3]
        );
    }
    assert!(
        m1[9..].iter().all(|&v| v == 0.0),
        "new Gaussians start with zero moments"
    );
    let after = params.to_data();
    assert_eq!(
        &after.means[9..15],
        &before.means[0..6],
        "clones copy their parents"
    );
    // Children are 1.6× smaller than their parent and near it.
    for c in 0..4 {
        let row = 5 + c;
        let parent = 2 + c / 2;
        assert!(
            (after.log_scales[row * 3] - (before.log_scales[parent * 3] - 1.6f32.ln())).abs()
                < 1e-5
        );
        let d: f32 = (0..3)
            .map(|k| (after.means[row * 3 + k] - before.means[parent * 3 + k]).powi(2))
            .sum::<f32>()
            .sqrt();
        assert!(d < 5.0, "child {c} is {d} from its parent");
    }
    // The budget caps growth, strongest gradients first.
    let mut params = params_with_moments(&data, &device);
    let step = DensifyStep {
        max_gaussians: 7,
        ..step
    };
    let report = densify_and_prune(&mut params, &stats, &step);
    assert_eq!(report.cloned + report.split, 1);
    assert_eq!(report.over_budget, 3);
    // Opacity reset caps opacities at 0.01 and zeroes their moments.
    reset_opacity(&mut params);
    let opacity: Vec<f32> = host(params.opacity_logits.value.clone())
        .iter()
        .map(|l| 1.0 / (1.0 + (-l).exp()))
        .collect();
    assert!(opacity.iter().all(|&o| o <= 0.010_001), "{opacity:?}");
    assert!(
        host(
            params
                .opacity_logits
                .state
                .clone()
                .unwrap()
                .momentum
                .moment_1
        )
        .iter()
        .all(|&v| v == 0.0)
    );
}

fn tiny_config() -> TrainConfig {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/tiny.toml");
    TrainConfig::load(&path).unwrap()
}

#[test]
fn builtin_scene_fit_reaches_the_psnr_floor_and_writes_every_output() {
    let device = device();
    let out = temp_dir("e2e");
    let FitOutcome::Finished(metrics) =
        fit(&fit_options(None, &out, tiny_config()), &device).unwrap()
    else {
        panic!("the fit did not finish")
    };
    println!(
        "tiny fit: test PSNR {:.2} dB, SSIM {:.4}, LPIPS {:?}, {} Gaussians, {:.1} s",
        metrics.mean.psnr,
        metrics.mean.ssim,
        metrics.mean.lpips,
        metrics.num_gaussians,
        metrics.wall_time_s
    );
    assert!(
        metrics.mean.psnr > 17.0,
        "test PSNR {} below the floor",
        metrics.mean.psnr
    );
    for file in [
        "scene.ply",
        "metrics.json",
        "report.md",
        "curve.svg",
        "config.toml",
        "checkpoint.safetensors",
        "compare/view_00.png",
        "renders/view_00.png",
    ] {
        assert!(out.join(file).is_file(), "{file} missing");
    }
    assert!(
        !out.join("curve.png").exists(),
        "no unlabelled PNG chart any more"
    );
    let svg = std::fs::read_to_string(out.join("curve.svg")).unwrap();
    assert!(svg.contains("iteration"), "the curve has its axis label");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    for key in ["psnr", "ssim", "lpips"] {
        assert!(json["mean"].get(key).is_some(), "mean.{key}");
    }
    assert!(json["views"][0]["name"].is_string() && json["views"][0]["psnr"].is_number());
    for key in [
        "wall_time_s",
        "peak_memory_bytes",
        "num_gaussians",
        "iterations",
    ] {
        assert!(json[key].is_number(), "{key}");
    }
    // The PLY holds the trained parameters: compare it with the final checkpoint's leaves.
    let data = prisplat::ply::read_ply(&out.join("scene.ply")).unwrap();
    let ckpt =
        prisplat::train::checkpoint::read_metadata(&out.join("checkpoint.safetensors")).unwrap();
    assert_eq!(ckpt["iteration"], "300");
    let bytes = std::fs::read(out.join("checkpoint.safetensors")).unwrap();
    let tensors = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let leaf = |name: &str| -> Vec<f32> {
        tensors
            .tensor(&format!("{name}.value"))
            .unwrap_or_else(|e| panic!("{name}: {e}"))
            .data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect()
    };
    assert!(data.len() > 100, "{} Gaussians in the PLY", data.len());
    assert_eq!(data.means, leaf("means"), "means");
    assert_eq!(data.log_scales, leaf("log_scales"), "log-scales");
    assert_eq!(data.opacity_logits, leaf("opacity_logits"), "opacities");
    assert_eq!(data.quats, leaf("quats"), "rotations");
    let dc: Vec<f32> = (0..data.len())
        .flat_map(|i| {
            let k = data.sh_coeffs.len() / data.len();
            data.sh_coeffs[i * k..i * k + 3].to_vec()
        })
        .collect();
    assert_eq!(dc, leaf("sh_dc"), "SH DC");
    // An existing run is never overwritten without --resume.
    let err = fit(&fit_options(None, &out, tiny_config()), &device)
        .unwrap_err()
        .to_string();
    assert!(err.contains("--resume"), "{err}");
    std::fs::remove_dir_all(out).ok();
}

#[test]
fn the_same_fit_twice_in_deterministic_mode_writes_the_same_scene_and_figures() {
    let device = device();
    let mut config = tiny_config();
    config.kernels.deterministic = true;
    // Past three densifications: any difference in a gradient would change which Gaussians
    // split.
    config.schedule.iterations = 140.into();
    let runs = ["deterministic_a", "deterministic_b"].map(|tag| {
        let out = temp_dir(tag);
        let FitOutcome::Finished(_) =
            fit(&fit_options(None, &out, config.clone()), &device).unwrap()
        else {
            panic!("the fit did not finish")
        };
        out
    });
    let ply = |run: &Path| std::fs::read(run.join("scene.ply")).unwrap();
    assert!(
        ply(&runs[0]) == ply(&runs[1]),
        "the two runs wrote different scene.ply files"
    );
    assert_eq!(fit_figures(&runs[0]), fit_figures(&runs[1]));
    for run in runs {
        std::fs::remove_dir_all(run).ok();
    }
}

#[test]
fn a_resumed_run_matches_the_uninterrupted_one() {
    let device = device();
    let mut config = tiny_config();
    config.schedule.iterations = 80.into();
    config.schedule.eval_every = 0;
    config.densify.stop = 70;
    let straight = temp_dir("straight");
    let FitOutcome::Finished(a) =
        fit(&fit_options(None, &straight, config.clone()), &device).unwrap()
    else {
        panic!()
    };
    let split = temp_dir("resumed");
    let mut first = fit_options(None, &split, config.clone());
    first.stop_after = Some(40);
    assert!(matches!(
        fit(&first, &device).unwrap(),
        FitOutcome::Interrupted { iteration: 40 }
    ));
    // The checkpoint carries the first session's peak memory, so the resumed run reports the
    // peak of both sessions.
    let meta =
        prisplat::train::checkpoint::read_metadata(&split.join("checkpoint.safetensors")).unwrap();
    let first_peak: u64 = meta["peak_memory_bytes"].parse().unwrap();
    let mut second = fit_options(None, &split, config.clone());
    second.resume = true;
    let FitOutcome::Finished(b) = fit(&second, &device).unwrap() else {
        panic!()
    };
    assert!(first_peak > 0 && b.peak_memory_bytes >= first_peak);
    println!(
        "straight {:.4} dB / {} G, resumed {:.4} dB / {} G",
        a.mean.psnr, a.num_gaussians, b.mean.psnr, b.num_gaussians
    );
    assert_eq!(a.iterations, b.iterations);
    // tiny.toml runs the deterministic mode: the resumed run is the same scene, bit for bit.
    assert!(config.kernels.deterministic);
    let ply = |run: &Path| std::fs::read(run.join("scene.ply")).unwrap();
    assert!(
        ply(&straight) == ply(&split),
        "the resumed run wrote another scene: {:.4} dB / {} G against {:.4} dB / {} G",
        b.mean.psnr,
        b.num_gaussians,
        a.mean.psnr,
        a.num_gaussians
    );
    assert_eq!(fit_figures(&straight), fit_figures(&split));
    // A different config cannot resume the run.
    let mut other = fit_options(
        None,
        &split,
        TrainConfig {
            loss: prisplat::train::config::LossConfig { ssim_weight: 0.5 },
            ..config
        },
    );
    other.resume = true;
    assert!(
        fit(&other, &device)
            .unwrap_err()
            .to_string()
            .contains("different configuration")
    );
    std::fs::remove_dir_all(straight).ok();
    std::fs::remove_dir_all(split).ok();
}

#[test]
fn every_preset_in_configs_parses_and_validates() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs");
    let mut count = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        let harmonizer = path
            .file_name()
            .is_some_and(|n| n.to_string_lossy().starts_with("harmonizer-"));
        if path.extension().is_some_and(|e| e == "toml") {
            if harmonizer {
                prisplat::harmonizer::train::HarmonizerPreset::load(&path)
                    .unwrap_or_else(|e| panic!("{e}"));
            } else {
                TrainConfig::load(&path).unwrap_or_else(|e| panic!("{e}"));
            }
            count += 1;
        }
    }
    assert!(
        count >= 9,
        "expected the demo, tiny, fast, cpu, dense, paper, bench and two harmonizer presets, found {count}"
    );
}

#[test]
fn fisher_densities_split_by_the_mask_and_centres_land_on_the_masked_pixels() {
    use prisplat::gaussians::Gaussians;
    use prisplat::train::support::view_fisher;
    let device = device();
    let data = prisplat::synthetic::random_gaussians(200, 0, 7);
    let gaussians = Gaussians::from_data(&data, &device);
    let camera = prisplat::synthetic::look_at(glam::Vec3::ZERO, glam::Vec3::Z, 64, 48, 60.0);
    // Left half static, right half masked.
    let mask: Vec<f32> = (0..48 * 64)
        .map(|p| if p % 64 < 32 { 1.0 } else { 0.0 })
        .collect();
    let mask = Tensor::<2>::from_data(TensorData::new(mask, [48, 64]), &device);
    let f = view_fisher(&gaussians, &camera, mask, 0);
    let all = view_fisher(&gaussians, &camera, Tensor::<2>::ones([48, 64], &device), 0);
    let (mut left, mut right) = (0, 0);
    for k in 0..200 {
        // The two halves add up to the unmasked density.
        let sum = f.clean[k] + f.distractor[k];
        assert!(
            (sum - all.clean[k]).abs() <= 1e-4 * all.clean[k].max(1e-3),
            "Gaussian {k}: {sum} vs {}",
            all.clean[k]
        );
        assert_eq!(all.distractor[k], 0.0);
        assert!(!all.centre_on_distractor[k]);
        let m = &data.means[k * 3..k * 3 + 3];
        let p = camera.rotation * glam::Vec3::new(m[0], m[1], m[2]) + camera.translation;
        let u = camera.fx * p.x / p.z + camera.cx;
        if f.centre_on_distractor[k] {
            assert!(u >= 32.0, "Gaussian {k} projects to u = {u}");
            right += 1;
        } else if (0.0..32.0).contains(&u) {
            left += 1;
        }
    }
    assert!(left > 0 && right > 0, "{left} left, {right} right");
}

/// The built-in scene's Gaussians and four 32×24 views rendered from them.
fn small_builtin_views(
    device: &Device,
) -> (
    prisplat::gaussians::GaussianData,
    Vec<prisplat::train::TrainView>,
) {
    let (truth, cameras) = prisplat::synthetic::builtin_scene(4, 32, 24, 0);
    let gaussians = prisplat::gaussians::Gaussians::from_data(&truth, device);
    let views = cameras
        .iter()
        .enumerate()
        .map(|(i, c)| {
            let rgb = host(prisplat::render::render(&gaussians, c, &Default::default()).rgb);
            prisplat::train::TrainView::new(&format!("v{i}"), c.clone(), &rgb, device)
        })
        .collect();
    (truth, views)
}

#[test]
fn in_run_evaluations_see_the_model_before_an_opacity_reset() {
    use prisplat::train::Trainer;
    let device = device();
    let mut config = tiny_config();
    config.densify.opacity_reset_interval = 3;
    config.densify.start = 1000; // no densification, only the reset
    config.schedule.iterations = 50.into();
    let (truth, views) = small_builtin_views(&device);
    let mut init = truth.clone();
    init.opacity_logits.iter_mut().for_each(|o| *o = 3.0); // opacity 0.95
    let mut trainer = Trainer::new(config, &init, views, 1.0, &device).unwrap();
    let max_opacity = |t: &Trainer| {
        t.params
            .to_data()
            .opacity_logits
            .iter()
            .map(|&o| 1.0 / (1.0 + (-o).exp()))
            .fold(0.0f32, f32::max)
    };
    trainer.step().unwrap();
    trainer.step().unwrap();
    assert!(trainer.resets_opacity_at(3));
    let mut seen = None;
    trainer
        .step_then(|t| {
            assert_eq!(t.iteration, 3);
            seen = Some(max_opacity(t));
        })
        .unwrap();
    let before = seen.expect("the hook ran");
    assert!(
        before > 0.5,
        "the hook saw opacities {before} (already reset?)"
    );
    assert!(
        max_opacity(&trainer) <= 0.0101,
        "the reset ran after the hook"
    );
}

/// The plain strategy with an event that fails once, after iteration `fail_at`.
struct FailingOnce {
    plain: prisplat::train::strategy::plain::PlainTargets,
    fail_at: usize,
    failed: bool,
}

impl prisplat::train::strategy::MethodStrategy for FailingOnce {
    fn method(&self) -> prisplat::train::stages::Method {
        self.plain.method()
    }
    fn target(
        &mut self,
        input: prisplat::train::strategy::TargetInput,
    ) -> prisplat::train::strategy::StepTarget {
        self.plain.target(input)
    }
    fn after_update(
        &mut self,
        context: prisplat::train::strategy::UpdateContext,
    ) -> anyhow::Result<Option<prisplat::train::strategy::EventOutcome>> {
        if context.iteration == self.fail_at && !self.failed {
            self.failed = true;
            anyhow::bail!("the test's event fails once");
        }
        Ok(None)
    }
    fn may_fail_after(&self, iteration: usize) -> bool {
        iteration == self.fail_at
    }
    fn fitted_pixels(&self, index: usize, view: &prisplat::train::TrainView) -> Option<Tensor<2>> {
        self.plain.fitted_pixels(index, view)
    }
    fn keep(&self) -> prisplat::train::strategy::KeptMethodState {
        Box::new(())
    }
    fn restore(&mut self, _kept: prisplat::train::strategy::KeptMethodState) {}
    fn as_any(&self) -> &dyn std::any::Any {
        self
    }
    fn as_any_mut(&mut self) -> &mut dyn std::any::Any {
        self
    }
}

#[test]
fn a_failed_step_names_its_stage_and_puts_the_state_before_it_back() {
    use prisplat::train::Trainer;
    let device = device();
    let mut config = tiny_config();
    config.schedule.iterations = 20.into();
    config.densify.start = 2;
    config.densify.interval = 3; // densification at 3, 6, …: the failing step 6 densifies too
    let (_, views) = small_builtin_views(&device);
    let init = prisplat::synthetic::random_gaussians(300, 1, 4);
    let strategy = Box::new(FailingOnce {
        plain: prisplat::train::strategy::plain::PlainTargets,
        fail_at: 6,
        failed: false,
    });
    let mut trainer = Trainer::with_strategy(config, strategy, &init, views, 1.0, &device).unwrap();
    for _ in 0..5 {
        trainer.step().unwrap();
    }
    let before = trainer.params.to_data();
    let error = trainer.step().unwrap_err();
    assert_eq!((error.stage, error.iteration), ("harmonisation event", 6));
    assert!(error.restored);
    assert!(
        error.to_string().contains("iteration 6") && error.to_string().contains("fails once"),
        "{error}"
    );
    assert_eq!(trainer.iteration, 5, "back before the failed step");
    let after = trainer.params.to_data();
    assert_eq!(after.means, before.means, "the update was undone");
    assert_eq!(after.opacity_logits, before.opacity_logits);
    // The same step again (the cause gone) runs to the end.
    let step = trainer.step().unwrap();
    assert_eq!(step.iteration, 6);
    assert!(step.densified.is_some(), "the step's density control ran");
    while !trainer.finished() {
        trainer.step().unwrap();
    }
    assert_eq!(trainer.iteration, 20);
    // tiny.toml's deterministic mode: the retried run ends where a run that never failed does,
    // bit for bit (the failed step left no trace: parameters, moments, statistics, seeds).
    let config = trainer.config.clone();
    let views = trainer.views.clone();
    let mut straight = Trainer::new(config, &init, views, 1.0, &device).unwrap();
    while !straight.finished() {
        straight.step().unwrap();
    }
    let (a, b) = (trainer.params.to_data(), straight.params.to_data());
    assert_eq!(
        a.means, b.means,
        "the retried run's means differ from a run without failure"
    );
    assert_eq!(a.sh_coeffs, b.sh_coeffs);
    assert_eq!(a.opacity_logits, b.opacity_logits);
}

#[test]
fn a_checkpoint_whose_tensors_disagree_in_shape_is_refused_naming_the_tensor() {
    use prisplat::train::Trainer;
    use prisplat::train::checkpoint;
    use safetensors::{Dtype, SafeTensors, tensor::TensorView};
    let device = device();
    let config = tiny_config();
    let (_, views) = small_builtin_views(&device);
    let init = prisplat::synthetic::random_gaussians(300, 1, 4);
    let mut trainer = Trainer::new(config.clone(), &init, views.clone(), 1.0, &device).unwrap();
    trainer.step().unwrap();
    let dir = temp_dir("bad_shapes");
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("ckpt.safetensors");
    checkpoint::save(&file, &trainer, &Default::default()).unwrap();
    let bytes = std::fs::read(&file).unwrap();
    // `key` rewritten with `shape` (its first values kept).
    let tampered = |key: &str, shape: Vec<usize>| -> Vec<u8> {
        let file = SafeTensors::deserialize(&bytes).unwrap();
        let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
        let n: usize = shape.iter().product();
        let owned: Vec<(String, Vec<usize>, Vec<u8>)> = file
            .tensors()
            .into_iter()
            .map(|(name, view)| {
                if name == key {
                    (name, shape.clone(), view.data()[..4 * n].to_vec())
                } else {
                    (name, view.shape().to_vec(), view.data().to_vec())
                }
            })
            .collect();
        let views: Vec<(String, TensorView)> = owned
            .iter()
            .map(|(k, s, d)| {
                (
                    k.clone(),
                    TensorView::new(Dtype::F32, s.clone(), d).unwrap(),
                )
            })
            .collect();
        safetensors::serialize(views, header.metadata().clone()).unwrap()
    };
    let n = trainer.params.len();
    for (key, shape, needle) in [
        ("stats.grad_sum", vec![n - 1], "stats.grad_sum"),
        ("quats.value", vec![n, 3], "quats"),
        ("opacity_logits.value", vec![n - 2], "opacity_logits"),
    ] {
        std::fs::write(&file, tampered(key, shape)).unwrap();
        let mut restored =
            Trainer::new(config.clone(), &init, views.clone(), 1.0, &device).unwrap();
        let err = format!("{:#}", checkpoint::load(&file, &mut restored).unwrap_err());
        assert!(
            err.contains(needle) && err.contains("ckpt.safetensors"),
            "{key}: {err}"
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_checkpoint_restores_the_trainer_bit_for_bit_and_the_next_loss_repeats() {
    use prisplat::train::Trainer;
    use prisplat::train::checkpoint;
    use prisplat::train::params::ParamTensor;
    let device = device();
    let mut config = tiny_config();
    config.exposure.mode = prisplat::train::config::ExposureMode::Affine;
    config.exposure.start = 1;
    config.densify.start = 2;
    config.densify.interval = 3;
    let (_, views) = small_builtin_views(&device);
    let init = prisplat::synthetic::random_gaussians(300, 1, 4);
    let mut straight = Trainer::new(config.clone(), &init, views.clone(), 1.0, &device).unwrap();
    for _ in 0..5 {
        straight.step().unwrap(); // one densification (step 3) with statistics accumulated after it
    }
    let dir = temp_dir("bitwise");
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("ckpt.safetensors");
    checkpoint::save(&file, &straight, &Default::default()).unwrap();
    let mut restored = Trainer::new(config, &init, views, 1.0, &device).unwrap();
    checkpoint::load(&file, &mut restored).unwrap();
    std::fs::remove_dir_all(&dir).ok();

    let bits = |t: Tensor<1>| -> Vec<u32> { host(t).iter().map(|v| v.to_bits()).collect() };
    let flat = |p: &ParamTensor<2>| bits(p.value.clone().flatten(0, 1));
    fn moments<const D: usize>(p: &ParamTensor<D>) -> (usize, Vec<u32>, Vec<u32>) {
        let s = p.state.as_ref().expect("Adam state after 5 steps");
        let m = &s.momentum;
        let b = |t: &Tensor<D>| -> Vec<u32> {
            host(t.clone().reshape([t.shape().num_elements()]))
                .iter()
                .map(|v| v.to_bits())
                .collect()
        };
        (m.time, b(&m.moment_1), b(&m.moment_2))
    }
    let (a, b) = (&straight.params, &restored.params);
    assert_eq!(restored.iteration, 5, "schedule position");
    assert_eq!(flat(&a.means), flat(&b.means), "means");
    assert_eq!(flat(&a.log_scales), flat(&b.log_scales), "log-scales");
    assert_eq!(flat(&a.quats), flat(&b.quats), "quaternions");
    assert_eq!(
        bits(a.opacity_logits.value.clone()),
        bits(b.opacity_logits.value.clone()),
        "opacities"
    );
    assert_eq!(
        moments(&a.means),
        moments(&b.means),
        "Adam moments of the means"
    );
    assert_eq!(
        moments(&a.sh_dc),
        moments(&b.sh_dc),
        "Adam moments of SH DC"
    );
    assert_eq!(
        moments(&a.opacity_logits),
        moments(&b.opacity_logits),
        "Adam opacity"
    );
    for (name, x, y) in [
        (
            "grad_sum",
            &straight.stats.grad_sum,
            &restored.stats.grad_sum,
        ),
        (
            "visible_count",
            &straight.stats.visible_count,
            &restored.stats.visible_count,
        ),
        (
            "max_radius",
            &straight.stats.max_radius,
            &restored.stats.max_radius,
        ),
    ] {
        assert_eq!(
            bits(x.clone()),
            bits(y.clone()),
            "density statistics {name}"
        );
    }
    for (i, (x, y)) in straight
        .exposure
        .views
        .iter()
        .zip(&restored.exposure.views)
        .enumerate()
    {
        assert_eq!(bits(x.value.clone()), bits(y.value.clone()), "exposure {i}");
        assert_eq!(moments(x), moments(y), "exposure {i} moments");
    }
    // The next step's loss is computed in the forward pass from identical state: the blend
    // is sequential per pixel, so it repeats bit for bit (later steps may differ in the last
    // bits: the backward's float atomics add in no fixed order).
    let (l1, l2) = (straight.step().unwrap().loss, restored.step().unwrap().loss);
    assert_eq!(l1.to_bits(), l2.to_bits(), "next loss {l1} vs {l2}");
}

/// A procedural benchmark scene (64×48, 8 training views) whose training photos all carry a
/// magenta square at pixels `SQUARE` (the same place in every photo, so a fit learns it as
/// floaters before each camera); with `masked`, a `masks/` folder marks the square "ignore".
/// Returns each training view's camera and clean image.
fn scene_with_a_square(
    dir: &Path,
    masked: bool,
    device: &Device,
) -> Vec<(prisplat::camera::Camera, Vec<f32>)> {
    use prisplat::scene::Split;
    use prisplat::scene::benchmark::{BenchmarkSource, BenchmarkSpec, generate, write};
    let spec = BenchmarkSpec {
        source: BenchmarkSource::Procedural {
            width: 64,
            height: 48,
            train_views: 8,
            test_views: 2,
        },
        occlusion: 0.01,
        exposure_jitter: 0.0,
        seed: 11,
        texture_photos: None,
    };
    let bench = generate(&spec, device).unwrap();
    write(&bench, dir, false).unwrap();
    let mut views = Vec::new();
    for view in bench.views.iter().filter(|v| v.split == Split::Train) {
        let (w, h) = (view.image.width, view.image.height);
        // The clean image with the square: no other distractor.
        let mut rgb = view.clean.rgb.clone();
        let mut keep = vec![1.0f32; w * h];
        for y in SQUARE.1..SQUARE.1 + SQUARE.2 {
            for x in SQUARE.0..SQUARE.0 + SQUARE.2 {
                rgb[(y * w + x) * 3..(y * w + x) * 3 + 3].copy_from_slice(&MAGENTA);
                keep[y * w + x] = 0.0;
            }
        }
        let bytes: Vec<u8> = rgb.iter().map(|v| (v * 255.0).round() as u8).collect();
        image::RgbImage::from_raw(w as u32, h as u32, bytes)
            .unwrap()
            .save(dir.join(format!("images/{}.png", view.name)))
            .unwrap();
        if masked {
            std::fs::create_dir_all(dir.join("masks")).unwrap();
            prisplat::scene::benchmark::save_gray(
                &keep,
                w,
                h,
                &dir.join(format!("masks/{}.png", view.name)),
            )
            .unwrap();
        }
        views.push((view.camera.clone(), view.clean.rgb.clone()));
    }
    views
}

/// `(x, y, side)` of the square, pixels.
const SQUARE: (usize, usize, usize) = (20, 14, 14);
const MAGENTA: [f32; 3] = [1.0, 0.0, 1.0];

#[test]
fn a_users_masks_folder_keeps_a_masked_square_out_of_the_fit() {
    use prisplat::gaussians::Gaussians;
    use prisplat::render::{RenderOptions, render};
    let device = device();
    // Per run: mean distance inside the square (its 2-pixel border left out) of the training
    // views' renders to the pasted magenta and to the clean scene.
    let mut distances = Vec::new();
    for masked in [false, true] {
        let data = temp_dir(&format!("square_data_{masked}"));
        let views = scene_with_a_square(&data, masked, &device);
        let mut config = tiny_config();
        config.schedule.eval_every = 0;
        config.data.downscale = 1.0;
        let out = temp_dir(&format!("square_fit_{masked}"));
        let FitOutcome::Finished(_) =
            fit(&fit_options(Some(&data), &out, config), &device).unwrap()
        else {
            panic!("the fit did not finish")
        };
        let scene = prisplat::ply::read_ply(&out.join("scene.ply")).unwrap();
        let gaussians = Gaussians::from_data(&scene, &device);
        let (mut to_magenta, mut to_clean, mut count) = (0.0f64, 0.0f64, 0.0f64);
        for (camera, clean) in &views {
            let rgb = host(render(&gaussians, camera, &RenderOptions::default()).rgb);
            let w = camera.width as usize;
            for y in SQUARE.1 + 2..SQUARE.1 + SQUARE.2 - 2 {
                for x in SQUARE.0 + 2..SQUARE.0 + SQUARE.2 - 2 {
                    for c in 0..3 {
                        let v = rgb[(y * w + x) * 3 + c].clamp(0.0, 1.0) as f64;
                        to_magenta += (v - MAGENTA[c] as f64).abs();
                        to_clean += (v - clean[(y * w + x) * 3 + c] as f64).abs();
                    }
                    count += 3.0;
                }
            }
        }
        distances.push((to_magenta / count, to_clean / count));
        for d in [data, out] {
            std::fs::remove_dir_all(d).ok();
        }
    }
    println!(
        "square, mean |render − magenta|, |render − clean|: without masks {:?}, with {:?}",
        distances[0], distances[1]
    );
    // Measured 2026-12-24: without masks (0.369, 0.202), with (0.568, 0.042).
    let ((magenta_a, clean_a), (magenta_b, clean_b)) = (distances[0], distances[1]);
    assert!(
        magenta_a < magenta_b - 0.1,
        "without masks the fit should learn the square: {distances:?}"
    );
    assert!(
        clean_b < 0.08 && clean_b < 0.5 * clean_a,
        "with masks the square should show the scene behind it: {distances:?}"
    );
}

#[test]
fn photos_kept_8_bit_on_the_host_or_read_from_the_cache_fit_the_same_scene_as_on_the_device() {
    use prisplat::train::config::ImageStorage;
    let device = device();
    let data = temp_dir("storage_data");
    scene_with_a_square(&data, false, &device);
    let cache = temp_dir("storage_cache");
    let runs = [ImageStorage::Device, ImageStorage::Host, ImageStorage::Disk].map(|storage| {
        let mut config = tiny_config();
        config.schedule.iterations = 100.into();
        config.schedule.eval_every = 0;
        config.data.downscale = 1.0;
        config.data.image_storage = storage;
        // Fewer device copies than views: every step's view is uploaded again.
        config.data.image_cache_views = 2;
        let out = temp_dir(&format!("storage_{storage:?}"));
        let mut options = fit_options(Some(&data), &out, config);
        if storage == ImageStorage::Disk {
            options.cache_dir = Some(cache.clone());
        }
        let FitOutcome::Finished(_) = fit(&options, &device).unwrap() else {
            panic!("the fit did not finish")
        };
        out
    });
    let ply = |run: &Path| std::fs::read(run.join("scene.ply")).unwrap();
    for (run, what) in runs[1..].iter().zip(["host-stored", "disk-read"]) {
        assert!(
            ply(&runs[0]) == ply(run),
            "{what} photos fitted another scene"
        );
        assert_eq!(fit_figures(&runs[0]), fit_figures(run), "{what}");
    }
    // Disk storage needs the image cache.
    let mut config = tiny_config();
    config.data.image_storage = ImageStorage::Disk;
    let err = fit(
        &fit_options(Some(&data), &temp_dir("storage_nocache"), config),
        &device,
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("--no-cache"), "{err}");
    for d in runs.into_iter().chain([data, cache]) {
        std::fs::remove_dir_all(d).ok();
    }
}
