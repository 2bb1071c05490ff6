//! Agreement of a predicted distractor mask with the ground truth: IoU, precision and recall of
//! the **distractor** class, accumulated over all pixels of all views (micro average).

use serde::{Deserialize, Serialize};

/// Pixel counts of the distractor class.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct MaskCounts {
    /// Predicted distractor and truly distractor.
    pub true_positive: u64,
    /// Predicted distractor, truly static.
    pub false_positive: u64,
    /// Predicted static, truly distractor.
    pub false_negative: u64,
}

/// The scores written to `metrics.json` as `"mask"`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MaskScores {
    /// |P ∩ T| / |P ∪ T| (0 when both are empty... and when nothing is predicted).
    pub iou: f64,
    /// |P ∩ T| / |P| (0 when nothing is predicted).
    pub precision: f64,
    /// |P ∩ T| / |T|.
    pub recall: f64,
}

impl MaskCounts {
    /// Adds one view: `predicted_static` and `truth_distractor` are `[H·W]` maps; a pixel is
    /// predicted distractor where `predicted_static < 0.5`, truly distractor where
    /// `truth_distractor > 0.5`.
    pub fn add(&mut self, predicted_static: &[f32], truth_distractor: &[f32]) {
        assert_eq!(predicted_static.len(), truth_distractor.len(), "mask sizes");
        for (&s, &t) in predicted_static.iter().zip(truth_distractor) {
            match (s < 0.5, t > 0.5) {
                (true, true) => self.true_positive += 1,
                (true, false) => self.false_positive += 1,
                (false, true) => self.false_negative += 1,
                (false, false) => {}
            }
        }
    }

    /// IoU, precision and recall.
    pub fn scores(&self) -> MaskScores {
        let ratio = |a: u64, b: u64| if b == 0 { 0.0 } else { a as f64 / b as f64 };
        let tp = self.true_positive;
        MaskScores {
            iou: ratio(tp, tp + self.false_positive + self.false_negative),
            precision: ratio(tp, tp + self.false_positive),
            recall: ratio(tp, tp + self.false_negative),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scores_of_a_hand_made_case() {
        let mut c = MaskCounts::default();
        // predicted distractor at 0,1; truth at 1,2.
        c.add(&[0.0, 0.0, 1.0, 1.0], &[0.0, 1.0, 1.0, 0.0]);
        let s = c.scores();
        assert!((s.iou - 1.0 / 3.0).abs() < 1e-12);
        assert!((s.precision - 0.5).abs() < 1e-12);
        assert!((s.recall - 0.5).abs() < 1e-12);
        let none = MaskCounts::default().scores();
        assert_eq!((none.iou, none.precision, none.recall), (0.0, 0.0, 0.0));
    }
}
