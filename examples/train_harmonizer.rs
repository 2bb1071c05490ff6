//! Trains the harmonizer on masked views (procedural scenes rendered here and the fox photos),
//! validates on held-out scenes, and writes `DIR/harmonizer.safetensors` (what `fit_scene`
//! loads), `DIR/eval.json`, `DIR/curve.svg` and example panels. Geometry presets
//! (`geometry = true`) first fit every scene once with `training.geometry_fit` and cache the
//! fits in `DIR/geometry/` (or `--geometry DIR`).
//!
//! ```text
//! cargo run --release --example train_harmonizer -- --config configs/harmonizer-tiny.toml --out runs/harmonizer
//! ```

use anyhow::Result;
use clap::Parser;
use prisplat::harmonizer::session::{SessionOptions, run};
use std::path::PathBuf;

#[derive(Parser, Debug)]
#[command(about = "Train the mask-aware LaCT harmonizer on synthetic masked views")]
struct Args {
    /// Preset (configs/harmonizer-tiny.toml, configs/harmonizer-small.toml).
    #[arg(long, default_value = "configs/harmonizer-tiny.toml")]
    config: PathBuf,
    /// Output folder.
    #[arg(long, default_value = "runs/harmonizer")]
    out: PathBuf,
    /// Continue the run in --out.
    #[arg(long)]
    resume: bool,
    /// Override `training.steps`.
    #[arg(long)]
    steps: Option<usize>,
    /// Where the network runs: `cpu` (burn's Flex CPU backend), `wgpu`, or `auto` (cpu on a CPU Vulkan driver
    /// such as lavapipe, else wgpu).
    #[arg(long, default_value = "auto")]
    device: String,
    /// Geometry presets: folder of cached geometry fits (`NAME.ply` + `NAME.json`); missing
    /// fits are made and written there. Default: `OUT/geometry`.
    #[arg(long)]
    geometry: Option<PathBuf>,
}

fn main() -> Result<()> {
    // SAFETY: the first statement of `main`, before any thread exists.
    unsafe { prisplat::device::use_private_runtime_dir_if_unset() };
    let args = Args::parse();
    run(&SessionOptions {
        config: args.config,
        out: args.out,
        resume: args.resume,
        steps: args.steps,
        device: args.device,
        geometry: args.geometry,
    })
}
