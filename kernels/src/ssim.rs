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
//!
//! Each thread computes a run of `run` consecutive outputs along its pass's axis (comptime;
//! [`SSIM_RUN`] by default, 1 for A/B runs) from `run + SSIM_TAPS − 1` inputs held in registers,
//! with the taps unrolled and the window read once. On CPU Vulkan drivers (lavapipe) every
//! non-constant memory access is a per-lane loop (docs/rasterizer.md), so loads, not arithmetic,
//! were the cost: one output per thread read `SSIM_TAPS` inputs and weights per moment map.
//! Thread layout: the row passes take `(y, x block, c)` with `c` fastest, the column passes
//! `(y block, x·C + c)`; [`run_threads`] gives the launch size.

// Kernel code spells out `(a + b - 1) / b`: the CubeCL frontend expands plain arithmetic.
#![allow(clippy::manual_div_ceil)]

use cubecl::prelude::*;

/// Taps of the SSIM window (odd; radius = taps / 2).
pub const SSIM_TAPS: u32 = 11;
/// Half-width of the window.
pub const SSIM_RADIUS: i32 = 5;
/// SSIM stabiliser C1 = (0.01·L)², L = 1.
pub const SSIM_C1: f32 = 0.0001;
/// SSIM stabiliser C2 = (0.03·L)².
pub const SSIM_C2: f32 = 0.0009;
/// Outputs per thread along a pass's axis: 26 loads per moment map per 16 outputs instead of
/// 176. Ours, measured with `cargo bench --bench training -- --ab ssim_runs` (2026-12-22,
/// 480×270, fwd+bwd against one output per thread): 8 → on/off 0.32, 16 → 0.25, 32 → 0.23 at
/// the same absolute time as 16.
pub const SSIM_RUN: u32 = 16;

/// Threads of a pass over `outer × axis × inner` elements (`axis` the blurred axis) with runs
/// of `run` outputs along `axis`.
pub fn run_threads(outer: u32, axis: u32, inner: u32, run: u32) -> u32 {
    outer * axis.div_ceil(run) * inner
}

/// Reads `span` consecutive values `src[offset + (first + s)·step]`, `s < span`, zero where
/// `first + s` is outside `[0, len)` (the window's zero padding).
#[cube]
fn load_span(
    src: &[f32],
    offset: u32,
    first: i32,
    step: u32,
    len: u32,
    #[comptime] span: u32,
) -> Array<f32> {
    let mut out = Array::<f32>::new(span as usize);
    #[unroll]
    for s in 0..span {
        let at = first + s as i32;
        out[s as usize] = 0.0f32;
        if at >= 0 && at < len as i32 {
            out[s as usize] = src[(offset + at as u32 * step) as usize];
        }
    }
    out
}

/// The window's taps, read once per thread.
#[cube]
fn load_window(window: &[f32]) -> Array<f32> {
    let mut w = Array::<f32>::new(SSIM_TAPS as usize);
    #[unroll]
    for t in 0..SSIM_TAPS {
        w[t as usize] = window[t as usize];
    }
    w
}

/// A row pass's thread (`(y, x block, c)`, `c` fastest): the offset of element `(y, 0, c)`, the
/// first x of its run, and whether `y` is inside the `n`-element image.
#[cube]
fn row_run(width: u32, channels: u32, n: u32, #[comptime] run: u32) -> (u32, u32, bool) {
    let blocks = (width + run - 1) / run;
    let t = ABSOLUTE_POS as u32;
    let c = t % channels;
    let xb = (t / channels) % blocks;
    let y = t / (channels * blocks);
    let row = y * width * channels;
    (row + c, xb * run, row < n)
}

/// A column pass's thread (`(y block, x·C + c)`, `stride = W·C`): its column `x·C + c` and the
/// first y of its run.
#[cube]
fn column_run(stride: u32, #[comptime] run: u32) -> (u32, u32) {
    let t = ABSOLUTE_POS as u32;
    (t % stride, (t / stride) * run)
}

