//! Stand-in SfM points for masked fits of data without points: a short vanilla fit from the
//! random cloud, whose opaque Gaussians become the initial points of the real fit.
//!
//! Why: the mask MLP's feature target τ_f = clip(2·cos(F_gt, F_render) − 1) (docs/method.md §3) is
//! only meaningful once renders resemble the images. COLMAP points give that from the first
//! iteration; a random cloud does not (measured on the fox benchmark: τ_f ≈ 0.00–0.04 in every
//! cell), and the mask then collapses to "everything is a distractor". Distractors differ in
//! every view, so a short vanilla fit reconstructs mostly the static scene — like SfM, which only
//! triangulates what several views agree on.

use super::data::PreparedData;
use crate::gaussians::GaussianData;
use crate::init::gaussians_from_points;
use crate::render::sh::SH_C0;
use crate::train::sizing::Count;
use crate::train::stages::Method;
use crate::train::{TrainConfig, Trainer};
use anyhow::Result;

/// Opacity a bootstrap Gaussian needs to become a point (Inria prunes below 0.005; 0.1 is the
/// opacity new point Gaussians start at, so a kept Gaussian became at least as opaque as that).
const MIN_POINT_OPACITY: f32 = 0.1;
/// Fewer kept Gaussians than this and the bootstrap is judged failed (keep the random cloud).
const MIN_POINTS: usize = 100;

/// The bootstrap's outcome.
pub struct Bootstrap {
    /// Initial Gaussians of the real fit (from the kept points).
    pub init: GaussianData,
    /// For the report, e.g. "4 212 points from a 300-iteration vanilla bootstrap".
    pub description: String,
}

/// The vanilla configuration of a bootstrap of `iterations` steps: `config` with the method
/// set to vanilla, the schedule shortened and no opacity reset inside it (a reset right before
/// the points are read would leave every Gaussian transparent).
pub fn bootstrap_config(config: &TrainConfig, iterations: usize) -> TrainConfig {
    let mut c = config.clone();
    c.stages.method = Method::Vanilla;
    c.schedule.iterations = iterations.into();
    c.densify.opacity_reset_interval = iterations + 1;
    let budget = config.model.point_bootstrap_max_gaussians;
    if budget > 0 && budget < config.gaussian_cap() {
        c.model.max_gaussians = Count::Fixed(budget);
    }
    c
}

/// Whether a fit of `config` on data with (`random_init = false`) or without SfM points runs
/// the point bootstrap first: a masked method, no points, `model.point_bootstrap_iterations > 0`.
pub fn runs_first(config: &TrainConfig, random_init: bool) -> bool {
    config.stages.uses_mask() && random_init && config.model.point_bootstrap_iterations > 0
}

/// The masked fit's configuration after a bootstrap: the bootstrap's steps count inside the
/// run, so a fixed `schedule.iterations = N` leaves `N − point_bootstrap_iterations` steps to the
/// masked fit, every stage boundary moved with it (`run_length`), and the whole fit costs about
/// what a vanilla fit of `N` steps does (issue 41: the robust default may cost at most 1.2× the
/// vanilla time on clean captures; a bootstrap before a full-length fit cost 1.38× on fox). An
/// automatic run length (`"auto"`) decides its own end, and `model.point_bootstrap_in_run =
/// false` asks for a full-length masked fit after the bootstrap: both are returned unchanged.
pub fn masked_fit_config(config: &TrainConfig) -> TrainConfig {
    match config.schedule.iterations {
        Count::Fixed(_) if !config.model.point_bootstrap_in_run => config.clone(),
        Count::Fixed(n) => {
            let rest = n
                .saturating_sub(config.model.point_bootstrap_iterations)
                .max(1);
            config.with_iterations(Count::Fixed(rest))
        }
        Count::Auto => config.clone(),
    }
}

/// Points (positions `[N][3]`, colours `[N][3]` in [0,1]) of the Gaussians of `data` with
/// opacity ≥ [`MIN_POINT_OPACITY`]; the colour is the view-independent SH DC term.
pub fn opaque_points(data: &GaussianData) -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
    let per = data.sh_coeffs.len() / data.len().max(1);
    let mut positions = Vec::new();
    let mut colors = Vec::new();
    for i in 0..data.len() {
        let opacity = 1.0 / (1.0 + (-data.opacity_logits[i]).exp());
        if opacity < MIN_POINT_OPACITY {
            continue;
        }
        let m = &data.means[i * 3..i * 3 + 3];
        let dc = &data.sh_coeffs[i * per..i * per + 3];
        positions.push([m[0], m[1], m[2]]);
        colors.push([0, 1, 2].map(|c| (0.5 + SH_C0 as f32 * dc[c]).clamp(0.0, 1.0)));
    }
    (positions, colors)
}

