//! The distractor benchmark and the mask MLP: determinism, mask/image alignment, parameter
//! errors, gradient isolation of the MLP, frozen features, and a small masked fit that writes
//! mask scores and resumes to the same result.

#![allow(deprecated)] // TensorData::into_vec, as in the library

#[path = "../common/mod.rs"]
mod common;
use burn::tensor::{Device, Tensor, TensorData};
use common::{fit_figures, fit_options, shared, temp_dir};
use prisplat::fit::{FitOutcome, fit};
use prisplat::mask::config::{BackboneKind, FeatureDevice, MaskConfig};
use prisplat::mask::{DistractorMask, Supervision};
use prisplat::scene::Split;
use prisplat::scene::benchmark::{
    BenchmarkSource, BenchmarkSpec, GROUND_TRUTH_MASKS, MASK_ALPHA_THRESHOLD, generate, read_mask,
    write,
};
use prisplat::train::TrainConfig;
use prisplat::train::loss::masked_photometric_loss;
use prisplat::train::stages::Method;
use prisplat::train::strategy::prisplat::PrisplatStrategy;
use std::path::Path;

fn device() -> Device {
    prisplat::device::wgpu_device()
}

fn host<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().convert::<f32>().into_vec().unwrap()
}

fn small_spec(occlusion: f32, seed: u64) -> BenchmarkSpec {
    BenchmarkSpec {
        source: BenchmarkSource::Procedural {
            width: 64,
            height: 48,
            train_views: 8,
            test_views: 2,
        },
        occlusion,
        exposure_jitter: 0.1,
        seed,
        texture_photos: shared("sacre_coeur/images"),
    }
}

#[test]
fn the_benchmark_is_deterministic_and_its_files_align() {
    let device = device();
    let a = generate(&small_spec(0.15, 7), &device).unwrap();
    let b = generate(&small_spec(0.15, 7), &device).unwrap();
    let c = generate(&small_spec(0.15, 8), &device).unwrap();
    for (x, y) in a.views.iter().zip(&b.views) {
        assert_eq!(x.image, y.image, "{} differs between runs", x.name);
        assert_eq!(x.distractor_alpha, y.distractor_alpha);
    }
    assert!(
        a.views
            .iter()
            .zip(&c.views)
            .any(|(x, y)| x.image != y.image),
        "the seed matters"
    );
    let coverage = a.mean_coverage();
    assert!((0.07..0.25).contains(&coverage), "coverage {coverage}");
    for v in &a.views {
        match v.split {
            // Test views are clean; train views equal the clean render (× exposure gain) wherever
            // no distractor touches them, and differ where one covers them.
            Split::Test => {
                assert_eq!(v.image, v.clean);
                assert!(v.distractor_alpha.iter().all(|&a| a == 0.0));
            }
            Split::Train => {
                let mut differs = 0;
                let mut covered = 0;
                for (i, &alpha) in v.distractor_alpha.iter().enumerate() {
                    for k in 0..3 {
                        let shown = v.image.rgb[i * 3 + k];
                        let clean =
                            ((v.clean.rgb[i * 3 + k] * v.gain).min(1.0) * 255.0).round() / 255.0;
                        if alpha == 0.0 {
                            assert!((shown - clean).abs() <= 1.5 / 255.0, "{} pixel {i}", v.name);
                        }
                    }
                    if alpha > MASK_ALPHA_THRESHOLD {
                        covered += 1;
                        let d: f32 = (0..3)
                            .map(|k| (v.image.rgb[i * 3 + k] - v.clean.rgb[i * 3 + k]).abs())
                            .sum();
                        differs += usize::from(d > 1e-3);
                    }
                }
                assert!(covered > 0, "{} has no distractor", v.name);
                assert!(
                    differs * 10 >= covered * 8,
                    "{}: distractors barely change the image",
                    v.name
                );
            }
        }
    }
    // On disk: the mask PNG is the alpha, the image PNG the view; the loader finds the split.
    let dir = temp_dir("layout");
    write(&a, &dir, false).unwrap();
    let err = write(&a, &dir, false).unwrap_err().to_string();
    assert!(err.contains("--overwrite"), "{err}");
    let train = a.views.iter().find(|v| v.split == Split::Train).unwrap();
    let mask = read_mask(
        &dir.join(GROUND_TRUTH_MASKS)
            .join(format!("{}.png", train.name)),
        64,
        48,
    )
    .unwrap();
    assert_eq!(mask, train.distractor_alpha);
    let scene = prisplat::scene::load_scene(&dir, &Default::default()).unwrap();
    assert_eq!(scene.train_views().count(), 8);
    assert_eq!(scene.views.len(), 10);
    std::fs::remove_dir_all(dir).ok();
}

#[test]
fn bad_benchmark_parameters_get_clear_errors() {
    let device = device();
    for (occlusion, needle) in [
        (1.2, "occlusion"),
        (0.0, "occlusion"),
        (f32::NAN, "occlusion"),
    ] {
        let err = generate(&small_spec(occlusion, 0), &device)
            .unwrap_err()
            .to_string();
        assert!(err.contains(needle), "{err}");
    }
    let mut spec = small_spec(0.1, 0);
    spec.source = BenchmarkSource::Procedural {
        width: 64,
        height: 48,
        train_views: 0,
        test_views: 2,
    };
    let err = generate(&spec, &device).unwrap_err().to_string();
    assert!(err.contains("train views = 0"), "{err}");
    spec.exposure_jitter = -1.0;
    assert!(
        generate(&spec, &device)
            .unwrap_err()
            .to_string()
            .contains("exposure")
    );
}

fn views_of(spec: &BenchmarkSpec, device: &Device) -> (Vec<Tensor<3>>, Vec<Tensor<3>>) {
    let bench = generate(spec, device).unwrap();
    let tensor = |i: &prisplat::scene::benchmark::HostImage| {
        Tensor::from_data(
            TensorData::new(i.rgb.clone(), [i.height, i.width, 3]),
            device,
        )
    };
    bench
        .views
        .iter()
        .filter(|v| v.split == Split::Train)
        .map(|v| (tensor(&v.image), tensor(&v.clean)))
        .unzip()
}

