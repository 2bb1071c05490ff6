//! Trainable Gaussian parameters with their Adam state held per tensor, so densification can
//! slice and extend parameters and moments together (burn's `ModuleOptimizer` keys state by
//! parameter id and cannot resize it: ../shared/burn-notes.md §5).

use crate::gaussians::{GaussianData, GaussianTensors, Gaussians};
use burn::module::Param;
use burn::optim::{Adam, AdamConfig};
use burn::tensor::{Device, Int, Tensor, TensorData};

pub use crate::optim::ParamTensor;

/// The Gaussian parameter groups of 3DGS with separate learning rates: SH DC `[N,1,3]` and the
/// higher bands `[N,K−1,3]` are separate tensors (absent at SH degree 0).
#[derive(Clone)]
pub struct GaussianParams {
    /// `[N,3]` positions.
    pub means: ParamTensor<2>,
    /// `[N,3]` log-scales.
    pub log_scales: ParamTensor<2>,
    /// `[N,4]` quaternions (w, x, y, z).
    pub quats: ParamTensor<2>,
    /// `[N,1,3]` SH DC.
    pub sh_dc: ParamTensor<3>,
    /// `[N,K−1,3]` SH bands 1..d; `None` at degree 0.
    pub sh_rest: Option<ParamTensor<3>>,
    /// `[N]` opacity logits.
    pub opacity_logits: ParamTensor<1>,
}

/// The autodiff leaves of one step: render them, then read each tensor's gradient.
pub type Leaves = GaussianTensors;

/// Runs the queued work of one parameter group's Adam update before the next group's is
/// queued. Left queued, burn's fusion merges the elementwise updates of all six groups (shapes
/// `[N,3]`, `[N,4]`, `[N,1,3]`, `[N,15,3]`, `[N]` broadcast together) into one kernel that
/// indexes every operand through the general strided path; on lavapipe that kernel took
/// 0.81 s at 100k Gaussians against 0.06 s for the six updates run one by one, and the whole
/// step went from 2.80 s to 1.23 s (docs/generated/training_benchmark.md). A sync per group costs well
/// under a millisecond.
fn flush_group<const D: usize>(value: &Tensor<D>) {
    // A failed sync surfaces again, with its cause, at the step's loss read-back.
    let _ = value.device().sync();
}

/// Learning rates of one step.
#[derive(Clone, Copy, Debug)]
pub struct StepRates {
    /// Positions (already × extent and decayed).
    pub means: f64,
    /// Log-scales.
    pub scaling: f64,
    /// Quaternions.
    pub rotation: f64,
    /// SH DC.
    pub sh_dc: f64,
    /// SH rest.
    pub sh_rest: f64,
    /// Opacity logits.
    pub opacity: f64,
}

impl GaussianParams {
    /// Uploads host Gaussians to `device` (no optimiser history).
    pub fn from_data(data: &GaussianData, device: &Device) -> Self {
        let module = Gaussians::from_data(data, device);
        Self {
            means: ParamTensor::new(module.means.val()),
            log_scales: ParamTensor::new(module.log_scales.val()),
            quats: ParamTensor::new(module.quats.val()),
            sh_dc: ParamTensor::new(module.sh_dc.val()),
            sh_rest: module
                .sh_rest
                .as_ref()
                .map(|rest| ParamTensor::new(rest.val())),
            opacity_logits: ParamTensor::new(module.opacity_logits.val()),
        }
    }

    /// Number of Gaussians.
    pub fn len(&self) -> usize {
        self.means.value.dims()[0]
    }

    /// True when there are no Gaussians.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Stored SH degree.
    pub fn sh_degree(&self) -> u32 {
        self.tensors().sh_degree()
    }

    /// `[N,K,3]` SH coefficients (DC and rest joined).
    pub fn sh_coeffs(&self) -> Tensor<3> {
        self.tensors().sh_coeffs()
    }

    /// A plain (non-autodiff) module of the current values, for rendering without gradients.
    pub fn module(&self) -> Gaussians {
        Gaussians {
            means: Param::from_tensor(self.means.value.clone()),
            log_scales: Param::from_tensor(self.log_scales.value.clone()),
            quats: Param::from_tensor(self.quats.value.clone()),
            sh_dc: Param::from_tensor(self.sh_dc.value.clone()),
            sh_rest: self
                .sh_rest
                .as_ref()
                .map(|rest| Param::from_tensor(rest.value.clone())),
            opacity_logits: Param::from_tensor(self.opacity_logits.value.clone()),
        }
    }

