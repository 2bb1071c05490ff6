//! Geometry-aware support-view selection for the harmonizer (docs/method.md §6): which training
//! views see, unoccluded, the surfaces that a target view's distractors hide.
//!
//! Per training view v and Gaussian k two Fisher densities of the SH colour (closed form of
//! docs/method.md §6, accumulated by the rasterizer's forward pass as `Σ mask·(α·T)²`):
//! clean `C[v,k]` over v's static pixels and distractor `Q[v,k]` over its masked pixels. For a
//! target t the relevant Gaussians are those with `Q[t,k] > τ_min` whose projected centre lands
//! on a masked pixel; a candidate s scores
//! `ρ = r · exp(−‖c_t − c_s‖ / (0.2·E)) · max(0, v_t·v_s)²` with r the share of relevant
//! Gaussians s observes cleanly; candidates with ρ > 0.3 and ρ ≥ 0.4·ρ_max are kept (at most 10),
//! and t is harmonised iff at least 7 remain (the top 7 are used).

use crate::camera::Camera;
use crate::gaussians::Gaussians;
use crate::render::{RenderOptions, render};
use burn::tensor::Tensor;

/// Colour channels counted per Gaussian (n_k of docs/method.md §6: channels not clamped at 0 — all
/// three for all but saturated-black colours; the constant factor does not change rankings).
const COLOUR_CHANNELS: f32 = 3.0;

/// Thresholds of the selection (docs/method.md §6 [code] values).
#[derive(Clone, Debug, PartialEq)]
pub struct SupportConfig {
    /// τ_min: distractor Fisher density above which a Gaussian is relevant (0.1). The density
    /// sums over pixels, so it scales with the image area a Gaussian covers: at 160×120 with
    /// 30 000 Gaussians the largest values were 0.004–0.01 (measured), far below 0.1.
    pub min_distractor_fisher: f32,
    /// Candidates observing fewer than this share of the relevant Gaussians are skipped (0.01).
    pub min_observed_share: f32,
    /// σ_dist as a fraction of the scene extent E (0.2).
    pub distance_scale: f32,
    /// τ: candidates need ρ above this (0.3).
    pub min_score: f32,
    /// Candidates need ρ ≥ this × the best candidate's ρ (0.4).
    pub relative_score: f32,
    /// At most this many candidates are kept (10).
    pub max_candidates: usize,
    /// Supports a target needs to be harmonised (K_min − 1 = 7); the top ones are used.
    pub supports: usize,
}

impl Default for SupportConfig {
    fn default() -> Self {
        Self {
            min_distractor_fisher: 0.1,
            min_observed_share: 0.01,
            distance_scale: 0.2,
            min_score: 0.3,
            relative_score: 0.4,
            max_candidates: 10,
            supports: 7,
        }
    }
}

/// Fisher densities of one training view.
#[derive(Clone, Debug, PartialEq)]
pub struct ViewFisher {
    /// `[N]` C[v,k]: Fisher density of Gaussian k over the view's static pixels.
    pub clean: Vec<f32>,
    /// `[N]` Q[v,k]: the same over the view's masked (distractor) pixels.
    pub distractor: Vec<f32>,
    /// `[N]` whether k's projected centre (rounded, inside the image, in front of the camera)
    /// lands on a masked pixel.
    pub centre_on_distractor: Vec<bool>,
}

