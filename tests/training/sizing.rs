//! Automatic sizing: growth that did not pay is rolled back to the model kept at its window's
//! start, rewound with the step count, or trimmed weakest first, the final prune keeps its
//! bound, SH bands that carry nothing are dropped and bands that carry signal are kept, a
//! shrink trial trains both branches on the same views and goes on with the one it chose, and
//! an all-`"auto"` fit reports every choice and writes what it chose.

use super::{device, host, small_builtin_views, tiny_config};
use crate::common::{fit_options, temp_dir};
use prisplat::fit::{FitOutcome, fit};
use prisplat::gaussians::GaussianData;
use prisplat::metrics::psnr;
use prisplat::train::sizing::{Count, GrowthStop, TrialOutcome, UnpaidGrowth};
use prisplat::train::sizing_final::{drop_bands, final_prune, trim_to};
use prisplat::train::{StepResult, Trainer, checkpoint};

/// Renders every training view of `trainer` at its current degree.
fn renders(trainer: &Trainer) -> Vec<burn::tensor::Tensor<3>> {
    trainer
        .views
        .iter()
        .map(|v| trainer.render(&v.camera))
        .collect()
}

fn worst(a: &[burn::tensor::Tensor<3>], b: &[burn::tensor::Tensor<3>]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| psnr(x.clone(), y.clone()))
        .fold(f64::INFINITY, f64::min)
}

/// `truth` plus `extra` faint random Gaussians (opacity ≈ 0.01) spread through the scene.
fn with_faint_extras(truth: &GaussianData, extra: usize) -> GaussianData {
    let mut faint = prisplat::synthetic::random_gaussians(extra, truth.sh_degree, 9);
    faint.opacity_logits.iter_mut().for_each(|o| *o = -4.6);
    let mut all = truth.clone();
    all.means.extend(&faint.means);
    all.log_scales.extend(&faint.log_scales);
    all.quats.extend(&faint.quats);
    all.sh_coeffs.extend(&faint.sh_coeffs);
    all.opacity_logits.extend(&faint.opacity_logits);
    all
}

#[test]
fn the_final_prune_keeps_every_training_render_within_its_bound() {
    let device = device();
    let (truth, views) = small_builtin_views(&device);
    let init = with_faint_extras(&truth, 400);
    let mut config = tiny_config();
    config.model.max_gaussians = Count::Auto;
    let bound = config.sizing.prune_min_psnr;
    let mut trainer = Trainer::new(config, &init, views, 1.0, &device).unwrap();
    let before = renders(&trainer);
    let n = trainer.params.len();
    let images: Vec<_> = trainer.views.iter().map(|v| v.image()).collect();
    let photo = |r: &[burn::tensor::Tensor<3>]| {
        r.iter()
            .zip(&images)
            .map(|(x, y)| psnr(x.clone(), y.clone()))
            .sum::<f64>()
            / r.len() as f64
    };
    let result = final_prune(&mut trainer).unwrap();
    let pruned = result.count;
    let after = renders(&trainer);
    let measured = worst(&after, &before);
    let loss = photo(&before) - photo(&after);
    eprintln!(
        "pruned {pruned} of {n}: worst training render {measured:.2} dB, photo PSNR {loss:+.4} dB lost (reported {result:?}, bounds {bound} dB, {} dB)",
        trainer.config.sizing.max_loss_db
    );
    assert_eq!(trainer.params.len(), n - pruned);
    assert!(pruned >= 100, "the faint extras should go: {pruned} pruned");
    assert!(measured >= bound, "{measured} dB < {bound} dB");
    assert!(
        loss <= trainer.config.sizing.max_loss_db + 1e-9,
        "{loss} dB lost"
    );
    assert!((result.worst_psnr.unwrap() - measured).abs() < 1e-3);
    assert!((result.loss_db.unwrap() - loss).abs() < 1e-6);
    // A tighter bound prunes less (here: nothing it cannot prove harmless).
    let mut strict = Trainer::new(
        {
            let mut c = tiny_config();
            c.model.max_gaussians = Count::Auto;
            c.sizing.prune_min_psnr = 200.0;
            c
        },
        &init,
        trainer.views.clone(),
        1.0,
        &device,
    )
    .unwrap();
    let before = renders(&strict);
    let strict_pruned = final_prune(&mut strict).unwrap().count;
    assert!(strict_pruned <= pruned);
    assert!(worst(&renders(&strict), &before) >= 200.0 || strict_pruned == 0);
}

/// Each Gaussian's `Σ (α·T)²` over the training views of `trainer`, with its centre (host).
fn weights_by_mean(trainer: &Trainer) -> Vec<([u32; 3], f32)> {
    let tensors = trainer.params.tensors();
    let options = prisplat::render::RenderOptions {
        accumulate_stats: true,
        sh_degree: trainer.sh_degree_at(trainer.iteration.max(1)),
        ..Default::default()
    };
    let mut total = vec![0.0f32; trainer.params.len()];
    for v in &trainer.views {
        let out = prisplat::render::render_tensors(&tensors, &v.camera, &options);
        for (t, w) in total.iter_mut().zip(host(out.weight_sq)) {
            *t += w;
        }
    }
    host(tensors.means)
        .chunks(3)
        .map(|m| [m[0].to_bits(), m[1].to_bits(), m[2].to_bits()])
        .zip(total)
        .collect()
}

