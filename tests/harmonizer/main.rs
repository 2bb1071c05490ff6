//! The LaCT harmonizer: Newton–Schulz orthogonality, finite-difference gradients of the
//! fast-weight update, zero-weight tokens, checkpoint round trip, input errors, and finite
//! outputs for all-masked and unmasked targets; the geometry-conditioned form in [`geometry`].

#![allow(deprecated)] // TensorData::into_vec, as in the library

use burn::tensor::{Device, Tensor, TensorData};
use prisplat::harmonizer::ttt::{FastWeights, UpdateInputs, fast_weight_update, newton_schulz};
use prisplat::harmonizer::{ContextView, Harmonizer, HarmonizerConfig, HarmonizerInput};
use prisplat::synthetic::look_at;

#[path = "../common/mod.rs"]
mod common;
mod geometry;

/// The CPU tensor backend (Flex, `device::cpu_device`) configured for f64 once, before any
/// test of this binary touches it: the oracle precision. burn's default dtype is per device and
/// per process, so everything this binary runs on Flex runs in f64.
fn cpu64() -> Device {
    static DEVICE: std::sync::OnceLock<Device> = std::sync::OnceLock::new();
    DEVICE
        .get_or_init(|| {
            let mut d = prisplat::device::cpu_device();
            d.configure(burn::tensor::FloatDType::F64)
                .expect("configure Flex f64 before first use");
            d
        })
        .clone()
}

fn host<const D: usize>(t: Tensor<D>) -> Vec<f64> {
    t.into_data().convert::<f64>().into_vec().unwrap()
}

fn f64_tensor<const D: usize>(values: Vec<f64>, shape: [usize; D], device: &Device) -> Tensor<D> {
    Tensor::from_data(TensorData::new(values, shape), device)
}