#[test]
fn the_flex_cpu_backend_extracts_the_same_mobilenet_features_as_the_wgpu_device() {
    // The backbone runs on `device::cpu_device()` (Flex) beside a CPU Vulkan driver and on the
    // render device on a GPU: both must give the same features.
    let Some(weights) = shared("mobilenet_v2/mobilenet_v2.safetensors") else {
        return;
    };
    use prisplat::mask::backbone::Backbone;
    let (reference, flex) = (device(), prisplat::device::cpu_device());
    let (images, _) = views_of(&small_spec(0.2, 7), &device());
    let (h, w) = (images[0].dims()[0], images[0].dims()[1]);
    let pixels = host(images[0].clone());
    let features = |d: &Device| {
        host(
            Backbone::mobilenet_v2(&weights, &[6, 13], d)
                .unwrap()
                .features(
                    Tensor::from_data(TensorData::new(pixels.clone(), [h, w, 3]), d),
                    12,
                ),
        )
    };
    let (a, b) = (features(&reference), features(&flex));
    assert_eq!(a.len(), b.len());
    let scale = a.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    let largest = a
        .iter()
        .zip(&b)
        .fold(0.0f32, |m, (x, y)| m.max((x - y).abs()));
    assert!(
        largest <= 1e-3 * scale.max(1.0),
        "Flex differs from wgpu by {largest} (features up to {scale})"
    );
}

#[test]
fn mobilenet_weights_with_short_batch_norm_tensors_are_errors_naming_the_tensor() {
    use prisplat::mask::backbone::Backbone;
    use prisplat::weights::{HostTensor, read_safetensors, write_safetensors};
    let Some(weights) = shared("mobilenet_v2/mobilenet_v2.safetensors") else {
        return;
    };
    let good = read_safetensors(&weights).unwrap();
    let dir = temp_dir("short_bn");
    std::fs::create_dir_all(&dir).unwrap();
    for name in [
        "features.0.1.bias",
        "features.0.1.running_mean",
        "features.0.1.running_var",
    ] {
        let mut tensors = good.clone();
        let short = tensors[name].values[..3].to_vec();
        tensors.insert(
            name.to_string(),
            HostTensor {
                shape: vec![3],
                values: short,
            },
        );
        let path = dir.join("mobilenet_v2.safetensors");
        write_safetensors(&path, &tensors).unwrap();
        let err = match Backbone::mobilenet_v2(&path, &[6], &prisplat::device::cpu_device()) {
            Ok(_) => panic!("{name}: loaded"),
            Err(e) => format!("{e:#}"),
        };
        assert!(err.contains(name) && err.contains("entries"), "{err}");
    }
    std::fs::remove_dir_all(dir).ok();
}

#[test]
fn the_mlp_learns_only_from_its_own_loss_and_features_stay_frozen() {
    let device = device();
    let (images, cleans) = views_of(&small_spec(0.2, 1), &device);
    let config = MaskConfig {
        // The random CNN needs no weights file, so this runs without ../shared too.
        backbone: BackboneKind::RandomCnn,
        fine_grid: 8,
        coarse_grid: 4,
        ..MaskConfig::default()
    };
    let mut mask = DistractorMask::new(&config, &images, 0, &device).unwrap();
    let features_before = host(mask.backbone.features(images[0].clone(), 8));
    let (h, w) = (48, 64);
    // The "render": an autodiff leaf standing in for the rasterizer output.
    let render = cleans[0].clone().autodiff().require_grad();
    let loss_mask = mask.loss_mask(0, h, w);
    assert_eq!(
        loss_mask.device(),
        device,
        "the loss mask comes back to the training device"
    );
    let photometric = masked_photometric_loss(
        render.clone(),
        images[0].clone(),
        loss_mask,
        0.2,
        &Default::default(),
    );
    let mlp_loss = mask.supervision_loss(
        0,
        render.clone().detach().inner(),
        images[0].clone(),
        100,
        67.0,
        Supervision::Coarse,
    );
    // The MLP's loss is its own graph on the feature device: its backward reaches the MLP and
    // not the render, and the photometric loss's reaches the render and not the MLP.
    assert_eq!(mlp_loss.total.device(), mask.feature_device);
    let grads = mlp_loss.total.backward();
    assert!(
        render.grad(&grads).is_none(),
        "the MLP loss reached the render"
    );
    let photometric_grads = photometric.backward();
    assert!(render.grad(&photometric_grads).is_some());
    let weights_before = host(mask.mlp.hidden_weight.value.clone());
    mask.step(&mlp_loss.leaves, &photometric_grads);
    assert_eq!(
        weights_before,
        host(mask.mlp.hidden_weight.value.clone()),
        "the photometric loss moved the MLP"
    );
    mask.step(&mlp_loss.leaves, &grads);
    let weights_after = host(mask.mlp.hidden_weight.value.clone());
    assert!(weights_before != weights_after, "the MLP was not updated");
    assert_eq!(
        features_before,
        host(mask.backbone.features(images[0].clone(), 8)),
        "features changed"
    );

    // The step is the plain Adam step of that loss: a fresh mask, stepped by hand, agrees.
    let mut fresh = DistractorMask::new(&config, &images, 0, &device).unwrap();
    let fresh_loss = fresh.supervision_loss(
        0,
        render.clone().detach().inner(),
        images[0].clone(),
        100,
        67.0,
        Supervision::Coarse,
    );
    let fresh_grads = fresh_loss.total.backward();
    let mut fresh_stepped = fresh.mlp.clone();
    let adam = burn::optim::AdamConfig::new().with_epsilon(1e-8).build();
    fresh_stepped.step(&adam, config.lr, &fresh_loss.leaves, &fresh_grads);
    let expected = host(fresh_stepped.hidden_weight.value);
    for (a, b) in weights_after.iter().zip(&expected) {
        assert!((a - b).abs() < 1e-6, "MLP step {a} vs own-loss step {b}");
    }
}

