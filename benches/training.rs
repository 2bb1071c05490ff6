//! One training iteration (render + loss + backward + Adam) at 480×270 (the pixel count of fox
//! at 1/4 resolution) with 100k Gaussians from ../shared/data/garden_points, on the wgpu device.
//!
//! `cargo bench --bench training` (add `-- --quick` for fewer steps). Writes
//! `docs/generated/training_benchmark.md` (docs/training_benchmark.md reads it). Target on this 2-core lavapipe machine: ≤ 0.5 s per iteration.
//! `-- --ab NAME` times the fused SSIM term alone with the kernel refinement `NAME` off and on
//! (`prisplat::render::kernel_tuning`), alternating in one process, and writes nothing;
//! `-- --ab-step NAME` does the same for the whole 100k-Gaussian step (`NAME` = `deterministic`:
//! the atomic backward against the deterministic mode). `-- --densify` times one
//! `densify_and_prune` at 1M Gaussians, its host and its device decisions alternating (A/B).

#![allow(deprecated)]
mod common;

use anyhow::Result;
use burn::tensor::{Distribution, Tensor};
use common::{garden_gaussians, load_garden, with_size};
use prisplat::gaussians::Gaussians;
use prisplat::metrics::SsimPadding;
use prisplat::render::kernel_tuning::KernelTuning;
use prisplat::render::{RenderOptions, render};
use prisplat::train::loss::photometric_loss;
use prisplat::train::params::{GaussianParams, StepRates, gaussian_adam};
use prisplat::train::{TrainConfig, TrainView, Trainer};
use std::fmt::Write as _;
use std::time::Instant;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Medians (s) of the step's phases, each measured cumulatively with a device sync at its end:
/// render forward, + loss forward, + backward, + Adam on every group. Differences give the
/// cost of each phase without instrumenting `Trainer::step`.
struct Phases {
    render: f64,
    loss: f64,
    backward: f64,
    adam: f64,
}

fn phase_breakdown(
    data: &prisplat::gaussians::GaussianData,
    view: &TrainView,
    device: &burn::tensor::Device,
    reps: usize,
) -> Phases {
    let mut params = GaussianParams::from_data(data, device);
    let adam = gaussian_adam(1e-15);
    let rates = StepRates {
        means: 1.6e-4,
        scaling: 5e-3,
        rotation: 1e-3,
        sh_dc: 2.5e-3,
        sh_rest: 2.5e-3 / 20.0,
        opacity: 2.5e-2,
    };
    let options = RenderOptions::default();
    let (mut render_t, mut loss_t, mut backward_t, mut adam_t) = (vec![], vec![], vec![], vec![]);
    for rep in 0..reps + 1 {
        let sync = || device.sync().expect("device sync");
        let start = Instant::now();
        let leaves = params.leaves();
        let out = prisplat::render::render_tensors(&leaves, &view.camera, &options);
        sync();
        let t_render = start.elapsed().as_secs_f64();
        let loss = photometric_loss(out.rgb.clone(), view.image(), 0.2, &KernelTuning::default());
        sync();
        let t_loss = start.elapsed().as_secs_f64();
        let grads = loss.backward();
        let _ = leaves.means.grad(&grads);
        sync();
        let t_backward = start.elapsed().as_secs_f64();
        params.step(&adam, rates, &leaves, &grads);
        sync();
        let t_adam = start.elapsed().as_secs_f64();
        if rep > 0 {
            render_t.push(t_render);
            loss_t.push(t_loss - t_render);
            backward_t.push(t_backward - t_loss);
            adam_t.push(t_adam - t_backward);
        }
    }
    Phases {
        render: median(render_t),
        loss: median(loss_t),
        backward: median(backward_t),
        adam: median(adam_t),
    }
}

/// Step times of `trainer` after `warmup` untimed steps: median, min and max seconds over
/// `steps` timed steps, and the median blends per pixel. Each step reads its loss back, so it
/// has finished when timed.
struct StepTimes {
    median: f64,
    min: f64,
    max: f64,
    blends_per_pixel: f64,
}

impl StepTimes {
    /// "median M s/it (min A, max B)" for the console.
    fn summary(&self) -> String {
        format!(
            "median {:.3} s/it (min {:.3}, max {:.3})",
            self.median, self.min, self.max
        )
    }

    /// The table cells "median | min | max | blends per pixel".
    fn cells(&self) -> String {
        format!(
            "{:.3} | {:.3} | {:.3} | {:.0}",
            self.median, self.min, self.max, self.blends_per_pixel
        )
    }
}

