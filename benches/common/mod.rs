//! Shared by the benchmarks: Gaussians from ../shared/data/garden_points and camera helpers.
#![allow(dead_code)]

use prisplat::camera::Camera;
use prisplat::gaussians::GaussianData;
use prisplat::init::gaussians_from_points;
use prisplat::render::kernel_tuning::{KernelTuning, Refinement};
use std::path::PathBuf;

pub mod npz;

/// The garden point cloud and its first camera.
pub struct Garden {
    pub points: Vec<[f32; 3]>,
    pub colors: Vec<[f32; 3]>,
    pub camera: Camera,
}

/// Reads the garden points and camera; `None` without ../shared/data.
pub fn load_garden() -> Option<Garden> {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/garden_points/assets/test_garden.npz");
    let arrays = npz::read_npz(&path).ok()?;
    let means = &arrays["means3d"].values;
    let colors = &arrays["colors"].values;
    let view = &arrays["viewmats"].values[0..16];
    let k = &arrays["Ks"].values[0..9];
    let rotation = glam::Mat3::from_cols_array(&[
        view[0] as f32,
        view[4] as f32,
        view[8] as f32,
        view[1] as f32,
        view[5] as f32,
        view[9] as f32,
        view[2] as f32,
        view[6] as f32,
        view[10] as f32,
    ]);
    let camera = Camera {
        width: arrays["width"].values[0] as u32,
        height: arrays["height"].values[0] as u32,
        fx: k[0] as f32,
        fy: k[4] as f32,
        cx: k[2] as f32,
        cy: k[5] as f32,
        rotation,
        translation: glam::Vec3::new(view[3] as f32, view[7] as f32, view[11] as f32),
    };
    Some(Garden {
        points: means
            .chunks(3)
            .map(|p| [p[0] as f32, p[1] as f32, p[2] as f32])
            .collect(),
        colors: colors
            .chunks(3)
            .map(|c| {
                [
                    c[0] as f32 / 255.0,
                    c[1] as f32 / 255.0,
                    c[2] as f32 / 255.0,
                ]
            })
            .collect(),
        camera,
    })
}

/// WebGPU's default `maxStorageBufferBindingSize` (128 MiB), also lavapipe's
/// `maxStorageBufferRange`: no single tensor may be larger.
pub const MAX_BINDING_BYTES: usize = 128 << 20;

/// Largest SH degree (≤ 3) whose `[N,(d+1)²,3]` f32 coefficients fit one binding.
pub fn sh_degree_for(n: usize) -> u32 {
    (0..=3u32)
        .rev()
        .find(|d| n * prisplat::gaussians::sh_coeff_count(*d) * 3 * 4 <= MAX_BINDING_BYTES)
        .unwrap_or(0)
}

/// `n` Gaussians from the garden points (cycled with a small deterministic jitter), opacity 0.5.
pub fn garden_gaussians(garden: &Garden, n: usize) -> GaussianData {
    let m = garden.points.len();
    let (points, colors): (Vec<[f32; 3]>, Vec<[f32; 3]>) = (0..n)
        .map(|i| {
            let p = garden.points[(i * 7919) % m];
            let round = (i / m) as f32;
            let j = 0.01 * round * ((i as f32 * 0.37).sin());
            (
                [p[0] + j, p[1] - j, p[2] + j],
                garden.colors[(i * 7919) % m],
            )
        })
        .unzip();
    let mut data = gaussians_from_points(&points, &colors, sh_degree_for(n));
    // Trained scenes are far more opaque than the 0.1 init; use 0.5 so blending work is typical.
    data.opacity_logits.iter_mut().for_each(|o| *o = 0.0);
    data
}

/// `camera` resized to `width × height` (intrinsics scaled per axis).
pub fn with_size(camera: &Camera, width: u32, height: u32) -> Camera {
    prisplat::scene::images::scale_camera(camera, width, height)
}