/// The mask on the CPU tensor backend beside the training device (the default beside lavapipe)
/// computes what it computes on the training device itself: the supervision loss, the
/// probability and the loss mask, before and after one MLP step.
#[test]
fn the_mask_on_the_cpu_backend_matches_the_mask_on_the_training_device() {
    let device = device();
    let (images, cleans) = views_of(&small_spec(0.2, 2), &device);
    let (h, w) = (48, 64);
    let on = |feature_device: FeatureDevice| {
        let config = MaskConfig {
            backbone: BackboneKind::RandomCnn,
            fine_grid: 8,
            coarse_grid: 4,
            feature_device,
            ..MaskConfig::default()
        };
        let mut mask = DistractorMask::new(&config, &images, 0, &device).unwrap();
        let mut losses = Vec::new();
        for (iteration, supervision) in [(10, Supervision::Coarse), (11, Supervision::Fine)] {
            let loss = mask.supervision_loss(
                1,
                cleans[1].clone(),
                images[1].clone(),
                iteration,
                67.0,
                supervision,
            );
            losses.push(loss.total.clone().inner().into_scalar::<f32>());
            let grads = loss.total.backward();
            mask.step(&loss.leaves, &grads);
        }
        let probability = mask.probability(1, h, w);
        assert_eq!(probability.device(), device);
        (
            mask.feature_device.clone(),
            losses,
            host(probability),
            host(mask.loss_mask(1, h, w)),
        )
    };
    let (cpu, cpu_losses, cpu_probability, cpu_mask) = on(FeatureDevice::Cpu);
    let (train, train_losses, train_probability, train_mask) = on(FeatureDevice::Train);
    assert_ne!(cpu, train, "the two runs used one device");
    for (a, b) in cpu_losses.iter().zip(&train_losses) {
        assert!((a - b).abs() < 1e-4 * b.abs().max(1.0), "loss {a} vs {b}");
    }
    let worst = cpu_probability
        .iter()
        .zip(&train_probability)
        .map(|(a, b)| (a - b).abs())
        .fold(0f32, f32::max);
    assert!(worst < 1e-4, "probabilities differ by {worst}");
    // Both masks are binary; a probability within 1e-4 of the threshold may flip a pixel.
    let flipped = cpu_mask
        .iter()
        .zip(&train_mask)
        .filter(|(a, b)| a != b)
        .count();
    assert!(flipped <= 9, "{flipped} loss-mask pixels differ");
    let spread = cpu_probability.iter().fold(0f32, |m, v| m.max(*v))
        - cpu_probability.iter().fold(1f32, |m, v| m.min(*v));
    assert!(
        spread > 1e-3,
        "a constant probability map would pass trivially ({spread})"
    );
}

fn bench_config() -> TrainConfig {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/tiny.toml");
    let mut config = TrainConfig::load(&path).unwrap();
    config.schedule.iterations = 60.into();
    config.schedule.eval_every = 0;
    config.schedule.checkpoint_every = 0;
    config.model.sh_degree = 0;
    config.data.downscale = 1.0;
    config.stages.method = Method::Mask;
    config.stages.mask_start = 5;
    config.stages.bootstrap = 40;
    config.stages.prior_decay = 10.0;
    config.stages.harmonize_at = 20;
    config.stages.harmonize_end = 40;
    config.stages.mlp_pause_after_reset = 3;
    config.robust_densify.start = 20;
    config.robust_densify.stop = 45;
    config.robust_densify.reset_start = 30;
    config.robust_densify.extra_resets = vec![22];
    config.robust_densify.fine_window = [20, 30];
    config.densify.interval = 5;
    config.densify.opacity_reset_interval = 10;
    config.mask.fine_grid = 8;
    config.mask.coarse_grid = 4;
    // 60 steps instead of thousands: a faster MLP so the mask moves within the test.
    config.mask.lr = 1e-2;
    config.mask.weights = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/mobilenet_v2/mobilenet_v2.safetensors")
        .display()
        .to_string();
    config.eval.lpips_weights = String::new();
    config
}

/// `config` without an opacity reset inside its 60 steps: a reset leaves the scene transparent
/// for the steps after it (the fits with [`bench_config`]'s resets end near 9.7 dB), so a
/// quality floor would measure the reset, not the fit.
fn without_resets(mut config: TrainConfig) -> TrainConfig {
    config.robust_densify.reset_start = 1000;
    config.robust_densify.extra_resets = vec![];
    config.densify.opacity_reset_interval = 1000;
    config
}

#[test]
fn a_masked_fit_scores_its_masks_and_resumes_to_the_same_result() {
    if shared("mobilenet_v2").is_none() {
        return;
    }
    let device = device();
    let data = temp_dir("fit_data");
    write(
        &generate(&small_spec(0.2, 3), &device).unwrap(),
        &data,
        false,
    )
    .unwrap();
    let config = bench_config();
    let straight = temp_dir("fit_straight");
    let FitOutcome::Finished(a) = fit(
        &fit_options(Some(&data), &straight, config.clone()),
        &device,
    )
    .unwrap() else {
        panic!("the fit did not finish")
    };
    let scores = a.mask.expect("benchmark data has ground-truth masks");
    println!("masked fit: {:.2} dB, mask {scores:?}", a.mean.psnr);
    for v in [scores.iou, scores.precision, scores.recall] {
        assert!((0.0..=1.0).contains(&v));
    }
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(straight.join("metrics.json")).unwrap())
            .unwrap();
    for key in ["iou", "precision", "recall"] {
        assert!(json["mask"][key].is_number(), "mask.{key}");
    }
    assert_eq!(json["method"], "mask");
    assert!(straight.join("masks/train_000.png").is_file());
    assert!(straight.join("train_views/train_000.png").is_file());

    // The quality floor, on the same fit without its opacity resets. Measured 19.24 dB
    // (2026-12-16); 2 dB of margin for the atomic path's float order and adapters. 60 steps
    // are too few for the mask to form (it flags nothing yet, as the 1 000-step benchmark fits
    // before step ~350): the mask's quality floors are in
    // `the_mlp_learns_the_distractors_from_residuals_of_a_good_render`.
    let unreset = temp_dir("fit_unreset");
    let FitOutcome::Finished(floor) = fit(
        &fit_options(Some(&data), &unreset, without_resets(config.clone())),
        &device,
    )
    .unwrap() else {
        panic!("the fit without resets did not finish")
    };
    assert!(
        floor.mean.psnr > 17.0,
        "masked fit PSNR {:.2} dB",
        floor.mean.psnr
    );
    std::fs::remove_dir_all(&unreset).ok();

    let split = temp_dir("fit_split");
    let mut first = fit_options(Some(&data), &split, config.clone());
    first.stop_after = Some(25);
    assert!(matches!(
        fit(&first, &device).unwrap(),
        FitOutcome::Interrupted { iteration: 25 }
    ));
    let mut second = fit_options(Some(&data), &split, config);
    second.resume = true;
    let FitOutcome::Finished(b) = fit(&second, &device).unwrap() else {
        panic!()
    };
    // tiny.toml's deterministic mode: the resumed run (mask MLP, its gate and optimiser
    // restored from the checkpoint) writes the same scene and figures, bit for bit.
    let ply = |run: &Path| std::fs::read(run.join("scene.ply")).unwrap();
    assert!(
        ply(&straight) == ply(&split),
        "the resumed masked run wrote another scene: {:.4} dB / {} G / {:?} against {:.4} dB / {} G / {scores:?}",
        b.mean.psnr,
        b.num_gaussians,
        b.mask,
        a.mean.psnr,
        a.num_gaussians
    );
    assert_eq!(fit_figures(&straight), fit_figures(&split));
    for d in [data, straight, split] {
        std::fs::remove_dir_all(d).ok();
    }
}