#[test]
fn trimming_unpaid_growth_removes_the_weakest_gaussians_first() {
    // The scene's Gaussians plus 400 faint ones (what growth that did not pay leaves), trimmed
    // back to the scene's count: exactly the 400 with the least accumulated blend weight go,
    // and the renders lose next to nothing.
    let device = device();
    let (truth, views) = small_builtin_views(&device);
    let init = with_faint_extras(&truth, 400);
    let mut config = tiny_config();
    config.model.max_gaussians = Count::Auto;
    let mut trainer = Trainer::new(config, &init, views, 1.0, &device).unwrap();
    let before = weights_by_mean(&trainer);
    let full = renders(&trainer);
    let removed = trim_to(&mut trainer, truth.len()).unwrap();
    assert_eq!(removed, 400);
    assert_eq!(trainer.params.len(), truth.len());
    assert_eq!(
        trainer.stats.grad_sum.dims(),
        [truth.len()],
        "density statistics follow"
    );
    let kept: std::collections::HashSet<[u32; 3]> = weights_by_mean(&trainer)
        .into_iter()
        .map(|(m, _)| m)
        .collect();
    let (kept_w, gone_w): (Vec<_>, Vec<_>) = before.iter().partition(|(m, _)| kept.contains(m));
    let weakest_kept = kept_w.iter().map(|(_, w)| *w).fold(f32::INFINITY, f32::min);
    let strongest_gone = gone_w.iter().map(|(_, w)| *w).fold(0.0f32, f32::max);
    assert_eq!(gone_w.len(), 400);
    assert!(
        strongest_gone <= weakest_kept,
        "removed weight {strongest_gone} > kept weight {weakest_kept}"
    );
    let trimmed = worst(&renders(&trainer), &full);
    eprintln!("trimmed 400: worst training render {trimmed:.2} dB from the untrimmed");
    assert!(trimmed >= 40.0, "{trimmed} dB");
    assert_eq!(
        trim_to(&mut trainer, truth.len() + 5).unwrap(),
        0,
        "nothing to trim"
    );
}

/// tiny.toml with an automatic budget and 50-step sizing windows.
fn auto_tiny_config() -> prisplat::train::TrainConfig {
    let mut config = tiny_config();
    config.model.max_gaussians = Count::Auto;
    config.sizing.window = 50;
    config
}

/// A trainer on the small built-in views with an automatic budget, 50-step windows, one unpaid
/// score freezing the budget, density control every `interval` steps until 1 000 (tiny.toml:
/// no opacity reset) and `unpaid` as the removal.
fn windowed_trainer(unpaid: UnpaidGrowth, interval: usize) -> Trainer {
    let (truth, views) = small_builtin_views(&device());
    let mut config = auto_tiny_config();
    config.sizing.growth_patience = 1;
    config.densify.stop = 1000;
    config.densify.interval = interval;
    config.sizing.unpaid_growth = unpaid;
    Trainer::new(config, &truth, views, 1.0, &device()).unwrap()
}

/// Steps `trainer` until a measurement starts a grow window after the initial ones (which
/// grow as one and are not scored; `seen` gets every step's result); returns that iteration
/// and the model there.
fn step_to_a_grow_window_start(
    trainer: &mut Trainer,
    mut seen: impl FnMut(&StepResult),
) -> (usize, GaussianData) {
    loop {
        let step = trainer.step().unwrap();
        seen(&step);
        let it = trainer.iteration;
        let initial_done = trainer
            .sizing
            .measurements
            .iter()
            .filter(|m| m.could_grow)
            .count()
            >= trainer.config.sizing.initial_grow_windows;
        if initial_done && trainer.sizing.grow_window_starts_at(it) {
            return (it, trainer.params.to_data());
        }
        assert!(it < 400, "no grow window started");
    }
}

/// The decision the measurement at `decided` would take when the growth since `start` did not
/// pay: the budget goes back to `keep` and the removal is pending.
fn decide_unpaid(trainer: &mut Trainer, start: usize, decided: usize, keep: usize) {
    trainer.sizing.growth_stop = Some(GrowthStop {
        iteration: decided,
        gaussians: keep,
        gain_db_per_1k: -1.0,
        gaussians_at_decision: trainer.params.len(),
        from_iteration: Some(start),
        removal: None,
        rewound_steps: 0,
        undone_measurements: Vec::new(),
    });
    trainer.sizing.budget = Some(keep);
    trainer.sizing.trim_pending = true;
}

/// How the growth stop says the growth was removed.
fn removal(trainer: &Trainer) -> String {
    let stop = trainer.sizing.growth_stop.as_ref().unwrap();
    stop.removal.clone().expect("a removal recorded")
}

