//! Projection of 3D Gaussians to screen space in burn tensor ops (EWA splatting, as gsplat's
//! classic mode): camera transform, 3D covariance from scale + rotation, Jacobian of the
//! perspective map with the gsplat frustum clamp, 2D covariance with a 0.3 px blur, conic, and
//! SH colour. Autodiff differentiates all of it; both rasterizers consume [`Projected`].
//!
//! Robustness: non-finite parameters, Gaussians outside `(NEAR_PLANE, FAR_PLANE)` and degenerate
//! 2D covariances are *masked out* (opacity 0, finite placeholders, zero gradient) rather than
//! propagated; use `GaussianData::validate` to report bad input as an error instead.

use super::sh::sh_to_rgb;
use crate::camera::Camera;
use crate::gaussians::Gaussians;
use burn::tensor::{Bool, Tensor};

pub use prisplat_kernels::project::{
    BLUR_2D, FAR_PLANE, FRUSTUM_MARGIN, LOG_SCALE_LIMIT, MAX_VARIANCE_2D, NEAR_PLANE, NORM_EPS_SQ,
};

/// Screen-space Gaussians, the input of both rasterizers. All `[N, ..]`, rows aligned with the
/// Gaussians; rejected Gaussians have opacity 0 and finite placeholder values.
#[derive(Clone, Debug)]
pub struct Projected {
    /// `[N,2]` pixel coordinates of the projected centre.
    pub means2d: Tensor<2>,
    /// `[N,3]` inverse 2D covariance `(a, b, c)` = `[[a, b], [b, c]]`.
    pub conics: Tensor<2>,
    /// `[N,3]` 2D covariance `(xx, xy, yy)` in px² (blur included).
    pub cov2d: Tensor<2>,
    /// `[N,3]` RGB from the SH at the active degree.
    pub colors: Tensor<2>,
    /// `[N]` opacity in [0,1] (0 = rejected).
    pub opacities: Tensor<1>,
    /// `[N]` camera-space depth z.
    pub depths: Tensor<1>,
}

/// Logistic sigmoid in the input's own precision (burn's `activation::sigmoid` computes in
/// f32), stable at both ends: `e = exp(−|x|)`, `σ = 1/(1+e)` for x ≥ 0 and `e/(1+e)` below,
/// so neither the value nor its autodiff gradient overflows. `|x|` is `x · s` with the sign
/// `s` (+1 from 0 up) held constant: burn's `abs` has a zero gradient at exactly 0, which
/// made σ'(0) = 0 instead of ¼ (opacity logits initialised to 0 got no gradient).
pub fn sigmoid(x: Tensor<1>) -> Tensor<1> {
    let sign = x
        .clone()
        .detach()
        .greater_equal_elem(0.0)
        .float()
        .cast(x.dtype())
        .mul_scalar(2.0)
        .sub_scalar(1.0);
    let e = (x.clone() * sign).neg().exp();
    let denom = e.clone().add_scalar(1.0);
    let positive = denom.clone().recip();
    let negative = e / denom;
    positive.mask_where(x.lower_elem(0.0), negative)
}

fn column(t: &Tensor<2>, i: usize) -> Tensor<1> {
    let n = t.dims()[0];
    t.clone().slice([0..n, i..i + 1]).reshape([n])
}

/// `[N,C]` (or `[N,K,C]` flattened) → `[N]` true where every entry is finite.
fn rows_finite(t: Tensor<2>) -> Tensor<1, Bool> {
    let n = t.dims()[0];
    t.is_finite().all_dim(1).reshape([n])
}

fn zero_non_finite<const D: usize>(t: Tensor<D>) -> Tensor<D> {
    let bad = t.clone().is_finite().bool_not();
    t.mask_fill(bad, 0.0)
}

/// 3×3 matrix of `[N]` tensors.
type Mat3T = [[Tensor<1>; 3]; 3];

/// Rotation matrices of (w,x,y,z) quaternions `[N,4]`, normalised with a floor.
fn rotation_from_quats(quats: &Tensor<2>) -> Mat3T {
    let norm = quats
        .clone()
        .powi_scalar(2)
        .sum_dim(1)
        .clamp_min(NORM_EPS_SQ)
        .sqrt();
    let q = quats.clone() / norm;
    let (w, x, y, z) = (column(&q, 0), column(&q, 1), column(&q, 2), column(&q, 3));
    let two = |a: Tensor<1>| a.mul_scalar(2.0);
    let (xx, yy, zz) = (
        x.clone() * x.clone(),
        y.clone() * y.clone(),
        z.clone() * z.clone(),
    );
    let (xy, xz, yz) = (
        x.clone() * y.clone(),
        x.clone() * z.clone(),
        y.clone() * z.clone(),
    );
    let (wx, wy, wz) = (w.clone() * x, w.clone() * y, w * z);
    let one_minus = |a: Tensor<1>| a.mul_scalar(-2.0).add_scalar(1.0);
    [
        [
            one_minus(yy.clone() + zz.clone()),
            two(xy.clone() - wz.clone()),
            two(xz.clone() + wy.clone()),
        ],
        [
            two(xy + wz),
            one_minus(xx.clone() + zz),
            two(yz.clone() - wx.clone()),
        ],
        [two(xz - wy), two(yz + wx), one_minus(xx + yy)],
    ]
}

