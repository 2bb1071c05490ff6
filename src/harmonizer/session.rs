//! One harmonizer training session, as `train_harmonizer` runs it: the training and held-out
//! scenes, their cached geometry fits (geometry presets), the training loop with validation and
//! checkpoints, the held-out evaluation against the baselines, and the run folder:
//!
//! ```text
//! OUT/harmonizer.safetensors  the model (what fit_scene loads) + checkpoint state
//! OUT/eval.json               model and baselines, overall and per held-out scene
//! OUT/curve.svg               training loss and validation PSNR
//! OUT/examples/*.png          held-out panels
//! OUT/geometry/               cached geometry fits (or `SessionOptions::geometry`)
//! ```

use super::data::{
    Example, GeometryExample, ViewSet, group_for, make_example, make_geometry_example, photo_scene,
    procedural_scene,
};
use super::evaluate::{evaluate_geometry, evaluate_lact};
use super::geometry::ensure_geometry;
use super::train::{HarmonizerPreset, HarmonizerTrainer, MODEL_FILE, weighted_psnr};
use super::{Harmonizer, HarmonizerConfig};
use crate::plot::{Series, write_line_charts};
use anyhow::{Context, Result, bail};
use burn::module::Module;
use burn::tensor::Device;
use rand::SeedableRng;
use rand::rngs::StdRng;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Geometry seeds of the held-out procedural validation scenes (training uses 0..n).
pub const VALIDATION_SEEDS: [u64; 2] = [1000, 1001];
/// Seed of the validation examples' masks and targets.
const VALIDATION_SEED: u64 = 0xA11CE;

/// What one session trains and where it writes (the flags of `train_harmonizer`).
#[derive(Clone, Debug)]
pub struct SessionOptions {
    /// Preset (`configs/harmonizer-tiny.toml`, …).
    pub config: PathBuf,
    /// Run folder.
    pub out: PathBuf,
    /// Continue the run in `out`.
    pub resume: bool,
    /// Override `training.steps`.
    pub steps: Option<usize>,
    /// Where the network runs: `cpu` (burn's Flex), `wgpu`, or `auto` (cpu on a CPU Vulkan
    /// driver such as lavapipe, else wgpu).
    pub device: String,
    /// Folder of cached geometry fits (default `out/geometry`).
    pub geometry: Option<PathBuf>,
}

/// Held-out examples of either form.
enum Validation {
    Lact(Vec<Example>),
    Geometry(Vec<GeometryExample>),
}

impl Validation {
    fn len(&self) -> usize {
        match self {
            Validation::Lact(v) => v.len(),
            Validation::Geometry(v) => v.len(),
        }
    }
}

/// Training loss and validation PSNR over steps (kept in the checkpoint).
#[derive(Serialize, Deserialize, Default, Clone)]
struct History {
    loss: Vec<(usize, f32)>,
    validation: Vec<(usize, f64, f64)>,
}

/// The network's device for `choice` (`auto`, `cpu`, `wgpu`).
fn network_device(choice: &str, render_device: &Device) -> Result<Device> {
    Ok(match choice {
        "cpu" => crate::device::cpu_device(),
        "wgpu" => render_device.clone(),
        "auto" => crate::device::auxiliary_device(render_device),
        other => bail!("--device {other}: expected auto, cpu or wgpu"),
    })
}

/// Procedural training scenes and the photo scene's training views; the held-out procedural
/// scenes and the photo scene's held-out frames.
fn scenes(
    preset: &HarmonizerPreset,
    rng: &mut StdRng,
    render_device: &Device,
) -> Result<(Vec<ViewSet>, Vec<ViewSet>)> {
    let t = &preset.training;
    let s = preset.model.image_size;
    let mut scenes: Vec<ViewSet> = (0..t.procedural_scenes as u64)
        .map(|seed| procedural_scene(seed, t.views_per_scene, s, rng, render_device))
        .collect();
    let held_out: Vec<String> = crate::scene::benchmark::FOX_TEST_FRAMES
        .iter()
        .map(|s| s.to_string())
        .collect();
    let photos = Path::new(&t.photos);
    let mut validation_sets: Vec<ViewSet> = VALIDATION_SEEDS
        .iter()
        .map(|&seed| procedural_scene(seed, t.views_per_scene, s, rng, render_device))
        .collect();
    if !t.photos.is_empty() && photos.is_dir() {
        scenes.push(photo_scene(photos, &held_out, s, false)?);
        validation_sets.push(photo_scene(photos, &held_out, s, true)?);
    } else if !t.photos.is_empty() {
        eprintln!(
            "warning: photo scene {} not found; training on procedural scenes only",
            photos.display()
        );
    }
    Ok((scenes, validation_sets))
}

