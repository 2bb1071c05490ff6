//! The automatic sizing's removals judged on held-out static pixels (src/train/held_out.rs,
//! docs/sizing.md): distractors on the views no step trained on do not dilute what a band or
//! a prune changes, a band that fits nothing the other views share still goes, and a prune's
//! loss on those pixels bounds what it costs views the fit never saw.

use super::sizing::{
    degree2_with_rest, first_band_check, scene_with_per_view_offsets, sh_trainer, views_of,
};
use super::{device, host, tiny_config};
use prisplat::gaussians::GaussianData;
use prisplat::metrics::psnr;
use prisplat::train::sizing::Count;
use prisplat::train::sizing_final::{allowed_prune_loss, drop_bands, final_prune};
use prisplat::train::{TrainView, Trainer};

/// The validation views of 16 views (`sizing.validation_views` = 2, spread evenly).
const VALIDATION: [usize; 2] = [4, 12];

/// How much of a validation view the distractor covers.
#[derive(Clone, Copy)]
enum Cover {
    /// Every third cell of a 4-pixel grid (diagonal stripes): a third of the view, spread over
    /// all of it so that the pixels left sample the whole view.
    Third,
    /// Five cells in six: too little static left to judge on (`sizing.min_static_share`).
    MostOfIt,
}

impl Cover {
    /// Whether pixel (`x`, `y`) is under the distractor.
    fn covers(self, x: usize, y: usize) -> bool {
        let cell = x / 4 + y / 4;
        match self {
            Cover::Third => cell.is_multiple_of(3),
            Cover::MostOfIt => !cell.is_multiple_of(6),
        }
    }
}

/// `rgb` (`[H,W,3]` row-major, `width` columns) with opaque magenta over `cover`.
fn with_distractor(rgb: &[f32], width: usize, cover: Cover) -> Vec<f32> {
    let mut out = rgb.to_vec();
    for (i, px) in out.chunks_mut(3).enumerate() {
        if cover.covers(i % width, i / width) {
            px.copy_from_slice(&[1.0, 0.0, 1.0]);
        }
    }
    out
}

/// `views` with a distractor over `cover` on the validation views.
fn distract_validation(views: Vec<TrainView>, cover: Cover) -> Vec<TrainView> {
    let device = device();
    views
        .into_iter()
        .enumerate()
        .map(|(i, view)| {
            if !VALIDATION.contains(&i) {
                return view;
            }
            let rgb = with_distractor(&host(view.image()), view.camera.width as usize, cover);
            TrainView::new(&view.name, view.camera.clone(), &rgb, &device)
        })
        .collect()
}

/// `rgb` with a fixed pseudo-random noise of ±0.01 on every channel, seeded by `seed`.
fn noisy(rgb: &[f32], seed: usize) -> Vec<f32> {
    rgb.iter()
        .enumerate()
        .map(|(i, &x)| {
            let hash = (i as u64 * 2_654_435_761 + seed as u64 * 40_503) % 1000;
            (x + 0.01 * (hash as f32 / 500.0 - 1.0)).clamp(0.0, 1.0)
        })
        .collect()
}

/// `views` with [`noisy`] photos: no model renders them exactly, so every PSNR of the
/// readings is finite (about 45 dB for a perfect model).
fn with_noise(views: Vec<TrainView>) -> Vec<TrainView> {
    let device = device();
    views
        .into_iter()
        .enumerate()
        .map(|(v, view)| {
            let rgb = noisy(&host(view.image()), v);
            TrainView::new(&view.name, view.camera.clone(), &rgb, &device)
        })
        .collect()
}

/// `truth` at SH degree 2 with its first band-1 coefficient (every channel) set to `rest`.
fn with_band1(truth: &GaussianData, rest: f32) -> GaussianData {
    degree2_with_rest(truth, |j| if j == 1 { rest } else { 0.0 })
}

