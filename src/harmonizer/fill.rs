//! Hole filling by push–pull, and the local appearance correction built on it (issue 15).
//!
//! The fitted scene's render of a hidden region is wrong in a spatially smooth way (the fit's
//! colour drifts, lighting the cheap fit did not capture), and the target's visible pixels
//! around the hole measure that error. [`local_correction`] spreads the measured error
//! `target − base` from the visible pixels into the hole by push–pull (a weighted image pyramid:
//! average down where pixels are known, fill each unknown pixel from the next coarser level) and
//! adds it to the base: a candidate fill the mixing head of the harmonizer chooses among.
//!
//! Conventions: images `[H][W][3]` row-major in [0,1]; weights `[H][W]` in [0,1].

/// Push–pull interpolation of `values` `[H][W][3]` known with `weights` `[H][W]`: every pixel
/// with weight > 0 keeps its value, every other pixel takes the weighted mean of the nearest
/// coarser pyramid level that has data around it. With no weight anywhere the result is 0.
pub fn push_pull(values: &[f32], weights: &[f32], width: usize, height: usize) -> Vec<f32> {
    assert_eq!(values.len(), 3 * width * height, "push_pull: values size");
    assert_eq!(weights.len(), width * height, "push_pull: weights size");
    // Push: weighted sums (colour × weight, weight) halved level by level down to 1×1.
    let mut levels: Vec<(Vec<f32>, Vec<f32>, usize, usize)> = vec![(
        values
            .iter()
            .enumerate()
            .map(|(i, v)| v * weights[i / 3])
            .collect(),
        weights.to_vec(),
        width,
        height,
    )];
    while let Some((sums, w, lw, lh)) = levels.last()
        && (*lw > 1 || *lh > 1)
    {
        let (cw, ch) = (lw.div_ceil(2), lh.div_ceil(2));
        let mut coarse_sums = vec![0.0f32; 3 * cw * ch];
        let mut coarse_w = vec![0.0f32; cw * ch];
        for y in 0..*lh {
            for x in 0..*lw {
                let (fine, coarse) = (y * lw + x, (y / 2) * cw + x / 2);
                coarse_w[coarse] += w[fine];
                for c in 0..3 {
                    coarse_sums[coarse * 3 + c] += sums[fine * 3 + c];
                }
            }
        }
        levels.push((coarse_sums, coarse_w, cw, ch));
    }
    // Pull: from the coarsest level up, unknown pixels take their parent's colour.
    let mut parent: Vec<f32> = Vec::new();
    let mut parent_width = 1;
    for (sums, w, lw, lh) in levels.iter().rev() {
        let mut colour = vec![0.0f32; 3 * lw * lh];
        for y in 0..*lh {
            for x in 0..*lw {
                let p = y * lw + x;
                for c in 0..3 {
                    colour[p * 3 + c] = if w[p] > 0.0 {
                        sums[p * 3 + c] / w[p]
                    } else if parent.is_empty() {
                        0.0
                    } else {
                        parent[((y / 2) * parent_width + x / 2) * 3 + c]
                    };
                }
            }
        }
        parent = colour;
        parent_width = *lw;
    }
    parent
}

/// Robust deviations (`median + k·1.4826·MAD` of the visible pixels' channel-mean |error|)
/// above which a visible pixel's error is not spread by [`local_correction`]: such a pixel is
/// not the fit's smooth colour drift but something the render does not hold — a distractor
/// the frozen mask missed at its edge. Measured (procedural high, the event at step 500,
/// `harmonize.score_dir`): spreading every visible pixel's error put the locally corrected
/// render at 21.36 dB inside the masks where the render alone read 29.40 (docs/results.md).
/// The gate's factor for the same reading of a residual map (`mask.residual_gate`, 2) would
/// also drop the ordinary static error; 3 keeps it.
pub const LOCAL_CORRECTION_OUTLIER_FACTOR: f64 = 3.0;