/// Geometry presets: fits every scene once (or reads the cached fit) and attaches its renders.
fn attach_geometry(
    preset: &HarmonizerPreset,
    sets: &mut [&mut ViewSet],
    dir: &Path,
    render_device: &Device,
) -> Result<()> {
    let t = &preset.training;
    let fit_config = crate::train::TrainConfig::load(Path::new(&t.geometry_fit))
        .map_err(|e| anyhow::anyhow!("training.geometry_fit: {e}"))?;
    println!(
        "geometry: {} scenes, {} ({} steps each), cached in {}",
        sets.len(),
        t.geometry_fit,
        fit_config.schedule.iterations,
        dir.display()
    );
    for set in sets.iter_mut() {
        let record = ensure_geometry(set, dir, &fit_config, t.seed, true, render_device)?;
        println!(
            "  {}: {} Gaussians from {} init, PSNR fitted views {:.2} dB, views left out {:.2} dB ({:.0} s{})",
            record.scene,
            record.gaussians,
            record.init,
            record.fitted_psnr,
            record.held_out_psnr,
            record.seconds,
            if record.cached { ", cached" } else { "" }
        );
    }
    Ok(())
}

/// The held-out examples of the preset's form.
fn validation_examples(
    preset: &HarmonizerPreset,
    validation_sets: &[ViewSet],
) -> Result<Validation> {
    let t = &preset.training;
    let s = preset.model.image_size;
    let mut val_rng = StdRng::seed_from_u64(VALIDATION_SEED);
    Ok(if preset.model.geometry {
        let mut examples = Vec::new();
        for set in validation_sets {
            let targets: Vec<usize> = (0..set.views.len())
                .filter(|&i| set.views[i].target && !set.views[i].fitted)
                .collect();
            for k in 0..t.validation_examples {
                let target = targets[(k * 7919) % targets.len()];
                let group = group_for(set, target, t.context_views);
                examples.push(make_geometry_example(
                    set,
                    &group,
                    s,
                    t.mask_supports,
                    t.jitter(),
                    &mut val_rng,
                )?);
            }
        }
        Validation::Geometry(examples)
    } else {
        Validation::Lact(
            validation_sets
                .iter()
                .flat_map(|set| {
                    let targets: Vec<usize> = (0..set.views.len())
                        .filter(|&i| set.views[i].target)
                        .collect();
                    (0..t.validation_examples)
                        .map(|k| {
                            let target = targets[(k * 7919) % targets.len()];
                            let group = group_for(set, target, t.context_views);
                            make_example(set, &group, s, t.mask_supports, &mut val_rng)
                        })
                        .collect::<Vec<_>>()
                })
                .collect(),
        )
    })
}

/// Mean PSNR (inside the mask, whole view) of `model` over the held-out examples.
fn validate(model: &Harmonizer, validation: &Validation, device: &Device) -> Result<(f64, f64)> {
    let (mut masked, mut full) = (0.0, 0.0);
    let mut score = |out: Vec<f32>, truth: &[f32], hidden: &[f32]| {
        masked += weighted_psnr(&out, truth, Some(hidden));
        full += weighted_psnr(&out, truth, None);
    };
    let host = |t: burn::tensor::TensorData| -> Result<Vec<f32>> {
        t.convert::<f32>()
            .try_into_vec()
            .map_err(|e| anyhow::anyhow!("reading a harmonizer output: {e:?}"))
    };
    match validation {
        Validation::Lact(examples) => {
            for ex in examples {
                let out = host(model.forward(&ex.input, device)?.into_data())?;
                score(out, &ex.target_rgb, &ex.hidden);
            }
        }
        Validation::Geometry(examples) => {
            for ex in examples {
                let out = host(model.forward_geometry(&ex.input, device)?.into_data())?;
                score(out, &ex.target_rgb, &ex.hidden);
            }
        }
    }
    let n = validation.len().max(1) as f64;
    Ok((masked / n, full / n))
}

