//! Renders the built-in procedural scene (no data needed) to PNG files with the tile kernels.
//!
//! `cargo run --release --example render_scene -- --out runs/scene`

use anyhow::Result;
use clap::Parser;
use prisplat::gaussians::Gaussians;
use prisplat::image_io::save_png;
use prisplat::render::{RenderOptions, render};
use prisplat::synthetic::builtin_scene;
use std::path::PathBuf;
use std::time::Instant;

#[derive(Parser, Debug)]
#[command(about = "Render the built-in procedural Gaussian scene to PNG images")]
struct Args {
    /// Output folder (created if missing).
    #[arg(long, default_value = "runs/scene")]
    out: PathBuf,
    /// Number of views on a circle around the scene.
    #[arg(long, default_value_t = 8)]
    views: usize,
    /// Image width in pixels.
    #[arg(long, default_value_t = 320)]
    width: u32,
    /// Image height in pixels.
    #[arg(long, default_value_t = 240)]
    height: u32,
    /// Background RGB, comma separated.
    #[arg(long, default_value = "1,1,1", value_delimiter = ',', num_args = 3)]
    background: Vec<f32>,
}

fn main() -> Result<()> {
    // SAFETY: the first statement of `main`, before any thread exists.
    unsafe { prisplat::device::use_private_runtime_dir_if_unset() };
    let args = Args::parse();
    anyhow::ensure!(args.views > 0, "--views must be at least 1");
    anyhow::ensure!(
        args.width > 0 && args.height > 0,
        "--width and --height must be positive"
    );
    let device = prisplat::device::wgpu_device();
    println!("device: {}", prisplat::device::adapter_name(&device));
    let (data, cameras) = builtin_scene(args.views, args.width, args.height, 0);
    let gaussians = Gaussians::from_data(&data, &device);
    let options = RenderOptions {
        background: [args.background[0], args.background[1], args.background[2]],
        ..RenderOptions::default()
    };
    let bar = indicatif::ProgressBar::new(cameras.len() as u64);
    let start = Instant::now();
    for (i, camera) in cameras.iter().enumerate() {
        let out = render(&gaussians, camera, &options);
        save_png(out.rgb, &args.out.join(format!("view_{i:02}.png")))?;
        bar.inc(1);
    }
    bar.finish_and_clear();
    println!(
        "rendered {} views of {} Gaussians in {:.2} s -> {}",
        cameras.len(),
        data.len(),
        start.elapsed().as_secs_f64(),
        args.out.display()
    );
    Ok(())
}