#[test]
fn a_band_read_on_validation_views_with_distractors_is_kept_by_their_static_pixels() {
    // 16 views of the built-in scene with weak view dependence in band 1 (0.05): every view
    // shares it, and a novel view loses it when the band goes. The two validation views
    // carry a distractor over a third of the view.
    let (truth, cameras) = prisplat::synthetic::builtin_scene(16, 32, 24, 0);
    let data = with_band1(&truth, 0.05);
    let views = distract_validation(with_noise(views_of(&data, &cameras)), Cover::Third);
    // 16 views: the default `sizing.validation_views` (2 of ≥ 16) leaves two out.
    let mut trainer = sh_trainer(&data, views);
    assert_eq!(trainer.validation_views(), &VALIDATION);
    // What the band does on the validation views over every pixel: the distractor's error
    // swamps it, and that reading (the rule before static pixels) would drop it.
    let whole_view_gain: f64 = VALIDATION
        .iter()
        .map(|&v| {
            let view = &trainer.views[v];
            psnr(trainer.render_at(&view.camera, 1), view.image())
                - psnr(trainer.render_at(&view.camera, 0), view.image())
        })
        .sum::<f64>()
        / 2.0;
    let drops = drop_bands(&mut trainer).unwrap();
    eprintln!("whole-view gain of band 1 {whole_view_gain:+.4} dB; checks {drops:?}");
    let band1 = drops.iter().find(|d| d.band == 1).expect("band 1 checked");
    assert!(
        whole_view_gain < band1.allowed_loss_db && whole_view_gain < 0.02,
        "the test needs a reading the distractor dilutes: {whole_view_gain:+.4} dB"
    );
    // The static pixels hold no distractor pixel, and most of the others but the blocks'
    // one-pixel rims (a third of the view is distractor).
    for &v in &VALIDATION {
        let view = &trainer.views[v];
        let (h, w) = (view.camera.height as usize, view.camera.width as usize);
        let renders = [trainer.render_at(&view.camera, 1)];
        let set = trainer.held_out_static_pixels(&[v], &[&renders]).unwrap();
        let kept = host(set.pixels[0].clone());
        let on_distractor = (0..h * w)
            .filter(|&i| kept[i] > 0.5 && Cover::Third.covers(i % w, i / w))
            .count();
        assert_eq!(on_distractor, 0, "view {v}");
    }
    // On the static pixels the band is what it is, and stays; the empty band 2 goes.
    let share = band1.static_share.unwrap();
    assert!((0.3..0.67).contains(&share), "static share {share}");
    let gain = band1.held_out_gain_db.unwrap();
    assert!(gain.is_finite() && gain > 1.0, "{band1:?}");
    assert!(!band1.dropped, "{band1:?}");
    assert!(drops.iter().any(|d| d.band == 2 && d.dropped), "{drops:?}");
    assert_eq!(trainer.sh_degree_at(300), 1);
}

#[test]
fn a_band_that_fits_per_view_offsets_goes_although_the_validation_views_carry_distractors() {
    // The per-view-offset scene of sizing.rs (view-independent truth, each view ±0.06): band 1
    // fits the training views' offsets, lifts them, and costs novel views. With distractors on
    // the validation views the band is still read on their static pixels and dropped.
    let (init, views) = scene_with_per_view_offsets();
    let (check, mut trainer) =
        first_band_check(&init, distract_validation(views, Cover::Third), true, 2);
    eprintln!("band 1 at its check on the validation views' static pixels: {check:?}");
    assert!(!check.raised, "{check:?}");
    let drops = drop_bands(&mut trainer).unwrap();
    eprintln!("after-fit checks: {drops:?}");
    let band1 = drops.iter().find(|d| d.band == 1).expect("band 1 checked");
    assert!(band1.static_share.unwrap() < 0.8, "{band1:?}");
    assert!(
        band1.dropped && band1.worst_render_psnr < trainer.config.sizing.sh_drop_psnr,
        "dropped by the held-out reading, not as a band that carries nothing: {band1:?}"
    );
    assert_eq!(trainer.sh_degree_at(trainer.iteration), 0);
}

