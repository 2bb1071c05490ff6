//! `mask` (RobustSplat-style, Table 2 row a): the mask MLP learns from each step's residuals
//! and its loss mask `S'` hides the distractors from the Gaussians' loss (docs/method.md §3).

use super::{KeptMethodState, MethodStrategy, StepTarget, TargetInput};
use crate::mask::gate::{OutlierMaps, StoredShape};
use crate::mask::mlp::MaskMlpParams;
use crate::mask::reset_recovery::{RecoveryRule, ResetRecovery};
use crate::mask::residual::ResidualHistogram;
use crate::mask::{DistractorMask, Supervision};
use crate::train::checkpoint::{CheckpointReader, CheckpointWriter};
use crate::train::config::TrainConfig;
use crate::train::stages::{Method, Stage};
use crate::train::trainer::TrainView;
use anyhow::{Result, ensure};
use burn::tensor::{Device, Tensor};
use std::any::Any;

/// When the mask MLP learns (from `[stages]` and `[densify]`).
#[derive(Clone, Debug)]
pub struct MaskSchedule {
    /// First iteration of masked fitting and MLP training (`stages.mask_start`).
    pub mask_start: usize,
    /// Coarse → fine supervision switch (`stages.bootstrap`).
    pub bootstrap: usize,
    /// Decay constant of the MLP's "static" prior, iterations (`stages.prior_decay`).
    pub prior_decay: f32,
    /// The pause after each opacity reset ([`ResetRecovery`]).
    pub recovery: RecoveryRule,
}

impl MaskSchedule {
    /// The schedule of `config`.
    pub fn of(config: &TrainConfig) -> Self {
        let s = &config.stages;
        Self {
            mask_start: s.mask_start,
            bootstrap: s.bootstrap,
            prior_decay: s.prior_decay,
            recovery: RecoveryRule {
                min_pause: s.mlp_pause_after_reset,
                max_pause: config.densify.opacity_reset_interval,
                tolerance: f64::from(s.mlp_resume_tolerance),
            },
        }
    }
}

/// Checkpoint metadata key of the residual gate's map shapes (JSON, one entry per view).
const OUTLIER_SHAPES: &str = "mask.outlier_shapes";
/// Checkpoint tensor of the residual gate's packed maps (`mask::gate::OutlierMaps::to_stored`).
const OUTLIER_WORDS: &str = "mask.outlier_words";

/// The mask MLP and its schedule.
pub struct MaskStrategy {
    /// Backbone, cached features, MLP, histogram and reset gate.
    pub mask: DistractorMask,
    /// When it learns.
    pub schedule: MaskSchedule,
}

/// What [`MaskStrategy::keep`] keeps: the MLP with its Adam state, the residual histogram, the
/// reset gate and the residual gate's maps (the cached features are a function of the views).
type KeptMask = (MaskMlpParams, ResidualHistogram, ResetRecovery, OutlierMaps);

impl MaskStrategy {
    /// Loads the mask backbone and caches the features of `views`' images (errors: unreadable
    /// backbone weights).
    pub fn new(config: &TrainConfig, views: &[TrainView], device: &Device) -> Result<Self> {
        let images: Vec<_> = views.iter().map(|v| v.image()).collect();
        Ok(Self {
            mask: DistractorMask::new(&config.mask, &images, config.schedule.seed, device)?,
            schedule: MaskSchedule::of(config),
        })
    }

    /// Whether the MLP is trained at `it`: from `mask_start` on, except while the renders
    /// recover from an opacity reset (`mask::reset_recovery`: at least `mlp_pause_after_reset`
    /// steps, then until the training MSE is back to its level before the reset). The
    /// reference code pauses a fixed count after its regular resets; here every reset pauses
    /// it, extra ones included, because a reset's dark renders would otherwise teach the MLP
    /// that everything is a distractor.
    pub fn trains_at(&self, it: usize) -> bool {
        it >= self.schedule.mask_start && self.mask.recovery.recovered()
    }

