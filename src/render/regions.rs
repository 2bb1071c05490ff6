//! A render split into tile-aligned regions when its tile intersections exceed what one
//! binning pass holds (one storage binding of `u32` keys: 33.5 M intersections at lavapipe's
//! and WebGPU's 128 MiB; fewer in the deterministic mode or under `kernels.max_intersections`).
//!
//! The projection runs once for the whole image. Each region bins and blends the same
//! projected Gaussians with their centres moved by the region's corner
//! ([`splat::SplatInputs::shifted`]), so every pixel blends the Gaussians of its own tile in
//! the same depth order as in one pass; the regions' images are joined, and autodiff sums each
//! Gaussian's gradient over the regions. A region that does not fit is halved along its longer
//! side in tiles until each part fits. The tiles partition the image, so the regions'
//! intersections add up to the whole image's.

use super::splat::{self, PassOverflow, RasterConfig, SplatInputs, TileGrid};
use burn::tensor::Tensor;
use prisplat_kernels::constants::TILE_SIZE;

/// A rectangle of the image, pixels; its corner on the tile grid.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Region {
    /// Left column.
    pub x0: u32,
    /// Top row.
    pub y0: u32,
    /// Width.
    pub width: u32,
    /// Height.
    pub height: u32,
}

impl Region {
    /// The two halves along the longer side in tiles, split on a tile boundary; `None` for a
    /// single tile.
    fn halves(self) -> Option<(Region, Region, usize)> {
        let (tiles_x, tiles_y) = (
            self.width.div_ceil(TILE_SIZE),
            self.height.div_ceil(TILE_SIZE),
        );
        if tiles_x <= 1 && tiles_y <= 1 {
            return None;
        }
        Some(if tiles_y >= tiles_x {
            let top = tiles_y / 2 * TILE_SIZE;
            (
                Region {
                    height: top,
                    ..self
                },
                Region {
                    y0: self.y0 + top,
                    height: self.height - top,
                    ..self
                },
                0,
            )
        } else {
            let left = tiles_x / 2 * TILE_SIZE;
            (
                Region {
                    width: left,
                    ..self
                },
                Region {
                    x0: self.x0 + left,
                    width: self.width - left,
                    ..self
                },
                1,
            )
        })
    }
}

/// What the passes of one render produced.
pub struct SplitOutput {
    /// `[H,W,5]` r, g, b, alpha, expected depth of the region.
    pub image: Tensor<3>,
    /// `[N]` screen radius in pixels (0 = culled): the largest over the passes.
    pub radii: Tensor<1>,
    /// `[N]` pixels each Gaussian contributed to, summed over the passes.
    pub pixel_counts: Tensor<1>,
    /// `[N]` `Σ mask·(α·T)²`, summed over the passes.
    pub weight_sq: Tensor<1>,
    /// Tile intersections blended, summed over the passes.
    pub intersections: u64,
    /// Binning passes run (1: the image fitted one pass).
    pub passes: usize,
}

/// Blends `inputs` (projected for the whole `config.width × config.height` image) over
/// `region` of it, in as many passes as the intersections need (see the module docs).
/// `stats_mask` is the whole image's `[H,W]` mask (`[1,1]` without statistics); `grid`
/// carries the stage timer and the deterministic mode; `requested` is
/// `kernels.max_intersections` (0: the device's limit).
///
/// A single tile above `requested` is binned at the device's own limit; panics, naming the
/// counts, when a single tile needs more intersections than one binding holds.
pub fn splat_regions(
    inputs: &SplatInputs,
    region: Region,
    stats_mask: &Tensor<2>,
    config: &RasterConfig,
    grid: TileGrid,
    requested: u64,
) -> SplitOutput {
    let grid = TileGrid {
        width: region.width,
        height: region.height,
        ..grid
    };
    let whole = region.x0 == 0
        && region.y0 == 0
        && region.width == config.width
        && region.height == config.height;
    let shifted = if whole {
        SplatInputs::from_packed(inputs.projected.clone())
    } else {
        inputs.shifted(region.x0, region.y0)
    };
    let limit = splat::pass_limit(&inputs.projected.device(), &grid, requested);
    match splat::try_bin(&shifted, grid, limit) {
        Ok(binning) => {
            let mask = if config.accumulate_stats && !whole {
                let (x, y) = (region.x0 as usize, region.y0 as usize);
                stats_mask
                    .clone()
                    .slice([y..y + region.height as usize, x..x + region.width as usize])
            } else {
                stats_mask.clone()
            };
            let pass_config = RasterConfig {
                width: region.width,
                height: region.height,
                ..config.clone()
            };
            let out = splat::splat(shifted, &binning, mask, pass_config);
            SplitOutput {
                image: out.image,
                radii: binning.radii,
                pixel_counts: out.pixel_counts,
                weight_sq: out.weight_sq,
                intersections: binning.num_intersections,
                passes: 1,
            }
        }
        Err(overflow) => {
            let Some((a, b, axis)) = region.halves() else {
                // A tile alone above the configured limit goes at the device's own.
                if requested != 0 {
                    return splat_regions(inputs, region, stats_mask, config, grid, 0);
                }
                panic!("{}", single_tile_message(overflow, region, inputs.len()));
            };
            let first = splat_regions(inputs, a, stats_mask, config, grid, requested);
            let second = splat_regions(inputs, b, stats_mask, config, grid, requested);
            SplitOutput {
                image: Tensor::cat(vec![first.image, second.image], axis),
                radii: first.radii.max_pair(second.radii),
                pixel_counts: first.pixel_counts + second.pixel_counts,
                weight_sq: first.weight_sq + second.weight_sq,
                intersections: first.intersections + second.intersections,
                passes: first.passes + second.passes,
            }
        }
    }
}

/// The error of a tile no split can help: one tile's intersections (one per Gaussian over it)
/// exceed what one storage binding of the device holds.
fn single_tile_message(overflow: PassOverflow, region: Region, n: usize) -> String {
    format!(
        "splat: the tile at pixel ({}, {}) alone needs {} intersections ({} Gaussians in the \
         scene), more than the {} one storage binding of this device holds: lower the \
         Gaussian budget",
        region.x0, region.y0, overflow.needed, n, overflow.limit
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn halves_split_the_longer_side_on_a_tile_boundary_and_cover_the_region() {
        let r = Region {
            x0: 32,
            y0: 16,
            width: 100,
            height: 40,
        };
        // 7 × 3 tiles: split across x at 3 tiles.
        let (a, b, axis) = r.halves().unwrap();
        assert_eq!(axis, 1);
        assert_eq!((a.x0, a.width, b.x0, b.width), (32, 48, 80, 52));
        assert_eq!((a.y0, a.height), (16, 40));
        assert_eq!((b.y0, b.height), (16, 40));
        let tall = Region {
            x0: 0,
            y0: 0,
            width: 16,
            height: 33,
        };
        let (top, bottom, axis) = tall.halves().unwrap();
        assert_eq!(axis, 0);
        assert_eq!((top.height, bottom.y0, bottom.height), (16, 16, 17));
        let tile = Region {
            x0: 0,
            y0: 0,
            width: 16,
            height: 9,
        };
        assert!(tile.halves().is_none());
    }
}