/// The camera-space covariance Σc = M'M'ᵀ of each Gaussian, `M' = W·R·S` (`r`: the
/// camera's rotation W as columns), as its six entries `[c00, c01, c02, c11, c12, c22]`, each
/// `[N]`.
fn camera_covariance(
    quats: &Tensor<2>,
    log_scales: Tensor<2>,
    r: &[[f32; 3]; 3],
) -> [Tensor<1>; 6] {
    // Camera-space factor M' = W·R·S of the covariance Σc = M' M'ᵀ.
    let rot = rotation_from_quats(quats);
    let scales = log_scales.clamp(-LOG_SCALE_LIMIT, LOG_SCALE_LIMIT).exp();
    let s = [column(&scales, 0), column(&scales, 1), column(&scales, 2)];
    let m: Mat3T = std::array::from_fn(|i| {
        std::array::from_fn(|j| {
            (rot[0][j].clone().mul_scalar(r[0][i])
                + rot[1][j].clone().mul_scalar(r[1][i])
                + rot[2][j].clone().mul_scalar(r[2][i]))
                * s[j].clone()
        })
    });
    let cov = |i: usize, j: usize| {
        m[i][0].clone() * m[j][0].clone()
            + m[i][1].clone() * m[j][1].clone()
            + m[i][2].clone() * m[j][2].clone()
    };
    [
        cov(0, 0),
        cov(0, 1),
        cov(0, 2),
        cov(1, 1),
        cov(1, 2),
        cov(2, 2),
    ]
}

/// The screen-space covariance `J Σc Jᵀ` `(a, b, c)` (each `[N]`, before the blur) from the
/// camera-space centres `xc`, `yc`, depth `z` (clamped to the valid range) and `cov`
/// ([`camera_covariance`]), with the perspective Jacobian under gsplat's frustum clamp.
fn screen_covariance(
    camera: &Camera,
    xc: &Tensor<1>,
    yc: &Tensor<1>,
    z: &Tensor<1>,
    cov: [Tensor<1>; 6],
) -> (Tensor<1>, Tensor<1>, Tensor<1>) {
    let [c00, c01, c02, c11, c12, c22] = cov;
    // Perspective Jacobian with gsplat's frustum clamp.
    let (w, h) = (camera.width as f32, camera.height as f32);
    let tan_x = 0.5 * w / camera.fx;
    let tan_y = 0.5 * h / camera.fy;
    let lim_x_pos = (w - camera.cx) / camera.fx + FRUSTUM_MARGIN * tan_x;
    let lim_x_neg = camera.cx / camera.fx + FRUSTUM_MARGIN * tan_x;
    let lim_y_pos = (h - camera.cy) / camera.fy + FRUSTUM_MARGIN * tan_y;
    let lim_y_neg = camera.cy / camera.fy + FRUSTUM_MARGIN * tan_y;
    let x_over_z = xc.clone() / z.clone();
    let y_over_z = yc.clone() / z.clone();
    let tx = x_over_z.clone().clamp(-lim_x_neg, lim_x_pos) * z.clone();
    let ty = y_over_z.clone().clamp(-lim_y_neg, lim_y_pos) * z.clone();
    let inv_z = z.clone().recip();
    let inv_z2 = inv_z.clone() * inv_z.clone();
    let j00 = inv_z.clone().mul_scalar(camera.fx);
    let j11 = inv_z.mul_scalar(camera.fy);
    let j02 = (tx * inv_z2.clone()).mul_scalar(-camera.fx);
    let j12 = (ty * inv_z2).mul_scalar(-camera.fy);

    let a = j00.clone() * j00.clone() * c00
        + (j00.clone() * j02.clone() * c02.clone()).mul_scalar(2.0)
        + j02.clone() * j02.clone() * c22.clone();
    let b = j00.clone() * j11.clone() * c01
        + j00 * j12.clone() * c02
        + j02.clone() * j11.clone() * c12.clone()
        + j02 * j12.clone() * c22.clone();
    let c = j11.clone() * j11.clone() * c11
        + (j11.clone() * j12.clone() * c12).mul_scalar(2.0)
        + j12.clone() * j12 * c22;
    (a, b, c)
}

