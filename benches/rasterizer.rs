//! Rasterizer benchmark: forward and forward+backward time and memory vs Gaussian count and
//! resolution on the wgpu device, with the dense reference beside it where it fits.
//!
//! `cargo bench --bench rasterizer` (add `-- --quick` for one repetition per row, `-- --only N`
//! for the rows with N Gaussians without writing the doc, `-- --ab NAME [--only N]` for an
//! alternating A/B of one kernel refinement, or of `deterministic` (the deterministic mode), at
//! 648×420, see [`ab_compare`]; `--off NAME,…`,
//! `--rows N` and `--profile-stages` set the kernel switches of every measurement). Writes
//! `docs/generated/benchmarks.md` (docs/benchmarks.md reads it). Gaussians are initialised from `../shared/data/garden_points`
//! (replicated with jitter above its 138 766 points); without that folder a random scene is used.

#![allow(deprecated)]
mod common;
use anyhow::Result;
use burn::tensor::{Device, Tensor, TensorData};
use common::{garden_gaussians, load_garden, with_size};
use prisplat::camera::Camera;
use prisplat::gaussians::GaussianData;
use prisplat::gaussians::Gaussians;
use prisplat::render::kernel_tuning::KernelTuning;
use prisplat::render::{Rasterizer, RenderOptions, render};
use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Instant;

/// Dense reference rows are run while `pixels × N` stays below this.
const REFERENCE_LIMIT: f64 = 3e8;

