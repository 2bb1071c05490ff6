//! Fits a Gaussian scene to posed photos (or, with no `--data`, to the built-in synthetic scene)
//! and writes a run folder with the PLY, test renders, metrics, training curve and report.
//!
//! ```text
//! cargo run --release --example fit_scene -- --data PATH --config configs/cpu.toml --out runs/x
//! ```

use anyhow::{Context, Result};
use clap::Parser;
use prisplat::fit::default_method::default_method;
use prisplat::fit::{FitOptions, FitOutcome, fit};
use prisplat::scene::SplitRule;
use prisplat::train::TrainConfig;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// The built-in scene's preset, compiled in so the command works from any folder.
const DEMO_CONFIG: &str = include_str!("../configs/demo.toml");

#[derive(Parser, Debug)]
#[command(
    about = "Fit 3D Gaussians to posed photos (COLMAP model or transforms.json folder)",
    long_about = "Fit 3D Gaussians to posed photos. --data takes a folder with a COLMAP model (sparse/0 or sparse, binary or text, images in images/) or a transforms.json. Without --data the built-in procedural scene is fitted, so the command works on a fresh machine. Ctrl-C writes a checkpoint; --resume continues it."
)]
struct Args {
    /// Scene folder (COLMAP or transforms.json); omitted: the built-in synthetic scene.
    #[arg(long)]
    data: Option<PathBuf>,
    /// TOML preset (configs/paper.toml, cpu.toml, fast.toml, tiny.toml, demo.toml); omitted:
    /// configs/demo.toml for the built-in scene, the built-in defaults (cpu.toml without its point bootstrap) with --data.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Run folder.
    #[arg(long, default_value = "runs/fit")]
    out: PathBuf,
    /// Continue the run in --out from its checkpoint.
    #[arg(long)]
    resume: bool,
    /// Test views: a file with one name per line or comma-separated names (stems such as 0005
    /// match images/0005.jpg). Default: the layout's own rule (On-the-go split.json,
    /// train_list.txt/test_list.txt, RobustNeRF clutter/extra) or every 8th view.
    #[arg(long)]
    test_list: Option<String>,
    /// Hold out every n-th view instead (overrides the layout's rule).
    #[arg(long, conflicts_with = "test_list")]
    test_every: Option<usize>,
    /// Override `data.downscale` (divide photo sides by this factor).
    #[arg(long)]
    downscale: Option<f32>,
    /// Override `data.max_side` (longest side in pixels).
    #[arg(long)]
    max_side: Option<u32>,
    /// Method (overrides `stages.method`): vanilla 3DGS, mask (mask MLP + delayed growth, no
    /// harmonizer), or prisplat (mask + the harmonisation window). Default with `--data`:
    /// prisplat with the shipped harmonizer, unless the preset names `stages.method` (the
    /// benchmark presets say vanilla); the built-in scene: its preset's (vanilla).
    #[arg(long, value_enum)]
    method: Option<prisplat::train::stages::Method>,
    /// Override one configuration value, `section.key=value` (repeatable), e.g.
    /// `--set harmonize.composite=true --set schedule.iterations=500`; applied after `--config`.
    #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
    overrides: Vec<String>,
    /// Harmonizer weights for `--method prisplat` (overrides `harmonize.checkpoint`): a
    /// `train_harmonizer` folder's `harmonizer.safetensors`; default: the harmonizer shipped
    /// with the tool.
    #[arg(long)]
    harmonizer: Option<PathBuf>,
    /// Override `schedule.iterations`: the preset's recipe over this many steps, every stage
    /// boundary (growth, resets, mask start, the harmonisation event) moved in proportion.
    #[arg(long)]
    iterations: Option<usize>,
    /// Image cache folder.
    #[arg(long, default_value = "runs/.cache/images")]
    cache: PathBuf,
    /// Do not cache decoded images.
    #[arg(long)]
    no_cache: bool,
}

fn main() -> Result<()> {
    // SAFETY: the first statement of `main`, before any thread exists.
    unsafe { prisplat::device::use_private_runtime_dir_if_unset() };
    let args = Args::parse();
    let preset_text = match &args.config {
        Some(path) => Some(
            std::fs::read_to_string(path)
                .with_context(|| format!("reading the preset {}", path.display()))?,
        ),
        None => None,
    };
    let (mut config, config_name) = match (&args.config, &args.data) {
        (Some(path), _) => (TrainConfig::load(path)?, path.display().to_string()),
        // The built-in scene gets a preset sized for it (configs/demo.toml, compiled in).
        (None, None) => (
            TrainConfig::from_toml(DEMO_CONFIG, "configs/demo.toml")?,
            "configs/demo.toml (built-in scene preset)".to_string(),
        ),
        (None, Some(_)) => (
            TrainConfig::default(),
            "built-in defaults (cpu schedule)".to_string(),
        ),
    };
    if let Some(d) = args.downscale {
        config.data.downscale = d;
        config.data.max_side = 0;
    }
    if let Some(m) = args.max_side {
        config.data.max_side = m;
    }
    let default = default_method(args.data.is_some(), preset_text.as_deref());
    if let Some(m) = args.method.or(default) {
        config.stages.method = m;
    }
    if let Some(h) = &args.harmonizer {
        config.harmonize.checkpoint = h.display().to_string();
    }
    if let Some(n) = args.iterations {
        // The same recipe over n steps: every stage boundary moves with the run's end.
        config = config.with_iterations(n.into());
    }
    for assignment in &args.overrides {
        config = config.with_override(assignment)?;
    }
    config.validate("command line")?;
    let split = match (&args.test_list, args.test_every) {
        (Some(list), _) => SplitRule::test_names_from(list)?,
        (None, Some(n)) => SplitRule::EveryNth(n),
        (None, None) => SplitRule::Auto,
    };
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        ctrlc::set_handler(move || {
            if stop.swap(true, Ordering::SeqCst) {
                eprintln!("second Ctrl-C: exiting without a checkpoint");
                std::process::exit(130);
            }
            eprintln!(
                "\nCtrl-C: finishing this step and writing a checkpoint (Ctrl-C again to quit now)"
            );
        })
        .context("installing the Ctrl-C handler")?;
    }
    let device = prisplat::device::wgpu_device();
    println!("device: {}", prisplat::device::adapter_name(&device));
    println!(
        "data: {} | config: {config_name} | out: {}",
        args.data
            .as_ref()
            .map_or("built-in synthetic scene".to_string(), |d| d
                .display()
                .to_string()),
        args.out.display()
    );
    let options = FitOptions {
        data: args.data.clone(),
        config,
        config_name,
        out: args.out.clone(),
        resume: args.resume,
        split,
        cache_dir: (!args.no_cache).then(|| args.cache.clone()),
        progress: true,
        stop,
        stop_after: None,
    };
    match fit(&options, &device)? {
        FitOutcome::Finished(m) => {
            let lpips = m
                .mean
                .lpips
                .map_or("n/a".to_string(), |v| format!("{v:.4}"));
            println!(
                "test PSNR {:.2} dB | SSIM {:.4} | LPIPS {lpips} | {} Gaussians | {:.1} s | peak {:.2} GiB",
                m.mean.psnr,
                m.mean.ssim,
                m.num_gaussians,
                m.wall_time_s,
                m.peak_memory_bytes as f64 / (1u64 << 30) as f64
            );
            println!("report: {}", args.out.join("report.md").display());
        }
        FitOutcome::Interrupted { iteration } => {
            println!(
                "stopped at iteration {iteration}; continue with the same command plus --resume"
            );
        }
    }
    Ok(())
}
