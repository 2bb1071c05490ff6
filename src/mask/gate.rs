//! The residual gate of the loss mask: inside the MLP's (eroded) distractor region, a pixel stays
//! excluded only where the latest render of its view does not explain it.
//!
//! Why: the MLP reads features on a `mask.fine_grid` grid (6.7-px cells on the 160-px benchmark
//! images), so its distractor regions are blobs about a cell wider than each distractor, and the
//! 7×7 erosion widens them by 3 px more: on the procedural benchmark a *perfect* mask eroded 7×7
//! already has precision 0.68 (high occlusion), 0.60 (medium), 0.45 (low). The residual
//! `r = mean_c |I − R|` that supervises the MLP is sharp: the masked fit does not reconstruct
//! distractors, so they keep a large residual, while a static pixel caught in a blob is
//! rendered from the other views and its residual is the static pixels' noise. So
//! `distractor = ¬erode(m > threshold) ∧ (r > median + gate·1.4826·MAD)` of the view's residual
//! map ([`outlier_threshold`]: outliers of the view's static noise whatever share distractors
//! take, as long as static pixels are the majority). A pixel the render already explains costs
//! the fit nothing when trained on, so the gate can only return explained pixels to the loss.
//!
//! The map of each view comes from its latest supervised step (`[h,w]`, the residual's own
//! resolution: ¼ before `stages.bootstrap`) and is kept packed, 16 pixels per word, so that it
//! can live in the checkpoint as an exact `f32` tensor.

/// Pixels per packed word: 16 bits fit an `f32` exactly (integers below 2²⁴).
const BITS_PER_WORD: usize = 16;

/// `median + factor·1.4826·MAD` of one residual map (NaN ignored; 1.0 when nothing is left):
/// the map's own static noise, so a view whose exposure differs from the others is judged
/// against itself (a histogram over all views would widen with every jittered view).
pub fn outlier_threshold(residuals: &[f32], factor: f64) -> f32 {
    let mut r: Vec<f32> = residuals.iter().copied().filter(|v| !v.is_nan()).collect();
    if r.is_empty() {
        return 1.0;
    }
    let mid = r.len() / 2;
    let median = *r.select_nth_unstable_by(mid, f32::total_cmp).1;
    let mut deviation: Vec<f32> = r.iter().map(|v| (v - median).abs()).collect();
    let mad = *deviation.select_nth_unstable_by(mid, f32::total_cmp).1;
    (f64::from(median) + factor * 1.4826 * f64::from(mad)) as f32
}

/// One view's outlier map: bit `y·w + x` set where the residual exceeded the gate.
#[derive(Clone, Debug, PartialEq)]
pub struct OutlierMap {
    /// Rows of the residual map.
    pub height: usize,
    /// Columns of the residual map.
    pub width: usize,
    /// Packed bits, [`BITS_PER_WORD`] pixels per word, row-major.
    words: Vec<u16>,
}

impl OutlierMap {
    /// The map of `residuals` (`[height][width]`) above `threshold`.
    pub fn new(residuals: &[f32], width: usize, height: usize, threshold: f32) -> Self {
        Self::with_hysteresis(residuals, width, height, threshold, threshold)
    }

    /// The map of `residuals` (`[height][width]`) above `threshold`, grown by hysteresis: a
    /// pixel above `low` (≤ `threshold`) is an outlier too when a 4-connected path of pixels
    /// above `low` joins it to one above `threshold`. A distractor whose colour is close to the
    /// scene behind it in parts leaves those parts below the gate, while its edges and its
    /// other colours stand out; the growth returns the connected remainder (on fox high the
    /// gate alone kept recall 0.69–0.88: docs/masks.md). NaN counts as above both: a broken
    /// render explains nothing.
    pub fn with_hysteresis(
        residuals: &[f32],
        width: usize,
        height: usize,
        threshold: f32,
        low: f32,
    ) -> Self {
        assert_eq!(residuals.len(), width * height, "a [h][w] residual map");
        let above = |i: usize, t: f32| residuals[i] > t || residuals[i].is_nan();
        let mut outlier: Vec<bool> = (0..residuals.len()).map(|i| above(i, threshold)).collect();
        if low < threshold {
            // Flood fill from every seed through pixels above `low`.
            let mut stack: Vec<usize> = (0..outlier.len()).filter(|&i| outlier[i]).collect();
            while let Some(i) = stack.pop() {
                let (x, y) = (i % width, i / width);
                let neighbours = [
                    (x > 0).then(|| i - 1),
                    (x + 1 < width).then(|| i + 1),
                    (y > 0).then(|| i - width),
                    (y + 1 < height).then(|| i + width),
                ];
                for j in neighbours.into_iter().flatten() {
                    if !outlier[j] && above(j, low) {
                        outlier[j] = true;
                        stack.push(j);
                    }
                }
            }
        }
        let mut words = vec![0u16; (width * height).div_ceil(BITS_PER_WORD)];
        for (i, _) in outlier.iter().enumerate().filter(|(_, o)| **o) {
            words[i / BITS_PER_WORD] |= 1 << (i % BITS_PER_WORD);
        }
        Self {
            height,
            width,
            words,
        }
    }

    /// The map as 0/1 values, `[h][w]` row-major.
    pub fn values(&self) -> Vec<f32> {
        (0..self.height * self.width)
            .map(|i| f32::from(self.words[i / BITS_PER_WORD] >> (i % BITS_PER_WORD) & 1))
            .collect()
    }
}

/// Shape of one view's stored map in a checkpoint (`None`: the view has none yet).
pub type StoredShape = Option<[usize; 2]>;

/// The outlier map of every training view, `None` until its first supervised step.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct OutlierMaps {
    /// Per training view.
    pub maps: Vec<Option<OutlierMap>>,
}