#[test]
fn unpaid_growth_is_rolled_back_to_the_model_kept_at_its_window_start() {
    // An automatic budget with 50-step windows: the model at the measurement that starts a
    // grow window is kept; when that window's growth does not pay, exactly that model (values
    // and count) comes back. Under `trim` the excess goes by blend weight instead.
    assert_eq!(
        tiny_config().sizing.unpaid_growth,
        UnpaidGrowth::Rewind,
        "the default"
    );
    // The model is kept after the update of the step that measures, before its density
    // control: with density control every 7 steps, none runs at the measurements (multiples of
    // 50) before 350, so the model after such a step is the kept one.
    let mut trainer = windowed_trainer(UnpaidGrowth::Rollback, 7);
    let (start, kept) = step_to_a_grow_window_start(&mut trainer, |_| ());
    for _ in 0..50 {
        trainer.step().unwrap();
    }
    let grown = trainer.params.len();
    assert_ne!(trainer.params.to_data(), kept, "the model moved on");
    let decided = trainer.iteration;
    decide_unpaid(&mut trainer, start, decided, kept.len());
    trainer.remove_unpaid_growth().unwrap();
    let how = removal(&trainer);
    eprintln!(
        "kept at {start}: {} Gaussians, grown to {grown}: {how}",
        kept.len()
    );
    assert!(how.starts_with("rolled back"), "{how}");
    assert_eq!(
        trainer.params.to_data(),
        kept,
        "the kept model, bit for bit"
    );
    assert_eq!(trainer.stats.grad_sum.dims(), [kept.len()]);
    assert_eq!(trainer.iteration, decided, "rollback keeps the step count");
    assert!(!trainer.sizing.trim_pending);
    // The same request under `trim`: the excess goes, the rest stays as trained.
    trainer.config.sizing.unpaid_growth = UnpaidGrowth::Trim;
    let keep = kept.len() - 10;
    trainer.sizing.budget = Some(keep);
    trainer.sizing.trim_pending = true;
    trainer.remove_unpaid_growth().unwrap();
    let how = removal(&trainer);
    assert!(how.starts_with("trimmed 10 of"), "{how}");
    assert_eq!(trainer.params.len(), keep);
}

#[test]
fn unpaid_growth_is_rewound_with_the_step_count_and_the_steps_are_spent_again() {
    // Under `rewind` the decision that growth did not pay takes the trainer back to the
    // measurement that started the window: the same model, the same iteration, the sizing's
    // later measurements undone (kept in the growth stop); the steps since run again, on the
    // same views, at the frozen budget.
    // Density control every 11 steps: none at the measurements before 550 (multiples of 50),
    // so the kept model is also the model after the kept step's density control.
    let mut trainer = windowed_trainer(UnpaidGrowth::Rewind, 11);
    let mut views_trained = std::collections::BTreeMap::new();
    let (start, kept) = step_to_a_grow_window_start(&mut trainer, |step| {
        views_trained.insert(step.iteration, step.view);
    });
    let kept_measurements = trainer.sizing.measurements.clone();
    for _ in 0..49 {
        let step = trainer.step().unwrap();
        views_trained.insert(step.iteration, step.view);
    }
    // The decision, as the next measurement would take it: the window did not pay.
    let decided = start + 50;
    decide_unpaid(&mut trainer, start, decided, kept.len());
    let step = trainer.step().unwrap();
    assert_eq!(step.iteration, decided);
    assert_eq!(
        step.rewound_to,
        Some(start),
        "the step that decided rewinds"
    );
    assert_eq!(trainer.iteration, start);
    assert_eq!(
        trainer.params.to_data(),
        kept,
        "the kept model, bit for bit"
    );
    assert_eq!(trainer.stats.grad_sum.dims(), [kept.len()]);
    let how = removal(&trainer);
    eprintln!("rewound: {how}");
    assert!(how.starts_with("rewound to iteration"), "{how}");
    let stop = trainer.sizing.growth_stop.clone().unwrap();
    assert_eq!(stop.rewound_steps, 50);
    assert_eq!(
        stop.undone_measurements
            .iter()
            .map(|m| m.iteration)
            .collect::<Vec<_>>(),
        vec![decided]
    );
    assert_eq!(trainer.sizing.measurements, kept_measurements);
    assert!(!trainer.sizing.trim_pending);
    // The steps since run again on the views they ran on, and the budget stays frozen.
    for _ in 0..60 {
        let step = trainer.step().unwrap();
        assert_eq!(step.rewound_to, None);
        if let Some(&v) = views_trained.get(&step.iteration) {
            assert_eq!(step.view, v, "iteration {}", step.iteration);
        }
        assert!(trainer.params.len() <= kept.len());
    }
    assert_eq!(trainer.iteration, start + 60);
    assert_eq!(trainer.sizing.rewound_steps(), 50);
    let iterations = measured_iterations(&trainer);
    assert!(
        iterations.windows(2).all(|w| w[0] < w[1]) && iterations.contains(&decided),
        "measured again, once per iteration: {iterations:?}"
    );
}

/// `truth` at SH degree 2 with rest coefficient `j` (1..9, per channel) set to `value(j)`.
pub(super) fn degree2_with_rest(
    truth: &GaussianData,
    value: impl Fn(usize) -> f32,
) -> GaussianData {
    let mut data = prisplat::train::trainer::with_sh_degree(truth, 2);
    let k = 9;
    for i in 0..data.len() {
        for c in 3..k * 3 {
            data.sh_coeffs[i * k * 3 + c] = value(c / 3);
        }
    }
    data
}

/// Training views `v0…` of `data` rendered from `cameras`.
pub(super) fn views_of(
    data: &GaussianData,
    cameras: &[prisplat::camera::Camera],
) -> Vec<prisplat::train::TrainView> {
    let device = device();
    let g = prisplat::gaussians::Gaussians::from_data(data, &device);
    cameras
        .iter()
        .enumerate()
        .map(|(i, c)| {
            let rgb = host(prisplat::render::render(&g, c, &Default::default()).rgb);
            prisplat::train::TrainView::new(&format!("v{i}"), c.clone(), &rgb, &device)
        })
        .collect()
}

