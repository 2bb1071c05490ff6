//! Adaptive density control of 3DGS (Kerbl et al. 2023; docs/method.md §2): statistics of the
//! view-space positional gradient, clone / split / prune, opacity reset, and a hard budget.

use super::config::DensifyConfig;
use super::params::GaussianParams;
use crate::gaussians::{GaussianData, sh_coeff_count};
use crate::random::standard_normal;
use burn::tensor::{Tensor, TensorData};
use glam::{Quat, Vec3};
use rand::SeedableRng;
use rand::rngs::StdRng;

/// Children per split Gaussian (Inria `N = 2`).
pub const SPLIT_CHILDREN: usize = 2;
/// Child scale = parent scale / (0.8 · children) (Inria `densify_and_split`).
const SPLIT_SCALE_DIVISOR: f32 = 0.8 * SPLIT_CHILDREN as f32;
/// Opacity ceiling of a reset (Inria `reset_opacity`: min(opacity, 0.01)).
pub const RESET_OPACITY: f32 = 0.01;
/// Pruning never leaves fewer Gaussians than this (when it would remove all of them).
const MIN_KEPT_GAUSSIANS: usize = 1000;
/// Screen-radius prune threshold in pixels when `prune_large` (Inria `size_threshold = 20`).
const PRUNE_SCREEN_RADIUS: f32 = 20.0;
/// World-size prune threshold as a fraction of the extent when `prune_large` (Inria 0.1).
const PRUNE_WORLD_FRACTION: f32 = 0.1;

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

/// Host copy of a densification statistic; a failed read-back is a bug, not "no statistics".
fn host(t: Tensor<1>) -> Vec<f32> {
    crate::host::to_host(t, "densification statistics")
        .expect("densification statistics read back from the device")
}

/// Clones, splits and prunes `params` from `stats` (Inria `densify_and_prune`), keeping the Adam
/// moments of surviving Gaussians and giving new ones zero moments.
pub fn densify_and_prune(
    params: &mut GaussianParams,
    stats: &DensityStats,
    step: &DensifyStep,
) -> DensifyReport {
    let n = params.len();
    let mut report = DensifyReport {
        before: n,
        ..Default::default()
    };
    // Five floats per Gaussian through the host (the decisions' inputs), not every parameter;
    // the rows that split are read back alone below.
    let grad_sum = host(stats.grad_sum.clone());
    let count = host(stats.visible_count.clone());
    let max_radius = host(stats.max_radius.clone());
    let max_scale: Vec<f32> = host(
        params
            .log_scales
            .value
            .clone()
            .max_dim(1)
            .squeeze_dim::<1>(1),
    )
    .into_iter()
    .map(f32::exp)
    .collect();
    let opacity_logits = host(params.opacity_logits.value.clone());
    let threshold_scale = step.config.percent_dense * step.extent;

    // Candidates, strongest gradient first, cut to the budget.
    let mut clone_rows = Vec::new();
    let mut split_rows = Vec::new();
    let mut candidates: Vec<(f32, u32)> = (0..n)
        .filter_map(|i| {
            let g = if count[i] > 0.0 {
                grad_sum[i] / count[i]
            } else {
                0.0
            };
            (g >= step.config.grad_threshold && g.is_finite()).then_some((g, i as u32))
        })
        .collect();
    candidates.sort_by(|a, b| b.0.total_cmp(&a.0));
    let room = step.max_gaussians.saturating_sub(n);
    report.over_budget = candidates.len().saturating_sub(room);
    candidates.truncate(room);
    for (_, i) in candidates {
        if max_scale[i as usize] <= threshold_scale {
            clone_rows.push(i);
        } else {
            split_rows.push(i);
        }
    }
    clone_rows.sort_unstable();
    split_rows.sort_unstable();
    report.cloned = clone_rows.len();
    report.split = split_rows.len();

    let split_parents = params.rows_to_data(&split_rows);
    let parent_rows: Vec<u32> = (0..split_rows.len() as u32).collect();
    let children = split_children(&split_parents, &parent_rows, step.seed);
    params.duplicate_rows(&clone_rows);
    params.append(&children);

    // Opacity and size of every Gaussian of the grown set, in its order:
    // originals, clones, children.
    let sigmoid = |x: f32| 1.0 / (1.0 + (-x).exp());
    let mut opacity: Vec<f32> = opacity_logits.iter().map(|&l| sigmoid(l)).collect();
    let cloned_opacity: Vec<f32> = clone_rows.iter().map(|&i| opacity[i as usize]).collect();
    opacity.extend(cloned_opacity);
    opacity.extend(children.opacity_logits.iter().map(|&l| sigmoid(l)));
    let mut size = max_scale.clone();
    size.extend(clone_rows.iter().map(|&i| max_scale[i as usize]));
    size.extend(
        children
            .log_scales
            .chunks_exact(3)
            .map(|s| s[0].max(s[1]).max(s[2]).exp()),
    );
    let mut radius = max_radius;
    radius.extend(std::iter::repeat_n(0.0, clone_rows.len() + children.len()));

    let large_check =
        step.config.prune_large && step.iteration > step.config.opacity_reset_interval;
    let mut is_split_parent = vec![false; n];
    for &i in &split_rows {
        is_split_parent[i as usize] = true;
    }
    let total = opacity.len();
    let mut keep = Vec::with_capacity(total);
    for j in 0..total {
        if j < n && is_split_parent[j] {
            continue;
        }
        let too_faint = opacity[j] < step.config.min_opacity || !opacity[j].is_finite();
        let too_large = large_check
            && (radius[j] > PRUNE_SCREEN_RADIUS || size[j] > PRUNE_WORLD_FRACTION * step.extent);
        if too_faint || too_large {
            report.pruned += 1;
        } else {
            keep.push(j as u32);
        }
    }
    if keep.is_empty() && total > 0 {
        // Never prune the scene away (an all-masked loss leaves every opacity where a reset put
        // it): keep the most opaque finite Gaussians so training can recover.
        let mut order: Vec<u32> = (0..total as u32)
            .filter(|&j| opacity[j as usize].is_finite())
            .collect();
        order.sort_by(|&a, &b| opacity[b as usize].total_cmp(&opacity[a as usize]));
        keep = order
            .into_iter()
            .take(MIN_KEPT_GAUSSIANS.min(total))
            .collect();
        keep.sort_unstable();
        report.pruned = total - keep.len();
    }
    if keep.len() != total {
        params.select_rows(&keep);
    }
    report.after = params.len();
    report
}