/// The training loop: steps with validation every `validate_every`, checkpoints every
/// `checkpoint_every` and at the end, a progress bar (log lines without a terminal). Returns
/// the seconds this run trained.
fn train_loop(
    trainer: &mut HarmonizerTrainer,
    history: &mut History,
    validation: &Validation,
    out: &Path,
    device: &Device,
) -> Result<f64> {
    let steps = trainer.preset.training.steps;
    let bar = indicatif::ProgressBar::new(steps as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:30} {pos}/{len} {msg} [{elapsed_precise} < {eta_precise}]",
        )
        .expect("template"),
    );
    bar.set_position(trainer.step as u64);
    let terminal = std::io::IsTerminal::is_terminal(&std::io::stderr());
    if trainer.step == 0 {
        // The curve starts at the untrained model (for geometry models: the prior itself).
        let (m, f) = validate(&trainer.model.valid(), validation, device)?;
        history.validation.push((0, m, f));
        eprintln!("[0/{steps}] val PSNR masked {m:.2} / full {f:.2} dB");
    }
    let start = Instant::now();
    let first = trainer.step;
    let (validate_every, checkpoint_every) = (
        trainer.preset.training.validate_every,
        trainer.preset.training.checkpoint_every,
    );
    while trainer.step < steps {
        let loss = trainer.train_step()?;
        if !loss.is_finite() {
            bail!("the loss became {loss} at step {}", trainer.step);
        }
        history.loss.push((trainer.step, loss));
        let step = trainer.step;
        if step.is_multiple_of(validate_every) || step == steps {
            let (m, f) = validate(&trainer.model.valid(), validation, device)?;
            history.validation.push((step, m, f));
        }
        let msg = format!(
            "loss {loss:.4} | {:.2} s/step{}",
            start.elapsed().as_secs_f64() / (step - first) as f64,
            history.validation.last().map_or(String::new(), |v| format!(
                " | val PSNR masked {:.2} / full {:.2} dB",
                v.1, v.2
            ))
        );
        if !terminal && step.is_multiple_of(25) {
            eprintln!("[{step}/{steps}] {msg}");
        }
        bar.set_message(msg);
        bar.set_position(step as u64);
        if step.is_multiple_of(checkpoint_every) || step == steps {
            let mut extra = BTreeMap::new();
            extra.insert("history".to_string(), serde_json::to_string(&history)?);
            trainer.save(out, &extra)?;
        }
    }
    bar.finish_and_clear();
    Ok(start.elapsed().as_secs_f64())
}

