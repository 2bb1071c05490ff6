//! Writes a distractor benchmark: a clean scene (procedural, or the real fox photos) whose
//! training views get transient distractors with ground-truth masks, and whose test views stay
//! clean. The folder is a standard transforms.json layout (see `prisplat::scene::benchmark`),
//! so `fit_scene --data DIR` and any other 3DGS tool fit exactly the same data.
//!
//! ```text
//! cargo run --release --example make_benchmark -- --scene procedural --occlusion medium --seed 0 --out bench/proc_medium
//! ```

use anyhow::Result;
use clap::{Parser, ValueEnum};
use prisplat::scene::benchmark::{
    BenchmarkSource, BenchmarkSpec, FOX_TEST_FRAMES, OcclusionLevel, generate, write,
};
use prisplat::scene::images::Resolution;
use std::path::PathBuf;

#[derive(Clone, Copy, Debug, ValueEnum)]
enum SceneKind {
    /// Textured objects on a textured ground inside a textured backdrop, rendered here.
    Procedural,
    /// The fox photos (`--fox`), 50 training frames with distractors, 17 clean test frames.
    Fox,
}

#[derive(Parser, Debug)]
#[command(about = "Write a distractor benchmark with ground-truth masks and clean test views")]
struct Args {
    /// Clean scene.
    #[arg(long, value_enum, default_value = "procedural")]
    scene: SceneKind,
    /// Occlusion level: low ≈ 5 %, medium ≈ 15 %, high ≈ 30 % of training pixels.
    #[arg(long, value_enum, default_value = "medium")]
    occlusion: OcclusionLevel,
    /// Exact occluded fraction instead of a level (0 < f ≤ 0.9).
    #[arg(long, conflicts_with = "occlusion")]
    occlusion_fraction: Option<f32>,
    /// Per-view exposure change e: training images scaled by a gain in [1 − e, 1 + e].
    #[arg(long, default_value_t = 0.0)]
    exposure_jitter: f32,
    /// Seed of every random choice (same seed → same files).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
    /// Replace an existing benchmark in --out.
    #[arg(long)]
    overwrite: bool,
    /// Procedural scene: image width.
    #[arg(long, default_value_t = 160)]
    width: u32,
    /// Procedural scene: image height.
    #[arg(long, default_value_t = 120)]
    height: u32,
    /// Procedural scene: training views.
    #[arg(long, default_value_t = 32)]
    train_views: usize,
    /// Procedural scene: clean test views.
    #[arg(long, default_value_t = 8)]
    test_views: usize,
    /// Fox scene folder.
    #[arg(long, default_value = "../shared/data/fox")]
    fox: PathBuf,
    /// Fox scene: divide the photo sides by this factor (1080×1920 / 4 = 270×480).
    #[arg(long, default_value_t = 4.0)]
    downscale: f32,
    /// Photos to crop distractor textures from (procedural textures when absent).
    #[arg(long, default_value = "../shared/data/sacre_coeur/images")]
    textures: PathBuf,
}

fn main() -> Result<()> {
    // SAFETY: the first statement of `main`, before any thread exists.
    unsafe { prisplat::device::use_private_runtime_dir_if_unset() };
    let args = Args::parse();
    let source = match args.scene {
        SceneKind::Procedural => BenchmarkSource::Procedural {
            width: args.width,
            height: args.height,
            train_views: args.train_views,
            test_views: args.test_views,
        },
        SceneKind::Fox => BenchmarkSource::Photos {
            folder: args.fox.clone(),
            test_names: FOX_TEST_FRAMES.iter().map(|s| s.to_string()).collect(),
            resolution: Resolution::Downscale(args.downscale),
        },
    };
    let spec = BenchmarkSpec {
        source,
        occlusion: args.occlusion_fraction.unwrap_or(args.occlusion.fraction()),
        exposure_jitter: args.exposure_jitter,
        seed: args.seed,
        texture_photos: Some(args.textures.clone()),
    };
    spec.validate()?;
    let device = prisplat::device::wgpu_device();
    let benchmark = generate(&spec, &device)?;
    write(&benchmark, &args.out, args.overwrite)?;
    let train = benchmark
        .views
        .iter()
        .filter(|v| v.split == prisplat::scene::Split::Train)
        .count();
    println!(
        "wrote {}: {train} training views ({:.1} % of their pixels occluded, target {:.1} %), {} clean test views",
        args.out.display(),
        100.0 * benchmark.mean_coverage(),
        100.0 * spec.occlusion,
        benchmark.views.len() - train
    );
    Ok(())
}
