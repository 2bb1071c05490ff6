//! Residual-based supervision masks of RobustSplat (docs/method.md §3, step 1).
//!
//! Per step the per-pixel residual `r(p) = mean_c |I − R|` feeds a running histogram
//! `h_t = decay·h_{t−1} + hist(r)` (10 000 bins on [0,1], decay 0.95). Thresholds `θ_lo`, `θ_hi`
//! are the smallest bin edges whose cumulative mass reaches the lower / upper percentile
//! (60 % / 80 %). For a threshold θ, `inlier(p) = r(p) < θ` and the mask keeps a pixel when it
//! is an inlier **or** more than half of its 3×3 neighbourhood (zero padded) are inliers:
//! L (from θ_lo, "surely static") and U (from θ_hi, "may be static").

use serde::{Deserialize, Serialize};

/// Fraction of a pixel's 3×3 neighbourhood that must be inliers to keep it (reference code).
const NEIGHBOUR_FRACTION: f32 = 0.5;

/// The running residual histogram on [0,1].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ResidualHistogram {
    /// Bin masses.
    pub bins: Vec<f64>,
    /// Decay applied before adding each new residual map.
    pub decay: f64,
}

impl ResidualHistogram {
    /// An empty histogram with `bins` bins.
    pub fn new(bins: usize, decay: f64) -> Self {
        Self {
            bins: vec![0.0; bins.max(1)],
            decay,
        }
    }

    /// `h ← decay·h + hist(residuals)`; values outside [0,1] land in the end bins, NaN is
    /// ignored.
    pub fn update(&mut self, residuals: &[f32]) {
        let n = self.bins.len();
        self.bins.iter_mut().for_each(|b| *b *= self.decay);
        for &r in residuals {
            if r.is_nan() {
                continue;
            }
            let bin = ((r.clamp(0.0, 1.0) * n as f32) as usize).min(n - 1);
            self.bins[bin] += 1.0;
        }
    }

    /// Empties the histogram (after the harmonisation event).
    pub fn reset(&mut self) {
        self.bins.iter_mut().for_each(|b| *b = 0.0);
    }

    /// A robust outlier threshold, `median + factor · 1.4826 · MAD` of the histogram's
    /// residuals (1.4826·MAD estimates the standard deviation of the static residuals, which
    /// dominate the median whatever share distractors take), from bin centres; 1.0 for an empty
    /// histogram. Unlike a fixed quantile it does not mark a share of every view as outliers
    /// when a view holds fewer distractors than that share.
    pub fn robust_threshold(&self, factor: f64) -> f32 {
        let total: f64 = self.bins.iter().sum();
        if total <= 0.0 {
            return 1.0;
        }
        let n = self.bins.len();
        let centre = |i: usize| (i as f64 + 0.5) / n as f64;
        // The median bin.
        let mut cumulative = 0.0;
        let mut m = n - 1;
        for (i, b) in self.bins.iter().enumerate() {
            cumulative += b;
            if cumulative >= 0.5 * total {
                m = i;
                break;
            }
        }
        let median = centre(m);
        // The MAD: grow outwards from the median bin, nearest bin first, until half the mass.
        let (mut lo, mut hi) = (m as isize, m as isize + 1);
        let mut mass = 0.0;
        let mut mad = 0.0;
        while mass < 0.5 * total && (lo >= 0 || (hi as usize) < n) {
            let d_lo = (lo >= 0).then(|| median - centre(lo as usize));
            let d_hi = ((hi as usize) < n).then(|| centre(hi as usize) - median);
            let take_lo = match (d_lo, d_hi) {
                (Some(a), Some(b)) => a <= b,
                (Some(_), None) => true,
                _ => false,
            };
            if take_lo {
                mass += self.bins[lo as usize];
                mad = d_lo.unwrap_or(0.0);
                lo -= 1;
            } else {
                mass += self.bins[hi as usize];
                mad = d_hi.unwrap_or(0.0);
                hi += 1;
            }
        }
        (median + factor * 1.4826 * mad).min(1.0) as f32
    }

