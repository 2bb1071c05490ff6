//! The photometric loss of 3DGS: `(1 − λ)·L1 + λ·(1 − SSIM)` (docs/method.md §1, λ = 0.2).

use crate::fused_ssim::ssim_zero_padded;
use crate::render::kernel_tuning::KernelTuning;
use burn::tensor::Tensor;

/// `(1 − λ)·mean|render − target| + λ·(1 − SSIM(render, target))` with the zero-padded SSIM of
/// the reference code (fused kernels on CubeCL devices); both images `[H,W,3]`, gradients flow
/// to `render`; `kernels` says how the SSIM kernels run. Returns a one-element tensor.
pub fn photometric_loss(
    render: Tensor<3>,
    target: Tensor<3>,
    ssim_weight: f32,
    kernels: &KernelTuning,
) -> Tensor<1> {
    let l1 = (render.clone() - target.clone()).abs().mean();
    if ssim_weight == 0.0 {
        return l1;
    }
    let dssim = ssim_zero_padded(render, target, kernels)
        .neg()
        .add_scalar(1.0);
    l1.mul_scalar(1.0 - ssim_weight) + dssim.mul_scalar(ssim_weight)
}

/// The masked loss of the reference code (docs/method.md §1): `L1 = mean(S·|R − T|)` over all pixels
/// (not the mask area) and SSIM of the masked images `S⊙R`, `S⊙T` (masked-out pixels score
/// SSIM = 1). `static_mask` is `[H,W]` in [0,1] (1 = static), treated as a constant.
pub fn masked_photometric_loss(
    render: Tensor<3>,
    target: Tensor<3>,
    static_mask: Tensor<2>,
    ssim_weight: f32,
    kernels: &KernelTuning,
) -> Tensor<1> {
    let mask = static_mask.unsqueeze_dim::<3>(2);
    photometric_loss(render * mask.clone(), target * mask, ssim_weight, kernels)
}
