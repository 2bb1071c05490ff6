//! Constants shared by the kernels and the host code. Each is named once, here.

/// Tile side in pixels (gsplat and Brush use 16×16 tiles).
pub const TILE_SIZE: u32 = 16;
/// Pixels per tile = threads per rasterization workgroup.
pub const TILE_PIXELS: u32 = TILE_SIZE * TILE_SIZE;
/// Smallest alpha that is blended (gsplat/Inria `ALPHA_THRESHOLD`, 1/255).
pub const ALPHA_THRESHOLD: f32 = 1.0 / 255.0;
/// Largest alpha of one Gaussian at one pixel (Inria/gsplat clamp 0.99, keeps 1/(1-α) ≤ 100).
pub const MAX_ALPHA: f32 = 0.99;
/// Blending stops once transmittance would drop to or below this (Inria/gsplat 1e-4).
pub const TRANSMITTANCE_EPS: f32 = 1e-4;
/// Upper bound of the screen extent in standard deviations (gsplat 3.33); the opacity-aware
/// extent `sqrt(2 ln(255·o))` is used when smaller, so every pixel with α ≥ 1/255 is inside.
pub const MAX_EXTENT_SIGMA: f32 = 3.33;
/// Vertically adjacent pixels one thread blends in the direct (CPU-adapter) kernels (a whole
/// tile column; measured on lavapipe at 100k Gaussians, 648×420, fwd+bwd: 4 rows 2.1–2.4 s,
/// 8 rows 1.6 s, 16 rows 1.35–1.5 s, alternating runs of `cargo bench -- --only 100000`): each
/// Gaussian load is shared by this many pixels. It is also the number of Gaussians per batch
/// of the tile-summed backward (`TILE_PIXELS` partial sums in shared memory).
pub const ROWS_PER_THREAD: u32 = 16;
/// Threads per workgroup of the 1D kernels (scan, radix sort, per-Gaussian work).
pub const WORKGROUP: u32 = 256;
/// Elements each thread of the scan kernels handles.
pub const ITEMS_PER_THREAD: u32 = 4;
/// Elements per scan block (`WORKGROUP * ITEMS_PER_THREAD`).
pub const BLOCK: u32 = WORKGROUP * ITEMS_PER_THREAD;
/// Elements each thread of the radix kernels holds in registers (16 measured on lavapipe against
/// 4: see `radix.rs`).
pub const RADIX_ITEMS_PER_THREAD: u32 = 16;
/// Elements per radix block (`WORKGROUP * RADIX_ITEMS_PER_THREAD`).
pub const RADIX_BLOCK: u32 = WORKGROUP * RADIX_ITEMS_PER_THREAD;
/// Radix digit width in bits.
pub const RADIX_BITS: u32 = 4;
/// Number of radix digit values (`2^RADIX_BITS`).
pub const RADIX_BINS: u32 = 1 << RADIX_BITS;
