//! Per-Gaussian screen bounds, intersection emission and per-tile ranges.

// `!(x > 0)` is deliberate: it rejects NaN as well, and `is_nan` is not a CubeCL intrinsic.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use crate::constants::{ALPHA_THRESHOLD, MAX_EXTENT_SIGMA, TILE_SIZE};
use crate::project::{P_CONIC, P_DEPTH, P_MEAN2D, P_OPACITY, PROJECTED_WIDTH};
use cubecl::prelude::*;

/// Sort key given to culled Gaussians: after every finite positive depth.
pub const CULLED_KEY: u32 = 0xFFFF_FFFF;

/// Image and tile-grid sizes, passed to every binning and rasterization kernel.
#[derive(CubeLaunch, CubeType)]
pub struct ImageGrid {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Tiles along x: `ceil(width / TILE_SIZE)`.
    pub tiles_x: u32,
    /// Tiles along y: `ceil(height / TILE_SIZE)`.
    pub tiles_y: u32,
}

/// Per Gaussian `g < n`: screen extent from the opacity-aware sigma bound, the tile rectangle
/// `[x0, x1) × [y0, y1)` it overlaps (`bounds[4g..4g+4]`), the number of tiles, the pixel radius
/// (max over both axes, 0 when culled), and the depth sort key (`f32` bits of a positive depth).
///
/// Input: the packed projection `projected [n, PROJECTED_WIDTH]` (`crate::project`): centre in
/// pixels, conic `(a,b,c)` (inverse covariance), opacity in [0,1] (0 marks a Gaussian the
/// projection rejected), camera-space depth.
#[cube(launch)]
pub fn tile_bounds(
    projected: &[f32],
    bounds: &mut [u32],
    tile_counts: &mut [u32],
    radii: &mut [f32],
    depth_keys: &mut [u32],
    ids: &mut [u32],
    grid: ImageGrid,
    n: u32,
) {
    let g = ABSOLUTE_POS as u32;
    if g >= n {
        terminate!();
    }
    let gi = g as usize;
    ids[gi] = g;
    bounds[4 * gi] = 0u32;
    bounds[4 * gi + 1] = 0u32;
    bounds[4 * gi + 2] = 0u32;
    bounds[4 * gi + 3] = 0u32;
    tile_counts[gi] = 0u32;
    radii[gi] = 0.0f32;
    depth_keys[gi] = CULLED_KEY;

    let row = gi * PROJECTED_WIDTH;
    let opacity = projected[row + P_OPACITY];
    let depth = projected[row + P_DEPTH];
    let a = projected[row + P_CONIC];
    let b = projected[row + P_CONIC + 1];
    let c = projected[row + P_CONIC + 2];
    let mx = projected[row + P_MEAN2D];
    let my = projected[row + P_MEAN2D + 1];
    let det = a * c - b * b;
    // Finiteness from the exponent bits (compilers may fold NaN comparisons away), then range.
    let finite_inputs = crate::project::finite(opacity)
        && crate::project::finite(depth)
        && crate::project::finite(det)
        && crate::project::finite(mx)
        && crate::project::finite(my);
    if !finite_inputs || !(opacity >= ALPHA_THRESHOLD) || !(depth > 0.0f32) || !(det > 0.0f32) {
        terminate!();
    }
    // Covariance diagonal from the conic: Σ = conic⁻¹.
    let var_x = c / det;
    let var_y = a / det;
    let extent = f32::min(
        MAX_EXTENT_SIGMA,
        f32::sqrt(2.0f32 * f32::ln(opacity / ALPHA_THRESHOLD)),
    );
    let radius_x = f32::ceil(extent * f32::sqrt(var_x));
    let radius_y = f32::ceil(extent * f32::sqrt(var_y));
    let w = grid.width as f32;
    let h = grid.height as f32;
    if !(radius_x > 0.0f32 || radius_y > 0.0f32)
        || !(mx + radius_x > 0.0f32)
        || !(mx - radius_x < w)
        || !(my + radius_y > 0.0f32)
        || !(my - radius_y < h)
    {
        terminate!();
    }
    let ts = TILE_SIZE as f32;
    let tx = grid.tiles_x as f32;
    let ty = grid.tiles_y as f32;
    // Clamp in float before converting: radii may be huge.
    let x0 = u32::cast_from(f32::clamp(f32::floor((mx - radius_x) / ts), 0.0f32, tx));
    let x1 = u32::cast_from(f32::clamp(f32::ceil((mx + radius_x) / ts), 0.0f32, tx));
    let y0 = u32::cast_from(f32::clamp(f32::floor((my - radius_y) / ts), 0.0f32, ty));
    let y1 = u32::cast_from(f32::clamp(f32::ceil((my + radius_y) / ts), 0.0f32, ty));
    let count = (x1 - x0) * (y1 - y0);
    if count == 0u32 {
        terminate!();
    }
    bounds[4 * gi] = x0;
    bounds[4 * gi + 1] = y0;
    bounds[4 * gi + 2] = x1;
    bounds[4 * gi + 3] = y1;
    tile_counts[gi] = count;
    radii[gi] = f32::max(radius_x, radius_y);
    depth_keys[gi] = u32::reinterpret(depth);
}