impl OutlierMaps {
    /// No map yet for any of `views` views.
    pub fn new(views: usize) -> Self {
        Self {
            maps: vec![None; views],
        }
    }

    /// The shapes and the concatenated words, for a checkpoint (words as exact `f32`).
    pub fn to_stored(&self) -> (Vec<StoredShape>, Vec<f32>) {
        let shapes = self
            .maps
            .iter()
            .map(|m| m.as_ref().map(|m| [m.height, m.width]))
            .collect();
        let words = self
            .maps
            .iter()
            .flatten()
            .flat_map(|m| m.words.iter().map(|&w| f32::from(w)))
            .collect();
        (shapes, words)
    }

    /// The maps from [`Self::to_stored`]'s output; the error says what disagrees.
    pub fn from_stored(shapes: &[StoredShape], words: &[f32]) -> Result<Self, String> {
        let mut at = 0;
        let mut maps = Vec::with_capacity(shapes.len());
        for shape in shapes {
            maps.push(match shape {
                None => None,
                Some([height, width]) => {
                    let n = (height * width).div_ceil(BITS_PER_WORD);
                    let slice = words.get(at..at + n).ok_or_else(|| {
                        format!("{} words stored, the maps' shapes need more", words.len())
                    })?;
                    at += n;
                    let words = slice
                        .iter()
                        .map(|&w| {
                            (w.fract() == 0.0 && (0.0..=f32::from(u16::MAX)).contains(&w))
                                .then_some(w as u16)
                                .ok_or_else(|| format!("word {w} is not a 16-bit integer"))
                        })
                        .collect::<Result<_, _>>()?;
                    Some(OutlierMap {
                        height: *height,
                        width: *width,
                        words,
                    })
                }
            });
        }
        if at != words.len() {
            return Err(format!(
                "{} words stored, the maps' shapes need {at}",
                words.len()
            ));
        }
        Ok(Self { maps })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hysteresis_grows_seeds_through_connected_pixels_above_the_low_threshold() {
        // One row of 10: a seed at 3 (0.9), its neighbours 0.4 (above low 0.3, below the gate
        // 0.5) on 1–2 and 4–5, then 0.1 at 6, and 0.4 again at 7–8 with no seed of its own.
        let r = [0.0, 0.4, 0.4, 0.9, 0.4, 0.4, 0.1, 0.4, 0.4, 0.0];
        let grown = OutlierMap::with_hysteresis(&r, 10, 1, 0.5, 0.3).values();
        assert_eq!(
            grown,
            vec![0.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0]
        );
        assert_eq!(
            OutlierMap::with_hysteresis(&r, 10, 1, 0.5, 0.5),
            OutlierMap::new(&r, 10, 1, 0.5),
            "low = threshold: the plain gate"
        );
        // 4-connectivity: a column in a 3×3 map joins a seed below it, a diagonal does not.
        let r = [0.4, 0.0, 0.0, 0.4, 0.0, 0.4, 0.9, 0.0, 0.0];
        let grown = OutlierMap::with_hysteresis(&r, 3, 3, 0.5, 0.3).values();
        assert_eq!(grown, vec![1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0]);
    }

    #[test]
    fn the_threshold_is_the_maps_own_median_plus_its_mad() {
        // Static noise 0.01–0.03 on 70 % of the pixels, distractors at 0.5 on 30 %.
        let mut r: Vec<f32> = (0..70)
            .map(|i| 0.01 + 0.02 * (i % 3) as f32 / 2.0)
            .collect();
        r.extend([0.5f32; 30]);
        r.push(f32::NAN);
        // Median 0.03 (24 × 0.01, 23 × 0.02, 23 × 0.03, 30 × 0.5), MAD 0.02.
        let t = outlier_threshold(&r, 3.0);
        assert!((t - (0.03 + 3.0 * 1.4826 * 0.02)).abs() < 1e-6, "{t}");
        assert!(0.03 < t && t < 0.5, "static below, distractors above: {t}");
        // A brighter view: the same shape, doubled, gets a doubled threshold.
        let doubled: Vec<f32> = r.iter().map(|v| 2.0 * v).collect();
        assert!((outlier_threshold(&doubled, 3.0) - 2.0 * t).abs() < 1e-6);
        assert_eq!(outlier_threshold(&[f32::NAN], 3.0), 1.0);
    }

    #[test]
    fn bits_follow_the_threshold_and_nan_is_an_outlier() {
        let r = [0.0, 0.5, f32::NAN, 0.1, 0.3, 0.9];
        let m = OutlierMap::new(&r, 3, 2, 0.2);
        assert_eq!(m.values(), vec![0.0, 1.0, 1.0, 0.0, 1.0, 1.0]);
        assert_eq!((m.height, m.width), (2, 3));
    }

    #[test]
    fn maps_survive_the_checkpoint_form_exactly() {
        let a: Vec<f32> = (0..37).map(|i| ((i * 7) % 5) as f32 / 4.0).collect();
        let maps = OutlierMaps {
            maps: vec![
                Some(OutlierMap::new(&a, 37, 1, 0.4)),
                None,
                Some(OutlierMap::new(&[1.0; 40], 8, 5, 0.5)),
            ],
        };
        let (shapes, words) = maps.to_stored();
        assert_eq!(shapes, vec![Some([1, 37]), None, Some([5, 8])]);
        assert_eq!(OutlierMaps::from_stored(&shapes, &words).unwrap(), maps);
        let short = &words[..words.len() - 1];
        assert!(OutlierMaps::from_stored(&shapes, short).is_err());
        let mut bad = words.clone();
        bad[0] = 0.5;
        assert!(OutlierMaps::from_stored(&shapes, &bad).is_err());
    }
}