/// The Fisher densities of `gaussians` in `camera` for `static_mask [H,W]` (1 = static) at
/// SH degree `sh_degree`: two forward renders with the per-pixel statistic.
pub fn view_fisher(
    gaussians: &Gaussians,
    camera: &Camera,
    static_mask: Tensor<2>,
    sh_degree: u32,
) -> ViewFisher {
    let factor = COLOUR_CHANNELS * ((sh_degree + 1) as f32).powi(2) / (4.0 * std::f32::consts::PI);
    let density = |mask: Tensor<2>| -> Vec<f32> {
        let options = RenderOptions {
            sh_degree,
            accumulate_stats: true,
            stats_mask: Some(mask),
            ..Default::default()
        };
        render(gaussians, camera, &options)
            .weight_sq
            .mul_scalar(factor)
            .into_data()
            .convert::<f32>()
            .try_into_vec()
            .expect("f32 statistics")
    };
    let mask_host: Vec<f32> = static_mask
        .clone()
        .into_data()
        .convert::<f32>()
        .try_into_vec()
        .expect("f32 mask");
    let clean = density(static_mask.clone());
    let distractor = density(static_mask.neg().add_scalar(1.0));
    let means: Vec<f32> = gaussians
        .means
        .val()
        .into_data()
        .convert::<f32>()
        .try_into_vec()
        .expect("f32 means");
    let centre_on_distractor = means
        .chunks_exact(3)
        .map(|m| {
            camera
                .pixel_of(glam::Vec3::new(m[0], m[1], m[2]), 0.0)
                .is_some_and(|(p, _)| mask_host[p] < 0.5)
        })
        .collect();
    ViewFisher {
        clean,
        distractor,
        centre_on_distractor,
    }
}

/// One kept candidate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Support {
    /// Training-view index.
    pub view: usize,
    /// ρ.
    pub score: f32,
}

/// G_rel of a target: Gaussians with `Q > τ_min` whose projected centre lands on a masked pixel.
pub fn relevant_gaussians(target: &ViewFisher, config: &SupportConfig) -> Vec<usize> {
    (0..target.distractor.len())
        .filter(|&k| {
            target.distractor[k] > config.min_distractor_fisher && target.centre_on_distractor[k]
        })
        .collect()
}

/// The supports of `target` (descending ρ), or an empty list when fewer than
/// `config.supports` pass — the target then keeps masked supervision. `extent` is E.
pub fn select_supports(
    target: usize,
    fishers: &[ViewFisher],
    cameras: &[Camera],
    extent: f32,
    config: &SupportConfig,
) -> Vec<Support> {
    let relevant = relevant_gaussians(&fishers[target], config);
    if relevant.is_empty() {
        return Vec::new();
    }
    let (centre, forward) = (cameras[target].center(), cameras[target].forward());
    let sigma = config.distance_scale * extent;
    let mut kept: Vec<Support> = (0..fishers.len())
        .filter(|&s| s != target)
        .filter_map(|s| {
            let observed = relevant
                .iter()
                .filter(|&&k| fishers[s].clean[k] > 0.0)
                .count();
            let share = observed as f32 / (relevant.len() as f32 + 1e-8);
            if share < config.min_observed_share {
                return None;
            }
            let distance = (cameras[s].center() - centre).length();
            let w_dist = (-distance / sigma).exp();
            let w_ang = forward.dot(cameras[s].forward()).max(0.0).powi(2);
            let score = share * w_dist * w_ang;
            (score > config.min_score).then_some(Support { view: s, score })
        })
        .collect();
    kept.sort_by(|a, b| b.score.total_cmp(&a.score));
    let best = kept.first().map_or(0.0, |s| s.score);
    kept.retain(|s| s.score >= config.relative_score * best);
    kept.truncate(config.max_candidates);
    if kept.len() < config.supports {
        return Vec::new();
    }
    kept.truncate(config.supports);
    kept
}

/// How the supports of a harmonised target are chosen (ablation of docs/method.md §6). The
/// targets are the same in every strategy — those the Fisher selection harmonises — so a
/// comparison measures the choice of supports alone.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SupportStrategy {
    /// The method's score ρ: the share of the target's hidden Gaussians a view sees cleanly,
    /// × distance × angle weights.
    #[default]
    Fisher,
    /// The nearest camera centres (no Fisher term, no angle term).
    Distance,
    /// Views drawn at random (seeded by the target's index), never the target itself.
    Random,
}