/// Mean PSNR over `cameras` of `trainer`'s renders against `target`'s with [`noisy`] added
/// (as the photos have it, so the novel views read at the training views' level), dB.
fn psnr_against(
    trainer: &Trainer,
    target: &GaussianData,
    cameras: &[&prisplat::camera::Camera],
) -> f64 {
    let device = device();
    let g = prisplat::gaussians::Gaussians::from_data(target, &device);
    cameras
        .iter()
        .enumerate()
        .map(|(i, c)| {
            let rgb = host(prisplat::render::render(&g, c, &Default::default()).rgb);
            let photo = TrainView::new("novel", (*c).clone(), &noisy(&rgb, 100 + i), &device);
            psnr(trainer.render(c), photo.image())
        })
        .sum::<f64>()
        / cameras.len() as f64
}

#[test]
fn the_prune_judged_on_held_out_static_pixels_keeps_the_clean_photos_within_the_bound() {
    // The built-in scene plus 600 faint Gaussians that are part of it (the photos show them),
    // seen by 16 cameras, with a ±0.01 noise on the photos (a perfect model reads 45 dB). The
    // validation views' photos carry a distractor; their clean photos (what a benchmark's
    // clean test views are) measure what a prune costs where the distractor hid the scene.
    let (truth, cameras) = prisplat::synthetic::builtin_scene(16, 32, 24, 0);
    let mut scene = truth.clone();
    let mut faint = prisplat::synthetic::random_gaussians(600, truth.sh_degree, 9);
    faint.opacity_logits.iter_mut().for_each(|o| *o = -5.0);
    scene.means.extend(&faint.means);
    scene.log_scales.extend(&faint.log_scales);
    scene.quats.extend(&faint.quats);
    scene.sh_coeffs.extend(&faint.sh_coeffs);
    scene.opacity_logits.extend(&faint.opacity_logits);
    let clean: Vec<_> = VALIDATION.iter().map(|&v| &cameras[v]).collect();
    // `validation`: `sizing.validation_views`; `loose`: the held-out bound at `max_loss_db`
    // for any count (the share rule off).
    let prune = |validation: usize, loose: bool| {
        let mut config = tiny_config();
        config.model.max_gaussians = Count::Auto;
        config.sizing.auto_sh = true;
        config.sizing.validation_views = validation;
        if loose {
            config.sizing.max_drop_share = 1.0;
            config.sizing.min_gain_db_per_1k = 1e3;
        }
        let views = distract_validation(with_noise(views_of(&scene, &cameras)), Cover::Third);
        let mut trainer = Trainer::new(config, &scene, views, 1.0, &device()).unwrap();
        let before = psnr_against(&trainer, &scene, &clean);
        let pruned = final_prune(&mut trainer).unwrap();
        let lost = before - psnr_against(&trainer, &scene, &clean);
        eprintln!("{pruned:?}: the clean photos lost {lost:.4} dB");
        (pruned, lost, trainer.config.sizing.clone())
    };
    let (strict, strict_lost, cfg) = prune(2, false);
    let (loose, loose_lost, _) = prune(2, true);
    let (unjudged, unjudged_lost, _) = prune(0, false);
    // Measured: 270 pruned, the static pixels lost −0.0003 dB (bound 0.0014), the clean
    // photos 0.015 dB; loose: 366, the static pixels 0.020 dB (bound 0.02), the clean photos
    // 0.060 dB; the training photos alone (every view trains, the distracted ones too): 421,
    // the clean photos 0.036 dB. Two 32×24 views' static pixels under-read the clean loss
    // about threefold here: the share of what the Gaussians bought is the margin that keeps it
    // within `max_loss_db`.
    assert_eq!(
        strict.allowed_loss_db,
        Some(allowed_prune_loss(&cfg, strict.count))
    );
    assert!(strict.held_out_loss_db.unwrap() <= strict.allowed_loss_db.unwrap());
    assert!(loose.held_out_loss_db.unwrap() <= cfg.max_loss_db);
    assert!(
        strict.count > 0,
        "the faintest Gaussians cost nothing: {strict:?}"
    );
    assert!(
        strict_lost <= cfg.max_loss_db,
        "the clean photos lost {strict_lost:.4} dB, bound {}",
        cfg.max_loss_db
    );
    assert!(loose.count > strict.count && loose_lost > strict_lost);
    assert!(unjudged.held_out_loss_db.is_none());
    assert!(
        unjudged_lost > cfg.max_loss_db,
        "the training photos' bound alone should cost the clean photos more: {unjudged_lost}"
    );
}