/// Runs one session (see the module docs).
pub fn run(options: &SessionOptions) -> Result<()> {
    let mut preset = HarmonizerPreset::load(&options.config)?;
    if let Some(s) = options.steps {
        preset.training.steps = s;
    }
    let render_device = crate::device::wgpu_device();
    // `training.devices`: the first holds the model and the optimiser, the rest are
    // data-parallel replicas; empty: `--device` alone.
    let named: Vec<Device> = preset
        .training
        .devices
        .iter()
        .map(|name| {
            crate::device::named_device(name).map_err(|e| anyhow::anyhow!("training.devices: {e}"))
        })
        .collect::<Result<_>>()?;
    let device = match named.first() {
        Some(first) => first.clone(),
        None => network_device(&options.device, &render_device)?,
    };
    let out = &options.out;
    let model_file = out.join(MODEL_FILE);
    if model_file.exists() && !options.resume {
        bail!(
            "{} already holds a run; pass --resume or choose another --out",
            out.display()
        );
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let t = &preset.training;
    let s = preset.model.image_size;
    println!(
        "model: {} parameters (d {}, {} blocks, {}²) | paper model for reference: {} parameters",
        preset.model.parameter_count(),
        preset.model.dim,
        preset.model.layers,
        s,
        HarmonizerConfig::paper().parameter_count()
    );
    let mut rng = StdRng::seed_from_u64(t.seed);
    let (mut scenes, mut validation_sets) = scenes(&preset, &mut rng, &render_device)?;
    if preset.model.geometry {
        let dir = options
            .geometry
            .clone()
            .unwrap_or_else(|| out.join("geometry"));
        let mut all: Vec<&mut ViewSet> = scenes
            .iter_mut()
            .chain(validation_sets.iter_mut())
            .collect();
        attach_geometry(&preset, &mut all, &dir, &render_device)?;
    }
    let validation = validation_examples(&preset, &validation_sets)?;
    println!(
        "data: {} training scenes ({} views), {} validation examples from {} held-out scenes | device: {}",
        scenes.len(),
        scenes.iter().map(|s| s.views.len()).sum::<usize>(),
        validation.len(),
        validation_sets.len(),
        crate::device::adapter_name(&device)
    );
    let mut trainer = HarmonizerTrainer::new(preset.clone(), scenes, &device)?
        .with_replicas(named.get(1..).unwrap_or(&[]));
    if trainer.examples_per_step() > 1 {
        println!(
            "data-parallel: {} devices ({}), {} examples per step, gradients averaged on the first",
            trainer.examples_per_step(),
            preset.training.devices.join(", "),
            trainer.examples_per_step()
        );
    }
    let mut history = History::default();
    if options.resume {
        let meta = trainer.resume(out)?;
        if let Some(h) = meta.get("history") {
            history = serde_json::from_str(h).context("history in the checkpoint")?;
        }
        println!("resumed at step {}", trainer.step);
    }
    let train_seconds = train_loop(&mut trainer, &mut history, &validation, out, &device)?;
    write_curve(out, &history)?;
    // Facts of the run that both forms' eval.json carry.
    let facts = serde_json::json!({
        "image_size": s,
        "context_views": preset.training.context_views,
        "params": preset.model.parameter_count(),
        "steps": trainer.step,
        "train_seconds_this_run": train_seconds,
        "validation_examples": validation.len(),
        "device": crate::device::adapter_name(&device),
    });
    let model = trainer.model.valid();
    let eval = evaluate_session(&preset, &model, validation, out, &device, &render_device)?;
    write_eval(out, eval, &facts)
}

/// The trained model's evaluation on the held-out examples, with the baselines, as
/// `eval.json`'s body; example panels go to `OUT/examples`.
fn evaluate_session(
    preset: &HarmonizerPreset,
    model: &Harmonizer,
    validation: Validation,
    out: &Path,
    device: &Device,
    render_device: &Device,
) -> Result<serde_json::Value> {
    let lpips_path = Path::new("../shared/data/lpips/alex.safetensors");
    // AlexNet beside lavapipe runs on the CPU tensor backend (`device::auxiliary_device`).
    let lpips_device = crate::device::auxiliary_device(render_device);
    let lpips = lpips_path
        .is_file()
        .then(|| crate::lpips::Lpips::load(lpips_path, crate::lpips::LpipsNet::Alex, &lpips_device))
        .transpose()?;
    let lpips = lpips.as_ref().map(|l| (l, &lpips_device));
    Ok(match validation {
        Validation::Geometry(examples) => {
            let evaluation = evaluate_geometry(
                model,
                &examples,
                device,
                lpips,
                Some((&out.join("examples"), 6)),
            )?;
            serde_json::json!({
                "model": evaluation.overall.get("model"),
                "baselines": evaluation.overall.iter().filter(|(k, _)| k.as_str() != "model").collect::<BTreeMap<_, _>>(),
                "by_scene": evaluation.by_scene,
                "bar": evaluation.bar,
                "passes_bar": evaluation.passes(),
                "seconds_per_target_view": evaluation.seconds_per_target_view,
                "seconds_per_target_view_256": geometry_seconds_at(preset, 256, device)?,
                "preset": preset,
                "nearest_view_note": "perfect-depth oracle: each hidden pixel from the first support that sees it through the true depth (rendered scenes only)",
            })
        }
        Validation::Lact(examples) => {
            let evaluation = evaluate_lact(
                model,
                &examples,
                device,
                lpips,
                Some((&out.join("examples"), 4)),
            )?;
            let with_depth = evaluation.nearest_view_with_depth;
            serde_json::json!({
                "model": evaluation.overall.get("model"),
                "model_composited": evaluation.overall.get("model_composited"),
                "baselines": evaluation.overall.iter().filter(|(k, _)| !k.starts_with("model")).collect::<BTreeMap<_, _>>(),
                "seconds_per_target_view": evaluation.seconds_per_target_view,
                "seconds_per_target_view_256": lact_seconds_at(preset, 256, render_device, device)?,
                "by_scene": evaluation.by_scene,
                "nearest_view_note": format!("copies each hidden pixel from the nearest support that sees it: by depth reprojection in the {with_depth} examples with depth (rendered scenes), from the same image position in the other {} (photos)", examples.len() - with_depth),
            })
        }
    })
}

/// Seconds of one pure-LaCT forward pass at `size`² with the preset's architecture (the cost
/// does not depend on the weights).
fn lact_seconds_at(
    preset: &HarmonizerPreset,
    size: usize,
    render_device: &Device,
    device: &Device,
) -> Result<f64> {
    let config = HarmonizerConfig {
        image_size: size,
        ..preset.model.clone()
    };
    let model = Harmonizer::new(&config, device)?;
    let example = {
        let set = procedural_scene(
            VALIDATION_SEEDS[0],
            preset.training.context_views + 2,
            size,
            &mut StdRng::seed_from_u64(1),
            render_device,
        );
        let group = group_for(&set, 0, preset.training.context_views);
        make_example(&set, &group, size, true, &mut StdRng::seed_from_u64(2))
    };
    let _ = model.forward(&example.input, device)?; // warm-up
    let timer = Instant::now();
    let _ = model.forward(&example.input, device)?.into_data();
    Ok(timer.elapsed().as_secs_f64())
}

/// Writes `OUT/eval.json`: `eval` with the `facts` object's fields added, and prints it.
fn write_eval(out: &Path, mut eval: serde_json::Value, facts: &serde_json::Value) -> Result<()> {
    if let (Some(e), Some(f)) = (eval.as_object_mut(), facts.as_object()) {
        e.extend(f.clone());
    }
    let text = serde_json::to_string_pretty(&eval)?;
    crate::image_io::write_atomic(&out.join("eval.json"), text.as_bytes())?;
    println!("{text}");
    println!("wrote {}", out.display());
    Ok(())
}

/// Seconds of one geometry forward pass at `size`² with the preset's architecture and
/// `context_views − 1` warps (the cost does not depend on the weights or the pixel values).
fn geometry_seconds_at(preset: &HarmonizerPreset, size: usize, device: &Device) -> Result<f64> {
    let config = HarmonizerConfig {
        image_size: size,
        ..preset.model.clone()
    };
    let model = Harmonizer::new(&config, device)?;
    let input =
        crate::harmonizer::GeometryInput::timing_probe(size, preset.training.context_views - 1);
    let _ = model.forward_geometry(&input, device)?.into_data(); // warm-up
    let timer = Instant::now();
    let _ = model.forward_geometry(&input, device)?.into_data();
    Ok(timer.elapsed().as_secs_f64())
}

/// Writes `OUT/curve.svg`: training loss and validation PSNR.
fn write_curve(out: &Path, history: &History) -> Result<()> {
    write_line_charts(
        &out.join("curve.svg"),
        "step",
        &[
            (
                "training loss",
                vec![Series {
                    label: "MSE + masked MSE".into(),
                    color: plotters::style::BLUE,
                    points: history
                        .loss
                        .iter()
                        .map(|&(i, l)| (i as f64, l as f64))
                        .collect(),
                }],
            ),
            (
                "validation PSNR (dB)",
                vec![
                    Series {
                        label: "inside the mask".into(),
                        color: plotters::style::RED,
                        points: history
                            .validation
                            .iter()
                            .map(|&(i, m, _)| (i as f64, m))
                            .collect(),
                    },
                    Series {
                        label: "whole view".into(),
                        color: plotters::style::BLACK,
                        points: history
                            .validation
                            .iter()
                            .map(|&(i, _, f)| (i as f64, f))
                            .collect(),
                    },
                ],
            ),
        ],
    )?;
    Ok(())
}
