//! Projection of 3D Gaussians to screen space (EWA, gsplat classic mode) and its backward pass,
//! one thread per Gaussian. Mirrors `prisplat::render::project` (the tensor-op version, which
//! is the test oracle) operation for operation; the one difference: the uniform shrink of huge
//! 2D covariances is treated as a constant in the backward.
//!
//! Buffers: `means [N,3]`, `log_scales [N,3]`, `quats [N,4]` (w,x,y,z), `sh_dc [N,1,3]`,
//! `sh_rest [N,K−1,3]` (a 1-element placeholder when K = 1),
//! `logits [N]` in; one packed `[N, PROJECTED_WIDTH]` out (centre, conic, colour, opacity,
//! depth: see the `P_*` columns), so autodiff sees a single differentiable output. Rejected Gaussians (non-finite input, outside the depth range, degenerate
//! covariance) get zeros everywhere (opacity 0) and zero gradients.

// `!(x > 0)` is deliberate: it rejects NaN as well.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use cubecl::prelude::*;

/// Near clipping depth in camera units (gsplat default `near_plane = 0.01`).
pub const NEAR_PLANE: f32 = 0.01;
/// Far clipping depth (gsplat default `far_plane = 1e10`).
pub const FAR_PLANE: f32 = 1e10;
/// Blur added to the 2D covariance diagonal, px² (gsplat `eps2d`).
pub const BLUR_2D: f32 = 0.3;
/// Frustum margin of the Jacobian clamp as a fraction of the half field of view (gsplat 0.3:
/// positions are clamped to 1.3× the image half-extent before computing J).
pub const FRUSTUM_MARGIN: f32 = 0.3;
/// Largest 2D variance kept, px² (σ = 10⁴ px, flat across any image). Larger covariances are
/// scaled down uniformly (shape kept) so the determinant stays inside f32 range.
pub const MAX_VARIANCE_2D: f32 = 1e8;
/// Log-scales are clamped to `±LOG_SCALE_LIMIT` (scales 1e-13 … 1e13 world units) so that
/// squared scales and their products with the Jacobian stay finite in f32.
pub const LOG_SCALE_LIMIT: f32 = 30.0;
/// Squared-norm floor of quaternions and view directions.
pub const NORM_EPS_SQ: f32 = 1e-24;

/// Coefficients of the highest SH degree the kernels evaluate (degree 3: (3 + 1)² = 16).
const SH_MAX_COEFFS: usize = 16;

/// SH constants (3DGS basis and signs).
const SH_C0: f32 = 0.282_094_8;
const SH_C1: f32 = 0.488_602_5;
const SH_C2_0: f32 = 1.092_548_4;
const SH_C2_1: f32 = -1.092_548_4;
const SH_C2_2: f32 = 0.315_391_57;
const SH_C2_3: f32 = -1.092_548_4;
const SH_C2_4: f32 = 0.546_274_2;
const SH_C3_0: f32 = -0.590_043_6;
const SH_C3_1: f32 = 2.890_611_4;
const SH_C3_2: f32 = -0.457_045_8;
const SH_C3_3: f32 = 0.373_176_33;
const SH_C3_4: f32 = -0.457_045_8;
const SH_C3_5: f32 = 1.445_305_7;
const SH_C3_6: f32 = -0.590_043_6;

/// Pinhole camera (world-to-camera `p_c = R p + t`), image size and the SH layout.
#[derive(CubeLaunch, CubeType)]
pub struct ProjectionCamera {
    /// Row-major world-to-camera rotation.
    pub r00: f32,
    pub r01: f32,
    pub r02: f32,
    pub r10: f32,
    pub r11: f32,
    pub r12: f32,
    pub r20: f32,
    pub r21: f32,
    pub r22: f32,
    /// Translation.
    pub t0: f32,
    pub t1: f32,
    pub t2: f32,
    /// Camera centre in world coordinates.
    pub cam_x: f32,
    pub cam_y: f32,
    pub cam_z: f32,
    /// Intrinsics, pixels.
    pub fx: f32,
    pub fy: f32,
    pub cx: f32,
    pub cy: f32,
    /// Image size, pixels.
    pub width: f32,
    pub height: f32,
    /// SH coefficients stored per channel (K) and used ((d+1)², ≤ K).
    pub sh_stored: u32,
    pub sh_used: u32,
}

/// Logistic sigmoid, stable at both ends (same form as `prisplat::render::project::sigmoid`).
#[cube]
fn sigmoid(x: f32) -> f32 {
    let e = f32::exp(-f32::abs(x));
    let mut o = 1.0f32 / (1.0f32 + e);
    if x < 0.0f32 {
        o = e / (1.0f32 + e);
    }
    o
}

