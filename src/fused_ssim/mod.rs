//! Fused SSIM as a burn backend extension: two CubeCL kernels forward, two backward (see
//! `prisplat_kernels::ssim`), instead of ~30 tensor ops and ten depthwise convolutions
//! (forward+backward at 480×270 on lavapipe: 0.178 s fused, 1.137 s as tensor ops;
//! docs/generated/training_benchmark.md). Zero-padded 11-tap Gaussian window (σ 1.5): the 3DGS loss.
//!
//! Differentiable w.r.t. the first image only (the render); the second (the photo) is a
//! constant. On devices that are not CubeCL devices, [`ssim_zero_padded`] falls back to the
//! tensor-op SSIM of [`crate::metrics`].

mod autodiff;
mod cube;

use crate::metrics::{SSIM_WINDOW, SsimPadding};
use crate::render::kernel_tuning::{KernelTuning, Refinement};
use burn::backend::fusion::custom::TensorSpec;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Backend, Dispatch, backend_extension};
use burn::tensor::{DType, Shape, Tensor, TensorData};

/// Geometry of the `[H,W,C]` images.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SsimShape {
    /// Width W.
    pub width: u32,
    /// Height H.
    pub height: u32,
    /// Channels C.
    pub channels: u32,
    /// Outputs per thread of the four passes (`SSIM_RUN`, or 1 with the `ssim_runs`
    /// refinement off: `crate::render::kernel_tuning`).
    pub run: u32,
}

impl SsimShape {
    /// Elements per image, `H·W·C`.
    pub fn len(&self) -> usize {
        self.width as usize * self.height as usize * self.channels as usize
    }

    /// True for an empty image.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

fn forward_meta(a: &TensorSpec, _: &TensorSpec, _: &TensorSpec, shape: &SsimShape) -> TensorSpec {
    TensorSpec::new(Shape::new([4 * shape.len()]), a.dtype)
}

#[allow(clippy::too_many_arguments)]
fn backward_meta(
    a: &TensorSpec,
    _: &TensorSpec,
    _: &TensorSpec,
    _: &TensorSpec,
    _: &TensorSpec,
    _: &SsimShape,
) -> TensorSpec {
    a.clone()
}

/// Backend extension of the fused SSIM. `a`, `b`: `[n]` flat `[H,W,C]` images; `window`:
/// `[11]` normalised Gaussian taps. Forward returns `[4n]`: map, ∂S/∂μ_a, ∂S/∂E[a²], ∂S/∂E[ab].
#[backend_extension(Cube, Fusion, Autodiff)]
pub trait SsimBackend: Backend {
    /// Forward: packed map and partials `[4n]`.
    #[fusion(meta = forward_meta)]
    fn ssim_forward(
        a: FloatTensor<Self>,
        b: FloatTensor<Self>,
        window: FloatTensor<Self>,
        shape: SsimShape,
    ) -> FloatTensor<Self>;

    /// Backward: `∂L/∂a [n]` from the packed forward and its gradient `v_packed [4n]` (only the
    /// map part is read).
    #[fusion(meta = backward_meta)]
    fn ssim_backward(
        a: FloatTensor<Self>,
        b: FloatTensor<Self>,
        window: FloatTensor<Self>,
        packed: FloatTensor<Self>,
        v_packed: FloatTensor<Self>,
        shape: SsimShape,
    ) -> FloatTensor<Self>;
}

/// The zero-padded SSIM map `[H,W,C]` of `render` against `target` (both `[H,W,C]`), fused on
/// CubeCL devices (launched as `kernels` says), tensor ops elsewhere. Gradients flow to
/// `render` only.
pub fn ssim_map_zero_padded(
    render: Tensor<3>,
    target: Tensor<3>,
    kernels: &KernelTuning,
) -> Tensor<3> {
    let device = render.device();
    let [h, w, c] = render.dims();
    if !crate::render::is_cube_device(&device) || render.dtype() != DType::F32 {
        let map =
            crate::metrics::ssim_map(render, target.detach(), crate::metrics::SsimPadding::Zero);
        return map.reshape([c, h, w]).permute([1, 2, 0]);
    }
    let shape = SsimShape {
        width: w as u32,
        height: h as u32,
        channels: c as u32,
        run: if kernels.is_on(Refinement::SsimRuns) {
            prisplat_kernels::ssim::SSIM_RUN
        } else {
            1
        },
    };
    let n = shape.len();
    let window = Tensor::<1>::from_data(
        TensorData::new(
            crate::metrics::gaussian_window(),
            [crate::metrics::SSIM_WINDOW],
        ),
        &device.clone().inner(),
    );
    let target = target.detach().inner();
    let packed = Tensor::<1>::from_dispatch(Dispatch::ssim_forward(
        render.reshape([n]).into_dispatch(),
        target.reshape([n]).into_dispatch(),
        window.into_dispatch(),
        shape,
    ));
    packed.narrow(0, 0, n).reshape([h, w, c])
}

/// Mean SSIM as a number (no gradients). Images smaller than the window fall back to zero
/// padding. On CubeCL devices the fused kernels compute the zero-padded map and the valid
/// score is its mean over the pixels whose window lies inside the image (where both
/// paddings agree): the tensor-op path costs seconds per 270×480 image on lavapipe.
pub fn ssim_value(a: Tensor<3>, b: Tensor<3>, padding: SsimPadding) -> f64 {
    let [h, w, c] = a.dims();
    let padding = if h < SSIM_WINDOW || w < SSIM_WINDOW {
        SsimPadding::Zero
    } else {
        padding
    };
    let device = a.device();
    if crate::render::is_cube_device(&device) && a.dtype() == DType::F32 {
        let map = ssim_map_zero_padded(a.inner(), b.inner(), &KernelTuning::default());
        let map = match padding {
            SsimPadding::Zero => map,
            SsimPadding::Valid => {
                let r = SSIM_WINDOW / 2;
                map.slice([r..h - r, r..w - r, 0..c])
            }
        };
        return map.mean().into_scalar::<f32>() as f64;
    }
    crate::metrics::ssim(a, b, padding).into_scalar::<f32>() as f64
}

/// Mean zero-padded SSIM (one-element tensor), see [`ssim_map_zero_padded`].
pub fn ssim_zero_padded(render: Tensor<3>, target: Tensor<3>, kernels: &KernelTuning) -> Tensor<1> {
    ssim_map_zero_padded(render, target, kernels).mean()
}