#[test]
fn a_masked_fit_without_points_starts_from_bootstrap_points() {
    if shared("mobilenet_v2").is_none() {
        return;
    }
    let device = device();
    let data = temp_dir("bootstrap_data");
    write(
        &generate(&small_spec(0.2, 4), &device).unwrap(),
        &data,
        false,
    )
    .unwrap();
    // Without the COLMAP model the folder is a transforms.json scene with no points.
    std::fs::remove_dir_all(data.join("sparse")).unwrap();
    let mut config = bench_config();
    config.schedule.iterations = 30.into();
    config.model.point_bootstrap_iterations = 20;
    let out = temp_dir("bootstrap_fit");
    let FitOutcome::Finished(metrics) =
        fit(&fit_options(Some(&data), &out, config), &device).unwrap()
    else {
        panic!("the fit did not finish")
    };
    println!("init: {}", metrics.init);
    assert!(
        metrics.init.contains("20-iteration vanilla bootstrap"),
        "{}",
        metrics.init
    );
    // The bootstrap's 20 steps count inside the run's 30: the masked fit takes the other 10.
    assert_eq!(metrics.iterations, 10);
    println!("bootstrap fit: {:.2} dB", metrics.mean.psnr);
    // Measured 9.69 dB after the 30 steps (2026-12-24); 1.7 dB margin.
    assert!(
        metrics.mean.psnr > 8.0,
        "bootstrap fit PSNR {:.2} dB",
        metrics.mean.psnr
    );
    for d in [data, out] {
        std::fs::remove_dir_all(d).ok();
    }
}

/// An untrained small geometry-conditioned harmonizer saved to `dir/harmonizer.safetensors`
/// (enough to exercise the event end to end; untrained, it returns the warp prior).
fn untrained_harmonizer(dir: &Path) -> std::path::PathBuf {
    untrained_harmonizer_of_kind(dir, true)
}

/// [`untrained_harmonizer`] of either kind (`geometry = false`: the pure LaCT).
fn untrained_harmonizer_of_kind(dir: &Path, geometry: bool) -> std::path::PathBuf {
    use prisplat::harmonizer::{Harmonizer, HarmonizerConfig, checkpoint};
    let weights = dir.join(format!("harmonizer_{geometry}.safetensors"));
    let config = HarmonizerConfig {
        dim: 32,
        layers: 1,
        attention_head_dim: 16,
        image_size: 32,
        geometry,
        ..HarmonizerConfig::small_cpu()
    };
    let model = Harmonizer::new(&config, &prisplat::device::cpu_device()).unwrap();
    checkpoint::save(&model, &config, &weights).unwrap();
    weights
}

fn prisplat_config(weights: &Path) -> TrainConfig {
    let mut config = without_resets(bench_config());
    config.stages.method = Method::Prisplat;
    config.harmonize.checkpoint = weights.display().to_string();
    config.harmonize.views = 3;
    config.harmonize.warmup = 10;
    config.harmonize.min_score = 0.0;
    config.harmonize.min_distractor_fisher = 0.0;
    config
}

/// The floater test's scene: the procedural scene 0 plus one opaque red Gaussian close to
/// `camera` in front of its pixel (`u`, `v`) with a footprint of about `radius_px` pixels —
/// what the fit makes of a distractor before the mask forms.
fn scene_with_floater(
    camera: &prisplat::camera::Camera,
    (u, v): (f32, f32),
    radius_px: f32,
) -> prisplat::gaussians::GaussianData {
    use prisplat::scene::benchmark::procedural::scene_gaussians;
    let mut data = scene_gaussians(0);
    let k = prisplat::gaussians::sh_coeff_count(data.sh_degree);
    // A quarter of the way from the camera to the scene's centre (the origin).
    let z = 0.25 * (camera.rotation * glam::Vec3::ZERO + camera.translation).z;
    let in_camera = glam::Vec3::new(
        (u - camera.cx) / camera.fx * z,
        (v - camera.cy) / camera.fy * z,
        z,
    );
    let world = camera.rotation.transpose() * (in_camera - camera.translation);
    let sigma = radius_px * z / camera.fx;
    data.means.extend(world.to_array());
    data.log_scales.extend([sigma.ln(); 3]);
    data.quats.extend([1.0, 0.0, 0.0, 0.0]);
    data.sh_coeffs.extend([4.0, -4.0, -4.0]);
    data.sh_coeffs.extend(std::iter::repeat_n(0.0, (k - 1) * 3));
    data.opacity_logits.push(6.0);
    data
}

