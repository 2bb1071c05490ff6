//! Mask features: cost and usefulness of each backbone / tap choice on the procedural
//! distractor benchmark (160×120, medium occlusion), on the wgpu device, and the default choice
//! once more with the whole mask on the default feature device (Flex beside lavapipe).
//!
//! For each feature choice: seconds of `DistractorMask::new` (the 32 views' cached features,
//! one run, first calls included), seconds per feature extraction at the coarse (12²) and fine (24²)
//! grids, seconds for the loss mask and for one supervision step, and a **probe**: the mask MLP
//! trained directly on ground-truth distractor masks of 24 training views (BCE, Adam 1e-3,
//! 300 steps) and scored (IoU / precision / recall of the distractor class) on 8 other views —
//! how much the features alone can tell distractors from the scene.
//!
//! `cargo bench --bench mask` (add `-- --quick` for fewer repetitions). Writes
//! `docs/generated/mask_features.md`.

#![allow(deprecated)]

use anyhow::Result;
use burn::optim::AdamConfig;
use burn::tensor::{Tensor, TensorData};
use prisplat::mask::config::{BackboneKind, FeatureDevice, MaskConfig};
use prisplat::mask::mlp::MaskMlpParams;
use prisplat::mask::scores::MaskCounts;
use prisplat::mask::{DistractorMask, Supervision};
use prisplat::scene::Split;
use prisplat::scene::benchmark::{BenchmarkSource, BenchmarkSpec, generate};
use std::fmt::Write as _;
use std::time::Instant;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Warm-up calls before timing (kernel compilation and autotuning happen in the first calls).
const WARMUP: usize = 3;

fn time<T>(reps: usize, mut f: impl FnMut() -> T, sync: impl Fn(&T)) -> f64 {
    for _ in 0..WARMUP {
        let warm = f();
        sync(&warm);
    }
    median(
        (0..reps)
            .map(|_| {
                let t = Instant::now();
                let out = f();
                sync(&out);
                t.elapsed().as_secs_f64()
            })
            .collect(),
    )
}

