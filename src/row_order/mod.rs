//! Rows ranked and compacted on the device: a stable order of `N` rows by a float value,
//! largest first, through the rasterizer's radix sort. Density control picks, keeps and drops
//! Gaussians with it without reading per-row values back: on CubeCL, burn 0.22's `sort`,
//! `argsort` and `argwhere` read the whole tensor to the host, and its `cumsum` sums every
//! prefix apart (quadratic in N).

mod cube;

use burn::backend::fusion::custom::TensorSpec;
use burn::backend::tensor::{FloatTensor, IntTensor};
use burn::backend::{AutodiffBackend, Backend, Dispatch, backend_extension};
use burn::tensor::{Bool, DType, Int, Shape, Tensor};

fn order_meta(values: &TensorSpec) -> TensorSpec {
    TensorSpec::new(Shape::new([values.shape[0].max(1)]), DType::U32)
}

fn count_meta(_: &TensorSpec) -> TensorSpec {
    TensorSpec::new(Shape::new([1]), DType::U32)
}

/// Backend extension of the row order. `values`: `[N]` `f32` without NaN.
#[backend_extension(Cube, Fusion, Autodiff)]
pub trait RowOrderBackend: Backend {
    /// `[max(N,1)]` `u32` row ids of `values` from the largest value to the smallest, equal
    /// values in ascending row order (a stable sort).
    #[fusion(meta = order_meta)]
    fn order_descending(values: FloatTensor<Self>) -> IntTensor<Self>;

    /// `[1]` `u32`: how many of `values` are not 0, from the scan of the binning (exact below
    /// 2³² rows).
    #[fusion(meta = count_meta)]
    fn count_nonzero(values: FloatTensor<Self>) -> IntTensor<Self>;
}

impl<B: RowOrderBackend, C: burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy>
    RowOrderBackend for burn::backend::autodiff::Autodiff<B, C>
{
    fn order_descending(values: FloatTensor<Self>) -> IntTensor<Self> {
        // An order is not differentiated: the values are read as constants.
        B::order_descending(Self::inner(values))
    }

    fn count_nonzero(values: FloatTensor<Self>) -> IntTensor<Self> {
        B::count_nonzero(Self::inner(values))
    }
}

/// `[N]` row ids ordering `values [N]` from largest to smallest, ties in ascending row order,
/// NaN last (as −∞), in the index dtype of `Tensor::select`. On the device's radix sort for
/// CubeCL devices; elsewhere burn's own sort (there it runs on the host anyway).
pub fn order_descending(values: Tensor<1>) -> Tensor<1, Int> {
    let n = values.dims()[0];
    let device = values.device();
    let values = values
        .clone()
        .mask_fill(values.is_nan(), f32::NEG_INFINITY)
        .detach();
    if n == 0 {
        return Tensor::zeros([0], &device);
    }
    if !crate::render::is_cube_device(&device) {
        // burn's sort is stable: ties keep their row order, as the radix sort does.
        return values.sort_descending_with_indices(0).1;
    }
    let index_dtype = Tensor::<1, Int>::zeros([1], &device).dtype();
    let order =
        Tensor::<1, Int>::from_dispatch(Dispatch::order_descending(values.inner().into_dispatch()));
    order.cast(index_dtype)
}

/// `[1]` the number of set `flags [N]`, on the device, in the dtype of `Tensor::<1, Int>::zeros`.
///
/// On CubeCL devices from the binning's scan, not from burn's `sum`: on lavapipe, burn 0.22's
/// reduce kernels were measured to drop partial sums now and then on long axes (the sum of
/// 262 144 ones read 262 132; of 1 M bool flags cast to int, 13 107 where 50 000 were set —
/// docs/rasterizer.md), and a count that sizes row lists must be exact.
pub fn count_set(flags: Tensor<1, Bool>) -> Tensor<1, Int> {
    let device = flags.device();
    let index_dtype = Tensor::<1, Int>::zeros([1], &device).dtype();
    if flags.dims()[0] == 0 {
        return Tensor::zeros([1], &device);
    }
    if !crate::render::is_cube_device(&device) {
        return flags.int().sum();
    }
    Tensor::<1, Int>::from_dispatch(Dispatch::count_nonzero(
        flags.float().inner().into_dispatch(),
    ))
    .cast(index_dtype)
}

/// `[N]` row ids of `flags [N]`: the set rows first, then the others, each in ascending
/// order. The first `count` (the number of set flags, read where the caller needs it) are the
/// set rows, what `argwhere` gives, but without reading the flags back.
pub fn set_rows_first(flags: Tensor<1, Bool>) -> Tensor<1, Int> {
    order_descending(flags.float())
}