    /// The current values as separate tensors (no autodiff), for rendering without gradients.
    pub fn tensors(&self) -> GaussianTensors {
        GaussianTensors {
            means: self.means.value.clone(),
            log_scales: self.log_scales.value.clone(),
            quats: self.quats.value.clone(),
            sh_dc: self.sh_dc.value.clone(),
            sh_rest: self.sh_rest.as_ref().map(|rest| rest.value.clone()),
            opacity_logits: self.opacity_logits.value.clone(),
        }
    }

    /// Fresh autodiff leaves for one optimisation step.
    pub fn leaves(&self) -> Leaves {
        GaussianTensors {
            means: self.means.leaf(),
            log_scales: self.log_scales.leaf(),
            quats: self.quats.leaf(),
            sh_dc: self.sh_dc.leaf(),
            sh_rest: self.sh_rest.as_ref().map(ParamTensor::leaf),
            opacity_logits: self.opacity_logits.leaf(),
        }
    }

    /// Applies one Adam step to every group from the gradients of `leaves`.
    pub fn step(
        &mut self,
        adam: &Adam,
        rates: StepRates,
        leaves: &Leaves,
        grads: &burn::tensor::Gradients,
    ) {
        fn apply<const D: usize>(
            p: &mut ParamTensor<D>,
            adam: &Adam,
            lr: f64,
            leaf: &Tensor<D>,
            grads: &burn::tensor::Gradients,
        ) {
            // A leaf without gradient (unused this step) keeps its value and moments.
            if let Some(g) = leaf.grad(grads) {
                p.step(adam, lr, g);
                flush_group(&p.value);
            }
        }
        apply(&mut self.means, adam, rates.means, &leaves.means, grads);
        apply(
            &mut self.log_scales,
            adam,
            rates.scaling,
            &leaves.log_scales,
            grads,
        );
        apply(&mut self.quats, adam, rates.rotation, &leaves.quats, grads);
        apply(&mut self.sh_dc, adam, rates.sh_dc, &leaves.sh_dc, grads);
        if let (Some(p), Some(leaf)) = (&mut self.sh_rest, &leaves.sh_rest) {
            apply(p, adam, rates.sh_rest, leaf, grads);
        }
        apply(
            &mut self.opacity_logits,
            adam,
            rates.opacity,
            &leaves.opacity_logits,
            grads,
        );
    }

    /// Keeps the Gaussians at `rows` (values and moments).
    pub fn select_rows(&mut self, rows: &[u32]) {
        self.select_rows_at(&row_index(rows, &self.means.value.device()));
    }

    /// Keeps the Gaussians at the device index `idx [K]` (values and moments, in that order).
    pub fn select_rows_at(&mut self, idx: &Tensor<1, Int>) {
        self.means.select_rows(idx);
        self.log_scales.select_rows(idx);
        self.quats.select_rows(idx);
        self.sh_dc.select_rows(idx);
        if let Some(rest) = &mut self.sh_rest {
            rest.select_rows(idx);
        }
        self.opacity_logits.select_rows(idx);
    }

    /// Appends host Gaussians (same SH degree) with zero moments.
    pub fn append(&mut self, data: &GaussianData) {
        if data.is_empty() {
            return;
        }
        let device = self.means.value.device();
        let other = GaussianParams::from_data(data, &device);
        self.means.append_rows(other.means.value);
        self.log_scales.append_rows(other.log_scales.value);
        self.quats.append_rows(other.quats.value);
        self.sh_dc.append_rows(other.sh_dc.value);
        if let (Some(rest), Some(new)) = (&mut self.sh_rest, other.sh_rest) {
            rest.append_rows(new.value);
        }
        self.opacity_logits.append_rows(other.opacity_logits.value);
    }

    /// Downloads the values.
    pub fn to_data(&self) -> GaussianData {
        self.module().to_data()
    }

