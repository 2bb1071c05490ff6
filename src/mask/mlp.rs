//! The per-pixel mask MLP of RobustSplat: `Linear(C,16) → ReLU → Linear(16,1) → sigmoid`
//! (docs/method.md §3; 6 177 parameters for DINOv2's C = 384, 2 081 for MobileNetV2's 128).
//! Output `m(p) ∈ (0,1)`, 1 = static.
//!
//! [`MaskMlp`] is the burn Module (architecture and forward). Training keeps the four tensors
//! with their own Adam moments in [`MaskMlpParams`] (as the Gaussians do), so a checkpoint holds
//! the exact optimiser state and a resumed run repeats the uninterrupted one.

use crate::optim::ParamTensor;
use burn::module::{Module, Param, ParamId};
use burn::optim::Adam;
use burn::tensor::activation::{relu, sigmoid};
use burn::tensor::{Device, Tensor, TensorData};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// The mask MLP as a burn Module.
#[derive(Module, Debug)]
pub struct MaskMlp {
    /// `[C, hidden]` first layer weights (burn's `[in, out]` layout).
    pub hidden_weight: Param<Tensor<2>>,
    /// `[hidden]` first layer bias.
    pub hidden_bias: Param<Tensor<1>>,
    /// `[hidden, 1]` output weights.
    pub output_weight: Param<Tensor<2>>,
    /// `[1]` output bias.
    pub output_bias: Param<Tensor<1>>,
}

impl MaskMlp {
    /// `features` `[P, C]` (one row per pixel) → static probability `[P]`.
    pub fn forward(&self, features: Tensor<2>) -> Tensor<1> {
        let hidden = relu(
            features.matmul(self.hidden_weight.val())
                + self.hidden_bias.val().unsqueeze_dim::<2>(0),
        );
        let logit =
            hidden.matmul(self.output_weight.val()) + self.output_bias.val().unsqueeze_dim::<2>(0);
        sigmoid(logit).squeeze_dim::<1>(1)
    }

    /// Static probability `[H,W]` of every pixel from features on a coarse grid `[C,g,g']`
    /// that are bilinearly upsampled to `[H,W]` (half-pixel centres) — the same as
    /// [`Self::forward`] on the upsampled `[H·W, C]` features, computed in the other order:
    /// upsampling is linear and its weights sum to 1, so it commutes with the first layer
    /// (`up(F)·W₁ = up(F·W₁)`), and only the `hidden` pre-activations (16 channels, not
    /// `C` = 128) are upsampled. This took the mask method's per-step loss mask from 0.33 s to
    /// 0.014 s at 160×120 (docs/history/notebook-2026-12.md#speed-of-the-mask-method).
    pub fn forward_grid(&self, features: Tensor<3>, height: usize, width: usize) -> Tensor<2> {
        let [c, gh, gw] = features.dims();
        let hidden = self.hidden_weight.dims()[1];
        let pre = features
            .reshape([c, gh * gw])
            .transpose()
            .matmul(self.hidden_weight.val()); // [gh·gw, hidden], i.e. [i, j, k]
        // Separable bilinear upsampling as two plain 2-D matmuls (differentiable on wgpu, whose
        // interpolate has no backward): rows `Ry [H,gh]` contract i, then columns `Rx [W,gw]`
        // contract j, leaving `[x, y, k]`. (Batched matmuls over broadcast weights cost the
        // same in a CubeCL kernel profile: 55 vs 41 ms of matmul, 43 vs 62 ms of elementwise
        // work per step at 160×120.)
        let device = pre.device();
        let weights = |input: usize, output: usize| {
            Tensor::<2>::from_data(
                TensorData::new(super::bilinear_weights(input, output), [output, input]),
                &device,
            )
        };
        let rows_done = weights(gh, height).matmul(pre.reshape([gh, gw * hidden])); // [y, j, k]
        let by_column = rows_done
            .reshape([height, gw, hidden])
            .swap_dims(0, 1)
            .reshape([gw, height * hidden]); // [j, y, k]
        let up = weights(gw, width)
            .matmul(by_column)
            .reshape([width, height, hidden]); // [x, y, k]
        let bias = self.hidden_bias.val().reshape([1, 1, hidden]);
        let output_weight = self.output_weight.val().reshape([1, 1, hidden]);
        let logit = (relu(up + bias) * output_weight)
            .sum_dim(2)
            .reshape([width, height])
            + self.output_bias.val().unsqueeze_dim::<2>(1);
        sigmoid(logit).transpose()
    }

    /// Number of parameters.
    pub fn parameter_count(&self) -> usize {
        self.num_params()
    }
}

/// The MLP's tensors with their Adam state.
#[derive(Clone)]
pub struct MaskMlpParams {
    /// `[C, hidden]`.
    pub hidden_weight: ParamTensor<2>,
    /// `[hidden]`.
    pub hidden_bias: ParamTensor<1>,
    /// `[hidden, 1]`.
    pub output_weight: ParamTensor<2>,
    /// `[1]`.
    pub output_bias: ParamTensor<1>,
}

