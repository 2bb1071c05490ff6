//! The host path of [`super::density::densify_and_prune`]: five floats per Gaussian read back,
//! the decisions taken on the host, the split rows' parameters read back and their children
//! sampled there. Backends without the device row order use it; it is the reference the device
//! path ([`super::density_device`]) is tested and benchmarked against.

use super::density::{
    DensifyReport, DensifyStep, DensityStats, MIN_KEPT_GAUSSIANS, PRUNE_SCREEN_RADIUS,
    PRUNE_WORLD_FRACTION, SPLIT_CHILDREN, SPLIT_SCALE_DIVISOR,
};
use super::params::GaussianParams;
use crate::gaussians::{GaussianData, sh_coeff_count};
use crate::random::standard_normal;
use burn::tensor::Tensor;
use glam::{Quat, Vec3};
use rand::SeedableRng;
use rand::rngs::StdRng;

/// Host copy of a densification statistic; a failed read-back is a bug, not "no statistics".
fn host(t: Tensor<1>) -> Vec<f32> {
    crate::host::to_host(t, "densification statistics")
        .expect("densification statistics read back from the device")
}

/// [`super::density::densify_and_prune`] with its decisions on the host (the module docs).
pub fn densify_and_prune_on_host(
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
        keep = most_opaque_rows(&opacity);
        report.pruned = total - keep.len();
    }
    if keep.len() != total {
        params.select_rows(&keep);
    }
    report.after = params.len();
    report
}

/// What a densification keeps when its thresholds would remove every Gaussian (an all-masked
/// loss leaves every opacity where a reset put it): the [`MIN_KEPT_GAUSSIANS`] most opaque
/// finite ones, in ascending row order, so training can recover. `opacity`: `[N]` in [0, 1].
pub(super) fn most_opaque_rows(opacity: &[f32]) -> Vec<u32> {
    let mut order: Vec<u32> = (0..opacity.len() as u32)
        .filter(|&j| opacity[j as usize].is_finite())
        .collect();
    order.sort_by(|&a, &b| opacity[b as usize].total_cmp(&opacity[a as usize]));
    let mut keep: Vec<u32> = order
        .into_iter()
        .take(MIN_KEPT_GAUSSIANS.min(opacity.len()))
        .collect();
    keep.sort_unstable();
    keep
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