#[test]
fn the_event_renders_the_scene_without_the_floaters_fitted_to_distractors() {
    use prisplat::gaussians::Gaussians;
    use prisplat::train::harmonize::{EventView, HarmonizerRunner, harmonize_views};
    let device = device();
    let dir = temp_dir("event_floater");
    let mut config = prisplat_config(&untrained_harmonizer(&dir)).harmonize;
    // Only the floater test: every masked pixel may be supervised.
    config.fill_min_agreeing = 1;
    config.fill_max_spread = 1.0;
    let runner = HarmonizerRunner::load(&config, &device).unwrap();
    let spec = small_spec(0.2, 6);
    let bench = generate(&spec, &device).unwrap();
    let (w, h) = (64usize, 48usize);
    let train: Vec<_> = bench
        .views
        .iter()
        .filter(|v| v.split == Split::Train)
        .collect();
    let centre = (7.0 * w as f32 / 8.0, h as f32 / 2.0);
    let data = scene_with_floater(&train[0].camera, centre, 5.0);
    let gaussians = Gaussians::from_data(&data, &device);
    // View 0's mask: a disc around the floater; the others: the same disc at their centre
    // pixel (distractors of their own), so every view has masked pixels.
    let disc = |(cu, cv): (f32, f32)| -> Tensor<2> {
        let m: Vec<f32> = (0..w * h)
            .map(|p| {
                let (x, y) = ((p % w) as f32 + 0.5, (p / w) as f32 + 0.5);
                if (x - cu).powi(2) + (y - cv).powi(2) < 100.0 {
                    0.0
                } else {
                    1.0
                }
            })
            .collect();
        Tensor::from_data(TensorData::new(m, [h, w]), &device)
    };
    let images: Vec<Tensor<3>> = train
        .iter()
        .map(|v| Tensor::from_data(TensorData::new(v.image.rgb.clone(), [h, w, 3]), &device))
        .collect();
    let views: Vec<EventView> = train
        .iter()
        .zip(&images)
        .enumerate()
        .map(|(i, (v, image))| EventView {
            name: &v.name,
            camera: &v.camera,
            image: image.clone(),
            static_mask: disc(if i == 0 {
                centre
            } else {
                (w as f32 / 2.0, h as f32 / 2.0)
            }),
        })
        .collect();
    let extent = prisplat::scene::extent_of(&train.iter().map(|v| &v.camera).collect::<Vec<_>>());
    let centre_pixel = (centre.1 as usize * w + centre.0 as usize) * 3;
    let mut at_centre = |share: f32| {
        config.floater_share = share;
        let (out, summary) =
            harmonize_views(&runner, &gaussians, &views, 0, extent, &config, 0).unwrap();
        let hv = out[0]
            .as_ref()
            .unwrap_or_else(|| panic!("view 0 not harmonised: {summary:?}"));
        let image = host(hv.image.clone());
        (image[centre_pixel..centre_pixel + 3].to_vec(), summary)
    };
    // The surface behind the floater: the scene without it, rendered in view 0.
    let scene = Gaussians::from_data(
        &prisplat::scene::benchmark::procedural::scene_gaussians(0),
        &device,
    );
    let behind = host(prisplat::render::render(&scene, &train[0].camera, &Default::default()).rgb);
    let clean = &behind[centre_pixel..centre_pixel + 3];
    let (kept, summary_kept) = at_centre(1.0);
    let (dropped, summary) = at_centre(0.5);
    println!(
        "clean {clean:?}; floater kept {kept:?} ({summary_kept:?}); left out {dropped:?} ({summary:?})"
    );
    assert_eq!(summary_kept.floaters, 0);
    assert!(summary.floaters >= 1, "{summary:?}");
    // The floater (the last Gaussian) is among them.
    let fishers: Vec<_> = views
        .iter()
        .map(|v| {
            prisplat::train::support::view_fisher(&gaussians, v.camera, v.static_mask.clone(), 0)
        })
        .collect();
    let flagged = prisplat::train::support::distractor_gaussians(&fishers, 0.5);
    assert!(flagged[data.len() - 1], "the floater was kept");
    assert_eq!(flagged.iter().filter(|&&f| f).count(), summary.floaters);
    // With the floater the fill is red (the render through it); without, the surface behind.
    assert!(kept[0] > 0.8 && kept[1] < 0.2, "{kept:?}");
    let error = |c: &[f32]| {
        c.iter()
            .zip(clean)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f32::max)
    };
    assert!(error(&dropped) < 0.1, "{dropped:?} vs clean {clean:?}");
    std::fs::remove_dir_all(dir).ok();
}

#[test]
fn the_harmonisation_event_fills_masked_views_from_selected_supports() {
    use prisplat::gaussians::Gaussians;
    use prisplat::scene::benchmark::procedural::scene_gaussians;
    use prisplat::train::harmonize::{EventView, HarmonizerRunner, harmonize_views};
    let device = device();
    let dir = temp_dir("event");
    let mut config = prisplat_config(&untrained_harmonizer(&dir)).harmonize;
    let runner = HarmonizerRunner::load(&config, &device).unwrap();
    let gaussians = Gaussians::from_data(&scene_gaussians(0), &device);
    let spec = small_spec(0.2, 6);
    let bench = generate(&spec, &device).unwrap();
    let (w, h) = (64usize, 48usize);
    // Hand-made frozen masks: the right quarter of every view is "distractor".
    let mask: Vec<f32> = (0..w * h)
        .map(|p| if p % w >= 3 * w / 4 { 0.0 } else { 1.0 })
        .collect();
    let mask = Tensor::<2>::from_data(TensorData::new(mask, [h, w]), &device);
    let train: Vec<_> = bench
        .views
        .iter()
        .filter(|v| v.split == Split::Train)
        .collect();
    let images: Vec<Tensor<3>> = train
        .iter()
        .map(|v| Tensor::from_data(TensorData::new(v.image.rgb.clone(), [h, w, 3]), &device))
        .collect();
    let views: Vec<EventView> = train
        .iter()
        .zip(&images)
        .map(|(v, image)| EventView {
            name: &v.name,
            camera: &v.camera,
            image: image.clone(),
            static_mask: mask.clone(),
        })
        .collect();
    let extent = prisplat::scene::extent_of(&train.iter().map(|v| &v.camera).collect::<Vec<_>>());
    let (out, skipped) =
        harmonize_views(&runner, &gaussians, &views, 0, extent, &config, 0).unwrap();
    let done: Vec<_> = out.iter().flatten().collect();
    println!("{} harmonised, skipped {skipped:?}", done.len());
    assert!(!done.is_empty(), "no view harmonised: {skipped:?}");
    assert_eq!(
        done.len()
            + skipped.unmasked
            + skipped.no_relevant_gaussians
            + skipped.too_few_supports
            + skipped.low_fill,
        train.len()
    );
    for (t, hv) in out.iter().enumerate() {
        let Some(hv) = hv else { continue };
        assert_eq!(hv.image.dims(), [h, w, 3]);
        assert_eq!(hv.supports.len(), 2);
        assert!(!hv.supports.contains(&t), "a view supports itself");
        let values = host(hv.image.clone());
        assert!(values.iter().all(|v| (0.0..=1.0).contains(v)));
        // The geometry event says which masked pixels it could fill; static ones always.
        let fill = host(hv.fill.clone().expect("geometry events give a fill mask"));
        let frozen = host(hv.frozen_mask.clone());
        assert!(
            fill.iter()
                .zip(&frozen)
                .all(|(f, m)| *f >= *m && (*f == 0.0 || *f == 1.0))
        );
    }
    // The geometry model keeps the real pixels where the frozen mask is static (as D5's
    // composite does for the pure LaCT).
    let static_pixels_kept = |runner: &HarmonizerRunner,
                              config: &prisplat::train::harmonize::HarmonizeConfig,
                              label: &str| {
        let (out, _) = harmonize_views(runner, &gaussians, &views, 0, extent, config, 0).unwrap();
        let (t, hv) = out
            .iter()
            .enumerate()
            .find_map(|(t, h)| Some((t, h.as_ref()?)))
            .unwrap();
        let (a, b) = (host(hv.image.clone()), host(images[t].clone()));
        for p in 0..w * h {
            if p % w < 3 * w / 4 {
                assert_eq!(a[p * 3], b[p * 3], "{label}: static pixel {p} changed");
            }
        }
    };
    static_pixels_kept(&runner, &config, "geometry");
    // The pure LaCT with D5's composite does too.
    config.composite = true;
    config.geometry = false;
    config.checkpoint = untrained_harmonizer_of_kind(&dir, false)
        .display()
        .to_string();
    let runner = HarmonizerRunner::load(&config, &device).unwrap();
    static_pixels_kept(&runner, &config, "LaCT composite");
    std::fs::remove_dir_all(dir).ok();
}