/// Autodiff leaves of one step and the module built from them.
pub struct MaskMlpLeaves {
    /// The module to run.
    pub module: MaskMlp,
    leaves: (Tensor<2>, Tensor<1>, Tensor<2>, Tensor<1>),
}

impl MaskMlpParams {
    /// PyTorch `nn.Linear` initialisation (weights and biases uniform in ±1/√fan_in), seeded.
    pub fn init(channels: usize, hidden: usize, seed: u64, device: &Device) -> Self {
        let mut rng = StdRng::seed_from_u64(seed);
        let mut uniform = |n: usize, fan_in: usize| -> Vec<f32> {
            let bound = 1.0 / (fan_in as f32).sqrt();
            (0..n).map(|_| rng.random_range(-bound..bound)).collect()
        };
        let t2 = |v: Vec<f32>, shape: [usize; 2]| {
            ParamTensor::new(Tensor::from_data(TensorData::new(v, shape), device))
        };
        let t1 = |v: Vec<f32>| {
            let n = v.len();
            ParamTensor::new(Tensor::from_data(TensorData::new(v, [n]), device))
        };
        Self {
            hidden_weight: t2(uniform(channels * hidden, channels), [channels, hidden]),
            hidden_bias: t1(uniform(hidden, channels)),
            output_weight: t2(uniform(hidden, hidden), [hidden, 1]),
            output_bias: t1(uniform(1, hidden)),
        }
    }

    /// The module without gradients (inference).
    pub fn module(&self) -> MaskMlp {
        MaskMlp {
            hidden_weight: Param::initialized(ParamId::new(), self.hidden_weight.value.clone()),
            hidden_bias: Param::initialized(ParamId::new(), self.hidden_bias.value.clone()),
            output_weight: Param::initialized(ParamId::new(), self.output_weight.value.clone()),
            output_bias: Param::initialized(ParamId::new(), self.output_bias.value.clone()),
        }
    }

    /// Autodiff leaves for one training step.
    pub fn leaves(&self) -> MaskMlpLeaves {
        let leaves = (
            self.hidden_weight.leaf(),
            self.hidden_bias.leaf(),
            self.output_weight.leaf(),
            self.output_bias.leaf(),
        );
        MaskMlpLeaves {
            module: MaskMlp {
                hidden_weight: Param::initialized(ParamId::new(), leaves.0.clone()),
                hidden_bias: Param::initialized(ParamId::new(), leaves.1.clone()),
                output_weight: Param::initialized(ParamId::new(), leaves.2.clone()),
                output_bias: Param::initialized(ParamId::new(), leaves.3.clone()),
            },
            leaves,
        }
    }

    /// One Adam step from the gradients of `leaves` (tensors without a gradient are skipped).
    pub fn step(
        &mut self,
        adam: &Adam,
        lr: f64,
        leaves: &MaskMlpLeaves,
        grads: &burn::tensor::Gradients,
    ) {
        let (w1, b1, w2, b2) = &leaves.leaves;
        if let Some(g) = w1.grad(grads) {
            self.hidden_weight.step(adam, lr, g);
        }
        if let Some(g) = b1.grad(grads) {
            self.hidden_bias.step(adam, lr, g);
        }
        if let Some(g) = w2.grad(grads) {
            self.output_weight.step(adam, lr, g);
        }
        if let Some(g) = b2.grad(grads) {
            self.output_bias.step(adam, lr, g);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Distribution;

    fn host<const D: usize>(t: Tensor<D>) -> Vec<f32> {
        t.into_data().convert::<f32>().try_into_vec().unwrap()
    }

    /// Upsampling after the first layer gives what the MLP gives on upsampled features, at
    /// an upsampling factor that is not an integer and a grid that is not square.
    #[test]
    fn the_grid_forward_equals_the_forward_on_upsampled_features() {
        let device = crate::device::cpu_device();
        let (c, gh, gw, h, w) = (24, 5, 7, 19, 31);
        let mlp = MaskMlpParams::init(c, 16, 3, &device).module();
        let features = Tensor::<3>::random([c, gh, gw], Distribution::Normal(0.0, 1.0), &device);
        let upsampled = crate::mask::resize(features.clone().unsqueeze_dim(0), h, w)
            .reshape([c, h * w])
            .transpose();
        let direct = host(mlp.forward(upsampled));
        let grid = host(mlp.forward_grid(features, h, w));
        assert_eq!(direct.len(), grid.len());
        let worst = direct
            .iter()
            .zip(&grid)
            .map(|(a, b)| (a - b).abs())
            .fold(0f32, f32::max);
        assert!(worst < 1e-5, "largest difference {worst}");
        // Not a constant map: the test would pass trivially on one.
        let spread =
            direct.iter().fold(0f32, |m, v| m.max(*v)) - direct.iter().fold(1f32, |m, v| m.min(*v));
        assert!(spread > 0.05, "spread {spread}");
    }
}