/// The supports of `target` under `strategy`: `fisher_supports` (the Fisher selection's
/// choice) unchanged for [`SupportStrategy::Fisher`], otherwise as many other views, the
/// nearest or random ones. Scores: ρ for Fisher, `exp(−distance / (0.2·E))` for the others.
pub fn supports_by_strategy(
    strategy: SupportStrategy,
    target: usize,
    fisher_supports: Vec<Support>,
    cameras: &[Camera],
    extent: f32,
    config: &SupportConfig,
) -> Vec<Support> {
    let count = fisher_supports.len();
    let centre = cameras[target].center();
    let score = |s: usize| {
        let distance = (cameras[s].center() - centre).length();
        (-distance / (config.distance_scale * extent)).exp()
    };
    let mut others: Vec<usize> = (0..cameras.len()).filter(|&s| s != target).collect();
    match strategy {
        SupportStrategy::Fisher => return fisher_supports,
        SupportStrategy::Distance => others.sort_by(|&a, &b| score(b).total_cmp(&score(a))),
        SupportStrategy::Random => {
            use rand::SeedableRng;
            use rand::seq::SliceRandom;
            let mut rng = rand::rngs::StdRng::seed_from_u64(target as u64);
            others.shuffle(&mut rng);
        }
    }
    others
        .into_iter()
        .take(count)
        .map(|view| Support {
            view,
            score: score(view),
        })
        .collect()
}

