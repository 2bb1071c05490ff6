//! Where the frozen networks beside a fit run on a machine without a GPU (issue 16): burn's
//! pure-Rust CPU tensor backend Flex (`device::cpu_device`) against the wgpu device (lavapipe
//! there, a GPU elsewhere), for
//!
//! - one harmonizer training step (forward, backward, AdamW) of `configs/harmonizer-tiny.toml`
//!   (geometry-conditioned H-S with the mixing head, 128², target + 3 supports), and
//! - one MobileNetV2 feature pass (block 13, the mask's default tap) on a 160×120 image at the
//!   fine (24²) grid, as the mask does on every step's render.
//!
//! The backends alternate inside one run (A, B, A, B, …) and medians are reported, so both see
//! the same machine load. `cargo bench --bench cpu_backends` (`-- --quick` for fewer
//! repetitions). Writes `docs/generated/cpu_backends.md`.

use anyhow::Result;
use burn::optim::{AdamWConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};
use prisplat::harmonizer::train::HarmonizerPreset;
use prisplat::harmonizer::{GeometryInput, Harmonizer};
use prisplat::mask::backbone::Backbone;
use prisplat::synthetic::noise;
use std::path::Path;
use std::time::Instant;

/// The measurement that moved the CPU side from NdArray to Flex (NdArray is no longer built).
const HISTORY: &str = "Before 2026-12-16 the CPU side ran on burn's NdArray backend (deprecated in \
burn 0.22). The same bench then compared NdArray with Flex, alternating in one run on the \
2-core CPU machine beside two fits: harmonizer training step 0.2729 s (NdArray) vs 0.0887 s \
(Flex), MobileNetV2 block 13 0.2637 s vs 0.1755 s. The CPU side has been Flex since; on \
2026-12-22 NdArray, until then kept as the tests' f64 oracle, was dropped from the build \
(the oracle is Flex configured for f64; docs/history/notebook-2026-12.md#cold-build).\n";

/// Calls before timing (allocator warm-up, lazy initialisation).
const WARMUP: usize = 2;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() -> Result<()> {
    let quick = std::env::args().any(|a| a == "--quick");
    let reps = if quick { 3 } else { 9 };
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let preset = HarmonizerPreset::load(&root.join("configs/harmonizer-tiny.toml"))?;
    let s = preset.model.image_size;
    let supports = preset.training.context_views - 1;
    let wgpu = prisplat::device::wgpu_device();
    let wgpu_name = format!("wgpu ({})", prisplat::device::adapter_name(&wgpu));
    let backends = [
        (wgpu_name.as_str(), wgpu),
        ("Flex", prisplat::device::cpu_device()),
    ];
    let mut harmonizer_times: Vec<Vec<f64>> = vec![Vec::new(); backends.len()];
    let mut backbone_times: Vec<Vec<f64>> = vec![Vec::new(); backends.len()];
    let weights = root.join("../shared/data/mobilenet_v2/mobilenet_v2.safetensors");
    let (w, h) = (160usize, 120usize);
    let image_values = noise(3 * w * h, 3);

    let mut steps: Vec<(Harmonizer, ModuleOptimizer, Tensor<3>, Device)> = backends
        .iter()
        .map(|(_, d)| {
            let device = d.clone().autodiff();
            device.seed(0);
            let model = Harmonizer::new(&preset.model, &device).expect("model");
            let optimizer = AdamWConfig::new().with_beta_2(0.95).init();
            let truth =
                Tensor::<3>::from_data(TensorData::new(noise(3 * s * s, 4), [s, s, 3]), &device);
            (model, optimizer, truth, device)
        })
        .collect();
    let input = GeometryInput::timing_probe(s, supports);
    let backbones: Vec<Option<Backbone>> = backends
        .iter()
        .map(|(_, d)| Backbone::mobilenet_v2(&weights, &[13], d).ok())
        .collect();
    for round in 0..WARMUP + reps {
        for (b, (_, device)) in backends.iter().enumerate() {
            let (model, optimizer, truth, ad) = &mut steps[b];
            let timer = Instant::now();
            let prediction = model.forward_geometry(&input, ad)?;
            let loss = (prediction - truth.clone()).powi_scalar(2).mean();
            let grads = GradientsParams::from_grads(loss.backward(), model);
            *model = optimizer.step(1e-3, model.clone(), grads);
            let _ = model.head.weight.val().sum().into_data();
            if round >= WARMUP {
                harmonizer_times[b].push(timer.elapsed().as_secs_f64());
            }
            if let Some(backbone) = &backbones[b] {
                let image = Tensor::<3>::from_data(
                    TensorData::new(image_values.clone(), [h, w, 3]),
                    device,
                );
                let timer = Instant::now();
                let _ = backbone.features(image, 24).sum().into_data();
                if round >= WARMUP {
                    backbone_times[b].push(timer.elapsed().as_secs_f64());
                }
            }
        }
    }
    let mut table = String::from(
        "| backend | harmonizer training step (s) | MobileNetV2 block 13, 160×120 → 24² (s) |\n|---|---|---|\n",
    );
    for (b, (name, _)) in backends.iter().enumerate() {
        let backbone = if backbone_times[b].is_empty() {
            "– (weights missing)".to_string()
        } else {
            format!("{:.4}", median(backbone_times[b].clone()))
        };
        table.push_str(&format!(
            "| {name} | {:.4} | {backbone} |\n",
            median(harmonizer_times[b].clone())
        ));
    }
    println!("{table}");
    let doc = format!(
        "# CPU tensor backend (Flex) vs the wgpu device\n\n\
         Command: `cargo bench --bench cpu_backends{}`. {} rounds, backends alternating within each \
         round (A/B in one run, medians), after {WARMUP} warm-up rounds. Harmonizer: \
         `configs/harmonizer-tiny.toml` ({} parameters), one step = forward, backward and AdamW \
         on a synthetic 128² geometry input with {supports} supports. Backbone: one feature \
         pass as the mask runs it on a render.\n\n{table}\n{HISTORY}",
        if quick { " -- --quick" } else { "" },
        reps,
        preset.model.parameter_count(),
    );
    prisplat::image_io::write_atomic(&root.join("docs/generated/cpu_backends.md"), doc.as_bytes())?;
    Ok(())
}