/// The built-in scene at SH degree 2 with its rest bands set to `rest` (0: view-independent).
fn scene_with_rest(rest: f32) -> (GaussianData, Vec<prisplat::train::TrainView>) {
    let (truth, _) = small_builtin_views(&device());
    let data = degree2_with_rest(&truth, |j| if j == 1 { rest } else { 0.0 });
    let (_, cameras) = prisplat::synthetic::builtin_scene(4, 32, 24, 0);
    let views = views_of(&data, &cameras);
    (data, views)
}

pub(super) fn sh_trainer(init: &GaussianData, views: Vec<prisplat::train::TrainView>) -> Trainer {
    let mut config = tiny_config();
    config.model.sh_degree = 2;
    config.sizing.auto_sh = true;
    let mut trainer = Trainer::new(config, init, views, 1.0, &device()).unwrap();
    // Past the ramp, with every band allowed: what the fit would hold at the end.
    trainer.iteration = 300;
    trainer.sizing.sh_limit = Some(2);
    trainer
}

#[test]
fn dropping_sh_bands_of_a_view_independent_scene_loses_nothing() {
    let (truth, views) = scene_with_rest(0.0);
    let mut trainer = sh_trainer(&truth, views);
    let full = renders(&trainer);
    let checks = drop_bands(&mut trainer).unwrap();
    eprintln!("view-independent: {checks:?}");
    assert_eq!(trainer.sh_degree_at(300), 0, "{checks:?}");
    let images: Vec<_> = trainer.views.iter().map(|v| v.image()).collect();
    let dropped = renders(&trainer);
    assert!(worst(&dropped, &full) >= trainer.config.sizing.sh_drop_psnr);
    let (before, after) = (worst(&full, &images), worst(&dropped, &images));
    assert!(after >= before - 0.01, "{after} vs {before} dB");
}

#[test]
fn an_sh_band_that_carries_view_dependence_is_kept() {
    let (truth, views) = scene_with_rest(0.3);
    let mut trainer = sh_trainer(&truth, views);
    let checks = drop_bands(&mut trainer).unwrap();
    eprintln!("view-dependent: {checks:?}");
    // Band 2 is empty and goes; band 1 carries the scene's view dependence and stays.
    assert_eq!(trainer.sh_degree_at(300), 1, "{checks:?}");
    assert!(checks.iter().any(|d| d.band == 1 && !d.dropped));
}

#[test]
fn an_auto_fit_reports_its_choices_and_writes_what_it_chose() {
    let device = device();
    let out = temp_dir("auto_sizing");
    let mut config = tiny_config();
    config.model.max_gaussians = Count::Auto;
    config.schedule.iterations = Count::Auto;
    config.sizing.auto_sh = true;
    config.sizing.window = 50;
    config.sizing.iteration_cap = 300;
    config.schedule.eval_every = 0;
    let config_used = config.clone();
    let FitOutcome::Finished(metrics) = fit(&fit_options(None, &out, config), &device).unwrap()
    else {
        panic!("the fit should finish")
    };
    let sizing = metrics.sizing.clone().expect("metrics.json has `sizing`");
    eprintln!(
        "auto fit: {} steps ({}), {} Gaussians written of {} trained, SH {} → {}, {:.2} dB",
        sizing.iterations.done,
        sizing.iterations.reason,
        sizing.gaussians.written,
        sizing.gaussians.trained,
        sizing.sh.trained,
        sizing.sh.written,
        metrics.mean.psnr
    );
    assert_eq!(sizing.iterations.mode, "auto");
    assert!(sizing.iterations.done <= 300);
    assert_eq!(metrics.iterations, sizing.iterations.done);
    assert!(!sizing.measurements.is_empty());
    let ply = prisplat::ply::read_ply(&out.join("scene.ply")).unwrap();
    assert_eq!(ply.len(), sizing.gaussians.written);
    assert_eq!(metrics.num_gaussians, sizing.gaussians.written);
    assert_eq!(
        ply.sh_degree, sizing.sh.written,
        "the PLY records the degree"
    );
    // Each after-fit band check followed its rule, and the degree written is what they left.
    let cfg = &config_used.sizing;
    for d in &sizing.sh.drops {
        let rule = (d.worst_render_psnr >= cfg.sh_drop_psnr && d.loss_db <= cfg.max_loss_db)
            || d.held_out_gain_db.is_some_and(|g| g < cfg.sh_min_gain_db);
        assert_eq!(d.dropped, rule, "{d:?}");
    }
    let dropped = sizing.sh.drops.iter().filter(|d| d.dropped).count() as u32;
    assert_eq!(
        sizing.sh.written,
        sizing.sh.trained - dropped,
        "{:?}",
        sizing.sh
    );
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    assert!(json["sizing"]["iterations"]["reason"].is_string());
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(
        report.contains("## Sizing"),
        "report.md has a sizing section"
    );
    // The built-in scene's 21 training views leave 2 out for the SH decisions: the metrics
    // and the report count them apart from the views that trained.
    assert_eq!(sizing.sh.validation_views.len(), 2, "{:?}", sizing.sh);
    assert_eq!(metrics.validation_views, 2);
    assert_eq!(metrics.train_views, 19);
    assert_eq!(json["validation_views"], 2);
    assert!(
        report.contains("| train / validation / test views | 19 / 2 / 3"),
        "report.md counts the validation views apart"
    );
    assert!(metrics.mean.psnr > 17.0, "{} dB", metrics.mean.psnr);
    // The test-view audit covers every degree from the trained one down, and its entry at the
    // written degree is the final model's (unquantised renders: within 0.1 dB of the metrics).
    let audit = sizing.test_audit.as_ref().expect("the run has test views");
    let degrees: Vec<u32> = audit.by_degree.iter().map(|(d, _)| *d).collect();
    assert_eq!(degrees, (0..=sizing.sh.trained).rev().collect::<Vec<_>>());
    assert_eq!(audit.pruned_psnr, audit.by_degree[0].1);
    let (_, at_written) = audit.by_degree[(sizing.sh.trained - sizing.sh.written) as usize];
    assert!(
        (at_written - metrics.mean.psnr).abs() < 0.1,
        "audit {at_written} dB vs metrics {} dB",
        metrics.mean.psnr
    );
    assert!(
        report.contains("to the test views"),
        "report.md shows the audit"
    );
    std::fs::remove_dir_all(out).ok();
}

