//! `vanilla`: the photo is the target over every pixel the user's mask leaves in.

use super::{KeptMethodState, MethodStrategy, StepTarget, TargetInput};
use crate::train::stages::Method;
use crate::train::trainer::TrainView;
use burn::tensor::Tensor;
use std::any::Any;

/// Plain 3DGS supervision: no mask of its own, nothing learnt besides the Gaussians.
pub struct PlainTargets;

impl MethodStrategy for PlainTargets {
    fn method(&self) -> Method {
        Method::Vanilla
    }

    fn target(&mut self, input: TargetInput) -> StepTarget {
        StepTarget {
            image: input.view.image(),
            pixels: input.view.and_user_mask(None),
            weight: 1.0,
            own_loss: None,
        }
    }

    fn fitted_pixels(&self, _index: usize, view: &TrainView) -> Option<Tensor<2>> {
        view.and_user_mask(None)
    }

    fn keep(&self) -> KeptMethodState {
        Box::new(())
    }

    fn restore(&mut self, _kept: KeptMethodState) {}

    fn as_any(&self) -> &dyn Any {
        self
    }

    fn as_any_mut(&mut self) -> &mut dyn Any {
        self
    }
}
