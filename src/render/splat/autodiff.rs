//! `SplatBackend` for `Autodiff<B>`: records the forward and registers the custom backward.

use super::{
    ForwardPrimitives, ProjectConfig, RasterConfig, SplatBackend, TileCounts, TileGrid, TileLists,
};
use burn::backend::AutodiffBackend;
use burn::backend::autodiff::Autodiff;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::tensor::FloatTensor;

/// What the backward pass needs from the forward: the packed inputs, the forward's own tile
/// lists and the per-pixel state.
#[derive(Debug, Clone)]
struct SplatState<B: SplatBackend> {
    projected: FloatTensor<B>,
    lists: TileLists<B>,
    aux: FloatTensor<B>,
    config: RasterConfig,
}

/// Backward node of the splat op; parent: the packed projection `[N, PROJECTED_WIDTH]`.
#[derive(Debug)]
struct SplatBackward;

impl<B: SplatBackend> Backward<B, 1> for SplatBackward {
    type State = SplatState<B>;

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let [parent] = ops.parents;
        let v_image = grads.consume::<B>(&ops.node);
        let s = ops.state;
        let v_projected = B::splat_backward(s.projected, s.lists, s.aux, v_image, s.config);
        if let Some(node) = parent {
            grads.register::<B>(node.id, v_projected);
        }
    }
}

/// Inputs the projection backward recomputes from.
#[derive(Debug, Clone)]
struct ProjectState<B: SplatBackend> {
    means: FloatTensor<B>,
    log_scales: FloatTensor<B>,
    quats: FloatTensor<B>,
    sh_dc: FloatTensor<B>,
    sh_rest: FloatTensor<B>,
    logits: FloatTensor<B>,
    config: ProjectConfig,
}

/// Backward node of the projection op; parents: the six Gaussian parameter tensors.
#[derive(Debug)]
struct ProjectBackward;

impl<B: SplatBackend> Backward<B, 6> for ProjectBackward {
    type State = ProjectState<B>;

    fn backward(self, ops: Ops<Self::State, 6>, grads: &mut Gradients, _: &mut Checkpointer) {
        let v_projected = grads.consume::<B>(&ops.node);
        let s = ops.state;
        let (a, b, c, d, e, f) = B::project_backward(
            s.means,
            s.log_scales,
            s.quats,
            s.sh_dc,
            s.sh_rest,
            s.logits,
            v_projected,
            s.config,
        );
        for (parent, grad) in ops.parents.into_iter().zip([a, b, c, d, e, f]) {
            if let Some(node) = parent {
                grads.register::<B>(node.id, grad);
            }
        }
    }
}

/// Tile lists are integer tensors, the same primitives with or without autodiff: only the
/// struct's backend parameter changes.
fn inner_lists<B: SplatBackend, C: CheckpointStrategy>(
    lists: TileLists<Autodiff<B, C>>,
) -> TileLists<B> {
    TileLists {
        gaussian_ids: lists.gaussian_ids,
        ranges: lists.ranges,
        emission_slots: lists.emission_slots,
        depth_order: lists.depth_order,
        depth_offsets: lists.depth_offsets,
        depth_counts: lists.depth_counts,
    }
}

/// The inverse of [`inner_lists`].
fn outer_lists<B: SplatBackend, C: CheckpointStrategy>(
    lists: TileLists<B>,
) -> TileLists<Autodiff<B, C>> {
    TileLists {
        gaussian_ids: lists.gaussian_ids,
        ranges: lists.ranges,
        emission_slots: lists.emission_slots,
        depth_order: lists.depth_order,
        depth_offsets: lists.depth_offsets,
        depth_counts: lists.depth_counts,
    }
}

