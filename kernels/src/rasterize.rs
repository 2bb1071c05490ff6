//! Tile rasterization: forward blending and its backward pass.
//!
//! One workgroup of `TILE_SIZE × TILE_SIZE` threads per tile, one thread per pixel. The tile's
//! Gaussians (depth-sorted, see `binning`) are staged through shared memory in batches of
//! `TILE_PIXELS`. CPU adapters (lavapipe) get "direct" variants instead: each thread blends
//! `ROWS_PER_THREAD` rows in two columns, reading every Gaussian straight from global memory
//! (with `plane_ops`, plane lane 0 reads it and broadcasts it to the plane), and the backward
//! sums each Gaussian's gradient over the thread's pixels (and the plane) before its atomics.
//! On such SIMD CPU adapters both sides of every branch run (masked) and only loop trip counts
//! skip work, so the backward loops over the tile-uniform rows a Gaussian can reach
//! ([`visible_rows`]). Each kernel exists twice: [`native`] accumulates with float atomic add,
//! [`cas`] with a compare-and-swap loop on the `u32` bits, for adapters without float atomics.
//!
//! Buffers (flat, contiguous):
//! - `projected [N, PROJECTED_WIDTH]`: the projection's packed rows (centre, conic, colour,
//!   opacity, depth at the `P_*` columns of `crate::project`), read in place: one Gaussian's
//!   inputs share one or two cache lines
//! - `gaussian_ids [M]` tile-sorted intersections, `ranges [T,2]` per-tile `[start, end)`
//! - `image [H,W,5]`: r, g, b (background composited), alpha, expected depth
//! - `aux [H,W,2]` (`u32`): final transmittance bits, number of list entries up to and
//!   including the last contributing Gaussian
//! - stats `pixel_counts [N]`, `weight_sq [N]` (`Σ mask·(α·T)²`): forward only, when
//!   `accumulate_stats`
//! - gradient `v_projected [N, PROJECTED_WIDTH]` in the same layout (the depth column stays
//!   0: depth is not differentiated), so a Gaussian's 9 atomics hit one or two cache lines and
//!   the projection's backward reads it as it is

// Kernel code spells out `(a + b - 1) / b`: the CubeCL frontend expands plain arithmetic.
#![allow(clippy::manual_div_ceil)]

use crate::binning::ImageGrid;
use crate::constants::{ALPHA_THRESHOLD, MAX_ALPHA, TILE_PIXELS, TILE_SIZE, TRANSMITTANCE_EPS};
use crate::project::{P_COLOR, P_CONIC, P_DEPTH, P_MEAN2D, P_OPACITY, PROJECTED_WIDTH};
use cubecl::prelude::*;

/// `buf[i] += v` with the adapter's float atomic add.
#[cube]
pub fn atomic_add_native(buf: &[Atomic<f32>], i: usize, v: f32) {
    buf[i].fetch_add(v);
}

/// `buf[i] += v` on `f32` bits stored in a `u32` atomic, by compare-and-swap.
#[cube]
pub fn atomic_add_cas(buf: &[Atomic<u32>], i: usize, v: f32) {
    let mut old = buf[i].load();
    loop {
        let new = u32::reinterpret(f32::reinterpret(old) + v);
        let prev = buf[i].compare_exchange_weak(old, new);
        if prev == old {
            break;
        }
        old = prev;
    }
}

/// Units per 1.0 of the deterministic mode's fixed-point `weight_sq` (2²⁴: a per-thread
/// partial, at most `ROWS_PER_THREAD · 2` pixels of `mask·(α·T)² ≤ 1`, stays below 2³² units;
/// one unit is 6·10⁻⁸, far below the statistic's use as a pruning and overlap score).
pub const STATS_FIXED_POINT_SCALE: f32 = 16_777_216.0;

/// `buf[2i..2i+2]` (low, high `u32` words of a 64-bit integer) `+= round(v · scale)`: integer
/// adds commute, so the total is the same bits in any order (the deterministic mode's
/// `weight_sq`). A carry goes to the high word when the low word wraps. `v` is clamped to
/// `[0, 2³²/scale)`.
#[cube]
pub fn add_fixed_point(buf: &[Atomic<u32>], i: usize, v: f32) {
    let limit = 4_294_967_040.0f32 / STATS_FIXED_POINT_SCALE;
    let units = u32::cast_from(f32::clamp(v, 0.0f32, limit) * STATS_FIXED_POINT_SCALE + 0.5f32);
    let old = buf[2 * i].fetch_add(units);
    if old > 4_294_967_295u32 - units {
        buf[2 * i + 1].fetch_add(1u32);
    }
}

/// `out[i] = (high·2³² + low) / STATS_FIXED_POINT_SCALE` of the fixed-point sums `fixed [2n]`
/// written by [`add_fixed_point`].
#[cube(launch)]
pub fn fixed_point_to_f32(fixed: &[u32], out: &mut [f32], n: u32) {
    let i = ABSOLUTE_POS as u32;
    if i < n {
        let low = fixed[(2 * i) as usize];
        let high = fixed[(2 * i + 1) as usize];
        out[i as usize] = f32::cast_from(high) * (4_294_967_296.0f32 / STATS_FIXED_POINT_SCALE)
            + f32::cast_from(low) / STATS_FIXED_POINT_SCALE;
    }
}

/// Slack (in units of `σ`) added to the visibility cut of the culling tests, far above f32
/// rounding of `ln`/`exp` (~1e-6 relative), so culling never changes which pixels blend.
const SIGMA_CUT_MARGIN: f32 = 1e-3;

/// Whether list entry `offset` (counted back from the tile's longest list `list_len`) can touch
/// a thread whose own longest contributing list is `longest`.
#[cube]
fn rel_in_range(longest: u32, list_len: u32, offset: u32) -> bool {
    list_len - 1u32 - offset < longest
}

/// Largest footprint exponent `σ` at which a Gaussian of `opacity` still reaches
/// `ALPHA_THRESHOLD` (`o·e^{−σ} ≥ 1/255 ⟺ σ ≤ ln(255·o)`), plus `SIGMA_CUT_MARGIN` so rounding
/// never culls a pixel the exact alpha test would blend. Used only to skip work: the exact
/// test still decides.
#[cube]
fn visible_sigma(opacity: f32) -> f32 {
    f32::ln(opacity / ALPHA_THRESHOLD) + SIGMA_CUT_MARGIN
}

