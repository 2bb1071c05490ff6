//! Image-quality metrics: PSNR, SSIM in tensor ops (the fused kernels and the evaluation's
//! `ssim_value` are in [`crate::fused_ssim`], which builds on this module) and (in
//! [`crate::lpips`]) LPIPS.
//!
//! Images are `[H,W,3]` tensors in [0,1]. SSIM follows Wang et al. 2004 with an 11-tap Gaussian
//! window (σ = 1.5), C1 = 0.01², C2 = 0.03² (data range 1): [`SsimPadding::Zero`] is the 3DGS
//! training loss (zero padding 5, every pixel scored), [`SsimPadding::Valid`] the evaluation
//! convention (valid convolution, as pytorch-msssim / the method's metrics.py).

use burn::tensor::module::conv2d;
use burn::tensor::ops::ConvOptions;
use burn::tensor::{Tensor, TensorData};

/// SSIM window size (taps).
pub const SSIM_WINDOW: usize = 11;
/// SSIM Gaussian window standard deviation in pixels.
pub const SSIM_SIGMA: f64 = 1.5;
/// SSIM stabiliser C1 = (0.01·L)², data range L = 1.
const SSIM_C1: f64 = 0.01 * 0.01;
/// SSIM stabiliser C2 = (0.03·L)².
const SSIM_C2: f64 = 0.03 * 0.03;

/// How SSIM treats the image border.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SsimPadding {
    /// Zero padding of half a window: one score per pixel (3DGS training loss).
    Zero,
    /// Only windows fully inside the image (evaluation).
    Valid,
}

/// PSNR in dB of `a` against `b` (data range 1): `−10·log10(MSE)`; infinite for equal images.
pub fn psnr(a: Tensor<3>, b: Tensor<3>) -> f64 {
    let mse: f64 = (a - b).powi_scalar(2).mean().into_scalar::<f32>() as f64;
    -10.0 * mse.log10()
}

/// PSNR in dB of `a` against `b` (`[H,W,C]`, data range 1) over the pixels where `mask`
/// (`[H,W]`, weights in [0,1]) is set: `−10·log10(Σ m·(a−b)² / (C·Σ m))`. With an empty mask
/// (Σ m < 1 pixel) it is the PSNR of the whole image.
pub fn masked_psnr(a: Tensor<3>, b: Tensor<3>, mask: Tensor<2>) -> f64 {
    let [h, w, c] = a.dims();
    let m = mask.reshape([h, w, 1]);
    let weight = m.clone().sum().into_scalar::<f32>() as f64;
    if weight < 1.0 {
        return psnr(a, b);
    }
    let se = ((a - b).powi_scalar(2) * m).sum().into_scalar::<f32>() as f64;
    -10.0 * (se / (weight * c as f64)).log10()
}

/// PSNR from host slices of equal length (values in [0,1]).
pub fn psnr_host(a: &[f32], b: &[f32]) -> f64 {
    let mse = a
        .iter()
        .zip(b)
        .map(|(x, y)| ((x - y) as f64).powi(2))
        .sum::<f64>()
        / a.len().max(1) as f64;
    -10.0 * mse.log10()
}

/// Normalised 1-D Gaussian window (`SSIM_WINDOW` taps, σ = `SSIM_SIGMA`).
pub fn gaussian_window() -> Vec<f32> {
    let half = (SSIM_WINDOW / 2) as f64;
    let taps: Vec<f64> = (0..SSIM_WINDOW)
        .map(|i| (-((i as f64 - half).powi(2)) / (2.0 * SSIM_SIGMA * SSIM_SIGMA)).exp())
        .collect();
    let sum: f64 = taps.iter().sum();
    taps.iter().map(|t| (t / sum) as f32).collect()
}

