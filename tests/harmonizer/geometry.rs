//! The geometry-conditioned harmonizer (issue 15): the warp on a rendered scene, the
//! zero-initialised model equals the prior (with and without the mixing head), zero-coverage
//! tokens write nothing, the mixing candidates and what an invalid warp may not reach,
//! checkpoint round trip with the new fields, and bad geometry inputs get errors naming the view.

use super::{cpu64, host};
use burn::module::Param;
use burn::tensor::{Device, Distribution, Tensor};
use glam::Vec3;
use prisplat::camera::Camera;
use prisplat::gaussians::Gaussians;
use prisplat::harmonizer::config::GeometryContext;
use prisplat::harmonizer::warp::{GeometryView, Warp, warp_support};
use prisplat::harmonizer::{GeometryInput, Harmonizer, HarmonizerConfig, checkpoint};
use prisplat::render::{RenderOptions, render};
use prisplat::synthetic::look_at;

const SIZE: usize = 16;

fn geometry_config() -> HarmonizerConfig {
    HarmonizerConfig {
        geometry: true,
        ..HarmonizerConfig::test_size()
    }
}

fn camera(x: f32) -> Camera {
    look_at(
        Vec3::new(x, 0.0, -2.0),
        Vec3::new(x, 0.0, 0.0),
        SIZE as u32,
        SIZE as u32,
        16.0,
    )
}

/// A hand-made input at 16²: target hidden on its right half, two warps, prior and render of
/// pseudo-random colours.
fn hand_made_input() -> GeometryInput {
    hand_made_input_of(SIZE, 2)
}

/// [`hand_made_input`] at `size`² with `supports` warps (cameras 0.2, −0.2, 0.4, −0.4, … to the
/// side of the target's, focal length `size` pixels).
fn hand_made_input_of(size: usize, supports: usize) -> GeometryInput {
    let n = size * size;
    let camera = |x: f32| {
        look_at(
            Vec3::new(x, 0.0, -2.0),
            Vec3::new(x, 0.0, 0.0),
            size as u32,
            size as u32,
            size as f32,
        )
    };
    let colour = |seed: u64| -> Vec<f32> {
        super::pseudo_random(n * 3, seed)
            .into_iter()
            .map(|v| (0.5 + 0.4 * v) as f32)
            .collect()
    };
    let target_static: Vec<f32> = (0..n)
        .map(|p| if p % size < size / 2 { 1.0 } else { 0.0 })
        .collect();
    let target_rgb = colour(1)
        .iter()
        .enumerate()
        .map(|(i, &c)| c * target_static[i / 3])
        .collect();
    let side = |i: usize| 0.2 * (i / 2 + 1) as f32 * if i.is_multiple_of(2) { 1.0 } else { -1.0 };
    GeometryInput::from_warps(
        camera(0.0),
        (0..supports).map(|i| camera(side(i))).collect(),
        target_rgb,
        target_static,
        colour(2),
        (0..supports)
            .map(|i| Warp {
                rgb: colour(3 + i as u64),
                valid: vec![1.0; n],
            })
            .collect(),
    )
}

fn values(t: Tensor<3>) -> Vec<f64> {
    host(t)
}

#[test]
fn the_warp_of_a_rendered_scene_reproduces_the_target_where_valid() {
    let device = prisplat::device::wgpu_device();
    let gaussians = Gaussians::from_data(
        &prisplat::scene::benchmark::procedural::scene_gaussians(0),
        &device,
    );
    let at = |angle: f32| {
        look_at(
            Vec3::new(2.7 * angle.cos(), -0.6, 2.7 * angle.sin()),
            Vec3::new(0.0, 0.6, 0.0),
            96,
            96,
            62.0,
        )
    };
    let (target, support) = (at(0.3), at(0.45));
    let shot = |c: &Camera| {
        let out = render(&gaussians, c, &RenderOptions::default());
        let rgb: Vec<f32> = out.rgb.into_data().convert::<f32>().into_vec().unwrap();
        let depth: Vec<f32> = out.depth.into_data().convert::<f32>().into_vec().unwrap();
        (rgb, depth)
    };
    let ((trgb, tdepth), (srgb, sdepth)) = (shot(&target), shot(&support));
    let ones = vec![1.0; 96 * 96];
    let view = |name, camera, rgb, depth| GeometryView {
        name,
        camera,
        rgb,
        depth,
        static_mask: &ones,
    };
    let warp = warp_support(
        &view("target", &target, &trgb, &tdepth),
        &view("support", &support, &srgb, &sdepth),
    )
    .unwrap();
    let (mut se, mut count) = (0.0f64, 0.0f64);
    for p in 0..96 * 96 {
        if warp.valid[p] > 0.5 {
            for c in 0..3 {
                se += ((warp.rgb[p * 3 + c] - trgb[p * 3 + c]) as f64).powi(2);
            }
            count += 3.0;
        }
    }
    let psnr = -10.0 * (se / count).log10();
    println!(
        "warp coverage {:.3}, PSNR where valid {psnr:.2} dB",
        warp.coverage()
    );
    assert!(warp.coverage() > 0.75, "coverage {}", warp.coverage());
    // Measured 2026-12-16 on lavapipe: coverage 0.877, 37.42 dB where valid; the floor leaves
    // 5 dB for other drivers' rounding (splat depth is soft at silhouettes).
    assert!(psnr > 32.0, "warp PSNR where valid {psnr:.2} dB");
}