/// Rows `[lo, hi)` of a `rows`-pixel column starting at pixel row `py0` that a Gaussian (2D
/// mean y `my`, conic `[a, b, c]`) can reach with `σ ≤ sigma_cut`: the ellipse's vertical
/// half-extent is `sqrt(2·σ_cut·Σ_yy)`, `Σ_yy = a / (ac − b²)`. Uniform across a tile, so a
/// loop over these rows skips work even on SIMD CPU adapters, which run both sides of every
/// branch; a degenerate conic gets all rows.
#[cube]
fn visible_rows(
    my: f32,
    a: f32,
    b: f32,
    c: f32,
    sigma_cut: f32,
    py0: u32,
    rows: u32,
) -> (u32, u32) {
    let det = a * c - b * b;
    let mut lo = 0u32;
    let mut hi = rows;
    if sigma_cut <= 0.0f32 {
        hi = 0u32;
    } else if det > 0.0f32 {
        let extent = f32::sqrt(2.0f32 * sigma_cut * a / det);
        let top = my - extent - 0.5f32 - py0 as f32;
        let bottom = my + extent - 0.5f32 - py0 as f32;
        let rows_f = rows as f32;
        lo = f32::clamp(f32::ceil(top), 0.0f32, rows_f) as u32;
        hi = f32::clamp(f32::floor(bottom) + 1.0f32, 0.0f32, rows_f) as u32;
    }
    (lo, hi)
}

/// One Gaussian's screen-space rasterizer inputs, read once per tile list entry by the direct
/// kernels: 2D mean (px), conic `[a, b, c]`, opacity, colour.
#[derive(CubeType)]
struct ScreenSplat {
    mx: f32,
    my: f32,
    ca: f32,
    cb: f32,
    cc: f32,
    opacity: f32,
    col_r: f32,
    col_g: f32,
    col_b: f32,
}

/// Reads Gaussian `gi`'s [`ScreenSplat`] from its row of the packed projection.
#[cube]
fn load_splat(projected: &[f32], gi: usize) -> ScreenSplat {
    let row = gi * PROJECTED_WIDTH;
    ScreenSplat {
        mx: projected[row + P_MEAN2D],
        my: projected[row + P_MEAN2D + 1],
        ca: projected[row + P_CONIC],
        cb: projected[row + P_CONIC + 1],
        cc: projected[row + P_CONIC + 2],
        opacity: projected[row + P_OPACITY],
        col_r: projected[row + P_COLOR],
        col_g: projected[row + P_COLOR + 1],
        col_b: projected[row + P_COLOR + 2],
    }
}

/// Copies Gaussian `gi`'s screen-space values (centre, conic, colour, opacity) from its row of
/// the packed projection into slot `s` of a `SharedMemory` kernel's batch.
#[cube]
fn stage_splat(
    projected: &[f32],
    gi: usize,
    s: usize,
    s_xy: &mut Shared<[f32]>,
    s_conic: &mut Shared<[f32]>,
    s_color: &mut Shared<[f32]>,
    s_opacity: &mut Shared<[f32]>,
) {
    let row = gi * PROJECTED_WIDTH;
    s_xy[2 * s] = projected[row + P_MEAN2D];
    s_xy[2 * s + 1] = projected[row + P_MEAN2D + 1];
    s_conic[3 * s] = projected[row + P_CONIC];
    s_conic[3 * s + 1] = projected[row + P_CONIC + 1];
    s_conic[3 * s + 2] = projected[row + P_CONIC + 2];
    s_color[3 * s] = projected[row + P_COLOR];
    s_color[3 * s + 1] = projected[row + P_COLOR + 1];
    s_color[3 * s + 2] = projected[row + P_COLOR + 2];
    s_opacity[s] = projected[row + P_OPACITY];
}

/// One Gaussian's gradient summed over one thread's pixels by the direct backward: colour,
/// conic `[a, b, c]`, 2D mean and opacity (the 9 values of its atomics).
#[derive(CubeType)]
struct SplatGradient {
    col_r: f32,
    col_g: f32,
    col_b: f32,
    conic_a: f32,
    conic_b: f32,
    conic_c: f32,
    mean_x: f32,
    mean_y: f32,
    opacity: f32,
}

/// A zero [`SplatGradient`].
#[cube]
fn zero_gradient() -> SplatGradient {
    SplatGradient {
        col_r: 0.0f32,
        col_g: 0.0f32,
        col_b: 0.0f32,
        conic_a: 0.0f32,
        conic_b: 0.0f32,
        conic_c: 0.0f32,
        mean_x: 0.0f32,
        mean_y: 0.0f32,
        opacity: 0.0f32,
    }
}

/// `grad` summed over the plane's lanes.
#[cube]
fn plane_sum_gradient(grad: &SplatGradient) -> SplatGradient {
    SplatGradient {
        col_r: plane_sum(grad.col_r),
        col_g: plane_sum(grad.col_g),
        col_b: plane_sum(grad.col_b),
        conic_a: plane_sum(grad.conic_a),
        conic_b: plane_sum(grad.conic_b),
        conic_c: plane_sum(grad.conic_c),
        mean_x: plane_sum(grad.mean_x),
        mean_y: plane_sum(grad.mean_y),
        opacity: plane_sum(grad.opacity),
    }
}

/// Values of one list entry's gradient in the ordered backward's buffers, in
/// [`SplatGradient`]'s field order: colour (3), conic `[a, b, c]`, 2D mean (2), opacity.
pub const ENTRY_GRADIENT_WIDTH: u32 = 9;

/// Writes `grad` to `s[base..base + ENTRY_GRADIENT_WIDTH]` in [`ENTRY_GRADIENT_WIDTH`]'s order.
#[cube]
fn store_partial(s: &mut Shared<[f32]>, base: usize, grad: &SplatGradient) {
    s[base] = grad.col_r;
    s[base + 1] = grad.col_g;
    s[base + 2] = grad.col_b;
    s[base + 3] = grad.conic_a;
    s[base + 4] = grad.conic_b;
    s[base + 5] = grad.conic_c;
    s[base + 6] = grad.mean_x;
    s[base + 7] = grad.mean_y;
    s[base + 8] = grad.opacity;
}

/// The ordered backward's per-tile sum: for the `entries` list entries of this round (the
/// tile's `first_offset`-th to last-to-first), each thread's partial gradient sits in
/// `partials[(entry · threads + thread) · 9 + c]`; the tile's threads share the
/// `entries · 9` sums, each adding the `threads` partials in thread order, and write each
/// entry's sum to its emission slot's row of `v_entries [M, 9]` (one writer per row: an entry
/// belongs to one tile). No atomics: the sum's order is fixed.
#[cube]
fn flush_partials(
    partials: &Shared<[f32]>,
    entries: u32,
    first_offset: u32,
    list_len: u32,
    start: u32,
    emission_slots: &[u32],
    v_entries: &mut [f32],
    #[comptime] threads: u32,
) {
    let sums = entries * ENTRY_GRADIENT_WIDTH;
    let mut q = UNIT_POS;
    loop {
        if q >= sums {
            break;
        }
        let e = q / ENTRY_GRADIENT_WIDTH;
        let c = q % ENTRY_GRADIENT_WIDTH;
        let mut sum = 0.0f32;
        #[unroll]
        for k in 0..threads {
            sum += partials[((e * threads + k) * ENTRY_GRADIENT_WIDTH + c) as usize];
        }
        let rel = list_len - 1u32 - (first_offset + e);
        let slot = emission_slots[(start + rel) as usize];
        v_entries[(slot * ENTRY_GRADIENT_WIDTH + c) as usize] = sum;
        q += threads;
    }
}