/// Σ_t w[t]·v[k + t]: output `k` of a run blurred from its span.
#[cube]
fn blur_at(w: &Array<f32>, v: &Array<f32>, #[comptime] k: u32) -> f32 {
    let mut sum = 0.0f32;
    #[unroll]
    for t in 0..SSIM_TAPS {
        sum += w[t as usize] * v[(k + t) as usize];
    }
    sum
}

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
    #[comptime] run: u32,
) {
    let (offset, x0, inside) = row_run(width, channels, n, run);
    if inside {
        let span = comptime![run + SSIM_TAPS - 1];
        let first = x0 as i32 - SSIM_RADIUS;
        let va = load_span(a, offset, first, channels, width, span);
        let vb = load_span(b, offset, first, channels, width, span);
        let mut vaa = Array::<f32>::new(span as usize);
        let mut vbb = Array::<f32>::new(span as usize);
        let mut vab = Array::<f32>::new(span as usize);
        #[unroll]
        for s in 0..span {
            let i = s as usize;
            vaa[i] = va[i] * va[i];
            vbb[i] = vb[i] * vb[i];
            vab[i] = va[i] * vb[i];
        }
        let w = load_window(window);
        let nn = n as usize;
        #[unroll]
        for k in 0..run {
            if x0 + k < width {
                let o = (offset + (x0 + k) * channels) as usize;
                rows[o] = blur_at(&w, &va, k);
                rows[nn + o] = blur_at(&w, &vb, k);
                rows[2 * nn + o] = blur_at(&w, &vaa, k);
                rows[3 * nn + o] = blur_at(&w, &vbb, k);
                rows[4 * nn + o] = blur_at(&w, &vab, k);
            }
        }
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
    #[comptime] run: u32,
) {
    let stride = width * channels;
    let (col, y0) = column_run(stride, run);
    if y0 < height {
        let span = comptime![run + SSIM_TAPS - 1];
        let first = y0 as i32 - SSIM_RADIUS;
        let v_mu_a = load_span(rows, col, first, stride, height, span);
        let v_mu_b = load_span(rows, n + col, first, stride, height, span);
        let v_aa = load_span(rows, 2 * n + col, first, stride, height, span);
        let v_bb = load_span(rows, 3 * n + col, first, stride, height, span);
        let v_ab = load_span(rows, 4 * n + col, first, stride, height, span);
        let w = load_window(window);
        let nn = n as usize;
        #[unroll]
        for k in 0..run {
            if y0 + k < height {
                let mu_a = blur_at(&w, &v_mu_a, k);
                let mu_b = blur_at(&w, &v_mu_b, k);
                let e_aa = blur_at(&w, &v_aa, k);
                let e_bb = blur_at(&w, &v_bb, k);
                let e_ab = blur_at(&w, &v_ab, k);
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
                let d_mu =
                    2.0 * mu_b * (num_c - num_l) / den - 2.0 * mu_a * map * (den_c - den_l) / den;
                let d_aa = -map / den_c;
                let d_ab = 2.0 * num_l / den;
                let o = (col + (y0 + k) * stride) as usize;
                out[o] = map;
                out[nn + o] = d_mu;
                out[2 * nn + o] = d_aa;
                out[3 * nn + o] = d_ab;
            }
        }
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
    #[comptime] run: u32,
) {
    let (offset, x0, inside) = row_run(width, channels, n, run);
    if inside {
        let span = comptime![run + SSIM_TAPS - 1];
        let first = x0 as i32 - SSIM_RADIUS;
        let g = load_span(v_packed, offset, first, channels, width, span);
        let mut g_mu = load_span(packed, n + offset, first, channels, width, span);
        let mut g_aa = load_span(packed, 2 * n + offset, first, channels, width, span);
        let mut g_ab = load_span(packed, 3 * n + offset, first, channels, width, span);
        #[unroll]
        for s in 0..span {
            let i = s as usize;
            g_mu[i] *= g[i];
            g_aa[i] *= g[i];
            g_ab[i] *= g[i];
        }
        let w = load_window(window);
        let nn = n as usize;
        #[unroll]
        for k in 0..run {
            if x0 + k < width {
                let o = (offset + (x0 + k) * channels) as usize;
                rows[o] = blur_at(&w, &g_mu, k);
                rows[nn + o] = blur_at(&w, &g_aa, k);
                rows[2 * nn + o] = blur_at(&w, &g_ab, k);
            }
        }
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
    #[comptime] run: u32,
) {
    let stride = width * channels;
    let (col, y0) = column_run(stride, run);
    if y0 < height {
        let span = comptime![run + SSIM_TAPS - 1];
        let first = y0 as i32 - SSIM_RADIUS;
        let r_mu = load_span(rows, col, first, stride, height, span);
        let r_aa = load_span(rows, n + col, first, stride, height, span);
        let r_ab = load_span(rows, 2 * n + col, first, stride, height, span);
        let w = load_window(window);
        #[unroll]
        for k in 0..run {
            if y0 + k < height {
                let o = (col + (y0 + k) * stride) as usize;
                v_a[o] = blur_at(&w, &r_mu, k)
                    + 2.0 * a[o] * blur_at(&w, &r_aa, k)
                    + b[o] * blur_at(&w, &r_ab, k);
            }
        }
    }
}