/// The built-in scene, view-independent (SH degree 2, rest bands zero), seen by 16 cameras whose
/// images each carry their own brightness offset (±0.06, random signs): a per-view residual the
/// rest bands can fit on the views they train on, with nothing to carry over to other views.
pub(super) fn scene_with_per_view_offsets() -> (GaussianData, Vec<prisplat::train::TrainView>) {
    use rand::{Rng, SeedableRng};
    let device = device();
    let (truth, cameras) = prisplat::synthetic::builtin_scene(16, 32, 24, 0);
    let data = prisplat::train::trainer::with_sh_degree(&truth, 2);
    let g = prisplat::gaussians::Gaussians::from_data(&data, &device);
    let mut rng = rand::rngs::StdRng::seed_from_u64(5);
    let views = cameras
        .iter()
        .enumerate()
        .map(|(i, c)| {
            let offset = if rng.random_bool(0.5) { 0.06 } else { -0.06 };
            let rgb: Vec<f32> = host(prisplat::render::render(&g, c, &Default::default()).rgb)
                .into_iter()
                .map(|x| (x + offset).clamp(0.0, 1.0))
                .collect();
            prisplat::train::TrainView::new(&format!("v{i}"), c.clone(), &rgb, &device)
        })
        .collect();
    (data, views)
}

/// Mean PSNR of `trainer`'s renders at SH degree `band` and `band − 1` against the
/// offset-free truth of [`scene_with_per_view_offsets`], on the 16 cameras halfway between its
/// training cameras (views no reading of the fit saw), dB.
fn novel_view_psnr(trainer: &Trainer, band: u32) -> (f64, f64) {
    let (truth, cameras) = prisplat::synthetic::builtin_scene(32, 32, 24, 0);
    let data = prisplat::train::trainer::with_sh_degree(&truth, 2);
    let g = prisplat::gaussians::Gaussians::from_data(&data, &device());
    let novel: Vec<_> = cameras.iter().skip(1).step_by(2).collect();
    let (mut with_band, mut without) = (0.0, 0.0);
    for c in &novel {
        let target = prisplat::render::render(&g, c, &Default::default()).rgb;
        with_band += psnr(trainer.render_at(c, band), target.clone());
        without += psnr(trainer.render_at(c, band - 1), target);
    }
    let n = novel.len() as f64;
    (with_band / n, without / n)
}

/// A trainer with automatic SH up to degree 2 (`holdout`: `sizing.sh_holdout`; `validation`:
/// `sizing.validation_views`, applied from 16 views), no densification, and the rest bands at
/// the DC rate so 100 steps can fit them. (With the check at step 99 instead of 199, band 1
/// still "paid" +0.48 dB on the held-out views: an unconverged model has errors a low band
/// corrects on nearby views too.)
pub(super) fn auto_sh_trainer(
    init: &GaussianData,
    views: Vec<prisplat::train::TrainView>,
    holdout: bool,
    validation: usize,
) -> Trainer {
    let mut config = tiny_config();
    config.model.sh_degree = 2;
    config.sizing.auto_sh = true;
    config.sizing.sh_holdout = holdout;
    config.sizing.validation_views = validation;
    config.sizing.validation_min_views = 16;
    config.densify.stop = 0;
    config.lr.sh_rest = config.lr.sh_dc;
    Trainer::new(config, init, views, 1.0, &device()).unwrap()
}

/// Trains `init` on `views` with automatic SH (`holdout`: `sizing.sh_holdout`; `validation`:
/// `sizing.validation_views`, applied from 16 views) until the first band check, and returns
/// it with the trainer.
pub(super) fn first_band_check(
    init: &GaussianData,
    views: Vec<prisplat::train::TrainView>,
    holdout: bool,
    validation: usize,
) -> (prisplat::train::sizing::BandCheck, Trainer) {
    let mut trainer = auto_sh_trainer(init, views, holdout, validation);
    loop {
        if let Some(check) = trainer.step().unwrap().band_check {
            return (check, trainer);
        }
        assert!(trainer.iteration < 300, "no band check");
    }
}