/// `base` `[H][W][3]` plus the error `target − base` measured on the target's visible pixels
/// (`static_mask ≥ 0.5`) and spread into the hidden ones by [`push_pull`], clamped to [0, 1].
/// Visible pixels whose error is an outlier of the visible pixels' errors
/// ([`LOCAL_CORRECTION_OUTLIER_FACTOR`]) do not spread theirs. On visible pixels this is the
/// target itself; inside the mask, the base shifted by the error of the nearest visible
/// surroundings that the render explains.
pub fn local_correction(
    target: &[f32],
    static_mask: &[f32],
    base: &[f32],
    width: usize,
    height: usize,
) -> Vec<f32> {
    let error: Vec<f32> = target.iter().zip(base).map(|(t, b)| t - b).collect();
    let size: Vec<f32> = error
        .chunks_exact(3)
        .map(|e| (e[0].abs() + e[1].abs() + e[2].abs()) / 3.0)
        .collect();
    let visible_sizes: Vec<f32> = size
        .iter()
        .zip(static_mask)
        .filter(|(_, m)| **m >= 0.5)
        .map(|(s, _)| *s)
        .collect();
    let limit =
        crate::mask::gate::outlier_threshold(&visible_sizes, LOCAL_CORRECTION_OUTLIER_FACTOR);
    let trusted: Vec<f32> = static_mask
        .iter()
        .zip(&size)
        .map(|(&m, &s)| if m >= 0.5 && s <= limit { 1.0 } else { 0.0 })
        .collect();
    let spread = push_pull(&error, &trusted, width, height);
    // Visible pixels are the target itself, outliers included.
    (0..base.len())
        .map(|i| {
            if static_mask[i / 3] >= 0.5 {
                target[i]
            } else {
                (base[i] + spread[i]).clamp(0.0, 1.0)
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn push_pull_keeps_known_pixels_and_fills_from_the_surroundings() {
        // 5×3 (odd sizes), left column red, right column blue, the rest unknown.
        let (w, h) = (5, 3);
        let mut values = vec![0.0f32; 3 * w * h];
        let mut weights = vec![0.0f32; w * h];
        for y in 0..h {
            values[(y * w) * 3] = 1.0;
            weights[y * w] = 1.0;
            values[(y * w + w - 1) * 3 + 2] = 1.0;
            weights[y * w + w - 1] = 1.0;
        }
        let out = push_pull(&values, &weights, w, h);
        for y in 0..h {
            assert_eq!(&out[(y * w) * 3..(y * w) * 3 + 3], &[1.0, 0.0, 0.0]);
            assert_eq!(
                &out[(y * w + w - 1) * 3..(y * w + w - 1) * 3 + 3],
                &[0.0, 0.0, 1.0]
            );
            // Pixel 1 is filled from the 2×2 block holding the red column: red.
            assert_eq!(&out[(y * w + 1) * 3..(y * w + 1) * 3 + 3], &[1.0, 0.0, 0.0]);
        }
        // Every filled value is a convex mix of the known colours.
        for px in out.chunks(3) {
            assert!((px.iter().sum::<f32>() - 1.0).abs() < 1e-6, "{px:?}");
        }
        // Nothing known: zeros, no NaN.
        let none = push_pull(&values, &vec![0.0; w * h], w, h);
        assert!(none.iter().all(|&v| v == 0.0));
    }

    #[test]
    fn a_distractor_left_at_the_holes_edge_is_not_spread_into_it() {
        // 16×16, a constant offset everywhere (the fit's colour drift), a 4×4 hole, and the
        // column left of it white in the photo: a distractor's edge the mask missed.
        let (w, h) = (16, 16);
        let scene: Vec<f32> = (0..w * h)
            .flat_map(|p| {
                let v = (p % w) as f32 / 40.0 + 0.2;
                [v, 0.5 * v, 0.3]
            })
            .collect();
        let base: Vec<f32> = scene.iter().map(|t| t - 0.05).collect();
        let hole = |x: usize, y: usize| (6..10).contains(&x) && (6..10).contains(&y);
        let edge = |x: usize, y: usize| x == 5 && (5..11).contains(&y);
        let mut photo = scene.clone();
        let mut mask = vec![1.0f32; w * h];
        for p in 0..w * h {
            let (x, y) = (p % w, p / w);
            if hole(x, y) {
                mask[p] = 0.0;
            }
            if edge(x, y) {
                photo[p * 3..p * 3 + 3].copy_from_slice(&[1.0, 1.0, 1.0]);
            }
        }
        let corrected = local_correction(&photo, &mask, &base, w, h);
        for p in (0..w * h).filter(|&p| hole(p % w, p / w)) {
            for c in 0..3 {
                let (got, want) = (corrected[p * 3 + c], scene[p * 3 + c]);
                assert!((got - want).abs() < 0.01, "pixel {p}: {got} vs {want}");
            }
        }
        // Visible pixels stay the photo, the edge included.
        for p in (0..w * h).filter(|&p| mask[p] >= 0.5) {
            assert_eq!(&corrected[p * 3..p * 3 + 3], &photo[p * 3..p * 3 + 3]);
        }
    }

    #[test]
    fn a_constant_offset_is_corrected_exactly_inside_the_hole() {
        let (w, h) = (8, 8);
        let truth: Vec<f32> = (0..w * h)
            .flat_map(|p| {
                let v = (p % w) as f32 / 16.0 + 0.2;
                [v, 0.5 * v, 0.3]
            })
            .collect();
        let base: Vec<f32> = truth.iter().map(|t| t - 0.1).collect();
        let mask: Vec<f32> = (0..w * h)
            .map(|p| {
                let (x, y) = (p % w, p / w);
                if (2..6).contains(&x) && (3..5).contains(&y) {
                    0.0
                } else {
                    1.0
                }
            })
            .collect();
        let corrected = local_correction(&truth, &mask, &base, w, h);
        for (c, t) in corrected.iter().zip(&truth) {
            assert!((c - t).abs() < 1e-6, "{c} vs {t}");
        }
    }
}