/// Projects Gaussians into `camera` with SH evaluated up to `sh_degree` (clamped to the stored
/// degree).
pub fn project(gaussians: &Gaussians, camera: &Camera, sh_degree: u32) -> Projected {
    let means = gaussians.means.val();
    let log_scales = gaussians.log_scales.val();
    let quats = gaussians.quats.val();
    let sh = gaussians.sh_coeffs();
    let logits = gaussians.opacity_logits.val();
    let [n, k, _] = sh.dims();

    let finite = rows_finite(means.clone())
        .bool_and(rows_finite(log_scales.clone()))
        .bool_and(rows_finite(quats.clone()))
        .bool_and(rows_finite(sh.clone().reshape([n, k * 3])))
        .bool_and(logits.clone().is_finite());
    let means = zero_non_finite(means);
    let log_scales = zero_non_finite(log_scales);
    let quats = zero_non_finite(quats);
    let sh = zero_non_finite(sh);
    let logits = zero_non_finite(logits);

    // Camera-space centres.
    let r = camera.rotation.to_cols_array_2d(); // r[col][row]
    let t = camera.translation.to_array();
    let (mx, my, mz) = (column(&means, 0), column(&means, 1), column(&means, 2));
    let cam_axis = |row: usize| {
        mx.clone().mul_scalar(r[0][row])
            + my.clone().mul_scalar(r[1][row])
            + mz.clone().mul_scalar(r[2][row])
            + t[row] as f64
    };
    let (xc, yc, zc) = (cam_axis(0), cam_axis(1), cam_axis(2));
    let depth_ok = zc
        .clone()
        .greater_elem(NEAR_PLANE)
        .bool_and(zc.clone().lower_elem(FAR_PLANE));
    let z = zc.clone().mask_fill(depth_ok.clone().bool_not(), 1.0);

    let cov = camera_covariance(&quats, log_scales, &r);
    let (a, b, c) = screen_covariance(camera, &xc, &yc, &z, cov);
    let x_over_z = xc.clone() / z.clone();
    let y_over_z = yc.clone() / z.clone();
    let a = a.add_scalar(BLUR_2D);
    let c = c.add_scalar(BLUR_2D);
    // Uniform shrink of huge covariances (keeps the shape, keeps det in range), a constant
    // of the backward as in the kernel (`prisplat_kernels::project`).
    let shrink = (a
        .clone()
        .max_pair(c.clone())
        .recip()
        .mul_scalar(MAX_VARIANCE_2D))
    .clamp_max(1.0)
    .detach();
    let (a, b, c) = (a * shrink.clone(), b * shrink.clone(), c * shrink);
    let det = a.clone() * c.clone() - b.clone() * b.clone();
    let det_ok = det
        .clone()
        .greater_elem(0.0)
        .bool_and(det.clone().is_finite());
    let valid = finite.bool_and(depth_ok).bool_and(det_ok);
    let invalid = valid.clone().bool_not();
    let det = det.mask_fill(invalid.clone(), 1.0);
    let inv_det = det.recip();
    let conics = Tensor::stack(
        vec![
            c.clone() * inv_det.clone(),
            b.clone().neg() * inv_det.clone(),
            a.clone() * inv_det,
        ],
        1,
    );
    let cov2d = Tensor::stack(vec![a, b, c], 1);
    let means2d = Tensor::stack(
        vec![
            x_over_z.mul_scalar(camera.fx).add_scalar(camera.cx),
            y_over_z.mul_scalar(camera.fy).add_scalar(camera.cy),
        ],
        1,
    );

    // View-dependent colour.
    let centre = camera.center().to_array();
    let dx = mx.sub_scalar(centre[0]);
    let dy = my.sub_scalar(centre[1]);
    let dz = mz.sub_scalar(centre[2]);
    let inv_len = (dx.clone() * dx.clone() + dy.clone() * dy.clone() + dz.clone() * dz.clone())
        .clamp_min(NORM_EPS_SQ)
        .sqrt()
        .recip();
    let degree = sh_degree.min(gaussians.sh_degree());
    let colors = sh_to_rgb(
        sh,
        dx * inv_len.clone(),
        dy * inv_len.clone(),
        dz * inv_len,
        degree,
    );

    let invalid2 = invalid.clone().unsqueeze_dim::<2>(1);
    let opacities = sigmoid(logits).mask_fill(invalid.clone(), 0.0);
    Projected {
        means2d: means2d.mask_fill(invalid2.clone().expand([n, 2]), 0.0),
        conics: conics.mask_fill(invalid2.clone().expand([n, 3]), 0.0),
        cov2d: cov2d.mask_fill(invalid2.clone().expand([n, 3]), 0.0),
        colors: colors.mask_fill(invalid2.expand([n, 3]), 0.0),
        opacities,
        depths: zc.mask_fill(invalid, 0.0),
    }
}