/// Gaussians fitted to one view's distractors: those for which a single view's masked pixels
/// hold more than `share` of the Fisher weight summed over all training views
/// (`max_v Q[v,k] > share · Σ_v (C[v,k] + Q[v,k])`; Gaussians no view sees are kept). Before
/// the mask forms every pixel is static, so the Gaussians fit each view's distractors as
/// floaters, seen large in their own view and small or not at all elsewhere; at the
/// harmonisation event they still stand in front of the surfaces the masks hide, and the
/// event's renders and warps go through them (docs/history/notebook-2026-12.md#what-limits-prisplat). A
/// surface hidden by distractors in many views spreads its weight over them and is kept.
/// `share ≥ 1` flags none.
pub fn distractor_gaussians(fishers: &[ViewFisher], share: f32) -> Vec<bool> {
    let n = fishers.first().map_or(0, |f| f.clean.len());
    let mut total = vec![0.0f64; n];
    let mut largest_masked = vec![0.0f64; n];
    for f in fishers {
        for k in 0..n {
            total[k] += (f.clean[k] + f.distractor[k]) as f64;
            largest_masked[k] = largest_masked[k].max(f.distractor[k] as f64);
        }
    }
    total
        .iter()
        .zip(&largest_masked)
        .map(|(&t, &q)| t > 0.0 && q > share as f64 * t)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;

    fn camera_at(eye: Vec3, look: Vec3) -> Camera {
        crate::synthetic::look_at(eye, look, 16, 16, 16.0)
    }

    /// Target 0 at the origin looking +z; relevant Gaussians 0..3.
    fn setup() -> (Vec<ViewFisher>, Vec<Camera>) {
        let n = 4;
        let target = ViewFisher {
            clean: vec![0.0; n],
            distractor: vec![1.0, 1.0, 1.0, 0.01],
            centre_on_distractor: vec![true, true, true, true],
        };
        let sees_all = ViewFisher {
            clean: vec![1.0; n],
            distractor: vec![0.0; n],
            centre_on_distractor: vec![false; n],
        };
        let mut fishers = vec![target];
        let mut cameras = vec![camera_at(Vec3::ZERO, Vec3::Z)];
        // Seven good supports close by, one far away, one facing away, one blind.
        for i in 0..7 {
            fishers.push(sees_all.clone());
            let x = 0.01 * (i + 1) as f32;
            cameras.push(camera_at(Vec3::new(x, 0.0, 0.0), Vec3::new(x, 0.0, 1.0)));
        }
        fishers.push(sees_all.clone());
        cameras.push(camera_at(
            Vec3::new(5.0, 0.0, 0.0),
            Vec3::new(5.0, 0.0, 1.0),
        ));
        fishers.push(sees_all);
        cameras.push(camera_at(
            Vec3::new(0.0, 0.0, 0.1),
            Vec3::new(0.0, 0.0, -1.0),
        ));
        fishers.push(ViewFisher {
            clean: vec![0.0; n],
            distractor: vec![0.0; n],
            centre_on_distractor: vec![false; n],
        });
        cameras.push(camera_at(
            Vec3::new(0.0, 0.01, 0.0),
            Vec3::new(0.0, 0.01, 1.0),
        ));
        (fishers, cameras)
    }

    #[test]
    fn gaussians_seen_mostly_through_one_views_mask_are_floaters() {
        let view = |clean: Vec<f32>, distractor: Vec<f32>| ViewFisher {
            centre_on_distractor: vec![false; clean.len()],
            clean,
            distractor,
        };
        // Gaussian 0: static everywhere; 1: masked in one view, static in the other (a surface
        // behind a distractor); 2: mostly in one view's masked pixels (a floater); 3: unseen;
        // 4: hidden in both views alike (a surface behind distractors of many views).
        let fishers = vec![
            view(vec![1.0, 0.0, 0.0, 0.0, 0.0], vec![0.0, 1.0, 2.0, 0.0, 1.0]),
            view(vec![1.0, 1.5, 0.1, 0.0, 0.0], vec![0.0, 0.0, 1.0, 0.0, 1.0]),
        ];
        assert_eq!(
            distractor_gaussians(&fishers, 0.5),
            vec![false, false, true, false, false]
        );
        assert_eq!(distractor_gaussians(&fishers, 1.0), vec![false; 5]);
    }

    #[test]
    fn the_ablation_strategies_replace_the_supports_but_not_their_number() {
        let (fishers, cameras) = setup();
        let config = SupportConfig {
            supports: 2,
            min_score: 0.0,
            relative_score: 0.0,
            ..SupportConfig::default()
        };
        let fisher = select_supports(0, &fishers, &cameras, 1.0, &config);
        assert_eq!(fisher.len(), 2);
        let views = |strategy| -> Vec<usize> {
            supports_by_strategy(strategy, 0, fisher.clone(), &cameras, 1.0, &config)
                .iter()
                .map(|s| s.view)
                .collect()
        };
        let fisher_views: Vec<usize> = fisher.iter().map(|s| s.view).collect();
        assert_eq!(views(SupportStrategy::Fisher), fisher_views);
        // Distance: the nearest camera centres, nearest first.
        let mut by_distance: Vec<usize> = (1..cameras.len()).collect();
        let d = |s: usize| (cameras[s].center() - cameras[0].center()).length();
        by_distance.sort_by(|&a, &b| d(a).total_cmp(&d(b)));
        assert_eq!(views(SupportStrategy::Distance), by_distance[..2].to_vec());
        // Random: two distinct views other than the target, the same on every call.
        let random = views(SupportStrategy::Random);
        assert_eq!(random.len(), 2);
        assert!(!random.contains(&0) && random[0] != random[1]);
        assert_eq!(views(SupportStrategy::Random), random);
        // No Fisher supports (the target is not harmonised): none under any strategy.
        for strategy in [SupportStrategy::Distance, SupportStrategy::Random] {
            assert!(
                supports_by_strategy(strategy, 0, Vec::new(), &cameras, 1.0, &config).is_empty()
            );
        }
    }

    #[test]
    fn near_aligned_views_that_see_the_hidden_gaussians_are_selected_nearest_first() {
        let (fishers, cameras) = setup();
        let supports = select_supports(0, &fishers, &cameras, 1.0, &SupportConfig::default());
        let views: Vec<usize> = supports.iter().map(|s| s.view).collect();
        assert_eq!(views, vec![1, 2, 3, 4, 5, 6, 7]);
        assert!(supports.windows(2).all(|w| w[0].score >= w[1].score));
    }

    #[test]
    fn too_few_supports_means_no_harmonisation() {
        let (mut fishers, mut cameras) = setup();
        fishers.truncate(7);
        cameras.truncate(7);
        assert!(select_supports(0, &fishers, &cameras, 1.0, &SupportConfig::default()).is_empty());
    }

    #[test]
    fn a_target_without_masked_gaussians_gets_no_supports() {
        let (mut fishers, cameras) = setup();
        fishers[0].centre_on_distractor = vec![false; 4];
        assert!(select_supports(0, &fishers, &cameras, 1.0, &SupportConfig::default()).is_empty());
    }
}