#[test]
fn an_untrained_geometry_model_returns_the_prior_inside_the_mask_and_real_pixels_outside() {
    let device = cpu64();
    let input = hand_made_input();
    for context in [GeometryContext::Warps, GeometryContext::Aggregate] {
        for mixing_supports in [0, 2] {
            let config = HarmonizerConfig {
                geometry_context: context,
                mixing_supports,
                ..geometry_config()
            };
            let model = Harmonizer::new(&config, &device).unwrap();
            let out = values(model.forward_geometry(&input, &device).unwrap());
            let expected = input.prior_composited();
            for (i, (&o, &e)) in out.iter().zip(&expected).enumerate() {
                assert!(
                    (o - e as f64).abs() < 1e-6,
                    "{context:?}, mixing over {mixing_supports}: value {i}: {o} vs {e}"
                );
            }
        }
    }
}

#[test]
fn the_mixing_candidates_are_offsets_from_the_prior_and_zero_where_a_warp_is_invalid() {
    let mut input = hand_made_input();
    let n = SIZE * SIZE;
    // Warp 1 is invalid on the left half (where the target is visible anyway) and pixel 200.
    input.warps[1].valid = (0..n)
        .map(|p| {
            if p % SIZE < SIZE / 2 || p == 200 {
                0.0
            } else {
                1.0
            }
        })
        .collect();
    let input = GeometryInput::from_warps(
        input.target_camera.clone(),
        input.support_cameras.clone(),
        input.target_rgb.clone(),
        input.target_static.clone(),
        input.render_rgb.clone(),
        input.warps.clone(),
    );
    // Three supports asked for, two given: the third candidate is the prior (offset 0).
    let offsets = input.mixing_offsets(3);
    let candidates = 5;
    assert_eq!(offsets.len(), n * candidates * 3);
    for p in 0..n {
        for k in 0..3 {
            let at = |j: usize| offsets[(p * candidates + j) * 3 + k];
            let prior = input.prior.rgb[p * 3 + k];
            assert!((at(0) - (input.corrected_render[p * 3 + k] - prior)).abs() < 1e-7);
            assert!((at(1) - (input.locally_corrected_render[p * 3 + k] - prior)).abs() < 1e-7);
            assert!((at(2) - (input.corrected_warps[0][p * 3 + k] - prior)).abs() < 1e-7);
            if input.warps[1].valid[p] > 0.5 {
                assert!((at(3) - (input.corrected_warps[1][p * 3 + k] - prior)).abs() < 1e-7);
            } else {
                assert_eq!(at(3), 0.0, "invalid warp pixel {p}");
            }
            assert_eq!(at(4), 0.0, "missing support");
        }
    }
}