/// The ordered backward's second pass: per Gaussian (one thread per depth rank `j < n`), the
/// sum of its entry gradients in emission order (its tiles row by row: the `depth_counts[j]`
/// rows of `v_entries [M, 9]` from `depth_offsets[j]`), written to its row of `v_projected
/// [N, PROJECTED_WIDTH]` (which must start zeroed: the depth column stays 0). Every Gaussian
/// appears once in `depth_order`, so each row has one writer and the same inputs give the same
/// bits on every run.
#[cube(launch)]
pub fn reduce_entry_gradients(
    v_entries: &[f32],
    depth_order: &[u32],
    depth_offsets: &[u32],
    depth_counts: &[u32],
    v_projected: &mut [f32],
    n: u32,
) {
    let j = ABSOLUTE_POS as u32;
    if j >= n {
        terminate!();
    }
    let first = depth_offsets[j as usize];
    let count = depth_counts[j as usize];
    let mut acc = Array::<f32>::new(comptime![ENTRY_GRADIENT_WIDTH as usize]);
    #[unroll]
    for c in 0..ENTRY_GRADIENT_WIDTH {
        acc[c as usize] = 0.0f32;
    }
    for e in first..first + count {
        #[unroll]
        for c in 0..ENTRY_GRADIENT_WIDTH {
            acc[c as usize] += v_entries[(e * ENTRY_GRADIENT_WIDTH + c) as usize];
        }
    }
    let row = depth_order[j as usize] as usize * PROJECTED_WIDTH;
    v_projected[row + P_COLOR] = acc[0];
    v_projected[row + P_COLOR + 1] = acc[1];
    v_projected[row + P_COLOR + 2] = acc[2];
    v_projected[row + P_CONIC] = acc[3];
    v_projected[row + P_CONIC + 1] = acc[4];
    v_projected[row + P_CONIC + 2] = acc[5];
    v_projected[row + P_MEAN2D] = acc[6];
    v_projected[row + P_MEAN2D + 1] = acc[7];
    v_projected[row + P_OPACITY] = acc[8];
}

/// Per-pixel state of one thread of the direct backward, indexed by its pixel
/// `p = c · rows + r`: transmittance in front of the current Gaussian, the number of list
/// entries up to the pixel's last contributor, the upstream colour gradient and the
/// α-gradient's running sums (`behind` with `merged_buffer`, else the three colour buffers,
/// `T_final` and `v_T`).
#[derive(CubeType)]
struct BackwardPixels {
    transmittance: Array<f32>,
    contributed: Array<u32>,
    v_r: Array<f32>,
    v_g: Array<f32>,
    v_b: Array<f32>,
    behind: Array<f32>,
    final_t: Array<f32>,
    v_final_t: Array<f32>,
    buf_r: Array<f32>,
    buf_g: Array<f32>,
    buf_b: Array<f32>,
}

/// Blends list entry `rel` (the Gaussian `s`, whose visibility cut is `sigma_cut`) backward
/// through pixel `p` at offset `(dx, dy)` from its mean: undoes its α from the pixel's
/// transmittance, adds its gradient to `grad` and updates the pixel's running sums. Returns
/// whether the Gaussian blended at the pixel.
#[cube]
fn backward_pixel(
    state: &mut BackwardPixels,
    p: usize,
    rel: u32,
    dx: f32,
    dy: f32,
    s: &ScreenSplat,
    sigma_cut: f32,
    grad: &mut SplatGradient,
    #[comptime] merged_buffer: bool,
) -> bool {
    let mut blended = false;
    let sigma = footprint(dx, dy, s.ca, s.cb, s.cc);
    if rel < state.contributed[p] && sigma <= sigma_cut {
        let vis = f32::exp(-sigma);
        let alpha = f32::min(MAX_ALPHA, s.opacity * vis);
        if sigma >= 0.0f32 && alpha >= ALPHA_THRESHOLD {
            blended = true;
            let ra = 1.0f32 / (1.0f32 - alpha);
            state.transmittance[p] *= ra;
            let tr = state.transmittance[p];
            let fac = alpha * tr;
            let vr = state.v_r[p];
            let vg = state.v_g[p];
            let vb = state.v_b[p];
            let v_alpha = if comptime![merged_buffer] {
                let cv = s.col_r * vr + s.col_g * vg + s.col_b * vb;
                let v = cv * tr - state.behind[p] * ra;
                state.behind[p] += fac * cv;
                v
            } else {
                let v = (s.col_r * tr - state.buf_r[p] * ra) * vr
                    + (s.col_g * tr - state.buf_g[p] * ra) * vg
                    + (s.col_b * tr - state.buf_b[p] * ra) * vb
                    - state.final_t[p] * ra * state.v_final_t[p];
                state.buf_r[p] += s.col_r * fac;
                state.buf_g[p] += s.col_g * fac;
                state.buf_b[p] += s.col_b * fac;
                v
            };
            grad.col_r += fac * vr;
            grad.col_g += fac * vg;
            grad.col_b += fac * vb;
            if s.opacity * vis <= MAX_ALPHA {
                let v_sigma = -s.opacity * vis * v_alpha;
                grad.conic_a += 0.5f32 * v_sigma * dx * dx;
                grad.conic_b += v_sigma * dx * dy;
                grad.conic_c += 0.5f32 * v_sigma * dy * dy;
                grad.mean_x += v_sigma * (s.ca * dx + s.cb * dy);
                grad.mean_y += v_sigma * (s.cb * dx + s.cc * dy);
                grad.opacity += vis * v_alpha;
            }
        }
    }
    blended
}

