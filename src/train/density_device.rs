//! The device path of [`super::density::densify_and_prune`]: every decision is a tensor op,
//! the rows are ranked and compacted by the device's radix sort ([`crate::row_order`]), the
//! split children are sampled on the device, and the host reads one `[6]` tensor of counts
//! (it sizes the row lists). At paper scale the host path moved five floats per Gaussian
//! through the host at every densification; this one moves 24 to 48 bytes, and builds the new
//! set in one gather and one concatenation per tensor.
//!
//! The decisions are the host path's ([`super::density_host`]): the same candidates, the same
//! budget cut (strongest gradient first, ties in row order), the same prune, the rows in the
//! same order. Only the children's positions differ: both sample `N(0, Σ)` about the parent,
//! from different random streams.

use super::density::{
    DensifyReport, DensifyStep, DensityStats, PRUNE_SCREEN_RADIUS, PRUNE_WORLD_FRACTION,
    SPLIT_CHILDREN, SPLIT_SCALE_DIVISOR,
};
use super::density_host::most_opaque_rows;
use super::params::GaussianParams;
use crate::gaussians::GaussianTensors;
use crate::random::standard_normal;
use crate::row_order::{count_set, order_descending, set_rows_first};
use burn::tensor::activation::sigmoid;
use burn::tensor::{Bool, IndexingUpdateOp, Int, Tensor, TensorData};
use rand::SeedableRng;
use rand::rngs::StdRng;

/// What each Gaussian of the set before growth becomes, as `[N]` device flags.
struct RowDecisions {
    /// Candidates (mean gradient ≥ threshold, finite), before the budget.
    candidate: Tensor<1, Bool>,
    /// Chosen candidates that are cloned (small) …
    clone: Tensor<1, Bool>,
    /// … and those that are split (large).
    split: Tensor<1, Bool>,
    /// The row itself survives (not split, not pruned).
    keep: Tensor<1, Bool>,
    /// A clone of the row would survive the prune.
    clone_keeps: Tensor<1, Bool>,
    /// A split child of the row would survive the prune.
    child_keeps: Tensor<1, Bool>,
}

/// The numbers the host reads (one read-back): they size the row lists.
#[derive(Clone, Copy, Debug)]
struct DecisionCounts {
    candidates: usize,
    cloned: usize,
    split: usize,
    /// Original rows that survive (not split, not pruned).
    kept: usize,
    /// Clones that survive the prune.
    kept_clones: usize,
    /// Split parents whose children survive the prune (both or neither: they share opacity
    /// and size).
    kept_split: usize,
}

/// The first `count` rows of `order` (`None` for none: burn holds no empty tensors).
fn first(order: Tensor<1, Int>, count: usize) -> Option<Tensor<1, Int>> {
    (count > 0).then(|| order.narrow(0, 0, count))
}

/// The set rows of `flags`, ascending, given their `count`.
fn set_rows(flags: Tensor<1, Bool>, count: usize) -> Option<Tensor<1, Int>> {
    first(set_rows_first(flags), count)
}

/// Each of `rows [K]` twice in a row, `[2K]`: a split parent's children, parent by parent.
fn children_of(rows: Tensor<1, Int>) -> Tensor<1, Int> {
    let k = rows.dims()[0];
    rows.unsqueeze_dim::<2>(1)
        .repeat_dim(1, SPLIT_CHILDREN)
        .reshape([k * SPLIT_CHILDREN])
}

/// `a` then `b` along rows.
fn cat_rows(a: GaussianTensors, b: GaussianTensors) -> GaussianTensors {
    GaussianTensors {
        means: Tensor::cat(vec![a.means, b.means], 0),
        log_scales: Tensor::cat(vec![a.log_scales, b.log_scales], 0),
        quats: Tensor::cat(vec![a.quats, b.quats], 0),
        sh_dc: Tensor::cat(vec![a.sh_dc, b.sh_dc], 0),
        sh_rest: a
            .sh_rest
            .zip(b.sh_rest)
            .map(|(a, b)| Tensor::cat(vec![a, b], 0)),
        opacity_logits: Tensor::cat(vec![a.opacity_logits, b.opacity_logits], 0),
    }
}

/// The split parents of one densification and which of their children survive the prune.
struct SplitRows {
    /// Every split parent's row, ascending (each listed once).
    parents: Tensor<1, Int>,
    /// `[N]` flags of the parents whose children are kept and how many are set; `None` keeps
    /// every child.
    keep: Option<(Tensor<1, Bool>, usize)>,
}