fn time_steps(trainer: &mut Trainer, warmup: usize, steps: usize) -> StepTimes {
    for _ in 0..warmup {
        trainer.step().unwrap();
    }
    let mut times = Vec::new();
    let mut blends = Vec::new();
    for _ in 0..steps {
        let t = Instant::now();
        let result = trainer.step().unwrap();
        times.push(t.elapsed().as_secs_f64());
        blends.push(result.blends_per_pixel as f64);
        assert!(result.loss.is_finite());
    }
    let (min, max) = times
        .iter()
        .fold((f64::MAX, 0.0f64), |(a, b), &t| (a.min(t), b.max(t)));
    StepTimes {
        median: median(times),
        min,
        max,
        blends_per_pixel: median(blends),
    }
}

/// The fit path on real data: `fit_scene --data ../shared/data/fox --config configs/cpu.toml
/// --set model.random_init_count=10000 --set densify.stop=0` without its outputs — the same
/// `Trainer` on fox's 480×270 training views from a random init. Returns the table rows: step
/// time (median, min, max), blends per pixel, and the per-stage split of profiled steps.
fn fox_rows(device: &burn::tensor::Device, quick: bool) -> Result<(String, String)> {
    use prisplat::fit::data::{DataRequest, prepare};
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let folder = root.join("../shared/data/fox");
    anyhow::ensure!(folder.is_dir(), "{} is required", folder.display());
    let config = TrainConfig::load(&root.join("configs/cpu.toml"))?
        .with_override("model.random_init_count=10000")?
        .with_override("densify.stop=0")?
        .with_override("schedule.eval_every=0")?;
    let request = DataRequest::from_config(Some(&folder), &config);
    let prepared = prepare(&request, device)?;
    let [w, h] = [
        prepared.train[0].camera.width,
        prepared.train[0].camera.height,
    ];
    let mut trainer = Trainer::new(
        config,
        &prepared.init,
        prepared.train,
        prepared.extent,
        device,
    )?;
    let (warmup, steps, profiled) = if quick { (2, 5, 3) } else { (3, 15, 8) };
    let times = time_steps(&mut trainer, warmup, steps);
    trainer.profile = prisplat::train::profile::StepProfile::new(true);
    for _ in 0..profiled {
        trainer.step().unwrap();
    }
    println!("fox 10k random: {}", times.summary());
    let row = format!(
        "| 10000 (random init) | fox, {} views | {w}×{h} | {} | {steps} |\n",
        trainer.views.len(),
        times.cells(),
    );
    let mut split = String::from("| stage | median s | share |\n|---|---|---|\n");
    let rows = trainer.profile.per_step();
    let total: f64 = rows.iter().map(|r| r.1).sum();
    for (stage, seconds) in rows {
        if seconds >= 5e-4 {
            split.push_str(&format!(
                "| {stage} | {seconds:.3} | {:.0} % |\n",
                100.0 * seconds / total
            ));
        }
    }
    Ok((row, split))
}

/// One forward + backward of the SSIM term at 480×270 (fused kernels or tensor ops), seconds.
fn time_ssim(a: &Tensor<3>, b: &Tensor<3>, fused: bool, kernels: &KernelTuning) -> f64 {
    let start = Instant::now();
    let leaf = a.clone().autodiff().require_grad();
    let value = if fused {
        prisplat::fused_ssim::ssim_zero_padded(leaf.clone(), b.clone(), kernels)
    } else {
        prisplat::metrics::ssim(leaf.clone(), b.clone(), SsimPadding::Zero)
    };
    let grads = value.backward();
    let _ = leaf
        .grad(&grads)
        .expect("gradient")
        .sum()
        .into_scalar::<f32>();
    start.elapsed().as_secs_f64()
}

/// Rounds of an `--ab` comparison, each timing both variants (ABBA order).
const AB_ROUNDS: usize = 12;

/// `--ab NAME`: the fused SSIM term alone with `NAME` off and on, alternating; prints medians
/// and the median of the per-round on/off ratios.
fn ssim_ab(name: &str, a: &Tensor<3>, b: &Tensor<3>) -> Result<()> {
    let pair = common::ab_pair(&KernelTuning::default(), name)?;
    let times = common::ab_rounds(&pair, AB_ROUNDS, |k| time_ssim(a, b, true, k));
    print_ab(
        name,
        &format!("fused SSIM fwd+bwd 480×270, {AB_ROUNDS} alternating rounds"),
        &times,
    );
    Ok(())
}

