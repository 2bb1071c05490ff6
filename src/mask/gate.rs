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
        assert_eq!(residuals.len(), width * height, "a [h][w] residual map");
        let mut words = vec![0u16; (width * height).div_ceil(BITS_PER_WORD)];
        for (i, &r) in residuals.iter().enumerate() {
            // NaN counts as unexplained: a broken render explains nothing.
            if r > threshold || r.is_nan() {
                words[i / BITS_PER_WORD] |= 1 << (i % BITS_PER_WORD);
            }
        }
        Self {
            height,
            width,
            words,
        }
    }

    /// The map closed by a `side × side` square (dilation, then erosion; `side` odd, 1 =
    /// unchanged): gaps narrower than `side` between outliers close, isolated outliers keep
    /// their size. A distractor the fit has partly reconstructed in its own view leaves its
    /// textured or edge pixels above the gate and its flat inside below it; closing returns
    /// that inside to the map. Outside the image counts as not outlier (an unbounded plane),
    /// so closing only ever adds outliers.
    pub fn closed(&self, side: usize) -> Self {
        if side <= 1 {
            return self.clone();
        }
        // On a canvas padded by the radius (false there, as on an unbounded plane), so that
        // neither the border nor a blob touching it changes what closing does.
        let r = side / 2;
        let (pw, ph) = (self.width + 2 * r, self.height + 2 * r);
        let mut padded = vec![false; pw * ph];
        for (i, v) in self.values().iter().enumerate() {
            padded[(i / self.width + r) * pw + i % self.width + r] = *v > 0.5;
        }
        let dilated = box_filter(&padded, pw, ph, r, true);
        let eroded = box_filter(&dilated, pw, ph, r, false);
        let closed: Vec<bool> = (0..self.height * self.width)
            .map(|i| eroded[(i / self.width + r) * pw + i % self.width + r])
            .collect();
        let mut words = vec![0u16; self.words.len()];
        for (i, _) in closed.iter().enumerate().filter(|(_, b)| **b) {
            words[i / BITS_PER_WORD] |= 1 << (i % BITS_PER_WORD);
        }
        Self {
            height: self.height,
            width: self.width,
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

/// Binary dilation (`any`) or erosion (not `any`) of a `[h][w]` map by a square of half-side
/// `radius`, separably: rows, then columns; windows are cut at the map's edge.
fn box_filter(bits: &[bool], width: usize, height: usize, radius: usize, any: bool) -> Vec<bool> {
    let pass = |src: &[bool], len: usize, lines: usize, at: &dyn Fn(usize, usize) -> usize| {
        let mut out = vec![false; src.len()];
        for line in 0..lines {
            for i in 0..len {
                let (lo, hi) = (i.saturating_sub(radius), (i + radius).min(len - 1));
                let mut window = (lo..=hi).map(|j| src[at(line, j)]);
                out[at(line, i)] = if any {
                    window.any(|b| b)
                } else {
                    window.all(|b| b)
                };
            }
        }
        out
    };
    let rows = pass(bits, width, height, &|y, x| y * width + x);
    pass(&rows, height, width, &|x, y| y * width + x)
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
    fn closing_fills_gaps_inside_a_blob_and_keeps_isolated_outliers() {
        // 12×9: a ring of outliers around a 3×3 hole, and a diagonal pair in the far corner.
        let (w, h) = (12, 9);
        let mut r = vec![0.0f32; w * h];
        for y in 1..6 {
            for x in 1..6 {
                let inside = (2..5).contains(&x) && (2..5).contains(&y);
                if !inside {
                    r[y * w + x] = 1.0;
                }
            }
        }
        r[7 * w + 10] = 1.0;
        r[8 * w + 11] = 1.0;
        let map = OutlierMap::new(&r, w, h, 0.5);
        let closed = map.closed(5).values();
        for y in 1..6 {
            for x in 1..6 {
                assert_eq!(closed[y * w + x], 1.0, "({x}, {y}) closed");
            }
        }
        assert_eq!(closed[7 * w + 10], 1.0, "the isolated outliers stay …");
        assert_eq!(closed[8 * w + 11], 1.0, "… in the corner too");
        let set = closed.iter().filter(|&&v| v > 0.5).count();
        assert_eq!(set, 27, "the 5×5 blob and the pair, nothing else");
        assert_eq!(map.closed(1), map);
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