impl<B: SplatBackend, C: CheckpointStrategy> SplatBackend for Autodiff<B, C> {
    fn project_forward(
        means: FloatTensor<Self>,
        log_scales: FloatTensor<Self>,
        quats: FloatTensor<Self>,
        sh_dc: FloatTensor<Self>,
        sh_rest: FloatTensor<Self>,
        logits: FloatTensor<Self>,
        config: ProjectConfig,
    ) -> FloatTensor<Self> {
        let nodes = [
            means.node(),
            log_scales.node(),
            quats.node(),
            sh_dc.node(),
            sh_rest.node(),
            logits.node(),
        ];
        let state: ProjectState<B> = ProjectState {
            means: means.into_primitive(),
            log_scales: log_scales.into_primitive(),
            quats: quats.into_primitive(),
            sh_dc: sh_dc.into_primitive(),
            sh_rest: sh_rest.into_primitive(),
            logits: logits.into_primitive(),
            config,
        };
        let out = B::project_forward(
            state.means.clone(),
            state.log_scales.clone(),
            state.quats.clone(),
            state.sh_dc.clone(),
            state.sh_rest.clone(),
            state.logits.clone(),
            state.config.clone(),
        );
        match ProjectBackward
            .prepare::<C>(nodes)
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(prep) => prep.finish(state, out),
            OpsKind::UnTracked(prep) => prep.finish(out),
        }
    }

    fn project_backward(
        means: FloatTensor<Self>,
        log_scales: FloatTensor<Self>,
        quats: FloatTensor<Self>,
        sh_dc: FloatTensor<Self>,
        sh_rest: FloatTensor<Self>,
        logits: FloatTensor<Self>,
        v_projected: FloatTensor<Self>,
        config: ProjectConfig,
    ) -> (
        FloatTensor<Self>,
        FloatTensor<Self>,
        FloatTensor<Self>,
        FloatTensor<Self>,
        FloatTensor<Self>,
        FloatTensor<Self>,
    ) {
        // Second-order gradients are not supported: recorded as a constant.
        let (a, b, c, d, e, f) = B::project_backward(
            Self::inner(means),
            Self::inner(log_scales),
            Self::inner(quats),
            Self::inner(sh_dc),
            Self::inner(sh_rest),
            Self::inner(logits),
            Self::inner(v_projected),
            config,
        );
        (
            Self::from_inner(a),
            Self::from_inner(b),
            Self::from_inner(c),
            Self::from_inner(d),
            Self::from_inner(e),
            Self::from_inner(f),
        )
    }

    fn splat_count(projected: FloatTensor<Self>, grid: TileGrid) -> TileCounts<Self> {
        // Binning is not differentiated: the inputs are read as constants.
        let c = B::splat_count(Self::inner(projected), grid);
        TileCounts {
            bounds: c.bounds,
            sorted_ids: c.sorted_ids,
            sorted_counts: c.sorted_counts,
            offsets: c.offsets,
            total: c.total,
            radii: Self::from_inner(c.radii),
        }
    }

    fn splat_emit(
        counts: TileCounts<Self>,
        num_intersections: usize,
        grid: TileGrid,
    ) -> TileLists<Self> {
        let inner = TileCounts::<B> {
            bounds: counts.bounds,
            sorted_ids: counts.sorted_ids,
            sorted_counts: counts.sorted_counts,
            offsets: counts.offsets,
            total: counts.total,
            radii: Self::inner(counts.radii),
        };
        outer_lists(B::splat_emit(inner, num_intersections, grid))
    }

    fn splat_forward(
        projected: FloatTensor<Self>,
        lists: TileLists<Self>,
        stats_mask: FloatTensor<Self>,
        config: RasterConfig,
    ) -> ForwardPrimitives<Self> {
        let nodes = [projected.node()];
        let projected = projected.into_primitive();
        let stats_mask = stats_mask.into_primitive();
        let lists = inner_lists::<B, C>(lists);
        let (image, aux, pixel_counts, weight_sq) =
            B::splat_forward(projected.clone(), lists.clone(), stats_mask, config.clone());
        let image = match SplatBackward.prepare::<C>(nodes).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let state = SplatState {
                    projected,
                    lists,
                    aux: aux.clone(),
                    config,
                };
                prep.finish(state, image)
            }
            OpsKind::UnTracked(prep) => prep.finish(image),
        };
        (
            image,
            Self::from_inner(aux),
            Self::from_inner(pixel_counts),
            Self::from_inner(weight_sq),
        )
    }

    fn splat_backward(
        projected: FloatTensor<Self>,
        lists: TileLists<Self>,
        aux: FloatTensor<Self>,
        v_image: FloatTensor<Self>,
        config: RasterConfig,
    ) -> FloatTensor<Self> {
        // Second-order gradients are not supported: the backward op is recorded as a constant.
        Self::from_inner(B::splat_backward(
            Self::inner(projected),
            inner_lists::<B, C>(lists),
            Self::inner(aux),
            Self::inner(v_image),
            config,
        ))
    }
}