/// Prints an `--ab` result: each variant's median seconds and the median of the per-round
/// on/off ratios.
fn print_ab(name: &str, what: &str, times: &[Vec<f64>; 2]) {
    let ratios: Vec<f64> = times[1]
        .iter()
        .zip(&times[0])
        .map(|(on, off)| on / off)
        .collect();
    println!(
        "A/B `{name}`, {what}: off {:.4} s / on {:.4} s (on/off {:.3})",
        median(times[0].clone()),
        median(times[1].clone()),
        median(ratios)
    );
}

/// `n` garden Gaussians at SH `degree` and a training view of them at `camera` whose target is
/// the same Gaussians with shifted colours, so the loss and its gradients are real.
fn garden_case(
    garden: &common::Garden,
    camera: &prisplat::camera::Camera,
    n: usize,
    degree: u32,
    device: &burn::tensor::Device,
) -> (prisplat::gaussians::GaussianData, TrainView) {
    let data = prisplat::train::trainer::with_sh_degree(&garden_gaussians(garden, n), degree);
    let mut target = data.clone();
    target
        .sh_coeffs
        .iter_mut()
        .step_by(3)
        .for_each(|c| *c += 0.3);
    let image = render(
        &Gaussians::from_data(&target, device),
        camera,
        &RenderOptions::default(),
    )
    .rgb;
    let view = TrainView::from_device_image("garden", camera.clone(), image);
    (data, view)
}

/// A vanilla `Trainer` on one view at full SH degree from the first step, without density
/// control or exposure: the step itself.
fn garden_trainer(
    data: &prisplat::gaussians::GaussianData,
    view: TrainView,
    degree: u32,
    device: &burn::tensor::Device,
) -> Trainer {
    let mut config = TrainConfig::default();
    config.model.sh_degree = degree;
    config.schedule.sh_degree_interval = 1;
    config.densify.stop = 0;
    config.exposure.mode = prisplat::train::config::ExposureMode::Off;
    Trainer::new(config, data, vec![view], 1.0, device).expect("vanilla trainer")
}

/// `--ab-step NAME`: the 100k-Gaussian garden training step (median of 3 steps per variant and
/// round) with the kernel refinement `NAME` off and on, alternating; prints medians and the
/// median of the per-round on/off ratios.
fn step_ab(name: &str, garden: &common::Garden, device: &burn::tensor::Device) -> Result<()> {
    let pair = common::ab_pair(&KernelTuning::default(), name)?;
    let camera = with_size(&garden.camera, 480, 270);
    let (data, view) = garden_case(garden, &camera, 100_000, 3, device);
    let mut trainer = garden_trainer(&data, view, 3, device);
    const ROUNDS: usize = 6;
    let times = common::ab_rounds(&pair, ROUNDS, |kernels| {
        trainer.config.kernels = kernels.clone();
        time_steps(&mut trainer, 1, 3).median
    });
    print_ab(
        name,
        &format!("training step 100k garden Gaussians 480×270, {ROUNDS} alternating rounds"),
        &times,
    );
    Ok(())
}

/// Gaussians of the `--densify` benchmark (issue 39's paper-scale step).
const DENSIFY_GAUSSIANS: usize = 1_000_000;

/// SH degree of the `--densify` benchmark: at degree 3 the `[1M, 15, 3]` rest band (180 MB) is
/// past lavapipe's 128 MiB storage binding (the step fails with CubeCL's "bytes were never
/// written"); degree 2 (96 MB) fits.
const DENSIFY_SH_DEGREE: u32 = 2;