#[test]
fn too_few_static_held_out_pixels_keep_what_they_cannot_judge() {
    // The per-view-offset scene, whose band 1 goes on the validation views' word (above), with
    // distractors over five sixths of each validation view: too little static left
    // (`sizing.min_static_share`), so the band stays and nothing is pruned.
    let (init, views) = scene_with_per_view_offsets();
    let (_, mut trainer) =
        first_band_check(&init, distract_validation(views, Cover::MostOfIt), true, 2);
    let drops = drop_bands(&mut trainer).unwrap();
    eprintln!("after-fit checks: {drops:?}");
    let band1 = drops.iter().find(|d| d.band == 1).expect("band 1 checked");
    let min_share = trainer.config.sizing.min_static_share;
    assert!(band1.static_share.unwrap() < min_share, "{band1:?}");
    assert!(band1.worst_render_psnr < trainer.config.sizing.sh_drop_psnr);
    assert!(!band1.dropped, "{band1:?}");
    let pruned = final_prune(&mut trainer).unwrap();
    assert_eq!(pruned.count, 0, "{pruned:?}");
    assert!(pruned.static_share.unwrap() < min_share, "{pruned:?}");
}

/// Steps a trainer of 16 noisy views of the built-in scene, with a distractor over `cover` of
/// each validation view, automatic bands and an automatic budget measured every 50 steps, to
/// iteration 100; returns it.
fn measured_with_distractors(cover: Cover) -> Trainer {
    let (truth, cameras) = prisplat::synthetic::builtin_scene(16, 32, 24, 0);
    let views = distract_validation(with_noise(views_of(&truth, &cameras)), cover);
    let mut config = tiny_config();
    config.model.max_gaussians = Count::Auto;
    config.sizing.window = 50;
    // Validation views come with the automatic bands (`sizing.validation_views`).
    config.sizing.auto_sh = true;
    let mut trainer = Trainer::new(config, &truth, views, 1.0, &device()).unwrap();
    assert_eq!(trainer.validation_views(), &VALIDATION);
    while trainer.iteration < 100 {
        trainer.step().unwrap();
    }
    trainer
}

#[test]
fn the_sizing_proxy_reads_the_validation_views_static_pixels() {
    // Growth and the stop are judged on views no step trains on, over the pixels static by
    // the fit's account: the distractor (a third of each validation view) is no part of it.
    let trainer = measured_with_distractors(Cover::Third);
    let ms = &trainer.sizing.measurements;
    assert_eq!(
        ms.iter().map(|m| m.iteration).collect::<Vec<_>>(),
        [50, 100]
    );
    let whole_view: f64 = VALIDATION
        .iter()
        .map(|&v| {
            let view = &trainer.views[v];
            psnr(trainer.render(&view.camera), view.image())
        })
        .sum::<f64>()
        / 2.0;
    let last = &ms[1];
    eprintln!("measurements {ms:?}; whole validation views {whole_view:.2} dB");
    let share = last.static_share.expect("read on validation views");
    assert!((0.3..0.67).contains(&share), "static share {share}");
    assert!(last.evidence(&trainer.config.sizing));
    assert!(
        last.psnr > whole_view + 5.0,
        "the distractor's error is out of the reading: {:.2} vs {whole_view:.2} dB",
        last.psnr
    );
    assert_eq!(
        last.gain_from,
        Some(50),
        "scored against the previous renders"
    );
    assert!(last.gain_db.is_some_and(f64::is_finite));
}

#[test]
fn a_proxy_read_on_too_few_static_pixels_is_no_evidence() {
    let trainer = measured_with_distractors(Cover::MostOfIt);
    let cfg = &trainer.config.sizing;
    assert_eq!(trainer.sizing.measurements.len(), 2);
    for m in &trainer.sizing.measurements {
        assert!(m.static_share.unwrap() < cfg.min_static_share, "{m:?}");
        assert!(!m.evidence(cfg), "{m:?}");
    }
}