/// Runs the bootstrap of `iterations` vanilla steps on `prepared`'s training views and returns
/// the new initial Gaussians, or `None` (with a warning) when too few Gaussians became opaque.
pub fn bootstrap_points(
    config: &TrainConfig,
    prepared: &PreparedData,
    iterations: usize,
    progress: bool,
    device: &burn::tensor::Device,
) -> Result<Option<Bootstrap>> {
    let bootstrap = bootstrap_config(config, iterations);
    let mut trainer = Trainer::new(
        bootstrap,
        &prepared.init,
        prepared.train.clone(),
        prepared.extent,
        device,
    )?;
    let bar = super::progress_bar(iterations as u64, progress, "bootstrap points (vanilla) ");
    if progress {
        eprintln!(
            "the data has no SfM points: the run's first {iterations} iterations are a vanilla fit that makes stand-in points; the masked fit takes the rest"
        );
    }
    let log_is_terminal = std::io::IsTerminal::is_terminal(&std::io::stderr());
    while trainer.iteration < iterations {
        let step = trainer
            .step()
            .map_err(|e| anyhow::anyhow!("the point bootstrap: {e}"))?;
        anyhow::ensure!(
            step.loss.is_finite(),
            "the point bootstrap's loss became {} at iteration {}",
            step.loss,
            step.iteration
        );
        let message = format!(
            "psnr {:.2} dB | {} Gaussians",
            step.psnr, step.num_gaussians
        );
        // Without a terminal (logs, CI) the bar is hidden: print a line now and then instead.
        if progress
            && !log_is_terminal
            && step.iteration.is_multiple_of(super::train_loop::LOG_EVERY)
        {
            eprintln!("[bootstrap {}/{iterations}] {message}", step.iteration);
        }
        bar.set_message(message);
        bar.set_position(step.iteration as u64);
    }
    bar.finish_and_clear();
    let (positions, colors) = opaque_points(&trainer.params.to_data());
    if positions.len() < MIN_POINTS {
        eprintln!(
            "warning: the point bootstrap left only {} Gaussians with opacity ≥ {MIN_POINT_OPACITY}; the masked fit starts from the random cloud",
            positions.len()
        );
        return Ok(None);
    }
    Ok(Some(Bootstrap {
        init: gaussians_from_points(&positions, &colors, config.model.sh_degree),
        description: format!(
            "{} points from a {iterations}-iteration vanilla bootstrap, the first steps of the run (the scene has no SfM points; {})",
            positions.len(),
            prepared.init_kind
        ),
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn opaque_points_keep_only_opaque_gaussians_with_their_dc_colour() {
        let logit = |o: f32| (o / (1.0 - o)).ln();
        let data = GaussianData {
            means: vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0],
            log_scales: vec![0.0; 6],
            quats: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0],
            sh_coeffs: vec![0.0, 0.0, 0.0, 1.0, 1.0, 1.0],
            opacity_logits: vec![logit(0.5), logit(0.01)],
            sh_degree: 0,
        };
        let (positions, colors) = opaque_points(&data);
        assert_eq!(positions, vec![[0.0, 1.0, 2.0]]);
        assert_eq!(colors, vec![[0.5, 0.5, 0.5]]);
    }

    #[test]
    fn the_masked_fit_takes_the_steps_the_bootstrap_left() {
        let mut config = TrainConfig::default();
        config.stages.method = Method::Prisplat;
        config.model.point_bootstrap_iterations = 900;
        assert!(runs_first(&config, true));
        assert!(!runs_first(&config, false), "SfM points: no bootstrap");
        let rest = masked_fit_config(&config);
        assert_eq!(rest.schedule.iterations, 2100.into());
        // Every boundary moves with the run: 2 100 / 3 000 = 0.7 of the defaults.
        assert_eq!(rest.stages.harmonize_at, 700);
        assert_eq!(rest.robust_densify.start, 700);
        assert_eq!(rest.stages.mask_start, 35);
        let mut before = config.clone();
        before.model.point_bootstrap_in_run = false;
        assert_eq!(
            masked_fit_config(&before),
            before,
            "a full-length fit after it"
        );
        config.stages.method = Method::Vanilla;
        assert!(
            !runs_first(&config, true),
            "vanilla needs no stand-in points"
        );
        config.stages.method = Method::Mask;
        config.schedule.iterations = Count::Auto;
        assert_eq!(
            masked_fit_config(&config),
            config,
            "an automatic length decides its end"
        );
    }

    #[test]
    fn bootstrap_config_is_vanilla_without_resets() {
        let mut config = TrainConfig::default();
        config.stages.method = Method::Mask;
        let c = bootstrap_config(&config, 300);
        assert_eq!(c.stages.method, Method::Vanilla);
        assert_eq!(c.schedule.iterations, 300.into());
        assert!(c.densify.opacity_reset_interval > 300);
        assert_eq!(
            c.model.max_gaussians, config.model.max_gaussians,
            "0: the fit's budget"
        );
        config.model.point_bootstrap_max_gaussians = 30_000;
        let small = bootstrap_config(&config, 300);
        assert_eq!(small.model.max_gaussians, Count::Fixed(30_000));
        config.model.point_bootstrap_max_gaussians = 1_000_000;
        let capped = bootstrap_config(&config, 300);
        assert_eq!(
            capped.model.max_gaussians, config.model.max_gaussians,
            "never above the fit's"
        );
    }
}
