//! Fused SSIM (zero-padded 11×11 Gaussian window, separable) forward and backward, the 3DGS
//! training loss's structural term. Layout: images `[H,W,C]` flat, `n = H·W·C`.
//!
//! Forward: [`ssim_rows`] blurs the five moment maps (a, b, a², b², ab) along x into
//! `[5][n]`; [`ssim_columns`] blurs them along y, forms the SSIM map and, per pixel, the
//! partial derivatives of the map w.r.t. the blurred moments μ_a, E[a²], E[ab] (the
//! formulation of fused-ssim, Mallick et al. 2024). Output `[4][n]`: map, ∂S/∂μ_a, ∂S/∂E[a²],
//! ∂S/∂E[ab]. Backward: [`ssim_grad_rows`] and [`ssim_grad_columns`] blur `g·∂S/∂·` with the same
//! (symmetric, zero-padded, hence self-adjoint) window and combine
//! `∂L/∂a = B(g·∂S/∂μ_a) + 2a·B(g·∂S/∂E[a²]) + b·B(g·∂S/∂E[ab])`.

use cubecl::prelude::*;

/// Taps of the SSIM window (odd; radius = taps / 2).
pub const SSIM_TAPS: u32 = 11;
/// Half-width of the window.
pub const SSIM_RADIUS: i32 = 5;
/// SSIM stabiliser C1 = (0.01·L)², L = 1.
pub const SSIM_C1: f32 = 0.0001;
/// SSIM stabiliser C2 = (0.03·L)².
pub const SSIM_C2: f32 = 0.0009;

/// Horizontal pass of the forward: `rows[k·n + i]` = Σ_dx w[dx]·m_k(x+dx) for the moments
/// m = (a, b, a², b², ab), zero outside the image.
#[cube(launch)]
pub fn ssim_rows(
    a: &[f32],
    b: &[f32],
    window: &[f32],
    rows: &mut [f32],
    width: u32,
    channels: u32,
    n: u32,
) {
    let i = ABSOLUTE_POS as u32;
    if i < n {
        let c = i % channels;
        let x = (i / channels) % width;
        let row_start = i - c - x * channels;
        let mut s0 = 0.0f32;
        let mut s1 = 0.0f32;
        let mut s2 = 0.0f32;
        let mut s3 = 0.0f32;
        let mut s4 = 0.0f32;
        for t in 0..SSIM_TAPS {
            let xx = x as i32 + t as i32 - SSIM_RADIUS;
            if xx >= 0 && xx < width as i32 {
                let j = (row_start + xx as u32 * channels + c) as usize;
                let w = window[t as usize];
                let va = a[j];
                let vb = b[j];
                s0 += w * va;
                s1 += w * vb;
                s2 += w * va * va;
                s3 += w * vb * vb;
                s4 += w * va * vb;
            }
        }
        let nn = n as usize;
        let o = i as usize;
        rows[o] = s0;
        rows[nn + o] = s1;
        rows[2 * nn + o] = s2;
        rows[3 * nn + o] = s3;
        rows[4 * nn + o] = s4;
    }
}