/// Two children per split row: positions sampled from the parent's Gaussian, scales divided by
/// 1.6, everything else copied (Inria `densify_and_split`).
fn split_children(data: &GaussianData, rows: &[u32], seed: u64) -> GaussianData {
    let k = sh_coeff_count(data.sh_degree);
    let mut out = GaussianData {
        means: vec![],
        log_scales: vec![],
        quats: vec![],
        sh_coeffs: vec![],
        opacity_logits: vec![],
        sh_degree: data.sh_degree,
    };
    let mut rng = StdRng::seed_from_u64(seed);
    for &row in rows {
        let i = row as usize;
        let mean = Vec3::from_slice(&data.means[i * 3..i * 3 + 3]);
        let log_scale = &data.log_scales[i * 3..i * 3 + 3];
        let scale = Vec3::new(log_scale[0].exp(), log_scale[1].exp(), log_scale[2].exp());
        let q = &data.quats[i * 4..i * 4 + 4];
        let rotation = Quat::from_xyzw(q[1], q[2], q[3], q[0]);
        let rotation = if rotation.length_squared() > 0.0 {
            rotation.normalize()
        } else {
            Quat::IDENTITY
        };
        for _ in 0..SPLIT_CHILDREN {
            let offset = Vec3::new(
                standard_normal(&mut rng),
                standard_normal(&mut rng),
                standard_normal(&mut rng),
            ) * scale;
            out.means.extend((mean + rotation * offset).to_array());
            out.log_scales
                .extend(log_scale.iter().map(|s| s - SPLIT_SCALE_DIVISOR.ln()));
            out.quats.extend_from_slice(q);
            out.sh_coeffs
                .extend_from_slice(&data.sh_coeffs[i * k * 3..(i + 1) * k * 3]);
            out.opacity_logits.push(data.opacity_logits[i]);
        }
    }
    out
}

/// Caps every opacity at [`RESET_OPACITY`] and zeroes the opacity moments (Inria
/// `reset_opacity`).
pub fn reset_opacity(params: &mut GaussianParams) {
    let cap = (RESET_OPACITY / (1.0 - RESET_OPACITY)).ln();
    params.opacity_logits.value = params.opacity_logits.value.clone().clamp_max(cap);
    params.opacity_logits.reset_moments();
}