    /// The step's loss mask `S'` `[H,W]` (`None` in the warm-up), with the MLP trained on
    /// this step's render first when `learn` and [`Self::trains_at`]; and the MLP's loss when
    /// it was.
    pub fn step_mask(
        &mut self,
        input: &mut TargetInput,
        learn: bool,
    ) -> (Option<Tensor<2>>, Option<Tensor<1>>) {
        let it = input.iteration;
        let masked = input.stage != Stage::Warmup;
        let supervision = if it > self.schedule.bootstrap {
            Supervision::Fine
        } else {
            Supervision::Coarse
        };
        let loss = (masked && learn && self.trains_at(it)).then(|| {
            self.mask.supervision_loss(
                input.view_index,
                input.render.clone().detach().inner(),
                input.view.image(),
                it,
                self.schedule.prior_decay,
                supervision,
            )
        });
        // Views the MLP no longer learns from (harmonised ones) keep a live residual gate.
        if masked && !learn && self.trains_at(it) {
            self.mask.update_gate(
                input.view_index,
                input.render.clone().detach().inner(),
                input.view.image(),
                supervision,
            );
        }
        // The MLP's loss is its own graph on the mask's feature device (docs/method.md §3: it
        // sees only the detached render): backward and step it here.
        let own_loss = loss.as_ref().map(|m| {
            let grads = m.total.backward();
            self.mask.step(&m.leaves, &grads);
            m.total.clone().inner()
        });
        input
            .profile
            .mark("mask: loss, backward, Adam", input.device);
        // From the MLP pass the supervision already made, else one pass without gradients.
        let c = &input.view.camera;
        let loss_mask = match (masked, &loss) {
            (true, Some(m)) => Some(
                self.mask
                    .loss_mask_of(input.view_index, m.probability.clone().detach().inner()),
            ),
            (true, None) => Some(self.mask.loss_mask(
                input.view_index,
                c.height as usize,
                c.width as usize,
            )),
            _ => None,
        };
        input.profile.mark("mask: loss mask", input.device);
        (loss_mask, own_loss)
    }

    /// The loss mask `S'` of training view `index` now (no gradients), `[H,W]`.
    pub fn loss_mask(&self, index: usize, view: &TrainView) -> Tensor<2> {
        let c = &view.camera;
        self.mask
            .loss_mask(index, c.height as usize, c.width as usize)
    }

    /// The MLP's static region of training view `index` now, without the residual gate
    /// (`erode(m > threshold)`, `[H,W]`, training device): what the harmonisation event freezes.
    pub fn region(&self, index: usize, view: &TrainView) -> Tensor<2> {
        let c = &view.camera;
        self.mask.region(index, c.height as usize, c.width as usize)
    }

    /// The static probability `m` and loss mask `S'` of view `index`, both `[H,W]`.
    pub fn probability_and_mask(&self, index: usize, view: &TrainView) -> (Tensor<2>, Tensor<2>) {
        let c = &view.camera;
        let probability = self
            .mask
            .probability(index, c.height as usize, c.width as usize);
        let loss_mask = self.mask.loss_mask_of(index, probability.clone());
        (probability, loss_mask)
    }
}

impl MethodStrategy for MaskStrategy {
    fn method(&self) -> Method {
        Method::Mask
    }

    fn target(&mut self, mut input: TargetInput) -> StepTarget {
        let (loss_mask, own_loss) = self.step_mask(&mut input, true);
        StepTarget {
            image: input.view.image(),
            pixels: input.view.and_user_mask(loss_mask),
            weight: 1.0,
            own_loss,
        }
    }

    fn observe(&mut self, iteration: usize, mse: f32) {
        let rule = self.schedule.recovery;
        self.mask.recovery.observe(iteration, mse, &rule);
    }

    fn opacity_reset(&mut self, iteration: usize) {
        self.mask.recovery.reset(iteration);
    }

    fn fitted_pixels(&self, index: usize, view: &TrainView) -> Option<Tensor<2>> {
        Some(view.masked_by_user(self.loss_mask(index, view)))
    }

    fn predicted_mask(&self, index: usize, view: &TrainView) -> Option<(Tensor<2>, Tensor<2>)> {
        let (probability, loss_mask) = self.probability_and_mask(index, view);
        Some((probability, view.masked_by_user(loss_mask)))
    }

    fn mask_backbone(&self) -> Option<&str> {
        Some(&self.mask.backbone_name)
    }

