//! `SsimBackend` for `Autodiff<B>`: the forward is recorded with a hand-written backward
//! (gradient w.r.t. the first image).

use super::{SsimBackend, SsimShape};
use burn::backend::AutodiffBackend;
use burn::backend::autodiff::Autodiff;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::tensor::FloatTensor;

/// What the backward needs: both images, the window and the packed forward.
#[derive(Debug, Clone)]
struct SsimState<B: SsimBackend> {
    a: FloatTensor<B>,
    b: FloatTensor<B>,
    window: FloatTensor<B>,
    packed: FloatTensor<B>,
    shape: SsimShape,
}

/// Backward node; parent: the first image.
#[derive(Debug)]
struct SsimBackward;

impl<B: SsimBackend> Backward<B, 1> for SsimBackward {
    type State = SsimState<B>;

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [parent] = ops.parents;
        let v_packed = grads.consume::<B>(&ops.node);
        let s = ops.state;
        let v_a = B::ssim_backward(s.a, s.b, s.window, s.packed, v_packed, s.shape);
        if let Some(node) = parent {
            grads.register::<B>(node.id, v_a);
        }
    }
}

impl<B: SsimBackend, C: CheckpointStrategy> SsimBackend for Autodiff<B, C> {
    fn ssim_forward(
        a: FloatTensor<Self>,
        b: FloatTensor<Self>,
        window: FloatTensor<Self>,
        shape: SsimShape,
    ) -> FloatTensor<Self> {
        let nodes = [a.node()];
        let a = a.into_primitive();
        let b = Self::inner(b);
        let window = Self::inner(window);
        let packed = B::ssim_forward(a.clone(), b.clone(), window.clone(), shape);
        match SsimBackward.prepare::<C>(nodes).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let state = SsimState {
                    a,
                    b,
                    window,
                    packed: packed.clone(),
                    shape,
                };
                prep.finish(state, packed)
            }
            OpsKind::UnTracked(prep) => prep.finish(packed),
        }
    }

    fn ssim_backward(
        a: FloatTensor<Self>,
        b: FloatTensor<Self>,
        window: FloatTensor<Self>,
        packed: FloatTensor<Self>,
        v_packed: FloatTensor<Self>,
        shape: SsimShape,
    ) -> FloatTensor<Self> {
        // Second-order gradients are not supported: recorded as a constant.
        Self::from_inner(B::ssim_backward(
            Self::inner(a),
            Self::inner(b),
            Self::inner(window),
            Self::inner(packed),
            Self::inner(v_packed),
            shape,
        ))
    }
}
