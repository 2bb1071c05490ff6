//! Benchmark diagnostics of the harmonisation event (`harmonize.score_dir`, issue 42 §2): how
//! good each of the geometry harmonizer's fill candidates is inside the masks, against the
//! benchmark's clean images, at the harmonizer's S×S.
//!
//! Why: the geometry model's mixing head blends a fixed set of candidates (the render with its
//! appearance gain, that render with the target's error around the hole spread in, and the
//! supports warped through the fitted depth); whatever it learns, its fill cannot beat the
//! per-pixel best of them by much. The event's fill measured 1.1 dB *below* its geometric prior
//! on procedural high and level with it after fine-tuning (docs/results.md); whether ≥ 1 dB over
//! the prior is reachable at all with these candidates is what the per-pixel best
//! ([`CandidateScores::oracle`]) says.

use crate::harmonizer::GeometryInput;
use serde::{Deserialize, Serialize};

/// Candidate names in [`CandidateScores::candidates`] order.
pub const CANDIDATES: [&str; 5] = [
    "render",
    "corrected render",
    "locally corrected render",
    "geometric prior",
    "harmonizer fill",
];

/// Squared-error sums inside the masks of every scored view, pooled.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CandidateScores {
    /// Masked pixels scored (at S×S), all views.
    pub pixels: usize,
    /// Per [`CANDIDATES`] entry: the sum over masked pixels of the channel-mean squared error.
    pub candidates: Vec<f64>,
    /// The first-ranked support's corrected warp, over the masked pixels it covers: (sum,
    /// pixels).
    pub best_warp: (f64, usize),
    /// Per masked pixel the smallest error among the mixing head's candidates (the corrected
    /// render, the locally corrected render and every valid corrected warp), summed: the
    /// fill a perfect per-pixel choice would make.
    pub oracle: f64,
    /// Views scored.
    pub views: usize,
}

impl CandidateScores {
    /// Adds one view: `input` as the event built it, `fill` the model's `[S·S·3]` output,
    /// `clean` the `[S·S·3]` clean image, `mask` the `[S·S]` mask the model filled (< 0.5 =
    /// masked).
    pub fn add(&mut self, input: &GeometryInput, fill: &[f32], clean: &[f32], mask: &[f32]) {
        if self.candidates.is_empty() {
            self.candidates = vec![0.0; CANDIDATES.len()];
        }
        let images: [&[f32]; 5] = [
            &input.render_rgb,
            &input.corrected_render,
            &input.locally_corrected_render,
            &input.prior.rgb,
            fill,
        ];
        let error = |image: &[f32], p: usize| {
            (0..3)
                .map(|c| f64::from(image[p * 3 + c] - clean[p * 3 + c]).powi(2))
                .sum::<f64>()
                / 3.0
        };
        let mut any = false;
        for (p, _) in mask.iter().enumerate().filter(|(_, m)| **m < 0.5) {
            any = true;
            self.pixels += 1;
            for (sum, image) in self.candidates.iter_mut().zip(images) {
                *sum += error(image, p);
            }
            let mut best =
                error(&input.corrected_render, p).min(error(&input.locally_corrected_render, p));
            for (k, (warp, corrected)) in input.warps.iter().zip(&input.corrected_warps).enumerate()
            {
                if warp.valid[p] >= 0.5 {
                    let e = error(corrected, p);
                    best = best.min(e);
                    if k == 0 {
                        self.best_warp.0 += e;
                        self.best_warp.1 += 1;
                    }
                }
            }
            self.oracle += best;
        }
        self.views += usize::from(any);
    }

    /// PSNR (dB, colours in [0,1]) of a squared-error sum over `n` pixels.
    fn psnr(sum: f64, n: usize) -> f64 {
        -10.0 * (sum / n.max(1) as f64).max(1e-12).log10()
    }

    /// `(name, PSNR inside the masks)` of every candidate, then the per-pixel best.
    pub fn psnrs(&self) -> Vec<(String, f64)> {
        CANDIDATES
            .iter()
            .zip(&self.candidates)
            .map(|(name, &sum)| (name.to_string(), Self::psnr(sum, self.pixels)))
            .chain(std::iter::once((
                "per-pixel best of the mixing candidates".to_string(),
                Self::psnr(self.oracle, self.pixels),
            )))
            .collect()
    }