#[test]
fn an_invalid_warp_cannot_reach_the_output_of_the_mixing_head() {
    let device = cpu64();
    let mut a = hand_made_input();
    a.warps[1].valid = vec![0.0; SIZE * SIZE];
    let rebuild = |i: &GeometryInput| {
        GeometryInput::from_warps(
            i.target_camera.clone(),
            i.support_cameras.clone(),
            i.target_rgb.clone(),
            i.target_static.clone(),
            i.render_rgb.clone(),
            i.warps.clone(),
        )
    };
    let mut b = a.clone();
    b.warps[1].rgb.iter_mut().for_each(|c| *c = 1.0 - *c);
    let (a, b) = (rebuild(&a), rebuild(&b));
    for context in [GeometryContext::Warps, GeometryContext::Aggregate] {
        let config = HarmonizerConfig {
            geometry_context: context,
            mixing_supports: 2,
            ..geometry_config()
        };
        let model = with_random_head(Harmonizer::new(&config, &device).unwrap(), &device);
        let (oa, ob) = (
            values(model.forward_geometry(&a, &device).unwrap()),
            values(model.forward_geometry(&b, &device).unwrap()),
        );
        assert_eq!(
            oa, ob,
            "{context:?}: an invalid warp's colours changed the fill"
        );
        // The head is live: a valid warp's colours do change it.
        let mut c = a.clone();
        c.warps[0].rgb.iter_mut().for_each(|v| *v = 1.0 - *v);
        let oc = values(model.forward_geometry(&rebuild(&c), &device).unwrap());
        assert_ne!(oa, oc, "{context:?}: the valid warp was ignored");
    }
}

/// `model` with a random (non-zero) head, so its output depends on the tokens.
fn with_random_head(mut model: Harmonizer, device: &Device) -> Harmonizer {
    let dims = model.head.weight.val().dims();
    model.head.weight = Param::from_tensor(Tensor::random(
        dims,
        Distribution::Normal(0.0, 0.05),
        device,
    ));
    model
}

#[test]
fn with_coverage_weights_a_warp_that_teaches_nothing_writes_nothing() {
    let device = cpu64();
    let mut a = hand_made_input();
    // Warp 0 is valid only where the target is hidden: valid × visible = 0 on every pixel.
    a.warps[0].valid = a.target_static.iter().map(|s| 1.0 - s).collect();
    let mut b = a.clone();
    b.warps[0].rgb.iter_mut().for_each(|c| *c = 1.0 - *c);
    for (coverage, should_differ) in [(true, false), (false, true)] {
        let config = HarmonizerConfig {
            coverage_weights: coverage,
            ..geometry_config()
        };
        let model = with_random_head(Harmonizer::new(&config, &device).unwrap(), &device);
        let (oa, ob) = (
            values(model.forward_geometry(&a, &device).unwrap()),
            values(model.forward_geometry(&b, &device).unwrap()),
        );
        let largest = oa
            .iter()
            .zip(&ob)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0f64, f64::max);
        if should_differ {
            assert!(largest > 1e-6, "without coverage weights the warp writes");
        } else {
            assert!(
                largest < 1e-9,
                "a zero-coverage warp changed the output by {largest}"
            );
        }
    }
}