#[test]
fn an_sh_band_that_fits_per_view_residuals_does_not_pay_on_views_it_did_not_train_on() {
    let (init, views) = scene_with_per_view_offsets();
    let (seen, _) = first_band_check(&init, views.clone(), false, 0);
    let (held, trainer) = first_band_check(&init, views, true, 0);
    eprintln!(
        "band 1 on training check views: {:+.3} dB; on held-out views: {:+.3} dB",
        seen.gain_db, held.gain_db
    );
    // The band "pays" on views it fitted, and not on the others.
    assert!(seen.raised && seen.gain_db > 0.1, "{seen:?}");
    assert!(!held.raised, "{held:?}");
    // Which views were held out: a quarter, spread evenly; the others train the bands.
    let held_views = trainer.sh_check_views();
    assert_eq!(held_views, vec![0, 4, 8, 12]);
    assert!((0..16).all(|v| trainer.sh_held_out(v) == held_views.contains(&v)));
    // Band 1 did not pay, so the held-out views train without it (nothing else fits them
    // around it) while the others train at the ramp's degree.
    let it = trainer.iteration + 1;
    assert_eq!(trainer.sizing.confirmed_sh_degree(), 0);
    assert!(trainer.sh_degree_at(it) >= 1);
    assert!((0..16).all(|v| trainer.training_sh_degree(v, it)
        == if held_views.contains(&v) {
            0
        } else {
            trainer.sh_degree_at(it)
        }));
    // Novel views (the 16 cameras halfway between the training ones, offset-free truth) agree
    // with the held-out views: the band costs them too. (The mean of the held-out and training
    // readings, proposed as a novel-view estimate, read +0.48 dB here and would have kept a
    // band that costs novel views 1.7 dB: docs/sizing.md.)
    let (with_band, without) = novel_view_psnr(&trainer, 1);
    eprintln!("novel views: {with_band:.3} dB with band 1, {without:.3} dB without");
    assert!(without > with_band + 0.5, "{with_band} vs {without}");
    // After the fit the band goes, although the renders with and without it differ (it fitted
    // the other views' offsets): it does not lift the views it did not train on.
    let mut trainer = trainer;
    let drops = drop_bands(&mut trainer).unwrap();
    eprintln!("after-fit checks: {drops:?}");
    let band1 = drops.iter().find(|d| d.band == 1).expect("band 1 checked");
    assert!(band1.dropped && band1.worst_render_psnr < trainer.config.sizing.sh_drop_psnr);
    assert!(band1.held_out_gain_db.unwrap() < trainer.config.sizing.sh_min_gain_db);
    assert_eq!(trainer.sh_degree_at(trainer.iteration), 0);
}

#[test]
fn a_sparse_capture_ramps_its_bands_unchecked_and_drops_only_what_carries_nothing() {
    // 8 views of the view-dependent scene (band 1 carries 0.3): too few for validation views.
    let (truth, _) = small_builtin_views(&device());
    let data = degree2_with_rest(&truth, |j| if j == 1 { 0.3 } else { 0.0 });
    let (_, cameras) = prisplat::synthetic::builtin_scene(8, 32, 24, 0);
    let views = views_of(&data, &cameras);
    let mut trainer = auto_sh_trainer(&truth, views.clone(), true, 2);
    assert_eq!(trainer.sparse_sh_ceiling(), Some(1));
    assert!(trainer.validation_views().is_empty());
    assert!(
        (0..8).all(|v| !trainer.sh_held_out(v)),
        "no view is held out"
    );
    while trainer.iteration < 250 {
        assert!(
            trainer.step().unwrap().band_check.is_none(),
            "no band is checked"
        );
    }
    // The ramp reached the sparse degree (1) at step 100 and stopped there, below the model's 2.
    assert_eq!(trainer.sh_degree_at(99), 0);
    assert_eq!(trainer.sh_degree_at(250), 1);
    assert!(trainer.sizing.band_checks.is_empty());
    // After the fit the band is read on the training renders only, and kept: it carries the
    // scene's view dependence.
    let drops = drop_bands(&mut trainer).unwrap();
    eprintln!("sparse after-fit checks: {drops:?}");
    assert!(
        drops.iter().all(|d| d.held_out_gain_db.is_none()),
        "{drops:?}"
    );
    assert_eq!(trainer.sh_degree_at(250), 1, "{drops:?}");
    // `sparse_sh = "check"` keeps the held-out check on the same capture.
    let mut config = trainer.config.clone();
    config.sizing.sparse_sh = prisplat::train::sizing::SparseSh::Check;
    let checked = Trainer::new(config, &truth, views, 1.0, &device()).unwrap();
    assert_eq!(checked.sparse_sh_ceiling(), None);
    assert_eq!(checked.sh_check_views(), vec![0, 4]);
    assert!(checked.sh_held_out(0) && !checked.sh_held_out(1));
}

#[test]
fn validation_views_train_with_nothing_and_decide_the_bands() {
    // The per-view-offset scene with 2 of its 16 views left out of all training: no step
    // picks them, no view is held out of the bands, and the band checks read them.
    let (init, views) = scene_with_per_view_offsets();
    let (check, trainer) = first_band_check(&init, views, true, 2);
    assert_eq!(trainer.validation_views(), &[4, 12]);
    assert_eq!(trainer.sh_check_views(), vec![4, 12]);
    assert_eq!(trainer.training_views().len(), 14);
    assert!((0..16).all(|v| !trainer.sh_held_out(v)));
    eprintln!("band 1 on the validation views: {:+.3} dB", check.gain_db);
    // Band 1 fitted the training views' offsets; views that trained with nothing do not gain
    // from it (the novel views lose 1.7 dB: the held-out test above).
    assert!(!check.raised, "{check:?}");
    let mut trainer = trainer;
    let mut picked = std::collections::BTreeSet::new();
    for _ in 0..50 {
        picked.insert(trainer.step().unwrap().view);
    }
    assert!(!picked.contains(&4) && !picked.contains(&12), "{picked:?}");
    let drops = drop_bands(&mut trainer).unwrap();
    eprintln!("after-fit checks: {drops:?}");
    let band1 = drops.iter().find(|d| d.band == 1).expect("band 1 checked");
    assert!(band1.dropped, "{band1:?}");
    assert!(band1.held_out_gain_db.unwrap() < trainer.config.sizing.sh_min_gain_db);
    assert_eq!(trainer.sh_degree_at(trainer.iteration), 0);
}