/// IEEE exponent bits of f32: all ones for infinities and NaNs.
const F32_EXPONENT_MASK: u32 = 0x7f80_0000;

/// Whether `x` is finite, from its exponent bits: shader compilers may assume NaN never occurs
/// and fold comparisons such as `|x| ≤ MAX` (which only reject NaN by IEEE rules), so the
/// guard does not rely on NaN comparisons.
#[cube]
pub fn finite(x: f32) -> bool {
    (u32::reinterpret(x) & F32_EXPONENT_MASK) != F32_EXPONENT_MASK
}

/// Real SH basis value `k` (0..16) at unit direction (x, y, z).
#[cube]
fn sh_basis(k: u32, x: f32, y: f32, z: f32) -> f32 {
    let xx = x * x;
    let yy = y * y;
    let zz = z * z;
    let mut b = 0.0f32;
    if k == 0u32 {
        b = SH_C0;
    } else if k == 1u32 {
        b = -SH_C1 * y;
    } else if k == 2u32 {
        b = SH_C1 * z;
    } else if k == 3u32 {
        b = -SH_C1 * x;
    } else if k == 4u32 {
        b = SH_C2_0 * x * y;
    } else if k == 5u32 {
        b = SH_C2_1 * y * z;
    } else if k == 6u32 {
        b = SH_C2_2 * (2.0f32 * zz - xx - yy);
    } else if k == 7u32 {
        b = SH_C2_3 * x * z;
    } else if k == 8u32 {
        b = SH_C2_4 * (xx - yy);
    } else if k == 9u32 {
        b = SH_C3_0 * y * (3.0f32 * xx - yy);
    } else if k == 10u32 {
        b = SH_C3_1 * x * y * z;
    } else if k == 11u32 {
        b = SH_C3_2 * y * (4.0f32 * zz - xx - yy);
    } else if k == 12u32 {
        b = SH_C3_3 * z * (2.0f32 * zz - 3.0f32 * xx - 3.0f32 * yy);
    } else if k == 13u32 {
        b = SH_C3_4 * x * (4.0f32 * zz - xx - yy);
    } else if k == 14u32 {
        b = SH_C3_5 * z * (xx - yy);
    } else if k == 15u32 {
        b = SH_C3_6 * x * (xx - 3.0f32 * yy);
    }
    b
}

/// Gradient of SH basis `k` w.r.t. the direction components, scaled by `w`, added to `acc`
/// (`acc[0..3]`).
#[cube]
fn sh_basis_grad(k: u32, x: f32, y: f32, z: f32, w: f32, acc: &mut Array<f32>) {
    let xx = x * x;
    let yy = y * y;
    let zz = z * z;
    let mut gx = 0.0f32;
    let mut gy = 0.0f32;
    let mut gz = 0.0f32;
    if k == 1u32 {
        gy = -SH_C1;
    } else if k == 2u32 {
        gz = SH_C1;
    } else if k == 3u32 {
        gx = -SH_C1;
    } else if k == 4u32 {
        gx = SH_C2_0 * y;
        gy = SH_C2_0 * x;
    } else if k == 5u32 {
        gy = SH_C2_1 * z;
        gz = SH_C2_1 * y;
    } else if k == 6u32 {
        gx = -2.0f32 * SH_C2_2 * x;
        gy = -2.0f32 * SH_C2_2 * y;
        gz = 4.0f32 * SH_C2_2 * z;
    } else if k == 7u32 {
        gx = SH_C2_3 * z;
        gz = SH_C2_3 * x;
    } else if k == 8u32 {
        gx = 2.0f32 * SH_C2_4 * x;
        gy = -2.0f32 * SH_C2_4 * y;
    } else if k == 9u32 {
        gx = 6.0f32 * SH_C3_0 * x * y;
        gy = SH_C3_0 * (3.0f32 * xx - 3.0f32 * yy);
    } else if k == 10u32 {
        gx = SH_C3_1 * y * z;
        gy = SH_C3_1 * x * z;
        gz = SH_C3_1 * x * y;
    } else if k == 11u32 {
        gx = -2.0f32 * SH_C3_2 * x * y;
        gy = SH_C3_2 * (4.0f32 * zz - xx - 3.0f32 * yy);
        gz = 8.0f32 * SH_C3_2 * y * z;
    } else if k == 12u32 {
        gx = -6.0f32 * SH_C3_3 * x * z;
        gy = -6.0f32 * SH_C3_3 * y * z;
        gz = SH_C3_3 * (6.0f32 * zz - 3.0f32 * xx - 3.0f32 * yy);
    } else if k == 13u32 {
        gx = SH_C3_4 * (4.0f32 * zz - 3.0f32 * xx - yy);
        gy = -2.0f32 * SH_C3_4 * x * y;
        gz = 8.0f32 * SH_C3_4 * x * z;
    } else if k == 14u32 {
        gx = 2.0f32 * SH_C3_5 * x * z;
        gy = -2.0f32 * SH_C3_5 * y * z;
        gz = SH_C3_5 * (xx - yy);
    } else if k == 15u32 {
        gx = SH_C3_6 * (3.0f32 * xx - 3.0f32 * yy);
        gy = -6.0f32 * SH_C3_6 * x * y;
    }
    acc[0] += w * gx;
    acc[1] += w * gy;
    acc[2] += w * gz;
}

