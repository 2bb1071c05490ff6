//! Real spherical harmonics up to degree 3 (the 3DGS / gsplat basis and sign convention).

use burn::tensor::Tensor;

/// Degree-0 constant `1 / (2√π)`.
pub const SH_C0: f64 = 0.282_094_791_773_878_14;
const SH_C1: f64 = 0.488_602_511_902_919_9;
const SH_C2: [f64; 5] = [
    1.092_548_430_592_079_2,
    -1.092_548_430_592_079_2,
    0.315_391_565_252_520_05,
    -1.092_548_430_592_079_2,
    0.546_274_215_296_039_6,
];
const SH_C3: [f64; 7] = [
    -0.590_043_589_926_643_5,
    2.890_611_442_640_554,
    -0.457_045_799_464_465_8,
    0.373_176_332_590_115_4,
    -0.457_045_799_464_465_8,
    1.445_305_721_320_277,
    -0.590_043_589_926_643_5,
];

/// SH basis values `[N,(d+1)²]` for unit directions given as three `[N]` tensors.
pub fn sh_basis(x: Tensor<1>, y: Tensor<1>, z: Tensor<1>, degree: u32) -> Tensor<2> {
    let ones = x.ones_like();
    let mut basis = vec![ones.mul_scalar(SH_C0)];
    if degree >= 1 {
        basis.push(y.clone().mul_scalar(-SH_C1));
        basis.push(z.clone().mul_scalar(SH_C1));
        basis.push(x.clone().mul_scalar(-SH_C1));
    }
    if degree >= 2 {
        let (xx, yy, zz) = (
            x.clone() * x.clone(),
            y.clone() * y.clone(),
            z.clone() * z.clone(),
        );
        basis.push((x.clone() * y.clone()).mul_scalar(SH_C2[0]));
        basis.push((y.clone() * z.clone()).mul_scalar(SH_C2[1]));
        basis.push((zz.clone().mul_scalar(2.0) - xx.clone() - yy.clone()).mul_scalar(SH_C2[2]));
        basis.push((x.clone() * z.clone()).mul_scalar(SH_C2[3]));
        basis.push((xx.clone() - yy.clone()).mul_scalar(SH_C2[4]));
        if degree >= 3 {
            basis
                .push((y.clone() * (xx.clone().mul_scalar(3.0) - yy.clone())).mul_scalar(SH_C3[0]));
            basis.push((x.clone() * y.clone() * z.clone()).mul_scalar(SH_C3[1]));
            let four_zz = zz.clone().mul_scalar(4.0) - xx.clone() - yy.clone();
            basis.push((y.clone() * four_zz.clone()).mul_scalar(SH_C3[2]));
            basis.push(
                (z.clone()
                    * (zz.clone().mul_scalar(2.0)
                        - xx.clone().mul_scalar(3.0)
                        - yy.clone().mul_scalar(3.0)))
                .mul_scalar(SH_C3[3]),
            );
            basis.push((x.clone() * four_zz).mul_scalar(SH_C3[4]));
            basis.push((z * (xx.clone() - yy.clone())).mul_scalar(SH_C3[5]));
            basis.push((x * (xx - yy.mul_scalar(3.0))).mul_scalar(SH_C3[6]));
        }
    }
    Tensor::stack(basis, 1)
}

/// View-dependent RGB `[N,3]` = `max(Σ_k basis_k · sh_k + 0.5, 0)` using the first `(d+1)²`
/// coefficients of `sh [N,K,3]` and unit directions `[N]`×3 (Gaussian minus camera centre).
pub fn sh_to_rgb(
    sh: Tensor<3>,
    x: Tensor<1>,
    y: Tensor<1>,
    z: Tensor<1>,
    degree: u32,
) -> Tensor<2> {
    let [n, _, _] = sh.dims();
    let basis = sh_basis(x, y, z, degree);
    let k = basis.dims()[1];
    let used = sh.slice([0..n, 0..k, 0..3]);
    let rgb = (basis.unsqueeze_dim::<3>(2) * used)
        .sum_dim(1)
        .reshape([n, 3]);
    rgb.add_scalar(0.5).clamp_min(0.0)
}