/// The built-in scene seen by 16 cameras with real view dependence in bands 1 and 2 (their
/// first coefficients 0.3): a top band that carries signal every view shares.
fn scene_with_two_bands() -> (GaussianData, Vec<prisplat::train::TrainView>) {
    let (truth, cameras) = prisplat::synthetic::builtin_scene(16, 32, 24, 0);
    let data = degree2_with_rest(&truth, |j| if j == 1 || j == 4 { 0.3 } else { 0.0 });
    (
        prisplat::train::trainer::with_sh_degree(&truth, 2),
        views_of(&data, &cameras),
    )
}

/// Trains `views` from `init` with automatic SH (held-out SH check views; `validation`:
/// `sizing.validation_views`) to step 400 and runs the after-fit drop.
fn fit_and_drop(
    init: &GaussianData,
    views: Vec<prisplat::train::TrainView>,
    validation: usize,
) -> (Vec<prisplat::train::sizing_final::BandDrop>, Trainer) {
    let mut trainer = auto_sh_trainer(init, views, true, validation);
    while trainer.iteration < 400 {
        trainer.step().unwrap();
    }
    let drops = drop_bands(&mut trainer).unwrap();
    (drops, trainer)
}

#[test]
fn validation_views_rate_a_shared_top_band_above_the_held_out_views() {
    let (init, views) = scene_with_two_bands();
    let (held, held_trainer) = fit_and_drop(&init, views.clone(), 0);
    let (valid, valid_trainer) = fit_and_drop(&init, views, 2);
    eprintln!("held-out: {:?} {held:?}", held_trainer.sizing.band_checks);
    eprintln!(
        "validation: {:?} {valid:?}",
        valid_trainer.sizing.band_checks
    );
    let top = |drops: &[prisplat::train::sizing_final::BandDrop]| {
        drops
            .iter()
            .find(|d| d.band == 2)
            .cloned()
            .expect("band 2 checked")
    };
    let (held, valid) = (top(&held), top(&valid));
    // The band carries what every view shares: both readings keep it …
    assert!(!held.dropped && !valid.dropped, "{held:?} {valid:?}");
    // … but the held-out views, which trained their colours and geometry at the confirmed
    // degree 1 around it, under-rate it against views that trained with nothing (measured
    // +1.95 against +2.48 dB; on the procedural scene the held-out reading fell below zero and
    // the band was dropped at a cost of 0.86 dB of test PSNR: docs/sizing.md).
    let (h, v) = (
        held.held_out_gain_db.unwrap(),
        valid.held_out_gain_db.unwrap(),
    );
    assert!(v > h + 0.2, "validation {v:+.3} dB vs held-out {h:+.3} dB");
    assert_eq!(valid_trainer.sh_degree_at(400), 2);
}

/// A trainer for shrink trials on the small built-in views from `init`: an automatic budget,
/// no densification (every measurement is past it), 50-step windows and trial branches,
/// growth step 1 (a trial halves the model), `threshold` dB per 1 000 deciding, and a paid
/// growth score on record (the first trial's condition).
fn shrink_trainer(init: &GaussianData, threshold: f64) -> Trainer {
    let (_, views) = small_builtin_views(&device());
    let mut config = auto_tiny_config();
    config.densify.stop = 0;
    config.sizing.growth_step = 1.0;
    config.sizing.shrink_trials = 2;
    config.sizing.shrink_steps = 50;
    config.sizing.min_gain_db_per_1k = threshold;
    let mut trainer = Trainer::new(config, init, views, 1.0, &device()).unwrap();
    trainer.sizing.growth_gains.push((0, threshold + 1.0));
    trainer.sizing.growth_from_iteration.push(0);
    trainer
}

/// Iterations of the sizing's measurements, in order.
fn measured_iterations(trainer: &Trainer) -> Vec<usize> {
    trainer
        .sizing
        .measurements
        .iter()
        .map(|m| m.iteration)
        .collect()
}

/// Iterations of the losing branch's measurements a shrink trial kept.
fn undone(trial: &prisplat::train::sizing::ShrinkTrial) -> Vec<usize> {
    trial
        .undone_measurements
        .iter()
        .map(|m| m.iteration)
        .collect()
}

/// Steps `trainer` to iteration `to` (it must be behind), recording each step's view.
fn step_to(
    trainer: &mut Trainer,
    to: usize,
    views: &mut std::collections::BTreeMap<usize, usize>,
) -> StepResult {
    loop {
        let step = trainer.step().unwrap();
        views.insert(step.iteration, step.view);
        if step.iteration == to {
            return step;
        }
        assert!(step.iteration < to, "passed {to}");
    }
}

