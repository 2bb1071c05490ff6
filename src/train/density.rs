//! Adaptive density control of 3DGS (Kerbl et al. 2023; docs/method.md §2): statistics of the
//! view-space positional gradient, clone / split / prune, opacity reset, and a hard budget.

use super::config::DensifyConfig;
use super::params::GaussianParams;
use burn::tensor::{Tensor, TensorData};

/// Children per split Gaussian (Inria `N = 2`).
pub const SPLIT_CHILDREN: usize = 2;
/// Child scale = parent scale / (0.8 · children) (Inria `densify_and_split`).
pub(super) const SPLIT_SCALE_DIVISOR: f32 = 0.8 * SPLIT_CHILDREN as f32;
/// Opacity ceiling of a reset (Inria `reset_opacity`: min(opacity, 0.01)).
pub const RESET_OPACITY: f32 = 0.01;
/// Pruning never leaves fewer Gaussians than this (when it would remove all of them).
pub(super) const MIN_KEPT_GAUSSIANS: usize = 1000;
/// Screen-radius prune threshold in pixels when `prune_large` (Inria `size_threshold = 20`).
pub(super) const PRUNE_SCREEN_RADIUS: f32 = 20.0;
/// World-size prune threshold as a fraction of the extent when `prune_large` (Inria 0.1).
pub(super) const PRUNE_WORLD_FRACTION: f32 = 0.1;

/// Per-Gaussian statistics gathered between densifications (device tensors, `[N]`).
#[derive(Clone)]
pub struct DensityStats {
    /// Σ over visible steps of ‖∂L/∂μ_ndc‖.
    pub grad_sum: Tensor<1>,
    /// Number of steps each Gaussian was visible (radius > 0).
    pub visible_count: Tensor<1>,
    /// Largest screen radius seen, in pixels.
    pub max_radius: Tensor<1>,
}

impl DensityStats {
    /// Zeroed statistics for `n` Gaussians.
    pub fn zeros(n: usize, device: &burn::tensor::Device) -> Self {
        Self {
            grad_sum: Tensor::zeros([n], device),
            visible_count: Tensor::zeros([n], device),
            max_radius: Tensor::zeros([n], device),
        }
    }

    /// Adds one step: `means2d_grad [N,2]` is ∂L/∂μ_2D in pixels of a `width × height` image
    /// (converted to NDC units, ×W/2 and ×H/2, the units of Inria's threshold), `radii [N]`.
    pub fn add(&mut self, means2d_grad: Tensor<2>, radii: Tensor<1>, width: u32, height: u32) {
        let n = radii.dims()[0];
        let scale = Tensor::<2>::from_data(
            TensorData::new(vec![width as f32 * 0.5, height as f32 * 0.5], [1, 2]),
            &radii.device(),
        )
        .cast(means2d_grad.dtype());
        let norm = (means2d_grad * scale)
            .powi_scalar(2)
            .sum_dim(1)
            .sqrt()
            .reshape([n]);
        let visible = radii.clone().greater_elem(0.0).float();
        self.grad_sum = self.grad_sum.clone() + norm * visible.clone();
        self.visible_count = self.visible_count.clone() + visible;
        self.max_radius = self.max_radius.clone().max_pair(radii);
    }
}

/// What one densification did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DensifyReport {
    /// Gaussians before.
    pub before: usize,
    /// Clones added.
    pub cloned: usize,
    /// Gaussians split (each replaced by two children).
    pub split: usize,
    /// Gaussians removed by pruning.
    pub pruned: usize,
    /// Candidates skipped because of the budget.
    pub over_budget: usize,
    /// Gaussians after.
    pub after: usize,
}

/// Inputs of one densification besides the parameters.
pub struct DensifyStep<'a> {
    /// Thresholds.
    pub config: &'a DensifyConfig,
    /// Scene extent E.
    pub extent: f32,
    /// Current iteration (for `prune_large` after the first reset).
    pub iteration: usize,
    /// Hard cap on the number of Gaussians.
    pub max_gaussians: usize,
    /// Seed of the split sampling (derive from the run seed and iteration for resumability).
    pub seed: u64,
}

/// Clones, splits and prunes `params` from `stats` (Inria `densify_and_prune`), keeping the Adam
/// moments of surviving Gaussians and giving new ones zero moments. The rows end in the order
/// survivors, clones, split children (two per parent, parent by parent), each in ascending
/// parent order.
///
/// On CubeCL devices every decision runs on the device and the host reads six counts
/// ([`super::density_device`]); elsewhere the decisions read five floats per Gaussian
/// ([`super::density_host`], also the reference the device path is tested against).
pub fn densify_and_prune(
    params: &mut GaussianParams,
    stats: &DensityStats,
    step: &DensifyStep,
) -> DensifyReport {
    if crate::render::is_cube_device(&params.means.value.device()) {
        super::density_device::densify_and_prune_on_device(params, stats, step)
    } else {
        super::density_host::densify_and_prune_on_host(params, stats, step)
    }
}

/// Caps every opacity at [`RESET_OPACITY`] and zeroes the opacity moments (Inria
/// `reset_opacity`).
pub fn reset_opacity(params: &mut GaussianParams) {
    let cap = (RESET_OPACITY / (1.0 - RESET_OPACITY)).ln();
    params.opacity_logits.value = params.opacity_logits.value.clone().clamp_max(cap);
    params.opacity_logits.reset_moments();
}