fn main() -> Result<()> {
    let quick = std::env::args().any(|a| a == "--quick");
    let reps = if quick { 3 } else { 7 };
    let probe_steps = if quick { 100 } else { 300 };
    let device = prisplat::device::wgpu_device();
    let adapter = prisplat::device::adapter_name(&device);
    let textures = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/sacre_coeur/images");
    let spec = BenchmarkSpec {
        source: BenchmarkSource::Procedural {
            width: 160,
            height: 120,
            train_views: 32,
            test_views: 1,
        },
        occlusion: 0.15,
        exposure_jitter: 0.0,
        seed: 0,
        texture_photos: Some(textures),
    };
    let bench = generate(&spec, &device)?;
    let train: Vec<_> = bench
        .views
        .iter()
        .filter(|v| v.split == Split::Train)
        .collect();
    let (w, h) = (160usize, 120usize);
    let images: Vec<Tensor<3>> = train
        .iter()
        .map(|v| Tensor::from_data(TensorData::new(v.image.rgb.clone(), [h, w, 3]), &device))
        .collect();
    let cleans: Vec<Tensor<3>> = train
        .iter()
        .map(|v| Tensor::from_data(TensorData::new(v.clean.rgb.clone(), [h, w, 3]), &device))
        .collect();
    let mobilenet = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/mobilenet_v2/mobilenet_v2.safetensors");
    let on_train = FeatureDevice::Train;
    let choices: Vec<(&str, BackboneKind, Vec<usize>, FeatureDevice)> = vec![
        (
            "MobileNetV2 blocks 6+13 (128 ch, stride 16)",
            BackboneKind::MobilenetV2,
            vec![6, 13],
            on_train,
        ),
        (
            "MobileNetV2 block 6 (32 ch, stride 8)",
            BackboneKind::MobilenetV2,
            vec![6],
            on_train,
        ),
        (
            "MobileNetV2 block 13 (96 ch, stride 16)",
            BackboneKind::MobilenetV2,
            vec![13],
            on_train,
        ),
        (
            "random 3-layer CNN (64 ch, stride 8)",
            BackboneKind::RandomCnn,
            vec![6],
            on_train,
        ),
        (
            "MobileNetV2 blocks 6+13, the whole mask on the default feature device (Flex beside lavapipe)",
            BackboneKind::MobilenetV2,
            vec![6, 13],
            FeatureDevice::Auto,
        ),
    ];
    let mut table = String::from(
        "| features | s / start-up, 32 views | s / extraction 12² | s / extraction 24² | s / loss mask | s / supervision step | probe IoU | probe precision | probe recall |\n|---|---|---|---|---|---|---|---|---|\n",
    );
    for (label, kind, taps, feature_device) in choices {
        let config = MaskConfig {
            backbone: kind,
            weights: mobilenet.display().to_string(),
            taps,
            fine_grid: 24,
            coarse_grid: 12,
            feature_device,
            ..MaskConfig::default()
        };
        let started = Instant::now();
        let mut mask = DistractorMask::new(&config, &images, 0, &device)?;
        let start_up = started.elapsed().as_secs_f64();
        let sync3 = |t: &Tensor<3>| {
            let _ = t.clone().sum().into_data();
        };
        let extract_coarse = time(
            reps,
            || mask.backbone.features(images[0].clone(), 12),
            sync3,
        );
        let extract_fine = time(
            reps,
            || mask.backbone.features(images[0].clone(), 24),
            sync3,
        );
        let loss_mask = time(
            reps,
            || mask.loss_mask(0, h, w),
            |t: &Tensor<2>| {
                let _ = t.clone().sum().into_data();
            },
        );
        let mut it = 100;
        let supervision = time(
            reps,
            || {
                it += 1;
                let loss = mask.supervision_loss(
                    0,
                    cleans[0].clone(),
                    images[0].clone(),
                    it,
                    67.0,
                    Supervision::Coarse,
                );
                let grads = loss.total.backward();
                mask.step(&loss.leaves, &grads);
                loss.total.inner()
            },
            |t: &Tensor<1>| {
                let _ = t.clone().into_data();
            },
        );
        if feature_device != on_train {
            // The same features as the first row (tests/mask: the two devices agree); only the
            // costs differ.
            let _ = writeln!(
                table,
                "| {label} | {start_up:.2} | {extract_coarse:.3} | {extract_fine:.3} | {loss_mask:.3} | {supervision:.3} | as row 1 | | |"
            );
            println!(
                "{label}: start-up {start_up:.2} s, extraction {extract_coarse:.3}/{extract_fine:.3} s, loss mask {loss_mask:.3} s, supervision {supervision:.3} s"
            );
            continue;
        }
        // Probe: MLP on ground-truth labels (static = 1 − alpha > 0.5), 24 train / 8 held out.
        let channels = mask.backbone.channels();
        let mut probe = MaskMlpParams::init(channels, 16, 1, &device);
        let adam = AdamConfig::new().with_epsilon(1e-8).build();
        let features: Vec<Tensor<2>> = images
            .iter()
            .map(|i| {
                let f = mask.backbone.features(i.clone(), 24);
                burn::tensor::module::interpolate(
                    f.unsqueeze_dim(0),
                    burn::tensor::ops::InterpolateOptions::new(
                        burn::tensor::ops::InterpolateMode::Bilinear,
                    )
                    .with_align_corners(false)
                    .with_output_size([h, w]),
                )
                .reshape([channels, h * w])
                .transpose()
            })
            .collect();
        let labels: Vec<Tensor<1>> = train
            .iter()
            .map(|v| {
                let s: Vec<f32> = v
                    .distractor_alpha
                    .iter()
                    .map(|&a| if a > 0.5 { 0.0 } else { 1.0 })
                    .collect();
                Tensor::from_data(TensorData::new(s, [h * w]), &device)
            })
            .collect();
        for step in 0..probe_steps {
            let k = step % 24;
            let leaves = probe.leaves();
            let m = leaves
                .module
                .forward(features[k].clone())
                .clamp(1e-6, 1.0 - 1e-6);
            let y = labels[k].clone();
            let bce = (y.clone() * m.clone().log()
                + y.neg().add_scalar(1.0) * m.neg().add_scalar(1.0).log())
            .mean()
            .neg();
            let grads = bce.backward();
            probe.step(&adam, 1e-3 * 10.0, &leaves, &grads);
        }
        let mut counts = MaskCounts::default();
        for k in 24..32 {
            let m: Vec<f32> = probe
                .module()
                .forward(features[k].clone())
                .into_data()
                .convert::<f32>()
                .into_vec()
                .expect("f32");
            let predicted: Vec<f32> = m
                .iter()
                .map(|&p| if p > config.threshold { 1.0 } else { 0.0 })
                .collect();
            counts.add(&predicted, &train[k].distractor_alpha);
        }
        let s = counts.scores();
        let _ = writeln!(
            table,
            "| {label} | {start_up:.2} | {extract_coarse:.3} | {extract_fine:.3} | {loss_mask:.3} | {supervision:.3} | {:.3} | {:.3} | {:.3} |",
            s.iou, s.precision, s.recall
        );
        println!(
            "{label}: extraction {extract_coarse:.3}/{extract_fine:.3} s, loss mask {loss_mask:.3} s, supervision {supervision:.3} s, probe IoU {:.3}",
            s.iou
        );
    }
    // The backbone alone on the CPU tensor backend (Flex) instead of wgpu/lavapipe.
    let cpu = prisplat::device::cpu_device();
    let backbone = prisplat::mask::backbone::Backbone::mobilenet_v2(&mobilenet, &[13], &cpu)?;
    let image = Tensor::<3>::from_data(images[0].clone().into_data(), &cpu);
    let sync3 = |t: &Tensor<3>| {
        let _ = t.clone().sum().into_data();
    };
    let cpu_coarse = time(reps, || backbone.features(image.clone(), 12), sync3);
    let cpu_fine = time(reps, || backbone.features(image.clone(), 24), sync3);
    let _ = writeln!(
        table,
        "| MobileNetV2 block 13 on the Flex CPU backend | – | {cpu_coarse:.3} | {cpu_fine:.3} | – | – | – | – | – |"
    );
    println!("flex block 13: {cpu_coarse:.3}/{cpu_fine:.3} s");
    let doc = format!(
        "# Mask features: cost and usefulness\n\nDevice: {adapter}. Command: `cargo bench --bench mask{}`.\n\
         Data: procedural benchmark, 160×120, medium occlusion (seed 0), 32 training views.\n\
         Timings are medians of {reps} runs, but the start-up (one run, first calls included). The probe trains the mask MLP (C→16→1) on ground-truth\n\
         labels of 24 views ({probe_steps} Adam steps, lr 1e-2, BCE) and scores the distractor class\n\
         on the other 8 views at the method's threshold 0.25.\n\n{table}",
        if quick { " -- --quick" } else { "" }
    );
    let out = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("docs/generated/mask_features.md");
    prisplat::image_io::write_atomic(&out, doc.as_bytes())?;
    println!("wrote {}", out.display());
    Ok(())
}