#[test]
fn a_harmonizer_of_the_other_kind_is_refused_before_training() {
    use prisplat::train::harmonize::HarmonizerRunner;
    let dir = temp_dir("kind");
    let device = device();
    let mut config = prisplat_config(&untrained_harmonizer_of_kind(&dir, false)).harmonize;
    assert!(config.geometry, "geometry is the default");
    let err = HarmonizerRunner::load(&config, &device)
        .err()
        .expect("a pure LaCT checkpoint with geometry = true")
        .to_string();
    assert!(
        err.contains("pure LaCT") && err.contains("harmonize.geometry"),
        "{err}"
    );
    config.checkpoint = untrained_harmonizer_of_kind(&dir, true)
        .display()
        .to_string();
    config.geometry = false;
    let err = HarmonizerRunner::load(&config, &device)
        .err()
        .expect("a geometry checkpoint with geometry = false")
        .to_string();
    assert!(err.contains("geometry-conditioned"), "{err}");
    std::fs::remove_dir_all(dir).ok();
}

/// `count` uniform grey 16×8 training views from one camera 3 units before the origin: a
/// trainer's smallest valid input, for tests of the schedule rather than of the fit.
fn grey_views(count: usize, device: &Device) -> Vec<prisplat::train::TrainView> {
    let camera = prisplat::synthetic::look_at(
        glam::Vec3::new(0.0, 0.0, -3.0),
        glam::Vec3::ZERO,
        16,
        8,
        16.0,
    );
    (0..count)
        .map(|i| {
            prisplat::train::TrainView::new(
                &format!("v{i}"),
                camera.clone(),
                &vec![0.5; 16 * 8 * 3],
                device,
            )
        })
        .collect()
}

#[test]
fn the_event_runs_inside_its_step_before_an_opacity_reset_of_that_step() {
    use prisplat::train::Trainer;
    if shared("mobilenet_v2").is_none() {
        return;
    }
    let device = device();
    let dir = temp_dir("event_before_reset");
    let mut config = prisplat_config(&untrained_harmonizer(&dir));
    let at = config.stages.harmonize_at;
    // An opacity reset on the event's own step (bench.toml: reset_start = harmonize_at = 500).
    config.robust_densify.reset_start = at;
    config.densify.opacity_reset_interval = 5;
    let views = grey_views(3, &device);
    let init = prisplat::synthetic::random_gaussians(50, 0, 1);
    let mut trainer = Trainer::new(config, &init, views, 1.0, &device).unwrap();
    assert!(
        trainer.resets_opacity_at(at),
        "the test needs a reset at the event"
    );
    for it in 1..=at {
        let step = trainer.step().unwrap();
        assert_eq!(step.iteration, it);
        match (it == at, &step.event) {
            (true, Some(_)) | (false, None) => {}
            (_, other) => panic!("step {it}: event {other:?}"),
        }
        if it == at {
            // Ĥ is installed within the step, so the next step trains on it.
            assert!(trainer.method().harmonized().is_some());
            assert!(!harmonization_due(&trainer));
        }
    }
    assert!(
        trainer.step().unwrap().event.is_none(),
        "the event ran twice"
    );
    std::fs::remove_dir_all(dir).ok();
}

/// Whether `trainer`'s harmonisation event is due now.
fn harmonization_due(trainer: &prisplat::train::Trainer) -> bool {
    trainer
        .strategy::<PrisplatStrategy>()
        .expect("a prisplat trainer")
        .due_at(trainer.iteration)
}