    /// Host copy of the Gaussians at `rows` only (in that order): gathered on the device
    /// first, so reading a few rows back does not move the whole set through the host.
    pub fn rows_to_data(&self, rows: &[u32]) -> GaussianData {
        let mut subset = Self {
            means: ParamTensor::new(self.means.value.clone()),
            log_scales: ParamTensor::new(self.log_scales.value.clone()),
            quats: ParamTensor::new(self.quats.value.clone()),
            sh_dc: ParamTensor::new(self.sh_dc.value.clone()),
            sh_rest: self
                .sh_rest
                .as_ref()
                .map(|rest| ParamTensor::new(rest.value.clone())),
            opacity_logits: ParamTensor::new(self.opacity_logits.value.clone()),
        };
        subset.select_rows(rows);
        subset.to_data()
    }
}

/// Gaussian row numbers `[len]` as an index tensor on `device`, for `select` along dim 0.
pub(crate) fn row_index(rows: &[u32], device: &Device) -> Tensor<1, Int> {
    let values: Vec<i64> = rows.iter().map(|&r| r as i64).collect();
    Tensor::from_data(TensorData::new(values, [rows.len()]), device)
}

/// Adam with the 3DGS epsilon (β = 0.9, 0.999).
pub fn gaussian_adam(epsilon: f32) -> Adam {
    AdamConfig::new().with_epsilon(epsilon).build()
}

impl GaussianParams {
    /// Appends copies of the Gaussians at `rows` (Inria `densify_and_clone`) with zero moments.
    pub fn duplicate_rows(&mut self, rows: &[u32]) {
        if rows.is_empty() {
            return;
        }
        self.duplicate_rows_at(&row_index(rows, &self.means.value.device()));
    }

    /// The values of the Gaussians at the device index `idx [K]`, in that order (no moments).
    pub fn rows_at(&self, idx: &Tensor<1, Int>) -> GaussianTensors {
        let t = self.tensors();
        GaussianTensors {
            means: t.means.select(0, idx.clone()),
            log_scales: t.log_scales.select(0, idx.clone()),
            quats: t.quats.select(0, idx.clone()),
            sh_dc: t.sh_dc.select(0, idx.clone()),
            sh_rest: t.sh_rest.map(|rest| rest.select(0, idx.clone())),
            opacity_logits: t.opacity_logits.select(0, idx.clone()),
        }
    }

    /// Appends device Gaussians (same SH degree) with zero moments.
    pub fn append_tensors(&mut self, rows: GaussianTensors) {
        self.means.append_rows(rows.means);
        self.log_scales.append_rows(rows.log_scales);
        self.quats.append_rows(rows.quats);
        self.sh_dc.append_rows(rows.sh_dc);
        if let (Some(rest), Some(new)) = (&mut self.sh_rest, rows.sh_rest) {
            rest.append_rows(new);
        }
        self.opacity_logits.append_rows(rows.opacity_logits);
    }

    /// Rebuilds the set as the Gaussians at `keep [K]` (with their moments) followed by `fresh`
    /// (zero moments), one gather and one concatenation per tensor ([`ParamTensor::rebuild`]).
    /// At least one of the two is present.
    pub fn rebuild(&mut self, keep: Option<&Tensor<1, Int>>, fresh: Option<GaussianTensors>) {
        let (means, log_scales, quats, sh_dc, sh_rest, opacity) = match fresh {
            Some(f) => (
                Some(f.means),
                Some(f.log_scales),
                Some(f.quats),
                Some(f.sh_dc),
                f.sh_rest,
                Some(f.opacity_logits),
            ),
            None => (None, None, None, None, None, None),
        };
        self.means.rebuild(keep, means);
        self.log_scales.rebuild(keep, log_scales);
        self.quats.rebuild(keep, quats);
        self.sh_dc.rebuild(keep, sh_dc);
        if let Some(rest) = &mut self.sh_rest {
            rest.rebuild(keep, sh_rest);
        }
        self.opacity_logits.rebuild(keep, opacity);
    }

    /// Appends copies of the Gaussians at the device index `idx [K]` with zero moments.
    pub fn duplicate_rows_at(&mut self, idx: &Tensor<1, Int>) {
        self.append_tensors(self.rows_at(idx));
    }
}