/// List entry `entry`'s Gaussian id and [`ScreenSplat`], read by every lane, or with
/// `broadcast` by plane lane 0 only and broadcast to the plane. Every lane of a tile's plane
/// blends the same entry, and on lavapipe a storage-buffer read whose address is not built
/// from constants is a loop over the SIMD lanes with two trips through the stack per lane and
/// component; with the other lanes masked off that loop does one read, and the broadcast is a
/// register operation. With `broadcast`, call in control flow where plane lane 0 is active.
#[cube]
fn load_entry(
    gaussian_ids: &[u32],
    entry: usize,
    projected: &[f32],
    #[comptime] broadcast: bool,
) -> (usize, ScreenSplat) {
    if comptime![broadcast] {
        let mut gi = 0u32;
        let mut mx = 0.0f32;
        let mut my = 0.0f32;
        let mut ca = 0.0f32;
        let mut cb = 0.0f32;
        let mut cc = 0.0f32;
        let mut opacity = 0.0f32;
        let mut col_r = 0.0f32;
        let mut col_g = 0.0f32;
        let mut col_b = 0.0f32;
        if UNIT_POS_PLANE == 0u32 {
            gi = gaussian_ids[entry];
            let s = load_splat(projected, gi as usize);
            mx = s.mx;
            my = s.my;
            ca = s.ca;
            cb = s.cb;
            cc = s.cc;
            opacity = s.opacity;
            col_r = s.col_r;
            col_g = s.col_g;
            col_b = s.col_b;
        }
        let splat = ScreenSplat {
            mx: plane_broadcast(mx, 0u32),
            my: plane_broadcast(my, 0u32),
            ca: plane_broadcast(ca, 0u32),
            cb: plane_broadcast(cb, 0u32),
            cc: plane_broadcast(cc, 0u32),
            opacity: plane_broadcast(opacity, 0u32),
            col_r: plane_broadcast(col_r, 0u32),
            col_g: plane_broadcast(col_g, 0u32),
            col_b: plane_broadcast(col_b, 0u32),
        };
        (plane_broadcast(gi, 0u32) as usize, splat)
    } else {
        let gi = gaussian_ids[entry] as usize;
        (gi, load_splat(projected, gi))
    }
}

/// `value` read in plane lane 0 only and broadcast, or read by every lane (see
/// [`load_entry`]).
#[cube]
fn load_scalar(buf: &[f32], i: usize, #[comptime] broadcast: bool) -> f32 {
    if comptime![broadcast] {
        let mut v = 0.0f32;
        if UNIT_POS_PLANE == 0u32 {
            v = buf[i];
        }
        plane_broadcast(v, 0u32)
    } else {
        buf[i]
    }
}

/// Gaussian footprint exponent at a pixel: `sigma` with
/// `delta = mean - pixel` and `sigma = ½(a dx² + c dy²) + b dx dy`.
#[cube]
fn footprint(dx: f32, dy: f32, a: f32, b: f32, c: f32) -> f32 {
    0.5f32 * (a * dx * dx + c * dy * dy) + b * dx * dy
}

