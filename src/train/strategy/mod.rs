//! The methods as strategies. The trainer ([`super::trainer`]) runs render → loss → backward →
//! optimiser → density control and knows no method; what a method adds plugs in through
//! [`MethodStrategy`]'s hooks at fixed points of the step, and its state goes in and out
//! through the same trait (checkpoints, and the sizing's rewinds and shrink trials). A new
//! method is a new strategy, not edits across the loop.
//!
//! | method | strategy | density control ([`super::density_control`]) |
//! |---|---|---|
//! | `vanilla` | [`plain::PlainTargets`]: every pixel (the user's mask aside) | Inria |
//! | `mask` | [`mask::MaskStrategy`]: the mask MLP's loss mask | RobustSplat's delayed growth |
//! | `prisplat` | [`prisplat::PrisplatStrategy`]: the mask, then the harmonisation event and window | RobustSplat's |
//!
//! Hooks, in step order:
//! 1. [`MethodStrategy::target`], after the render: the method trains what it learns from the
//!    render (the mask MLP) and returns what the loss compares the render with, over which
//!    pixels, with which weight.
//! 2. [`MethodStrategy::observe`], after the step's one read-back, with its training MSE.
//! 3. [`MethodStrategy::after_update`], after the Gaussians' update and before density
//!    control: the harmonisation event.
//! 4. [`MethodStrategy::opacity_reset`], when density control resets opacities.
//!
//! Automatic sizing, which every method may use, hooks in at the same point as 3 and after
//! density control ([`super::sizing_step`]); it keeps and restores a method's state through
//! [`MethodStrategy::keep`] and [`MethodStrategy::restore`].

pub mod mask;
pub mod plain;
pub mod prisplat;

use super::checkpoint::{CheckpointReader, CheckpointWriter};
use super::config::TrainConfig;
use super::harmonize::HarmonizedView;
use super::params::GaussianParams;
use super::profile::StepProfile;
use super::stages::{Method, Stage};
use super::trainer::TrainView;
use anyhow::Result;
use burn::tensor::{Device, Tensor};
use std::any::Any;

pub use prisplat::EventOutcome;

/// What [`MethodStrategy::target`] sees of the step.
pub struct TargetInput<'a> {
    /// 1-based iteration of the step.
    pub iteration: usize,
    /// Its stage ([`super::stages::StagesConfig::stage_at`]).
    pub stage: Stage,
    /// Index of the step's training view.
    pub view_index: usize,
    /// The step's training view.
    pub view: &'a TrainView,
    /// `[H,W,3]` the step's render with exposure applied (differentiable: detach before use).
    pub render: &'a Tensor<3>,
    /// The step's stage timer.
    pub profile: &'a mut StepProfile,
    /// The training device.
    pub device: &'a Device,
}

/// What the step's photometric loss compares the render with.
pub struct StepTarget {
    /// `[H,W,3]` target image in [0,1].
    pub image: Tensor<3>,
    /// `[H,W]` in {0,1}: the pixels the loss counts (`None`: every pixel).
    pub pixels: Option<Tensor<2>>,
    /// Factor on the loss (1 but in the harmonisation window's ramp).
    pub weight: f32,
    /// The method's own loss this step, to be read back with the step's values (the mask
    /// MLP's, one element, on the mask's feature device; already backpropagated).
    pub own_loss: Option<Tensor<1>>,
}

/// What [`MethodStrategy::after_update`] sees of the trainer: the model after this step's
/// update, before its density control.
pub struct UpdateContext<'a> {
    /// 1-based iteration just completed.
    pub iteration: usize,
    /// The current Gaussians with their optimiser state (`.module()` for a render).
    pub params: &'a GaussianParams,
    /// Every training view (validation views included; indices match the data's).
    pub views: &'a [TrainView],
    /// The active SH degree.
    pub sh_degree: u32,
    /// Scene extent E (world units).
    pub extent: f32,
}

/// A method's own state, kept for a later [`MethodStrategy::restore`] (the sizing's rewinds and
/// shrink-trial branches). Tensors are shared with the live state until it replaces them.
pub type KeptMethodState = Box<dyn Any>;

/// What a method adds to the trainer's step (see the module docs for the hooks' order).
pub trait MethodStrategy {
    /// The method this strategy runs.
    fn method(&self) -> Method;

    /// The step's loss target for `input`'s view; trains what the method learns from the
    /// render.
    fn target(&mut self, input: TargetInput) -> StepTarget;

    /// The step's training MSE (render with exposure vs the photo, every pixel), after the
    /// read-back.
    fn observe(&mut self, _iteration: usize, _mse: f32) {}

    /// After the update, before density control: the method's events (`Ok(None)`: none ran).
    /// An error fails the step; the trainer then goes back to the state before it.
    fn after_update(&mut self, _context: UpdateContext) -> Result<Option<EventOutcome>> {
        Ok(None)
    }

    /// Whether [`Self::after_update`] may do fallible work after iteration `iteration` (the
    /// trainer keeps the step's starting state to fall back to).
    fn may_fail_after(&self, _iteration: usize) -> bool {
        false
    }

    /// Density control reset opacities after iteration `iteration`.
    fn opacity_reset(&mut self, _iteration: usize) {}

    /// Last iteration of the method's own stages (0: none); automatic sizing stops no earlier.
    fn stages_end(&self) -> usize {
        0
    }

    /// The pixels of training view `index` (`view`) the fit learns from now, `[H,W]` in
    /// {0,1} (`None`: every pixel): what the sizing scores renders on.
    fn fitted_pixels(&self, index: usize, view: &TrainView) -> Option<Tensor<2>>;

    /// The predicted static probability `m` and the loss mask, both `[H,W]`, of training view
    /// `index` (`None` without a mask).
    fn predicted_mask(&self, _index: usize, _view: &TrainView) -> Option<(Tensor<2>, Tensor<2>)> {
        None
    }

    /// The mask backbone's name, for reports (`None` without a mask).
    fn mask_backbone(&self) -> Option<&str> {
        None
    }

    /// The harmonised views, one entry per training view, once the event ran (`None` before
    /// it and for methods without one).
    fn harmonized(&self) -> Option<&[Option<HarmonizedView>]> {
        None
    }

    /// The method's state now.
    fn keep(&self) -> KeptMethodState;

    /// Puts back a state from [`Self::keep`] of this strategy.
    fn restore(&mut self, kept: KeptMethodState);

    /// Writes the method's state into a checkpoint.
    fn save(&self, _out: &mut CheckpointWriter) -> Result<()> {
        Ok(())
    }

    /// Reads the method's state from a checkpoint written by [`Self::save`] (errors name the
    /// file and the entry).
    fn load(&mut self, _checkpoint: &CheckpointReader) -> Result<()> {
        Ok(())
    }

    /// The strategy as [`Any`], for callers that need its own API (tests, tools).
    fn as_any(&self) -> &dyn Any;

    /// [`Self::as_any`], mutable.
    fn as_any_mut(&mut self) -> &mut dyn Any;
}

/// The strategy of `config`'s method for `views` (errors: the mask backbone's or the
/// harmonizer's weights cannot be read).
pub fn for_config(
    config: &TrainConfig,
    views: &[TrainView],
    device: &Device,
) -> Result<Box<dyn MethodStrategy>> {
    Ok(match config.stages.method {
        Method::Vanilla => Box::new(plain::PlainTargets),
        Method::Mask => Box::new(mask::MaskStrategy::new(config, views, device)?),
        Method::Prisplat => Box::new(prisplat::PrisplatStrategy::new(config, views, device)?),
    })
}
