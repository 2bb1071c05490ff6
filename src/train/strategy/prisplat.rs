//! `prisplat`: the mask strategy, then at `stages.harmonize_at` the harmonisation event —
//! every view's loss mask frozen as `S^{10k}`, supports selected from the current Gaussians,
//! the harmonizer's fill Ĥ — and the window that supervises with Ĥ (docs/method.md §5).

use super::mask::MaskStrategy;
use super::{KeptMethodState, MethodStrategy, StepTarget, TargetInput, UpdateContext};
use crate::train::checkpoint::{CheckpointReader, CheckpointWriter};
use crate::train::config::TrainConfig;
use crate::train::harmonize::{
    self, EventSummary, EventView, HarmonizeConfig, HarmonizedView, HarmonizerRunner,
    harmonize_views,
};
use crate::train::stages::{Method, Stage};
use crate::train::trainer::TrainView;
use anyhow::{Result, ensure};
use burn::tensor::{Device, Tensor};
use std::any::Any;

/// What the harmonisation event did (reported in [`crate::train::StepResult::event`]).
#[derive(Clone, Debug, PartialEq)]
pub struct EventOutcome {
    /// Training views harmonised.
    pub harmonized: usize,
    /// Why the others were not, and what the event left out.
    pub summary: EventSummary,
    /// Wall time of the event, seconds.
    pub seconds: f64,
}

/// The mask, the harmonizer and the harmonised views.
pub struct PrisplatStrategy {
    /// The mask strategy underneath (its MLP stops learning from a view once it is harmonised).
    pub masked: MaskStrategy,
    /// The loaded harmonizer.
    runner: HarmonizerRunner,
    /// `[harmonize]`.
    config: HarmonizeConfig,
    /// The event's iteration (`stages.harmonize_at`).
    harmonize_at: usize,
    /// Last iteration of the harmonised window (`stages.harmonize_end`).
    harmonize_end: usize,
    /// One entry per training view once the event ran (`None` before it).
    harmonized: Option<Vec<Option<HarmonizedView>>>,
    /// Seed of the event's random choices (`schedule.seed`).
    seed: u64,
}

/// What [`PrisplatStrategy::keep`] keeps.
type KeptPrisplat = (KeptMethodState, Option<Vec<Option<HarmonizedView>>>);

impl PrisplatStrategy {
    /// The mask strategy for `views` and the harmonizer of `config.harmonize` (errors:
    /// unreadable weights).
    pub fn new(config: &TrainConfig, views: &[TrainView], device: &Device) -> Result<Self> {
        Ok(Self {
            masked: MaskStrategy::new(config, views, device)?,
            runner: HarmonizerRunner::load(&config.harmonize, device)?,
            config: config.harmonize.clone(),
            harmonize_at: config.stages.harmonize_at,
            harmonize_end: config.stages.harmonize_end,
            harmonized: None,
            seed: config.schedule.seed,
        })
    }

    /// The harmonised view `index`, if the event harmonised it.
    fn harmonized_view(&self, index: usize) -> Option<&HarmonizedView> {
        self.harmonized.as_ref().and_then(|all| all[index].as_ref())
    }

    /// `loss_mask` (`[H,W]`) of view `index`; for a harmonised view times the MLP region frozen
    /// at the event (after the window the loss mask is `S'·S^{10k}`, docs/method.md §5) under the
    /// view's live residual gate (identity without the gate); then without the user's ignored
    /// pixels: gating may return explained pixels, never the user's ignored ones.
    fn with_frozen_mask(&self, index: usize, view: &TrainView, loss_mask: Tensor<2>) -> Tensor<2> {
        let mask = match self.harmonized_view(index) {
            Some(h) => self
                .masked
                .mask
                .gated(index, loss_mask * h.frozen_mask.clone()),
            None => loss_mask,
        };
        view.masked_by_user(mask)
    }

    /// Installs harmonised views (from the event or a checkpoint): the mask's cached features
    /// of each harmonised view become those of its Ĥ.
    pub fn set_harmonized(&mut self, views: Vec<Option<HarmonizedView>>) {
        for (i, h) in views.iter().enumerate() {
            if let Some(h) = h {
                self.masked.mask.replace_features(i, &h.image);
            }
        }
        self.harmonized = Some(views);
    }