/// Columns of the packed projection output `[N, PROJECTED_WIDTH]`.
pub const PROJECTED_WIDTH: usize = 10;
/// Column of the projected centre (x, y), pixels.
pub const P_MEAN2D: usize = 0;
/// Columns of the conic (a, b, c).
pub const P_CONIC: usize = 2;
/// Columns of the RGB colour.
pub const P_COLOR: usize = 5;
/// Column of the opacity.
pub const P_OPACITY: usize = 8;
/// Column of the camera-space depth (not differentiated).
pub const P_DEPTH: usize = 9;

// Offsets of the per-Gaussian intermediates kept in a local array by `forward_state`.
const S_X: usize = 0; // camera-space position x, y, z: 0..3
const S_Q: usize = 3; // normalised quaternion w, x, y, z: 3..7
const S_QNORM: usize = 7; // norm used to normalise
const S_QFLOOR: usize = 8; // 1 when the squared norm hit NORM_EPS_SQ
const S_SCALE: usize = 9; // scales: 9..12
const S_LSOK: usize = 12; // 1 when the log-scale is inside the clamp: 12..15
const S_M: usize = 15; // camera-space factor M' = W R S, row-major: 15..24
const S_R: usize = 24; // rotation R(q), row-major: 24..33
const S_J: usize = 33; // j00, j02, j11, j12: 33..37
const S_FREE: usize = 37; // 1 when x/z (37), y/z (38) are inside the frustum clamp
const S_LIM: usize = 39; // the clamp limit hit (signed) for x (39), y (40)
const S_SHRINK: usize = 41; // uniform covariance shrink factor
const S_CONIC: usize = 42; // conic a, b, c: 42..45
const S_DIR: usize = 45; // unit view direction: 45..48
const S_DLEN: usize = 48; // direction length used
const S_DFLOOR: usize = 49; // 1 when the direction norm was floored
const S_COV: usize = 50; // camera-space covariance 00,01,02,11,12,22: 50..56
const STATE_LEN: usize = 56;