    fn keep(&self) -> KeptMethodState {
        let m = &self.mask;
        let kept: KeptMask = (
            m.mlp.clone(),
            m.histogram.clone(),
            m.recovery.clone(),
            m.outliers.clone(),
        );
        Box::new(kept)
    }

    fn restore(&mut self, kept: KeptMethodState) {
        let (mlp, histogram, recovery, outliers) = *kept
            .downcast::<KeptMask>()
            .expect("a state kept by the mask strategy");
        self.mask.mlp = mlp;
        self.mask.histogram = histogram;
        self.mask.recovery = recovery;
        self.mask.outliers = outliers;
    }

    fn save(&self, out: &mut CheckpointWriter) -> Result<()> {
        let mlp = &self.mask.mlp;
        out.param("mask.hidden_weight", &mlp.hidden_weight)?;
        out.param("mask.hidden_bias", &mlp.hidden_bias)?;
        out.param("mask.output_weight", &mlp.output_weight)?;
        out.param("mask.output_bias", &mlp.output_bias)?;
        // f64 bins as JSON metadata: exact, so a resumed run repeats the uninterrupted one.
        out.meta(
            "mask.histogram",
            serde_json::to_string(&self.mask.histogram.bins).expect("numbers serialise"),
        );
        out.meta(
            "mask.reset_recovery",
            serde_json::to_string(&self.mask.recovery).expect("the gate's state serialises"),
        );
        let (shapes, words) = self.mask.outliers.to_stored();
        out.meta(
            OUTLIER_SHAPES,
            serde_json::to_string(&shapes).expect("shapes serialise"),
        );
        if !words.is_empty() {
            out.values(OUTLIER_WORDS, words);
        }
        Ok(())
    }

    fn load(&mut self, checkpoint: &CheckpointReader) -> Result<()> {
        let mask = &mut self.mask;
        // The MLP lives on the mask's feature device (the CPU tensor backend beside lavapipe).
        let fd = mask.feature_device.clone();
        let mlp = &mut mask.mlp;
        mlp.hidden_weight = checkpoint.param_like("mask.hidden_weight", &mlp.hidden_weight, &fd)?;
        mlp.hidden_bias = checkpoint.param_like("mask.hidden_bias", &mlp.hidden_bias, &fd)?;
        mlp.output_weight = checkpoint.param_like("mask.output_weight", &mlp.output_weight, &fd)?;
        mlp.output_bias = checkpoint.param_like("mask.output_bias", &mlp.output_bias, &fd)?;
        let path = checkpoint.path().display();
        let bins: Vec<f64> = checkpoint
            .meta_json("mask.histogram")?
            .ok_or_else(|| anyhow::anyhow!("{path}: `mask.histogram` is missing or invalid"))?;
        ensure!(
            bins.len() == mask.histogram.bins.len(),
            "{path}: `mask.histogram` has {} bins, the config asks for {}",
            bins.len(),
            mask.histogram.bins.len()
        );
        mask.histogram.bins = bins;
        // Absent in checkpoints from before the gate: not recovering from a reset.
        if let Some(recovery) = checkpoint.meta_json("mask.reset_recovery")? {
            mask.recovery = recovery;
        }
        // Absent in checkpoints from before the residual gate: no view has a map yet.
        if let Some(shapes) = checkpoint.meta_json::<Vec<StoredShape>>(OUTLIER_SHAPES)? {
            ensure!(
                shapes.len() == mask.view_count(),
                "{path}: `{OUTLIER_SHAPES}` lists {} views, the run has {}",
                shapes.len(),
                mask.view_count()
            );
            let words = if checkpoint.has(OUTLIER_WORDS) {
                checkpoint.values(OUTLIER_WORDS)?
            } else {
                &[]
            };
            mask.outliers = OutlierMaps::from_stored(&shapes, words)
                .map_err(|e| anyhow::anyhow!("{path}: `{OUTLIER_WORDS}`: {e}"))?;
        }
        Ok(())
    }

    fn as_any(&self) -> &dyn Any {
        self
    }

    fn as_any_mut(&mut self) -> &mut dyn Any {
        self
    }
}
