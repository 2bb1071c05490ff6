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

/// `rgb` (`[H,W,3]` row-major, `width` columns) with opaque magenta 4×4-pixel blocks on every
/// third cell of a 4-pixel grid (diagonal stripes): distractors over a third of the view,
/// spread over all of it so that the pixels left sample the whole view.
fn with_distractor(rgb: &[f32], width: usize) -> Vec<f32> {
    let height = rgb.len() / (3 * width);
    let mut out = rgb.to_vec();
    for y in 0..height {
        for x in 0..width {
            if (x / 4 + y / 4) % 3 == 0 {
                let i = 3 * (y * width + x);
                out[i..i + 3].copy_from_slice(&[1.0, 0.0, 1.0]);
            }
        }
    }
    out
}

/// `views` with a distractor ([`with_distractor`]) on the validation views.
fn distract_validation(views: Vec<TrainView>) -> Vec<TrainView> {
    let device = device();
    views
        .into_iter()
        .enumerate()
        .map(|(i, view)| {
            if !VALIDATION.contains(&i) {
                return view;
            }
            let rgb = with_distractor(&host(view.image()), view.camera.width as usize);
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
    let views = distract_validation(views_of(&data, &cameras));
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
            .filter(|&i| kept[i] > 0.5 && (i % w / 4 + i / w / 4) % 3 == 0)
            .count();
        assert_eq!(on_distractor, 0, "view {v}");
    }
    // On the static pixels the band is what it is, and stays; the empty band 2 goes.
    let share = band1.static_share.unwrap();
    assert!((0.3..0.67).contains(&share), "static share {share}");
    assert!(band1.held_out_gain_db.unwrap() > 1.0, "{band1:?}");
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
    let (check, mut trainer) = first_band_check(&init, distract_validation(views), true, 2);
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

/// Mean PSNR over `cameras` of `trainer`'s renders against `target`'s, dB.
fn psnr_against(
    trainer: &Trainer,
    target: &GaussianData,
    cameras: &[&prisplat::camera::Camera],
) -> f64 {
    let g = prisplat::gaussians::Gaussians::from_data(target, &device());
    cameras
        .iter()
        .map(|c| {
            psnr(
                trainer.render(c),
                prisplat::render::render(&g, c, &Default::default()).rgb,
            )
        })
        .sum::<f64>()
        / cameras.len() as f64
}

#[test]
fn the_prunes_loss_on_held_out_static_pixels_bounds_what_it_costs_novel_views() {
    // The built-in scene plus 600 faint Gaussians that are part of it (the photos show them),
    // seen by 16 cameras; the 16 halfway between them are novel views no reading saw. The
    // validation views carry a distractor.
    let (truth, cameras) = prisplat::synthetic::builtin_scene(32, 32, 24, 0);
    let mut scene = truth.clone();
    let mut faint = prisplat::synthetic::random_gaussians(600, truth.sh_degree, 9);
    faint.opacity_logits.iter_mut().for_each(|o| *o = -3.0);
    scene.means.extend(&faint.means);
    scene.log_scales.extend(&faint.log_scales);
    scene.quats.extend(&faint.quats);
    scene.sh_coeffs.extend(&faint.sh_coeffs);
    scene.opacity_logits.extend(&faint.opacity_logits);
    let seen: Vec<_> = cameras.iter().step_by(2).cloned().collect();
    let novel: Vec<_> = cameras.iter().skip(1).step_by(2).collect();
    let prune = |validation: usize| {
        let mut config = tiny_config();
        config.model.max_gaussians = Count::Auto;
        config.sizing.auto_sh = true;
        config.sizing.validation_views = validation;
        config.sizing.validation_min_views = 16;
        let views = distract_validation(views_of(&scene, &seen));
        let mut trainer = Trainer::new(config, &scene, views, 1.0, &device()).unwrap();
        let before = psnr_against(&trainer, &scene, &novel);
        let pruned = final_prune(&mut trainer).unwrap();
        let lost = before - psnr_against(&trainer, &scene, &novel);
        (pruned, lost, trainer)
    };
    let (judged, judged_lost, trainer) = prune(2);
    let (unjudged, unjudged_lost, _) = prune(0);
    eprintln!(
        "with validation views: {judged:?}, novel views lost {judged_lost:.4} dB; \
         training views only: {unjudged:?}, novel views lost {unjudged_lost:.4} dB"
    );
    let cfg = &trainer.config.sizing;
    let allowed = allowed_prune_loss(cfg, judged.count);
    assert_eq!(judged.allowed_loss_db, Some(allowed));
    let held_out = judged
        .held_out_loss_db
        .expect("read on the validation views");
    assert!(held_out <= allowed, "{held_out} > {allowed}");
    // The reading on two views' static pixels bounds the novel views' loss within the
    // spread of two views against sixteen (measured: see the log line above).
    assert!(
        judged.count > 0,
        "the faintest Gaussians cost nothing: {judged:?}"
    );
    assert!(
        judged_lost <= allowed + 0.002,
        "novel views lost {judged_lost:.4} dB, bound {allowed:.4}"
    );
    // The training views alone (their photo bound, max_loss_db) prune more, and the novel
    // views pay for it beyond the held-out bound.
    assert!(unjudged.count > judged.count, "{unjudged:?} vs {judged:?}");
    assert!(
        unjudged_lost > judged_lost,
        "{unjudged_lost} vs {judged_lost}"
    );
}
