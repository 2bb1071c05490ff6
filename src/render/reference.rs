//! Reference rasterizer in plain burn tensor ops: every pixel against every Gaussian, sorted by
//! depth, with the kernel's exact rules (α = min(0.99, o·e^{-σ}), skip α < 1/255, stop once
//! transmittance would fall to 1e-4). Dense `[pixels, N]` work, chunked over pixel rows; it is
//! the test oracle (any backend, f64 on the Flex CPU backend, autodiff through it), not the training path.

use super::project::Projected;
use burn::tensor::{Int, Tensor, TensorData};
use prisplat_kernels::constants::{ALPHA_THRESHOLD, MAX_ALPHA, TRANSMITTANCE_EPS};

/// Upper bound on `pixels × Gaussians` per chunk (bounds memory of the dense intermediates).
const MAX_CHUNK_ELEMENTS: usize = 1 << 22;

/// Dense outputs of the reference rasterizer.
pub struct ReferenceImage {
    /// `[H,W,5]`: r, g, b (background composited), alpha, expected depth.
    pub image: Tensor<3>,
    /// `[N]` number of pixels with a non-zero blending weight.
    pub pixel_counts: Tensor<1>,
    /// `[N]` `Σ mask·(α·T)²`.
    pub weight_sq: Tensor<1>,
}

/// Blends `projected` into a `width × height` image over `background`. `stats_mask [H,W]`
/// weights the `weight_sq` statistic (all ones when `None`).
pub fn rasterize_reference(
    projected: &Projected,
    width: u32,
    height: u32,
    background: [f32; 3],
    stats_mask: Option<Tensor<2>>,
) -> ReferenceImage {
    let device = projected.means2d.device();
    let n = projected.opacities.dims()[0];
    let (w, h) = (width as usize, height as usize);
    let order: Tensor<1, Int> = projected.depths.clone().argsort(0);
    let means2d = projected.means2d.clone().select(0, order.clone());
    let conics = projected.conics.clone().select(0, order.clone());
    let colors = projected.colors.clone().select(0, order.clone());
    let opacities = projected.opacities.clone().select(0, order.clone());
    let depths = projected.depths.clone().select(0, order.clone());

    let row = |t: &Tensor<2>, i: usize| t.clone().slice([0..n, i..i + 1]).reshape([1, n]);
    let (mean_x, mean_y) = (row(&means2d, 0), row(&means2d, 1));
    let (ca, cb, cc) = (row(&conics, 0), row(&conics, 1), row(&conics, 2));
    let opacity = opacities.reshape([1, n]);
    let bg = Tensor::<2>::from_data(TensorData::new(background.to_vec(), [1, 3]), &device)
        .cast(projected.means2d.dtype());

    let rows_per_chunk = (MAX_CHUNK_ELEMENTS / (w * n.max(1))).clamp(1, h);
    let mut chunks = Vec::new();
    let mut counts = Vec::new();
    let mut weight_sqs = Vec::new();
    let mut y0 = 0;
    while y0 < h {
        let rows = rows_per_chunk.min(h - y0);
        let p = rows * w;
        let (px, py): (Vec<f32>, Vec<f32>) = (0..p)
            .map(|i| ((i % w) as f32 + 0.5, (y0 + i / w) as f32 + 0.5))
            .unzip();
        let px = Tensor::<2>::from_data(TensorData::new(px, [p, 1]), &device).cast(means2d.dtype());
        let py = Tensor::<2>::from_data(TensorData::new(py, [p, 1]), &device).cast(means2d.dtype());
        let dx = mean_x.clone() - px;
        let dy = mean_y.clone() - py;
        let sigma = (ca.clone() * dx.clone() * dx.clone() + cc.clone() * dy.clone() * dy.clone())
            .mul_scalar(0.5)
            + cb.clone() * dx * dy;
        let alpha = (opacity.clone() * sigma.clone().neg().exp()).clamp_max(MAX_ALPHA);
        let skip = sigma
            .lower_elem(0.0)
            .bool_or(alpha.clone().lower_elem(ALPHA_THRESHOLD));
        let alpha = alpha.mask_fill(skip, 0.0);
        let log_keep = alpha.clone().neg().log1p();
        let log_t_incl = log_keep.clone().cumsum(1);
        let t_excl = (log_t_incl.clone() - log_keep).exp();
        let stop = log_t_incl.exp().lower_equal_elem(TRANSMITTANCE_EPS);
        let weight = (alpha * t_excl).mask_fill(stop, 0.0); // [p, n]
        let acc_alpha = weight.clone().sum_dim(1); // [p, 1]
        let rgb = weight.clone().matmul(colors.clone())
            + (acc_alpha.clone().neg().add_scalar(1.0)).matmul(bg.clone());
        let depth_sum = weight.clone().matmul(depths.clone().reshape([n, 1]));
        let has_alpha = acc_alpha.clone().greater_elem(0.0);
        let depth = (depth_sum
            / acc_alpha
                .clone()
                .mask_fill(has_alpha.clone().bool_not(), 1.0))
        .mask_fill(has_alpha.bool_not(), 0.0);
        chunks.push(Tensor::cat(vec![rgb, acc_alpha, depth], 1).reshape([rows, w, 5]));
        counts.push(
            weight
                .clone()
                .greater_elem(0.0)
                .float()
                .cast(means2d.dtype())
                .sum_dim(0),
        );
        let wsq = weight.clone() * weight;
        let wsq = match &stats_mask {
            Some(mask) => {
                mask.clone()
                    .slice([y0..y0 + rows, 0..w])
                    .reshape([p, 1])
                    .cast(means2d.dtype())
                    * wsq
            }
            None => wsq,
        };
        weight_sqs.push(wsq.sum_dim(0));
        y0 += rows;
    }
    let sum_rows = |parts: Vec<Tensor<2>>| {
        parts
            .into_iter()
            .reduce(|a, b| a + b)
            .expect("at least one chunk")
            .reshape([n])
    };
    // Undo the depth sort for per-Gaussian outputs.
    let inverse = order.argsort(0);
    ReferenceImage {
        image: Tensor::cat(chunks, 0),
        pixel_counts: sum_rows(counts).select(0, inverse.clone()),
        weight_sq: sum_rows(weight_sqs).select(0, inverse),
    }
}