/// `--densify`: one `densify_and_prune` at 1M garden Gaussians (SH degree 2, Adam moments
/// present) with statistics that make ~8 % of them candidates (half clone, half split) and
/// prune ~5 %, each rep on a fresh copy, the host path and the device path alternating;
/// prints each path's median seconds (a device sync before the clock stops) and the counts.
fn densify_bench(garden: &common::Garden, device: &burn::tensor::Device) -> Result<()> {
    use prisplat::train::density::{DensifyReport, DensifyStep, DensityStats};
    use prisplat::train::density_device::densify_and_prune_on_device;
    use prisplat::train::density_host::densify_and_prune_on_host;
    let data = prisplat::train::trainer::with_sh_degree(
        &garden_gaussians(garden, DENSIFY_GAUSSIANS),
        DENSIFY_SH_DEGREE,
    );
    let n = data.len();
    let mut params = GaussianParams::from_data(&data, device);
    // One Adam step so the moments exist, as in a fit.
    let adam = gaussian_adam(1e-15);
    let rates = StepRates {
        means: 1e-9,
        scaling: 1e-9,
        rotation: 1e-9,
        sh_dc: 1e-9,
        sh_rest: 1e-9,
        opacity: 1e-9,
    };
    let leaves = params.leaves();
    let mut loss = leaves.means.clone().sum()
        + leaves.log_scales.clone().sum()
        + leaves.quats.clone().sum()
        + leaves.sh_dc.clone().sum()
        + leaves.opacity_logits.clone().sum();
    if let Some(rest) = &leaves.sh_rest {
        loss = loss + rest.clone().sum();
    }
    let grads = loss.backward();
    params.step(&adam, rates, &leaves, &grads);
    // Deterministic statistics: every 12th Gaussian above the threshold, every 20th faint.
    let grad: Vec<f32> = (0..n)
        .map(|i| if i % 12 == 0 { 1e-3 } else { 1e-5 })
        .collect();
    let stats = DensityStats {
        grad_sum: Tensor::from_floats(grad.as_slice(), device),
        visible_count: Tensor::ones([n], device),
        max_radius: Tensor::ones([n], device).mul_scalar(4.0),
    };
    let faint: Vec<f32> = (0..n)
        .map(|i| if i % 20 == 1 { -8.0 } else { 0.0 })
        .collect();
    params.opacity_logits.value = Tensor::from_floats(faint.as_slice(), device);
    let config = prisplat::train::config::DensifyConfig::default();
    let step = DensifyStep {
        config: &config,
        extent: 1.0,
        iteration: 1000,
        max_gaussians: 2 * n,
        seed: 7,
    };
    // The two paths alternate, each rep on a fresh copy; the first rep of each is a warm-up.
    type Path = fn(&mut GaussianParams, &DensityStats, &DensifyStep) -> DensifyReport;
    let paths: [(&str, Path); 2] = [
        (
            "host decisions (5 floats per Gaussian read back)",
            densify_and_prune_on_host,
        ),
        (
            "device decisions (6 counts read back)",
            densify_and_prune_on_device,
        ),
    ];
    let mut times = vec![Vec::new(); paths.len()];
    let mut reports = vec![None; paths.len()];
    for rep in 0..4 {
        for (p, (_, run)) in paths.iter().enumerate() {
            let mut copy = params.clone();
            device.sync()?;
            let start = Instant::now();
            let r = run(&mut copy, &stats, &step);
            device.sync()?;
            if rep > 0 {
                times[p].push(start.elapsed().as_secs_f64());
            }
            reports[p] = Some(r);
        }
    }
    for (p, (label, _)) in paths.iter().enumerate() {
        println!(
            "densify_and_prune at {n} Gaussians (SH {DENSIFY_SH_DEGREE}), {label}: median {:.3} s over {} reps ({:?})",
            median(times[p].clone()),
            times[p].len(),
            reports[p].expect("one rep ran")
        );
    }
    Ok(())
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let quick = args.iter().any(|a| a == "--quick");
    if args.iter().any(|a| a == "--densify") {
        let device = prisplat::device::wgpu_device();
        let garden = load_garden()
            .ok_or_else(|| anyhow::anyhow!("../shared/data/garden_points is required"))?;
        return densify_bench(&garden, &device);
    }
    let start_load = common::load_average();
    let device = prisplat::device::wgpu_device();
    let adapter = prisplat::device::adapter_name(&device);
    if let Some(name) = args
        .iter()
        .position(|a| a == "--ab")
        .and_then(|i| args.get(i + 1))
    {
        let a = Tensor::<3>::random([270, 480, 3], Distribution::Default, &device);
        let b = Tensor::<3>::random([270, 480, 3], Distribution::Default, &device);
        return ssim_ab(name, &a, &b);
    }
    let garden =
        load_garden().ok_or_else(|| anyhow::anyhow!("../shared/data/garden_points is required"))?;
    if let Some(name) = args
        .iter()
        .position(|a| a == "--ab-step")
        .and_then(|i| args.get(i + 1))
    {
        return step_ab(name, &garden, &device);
    }
    let camera = with_size(&garden.camera, 480, 270);
    let mut phase_table = String::from(
        "| Gaussians | render fwd s | loss fwd s | backward s | Adam s | sum s |\n|---|---|---|---|---|---|\n",
    );
    let mut table = String::from(
        "| Gaussians | SH degree | resolution | median s/iteration | min s | max s | blends/px | steps |\n|---|---|---|---|---|---|---|---|\n",
    );
    for (n, degree) in [(10_000usize, 3u32), (100_000, 3)] {
        let (data, view) = garden_case(&garden, &camera, n, degree, &device);
        let phases = phase_breakdown(&data, &view, &device, if quick { 3 } else { 7 });
        let sum = phases.render + phases.loss + phases.backward + phases.adam;
        println!(
            "{n} Gaussians phases: render {:.3} s, loss {:.3} s, backward {:.3} s, Adam {:.3} s",
            phases.render, phases.loss, phases.backward, phases.adam
        );
        writeln!(
            phase_table,
            "| {n} | {:.3} | {:.3} | {:.3} | {:.3} | {sum:.3} |",
            phases.render, phases.loss, phases.backward, phases.adam
        )?;
        let mut trainer = garden_trainer(&data, view, degree, &device);
        let (warmup, steps) = if quick { (2, 5) } else { (3, 15) };
        let times = time_steps(&mut trainer, warmup, steps);
        println!("{n} Gaussians: {}", times.summary());
        writeln!(
            table,
            "| {n} | {degree} | 480×270 | {} | {steps} |",
            times.cells()
        )?;
    }
    // The SSIM term alone, fused kernels vs tensor ops (zero padding, forward + backward).
    let mut ssim_table =
        String::from("| SSIM implementation | resolution | median s (fwd+bwd) |\n|---|---|---|\n");
    let a = Tensor::<3>::random([270, 480, 3], Distribution::Default, &device);
    let b = Tensor::<3>::random([270, 480, 3], Distribution::Default, &device);
    for fused in [true, false] {
        time_ssim(&a, &b, fused, &KernelTuning::default());
        let reps = if quick { 2 } else { 5 };
        let times: Vec<f64> = (0..reps)
            .map(|_| time_ssim(&a, &b, fused, &KernelTuning::default()))
            .collect();
        let name = if fused {
            "fused CubeCL kernels"
        } else {
            "burn tensor ops (depthwise conv2d)"
        };
        let med = median(times);
        println!("SSIM {name}: {med:.3} s");
        writeln!(ssim_table, "| {name} | 480×270 | {med:.3} |")?;
    }
    let (fox_row, fox_split) = fox_rows(&device, quick)?;
    let conditions = common::run_conditions(start_load);
    let doc = format!(
        "# Training-iteration benchmark\n\nOne step of `Trainer::step` (render, (1−λ)·L1 + λ·D-SSIM, backward, Adam on six parameter groups, densification statistics, loss read-back) at 480×270 pixels.\nCommand: `cargo bench --bench training{}`. Adapter: {adapter}. {conditions} Gaussians from `garden_points` (opacity 0.5), full SH degree, no density control.\nTarget: ≤ 0.5 s per iteration at 100k Gaussians on this 2-core machine.\n\n{table}\nThese machines are shared and noisy: medians over the steps, min and max shown.\n\n## Where a step goes\n\nThe same Gaussians and view, phases timed cumulatively with a device sync after each (render forward; + (1−λ)·L1 + λ·D-SSIM forward; + backward through loss and rasterizer; + Adam on the six groups). Syncs cost a little, so the sum can exceed the step above.\n\n{phase_table}\n## The fit's step on real data\n\nThe same `Trainer` on fox's training views (`configs/cpu.toml`, 10 000 random-init Gaussians, no density control: the step of `fit_scene --data ../shared/data/fox --config configs/cpu.toml --set model.random_init_count=10000 --set densify.stop=0`). Blends per pixel = 256 × tile intersections / pixels (an upper bound of the per-pixel work).\n\n| Gaussians | data | resolution | median s/iteration | min s | max s | blends/px | steps |\n|---|---|---|---|---|---|---|---|\n{fox_row}\nWhere it goes (`schedule.profile_steps` stages, a device sync after each, medians of {} profiled steps):\n\n{fox_split}\n## The SSIM term alone\n\n{ssim_table}",
        if quick { " -- --quick" } else { "" },
        if quick { 3 } else { 8 },
    );
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("docs/generated/training_benchmark.md");
    common::write_generated(&path, &doc)?;
    println!("wrote {}", path.display());
    Ok(())
}