macro_rules! rasterize_kernels {
    ($module:ident, $elem:ty, $add:ident, $doc:literal) => {
        #[doc = $doc]
        pub mod $module {
            use super::$add as accumulate;
            use super::*;

            /// Adds one Gaussian's [`SplatGradient`] to its rows `gi` of the gradient buffers:
            /// 9 atomics.
            #[cube]
            fn add_gradient(v_projected: &[Atomic<$elem>], gi: usize, grad: &SplatGradient) {
                let row = gi * PROJECTED_WIDTH;
                accumulate(v_projected, row + P_COLOR, grad.col_r);
                accumulate(v_projected, row + P_COLOR + 1, grad.col_g);
                accumulate(v_projected, row + P_COLOR + 2, grad.col_b);
                accumulate(v_projected, row + P_CONIC, grad.conic_a);
                accumulate(v_projected, row + P_CONIC + 1, grad.conic_b);
                accumulate(v_projected, row + P_CONIC + 2, grad.conic_c);
                accumulate(v_projected, row + P_MEAN2D, grad.mean_x);
                accumulate(v_projected, row + P_MEAN2D + 1, grad.mean_y);
                accumulate(v_projected, row + P_OPACITY, grad.opacity);
            }

            /// Forward tile blending (front to back, early stop at `TRANSMITTANCE_EPS`).
            /// Launch: cube count `(tiles_x, tiles_y)`, cube dim `(TILE_SIZE, TILE_SIZE)`.
            #[cube(launch)]
            pub fn rasterize_forward(
                projected: &[f32],
                gaussian_ids: &[u32],
                ranges: &[u32],
                image: &mut [f32],
                aux: &mut [u32],
                stats_mask: &[f32],
                pixel_counts: &[Atomic<$elem>],
                weight_sq: &[Atomic<$elem>],
                grid: ImageGrid,
                background_r: f32,
                background_g: f32,
                background_b: f32,
                #[comptime] accumulate_stats: bool,
            ) {
                let t = UNIT_POS;
                let px = CUBE_POS_X * TILE_SIZE + UNIT_POS_X;
                let py = CUBE_POS_Y * TILE_SIZE + UNIT_POS_Y;
                let inside = px < grid.width && py < grid.height;
                let pixel = (py * grid.width + px) as usize;
                let pix_x = px as f32 + 0.5f32;
                let pix_y = py as f32 + 0.5f32;
                let tile = (CUBE_POS_Y * grid.tiles_x + CUBE_POS_X) as usize;
                let start = ranges[2 * tile];
                let end = ranges[2 * tile + 1];

                let mut s_xy = Shared::<[f32]>::new_slice((2 * TILE_PIXELS) as usize);
                let mut s_conic = Shared::<[f32]>::new_slice((3 * TILE_PIXELS) as usize);
                let mut s_color = Shared::<[f32]>::new_slice((3 * TILE_PIXELS) as usize);
                let mut s_opacity = Shared::<[f32]>::new_slice(TILE_PIXELS as usize);
                let mut s_depth = Shared::<[f32]>::new_slice(TILE_PIXELS as usize);
                let mut s_id = Shared::<[u32]>::new_slice(TILE_PIXELS as usize);
                let done_count = Shared::<[Atomic<u32>]>::new_slice(1usize);
                if t == 0u32 {
                    done_count[0].store(0u32);
                }
                sync_cube();

                let mut done = !inside;
                if done {
                    done_count[0].fetch_add(1u32);
                }
                let mut transmittance = 1.0f32;
                let mut acc_r = 0.0f32;
                let mut acc_g = 0.0f32;
                let mut acc_b = 0.0f32;
                let mut acc_depth = 0.0f32;
                let mut contributed = 0u32;
                let mut mask_value = 0.0f32;
                if comptime![accumulate_stats] {
                    if inside {
                        mask_value = stats_mask[pixel];
                    }
                }

                let total = end - start;
                let num_batches = (total + TILE_PIXELS - 1) / TILE_PIXELS;
                for batch in 0..num_batches {
                    let batch_start = start + batch * TILE_PIXELS;
                    let idx = batch_start + t;
                    if idx < end {
                        let g = gaussian_ids[idx as usize];
                        let gi = g as usize;
                        let s = t as usize;
                        s_id[s] = g;
                        stage_splat(
                            projected,
                            gi,
                            s,
                            &mut s_xy,
                            &mut s_conic,
                            &mut s_color,
                            &mut s_opacity,
                        );
                        s_depth[s] = projected[gi * PROJECTED_WIDTH + P_DEPTH];
                    }
                    sync_cube();
                    let batch_len = u32::min(TILE_PIXELS, end - batch_start);
                    if !done {
                        for k in 0..batch_len {
                            let s = k as usize;
                            let dx = s_xy[2 * s] - pix_x;
                            let dy = s_xy[2 * s + 1] - pix_y;
                            let sigma = footprint(
                                dx,
                                dy,
                                s_conic[3 * s],
                                s_conic[3 * s + 1],
                                s_conic[3 * s + 2],
                            );
                            let alpha = f32::min(MAX_ALPHA, s_opacity[s] * f32::exp(-sigma));
                            if sigma >= 0.0f32 && alpha >= ALPHA_THRESHOLD {
                                let next_t = transmittance * (1.0f32 - alpha);
                                if next_t <= TRANSMITTANCE_EPS {
                                    done = true;
                                    done_count[0].fetch_add(1u32);
                                    break;
                                }
                                let weight = alpha * transmittance;
                                acc_r += weight * s_color[3 * s];
                                acc_g += weight * s_color[3 * s + 1];
                                acc_b += weight * s_color[3 * s + 2];
                                acc_depth += weight * s_depth[s];
                                transmittance = next_t;
                                contributed = batch * TILE_PIXELS + k + 1u32;
                                if comptime![accumulate_stats] {
                                    let gi = s_id[s] as usize;
                                    accumulate(pixel_counts, gi, 1.0f32);
                                    accumulate(weight_sq, gi, mask_value * weight * weight);
                                }
                            }
                        }
                    }
                    sync_cube();
                    let finished = workgroup_uniform_load_atomic(&done_count[0]);
                    if finished >= TILE_PIXELS {
                        break;
                    }
                }

                if inside {
                    let alpha = 1.0f32 - transmittance;
                    image[5 * pixel] = acc_r + transmittance * background_r;
                    image[5 * pixel + 1] = acc_g + transmittance * background_g;
                    image[5 * pixel + 2] = acc_b + transmittance * background_b;
                    image[5 * pixel + 3] = alpha;
                    let mut depth = 0.0f32;
                    if alpha > 0.0f32 {
                        depth = acc_depth / alpha;
                    }
                    image[5 * pixel + 4] = depth;
                    aux[2 * pixel] = u32::reinterpret(transmittance);
                    aux[2 * pixel + 1] = contributed;
                }
            }

            /// Forward blending without shared memory or barriers: each thread blends a block of
            /// `rows_per_thread` vertically adjacent pixels in each of `cols_per_thread` columns
            /// (`TILE_SIZE / cols_per_thread` apart), so each Gaussian is read once from global
            /// memory and evaluated for all of them. Same results as [`rasterize_forward`]; much
            /// faster on CPU adapters (lavapipe), where barriers are costly and every load whose
            /// index is not a compile-time constant is a loop over the SIMD lanes, one scalar
            /// read per lane and component. With `plane_ops` (adapters with subgroups) plane
            /// lane 0 reads each Gaussian and broadcasts it, the statistics are summed over the
            /// plane before one lane's atomics, and a plane leaves the list together. With
            /// `fixed_point` (the deterministic mode; without `plane_ops`) `weight_sq` goes to
            /// the 64-bit integer sums `weight_sq_fixed [2N]` instead ([`add_fixed_point`]).
            /// Launch:
            /// cube count `(tiles_x, tiles_y)`, cube dim `(TILE_SIZE / cols_per_thread,
            /// TILE_SIZE / rows_per_thread)`.
            #[cube(launch)]
            pub fn rasterize_forward_direct(
                projected: &[f32],
                gaussian_ids: &[u32],
                ranges: &[u32],
                image: &mut [f32],
                aux: &mut [u32],
                stats_mask: &[f32],
                pixel_counts: &[Atomic<$elem>],
                weight_sq: &[Atomic<$elem>],
                weight_sq_fixed: &[Atomic<u32>],
                grid: ImageGrid,
                background_r: f32,
                background_g: f32,
                background_b: f32,
                #[comptime] accumulate_stats: bool,
                #[comptime] rows_per_thread: u32,
                #[comptime] cols_per_thread: u32,
                #[comptime] plane_ops: bool,
                #[comptime] fixed_point: bool,
            ) {
                let px0 = CUBE_POS_X * TILE_SIZE + UNIT_POS_X;
                let py0 = CUBE_POS_Y * TILE_SIZE + UNIT_POS_Y * rows_per_thread;
                if px0 >= grid.width || py0 >= grid.height {
                    terminate!();
                }
                let col_step = comptime![TILE_SIZE / cols_per_thread];
                let tile = (CUBE_POS_Y * grid.tiles_x + CUBE_POS_X) as usize;
                let start = ranges[2 * tile];
                let end = ranges[2 * tile + 1];
                let rows = comptime![rows_per_thread as usize];
                let cols = comptime![cols_per_thread as usize];
                // Pixel `p = c · rows + r`: column `c`, row `r` of this thread's block.
                let pixels = comptime![(rows_per_thread * cols_per_thread) as usize];
                let mut transmittance = Array::<f32>::new(pixels);
                let mut acc_r = Array::<f32>::new(pixels);
                let mut acc_g = Array::<f32>::new(pixels);
                let mut acc_b = Array::<f32>::new(pixels);
                let mut acc_depth = Array::<f32>::new(pixels);
                let mut contributed = Array::<u32>::new(pixels);
                let mut active = Array::<u32>::new(pixels);
                let mut mask_value = Array::<f32>::new(pixels);
                let mut num_active = 0u32;
                #[unroll]
                for c in 0..cols {
                    let px = px0 + c as u32 * col_step;
                    #[unroll]
                    for r in 0..rows {
                        let p = c * rows + r;
                        transmittance[p] = 1.0f32;
                        acc_r[p] = 0.0f32;
                        acc_g[p] = 0.0f32;
                        acc_b[p] = 0.0f32;
                        acc_depth[p] = 0.0f32;
                        contributed[p] = 0u32;
                        active[p] = 0u32;
                        mask_value[p] = 0.0f32;
                        let py = py0 + r as u32;
                        if px < grid.width && py < grid.height {
                            active[p] = 1u32;
                            num_active += 1u32;
                            if comptime![accumulate_stats] {
                                mask_value[p] = stats_mask[(py * grid.width + px) as usize];
                            }
                        }
                    }
                }
                for idx in start..end {
                    let (gi, splat) = load_entry(gaussian_ids, idx as usize, projected, plane_ops);
                    let ScreenSplat {
                        mx,
                        my,
                        ca,
                        cb,
                        cc,
                        opacity,
                        col_r,
                        col_g,
                        col_b,
                    } = splat;
                    let depth = load_scalar(projected, gi * PROJECTED_WIDTH + P_DEPTH, plane_ops);
                    // This thread's share of the Gaussian's statistics, one atomic pair per
                    // (thread, Gaussian) instead of one per (pixel, Gaussian).
                    let mut count_sum = 0.0f32;
                    let mut weight_sq_sum = 0.0f32;
                    #[unroll]
                    for c in 0..cols {
                        let dx = mx - ((px0 + c as u32 * col_step) as f32 + 0.5f32);
                        #[unroll]
                        for r in 0..rows {
                            let p = c * rows + r;
                            if active[p] == 1u32 {
                                let dy = my - ((py0 + r as u32) as f32 + 0.5f32);
                                let sigma = footprint(dx, dy, ca, cb, cc);
                                let alpha = f32::min(MAX_ALPHA, opacity * f32::exp(-sigma));
                                if sigma >= 0.0f32 && alpha >= ALPHA_THRESHOLD {
                                    let next_t = transmittance[p] * (1.0f32 - alpha);
                                    if next_t <= TRANSMITTANCE_EPS {
                                        active[p] = 0u32;
                                        num_active -= 1u32;
                                    } else {
                                        let weight = alpha * transmittance[p];
                                        acc_r[p] += weight * col_r;
                                        acc_g[p] += weight * col_g;
                                        acc_b[p] += weight * col_b;
                                        acc_depth[p] += weight * depth;
                                        transmittance[p] = next_t;
                                        contributed[p] = idx - start + 1u32;
                                        if comptime![accumulate_stats] {
                                            count_sum += 1.0f32;
                                            weight_sq_sum += mask_value[p] * weight * weight;
                                        }
                                    }
                                }
                            }
                        }
                    }
                    if comptime![accumulate_stats] {
                        if comptime![plane_ops] {
                            let count_total = plane_sum(count_sum);
                            let weight_sq_total = plane_sum(weight_sq_sum);
                            if UNIT_POS_PLANE == 0u32 && count_total > 0.0f32 {
                                accumulate(pixel_counts, gi, count_total);
                                accumulate(weight_sq, gi, weight_sq_total);
                            }
                        } else if count_sum > 0.0f32 {
                            // Counts are whole numbers: exact in f32 in any order (< 2²⁴).
                            accumulate(pixel_counts, gi, count_sum);
                            if comptime![fixed_point] {
                                add_fixed_point(weight_sq_fixed, gi, weight_sq_sum);
                            } else {
                                accumulate(weight_sq, gi, weight_sq_sum);
                            }
                        }
                    }
                    if comptime![plane_ops] {
                        // The whole plane leaves together, so lane 0 reads every entry the
                        // others blend.
                        if plane_all(num_active == 0u32) {
                            break;
                        }
                    } else if num_active == 0u32 {
                        break;
                    }
                }
                #[unroll]
                for c in 0..cols {
                    let px = px0 + c as u32 * col_step;
                    #[unroll]
                    for r in 0..rows {
                        let p = c * rows + r;
                        let py = py0 + r as u32;
                        if px < grid.width && py < grid.height {
                            let pixel = (py * grid.width + px) as usize;
                            let t = transmittance[p];
                            let alpha = 1.0f32 - t;
                            image[5 * pixel] = acc_r[p] + t * background_r;
                            image[5 * pixel + 1] = acc_g[p] + t * background_g;
                            image[5 * pixel + 2] = acc_b[p] + t * background_b;
                            image[5 * pixel + 3] = alpha;
                            let mut d = 0.0f32;
                            if alpha > 0.0f32 {
                                d = acc_depth[p] / alpha;
                            }
                            image[5 * pixel + 4] = d;
                            aux[2 * pixel] = u32::reinterpret(t);
                            aux[2 * pixel + 1] = contributed[p];
                        }
                    }
                }
            }

            /// Backward counterpart of [`rasterize_forward_direct`], for CPU adapters: each
            /// thread (a block of `rows_per_thread` rows in `cols_per_thread` columns
            /// `TILE_SIZE / cols_per_thread` apart, as in the forward) walks the tile's list back
            /// to front from the tile's longest contributing list, loops over the tile-uniform
            /// rows each Gaussian can reach ([`visible_rows`]), sums the Gaussian's gradient over
            /// its pixels and issues the 9 atomics once per (thread, Gaussian) it touched.
            /// Measured on lavapipe against summing over the tile in shared memory first (9
            /// atomics per tile and Gaussian, but 9 shared stores and loads per lane and a
            /// barrier pair per batch): forward+backward 1.26 vs 1.42 s at 100k Gaussians,
            /// 648×420 (`cargo bench --bench rasterizer -- --ab`, alternating).
            ///
            /// With `merged_buffer` a pixel keeps one running scalar `s = Σ_c buf_c·v_c +
            /// T_final·v_T` instead of the three colour buffers and `T_final`, `v_T`: the
            /// α-gradient needs only that sum (`v_α = T·(c·v) − s/(1−α)`), and its update is
            /// `s += α·T·(c·v)`. Each private-array access is a per-lane loop on lavapipe when
            /// the row index is dynamic, so this cuts them from 14 to 8 per pixel and Gaussian.
            ///
            /// With `plane_ops` plane lane 0 reads each list entry and broadcasts it, and the 9
            /// gradients are summed over the plane before one lane's atomics (forward+backward
            /// on/off 0.84 at 100k, 648×420, docs/rasterizer.md).
            ///
            /// With `ordered` (the deterministic mode) nothing is added atomically and
            /// `v_projected` is left as it is: every thread stores its partial gradient of each
            /// entry in shared memory, and after every round of `TILE_PIXELS / threads` entries
            /// the tile sums them in thread order into the entry's row (its emission slot
            /// `emission_slots[entry]`) of `v_entries [M, ENTRY_GRADIENT_WIDTH]` (zeroed);
            /// [`reduce_entry_gradients`] then sums each Gaussian's rows in a fixed order. Launch: cube count
            /// `(tiles_x, tiles_y)`, cube dim `(TILE_SIZE / cols_per_thread, TILE_SIZE /
            /// rows_per_thread)`.
            #[cube(launch)]
            pub fn rasterize_backward_direct(
                projected: &[f32],
                gaussian_ids: &[u32],
                ranges: &[u32],
                aux: &[u32],
                v_image: &[f32],
                v_projected: &[Atomic<$elem>],
                emission_slots: &[u32],
                v_entries: &mut [f32],
                grid: ImageGrid,
                background_r: f32,
                background_g: f32,
                background_b: f32,
                #[comptime] rows_per_thread: u32,
                #[comptime] cols_per_thread: u32,
                #[comptime] merged_buffer: bool,
                #[comptime] plane_ops: bool,
                #[comptime] ordered: bool,
            ) {
                let t = UNIT_POS;
                let col_step = comptime![TILE_SIZE / cols_per_thread];
                let px0 = CUBE_POS_X * TILE_SIZE + UNIT_POS_X;
                let py0 = CUBE_POS_Y * TILE_SIZE + UNIT_POS_Y * rows_per_thread;
                let tile = (CUBE_POS_Y * grid.tiles_x + CUBE_POS_X) as usize;
                let start = ranges[2 * tile];
                let rows = comptime![rows_per_thread as usize];
                let cols = comptime![cols_per_thread as usize];
                // Pixel `p = c · rows + r`: column `c`, row `r` of this thread's block.
                let pixels = comptime![(rows_per_thread * cols_per_thread) as usize];
                let tile_longest = Shared::<[Atomic<u32>]>::new_slice(1usize);
                if t == 0 {
                    tile_longest[0].store(0u32);
                }
                sync_cube();
                let mut state = BackwardPixels {
                    transmittance: Array::<f32>::new(pixels),
                    contributed: Array::<u32>::new(pixels),
                    v_r: Array::<f32>::new(pixels),
                    v_g: Array::<f32>::new(pixels),
                    v_b: Array::<f32>::new(pixels),
                    behind: Array::<f32>::new(pixels),
                    final_t: Array::<f32>::new(pixels),
                    v_final_t: Array::<f32>::new(pixels),
                    buf_r: Array::<f32>::new(pixels),
                    buf_g: Array::<f32>::new(pixels),
                    buf_b: Array::<f32>::new(pixels),
                };
                let mut longest = 0u32;
                #[unroll]
                for c in 0..cols {
                    let px = px0 + c as u32 * col_step;
                    #[unroll]
                    for r in 0..rows {
                        let p = c * rows + r;
                        state.transmittance[p] = 1.0f32;
                        state.final_t[p] = 1.0f32;
                        state.contributed[p] = 0u32;
                        state.v_r[p] = 0.0f32;
                        state.v_g[p] = 0.0f32;
                        state.v_b[p] = 0.0f32;
                        state.v_final_t[p] = 0.0f32;
                        state.buf_r[p] = 0.0f32;
                        state.buf_g[p] = 0.0f32;
                        state.buf_b[p] = 0.0f32;
                        state.behind[p] = 0.0f32;
                        let py = py0 + r as u32;
                        if px < grid.width && py < grid.height {
                            let pixel = (py * grid.width + px) as usize;
                            let final_t = f32::reinterpret(aux[2 * pixel]);
                            state.final_t[p] = final_t;
                            state.transmittance[p] = final_t;
                            state.contributed[p] = aux[2 * pixel + 1];
                            let vr = v_image[5 * pixel];
                            let vg = v_image[5 * pixel + 1];
                            let vb = v_image[5 * pixel + 2];
                            state.v_r[p] = vr;
                            state.v_g[p] = vg;
                            state.v_b[p] = vb;
                            let v_final_t =
                                background_r * vr + background_g * vg + background_b * vb
                                    - v_image[5 * pixel + 3];
                            state.v_final_t[p] = v_final_t;
                            state.behind[p] = final_t * v_final_t;
                            longest = u32::max(longest, aux[2 * pixel + 1]);
                        }
                    }
                }
                tile_longest[0].fetch_max(longest);
                sync_cube();
                // The tile's longest contributing list: entries past it touch no pixel.
                let list_len = workgroup_uniform_load_atomic(&tile_longest[0]);
                // Ordered: rounds of `batch` entries, each thread's partials in shared memory.
                let threads =
                    comptime![(TILE_SIZE / cols_per_thread) * (TILE_SIZE / rows_per_thread)];
                let batch = comptime![u32::max(1u32, TILE_PIXELS / threads)];
                let partials_len = comptime![if ordered {
                    (batch * threads * ENTRY_GRADIENT_WIDTH) as usize
                } else {
                    1usize
                }];
                let mut partials = Shared::<[f32]>::new_slice(partials_len);
                for offset in 0..list_len {
                    let rel = list_len - 1u32 - offset;
                    let mut grad = zero_gradient();
                    let mut touched = false;
                    // Read outside any branch on this thread's own state: the entry is uniform
                    // across the tile, so plane lane 0 can read it for all.
                    let (gi, splat) =
                        load_entry(gaussian_ids, (start + rel) as usize, projected, plane_ops);
                    let sigma_cut = visible_sigma(splat.opacity);
                    if rel_in_range(longest, list_len, offset) {
                        let (row_lo, row_hi) = visible_rows(
                            splat.my,
                            splat.ca,
                            splat.cb,
                            splat.cc,
                            sigma_cut,
                            py0,
                            rows_per_thread,
                        );
                        for r32 in row_lo..row_hi {
                            let dy = splat.my - ((py0 + r32) as f32 + 0.5f32);
                            #[unroll]
                            for c in 0..cols {
                                let p = c * rows + r32 as usize;
                                let dx = splat.mx - ((px0 + c as u32 * col_step) as f32 + 0.5f32);
                                if backward_pixel(
                                    &mut state,
                                    p,
                                    rel,
                                    dx,
                                    dy,
                                    &splat,
                                    sigma_cut,
                                    &mut grad,
                                    merged_buffer,
                                ) {
                                    touched = true;
                                }
                            }
                        }
                    }
                    if comptime![ordered] {
                        // Every thread stores its partial (zeros when untouched); the round's
                        // last entry sums them in thread order (`flush_partials`).
                        let slot = offset % batch;
                        store_partial(
                            &mut partials,
                            ((slot * threads + t) * ENTRY_GRADIENT_WIDTH) as usize,
                            &grad,
                        );
                        if slot == batch - 1u32 || offset == list_len - 1u32 {
                            sync_cube();
                            flush_partials(
                                &partials,
                                slot + 1u32,
                                offset - slot,
                                list_len,
                                start,
                                emission_slots,
                                v_entries,
                                threads,
                            );
                            sync_cube();
                        }
                    } else if comptime![plane_ops] {
                        // One lane adds the plane's sum: 9 atomics per plane, not per thread.
                        if plane_any(touched) {
                            let sum = plane_sum_gradient(&grad);
                            if UNIT_POS_PLANE == 0u32 {
                                add_gradient(v_projected, gi, &sum);
                            }
                        }
                    } else if touched {
                        // Threads whose pixels the Gaussian did not blend skip their atomics.
                        add_gradient(v_projected, gi, &grad);
                    }
                }
            }

            /// Backward tile pass (back to front from each pixel's last contributor). Takes the
            /// upstream gradient `v_image [H,W,5]` (the depth channel is not differentiated) and
            /// accumulates per-Gaussian gradients. Same launch shape as the forward.
            #[cube(launch)]
            pub fn rasterize_backward(
                projected: &[f32],
                gaussian_ids: &[u32],
                ranges: &[u32],
                aux: &[u32],
                v_image: &[f32],
                v_projected: &[Atomic<$elem>],
                grid: ImageGrid,
                background_r: f32,
                background_g: f32,
                background_b: f32,
            ) {
                let t = UNIT_POS;
                let px = CUBE_POS_X * TILE_SIZE + UNIT_POS_X;
                let py = CUBE_POS_Y * TILE_SIZE + UNIT_POS_Y;
                let inside = px < grid.width && py < grid.height;
                let pixel = (py * grid.width + px) as usize;
                let pix_x = px as f32 + 0.5f32;
                let pix_y = py as f32 + 0.5f32;
                let tile = (CUBE_POS_Y * grid.tiles_x + CUBE_POS_X) as usize;
                let start = ranges[2 * tile];
                let end = ranges[2 * tile + 1];

                let mut s_xy = Shared::<[f32]>::new_slice((2 * TILE_PIXELS) as usize);
                let mut s_conic = Shared::<[f32]>::new_slice((3 * TILE_PIXELS) as usize);
                let mut s_color = Shared::<[f32]>::new_slice((3 * TILE_PIXELS) as usize);
                let mut s_opacity = Shared::<[f32]>::new_slice(TILE_PIXELS as usize);
                let mut s_id = Shared::<[u32]>::new_slice(TILE_PIXELS as usize);

                let mut final_t = 1.0f32;
                let mut contributed = 0u32;
                let mut v_r = 0.0f32;
                let mut v_g = 0.0f32;
                let mut v_b = 0.0f32;
                let mut v_alpha_out = 0.0f32;
                if inside {
                    final_t = f32::reinterpret(aux[2 * pixel]);
                    contributed = aux[2 * pixel + 1];
                    v_r = v_image[5 * pixel];
                    v_g = v_image[5 * pixel + 1];
                    v_b = v_image[5 * pixel + 2];
                    v_alpha_out = v_image[5 * pixel + 3];
                }
                // d(rgb·v)/dα_k through the background term and d(alpha_out)/dα_k, both ∝ T_final.
                let v_final_t =
                    background_r * v_r + background_g * v_g + background_b * v_b - v_alpha_out;
                let mut transmittance = final_t;
                let mut buf_r = 0.0f32;
                let mut buf_g = 0.0f32;
                let mut buf_b = 0.0f32;

                let total = end - start;
                let num_batches = (total + TILE_PIXELS - 1) / TILE_PIXELS;
                for batch in 0..num_batches {
                    // Batches walk back from the end of the tile's list; within a batch, slot 0
                    // holds the back-most Gaussian.
                    let batch_end = end - batch * TILE_PIXELS;
                    let batch_len = u32::min(TILE_PIXELS, batch_end - start);
                    if t < batch_len {
                        let idx = batch_end - 1u32 - t;
                        let g = gaussian_ids[idx as usize];
                        let gi = g as usize;
                        let s = t as usize;
                        s_id[s] = g;
                        stage_splat(
                            projected,
                            gi,
                            s,
                            &mut s_xy,
                            &mut s_conic,
                            &mut s_color,
                            &mut s_opacity,
                        );
                    }
                    sync_cube();
                    for k in 0..batch_len {
                        let s = k as usize;
                        // Position of this entry in the tile's list, counted from `start`.
                        let rel = batch_end - 1u32 - k - start;
                        if rel < contributed {
                            let dx = s_xy[2 * s] - pix_x;
                            let dy = s_xy[2 * s + 1] - pix_y;
                            let ca = s_conic[3 * s];
                            let cb = s_conic[3 * s + 1];
                            let cc = s_conic[3 * s + 2];
                            let sigma = footprint(dx, dy, ca, cb, cc);
                            let opacity = s_opacity[s];
                            let vis = f32::exp(-sigma);
                            let alpha = f32::min(MAX_ALPHA, opacity * vis);
                            if sigma >= 0.0f32 && alpha >= ALPHA_THRESHOLD {
                                let ra = 1.0f32 / (1.0f32 - alpha);
                                transmittance *= ra;
                                let fac = alpha * transmittance;
                                let col_r = s_color[3 * s];
                                let col_g = s_color[3 * s + 1];
                                let col_b = s_color[3 * s + 2];
                                let v_alpha = (col_r * transmittance - buf_r * ra) * v_r
                                    + (col_g * transmittance - buf_g * ra) * v_g
                                    + (col_b * transmittance - buf_b * ra) * v_b
                                    - final_t * ra * v_final_t;
                                buf_r += col_r * fac;
                                buf_g += col_g * fac;
                                buf_b += col_b * fac;
                                let row = s_id[s] as usize * PROJECTED_WIDTH;
                                accumulate(v_projected, row + P_COLOR, fac * v_r);
                                accumulate(v_projected, row + P_COLOR + 1, fac * v_g);
                                accumulate(v_projected, row + P_COLOR + 2, fac * v_b);
                                if opacity * vis <= MAX_ALPHA {
                                    let v_sigma = -opacity * vis * v_alpha;
                                    let conic = row + P_CONIC;
                                    let mean = row + P_MEAN2D;
                                    accumulate(v_projected, conic, 0.5f32 * v_sigma * dx * dx);
                                    accumulate(v_projected, conic + 1, v_sigma * dx * dy);
                                    accumulate(v_projected, conic + 2, 0.5f32 * v_sigma * dy * dy);
                                    accumulate(v_projected, mean, v_sigma * (ca * dx + cb * dy));
                                    accumulate(
                                        v_projected,
                                        mean + 1,
                                        v_sigma * (cb * dx + cc * dy),
                                    );
                                    accumulate(v_projected, row + P_OPACITY, vis * v_alpha);
                                }
                            }
                        }
                    }
                    sync_cube();
                }
            }
        }
    };
}

rasterize_kernels!(
    native,
    f32,
    atomic_add_native,
    "Kernels accumulating with the adapter's float atomic add."
);
rasterize_kernels!(
    cas,
    u32,
    atomic_add_cas,
    "Kernels accumulating with a compare-and-swap loop (adapters without float atomics)."
);
