//! CubeCL kernels of the PriSplat tile rasterizer, its SSIM loss and its row ordering.
//!
//! The pipeline (host orchestration lives in `prisplat::render::splat`):
//!
//! 1. [`binning::tile_bounds`] — per Gaussian: opacity-aware screen extent, tile rectangle,
//!    number of tiles hit, depth sort key.
//! 2. [`radix::radix_count`] / [`radix::radix_scatter`] with [`scan`] — a stable LSD radix sort
//!    (4 bits a pass) used twice: Gaussians by depth, then intersections by tile id.
//! 3. [`binning::emit_intersections`] and [`binning::tile_ranges`] — the (tile, Gaussian) list and
//!    each tile's `[start, end)` range in it.
//! 4. [`rasterize::native::rasterize_forward`] — 16×16 tiles blended front to back with early stop.
//! 5. [`rasterize::native::rasterize_backward`] / [`rasterize::cas::rasterize_backward`] — the
//!    reverse walk, gradients accumulated with float atomics or a compare-and-swap loop.
//!
//! Also [`ssim`]: the fused SSIM loss forward/backward; [`order`]: sort keys that rank rows by
//! a float on the device (density control sorts and compacts its rows with the radix sort).
//!
//! Conventions: pixel centres at `(x + 0.5, y + 0.5)`; conics are the upper triangle `(a, b, c)`
//! of the inverse 2D covariance; all buffers are flat and contiguous.

pub mod binning;
pub mod constants;
pub mod order;
pub mod project;
pub mod radix;
pub mod rasterize;
pub mod scan;
pub mod ssim;

pub use rasterize::{atomic_add_cas, atomic_add_native};