#[test]
fn a_prisplat_fit_runs_the_event_and_checkpoints_harmonised_views() {
    use prisplat::train::harmonize::HarmonizedView;
    use prisplat::train::{Trainer, checkpoint};
    if shared("mobilenet_v2").is_none() {
        return;
    }
    let device = device();
    let data = temp_dir("prisplat_data");
    write(
        &generate(&small_spec(0.2, 5), &device).unwrap(),
        &data,
        false,
    )
    .unwrap();
    let weights = untrained_harmonizer(&data);
    let config = prisplat_config(&weights);

    let missing = temp_dir("prisplat_missing");
    let mut bad = config.clone();
    bad.harmonize.checkpoint = data.join("nope.safetensors").display().to_string();
    let error = format!(
        "{:#}",
        fit(&fit_options(Some(&data), &missing, bad), &device).unwrap_err()
    );
    assert!(error.contains("nope.safetensors"), "{error}");

    let out = temp_dir("prisplat_fit");
    let FitOutcome::Finished(metrics) =
        fit(&fit_options(Some(&data), &out, config.clone()), &device).unwrap()
    else {
        panic!("the fit did not finish")
    };
    println!(
        "prisplat fit: {:.2} dB, {:?} harmonised views",
        metrics.mean.psnr, metrics.harmonized_views
    );
    assert!(metrics.harmonized_views.is_some(), "the event did not run");
    // Measured 19.43 dB (2026-12-16), 2 dB margin. At 60 steps the mask has not formed, so the
    // event finds every view unmasked (`Some(0)`); filling is tested on a hand-made mask in
    // `the_harmonisation_event_fills_masked_views_from_selected_supports`.
    assert!(
        metrics.mean.psnr > 17.0,
        "prisplat fit PSNR {:.2} dB",
        metrics.mean.psnr
    );

    // Harmonised views survive a checkpoint round trip.
    let views = grey_views(2, &device);
    let init = prisplat::synthetic::random_gaussians(50, 0, 1);
    let mut trainer = Trainer::new(config.clone(), &init, views.clone(), 1.0, &device).unwrap();
    let image = Tensor::<3>::from_data(
        TensorData::new(
            (0..16 * 8 * 3)
                .map(|i| i as f32 / 400.0)
                .collect::<Vec<_>>(),
            [8, 16, 3],
        ),
        &device,
    );
    let frozen = Tensor::<2>::from_data(
        TensorData::new(
            (0..16 * 8).map(|i| (i % 2) as f32).collect::<Vec<_>>(),
            [8, 16],
        ),
        &device,
    );
    let strategy = trainer
        .strategy_mut::<PrisplatStrategy>()
        .expect("a prisplat trainer");
    strategy.set_harmonized(vec![
        None,
        Some(HarmonizedView {
            image: image.clone(),
            frozen_mask: frozen.clone(),
            supports: vec![0],
            fill: Some(frozen.clone().neg().add_scalar(1.0)),
            panel: None,
            prior: None,
        }),
    ]);
    let file = out.join("roundtrip.safetensors");
    checkpoint::save(&file, &trainer, &Default::default()).unwrap();
    let mut restored = Trainer::new(config, &init, views, 1.0, &device).unwrap();
    let at = restored.config.stages.harmonize_at;
    assert!(restored.method().harmonized().is_none());
    assert!(!harmonization_due(&restored), "not due before harmonize_at");
    restored.iteration = at;
    assert!(
        harmonization_due(&restored),
        "due once harmonize_at steps are done"
    );
    checkpoint::load(&file, &mut restored).unwrap();
    restored.iteration = restored.iteration.max(at);
    let all = restored
        .method()
        .harmonized()
        .expect("harmonised views restored");
    assert!(all[0].is_none());
    let hv = all[1].as_ref().unwrap();
    assert_eq!(hv.supports, vec![0]);
    assert_eq!(host(hv.image.clone()), host(image));
    assert_eq!(host(hv.frozen_mask.clone()), host(frozen.clone()));
    assert_eq!(
        host(hv.fill.clone().expect("fill mask restored")),
        host(frozen.neg().add_scalar(1.0))
    );
    assert!(
        !harmonization_due(&restored),
        "the event must not run twice"
    );
    for d in [data, missing, out] {
        std::fs::remove_dir_all(d).ok();
    }
}

#[test]
fn the_mlp_learns_the_distractors_from_residuals_of_a_good_render() {
    if shared("mobilenet_v2").is_none() {
        return;
    }
    let device = device();
    let spec = BenchmarkSpec {
        source: BenchmarkSource::Procedural {
            width: 96,
            height: 72,
            train_views: 4,
            test_views: 1,
        },
        exposure_jitter: 0.0,
        ..small_spec(0.2, 5)
    };
    let bench = generate(&spec, &device).unwrap();
    let train: Vec<_> = bench
        .views
        .iter()
        .filter(|v| v.split == Split::Train)
        .collect();
    let (h, w) = (72, 96);
    let tensor = |i: &prisplat::scene::benchmark::HostImage| {
        Tensor::<3>::from_data(TensorData::new(i.rgb.clone(), [h, w, 3]), &device)
    };
    let images: Vec<_> = train.iter().map(|v| tensor(&v.image)).collect();
    let config = MaskConfig {
        fine_grid: 12,
        coarse_grid: 4,
        // A few hundred steps instead of the method's thousands.
        lr: 3e-2,
        weights: bench_config().mask.weights,
        ..MaskConfig::default()
    };
    let mut mask = DistractorMask::new(&config, &images, 0, &device).unwrap();
    // The clean view stands in for a converged render: residuals are exactly the distractors.
    for it in 1..=240 {
        let v = it % train.len();
        let loss = mask.supervision_loss(
            v,
            tensor(&train[v].clean),
            images[v].clone(),
            it,
            10.0,
            Supervision::Coarse,
        );
        let grads = loss.total.backward();
        mask.step(&loss.leaves, &grads);
    }
    // One full-resolution step per view leaves each view's residual-gate map at full resolution.
    for (v, _) in train.iter().enumerate() {
        let loss = mask.supervision_loss(
            v,
            tensor(&train[v].clean),
            images[v].clone(),
            241 + v,
            10.0,
            Supervision::Fine,
        );
        let grads = loss.total.backward();
        mask.step(&loss.leaves, &grads);
    }
    let scores = |mask: &DistractorMask| {
        let mut counts = prisplat::mask::scores::MaskCounts::default();
        for (v, view) in train.iter().enumerate() {
            counts.add(&host(mask.loss_mask(v, h, w)), &view.distractor_alpha);
        }
        counts.scores()
    };
    let gated = scores(&mask);
    mask.outliers = prisplat::mask::gate::OutlierMaps::new(train.len());
    let ungated = scores(&mask);
    println!("MLP from residuals of the clean render: gated {gated:?}, ungated {ungated:?}");
    assert!(
        ungated.recall > 0.5 && ungated.precision > 0.3,
        "{ungated:?}"
    );
    // The render explains every static pixel exactly, so the gate keeps only distractor pixels
    // of the MLP's region and their blended edges (which the scores count as static below half
    // alpha): measured precision 0.88 against 0.60 ungated (2026-12-25), no recall lost.
    assert!(gated.precision > 0.8, "gated {gated:?}");
    // The regression floor of the mask pipeline on this scene: IoU measured 0.733 gated.
    assert!(gated.iou > 0.65, "gated {gated:?}");
    assert!(
        gated.precision > ungated.precision + 0.1,
        "{gated:?} vs {ungated:?}"
    );
    assert!(
        gated.recall > ungated.recall - 0.01,
        "{gated:?} vs {ungated:?}"
    );
}

/// `configs/fast.toml` loaded as `fit_scene --config configs/fast.toml [--iterations N]` does.
fn fast_preset(iterations: Option<usize>) -> TrainConfig {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/fast.toml");
    let config = TrainConfig::load(&path).unwrap();
    match iterations {
        Some(n) => config.with_iterations(n.into()),
        None => config,
    }
}