/// Everything of one Gaussian's projection but its colour; returns false when it is rejected.
#[cube]
fn forward_state(
    means: &[f32],
    log_scales: &[f32],
    quats: &[f32],
    logits: &[f32],
    g: usize,
    cam: &ProjectionCamera,
    st: &mut Array<f32>,
) -> bool {
    let mx = means[3 * g];
    let my = means[3 * g + 1];
    let mz = means[3 * g + 2];
    let mut ok = finite(mx) && finite(my) && finite(mz) && finite(logits[g]);
    for i in 0..3usize {
        ok = ok && finite(log_scales[3 * g + i]);
    }
    for i in 0..4usize {
        ok = ok && finite(quats[4 * g + i]);
    }
    let x = cam.r00 * mx + cam.r01 * my + cam.r02 * mz + cam.t0;
    let y = cam.r10 * mx + cam.r11 * my + cam.r12 * mz + cam.t1;
    let z = cam.r20 * mx + cam.r21 * my + cam.r22 * mz + cam.t2;
    ok = ok && z > NEAR_PLANE && z < FAR_PLANE;
    st[S_X] = x;
    st[S_X + 1] = y;
    st[S_X + 2] = z;
    // Rotation from the normalised quaternion.
    let qw0 = quats[4 * g];
    let qx0 = quats[4 * g + 1];
    let qy0 = quats[4 * g + 2];
    let qz0 = quats[4 * g + 3];
    let n2 = qw0 * qw0 + qx0 * qx0 + qy0 * qy0 + qz0 * qz0;
    let mut floor = 0.0f32;
    if !(n2 > NORM_EPS_SQ) {
        floor = 1.0f32;
    }
    let norm = f32::sqrt(f32::max(n2, NORM_EPS_SQ));
    let (w, qx, qy, qz) = (qw0 / norm, qx0 / norm, qy0 / norm, qz0 / norm);
    st[S_Q] = w;
    st[S_Q + 1] = qx;
    st[S_Q + 2] = qy;
    st[S_Q + 3] = qz;
    st[S_QNORM] = norm;
    st[S_QFLOOR] = floor;
    st[S_R] = 1.0f32 - 2.0f32 * (qy * qy + qz * qz);
    st[S_R + 1] = 2.0f32 * (qx * qy - w * qz);
    st[S_R + 2] = 2.0f32 * (qx * qz + w * qy);
    st[S_R + 3] = 2.0f32 * (qx * qy + w * qz);
    st[S_R + 4] = 1.0f32 - 2.0f32 * (qx * qx + qz * qz);
    st[S_R + 5] = 2.0f32 * (qy * qz - w * qx);
    st[S_R + 6] = 2.0f32 * (qx * qz - w * qy);
    st[S_R + 7] = 2.0f32 * (qy * qz + w * qx);
    st[S_R + 8] = 1.0f32 - 2.0f32 * (qx * qx + qy * qy);
    for j in 0..3usize {
        let ls = log_scales[3 * g + j];
        let mut inside = 0.0f32;
        if ls > -LOG_SCALE_LIMIT && ls < LOG_SCALE_LIMIT {
            inside = 1.0f32;
        }
        st[S_LSOK + j] = inside;
        st[S_SCALE + j] = f32::exp(f32::clamp(ls, -LOG_SCALE_LIMIT, LOG_SCALE_LIMIT));
    }
    // M' = W R S (W = camera rotation).
    for i in 0..3usize {
        let mut w0 = cam.r00;
        let mut w1 = cam.r01;
        let mut w2 = cam.r02;
        if i == 1 {
            w0 = cam.r10;
            w1 = cam.r11;
            w2 = cam.r12;
        } else if i == 2 {
            w0 = cam.r20;
            w1 = cam.r21;
            w2 = cam.r22;
        }
        for j in 0..3usize {
            st[S_M + 3 * i + j] =
                (w0 * st[S_R + j] + w1 * st[S_R + 3 + j] + w2 * st[S_R + 6 + j]) * st[S_SCALE + j];
        }
    }
    // Σc = M' M'ᵀ (upper triangle 00, 01, 02, 11, 12, 22).
    let mut idx = 0usize;
    for i in 0..3usize {
        for j in i..3usize {
            st[S_COV + idx] = st[S_M + 3 * i] * st[S_M + 3 * j]
                + st[S_M + 3 * i + 1] * st[S_M + 3 * j + 1]
                + st[S_M + 3 * i + 2] * st[S_M + 3 * j + 2];
            idx += 1;
        }
    }
    // Jacobian with the frustum clamp.
    let tan_x = 0.5f32 * cam.width / cam.fx;
    let tan_y = 0.5f32 * cam.height / cam.fy;
    let lim_x_pos = (cam.width - cam.cx) / cam.fx + FRUSTUM_MARGIN * tan_x;
    let lim_x_neg = cam.cx / cam.fx + FRUSTUM_MARGIN * tan_x;
    let lim_y_pos = (cam.height - cam.cy) / cam.fy + FRUSTUM_MARGIN * tan_y;
    let lim_y_neg = cam.cy / cam.fy + FRUSTUM_MARGIN * tan_y;
    let xz = x / z;
    let yz = y / z;
    let cxz = f32::clamp(xz, -lim_x_neg, lim_x_pos);
    let cyz = f32::clamp(yz, -lim_y_neg, lim_y_pos);
    let mut free_x = 0.0f32;
    if xz > -lim_x_neg && xz < lim_x_pos {
        free_x = 1.0f32;
    }
    let mut free_y = 0.0f32;
    if yz > -lim_y_neg && yz < lim_y_pos {
        free_y = 1.0f32;
    }
    st[S_FREE] = free_x;
    st[S_FREE + 1] = free_y;
    st[S_LIM] = cxz;
    st[S_LIM + 1] = cyz;
    let tx = cxz * z;
    let ty = cyz * z;
    let iz = 1.0f32 / z;
    let j00 = cam.fx * iz;
    let j11 = cam.fy * iz;
    let j02 = -cam.fx * tx * iz * iz;
    let j12 = -cam.fy * ty * iz * iz;
    st[S_J] = j00;
    st[S_J + 1] = j02;
    st[S_J + 2] = j11;
    st[S_J + 3] = j12;
    let (c00, c01, c02) = (st[S_COV], st[S_COV + 1], st[S_COV + 2]);
    let (c11, c12, c22) = (st[S_COV + 3], st[S_COV + 4], st[S_COV + 5]);
    // J Σ Jᵀ with J divided by its largest entry s (≥ 1), so the products stay finite even at
    // a small depth, a large focal length and log-scales near their limit (there `a` would be
    // inf and `inf · shrink` NaN, silently dropping the Gaussian); then the shrink, which
    // equals min(1, MAX_VARIANCE_2D / max(a, c)) of the unscaled values.
    let s = f32::max(
        1.0f32,
        f32::max(
            f32::max(f32::abs(j00), f32::abs(j02)),
            f32::max(f32::abs(j11), f32::abs(j12)),
        ),
    );
    let (u00, u02, u11, u12) = (j00 / s, j02 / s, j11 / s, j12 / s);
    let s2 = s * s;
    let blur = BLUR_2D / s2;
    let a = u00 * u00 * c00 + 2.0f32 * u00 * u02 * c02 + u02 * u02 * c22 + blur;
    let b = u00 * u11 * c01 + u00 * u12 * c02 + u02 * u11 * c12 + u02 * u12 * c22;
    let c = u11 * u11 * c11 + 2.0f32 * u11 * u12 * c12 + u12 * u12 * c22 + blur;
    let factor = f32::min(s2, MAX_VARIANCE_2D / f32::max(a, c));
    st[S_SHRINK] = factor / s2;
    let (a, b, c) = (a * factor, b * factor, c * factor);
    let det = a * c - b * b;
    ok = ok && det > 0.0f32 && finite(det);
    st[S_CONIC] = c / det;
    st[S_CONIC + 1] = -b / det;
    st[S_CONIC + 2] = a / det;
    // View direction.
    let dx = mx - cam.cam_x;
    let dy = my - cam.cam_y;
    let dz = mz - cam.cam_z;
    let d2 = dx * dx + dy * dy + dz * dz;
    let mut dfloor = 0.0f32;
    if !(d2 > NORM_EPS_SQ) {
        dfloor = 1.0f32;
    }
    let dlen = f32::sqrt(f32::max(d2, NORM_EPS_SQ));
    st[S_DIR] = dx / dlen;
    st[S_DIR + 1] = dy / dlen;
    st[S_DIR + 2] = dz / dlen;
    st[S_DLEN] = dlen;
    st[S_DFLOOR] = dfloor;
    ok
}