    /// The upper edge of the first bin at which the cumulative mass reaches `fraction` of the
    /// total (1.0 for an empty histogram: everything is an inlier).
    pub fn threshold(&self, fraction: f64) -> f32 {
        let total: f64 = self.bins.iter().sum();
        if total <= 0.0 {
            return 1.0;
        }
        let n = self.bins.len();
        let mut cumulative = 0.0;
        for (i, b) in self.bins.iter().enumerate() {
            cumulative += b;
            if cumulative >= fraction * total {
                return (i + 1) as f32 / n as f32;
            }
        }
        1.0
    }
}

/// The inlier mask of `residuals` (`[h][w]`) at `threshold`: 1 where the pixel, or more than
/// half of its zero-padded 3×3 neighbourhood, has a residual below the threshold.
pub fn inlier_mask(residuals: &[f32], width: usize, height: usize, threshold: f32) -> Vec<f32> {
    assert_eq!(residuals.len(), width * height, "residual map size");
    let inlier: Vec<bool> = residuals.iter().map(|&r| r < threshold).collect();
    let mut out = vec![0.0; width * height];
    for y in 0..height {
        for x in 0..width {
            let i = y * width + x;
            if inlier[i] {
                out[i] = 1.0;
                continue;
            }
            let mut count = 0;
            for dy in -1i32..=1 {
                for dx in -1i32..=1 {
                    let (nx, ny) = (x as i32 + dx, y as i32 + dy);
                    if nx >= 0
                        && ny >= 0
                        && (nx as usize) < width
                        && (ny as usize) < height
                        && inlier[ny as usize * width + nx as usize]
                    {
                        count += 1;
                    }
                }
            }
            if count as f32 / 9.0 > NEIGHBOUR_FRACTION {
                out[i] = 1.0;
            }
        }
    }
    out
}

/// How the two residual thresholds are taken from the running histogram.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ThresholdRule {
    /// Percentile below which pixels must be static (`mask.lower_percentile`).
    pub lower: f64,
    /// Percentile above which pixels may not be static (`mask.upper_percentile`).
    pub upper: f64,
    /// 0: the upper threshold is the `upper` percentile (the reference code). > 0: it is
    /// [`ResidualHistogram::robust_threshold`] with this factor, never below the lower one
    /// (`mask.upper_mad_factor`).
    pub upper_mad_factor: f64,
}