#[derive(Default)]
struct Timing {
    projection_s: f64,
    forward_s: f64,
    backward_s: f64,
    reserved_bytes: u64,
    intersections: u64,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn time_render(
    data: &GaussianData,
    camera: &Camera,
    device: &Device,
    rasterizer: Rasterizer,
    reps: usize,
    kernels: &KernelTuning,
) -> Timing {
    device.memory_cleanup();
    let options = RenderOptions {
        rasterizer,
        kernels: kernels.clone(),
        ..RenderOptions::default()
    };
    let plain = Gaussians::from_data(data, device);
    let tracked = Gaussians::from_data(data, &device.clone().autodiff());
    let (h, w) = (camera.height as usize, camera.width as usize);
    let weights = Tensor::<3>::from_data(
        TensorData::new(vec![0.25f32; h * w * 4], [h, w, 4]),
        &device.clone().autodiff(),
    );
    let mut forward = Vec::new();
    let mut backward = Vec::new();
    let mut projection = Vec::new();
    let mut intersections = 0;
    for rep in 0..reps + 1 {
        let start = Instant::now();
        let projected = if rasterizer == Rasterizer::Kernel {
            let config =
                prisplat::render::project_config(camera, options.sh_degree.min(plain.sh_degree()));
            prisplat::render::splat::project_packed(
                &prisplat::gaussians::GaussianTensors::from_module(&plain),
                config,
            )
        } else {
            prisplat::render::project::project(&plain, camera, options.sh_degree).conics
        };
        device.sync().expect("device sync");
        let t_proj = start.elapsed().as_secs_f64();
        drop(projected);
        let start = Instant::now();
        let out = render(&plain, camera, &options);
        device.sync().expect("device sync");
        let t_fwd = start.elapsed().as_secs_f64();
        intersections = out.intersections;
        drop(out);
        let start = Instant::now();
        let out = render(&tracked, camera, &options);
        let grads = (out.rgba() * weights.clone()).sum().backward();
        let g = tracked.means.grad(&grads);
        device.sync().expect("device sync");
        let t_bwd = start.elapsed().as_secs_f64();
        drop((g, grads));
        if rep > 0 {
            // The first repetition compiles kernels and fills the pools.
            forward.push(t_fwd);
            projection.push(t_proj);
            backward.push(t_bwd);
        }
    }
    Timing {
        projection_s: median(projection),
        forward_s: median(forward),
        backward_s: median(backward),
        reserved_bytes: device
            .memory_pool_usage()
            .map(|u| u.bytes_reserved)
            .unwrap_or(0),
        intersections,
    }
}

/// Rounds of an `--ab` comparison; each round times both variants, in alternating order.
const AB_ROUNDS: usize = 8;

/// `--ab NAME`: times forward and forward+backward of one row with the kernel refinement
/// `NAME` off and on (`prisplat::render::kernel_tuning`), alternating within this one process
/// (ABBA order) so that the shared machine's drift falls on both alike. Prints each variant's
/// medians and the median of the per-round ratios.
fn ab_compare(
    name: &str,
    n: usize,
    camera: &Camera,
    device: &Device,
    garden: &common::Garden,
    base: &KernelTuning,
) -> Result<()> {
    let pair = common::ab_pair(base, name)?;
    let data = garden_gaussians(garden, n);
    // One repetition after a warm-up run inside `time_render`.
    let times = common::ab_rounds(&pair, AB_ROUNDS, |kernels| {
        let t = time_render(&data, camera, device, Rasterizer::Kernel, 1, kernels);
        (t.forward_s, t.backward_s)
    });
    let med = |v: &[(f64, f64)], f: fn(&(f64, f64)) -> f64| median(v.iter().map(f).collect());
    let ratio = |f: fn(&(f64, f64)) -> f64| {
        median(
            times[1]
                .iter()
                .zip(&times[0])
                .map(|(on, off)| f(on) / f(off))
                .collect(),
        )
    };
    println!(
        "A/B `{name}`, {n} Gaussians, {}×{}, {AB_ROUNDS} alternating rounds: forward off {:.3} s / \
         on {:.3} s (on/off {:.3}), fwd+bwd off {:.3} s / on {:.3} s (on/off {:.3})",
        camera.width,
        camera.height,
        med(&times[0], |t| t.0),
        med(&times[1], |t| t.0),
        ratio(|t| t.0),
        med(&times[0], |t| t.1),
        med(&times[1], |t| t.1),
        ratio(|t| t.1),
    );
    Ok(())
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let quick = args.iter().any(|a| a == "--quick");
    let start_load = common::load_average();
    // `--only N`: just the rows with N Gaussians (for quick comparisons; the doc is not written).
    let only: Option<usize> = args
        .iter()
        .position(|a| a == "--only")
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok());
    let device = prisplat::device::wgpu_device();
    let cpu = prisplat::device::cpu_device();
    let adapter = prisplat::device::adapter_name(&device);
    let garden = load_garden().ok_or_else(|| {
        anyhow::anyhow!("../shared/data/garden_points is required for this benchmark")
    })?;
    let base = with_size(&garden.camera, 648, 420);
    let kernels = common::kernel_tuning_from_args(&args)?;
    if let Some(name) = args
        .iter()
        .position(|a| a == "--ab")
        .and_then(|i| args.get(i + 1))
    {
        return ab_compare(
            name,
            only.unwrap_or(100_000),
            &base,
            &device,
            &garden,
            &kernels,
        );
    }
    let mut table = String::new();
    writeln!(
        table,
        "| Gaussians | SH degree | resolution | intersections | projection fwd s | forward s | fwd+bwd s | reserved MiB | Mblend/s fwd | Mblend/s fwd+bwd | reference fwd s | reference fwd+bwd s | kernel speed-up fwd+bwd |"
    )?;
    writeln!(
        table,
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|"
    )?;
    let mut rows: Vec<(usize, u32, u32)> = vec![
        (1_000, 648, 420),
        (10_000, 648, 420),
        (100_000, 648, 420),
        (1_000_000, 648, 420),
    ];
    rows.extend([
        (100_000, 256, 256),
        (100_000, 512, 512),
        (100_000, 1920, 1080),
    ]);
    for (n, w, h) in rows {
        if only.is_some_and(|o| o != n) {
            continue;
        }
        let data = garden_gaussians(&garden, n);
        let camera = with_size(&base, w, h);
        let reps = if quick || n >= 1_000_000 || w * h > 1_000_000 {
            1
        } else {
            3
        };
        let t = time_render(&data, &camera, &device, Rasterizer::Kernel, reps, &kernels);
        let blends = t.intersections as f64 * 256.0;
        let pixels = (w * h) as f64;
        let (ref_f, ref_b, speedup) = if only.is_none() && pixels * n as f64 <= REFERENCE_LIMIT {
            let r = time_render(&data, &camera, &cpu, Rasterizer::Reference, 1, &kernels);
            (
                format!("{:.3}", r.forward_s),
                format!("{:.3}", r.backward_s),
                format!("{:.1}×", r.backward_s / t.backward_s),
            )
        } else {
            ("does not fit".to_string(), "–".to_string(), "–".to_string())
        };
        let line = format!(
            "| {n} | {} | {w}×{h} | {} | {:.3} | {:.3} | {:.3} | {:.0} | {:.0} | {:.0} | {} | {} | {} |",
            data.sh_degree,
            t.intersections,
            t.projection_s,
            t.forward_s,
            t.backward_s,
            t.reserved_bytes as f64 / (1 << 20) as f64,
            blends / t.forward_s / 1e6,
            blends / t.backward_s / 1e6,
            ref_f,
            ref_b,
            speedup,
        );
        println!("{line}");
        writeln!(table, "{line}")?;
    }
    let doc = format!(
        "# Rasterizer benchmarks\n\nProduced by `cargo bench --bench rasterizer{}` on `{adapter}` ({}).\n\n\
         Gaussians from `shared/data/garden_points` (3-NN scales, opacity 0.5, SH degree 3, or the largest that fits one 128 MiB storage binding, lavapipe's and WebGPU's default limit), garden camera 0 \
         rescaled to each resolution. Times are medians after one warm-up (kernel compile) run; \
         projection fwd = the projection alone (CubeCL kernel on the kernel rows; part of forward); forward = render + sync; fwd+bwd = render + `Σ rgba·w` + backward + sync. \
         Blends = 256 × tile intersections (an upper bound of pixel×Gaussian evaluations; early \
         termination skips some). Reserved MiB = the device memory pool after the row (≈ peak). \
         Reference = the dense tensor-op rasterizer on the Flex CPU backend (f32), where `pixels × N ≤ 3e8`. {}\n\n{table}",
        if quick { " -- --quick" } else { "" },
        std::env::consts::ARCH,
        common::run_conditions(start_load),
    );
    if only.is_some() {
        return Ok(());
    }
    let out = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("docs/generated/benchmarks.md");
    common::write_generated(&out, &doc)?;
    println!("wrote {}", out.display());
    Ok(())
}
