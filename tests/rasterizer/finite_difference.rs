//! Central finite differences in f64 on the reference rasterizer, for every parameter kind, and
//! the kernel's gradients against them.

use crate::common::*;
use burn::module::Param;
use burn::tensor::{Device, Tensor, TensorData};
use prisplat::gaussians::Gaussians;
use prisplat::render::{Rasterizer, RenderOptions, render};
use prisplat::synthetic::random_gaussians;

const STEP: f64 = 1e-6;

fn bump<const D: usize>(t: Tensor<D>, index: usize, h: f64) -> Param<Tensor<D>> {
    let dims = t.dims();
    let total: usize = dims.iter().product();
    let mut v = vec![0.0f64; total];
    v[index] = h;
    let delta = Tensor::<D>::from_data(TensorData::new(v, dims), &t.device());
    Param::from_tensor(t + delta)
}

/// Where a flat index into the packed `[N,K,3]` SH layout of the gradients lies.
enum ShIndex {
    /// Flat index into `sh_dc [N,1,3]`.
    Dc(usize),
    /// Flat index into `sh_rest [N,K−1,3]`.
    Rest(usize),
}

/// The SH parameter and flat index that a packed SH index `index` names (`None` unless `kind`
/// is the SH group, 3).
fn sh_index(g: &Gaussians, kind: usize, index: usize) -> Option<ShIndex> {
    if kind != 3 {
        return None;
    }
    let row = g.sh_coeff_count() * 3;
    let (gaussian, within) = (index / row, index % row);
    Some(if within < 3 {
        ShIndex::Dc(gaussian * 3 + within)
    } else {
        ShIndex::Rest(gaussian * (row - 3) + within - 3)
    })
}

fn perturbed(g: &Gaussians, kind: usize, index: usize, h: f64) -> Gaussians {
    Gaussians {
        means: if kind == 0 {
            bump(g.means.val(), index, h)
        } else {
            Param::from_tensor(g.means.val())
        },
        log_scales: if kind == 1 {
            bump(g.log_scales.val(), index, h)
        } else {
            Param::from_tensor(g.log_scales.val())
        },
        quats: if kind == 2 {
            bump(g.quats.val(), index, h)
        } else {
            Param::from_tensor(g.quats.val())
        },
        sh_dc: match sh_index(g, kind, index) {
            Some(ShIndex::Dc(i)) => bump(g.sh_dc.val(), i, h),
            _ => Param::from_tensor(g.sh_dc.val()),
        },
        sh_rest: g
            .sh_rest
            .as_ref()
            .map(|rest| match sh_index(g, kind, index) {
                Some(ShIndex::Rest(i)) => bump(rest.val(), i, h),
                _ => Param::from_tensor(rest.val()),
            }),
        opacity_logits: if kind == 4 {
            bump(g.opacity_logits.val(), index, h)
        } else {
            Param::from_tensor(g.opacity_logits.val())
        },
    }
}

fn loss(g: &Gaussians, cam: &prisplat::camera::Camera, device: &Device) -> f64 {
    let out = render(
        g,
        cam,
        &RenderOptions {
            rasterizer: Rasterizer::Reference,
            background: [0.3, 0.1, 0.6],
            ..RenderOptions::default()
        },
    );
    let [h, w, _] = out.rgb.dims();
    values((out.rgba() * loss_weights(h, w, device).cast(out.rgb.dtype())).sum())[0]
}

#[test]
fn reference_and_kernel_gradients_match_finite_differences() {
    let data = random_gaussians(8, 3, 7);
    let cam = front_camera(24, 18);
    let opts = RenderOptions {
        background: [0.3, 0.1, 0.6],
        ..RenderOptions::default()
    };
    let analytic = gradients(
        &upload(&data, &cpu64().autodiff()),
        &cam,
        Rasterizer::Reference,
        opts.clone(),
    );
    let kernel = gradients(
        &upload(&data, &wgpu().autodiff()),
        &cam,
        Rasterizer::Kernel,
        opts,
    );
    let base = upload(&data, &cpu64());
    let device = cpu64();
    for (kind, name) in PARAM_NAMES.iter().enumerate() {
        let len = analytic[kind].len();
        // Every entry for small tensors, an even sample of 24 for the SH coefficients.
        let stride = (len / 24).max(1);
        let mut fd_all = Vec::new();
        let mut ad_all = Vec::new();
        let mut kernel_all = Vec::new();
        for index in (0..len).step_by(stride) {
            let plus = loss(&perturbed(&base, kind, index, STEP), &cam, &device);
            let minus = loss(&perturbed(&base, kind, index, -STEP), &cam, &device);
            let fd = (plus - minus) / (2.0 * STEP);
            let ad = analytic[kind][index];
            assert!(
                (fd - ad).abs() <= 1e-5 * (1.0 + ad.abs()),
                "{name}[{index}]: finite difference {fd:.8e} vs reference autodiff {ad:.8e}"
            );
            fd_all.push(fd);
            ad_all.push(ad);
            kernel_all.push(kernel[kind][index]);
        }
        let scale = max_abs(&fd_all).max(1e-6);
        let kernel_err = max_abs_diff(&kernel_all, &fd_all) / scale;
        eprintln!(
            "{name}: {} entries, |fd|∞ {scale:.3e}, kernel max error / |fd|∞ = {kernel_err:.2e}",
            fd_all.len()
        );
        assert!(
            kernel_err <= 1e-4,
            "{name}: kernel gradient off by {kernel_err:.3e} of its scale"
        );
        assert!(
            scale > 1e-6,
            "{name}: gradients vanish, the test scene does not exercise it"
        );
    }
}