/// SH coefficient `k` of channel `c` of Gaussian `g`: the DC band lives in `sh_dc [N,1,3]`,
/// bands 1.. in `sh_rest [N,K−1,3]` (two tensors because 3DGS trains them at different
/// learning rates, so the trainer never concatenates or splits them).
#[cube]
fn sh_coeff(
    sh_dc: &[f32],
    sh_rest: &[f32],
    g: usize,
    k: u32,
    c: usize,
    cam: &ProjectionCamera,
) -> f32 {
    if k == 0 {
        sh_dc[3 * g + c]
    } else {
        let rest = cam.sh_stored as usize - 1;
        sh_rest[(g * rest + k as usize - 1) * 3 + c]
    }
}

/// Whether every stored SH coefficient of Gaussian `g` is finite.
#[cube]
fn sh_finite(sh_dc: &[f32], sh_rest: &[f32], g: usize, cam: &ProjectionCamera) -> bool {
    let mut ok = true;
    for c in 0..3usize {
        ok = ok && finite(sh_dc[3 * g + c]);
    }
    let rest = cam.sh_stored as usize - 1;
    for i in 0..rest * 3 {
        ok = ok && finite(sh_rest[g * rest * 3 + i]);
    }
    ok
}

/// Per-Gaussian projection. Launch one thread per Gaussian (elementwise).
#[cube(launch)]
pub fn project_forward(
    means: &[f32],
    log_scales: &[f32],
    quats: &[f32],
    sh_dc: &[f32],
    sh_rest: &[f32],
    logits: &[f32],
    projected: &mut [f32],
    cam: ProjectionCamera,
    n: u32,
) {
    let g = ABSOLUTE_POS;
    if g >= n as usize {
        terminate!();
    }
    let mut st = Array::<f32>::new(STATE_LEN);
    let mut ok = forward_state(means, log_scales, quats, logits, g, &cam, &mut st);
    ok = ok && sh_finite(sh_dc, sh_rest, g, &cam);
    let out = g * PROJECTED_WIDTH;
    for i in 0..PROJECTED_WIDTH {
        projected[out + i] = 0.0f32;
    }
    if ok {
        let (x, y, z) = (st[S_X], st[S_X + 1], st[S_X + 2]);
        projected[out + P_MEAN2D] = cam.fx * x / z + cam.cx;
        projected[out + P_MEAN2D + 1] = cam.fy * y / z + cam.cy;
        projected[out + P_CONIC] = st[S_CONIC];
        projected[out + P_CONIC + 1] = st[S_CONIC + 1];
        projected[out + P_CONIC + 2] = st[S_CONIC + 2];
        let (ux, uy, uz) = (st[S_DIR], st[S_DIR + 1], st[S_DIR + 2]);
        // One basis evaluation per band coefficient, shared by the three channels.
        let mut rgb = Array::<f32>::new(3usize);
        for c in 0..3usize {
            rgb[c] = 0.5f32;
        }
        for k in 0..cam.sh_used {
            let basis = sh_basis(k, ux, uy, uz);
            for c in 0..3usize {
                rgb[c] += basis * sh_coeff(sh_dc, sh_rest, g, k, c, &cam);
            }
        }
        for c in 0..3usize {
            projected[out + P_COLOR + c] = f32::max(rgb[c], 0.0f32);
        }
        projected[out + P_OPACITY] = sigmoid(logits[g]);
        projected[out + P_DEPTH] = z;
    }
}