/// The kernel switches of a benchmark's command line: `--off NAME[,NAME…]` (refinements
/// off in every measurement), `--rows N` (direct kernels' rows per thread) and
/// `--profile-stages` (print each binning and blending stage's time). The library reads no
/// environment; this is the benchmarks' one place for these switches.
pub fn kernel_tuning_from_args(args: &[String]) -> anyhow::Result<KernelTuning> {
    let value = |flag: &str| {
        args.iter()
            .position(|a| a == flag)
            .and_then(|i| args.get(i + 1))
    };
    let mut tuning = KernelTuning {
        profile_stages: args.iter().any(|a| a == "--profile-stages"),
        ..KernelTuning::default()
    };
    if let Some(list) = value("--off") {
        for name in list.split(',') {
            tuning = tuning.without(refinement(name)?);
        }
    }
    if let Some(rows) = value("--rows") {
        tuning.rows_per_thread = rows
            .parse()
            .map_err(|e| anyhow::anyhow!("--rows {rows}: {e}"))?;
    }
    tuning.validate().map_err(anyhow::Error::msg)?;
    Ok(tuning)
}

/// The kernel refinement named on the command line (`--ab NAME`), or an error listing the
/// names (`prisplat::render::kernel_tuning::Refinement`).
pub fn refinement(name: &str) -> anyhow::Result<Refinement> {
    Refinement::parse(name).map_err(anyhow::Error::msg)
}

/// The two kernel settings an `--ab NAME` compares, `[off, on]`: `NAME` a refinement
/// (`prisplat::render::kernel_tuning::Refinement`) switched off and on in `base`, or
/// `deterministic` for the atomic backward against the deterministic mode.
pub fn ab_pair(base: &KernelTuning, name: &str) -> anyhow::Result<[KernelTuning; 2]> {
    if name == "deterministic" {
        let on = KernelTuning {
            deterministic: true,
            ..base.clone()
        };
        let off = KernelTuning {
            deterministic: false,
            ..base.clone()
        };
        return Ok([off, on]);
    }
    let refinement = refinement(name)
        .map_err(|e| anyhow::anyhow!("{e}, or `deterministic` (the deterministic mode)"))?;
    Ok([base.without(refinement), base.clone()])
}

/// Times `measure` with the settings `[off, on]` (see [`ab_pair`]) for `rounds` rounds after
/// one warm-up round, alternating the order within each round (ABBA), so that a shared
/// machine's drift falls on both alike. Returns `[off, on]` in round order.
pub fn ab_rounds<T>(
    pair: &[KernelTuning; 2],
    rounds: usize,
    mut measure: impl FnMut(&KernelTuning) -> T,
) -> [Vec<T>; 2] {
    let mut times: [Vec<T>; 2] = [Vec::new(), Vec::new()];
    for round in 0..rounds + 1 {
        let order = if round % 2 == 0 {
            [false, true]
        } else {
            [true, false]
        };
        for on in order {
            let t = measure(&pair[on as usize]);
            if round > 0 {
                times[on as usize].push(t);
            }
        }
    }
    times
}

/// The 1-minute load average from `/proc/loadavg` (`None` where it cannot be read). The
/// benchmark machines are shared: printed before and after a run, it tells a slow row from a
/// busy machine.
pub fn load_average() -> Option<f32> {
    let text = std::fs::read_to_string("/proc/loadavg").ok()?;
    text.split_whitespace().next()?.parse().ok()
}

/// The host CPU's model name from `/proc/cpuinfo` (`None` where it cannot be read): sessions
/// can land on different hosts, so a figure is tied to the CPU that produced it.
pub fn cpu_model() -> Option<String> {
    let text = std::fs::read_to_string("/proc/cpuinfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("model name"))?;
    Some(line.split_once(':')?.1.trim().to_string())
}

/// One sentence for a benchmark document: CPU model, logical cores and the load average at the
/// start (`start_load`, from [`load_average`]) and at the end of the run.
pub fn run_conditions(start_load: Option<f32>) -> String {
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    let show = |load: Option<f32>| load.map_or("unknown".to_string(), |l| format!("{l:.2}"));
    format!(
        "Host: {} with {cores} logical cores; 1-minute load average {} at the start, {} at the \
         end (the benchmark itself keeps about the core count busy; well above it, other work \
         shared the machine and times are inflated).",
        cpu_model().unwrap_or_else(|| "unknown CPU".into()),
        show(start_load),
        show(load_average())
    )
}

/// Writes a benchmark's generated document to `path` (under `docs/generated/`, which holds
/// nothing written by hand), creating the folder.
pub fn write_generated(path: &std::path::Path, generated: &str) -> anyhow::Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)?;
    }
    let mut doc = generated.trim_end().to_string();
    doc.push('\n');
    prisplat::image_io::write_atomic(path, doc.as_bytes())
}