    /// One log line: every candidate's PSNR inside the masks.
    pub fn summary(&self) -> String {
        let mut parts: Vec<String> = self
            .psnrs()
            .iter()
            .map(|(name, psnr)| format!("{name} {psnr:.2}"))
            .collect();
        parts.push(format!(
            "first support's warp {:.2} dB on the {:.0} % it covers",
            Self::psnr(self.best_warp.0, self.best_warp.1),
            100.0 * self.best_warp.1 as f64 / self.pixels.max(1) as f64
        ));
        format!(
            "inside the masks at S×S, against the clean images ({} views, {} pixels), dB: {}",
            self.views,
            self.pixels,
            parts.join(", ")
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::harmonizer::warp::{Prior, Warp};

    /// A 2-pixel input: pixel 0 masked, pixel 1 static; each candidate a flat grey.
    fn input(render: f32, corrected: f32, local: f32, warp: f32, warp_valid: f32) -> GeometryInput {
        let flat = |v: f32| vec![v; 6];
        let camera = crate::camera::Camera {
            width: 2,
            height: 1,
            fx: 2.0,
            fy: 2.0,
            cx: 1.0,
            cy: 0.5,
            rotation: glam::Mat3::IDENTITY,
            translation: glam::Vec3::ZERO,
        };
        GeometryInput {
            target_camera: camera.clone(),
            support_cameras: vec![camera],
            target_rgb: flat(0.0),
            target_static: vec![0.0, 1.0],
            render_rgb: flat(render),
            warps: vec![Warp {
                rgb: flat(warp),
                valid: vec![warp_valid; 2],
            }],
            corrected_render: flat(corrected),
            corrected_warps: vec![flat(warp)],
            locally_corrected_render: flat(local),
            prior: Prior {
                rgb: flat(0.4),
                coverage: vec![1.0; 2],
                spread: vec![0.0; 2],
            },
        }
    }

    #[test]
    fn candidates_are_scored_on_masked_pixels_and_the_oracle_takes_the_best_valid_one() {
        let clean = vec![0.5; 6];
        let mask = [0.0, 1.0];
        let mut scores = CandidateScores::default();
        // Errors on the masked pixel: render 0.3, corrected 0.2, local 0.1, warp 0.05 (valid).
        scores.add(&input(0.2, 0.3, 0.4, 0.45, 1.0), &[0.5; 6], &clean, &mask);
        assert_eq!((scores.pixels, scores.views), (1, 1));
        let psnr = |e: f64| -10.0 * (e * e).log10();
        let by_name: std::collections::HashMap<_, _> = scores.psnrs().into_iter().collect();
        assert!((by_name["render"] - psnr(0.3)).abs() < 1e-4);
        assert!((by_name["locally corrected render"] - psnr(0.1)).abs() < 1e-4);
        assert!((by_name["geometric prior"] - psnr(0.1)).abs() < 1e-4);
        assert_eq!(
            by_name["harmonizer fill"], 120.0,
            "a perfect fill hits the floor"
        );
        let oracle = by_name["per-pixel best of the mixing candidates"];
        assert!((oracle - psnr(0.05)).abs() < 1e-4, "{oracle}");
        // An invalid warp is no candidate: the best is the locally corrected render.
        let mut invalid = CandidateScores::default();
        invalid.add(&input(0.2, 0.3, 0.4, 0.45, 0.0), &[0.5; 6], &clean, &mask);
        let oracle = invalid.psnrs().last().unwrap().1;
        assert!((oracle - psnr(0.1)).abs() < 1e-4, "{oracle}");
        assert_eq!(invalid.best_warp, (0.0, 0));
        // A view without masked pixels adds nothing.
        invalid.add(
            &input(0.2, 0.3, 0.4, 0.45, 0.0),
            &[0.5; 6],
            &clean,
            &[1.0, 1.0],
        );
        assert_eq!((invalid.pixels, invalid.views), (1, 1));
    }
}