#[test]
fn a_shrink_trial_trains_both_branches_on_the_same_views_and_goes_on_with_the_winner() {
    // 1. Growth that paid nothing (faint extras as many as the scene's Gaussians) and a
    //    threshold no removal can reach: the trial at the first measurement halves the model,
    //    trains it 50 steps, goes back to the whole model at the trial's start and trains the
    //    same 50 steps on the same views, then puts the shrunk branch back; the next trial
    //    starts from it.
    let (truth, _) = small_builtin_views(&device());
    let init = with_faint_extras(&truth, truth.len());
    let n = init.len();
    let mut trainer = shrink_trainer(&init, 1000.0);
    let mut first = std::collections::BTreeMap::new();
    step_to(&mut trainer, 50, &mut first);
    let trial = trainer.sizing.shrink_trials[0].clone();
    assert_eq!(trial.outcome, TrialOutcome::Running);
    assert_eq!(
        (trial.iteration, trial.gaussians, trial.shrunk_to),
        (50, n, n / 2)
    );
    assert_eq!(
        trainer.params.len(),
        n / 2,
        "the shrunk branch trains first"
    );
    let measured_at_start = trainer.sizing.measurements.clone();
    let end_of_shrunk = step_to(&mut trainer, 100, &mut first);
    assert_eq!(
        end_of_shrunk.rewound_to,
        Some(50),
        "back to the trial's start"
    );
    assert_eq!(trainer.iteration, 50);
    assert_eq!(trainer.params.len(), n, "the whole model trains second");
    assert_eq!(trainer.sizing.measurements, measured_at_start);
    for _ in 0..50 {
        let step = trainer.step().unwrap();
        assert_eq!(
            step.view, first[&step.iteration],
            "iteration {}",
            step.iteration
        );
        if step.iteration < 100 {
            assert_eq!(step.restored_branch, None);
        } else {
            assert_eq!(
                step.restored_branch,
                Some(50),
                "the shrunk branch comes back"
            );
        }
    }
    let trial = trainer.sizing.shrink_trials[0].clone();
    eprintln!("trial 1: {trial:?}");
    assert_eq!(trial.outcome, TrialOutcome::Shrunk);
    // The gain is what the removed Gaussians bought on the scored views, per 1 000.
    let (full, shrunk) = (trial.full_psnr.unwrap(), trial.shrunk_psnr.unwrap());
    assert!(full.is_finite() && shrunk.is_finite(), "{trial:?}");
    let removed = (trial.gaussians - trial.shrunk_to) as f64;
    let gain = trial.gain_db_per_1k.unwrap();
    assert!(
        (gain - (full - shrunk) / (removed / 1000.0)).abs() < 1e-9,
        "{trial:?}"
    );
    assert!(
        gain < 1000.0,
        "a shrunk branch paid less than the threshold"
    );
    assert_eq!(trainer.iteration, 100);
    assert_eq!(
        trainer.sizing.rewound_steps(),
        50,
        "the losing branch's steps"
    );
    assert_eq!(undone(&trial), vec![100], "the whole branch's measurement");
    let iterations = measured_iterations(&trainer);
    assert_eq!(
        iterations,
        vec![50, 100],
        "one measurement per iteration: {iterations:?}"
    );
    // The next trial started at the same measurement, from the shrunk model.
    let next = trainer.sizing.shrink_trials[1].clone();
    assert_eq!(
        (next.iteration, next.gaussians, next.shrunk_to),
        (100, n / 2, n / 4)
    );
    assert_eq!(next.outcome, TrialOutcome::Running);
    assert_eq!(trainer.params.len(), n / 4);

    // 2. A run resumed during a trial has no other branch: it goes on with the checkpoint's
    //    model and records the trial as abandoned.
    let file = temp_dir("shrink-resume").join("c.safetensors");
    checkpoint::save(&file, &trainer, &Default::default()).unwrap();
    let mut resumed = shrink_trainer(&init, 1000.0);
    checkpoint::load(&file, &mut resumed).unwrap();
    let shrunk = resumed.params.len();
    step_to(&mut resumed, 150, &mut std::collections::BTreeMap::new());
    assert_eq!(resumed.iteration, 150, "no rewind without the other branch");
    assert_eq!(resumed.params.len(), shrunk);
    assert_eq!(
        resumed.sizing.shrink_trials[1].outcome,
        TrialOutcome::Abandoned
    );
    assert_eq!(
        resumed.sizing.shrink_trials[1].abandoned_at,
        Some(150),
        "marked at the first measurement after the resume (the log's one line)"
    );
    assert_eq!(resumed.sizing.shrink_trials.len(), 2, "no trial after it");

    // 3. The scene's own Gaussians and a threshold of 0: the removed half paid, the whole model
    //    goes on, and no trial follows.
    let mut trainer = shrink_trainer(&truth, 0.0);
    let mut views = std::collections::BTreeMap::new();
    step_to(&mut trainer, 100, &mut views);
    assert_eq!(trainer.iteration, 50);
    let decided = step_to(&mut trainer, 100, &mut views);
    assert_eq!(decided.restored_branch, None);
    let trial = trainer.sizing.shrink_trials[0].clone();
    eprintln!("trial with the scene's Gaussians: {trial:?}");
    assert_eq!(trial.outcome, TrialOutcome::Kept);
    assert!(trial.full_psnr.unwrap() > trial.shrunk_psnr.unwrap());
    assert_eq!(trainer.params.len(), truth.len());
    assert_eq!(undone(&trial), vec![100], "the shrunk branch's measurement");
    step_to(&mut trainer, 200, &mut views);
    assert_eq!(
        trainer.sizing.shrink_trials.len(),
        1,
        "no trial after a kept one"
    );
}