    /// Whether the event is due after iteration `iteration`: `stages.harmonize_at` iterations
    /// done, not yet run. The step runs it then, before that step's density control.
    pub fn due_at(&self, iteration: usize) -> bool {
        self.harmonized.is_none() && iteration >= self.harmonize_at
    }

    /// Number of harmonised training views (0 before the event).
    pub fn harmonized_count(&self) -> usize {
        self.harmonized
            .as_ref()
            .map_or(0, |all| all.iter().flatten().count())
    }

    /// The harmonisation event (once): freezes every view's MLP region S^{10k} (the loss mask
    /// without the residual gate, which stays live after the event), selects
    /// supports from `context`'s Gaussians, runs the harmonizer and keeps Ĥ for the views that
    /// pass; their cached mask features become Ĥ's and the residual histogram is reset.
    /// Returns the number of harmonised views and why the others were not.
    pub fn harmonize(&mut self, context: &UpdateContext) -> Result<(usize, EventSummary)> {
        let views: Vec<EventView> = context
            .views
            .iter()
            .enumerate()
            .map(|(i, v)| EventView {
                name: &v.name,
                camera: &v.camera,
                image: v.image(),
                // The MLP's region, not the gated mask: the fill covers every pixel the MLP
                // doubts (the prior is the render where the scene is static), and after the
                // event the gate stays live on the frozen region (`with_frozen_mask`). The
                // user's ignored pixels are filled like distractors.
                static_mask: v.masked_by_user(self.masked.region(i, v)),
            })
            .collect();
        let (result, skipped) = harmonize_views(
            &self.runner,
            &context.params.module(),
            &views,
            context.sh_degree,
            context.extent,
            &self.config,
            self.seed,
        )?;
        self.set_harmonized(result);
        self.masked.mask.reset_histogram();
        Ok((self.harmonized_count(), skipped))
    }
}

impl MethodStrategy for PrisplatStrategy {
    fn method(&self) -> Method {
        Method::Prisplat
    }

    fn target(&mut self, mut input: TargetInput) -> StepTarget {
        let it = input.iteration;
        // Harmonised views (docs/method.md §5): Ĥ under the MLP's mask of Ĥ with a ramped weight
        // in the window, then the real image under S'·S^{10k}; the MLP no longer learns from them.
        let harmonized = self.harmonized_view(input.view_index).cloned();
        let (loss_mask, own_loss) = self.masked.step_mask(&mut input, harmonized.is_none());
        let view = input.view;
        let (image, pixels, weight) = match (&harmonized, input.stage, loss_mask) {
            (Some(h), Stage::Harmonized, Some(s)) => (
                h.image.clone(),
                // Pixels the geometry could not fill are left out (`HarmonizedView::fill`).
                Some(match &h.fill {
                    Some(fill) => s * fill.clone(),
                    None => s,
                }),
                harmonize::loss_weight(it, self.harmonize_at, self.config.warmup),
            ),
            (Some(_), Stage::Refinement, Some(s)) => (
                view.image(),
                Some(self.with_frozen_mask(input.view_index, view, s)),
                1.0,
            ),
            (_, _, s) => (view.image(), view.and_user_mask(s), 1.0),
        };
        StepTarget {
            image,
            pixels,
            weight,
            own_loss,
        }
    }

    fn observe(&mut self, iteration: usize, mse: f32) {
        self.masked.observe(iteration, mse);
    }

    /// The event sees the model after this step's update and before its density control:
    /// when an opacity reset falls on `harmonize_at` (bench.toml: `reset_start` 500), an event
    /// after it rendered a transparent scene — blurred depths, dark renders, Ĥ at 15 dB inside
    /// the masks (docs/history/notebook-2026-12.md#event-after-reset).
    fn after_update(&mut self, context: UpdateContext) -> Result<Option<EventOutcome>> {
        if !self.due_at(context.iteration) {
            return Ok(None);
        }
        let started = std::time::Instant::now();
        let (harmonized, summary) = self.harmonize(&context)?;
        Ok(Some(EventOutcome {
            harmonized,
            summary,
            seconds: started.elapsed().as_secs_f64(),
        }))
    }

