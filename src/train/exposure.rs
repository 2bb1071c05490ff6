//! Per-view colour correction of training renders: a scalar gain (the method's exposure,
//! docs/method.md D7) or an affine colour transform (3×3 matrix + offset). Test views are rendered
//! without it, so it can only absorb per-photo lighting, not scene content.

use super::config::ExposureMode;
use super::params::ParamTensor;
use burn::optim::{Adam, AdamConfig};
use burn::tensor::{Device, Tensor, TensorData};

/// Adam epsilon of the exposure optimiser (torch default, docs/method.md §2).
pub const EXPOSURE_ADAM_EPSILON: f32 = 1e-8;

/// Identity parameters of one view for `mode`: affine = row-major `[A (3×3) | b (3)]`, gain = `[g − 1]`.
fn identity(mode: ExposureMode) -> Vec<f32> {
    match mode {
        ExposureMode::Affine => vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0],
        ExposureMode::Gain => vec![0.0],
        ExposureMode::Off => vec![],
    }
}

/// The corrections of every training view.
#[derive(Clone)]
pub struct Exposure {
    /// Which correction.
    pub mode: ExposureMode,
    /// One parameter vector per training view.
    pub views: Vec<ParamTensor<1>>,
    adam: Adam,
}

impl Exposure {
    /// Identity corrections for `num_views` views.
    pub fn new(mode: ExposureMode, num_views: usize, device: &Device) -> Self {
        let init = identity(mode);
        let views = (0..num_views)
            .map(|_| {
                ParamTensor::new(Tensor::from_data(
                    TensorData::new(init.clone(), [init.len()]),
                    device,
                ))
            })
            .collect();
        Self {
            mode,
            views,
            adam: AdamConfig::new()
                .with_epsilon(EXPOSURE_ADAM_EPSILON)
                .build(),
        }
    }

    /// Applies view `view`'s correction (given as a tensor, e.g. an autodiff leaf) to `rgb [H,W,3]`.
    pub fn apply(&self, params: Tensor<1>, rgb: Tensor<3>) -> Tensor<3> {
        let [h, w, _] = rgb.dims();
        match self.mode {
            ExposureMode::Off => rgb,
            ExposureMode::Gain => rgb * params.add_scalar(1.0).clamp_min(0.0).reshape([1, 1, 1]),
            ExposureMode::Affine => {
                let matrix = params.clone().narrow(0, 0, 9).reshape([3, 3]);
                let offset = params.narrow(0, 9, 3).reshape([1, 3]);
                (rgb.reshape([h * w, 3]).matmul(matrix.transpose()) + offset).reshape([h, w, 3])
            }
        }
    }

    /// One Adam step of view `view` with gradient `grad`.
    pub fn step(&mut self, view: usize, lr: f64, grad: Tensor<1>) {
        let adam = self.adam.clone();
        self.views[view].step(&adam, lr, grad);
    }

    /// Host copy of view `view`'s parameters.
    pub fn values(&self, view: usize) -> Vec<f32> {
        crate::host::to_host(self.views[view].value.clone(), "exposure parameters")
            .expect("the exposure parameters read back from the device")
    }
}