/// Vertical pass of the forward: the SSIM map and its partials (see the module docs).
#[cube(launch)]
pub fn ssim_columns(
    rows: &[f32],
    window: &[f32],
    out: &mut [f32],
    width: u32,
    height: u32,
    channels: u32,
    n: u32,
) {
    let i = ABSOLUTE_POS as u32;
    if i < n {
        let stride = width * channels;
        let y = i / stride;
        let base = i - y * stride;
        let nn = n as usize;
        let mut mu_a = 0.0f32;
        let mut mu_b = 0.0f32;
        let mut e_aa = 0.0f32;
        let mut e_bb = 0.0f32;
        let mut e_ab = 0.0f32;
        for t in 0..SSIM_TAPS {
            let yy = y as i32 + t as i32 - SSIM_RADIUS;
            if yy >= 0 && yy < height as i32 {
                let j = (base + yy as u32 * stride) as usize;
                let w = window[t as usize];
                mu_a += w * rows[j];
                mu_b += w * rows[nn + j];
                e_aa += w * rows[2 * nn + j];
                e_bb += w * rows[3 * nn + j];
                e_ab += w * rows[4 * nn + j];
            }
        }
        let var_a = e_aa - mu_a * mu_a;
        let var_b = e_bb - mu_b * mu_b;
        let cov = e_ab - mu_a * mu_b;
        let num_l = 2.0 * mu_a * mu_b + SSIM_C1;
        let num_c = 2.0 * cov + SSIM_C2;
        let den_l = mu_a * mu_a + mu_b * mu_b + SSIM_C1;
        let den_c = var_a + var_b + SSIM_C2;
        let den = den_l * den_c;
        let map = num_l * num_c / den;
        // ∂S/∂μ_a with var_a and cov depending on μ_a; ∂S/∂E[a²]; ∂S/∂E[ab].
        let d_mu = 2.0 * mu_b * (num_c - num_l) / den - 2.0 * mu_a * map * (den_c - den_l) / den;
        let d_aa = -map / den_c;
        let d_ab = 2.0 * num_l / den;
        let o = i as usize;
        out[o] = map;
        out[nn + o] = d_mu;
        out[2 * nn + o] = d_aa;
        out[3 * nn + o] = d_ab;
    }
}

/// Horizontal pass of the backward over `g·∂S/∂·` (three maps) into `rows [3][n]`.
#[cube(launch)]
pub fn ssim_grad_rows(
    packed: &[f32],
    v_packed: &[f32],
    window: &[f32],
    rows: &mut [f32],
    width: u32,
    channels: u32,
    n: u32,
) {
    let i = ABSOLUTE_POS as u32;
    if i < n {
        let c = i % channels;
        let x = (i / channels) % width;
        let row_start = i - c - x * channels;
        let nn = n as usize;
        let mut s0 = 0.0f32;
        let mut s1 = 0.0f32;
        let mut s2 = 0.0f32;
        for t in 0..SSIM_TAPS {
            let xx = x as i32 + t as i32 - SSIM_RADIUS;
            if xx >= 0 && xx < width as i32 {
                let j = (row_start + xx as u32 * channels + c) as usize;
                let wg = window[t as usize] * v_packed[j];
                s0 += wg * packed[nn + j];
                s1 += wg * packed[2 * nn + j];
                s2 += wg * packed[3 * nn + j];
            }
        }
        let o = i as usize;
        rows[o] = s0;
        rows[nn + o] = s1;
        rows[2 * nn + o] = s2;
    }
}

/// Vertical pass of the backward and the final combination into `v_a [n]`.
#[cube(launch)]
#[allow(clippy::too_many_arguments)]
pub fn ssim_grad_columns(
    a: &[f32],
    b: &[f32],
    rows: &[f32],
    window: &[f32],
    v_a: &mut [f32],
    width: u32,
    height: u32,
    channels: u32,
    n: u32,
) {
    let i = ABSOLUTE_POS as u32;
    if i < n {
        let stride = width * channels;
        let y = i / stride;
        let base = i - y * stride;
        let nn = n as usize;
        let mut b0 = 0.0f32;
        let mut b1 = 0.0f32;
        let mut b2 = 0.0f32;
        for t in 0..SSIM_TAPS {
            let yy = y as i32 + t as i32 - SSIM_RADIUS;
            if yy >= 0 && yy < height as i32 {
                let j = (base + yy as u32 * stride) as usize;
                let w = window[t as usize];
                b0 += w * rows[j];
                b1 += w * rows[nn + j];
                b2 += w * rows[2 * nn + j];
            }
        }
        let o = i as usize;
        v_a[o] = b0 + 2.0 * a[o] * b1 + b[o] * b2;
    }
}