fn pseudo_random(n: usize, seed: u64) -> Vec<f64> {
    common::lcg_states(n, seed)
        .map(|state| ((state >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0)
        .collect()
}

#[test]
fn newton_schulz_output_is_near_orthogonal() {
    let device = cpu64();
    // A random matrix at a large scale: the Frobenius normalisation makes the result scale-free.
    let (m, n) = (8, 16);
    let g: Vec<f64> = pseudo_random(m * n, 3)
        .into_iter()
        .map(|v| 1e4 * v)
        .collect();
    for (rows, cols, transpose) in [(m, n, false), (n, m, true)] {
        let t = f64_tensor(g.clone(), [m, n], &device);
        let t = if transpose { t.transpose() } else { t };
        let x = newton_schulz(t, 5);
        assert_eq!(x.dims(), [rows, cols]);
        let small = rows.min(cols);
        let gram = if transpose {
            x.clone().transpose().matmul(x)
        } else {
            x.clone().matmul(x.transpose())
        };
        let gram = host(gram);
        for i in 0..small {
            for j in 0..small {
                let v = gram[i * small + j];
                if i == j {
                    // Quintic Muon iteration: singular values land in ≈ [0.7, 1.2].
                    assert!((0.45..1.5).contains(&v), "diag {i}: {v}");
                } else {
                    assert!(v.abs() < 0.3, "off-diagonal ({i},{j}): {v}");
                }
            }
        }
    }
}

struct Problem {
    initial: [Vec<f64>; 3],
    keys: Vec<f64>,
    values: Vec<f64>,
    rates: Vec<f64>,
    weights: Vec<f64>,
    queries: Vec<f64>,
}

const H: usize = 3;
const RH: usize = 6;
const C: usize = 5;

fn problem() -> Problem {
    Problem {
        initial: [
            pseudo_random(H * RH, 1),
            pseudo_random(RH * H, 2),
            pseudo_random(H * RH, 3),
        ],
        keys: pseudo_random(C * H, 4),
        values: pseudo_random(C * H, 5),
        rates: pseudo_random(C * 3, 6)
            .into_iter()
            .map(|v| 0.02 + 0.01 * v)
            .collect(),
        weights: pseudo_random(C, 7)
            .into_iter()
            .map(|v| 0.5 + 0.2 * v)
            .collect(),
        queries: pseudo_random(4 * H, 8),
    }
}

/// Σ over outputs of f_{W'}(q) ⊙ fixed weights, W' from one update; the tensors requiring grad
/// are the keys, values, rates and the initial W0.
fn objective(p: &Problem, device: &Device) -> (Tensor<1>, [Tensor<2>; 4]) {
    let leaf =
        |v: &Vec<f64>, shape: [usize; 2]| f64_tensor(v.clone(), shape, device).require_grad();
    let w0 = leaf(&p.initial[0], [H, RH]);
    let keys = leaf(&p.keys, [C, H]);
    let values = leaf(&p.values, [C, H]);
    let rates = leaf(&p.rates, [C, 3]);
    let initial = FastWeights {
        w0: w0.clone(),
        w1: f64_tensor(p.initial[1].clone(), [RH, H], device),
        w2: f64_tensor(p.initial[2].clone(), [H, RH], device),
    };
    let inputs = UpdateInputs {
        keys: keys.clone(),
        values: values.clone(),
        learning_rates: rates.clone(),
        token_weights: f64_tensor(p.weights.clone(), [C, 1], device),
    };
    let fast = fast_weight_update(&initial, &inputs, 5);
    let out = fast.apply(f64_tensor(p.queries.clone(), [4, H], device));
    let mix = f64_tensor(pseudo_random(4 * H, 9), [4, H], device);
    ((out * mix).sum(), [keys, values, rates, w0])
}

#[test]
fn fast_weight_update_gradients_match_finite_differences() {
    let device = cpu64().autodiff();
    let base = problem();
    let (loss, leaves) = objective(&base, &device);
    let grads = loss.backward();
    let analytic: Vec<Vec<f64>> = leaves
        .iter()
        .map(|l| host(l.grad(&grads).unwrap()))
        .collect();
    let step = 1e-6;
    let value = |p: &Problem| host(objective(p, &device).0)[0];
    let mut checked = 0;
    // Keys, values and learning rates. (The initial W0 also receives a gradient, but the weight
    // normalisation treats the initial column norms as constants — LaCT detaches them — so a
    // finite difference of W0, which moves those norms too, measures a different derivative.)
    assert!(
        analytic[3].iter().any(|g| *g != 0.0),
        "no gradient reaches the slow W0"
    );
    #[allow(clippy::needless_range_loop)]
    for which in 0..3 {
        let len = analytic[which].len();
        for index in (0..len).step_by(2) {
            let mut plus = problem();
            let mut minus = problem();
            let slot = |p: &mut Problem| -> *mut f64 {
                match which {
                    0 => &mut p.keys[index],
                    1 => &mut p.values[index],
                    2 => &mut p.rates[index],
                    _ => &mut p.initial[0][index],
                }
            };
            unsafe {
                *slot(&mut plus) += step;
                *slot(&mut minus) -= step;
            }
            let numeric = (value(&plus) - value(&minus)) / (2.0 * step);
            let a = analytic[which][index];
            assert!(
                (a - numeric).abs() <= 1e-5 + 1e-4 * numeric.abs(),
                "tensor {which} index {index}: autodiff {a} vs finite difference {numeric}"
            );
            checked += 1;
        }
    }
    assert!(checked > 20);
}

#[test]
fn a_token_with_weight_zero_leaves_the_fast_weights_unchanged() {
    let device = cpu64();
    let p = problem();
    let initial = FastWeights {
        w0: f64_tensor(p.initial[0].clone(), [H, RH], &device),
        w1: f64_tensor(p.initial[1].clone(), [RH, H], &device),
        w2: f64_tensor(p.initial[2].clone(), [H, RH], &device),
    };
    let inputs = |c: usize, weights: Vec<f64>| UpdateInputs {
        keys: f64_tensor(p.keys[..c * H].to_vec(), [c, H], &device),
        values: f64_tensor(p.values[..c * H].to_vec(), [c, H], &device),
        learning_rates: f64_tensor(p.rates[..c * 3].to_vec(), [c, 3], &device),
        token_weights: f64_tensor(weights, [c, 1], &device),
    };
    // Four tokens, versus the same four plus a fifth with weight 0.
    let without = fast_weight_update(&initial, &inputs(4, p.weights[..4].to_vec()), 5);
    let mut with_zero = p.weights[..4].to_vec();
    with_zero.push(0.0);
    let with = fast_weight_update(&initial, &inputs(5, with_zero), 5);
    for (a, b) in [
        (without.w0, with.w0),
        (without.w1, with.w1),
        (without.w2, with.w2),
    ] {
        for (x, y) in host(a).iter().zip(host(b)) {
            assert!((x - y).abs() < 1e-12, "{x} vs {y}");
        }
    }
    // Only zero-weight tokens: the weights stay at their initial values.
    let none = fast_weight_update(&initial, &inputs(5, vec![0.0; 5]), 5);
    for (a, b) in [
        (none.w0, initial.w0.clone()),
        (none.w1, initial.w1.clone()),
        (none.w2, initial.w2.clone()),
    ] {
        for (x, y) in host(a).iter().zip(host(b)) {
            assert!((x - y).abs() < 1e-4 * y.abs().max(1.0), "{x} vs {y}");
        }
    }
}

fn input(size: u32, mask: f32) -> HarmonizerInput {
    let cameras: Vec<_> = (0..3)
        .map(|i| {
            let a = i as f32 * 0.3;
            look_at(
                glam::Vec3::new(2.0 * a.cos(), -0.5, 2.0 * a.sin()),
                glam::Vec3::ZERO,
                size,
                size,
                size as f32,
            )
        })
        .collect();
    let n = (size * size) as usize;
    let context = cameras[..2]
        .iter()
        .enumerate()
        .map(|(i, c)| ContextView {
            camera: c.clone(),
            rgb: pseudo_random(n * 3, 20 + i as u64)
                .into_iter()
                .map(|v| (0.5 + 0.4 * v) as f32)
                .collect(),
            static_mask: vec![if i == 0 { mask } else { 1.0 }; n],
        })
        .collect();
    HarmonizerInput {
        context,
        queries: vec![cameras[2].clone()],
    }
}

#[test]
fn outputs_are_finite_for_all_masked_and_unmasked_targets() {
    let device = cpu64();
    let model = Harmonizer::new(&HarmonizerConfig::test_size(), &device).unwrap();
    assert_eq!(
        model.parameter_count(),
        HarmonizerConfig::test_size().parameter_count()
    );
    for mask in [0.0, 1.0] {
        let out = model.forward(&input(16, mask), &device).unwrap();
        assert_eq!(out.dims(), [1, 16, 16, 3]);
        let values = host(out);
        assert!(
            values.iter().all(|v| v.is_finite() && *v > 0.0 && *v < 1.0),
            "mask {mask}"
        );
    }
}

#[test]
fn wrong_size_inputs_get_clear_errors() {
    let device = cpu64();
    let model = Harmonizer::new(&HarmonizerConfig::test_size(), &device).unwrap();
    let err = model
        .forward(&input(8, 1.0), &device)
        .unwrap_err()
        .to_string();
    assert!(err.contains("8x8") && err.contains("16x16"), "{err}");
    let mut bad = input(16, 1.0);
    bad.context[1].rgb.pop();
    let err = model.forward(&bad, &device).unwrap_err().to_string();
    assert!(
        err.contains("context view 1") && err.contains("rgb"),
        "{err}"
    );
    let mut nan = input(16, 1.0);
    nan.context[0].rgb[5] = f32::NAN;
    assert!(
        model
            .forward(&nan, &device)
            .unwrap_err()
            .to_string()
            .contains("NaN")
    );
    let mut empty = input(16, 1.0);
    empty.queries.clear();
    assert!(
        model
            .forward(&empty, &device)
            .unwrap_err()
            .to_string()
            .contains("query")
    );
    let bad_config = HarmonizerConfig {
        image_size: 20,
        ..HarmonizerConfig::test_size()
    };
    assert!(
        Harmonizer::new(&bad_config, &device)
            .unwrap_err()
            .to_string()
            .contains("multiple of patch")
    );
}

#[test]
fn checkpoint_save_then_load_gives_bit_identical_outputs() {
    let device = cpu64();
    let model = Harmonizer::new(&HarmonizerConfig::test_size(), &device).unwrap();
    let dir = std::env::temp_dir().join(format!("prisplat_harmonizer_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("model.safetensors");
    prisplat::harmonizer::checkpoint::save(&model, &HarmonizerConfig::test_size(), &path).unwrap();
    let (loaded, config) = prisplat::harmonizer::checkpoint::load(&path, &device).unwrap();
    assert_eq!(config, HarmonizerConfig::test_size());
    let a = host(model.forward(&input(16, 0.0), &device).unwrap());
    let b = host(loaded.forward(&input(16, 0.0), &device).unwrap());
    assert_eq!(a, b);
    // A random model differs (the load really replaced the weights).
    let other = Harmonizer::new(&HarmonizerConfig::test_size(), &device).unwrap();
    assert_ne!(a, host(other.forward(&input(16, 0.0), &device).unwrap()));
    std::fs::remove_dir_all(dir).ok();
}

#[test]
fn sigmoid_and_norm_gradients_stay_finite_at_the_edges() {
    use prisplat::harmonizer::ttt::sigmoid;
    // f32 on the wgpu device with autodiff: the precision where e^{−x} overflows below −88.
    let device = prisplat::device::wgpu_device().autodiff();
    let x = Tensor::<1>::from_floats([-100.0f32, -89.0, 0.0, 100.0], &device).require_grad();
    let f32s = |t: Tensor<1>| -> Vec<f32> { t.into_data().convert::<f32>().into_vec().unwrap() };
    let grads = sigmoid(x.clone()).sum().backward();
    let g = f32s(x.grad(&grads).unwrap());
    assert!(g.iter().all(|v| v.is_finite()), "sigmoid gradients {g:?}");
    assert!((g[2] - 0.25).abs() < 1e-6, "σ'(0) = {}", g[2]);
    let values = f32s(sigmoid(x));
    assert!(
        values[0] >= 0.0 && values[0] < 1e-30 && values[3] == 1.0,
        "{values:?}"
    );
    // Newton–Schulz of an all-zero update (a chunk whose tokens all have weight 0).
    let zero = Tensor::<2>::zeros([4, 8], &device).require_grad();
    let grads = newton_schulz(zero.clone(), 5).sum().backward();
    let g = f32s(zero.grad(&grads).unwrap().flatten(0, 1));
    assert!(
        g.iter().all(|v| v.is_finite()),
        "Newton–Schulz gradient at 0: {g:?}"
    );
}