#[test]
fn a_geometry_checkpoint_round_trips_with_its_fields() {
    let device = cpu64();
    let config = HarmonizerConfig {
        geometry_context: GeometryContext::Aggregate,
        coverage_weights: true,
        mixing_supports: 2,
        ..geometry_config()
    };
    let model = with_random_head(Harmonizer::new(&config, &device).unwrap(), &device);
    let dir = std::env::temp_dir().join(format!("prisplat_geom_ckpt_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("h.safetensors");
    checkpoint::save(&model, &config, &path).unwrap();
    let (loaded, loaded_config) = checkpoint::load(&path, &device).unwrap();
    std::fs::remove_dir_all(&dir).ok();
    assert_eq!(loaded_config, config);
    assert!(loaded.is_geometry());
    let input = hand_made_input();
    assert_eq!(
        values(model.forward_geometry(&input, &device).unwrap()),
        values(loaded.forward_geometry(&input, &device).unwrap())
    );
}

#[test]
fn bad_geometry_inputs_get_errors_naming_the_view_and_field() {
    let device = cpu64();
    let model = Harmonizer::new(&geometry_config(), &device).unwrap();
    let mut input = hand_made_input();
    input.warps[1].valid.truncate(5);
    let err = model
        .forward_geometry(&input, &device)
        .unwrap_err()
        .to_string();
    assert!(err.contains("warp 1"), "{err}");

    let (t, s) = (camera(0.0), camera(0.2));
    let rgb = vec![0.5; SIZE * SIZE * 3];
    let ones = vec![1.0; SIZE * SIZE];
    let depth = vec![2.0; SIZE * SIZE];
    let mut nan = depth.clone();
    nan[3] = f32::NAN;
    let view = |name, camera, depth| GeometryView {
        name,
        camera,
        rgb: &rgb,
        depth,
        static_mask: &ones,
    };
    let cases: [(&[f32], &[f32], &str, &str); 3] = [
        (&depth, &[], "support_7", "depth"),
        (&nan, &depth, "target_2", "NaN"),
        (&depth, &nan, "support_7", "NaN"),
    ];
    for (tdepth, sdepth, name, field) in cases {
        let err = GeometryInput::build(
            &view("target_2", &t, tdepth),
            &rgb,
            &[view("support_7", &s, sdepth)],
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains(name) && err.contains(field), "{err}");
    }
    let err = GeometryInput::build(&view("target_2", &t, &depth), &rgb[..9], &[])
        .unwrap_err()
        .to_string();
    assert!(err.contains("target_2") && err.contains("render"), "{err}");
    // A pure LaCT refuses geometry, a geometry model refuses posed images alone.
    let lact = Harmonizer::new(&HarmonizerConfig::test_size(), &device).unwrap();
    let err = lact
        .forward_geometry(&hand_made_input(), &device)
        .unwrap_err()
        .to_string();
    assert!(err.contains("pure LaCT"), "{err}");
}

#[test]
fn the_wgpu_device_runs_the_harmonizer_as_the_f64_cpu_oracle_does() {
    // The harmonizer runs on Flex (`device::cpu_device()`) beside a CPU Vulkan driver and on the
    // render device on a GPU. The oracle is this binary's Flex device in f64 (`cpu64`); the
    // wgpu side runs in f32, so the bound is f32 rounding through the layers (1.75e-7 measured
    // on 2026-12-22).
    let reference = cpu64();
    let gpu = prisplat::device::wgpu_device();
    let config = HarmonizerConfig {
        mixing_supports: 2,
        ..geometry_config()
    };
    let model = with_random_head(Harmonizer::new(&config, &reference).unwrap(), &reference);
    let dir = std::env::temp_dir().join(format!("prisplat_wgpu_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("h.safetensors");
    checkpoint::save(&model, &config, &path).unwrap();
    let (on_gpu, _) = checkpoint::load(&path, &gpu).unwrap();
    std::fs::remove_dir_all(&dir).ok();
    let input = hand_made_input();
    let a = values(model.forward_geometry(&input, &reference).unwrap());
    let b = values(on_gpu.forward_geometry(&input, &gpu).unwrap());
    let largest = a
        .iter()
        .zip(&b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f64, f64::max);
    eprintln!("harmonizer, wgpu f32 vs Flex f64: largest difference {largest:.2e}");
    assert!(
        largest < 1e-5,
        "wgpu differs from the f64 oracle by {largest}"
    );
}

#[test]
fn the_shipped_harmonizer_loads_is_trained_and_its_evaluation_passes_the_bar() {
    use prisplat::harmonizer::shipped;
    let device = cpu64();
    let (model, config) = shipped::load(&device).unwrap();
    assert!(config.geometry, "the shipped model is the geometry form");
    let eval: serde_json::Value = serde_json::from_str(shipped::EVAL_JSON).unwrap();
    assert_eq!(eval["passes_bar"], true, "eval.json: the bar is not passed");
    assert_eq!(eval["image_size"].as_u64(), Some(config.image_size as u64));
    assert_eq!(
        eval["params"].as_u64(),
        Some(config.parameter_count() as u64)
    );
    let bar = eval["bar"].as_object().expect("eval.json: bar per scene");
    assert!(
        bar.len() >= 2,
        "eval.json: the bar covers {} scenes",
        bar.len()
    );
    for (scene, b) in bar {
        let margin = b["margin_db"].as_f64().unwrap();
        assert!(
            margin >= 1.0,
            "{scene}: {margin} dB over the better baseline"
        );
        assert_eq!(b["passes"], true, "{scene}");
    }
    // The weights are trained: on a hand-made input at the model's size with its number of
    // supports, the output differs from the geometric prior (the untrained model's output,
    // `an_untrained_geometry_model_returns_the_prior_inside_the_mask_and_real_pixels_outside`).
    let input = hand_made_input_of(config.image_size, config.mixing_supports.max(1));
    let out = values(model.forward_geometry(&input, &device).unwrap());
    let prior = input.prior_composited();
    assert!(out.iter().all(|v| v.is_finite()));
    let moved = out
        .iter()
        .zip(&prior)
        .map(|(o, p)| (o - *p as f64).abs())
        .sum::<f64>()
        / out.len() as f64;
    assert!(
        moved > 1e-4,
        "the shipped model returns its prior ({moved}): untrained weights"
    );
}