/// One supervision step's residual masks: adds `residuals` (`[h][w]`) to `histogram`, then
/// returns `(L, U)` — the inlier masks at the lower and upper thresholds of `rule`.
pub fn residual_masks(
    histogram: &mut ResidualHistogram,
    residuals: &[f32],
    width: usize,
    height: usize,
    rule: &ThresholdRule,
) -> (Vec<f32>, Vec<f32>) {
    histogram.update(residuals);
    let lower_t = histogram.threshold(rule.lower);
    let upper_t = if rule.upper_mad_factor > 0.0 {
        histogram
            .robust_threshold(rule.upper_mad_factor)
            .max(lower_t)
    } else {
        histogram.threshold(rule.upper)
    };
    (
        inlier_mask(residuals, width, height, lower_t),
        inlier_mask(residuals, width, height, upper_t),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thresholds_are_percentile_bin_edges() {
        let mut h = ResidualHistogram::new(100, 0.95);
        let residuals: Vec<f32> = (0..100).map(|i| i as f32 / 100.0 + 0.005).collect();
        h.update(&residuals);
        assert!((h.threshold(0.6) - 0.60).abs() < 1e-6);
        assert!((h.threshold(0.8) - 0.80).abs() < 1e-6);
        assert_eq!(ResidualHistogram::new(10, 0.9).threshold(0.6), 1.0);
    }

    #[test]
    fn the_robust_threshold_flags_only_outliers_whatever_their_share() {
        // Static residuals spread evenly over 0.00–0.04 (median 0.02, MAD 0.01), plus a
        // distractor share at 0.6: the robust threshold stays among the static tail (≈ 0.07 for 5 %,
        // ≈ 0.10 for 30 % distractors: the median moves up with them), while the 80th percentile jumps from the static
        // residuals into the distractors.
        for share in [0.05, 0.3] {
            let mut h = ResidualHistogram::new(1000, 0.95);
            let n = 10_000;
            let distractors = (share * n as f64) as usize;
            let mut r: Vec<f32> = (0..n - distractors)
                .map(|i| 0.04 * i as f32 / (n - distractors) as f32)
                .collect();
            r.extend(std::iter::repeat_n(0.6, distractors));
            h.update(&r);
            let t = h.robust_threshold(3.0);
            assert!(t > 0.04 && t < 0.15, "share {share}: robust threshold {t}");
            let q = h.threshold(0.8);
            if share > 0.2 {
                assert!(q > 0.5, "the 80th percentile {q} lies in the distractors");
            } else {
                assert!(
                    q < 0.04,
                    "the 80th percentile {q} cuts the static residuals"
                );
            }
        }
        assert_eq!(ResidualHistogram::new(10, 0.9).robust_threshold(3.0), 1.0);
    }

    #[test]
    fn decay_weights_recent_maps_more() {
        let mut h = ResidualHistogram::new(10, 0.5);
        h.update(&[0.05; 10]);
        h.update(&[0.95; 10]);
        assert_eq!(h.bins[0], 5.0);
        assert_eq!(h.bins[9], 10.0);
    }

    #[test]
    fn isolated_outliers_are_filled_and_blocks_kept_out() {
        // 6×6 residuals: one isolated outlier at (1,1), a 3×3 outlier block at the right.
        let (w, h) = (6, 6);
        let mut r = vec![0.0f32; w * h];
        r[w + 1] = 1.0;
        for y in 2..5 {
            for x in 3..6 {
                r[y * w + x] = 1.0;
            }
        }
        let m = inlier_mask(&r, w, h, 0.5);
        assert_eq!(
            m[w + 1],
            1.0,
            "an isolated outlier among inliers is kept as static"
        );
        assert_eq!(m[3 * w + 4], 0.0, "the centre of an outlier block is not");
        assert_eq!(m[0], 1.0);
    }

    #[test]
    fn a_hand_made_residual_gives_the_expected_labels() {
        // 20×20: background residual 0.01 (columns x % 10 < 7) or 0.03 (stripes 3 px wide),
        // a 6×6 distractor block of 0.8 (9 % of pixels). The 60th percentile falls among the
        // 0.01s, the 80th among the 0.03s.
        let (w, h) = (20, 20);
        let mut r: Vec<f32> = (0..w * h)
            .map(|i| if i % w % 10 < 7 { 0.01 } else { 0.03 })
            .collect();
        for y in 5..11 {
            for x in 8..14 {
                r[y * w + x] = 0.8;
            }
        }
        let mut hist = ResidualHistogram::new(10_000, 0.95);
        let rule = ThresholdRule {
            lower: 0.6,
            upper: 0.8,
            upper_mad_factor: 0.0,
        };
        let (lower, upper) = residual_masks(&mut hist, &r, w, h, &rule);
        // Inside the block (away from its rim): distractor in both masks.
        for y in 6..10 {
            for x in 9..13 {
                assert_eq!(upper[y * w + x], 0.0, "U at ({x},{y})");
                assert_eq!(lower[y * w + x], 0.0, "L at ({x},{y})");
            }
        }
        // U keeps the whole background; L drops the 0.03 stripes (3 px wide: no pixel of them
        // has an inlier majority among its neighbours).
        for y in 0..h {
            for x in 0..w {
                if !(4..12).contains(&y) || !(7..15).contains(&x) {
                    assert_eq!(upper[y * w + x], 1.0, "U at ({x},{y})");
                }
            }
        }
        assert_eq!(lower[w + 18], 0.0, "middle of a 0.03 stripe");
        assert!(lower.iter().sum::<f32>() < upper.iter().sum::<f32>());
        // L is a subset of U: a pixel surely static is also allowed to be static.
        assert!(lower.iter().zip(&upper).all(|(l, u)| l <= u));
    }
}