#[test]
fn shortened_presets_keep_every_stage_inside_the_run() {
    for method in [Method::Vanilla, Method::Mask, Method::Prisplat] {
        for iterations in [None, Some(300)] {
            let mut config = fast_preset(iterations);
            config.stages.method = method;
            config.validate("fast.toml").unwrap();
            let end = config.iteration_cap();
            let (grow_from, grow_to) = if method == Method::Vanilla {
                (config.densify.start, config.densify.stop)
            } else {
                (config.robust_densify.start, config.robust_densify.stop)
            };
            assert!(
                grow_from + config.densify.interval < grow_to.min(end),
                "{method:?} {iterations:?}: growth window {grow_from}–{grow_to} in {end} steps"
            );
            if method == Method::Prisplat {
                let st = &config.stages;
                assert!(
                    st.mask_start < st.harmonize_at && st.harmonize_at < end,
                    "{method:?} {iterations:?}: event at {} in {end} steps",
                    st.harmonize_at
                );
            }
        }
    }
    // fast.toml fixes its vanilla window (50–600 of 1 000); `--iterations 300` moves it.
    let short = fast_preset(Some(300));
    assert_eq!((short.densify.start, short.densify.stop), (15, 180));
    assert_eq!(short.stages.harmonize_at, 100);
    // A boundary set past the run's end is an error naming its key, not a skipped stage.
    let error = fast_preset(None)
        .with_override("stages.method=prisplat")
        .unwrap()
        .with_override("stages.harmonize_end=1000")
        .unwrap()
        .with_override("stages.harmonize_at=1000")
        .unwrap_err()
        .to_string();
    assert!(error.contains("`stages.harmonize_at` = 1000"), "{error}");
    // `--set schedule.iterations` moves the boundaries like `--iterations`.
    let set = fast_preset(None)
        .with_override("schedule.iterations=300")
        .unwrap();
    assert_eq!(set, short);
}

#[test]
fn every_method_grows_and_prisplat_harmonises_in_a_300_step_fast_run() {
    if shared("mobilenet_v2").is_none() {
        return;
    }
    let device = device();
    let data = temp_dir("short_data");
    write(
        &generate(&small_spec(0.2, 7), &device).unwrap(),
        &data,
        false,
    )
    .unwrap();
    let weights = untrained_harmonizer(&data);
    for method in [Method::Vanilla, Method::Mask, Method::Prisplat] {
        let mut config = fast_preset(Some(300));
        config.stages.method = method;
        config.data.downscale = 1.0;
        config.schedule.eval_every = 0;
        config.schedule.checkpoint_every = 0;
        config.model.sh_degree = 0;
        // fast.toml's 100 000 would let vanilla grow to 83 000 on these 64×48 views.
        config.model.max_gaussians = 20000.into();
        config.mask.fine_grid = 8;
        config.mask.coarse_grid = 4;
        config.mask.lr = 1e-2;
        config.mask.weights = shared("mobilenet_v2/mobilenet_v2.safetensors")
            .unwrap()
            .display()
            .to_string();
        config.harmonize.checkpoint = weights.display().to_string();
        config.harmonize.views = 3;
        config.harmonize.min_score = 0.0;
        config.harmonize.min_distractor_fisher = 0.0;
        let out = temp_dir(&format!("short_{method:?}"));
        let FitOutcome::Finished(metrics) =
            fit(&fit_options(Some(&data), &out, config), &device).unwrap()
        else {
            panic!("the {method:?} fit did not finish")
        };
        assert_eq!(metrics.iterations, 300);
        let meta =
            prisplat::train::checkpoint::read_metadata(&out.join(prisplat::fit::CHECKPOINT_FILE))
                .unwrap();
        let history: prisplat::fit::report::History =
            serde_json::from_str(&meta["history"]).unwrap();
        let grew = history
            .steps
            .windows(2)
            .filter(|w| w[1].num_gaussians > w[0].num_gaussians)
            .count();
        println!(
            "{method:?}: {} Gaussians, {grew} growth steps, harmonised {:?}",
            metrics.num_gaussians, metrics.harmonized_views
        );
        assert!(
            grew > 0,
            "{method:?}: density control never added a Gaussian"
        );
        if method == Method::Prisplat {
            assert!(metrics.harmonized_views.is_some(), "the event did not run");
        }
        std::fs::remove_dir_all(&out).ok();
    }
    std::fs::remove_dir_all(&data).ok();
}

#[test]
fn the_residual_gate_keeps_only_unexplained_pixels_of_the_region_excluded() {
    let device = device();
    let (h, w) = (4, 8);
    let images = vec![Tensor::<3>::zeros([h, w, 3], &device); 2];
    let config = MaskConfig {
        backbone: BackboneKind::RandomCnn,
        fine_grid: 4,
        coarse_grid: 2,
        erosion: 1,
        ..MaskConfig::default()
    };
    let mut mask = DistractorMask::new(&config, &images, 0, &device).unwrap();
    // The region: left half distractor (0), right half static (1).
    let region: Vec<f32> = (0..h * w).map(|i| f32::from(i % w >= w / 2)).collect();
    let region = || Tensor::<2>::from_data(TensorData::new(region.clone(), [h, w]), &device);
    // View 0 has no map yet: the region as it is.
    assert_eq!(host(mask.gated(0, region())), host(region()));
    // A render that explains everything but columns 0 and 5 (residual 0.5 there, 0 elsewhere).
    let render: Vec<f32> = (0..h * w * 3)
        .map(|i| {
            if [0, 5].contains(&((i / 3) % w)) {
                0.5
            } else {
                0.0
            }
        })
        .collect();
    let render = Tensor::<3>::from_data(TensorData::new(render, [h, w, 3]), &device);
    mask.update_gate(0, render, images[0].clone(), Supervision::Fine);
    let gated = host(mask.gated(0, region()));
    for y in 0..h {
        for x in 0..w {
            // Excluded only where the region excludes and the render does not explain.
            let expected = if x == 0 { 0.0 } else { 1.0 };
            assert_eq!(gated[y * w + x], expected, "pixel ({x},{y})");
        }
    }
    // The other view keeps its own (absent) map; gate 0 turns the gate off.
    assert_eq!(host(mask.gated(1, region())), host(region()));
    mask.config.residual_gate = 0.0;
    assert_eq!(host(mask.gated(0, region())), host(region()));
}