/// `dst[i] = i` for `i < n`.
#[cube(launch)]
pub fn iota_u32(dst: &mut [u32], n: u32) {
    let i = ABSOLUTE_POS as u32;
    if i < n {
        dst[i as usize] = i;
    }
}

/// `dst[i] = src[index[i]]` for `i < n`.
#[cube(launch)]
pub fn gather_u32(src: &[u32], index: &[u32], dst: &mut [u32], n: u32) {
    let i = ABSOLUTE_POS as u32;
    if i < n {
        dst[i as usize] = src[index[i as usize] as usize];
    }
}

/// For the `j`-th Gaussian in depth order (`sorted_ids[j]`), writes one (tile id, Gaussian id)
/// pair per overlapped tile at `offsets[j]..`, so intersections come out depth-ordered.
#[cube(launch)]
pub fn emit_intersections(
    sorted_ids: &[u32],
    offsets: &[u32],
    bounds: &[u32],
    tile_keys: &mut [u32],
    gaussian_ids: &mut [u32],
    grid: ImageGrid,
    n: u32,
) {
    let j = ABSOLUTE_POS as u32;
    if j >= n {
        terminate!();
    }
    let g = sorted_ids[j as usize];
    let gi = g as usize;
    let x0 = bounds[4 * gi];
    let y0 = bounds[4 * gi + 1];
    let x1 = bounds[4 * gi + 2];
    let y1 = bounds[4 * gi + 3];
    let mut out = offsets[j as usize];
    for y in y0..y1 {
        for x in x0..x1 {
            tile_keys[out as usize] = y * grid.tiles_x + x;
            gaussian_ids[out as usize] = g;
            out += 1u32;
        }
    }
}

/// From tile-sorted keys, each tile's `[start, end)` range: `ranges[2t]`, `ranges[2t+1]`
/// (the buffer must start zeroed so empty tiles read `[0, 0)`).
#[cube(launch)]
pub fn tile_ranges(tile_keys: &[u32], ranges: &mut [u32], num_intersections: u32) {
    let i = ABSOLUTE_POS as u32;
    if i >= num_intersections {
        terminate!();
    }
    let tile = tile_keys[i as usize];
    if i == 0u32 {
        ranges[(2 * tile) as usize] = 0u32;
    } else {
        let prev = tile_keys[(i - 1) as usize];
        if prev != tile {
            ranges[(2 * prev + 1) as usize] = i;
            ranges[(2 * tile) as usize] = i;
        }
    }
    if i == num_intersections - 1 {
        ranges[(2 * tile + 1) as usize] = num_intersections;
    }
}