/// The new rows: copies of the Gaussians at `clones`, then the kept children of `split` (two
/// per parent), or `None` when both are empty. Every split parent's children are drawn, kept
/// or not, so the draws follow the host path's sequence.
fn new_rows(
    params: &GaussianParams,
    clones: Option<Tensor<1, Int>>,
    split: Option<SplitRows>,
    seed: u64,
) -> Option<GaussianTensors> {
    let clones = clones.map(|rows| params.rows_at(&rows));
    let children = split.and_then(|split| {
        let child_parents = children_of(split.parents);
        let all = split_children(params.rows_at(&child_parents), seed);
        match split.keep {
            None => Some(all),
            Some((flags, kept)) => {
                let child_flags = flags.int().select(0, child_parents).equal_elem(1);
                set_rows(child_flags, SPLIT_CHILDREN * kept).map(|rows| all.select_rows(&rows))
            }
        }
    });
    match (clones, children) {
        (Some(a), Some(b)) => Some(cat_rows(a, b)),
        (a, b) => a.or(b),
    }
}

/// [`super::density::densify_and_prune`] with its decisions on the device (the module docs).
pub fn densify_and_prune_on_device(
    params: &mut GaussianParams,
    stats: &DensityStats,
    step: &DensifyStep,
) -> DensifyReport {
    let n = params.len();
    let mut report = DensifyReport {
        before: n,
        after: n,
        ..Default::default()
    };
    if n == 0 {
        return report;
    }
    let d = decide(params, stats, step);
    let counts = read_counts(&d);
    let room = step.max_gaussians.saturating_sub(n);
    report.over_budget = counts.candidates.saturating_sub(room);
    report.cloned = counts.cloned;
    report.split = counts.split;
    let grown = n + counts.cloned + SPLIT_CHILDREN * counts.split;
    let kept = counts.kept + counts.kept_clones + SPLIT_CHILDREN * counts.kept_split;
    if kept == 0 {
        // The prune would empty the set: grow it whole, then keep the most opaque (the host
        // path's rule, on the same grown set: split parents included).
        let all = Tensor::<1, Int>::arange(0..n as i64, &params.means.value.device());
        let split = set_rows(d.split, counts.split).map(|parents| SplitRows {
            parents,
            keep: None,
        });
        let fresh = new_rows(params, set_rows(d.clone, counts.cloned), split, step.seed);
        params.rebuild(Some(&all), fresh);
        let opacity = crate::host::to_host(
            sigmoid(params.opacity_logits.value.clone()),
            "densification opacities",
        )
        .expect("densification opacities read back from the device");
        let rows = most_opaque_rows(&opacity);
        report.pruned = grown - rows.len();
        params.select_rows(&rows);
    } else {
        report.pruned = grown - counts.split - kept;
        if kept != n || counts.kept != n {
            let survivors = set_rows(d.keep, counts.kept);
            let split = set_rows(d.split.clone(), counts.split).map(|parents| SplitRows {
                parents,
                keep: Some((d.split.bool_and(d.child_keeps), counts.kept_split)),
            });
            let fresh = new_rows(
                params,
                set_rows(d.clone.bool_and(d.clone_keeps), counts.kept_clones),
                split,
                step.seed,
            );
            params.rebuild(survivors.as_ref(), fresh);
        }
    }
    report.after = params.len();
    report
}

/// Every Gaussian's fate as device flags (no read-back).
fn decide(params: &GaussianParams, stats: &DensityStats, step: &DensifyStep) -> RowDecisions {
    let n = params.len();
    let config = step.config;
    let visible = stats.visible_count.clone();
    let grad = (stats.grad_sum.clone() / visible.clone().clamp_min(1.0))
        .mask_fill(visible.lower_equal_elem(0.0), 0.0);
    // NaN fails both comparisons, +∞ the second.
    let candidate = grad
        .clone()
        .greater_equal_elem(config.grad_threshold)
        .bool_and(grad.clone().lower_elem(f32::INFINITY));
    let room = step.max_gaussians.saturating_sub(n);
    let chosen = if room >= n {
        candidate.clone()
    } else {
        // Rank of each row by gradient among the candidates (others rank after them).
        let order =
            order_descending(grad.mask_fill(candidate.clone().bool_not(), f32::NEG_INFINITY));
        let device = order.device();
        let positions = Tensor::<1, Int>::arange(0..n as i64, &device).cast(order.dtype());
        let rank = Tensor::<1, Int>::zeros([n], &device)
            .cast(order.dtype())
            .scatter(0, order, positions, IndexingUpdateOp::Assign);
        candidate.clone().bool_and(rank.lower_elem(room as i64))
    };
    let log_scale_max = params
        .log_scales
        .value
        .clone()
        .max_dim(1)
        .squeeze_dim::<1>(1);
    let size = log_scale_max.clone().exp();
    let child_size = (log_scale_max - SPLIT_SCALE_DIVISOR.ln()).exp();
    let small = size
        .clone()
        .lower_equal_elem(config.percent_dense * step.extent);
    let clone = chosen.clone().bool_and(small.clone());
    let split = chosen.bool_and(small.bool_not());

    let opacity = sigmoid(params.opacity_logits.value.clone());
    let faint = opacity
        .clone()
        .lower_elem(config.min_opacity)
        .bool_or(opacity.is_nan());
    // Without the large-Gaussian prune its limits are +∞, which nothing exceeds.
    let large_check = config.prune_large && step.iteration > config.opacity_reset_interval;
    let (world_limit, screen_limit) = if large_check {
        (PRUNE_WORLD_FRACTION * step.extent, PRUNE_SCREEN_RADIUS)
    } else {
        (f32::INFINITY, f32::INFINITY)
    };
    let own_large = size
        .clone()
        .greater_elem(world_limit)
        .bool_or(stats.max_radius.clone().greater_elem(screen_limit));
    let survives = faint.bool_not();
    RowDecisions {
        keep: survives
            .clone()
            .bool_and(own_large.bool_not())
            .bool_and(split.clone().bool_not()),
        // Clones and children start with screen radius 0: only their world size counts.
        clone_keeps: survives
            .clone()
            .bool_and(size.greater_elem(world_limit).bool_not()),
        child_keeps: survives.bool_and(child_size.greater_elem(world_limit).bool_not()),
        candidate,
        clone,
        split,
    }
}