    fn may_fail_after(&self, iteration: usize) -> bool {
        self.due_at(iteration)
    }

    fn opacity_reset(&mut self, iteration: usize) {
        self.masked.opacity_reset(iteration);
    }

    fn stages_end(&self) -> usize {
        self.harmonize_end
    }

    fn fitted_pixels(&self, index: usize, view: &TrainView) -> Option<Tensor<2>> {
        Some(self.with_frozen_mask(index, view, self.masked.loss_mask(index, view)))
    }

    fn predicted_mask(&self, index: usize, view: &TrainView) -> Option<(Tensor<2>, Tensor<2>)> {
        let (probability, loss_mask) = self.masked.probability_and_mask(index, view);
        Some((probability, self.with_frozen_mask(index, view, loss_mask)))
    }

    fn mask_backbone(&self) -> Option<&str> {
        self.masked.mask_backbone()
    }

    fn harmonized(&self) -> Option<&[Option<HarmonizedView>]> {
        self.harmonized.as_deref()
    }

    fn keep(&self) -> KeptMethodState {
        let kept: KeptPrisplat = (self.masked.keep(), self.harmonized.clone());
        Box::new(kept)
    }

    /// Puts back the mask's state and the harmonised views as they were; the mask's cached
    /// features are left as they are.
    fn restore(&mut self, kept: KeptMethodState) {
        let (mask, harmonized) = *kept
            .downcast::<KeptPrisplat>()
            .expect("a state kept by the prisplat strategy");
        self.masked.restore(mask);
        self.harmonized = harmonized;
    }

    fn save(&self, out: &mut CheckpointWriter) -> Result<()> {
        self.masked.save(out)?;
        let Some(all) = &self.harmonized else {
            return Ok(());
        };
        // Supports per view (null = not harmonised); Ĥ and S^{10k} as tensors.
        let supports: Vec<Option<&Vec<usize>>> = all
            .iter()
            .map(|h| h.as_ref().map(|h| &h.supports))
            .collect();
        out.meta(
            "harmonized",
            serde_json::to_string(&supports).expect("indices serialise"),
        );
        for (i, h) in all.iter().enumerate() {
            if let Some(h) = h {
                out.tensor(&format!("harmonized.{i}.image"), &h.image)?;
                out.tensor(&format!("harmonized.{i}.mask"), &h.frozen_mask)?;
                if let Some(fill) = &h.fill {
                    out.tensor(&format!("harmonized.{i}.fill"), fill)?;
                }
            }
        }
        Ok(())
    }

    fn load(&mut self, checkpoint: &CheckpointReader) -> Result<()> {
        self.masked.load(checkpoint)?;
        let Some(supports) = checkpoint.meta_json::<Vec<Option<Vec<usize>>>>("harmonized")? else {
            return Ok(());
        };
        let path = checkpoint.path().display();
        let count = self.masked.mask.view_count();
        ensure!(
            supports.len() == count,
            "{path}: `harmonized` lists {} views, this run has {count}",
            supports.len(),
        );
        let device = self.masked.mask.train_device().clone();
        let mut views = Vec::with_capacity(supports.len());
        for (i, s) in supports.into_iter().enumerate() {
            views.push(match s {
                None => None,
                Some(supports) => {
                    let key = |part: &str| format!("harmonized.{i}.{part}");
                    let fill = checkpoint
                        .has(&key("fill"))
                        .then(|| checkpoint.tensor::<2>(&key("fill"), &device))
                        .transpose()?;
                    Some(HarmonizedView {
                        image: checkpoint.tensor::<3>(&key("image"), &device)?,
                        frozen_mask: checkpoint.tensor::<2>(&key("mask"), &device)?,
                        supports,
                        fill,
                        panel: None,
                        prior: None,
                    })
                }
            });
        }
        self.set_harmonized(views);
        Ok(())
    }

    fn as_any(&self) -> &dyn Any {
        self
    }

    fn as_any_mut(&mut self) -> &mut dyn Any {
        self
    }
}