/// Backward of [`project_forward`]: per Gaussian, from the gradients of the projected
/// quantities to those of the parameters (no atomics: one thread owns one Gaussian).
#[cube(launch)]
pub fn project_backward(
    means: &[f32],
    log_scales: &[f32],
    quats: &[f32],
    sh_dc: &[f32],
    sh_rest: &[f32],
    logits: &[f32],
    v_projected: &[f32],
    v_means: &mut [f32],
    v_log_scales: &mut [f32],
    v_quats: &mut [f32],
    v_sh_dc: &mut [f32],
    v_sh_rest: &mut [f32],
    v_logits: &mut [f32],
    cam: ProjectionCamera,
    n: u32,
) {
    let g = ABSOLUTE_POS;
    if g >= n as usize {
        terminate!();
    }
    let rest = cam.sh_stored as usize - 1;
    for i in 0..3usize {
        v_means[3 * g + i] = 0.0f32;
        v_log_scales[3 * g + i] = 0.0f32;
        v_sh_dc[3 * g + i] = 0.0f32;
    }
    for i in 0..4usize {
        v_quats[4 * g + i] = 0.0f32;
    }
    for i in 0..rest * 3 {
        v_sh_rest[g * rest * 3 + i] = 0.0f32;
    }
    v_logits[g] = 0.0f32;
    let mut st = Array::<f32>::new(STATE_LEN);
    let mut ok = forward_state(means, log_scales, quats, logits, g, &cam, &mut st);
    ok = ok && sh_finite(sh_dc, sh_rest, g, &cam);
    if !ok {
        terminate!();
    }
    let vp = g * PROJECTED_WIDTH;

    // Opacity.
    let o = sigmoid(logits[g]);
    v_logits[g] = v_projected[vp + P_OPACITY] * o * (1.0f32 - o);

    // Colour: SH coefficients and the view direction.
    let (ux, uy, uz) = (st[S_DIR], st[S_DIR + 1], st[S_DIR + 2]);
    let mut v_dir = Array::<f32>::new(3usize);
    v_dir[0] = 0.0f32;
    v_dir[1] = 0.0f32;
    v_dir[2] = 0.0f32;
    // The basis values, evaluated once and kept for the coefficient gradients.
    let mut bases = Array::<f32>::new(SH_MAX_COEFFS);
    let mut v_col = Array::<f32>::new(3usize);
    for c in 0..3usize {
        v_col[c] = 0.5f32; // the colour before the clamp, then its gradient
    }
    for k in 0..cam.sh_used {
        let basis = sh_basis(k, ux, uy, uz);
        bases[k as usize] = basis;
        for c in 0..3usize {
            v_col[c] += basis * sh_coeff(sh_dc, sh_rest, g, k, c, &cam);
        }
    }
    for c in 0..3usize {
        let mut gate = 0.0f32;
        if v_col[c] > 0.0f32 {
            gate = v_projected[vp + P_COLOR + c];
        }
        v_col[c] = gate;
    }
    for k in 0..cam.sh_used {
        let basis = bases[k as usize];
        let mut w = 0.0f32;
        for c in 0..3usize {
            if k == 0 {
                v_sh_dc[3 * g + c] = basis * v_col[c];
            } else {
                v_sh_rest[(g * rest + k as usize - 1) * 3 + c] = basis * v_col[c];
            }
            w += sh_coeff(sh_dc, sh_rest, g, k, c, &cam) * v_col[c];
        }
        sh_basis_grad(k, ux, uy, uz, w, &mut v_dir);
    }
    let dlen = st[S_DLEN];
    let mut radial = 0.0f32;
    if st[S_DFLOOR] == 0.0f32 {
        radial = ux * v_dir[0] + uy * v_dir[1] + uz * v_dir[2];
    }
    let vmx_dir = (v_dir[0] - ux * radial) / dlen;
    let vmy_dir = (v_dir[1] - uy * radial) / dlen;
    let vmz_dir = (v_dir[2] - uz * radial) / dlen;

    // Conic → 2D covariance: V = −C V_C C (full symmetric matrices), times the shrink.
    let (ca, cb, cc) = (st[S_CONIC], st[S_CONIC + 1], st[S_CONIC + 2]);
    let vca = v_projected[vp + P_CONIC];
    let vcb = 0.5f32 * v_projected[vp + P_CONIC + 1];
    let vcc = v_projected[vp + P_CONIC + 2];
    // T = V_C C
    let t00 = vca * ca + vcb * cb;
    let t01 = vca * cb + vcb * cc;
    let t10 = vcb * ca + vcc * cb;
    let t11 = vcb * cb + vcc * cc;
    let shrink = st[S_SHRINK];
    let v00 = -(ca * t00 + cb * t10) * shrink;
    let v01 = -(ca * t01 + cb * t11) * shrink;
    let v11 = -(cb * t01 + cc * t11) * shrink;

    // cov2d = J Σc Jᵀ.
    let (j00, j02, j11, j12) = (st[S_J], st[S_J + 1], st[S_J + 2], st[S_J + 3]);
    let (c00, c01, c02) = (st[S_COV], st[S_COV + 1], st[S_COV + 2]);
    let (c11, c12, c22) = (st[S_COV + 3], st[S_COV + 4], st[S_COV + 5]);
    // Jᵀ V (3×2).
    let a00 = j00 * v00;
    let a01 = j00 * v01;
    let a10 = j11 * v01;
    let a11 = j11 * v11;
    let a20 = j02 * v00 + j12 * v01;
    let a21 = j02 * v01 + j12 * v11;
    // v_Σc = (Jᵀ V) J, J rows (j00, 0, j02), (0, j11, j12).
    let s00 = a00 * j00;
    let s01 = a01 * j11;
    let s02 = a00 * j02 + a01 * j12;
    let s11 = a11 * j11;
    let s12 = a10 * j02 + a11 * j12;
    let s22 = a20 * j02 + a21 * j12;
    let s10 = a10 * j00;
    let s20 = a20 * j00;
    let s21 = a21 * j11;
    // v_J = 2 V J Σc; J Σc rows: j00 Σ0 + j02 Σ2, j11 Σ1 + j12 Σ2.
    let js00 = j00 * c00 + j02 * c02;
    let js02 = j00 * c02 + j02 * c22;
    let js11 = j11 * c11 + j12 * c12;
    let js12 = j11 * c12 + j12 * c22;
    let js10 = j11 * c01 + j12 * c02;
    let js01 = j00 * c01 + j02 * c12;
    let v_j00 = 2.0f32 * (v00 * js00 + v01 * js10);
    let v_j02 = 2.0f32 * (v00 * js02 + v01 * js12);
    let v_j11 = 2.0f32 * (v01 * js01 + v11 * js11);
    let v_j12 = 2.0f32 * (v01 * js02 + v11 * js12);

    // J and the projected centre → camera-space position.
    let (x, y, z) = (st[S_X], st[S_X + 1], st[S_X + 2]);
    let iz = 1.0f32 / z;
    let iz2 = iz * iz;
    let tx = st[S_LIM] * z;
    let ty = st[S_LIM + 1] * z;
    let mut v_x = 0.0f32;
    let mut v_y = 0.0f32;
    let mut v_z = -cam.fx * iz2 * v_j00 - cam.fy * iz2 * v_j11;
    v_z += 2.0f32 * (cam.fx * tx * v_j02 + cam.fy * ty * v_j12) * iz2 * iz;
    let v_tx = -cam.fx * iz2 * v_j02;
    let v_ty = -cam.fy * iz2 * v_j12;
    if st[S_FREE] == 1.0f32 {
        v_x += v_tx;
    } else {
        v_z += st[S_LIM] * v_tx;
    }
    if st[S_FREE + 1] == 1.0f32 {
        v_y += v_ty;
    } else {
        v_z += st[S_LIM + 1] * v_ty;
    }
    let v_u = v_projected[vp + P_MEAN2D];
    let v_v = v_projected[vp + P_MEAN2D + 1];
    v_x += cam.fx * iz * v_u;
    v_y += cam.fy * iz * v_v;
    v_z -= (cam.fx * x * v_u + cam.fy * y * v_v) * iz2;
    v_means[3 * g] = cam.r00 * v_x + cam.r10 * v_y + cam.r20 * v_z + vmx_dir;
    v_means[3 * g + 1] = cam.r01 * v_x + cam.r11 * v_y + cam.r21 * v_z + vmy_dir;
    v_means[3 * g + 2] = cam.r02 * v_x + cam.r12 * v_y + cam.r22 * v_z + vmz_dir;

    // Σc = M' M'ᵀ → v_M' = 2 v_Σc M' (v_Σc as a full matrix).
    let mut vs = Array::<f32>::new(9usize);
    vs[0] = s00;
    vs[1] = s01;
    vs[2] = s02;
    vs[3] = s10;
    vs[4] = s11;
    vs[5] = s12;
    vs[6] = s20;
    vs[7] = s21;
    vs[8] = s22;
    let mut vmp = Array::<f32>::new(9usize);
    for i in 0..3usize {
        for j in 0..3usize {
            vmp[3 * i + j] = (vs[3 * i] + vs[i]) * st[S_M + j]
                + (vs[3 * i + 1] + vs[3 + i]) * st[S_M + 3 + j]
                + (vs[3 * i + 2] + vs[6 + i]) * st[S_M + 6 + j];
        }
    }
    // M' = W M → v_M = Wᵀ v_M'; M = R S → v_R, v_s.
    let mut vr = Array::<f32>::new(9usize);
    for j in 0..3usize {
        let mut v_scale = 0.0f32;
        for i in 0..3usize {
            let vm = select_w(&cam, 0usize, i) * vmp[j]
                + select_w(&cam, 1usize, i) * vmp[3 + j]
                + select_w(&cam, 2usize, i) * vmp[6 + j];
            vr[3 * i + j] = vm * st[S_SCALE + j];
            v_scale += vm * st[S_R + 3 * i + j];
        }
        v_log_scales[3 * g + j] = v_scale * st[S_SCALE + j] * st[S_LSOK + j];
    }
    // R(q̂) → q̂.
    let (w, qx, qy, qz) = (st[S_Q], st[S_Q + 1], st[S_Q + 2], st[S_Q + 3]);
    let vw = 2.0f32 * (qx * (vr[7] - vr[5]) + qy * (vr[2] - vr[6]) + qz * (vr[3] - vr[1]));
    let vx = 2.0f32
        * (-2.0f32 * qx * (vr[4] + vr[8])
            + qy * (vr[3] + vr[1])
            + qz * (vr[6] + vr[2])
            + w * (vr[7] - vr[5]));
    let vy = 2.0f32
        * (qx * (vr[3] + vr[1]) - 2.0f32 * qy * (vr[0] + vr[8])
            + qz * (vr[7] + vr[5])
            + w * (vr[2] - vr[6]));
    let vz = 2.0f32
        * (qx * (vr[6] + vr[2]) + qy * (vr[7] + vr[5]) - 2.0f32 * qz * (vr[0] + vr[4])
            + w * (vr[3] - vr[1]));
    let norm = st[S_QNORM];
    let mut dot = 0.0f32;
    if st[S_QFLOOR] == 0.0f32 {
        dot = w * vw + qx * vx + qy * vy + qz * vz;
    }
    v_quats[4 * g] = (vw - w * dot) / norm;
    v_quats[4 * g + 1] = (vx - qx * dot) / norm;
    v_quats[4 * g + 2] = (vy - qy * dot) / norm;
    v_quats[4 * g + 3] = (vz - qz * dot) / norm;
}

/// Entry (row, col) of the camera rotation W.
#[cube]
fn select_w(cam: &ProjectionCamera, row: usize, col: usize) -> f32 {
    let mut v = cam.r00;
    if row == 0 && col == 1 {
        v = cam.r01;
    } else if row == 0 && col == 2 {
        v = cam.r02;
    } else if row == 1 && col == 0 {
        v = cam.r10;
    } else if row == 1 && col == 1 {
        v = cam.r11;
    } else if row == 1 && col == 2 {
        v = cam.r12;
    } else if row == 2 && col == 0 {
        v = cam.r20;
    } else if row == 2 && col == 1 {
        v = cam.r21;
    } else if row == 2 && col == 2 {
        v = cam.r22;
    }
    v
}