/// One read-back of the counts.
fn read_counts(d: &RowDecisions) -> DecisionCounts {
    let count = |flags: Tensor<1, Bool>| count_set(flags);
    let all = Tensor::cat(
        vec![
            count(d.candidate.clone()),
            count(d.clone.clone()),
            count(d.split.clone()),
            count(d.keep.clone()),
            count(d.clone.clone().bool_and(d.clone_keeps.clone())),
            count(d.split.clone().bool_and(d.child_keeps.clone())),
        ],
        0,
    );
    let values: Vec<usize> = all.into_data().iter::<i64>().map(|v| v as usize).collect();
    DecisionCounts {
        candidates: values[0],
        cloned: values[1],
        split: values[2],
        kept: values[3],
        kept_clones: values[4],
        kept_split: values[5],
    }
}

/// The children of `parents` (each parent's row already repeated once per child): positions
/// sampled from the parent's Gaussian, `μ + R(q)·(ε ⊙ σ)` with `ε ~ N(0, I)` drawn on the host
/// from a generator seeded with `seed` (the host path's draws, in its order: 12 bytes per child
/// uploaded), scales divided by 1.6, everything else copied (Inria `densify_and_split`). A zero
/// quaternion rotates by nothing, as on the host. Not the device's generator: burn seeds one
/// generator per process, so a fit beside another (tests, several trainers) would draw from a
/// sequence the other moved, and a run would not repeat.
fn split_children(parents: GaussianTensors, seed: u64) -> GaussianTensors {
    let [k, _] = parents.means.dims();
    let device = parents.means.device();
    let mut rng = StdRng::seed_from_u64(seed);
    let noise: Vec<f32> = (0..k * 3).map(|_| standard_normal(&mut rng)).collect();
    let noise = Tensor::<2>::from_data(TensorData::new(noise, [k, 3]), &device);
    let offset = noise * parents.log_scales.clone().exp();
    let q = parents.quats.clone();
    let norm = q.clone().powi_scalar(2).sum_dim(1).sqrt();
    let q = q.clone()
        / norm
            .clone()
            .clamp_min(f32::MIN_POSITIVE)
            .mask_fill(norm.equal_elem(0.0), 1.0);
    let w = q.clone().narrow(1, 0, 1);
    let u = q.narrow(1, 1, 3);
    // v' = v + w·t + u × t with t = 2 u × v (the quaternion sandwich q v q*).
    let t = cross(u.clone(), offset.clone()).mul_scalar(2.0);
    let rotated = offset + w * t.clone() + cross(u, t);
    GaussianTensors {
        means: parents.means + rotated,
        log_scales: parents.log_scales - SPLIT_SCALE_DIVISOR.ln(),
        ..parents
    }
}

/// Row-wise cross product of `[K,3]` tensors.
fn cross(a: Tensor<2>, b: Tensor<2>) -> Tensor<2> {
    let c = |t: &Tensor<2>, i: usize| t.clone().narrow(1, i, 1);
    Tensor::cat(
        vec![
            c(&a, 1) * c(&b, 2) - c(&a, 2) * c(&b, 1),
            c(&a, 2) * c(&b, 0) - c(&a, 0) * c(&b, 2),
            c(&a, 0) * c(&b, 1) - c(&a, 1) * c(&b, 0),
        ],
        1,
    )
}