/// Separable depthwise Gaussian blur of `[1,C,H,W]`.
fn blur(x: Tensor<4>, padding: SsimPadding) -> Tensor<4> {
    let device = x.device();
    let channels = x.dims()[1];
    let window = gaussian_window();
    let taps: Vec<f32> = (0..channels).flat_map(|_| window.clone()).collect();
    let dtype = x.dtype();
    let horizontal = Tensor::<4>::from_data(
        TensorData::new(taps.clone(), [channels, 1, 1, SSIM_WINDOW]),
        &device,
    )
    .cast(dtype);
    let vertical = Tensor::<4>::from_data(
        TensorData::new(taps, [channels, 1, SSIM_WINDOW, 1]),
        &device,
    )
    .cast(dtype);
    let pad = match padding {
        SsimPadding::Zero => SSIM_WINDOW / 2,
        SsimPadding::Valid => 0,
    };
    let x = conv2d(
        x,
        horizontal,
        None,
        ConvOptions::new([1, 1], [0, pad], [1, 1], channels),
    );
    conv2d(
        x,
        vertical,
        None,
        ConvOptions::new([1, 1], [pad, 0], [1, 1], channels),
    )
}

/// `[H,W,3]` → `[1,3,H,W]`.
pub fn to_nchw(image: Tensor<3>) -> Tensor<4> {
    let [h, w, c] = image.dims();
    image.permute([2, 0, 1]).reshape([1, c, h, w])
}

/// The SSIM map `[1,3,H',W']` of two `[H,W,3]` images (differentiable).
pub fn ssim_map(a: Tensor<3>, b: Tensor<3>, padding: SsimPadding) -> Tensor<4> {
    let (a, b) = (to_nchw(a), to_nchw(b));
    let mu_a = blur(a.clone(), padding);
    let mu_b = blur(b.clone(), padding);
    let mu_a2 = mu_a.clone().powi_scalar(2);
    let mu_b2 = mu_b.clone().powi_scalar(2);
    let mu_ab = mu_a * mu_b;
    let var_a = blur(a.clone().powi_scalar(2), padding) - mu_a2.clone();
    let var_b = blur(b.clone().powi_scalar(2), padding) - mu_b2.clone();
    let cov = blur(a * b, padding) - mu_ab.clone();
    let numerator =
        (mu_ab.mul_scalar(2.0).add_scalar(SSIM_C1)) * (cov.mul_scalar(2.0).add_scalar(SSIM_C2));
    let denominator = (mu_a2 + mu_b2).add_scalar(SSIM_C1) * (var_a + var_b).add_scalar(SSIM_C2);
    numerator / denominator
}

/// Mean SSIM of two `[H,W,3]` images as a one-element tensor (differentiable).
pub fn ssim(a: Tensor<3>, b: Tensor<3>, padding: SsimPadding) -> Tensor<1> {
    ssim_map(a, b, padding).mean()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn window_is_normalised_and_symmetric() {
        let w = gaussian_window();
        assert!((w.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert!((w[0] - w[10]).abs() < 1e-9 && w[5] > w[4]);
    }

    #[test]
    fn masked_psnr_scores_only_the_kept_pixels() {
        let device = crate::device::cpu_device();
        // 2×2 image: an error of 0.1 on the three kept pixels, 0.9 on the masked one.
        let a = Tensor::<3>::from_data(TensorData::new(vec![0.5f32; 12], [2, 2, 3]), &device);
        let mut b = vec![0.6f32; 12];
        b[9..12].copy_from_slice(&[-0.4; 3]);
        let b = Tensor::<3>::from_data(TensorData::new(b, [2, 2, 3]), &device);
        let mask = Tensor::<2>::from_data(
            TensorData::new(vec![1.0f32, 1.0, 1.0, 0.0], [2, 2]),
            &device,
        );
        assert!((masked_psnr(a.clone(), b.clone(), mask) - 20.0).abs() < 1e-3);
        // An empty mask scores the whole image.
        let empty = Tensor::<2>::zeros([2, 2], &device);
        let whole = psnr(a.clone(), b.clone());
        assert!((masked_psnr(a, b, empty) - whole).abs() < 1e-9);
        assert!(whole < 15.0);
    }

    #[test]
    fn psnr_of_a_known_error() {
        let a = vec![0.5f32; 12];
        let b = vec![0.6f32; 12];
        assert!((psnr_host(&a, &b) - 20.0).abs() < 1e-4);
    }
}
