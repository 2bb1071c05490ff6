//! The custom splat op: a burn backend extension whose forward and backward run the CubeCL
//! tile kernels of `prisplat-kernels`.
//!
//! Three stages, each its own op, with every intermediate passed explicitly (gsplat's shape):
//!
//! 1. [`SplatBackend::splat_count`]: per-Gaussian tile rectangles, depth sort, scan of the tile
//!    counts ([`TileCounts`]).
//! 2. The host reads the intersection total (one read-back of per-chunk partial sums; its
//!    value sizes the next buffers, so it cannot stay on the device) and
//!    [`SplatBackend::splat_emit`] writes the per-tile, depth-ordered Gaussian lists
//!    ([`TileLists`]). A total above what one pass holds ([`pass_limit`]) is returned instead
//!    ([`try_bin`]), and `crate::render::regions` bins tile-aligned regions of the image apart.
//! 3. [`SplatBackend::splat_forward`] blends the tiles from those lists; the autodiff node keeps
//!    the same lists for [`SplatBackend::splat_backward`], so a backward can only ever use its
//!    own forward's binning, however many renders are in flight.
//!
//! The projection ([`SplatBackend::project_forward`]) is a kernel with its own backward.
//! Backends: `Cube` (wgpu and any other CubeCL runtime), `Fusion` (lazy, generated),
//! `Autodiff` (hand-written backward in [`autodiff`]).

mod autodiff;
pub(crate) mod cube;

use burn::backend::fusion::custom::TensorSpec;
use burn::backend::tensor::{FloatTensor, IntTensor};
use burn::backend::{Backend, Dispatch, ExtensionType, TensorMetadata, backend_extension};
use burn::tensor::{DType, Int, Shape, Tensor};
use prisplat_kernels::constants::TILE_SIZE;
pub use prisplat_kernels::project::{
    P_COLOR, P_CONIC, P_DEPTH, P_MEAN2D, P_OPACITY, PROJECTED_WIDTH,
};
use prisplat_kernels::rasterize::ENTRY_GRADIENT_WIDTH;

/// How the backward pass (and the forward statistics) accumulate floats across threads.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum AtomicMode {
    /// Float atomic add where the adapter reports it, compare-and-swap otherwise.
    #[default]
    Auto,
    /// Always the adapter's float atomic add (fails to compile on adapters without it).
    FloatAdd,
    /// Always the compare-and-swap loop on `u32` bits (works on every adapter).
    CompareExchange,
}

/// Which pair of tile kernels (forward and backward) runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum TileKernel {
    /// `Direct` on CPU adapters (no physical card, e.g. lavapipe), `SharedMemory` on GPUs.
    #[default]
    Auto,
    /// Gaussians staged through workgroup memory in batches (the GPU layout of gsplat/Brush).
    SharedMemory,
    /// No workgroup memory or barriers; each thread reads its tile's Gaussians from global
    /// memory for `ROWS_PER_THREAD` pixels at once and the backward sums over those pixels
    /// before its atomics (faster on CPU adapters: barriers are costly there, every per-lane
    /// load is a gather, and float atomics are compare-and-swap loops).
    Direct,
    /// `Direct` with plane (subgroup) operations: lane 0 of each plane reads each Gaussian and
    /// broadcasts it, and the backward sums each Gaussian's gradient over the plane before one
    /// lane's 9 atomics. Needs an adapter with subgroup operations (fails to compile without);
    /// `Auto` picks it on CPU adapters with a fixed plane size
    /// ([`crate::device::fixed_plane_size`]).
    DirectPlanes,
}

impl TileKernel {
    /// Whether this is one of the CPU-adapter kernel pairs (`Direct`, `DirectPlanes`), whose
    /// launch shape and arguments differ from `SharedMemory`'s.
    pub fn is_direct(self) -> bool {
        matches!(self, Self::Direct | Self::DirectPlanes)
    }
}

/// Host parameters of one rasterization (everything but the tensors).
#[derive(Clone, Debug, PartialEq)]
pub struct RasterConfig {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// RGB composited behind the Gaussians, linear [0,1].
    pub background: [f32; 3],
    /// Accumulate per-Gaussian pixel counts and `Σ mask·(α·T)²` in the forward pass.
    pub accumulate_stats: bool,
    /// Float accumulation strategy.
    pub atomics: AtomicMode,
    /// Tile kernel variant (resolved: `Auto` is treated as `SharedMemory`).
    pub tile_kernel: TileKernel,
    /// Refinements, rows per thread and the stage timer of the blending kernels.
    pub kernels: crate::render::kernel_tuning::KernelTuning,
}

/// Camera and SH layout of one projection (host values, see `prisplat_kernels::project`).
#[derive(Clone, Debug, PartialEq)]
pub struct ProjectConfig {
    /// World-to-camera rotation, row-major.
    pub rotation: [f32; 9],
    /// World-to-camera translation.
    pub translation: [f32; 3],
    /// Camera centre in world coordinates.
    pub center: [f32; 3],
    /// Intrinsics `[fx, fy, cx, cy]`, pixels.
    pub intrinsics: [f32; 4],
    /// Image `[width, height]`, pixels.
    pub size: [f32; 2],
    /// SH coefficients used per channel, `(d+1)²` clamped to the stored count.
    pub sh_used: u32,
}

#[allow(clippy::too_many_arguments)]
fn project_meta(
    means: &TensorSpec,
    _: &TensorSpec,
    _: &TensorSpec,
    _: &TensorSpec,
    _: &TensorSpec,
    _: &TensorSpec,
    _: &ProjectConfig,
) -> TensorSpec {
    TensorSpec::new(Shape::new([means.shape[0], PROJECTED_WIDTH]), DType::F32)
}

#[allow(clippy::too_many_arguments)]
fn project_backward_meta(
    means: &TensorSpec,
    log_scales: &TensorSpec,
    quats: &TensorSpec,
    sh_dc: &TensorSpec,
    sh_rest: &TensorSpec,
    logits: &TensorSpec,
    _: &TensorSpec,
    _: &ProjectConfig,
) -> (
    TensorSpec,
    TensorSpec,
    TensorSpec,
    TensorSpec,
    TensorSpec,
    TensorSpec,
) {
    (
        means.clone(),
        log_scales.clone(),
        quats.clone(),
        sh_dc.clone(),
        sh_rest.clone(),
        logits.clone(),
    )
}

/// Largest storage-buffer binding assumed where the device states none, bytes: wgpu's default
/// `max_storage_buffer_binding_size` (128 MiB; lavapipe's and WebGPU's limit). A CubeCL
/// device's own limit ([`crate::device::max_binding_bytes`]) is used where it has one. The
/// tile-key and id buffers of the intersections (4 bytes each) must fit one binding.
pub const MAX_STORAGE_BINDING_BYTES: u64 = 128 << 20;
/// Most tile intersections one render holds at [`MAX_STORAGE_BINDING_BYTES`]: one binding of
/// u32 keys (33 554 432; a device with larger bindings holds more).
pub const MAX_INTERSECTIONS: u64 = MAX_STORAGE_BINDING_BYTES / 4;

/// Most Gaussians one render bins: its scan over the Gaussians' tile counts launches one cube
/// per 1 024 (`BLOCK`) along x, at most 65 535 (WebGPU's and Vulkan's dispatch limit), so
/// 67 107 840. The configuration refuses budgets above it (`TrainConfig::validate`).
pub const MAX_GAUSSIANS: usize = 65_535 * prisplat_kernels::constants::BLOCK as usize;

/// The image a binning is for, pixels (tiles of `TILE_SIZE`² pixels).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TileGrid {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Sync after each binning stage and print its time (`KernelTuning::profile_stages`).
    pub profile_stages: bool,
    /// Also record where each intersection was emitted ([`TileLists::emission_slots`] and the
    /// depth-order segments), for the deterministic backward (`KernelTuning::deterministic`).
    pub deterministic: bool,
}

impl TileGrid {
    /// Number of tiles covering the image.
    pub fn num_tiles(&self) -> usize {
        (self.width.div_ceil(TILE_SIZE) * self.height.div_ceil(TILE_SIZE)) as usize
    }
}

/// Stage 1 of the binning, per Gaussian (all `u32` but `radii`): what the emission needs.
#[derive(ExtensionType)]
#[extension_type(fusion)]
pub struct TileCounts<B: Backend> {
    /// `[4N]` tile rectangle `[x0, y0, x1, y1)` of each Gaussian (empty when culled).
    pub bounds: IntTensor<B>,
    /// `[N]` Gaussian ids in front-to-back depth order.
    pub sorted_ids: IntTensor<B>,
    /// `[N]` tiles touched by each Gaussian, in depth order.
    pub sorted_counts: IntTensor<B>,
    /// `[N]` exclusive scan of `sorted_counts`: where each Gaussian's intersections start.
    pub offsets: IntTensor<B>,
    /// `[1]` sum of the tile counts in `u32` (wraps past `u32::MAX`), written by the scan; the
    /// binning reads the exact total from `sorted_counts` instead ([`try_bin`]).
    pub total: IntTensor<B>,
    /// `[N]` screen radius in pixels, 0 when culled.
    pub radii: FloatTensor<B>,
}

/// Stage 2 of the binning: which Gaussians each tile blends, front to back. The forward blends
/// from these lists and its autodiff node keeps them for the backward.
#[derive(ExtensionType, Clone, Debug)]
#[extension_type(fusion)]
pub struct TileLists<B: Backend> {
    /// `[max(M,1)]` `u32` Gaussian id of each of the M intersections, sorted by (tile, depth).
    pub gaussian_ids: IntTensor<B>,
    /// `[T·2]` `u32` per-tile `[start, end)` into `gaussian_ids` (T tiles, row-major).
    pub ranges: IntTensor<B>,
    /// `[max(M,1)]` `u32`, deterministic binning only (a 1-element placeholder otherwise):
    /// each sorted intersection's position in emission order, where the Gaussian of depth rank
    /// `j` owns the `depth_counts[j]` slots from `depth_offsets[j]` (its tiles row by row).
    pub emission_slots: IntTensor<B>,
    /// `[N]` (deterministic only, else `[1]`) Gaussian ids in front-to-back depth order.
    pub depth_order: IntTensor<B>,
    /// `[N]` (deterministic only, else `[1]`) first emission slot of each depth rank.
    pub depth_offsets: IntTensor<B>,
    /// `[N]` (deterministic only, else `[1]`) tiles touched by each depth rank.
    pub depth_counts: IntTensor<B>,
}

fn u32_spec(len: usize) -> TensorSpec {
    TensorSpec::new(Shape::new([len.max(1)]), DType::U32)
}

fn count_meta(projected: &TensorSpec, _: &TileGrid) -> TileCountsMetadata {
    let n = projected.shape[0];
    TileCountsMetadata {
        bounds: u32_spec(4 * n),
        sorted_ids: u32_spec(n),
        sorted_counts: u32_spec(n),
        offsets: u32_spec(n),
        total: u32_spec(1),
        radii: TensorSpec::new(Shape::new([n]), DType::F32),
    }
}

fn emit_meta(
    counts: &TileCountsMetadata,
    num_intersections: &usize,
    grid: &TileGrid,
) -> TileListsMetadata {
    let (slots, per_gaussian) = if grid.deterministic {
        (*num_intersections, counts.radii.shape[0])
    } else {
        (1, 1)
    };
    TileListsMetadata {
        gaussian_ids: u32_spec(*num_intersections),
        ranges: u32_spec(grid.num_tiles() * 2),
        emission_slots: u32_spec(slots),
        depth_order: u32_spec(per_gaussian),
        depth_offsets: u32_spec(per_gaussian),
        depth_counts: u32_spec(per_gaussian),
    }
}

/// Outputs of [`SplatBackend::splat_forward`], as primitives: image, aux, pixel counts,
/// weight².
pub type ForwardPrimitives<B> = (
    FloatTensor<B>,
    FloatTensor<B>,
    FloatTensor<B>,
    FloatTensor<B>,
);

/// Output shapes of the forward op, shared by the fusion metadata and the kernels.
fn forward_specs(num_gaussians: usize, config: &RasterConfig) -> [TensorSpec; 4] {
    let (h, w) = (config.height as usize, config.width as usize);
    [
        TensorSpec::new(Shape::new([h, w, 5]), DType::F32),
        TensorSpec::new(Shape::new([h, w, 2]), DType::F32),
        TensorSpec::new(Shape::new([num_gaussians]), DType::F32),
        TensorSpec::new(Shape::new([num_gaussians]), DType::F32),
    ]
}

fn forward_meta(
    projected: &TensorSpec,
    _lists: &TileListsMetadata,
    _stats_mask: &TensorSpec,
    config: &RasterConfig,
) -> (TensorSpec, TensorSpec, TensorSpec, TensorSpec) {
    let [a, b, c, d] = forward_specs(projected.shape[0], config);
    (a, b, c, d)
}

fn backward_meta(
    projected: &TensorSpec,
    _lists: &TileListsMetadata,
    _aux: &TensorSpec,
    _v_image: &TensorSpec,
    _config: &RasterConfig,
) -> TensorSpec {
    projected.clone()
}

/// Backend extension of the tile rasterizer.
///
/// Shapes: `projected [N, PROJECTED_WIDTH]`, the projection's packed rows (centre in pixels,
/// conic, colour, opacity, camera depth at the `P_*` columns; the depth is not differentiated),
/// read in place by every kernel; `stats_mask [H,W]` (read only when `config.accumulate_stats`;
/// any shape otherwise).
// The extension macro needs output tuples spelled out (no type aliases).
#[allow(clippy::type_complexity)]
#[backend_extension(Cube, Fusion, Autodiff)]
pub trait SplatBackend: Backend {
    /// Binning stage 1: tile rectangles, radii and depth order of `N` projected Gaussians, and
    /// the scan of their tile counts. Not differentiated.
    #[fusion(meta = count_meta)]
    fn splat_count(projected: FloatTensor<Self>, grid: TileGrid) -> TileCounts<Self>;

    /// Binning stage 2: the `num_intersections` (the exact sum of the tile counts, read by the
    /// host) tile intersections, sorted by (tile, depth), and the per-tile ranges.
    #[fusion(meta = emit_meta)]
    fn splat_emit(
        #[extension_type] counts: TileCounts<Self>,
        num_intersections: usize,
        grid: TileGrid,
    ) -> TileLists<Self>;

    /// Forward blending over the tiles of `lists`. Returns `image [H,W,5]` (rgb with
    /// background, alpha, expected depth), `aux [H,W,2]` (backward state), `pixel_counts [N]`,
    /// `weight_sq [N]`.
    #[fusion(meta = forward_meta)]
    fn splat_forward(
        projected: FloatTensor<Self>,
        #[extension_type] lists: TileLists<Self>,
        stats_mask: FloatTensor<Self>,
        config: RasterConfig,
    ) -> (
        FloatTensor<Self>,
        FloatTensor<Self>,
        FloatTensor<Self>,
        FloatTensor<Self>,
    );

    /// Per-Gaussian projection kernel: packed `[N, PROJECTED_WIDTH]` (centre, conic, colour,
    /// opacity, depth) from `means [N,3]`, `log_scales [N,3]`, `quats [N,4]`, `sh_dc [N,1,3]`,
    /// `sh_rest [N,K−1,3]` (a rank-1 placeholder at SH degree 0), `logits [N]`.
    #[fusion(meta = project_meta)]
    #[allow(clippy::too_many_arguments)]
    fn project_forward(
        means: FloatTensor<Self>,
        log_scales: FloatTensor<Self>,
        quats: FloatTensor<Self>,
        sh_dc: FloatTensor<Self>,
        sh_rest: FloatTensor<Self>,
        logits: FloatTensor<Self>,
        config: ProjectConfig,
    ) -> FloatTensor<Self>;

    /// Backward of [`SplatBackend::project_forward`] given the packed gradient.
    #[fusion(meta = project_backward_meta)]
    #[allow(clippy::too_many_arguments)]
    fn project_backward(
        means: FloatTensor<Self>,
        log_scales: FloatTensor<Self>,
        quats: FloatTensor<Self>,
        sh_dc: FloatTensor<Self>,
        sh_rest: FloatTensor<Self>,
        logits: FloatTensor<Self>,
        v_projected: FloatTensor<Self>,
        config: ProjectConfig,
    ) -> (
        FloatTensor<Self>,
        FloatTensor<Self>,
        FloatTensor<Self>,
        FloatTensor<Self>,
        FloatTensor<Self>,
        FloatTensor<Self>,
    );

    /// Backward blending over the forward's `lists`: the gradient of the loss w.r.t.
    /// `projected`, `[N, PROJECTED_WIDTH]` in its layout (depth column 0), given
    /// `v_image [H,W,5]` (depth channel ignored).
    #[fusion(meta = backward_meta)]
    fn splat_backward(
        projected: FloatTensor<Self>,
        #[extension_type] lists: TileLists<Self>,
        aux: FloatTensor<Self>,
        v_image: FloatTensor<Self>,
        config: RasterConfig,
    ) -> FloatTensor<Self>;
}

/// Projected Gaussians handed to the rasterizer (see [`super::project::Projected`]): the
/// packed projection the kernels read in place.
pub struct SplatInputs {
    /// `[N, PROJECTED_WIDTH]`: per Gaussian the pixel centre (`P_MEAN2D`, 2), the conic's upper
    /// triangle `(a,b,c)` of the inverse 2D covariance (`P_CONIC`, 3), view-dependent RGB
    /// (`P_COLOR`, 3), opacity in [0,1], 0 for rejected Gaussians (`P_OPACITY`), and the
    /// camera-space depth, positive in front of the camera (`P_DEPTH`; not differentiated:
    /// the rasterizer's gradient leaves it 0).
    pub projected: Tensor<2>,
}

/// One render's binning at the tensor level (see the module docs).
pub struct Binning {
    /// The tile lists the forward blends and its backward reuses.
    pub lists: TileLists<Dispatch>,
    /// `[N]` screen radius in pixels (0 = culled).
    pub radii: Tensor<1>,
    /// Tile intersections M (each blends ≤ `TILE_SIZE`² pixels).
    pub num_intersections: u64,
    /// The grid the lists are for.
    pub grid: TileGrid,
}

/// Tile counts summed per chunk on the device before the host adds the partial sums: each
/// partial is at most `COUNT_CHUNK` × tiles, below `u32::MAX` for images up to 16.7 M tiles
/// (65 536² pixels), and the read-back is `N / COUNT_CHUNK` values instead of N.
const COUNT_CHUNK: usize = 256;

/// The exact sum of the `[N]` `u32` tile counts `counts`: partial sums of [`COUNT_CHUNK`]
/// counts on the device, read back (one read-back of `⌈N / COUNT_CHUNK⌉` values) and added in
/// `u64`. The scan's own `u32` total wraps once N × tiles can pass `u32::MAX` (1.5 M
/// Gaussians over the 8 160 tiles of a 1080p image can), and would then size the buffers too
/// small.
fn exact_total(counts: &IntTensor<Dispatch>, n: usize) -> u64 {
    let counts = Tensor::<1, Int>::from_dispatch(counts.clone()).narrow(0, 0, n);
    let chunks = n.div_ceil(COUNT_CHUNK);
    let padded = chunks * COUNT_CHUNK;
    let counts = if padded > n {
        let pad = Tensor::<1, Int>::zeros([padded - n], &counts.device()).cast(counts.dtype());
        Tensor::cat(vec![counts, pad], 0)
    } else {
        counts
    };
    counts
        .reshape([chunks, COUNT_CHUNK])
        .sum_dim(1)
        .into_data()
        .iter::<u64>()
        .sum()
}

/// A binning that one pass cannot hold: the tile intersections the grid needs and the most
/// one pass holds ([`pass_limit`]). [`crate::render`] then splits the image into tile-aligned
/// regions and bins each alone.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PassOverflow {
    /// Tile intersections the grid needs.
    pub needed: u64,
    /// Most tile intersections one pass holds.
    pub limit: u64,
}

/// Most tile intersections one binning pass of `grid` holds on `device`: one storage binding
/// of `u32` keys (the device's own limit, [`crate::device::max_binding_bytes`], else
/// [`MAX_STORAGE_BINDING_BYTES`]), in the deterministic mode also one binding of the ordered
/// backward's 9 gradient floats per intersection, and at most `requested` when it is not 0
/// (`kernels.max_intersections`).
pub fn pass_limit(device: &burn::tensor::Device, grid: &TileGrid, requested: u64) -> u64 {
    let binding = crate::device::max_binding_bytes(device).unwrap_or(MAX_STORAGE_BINDING_BYTES);
    let mut limit = binding / 4;
    if grid.deterministic {
        limit = limit.min(binding / (ENTRY_GRADIENT_WIDTH as u64 * 4));
    }
    if requested > 0 {
        limit = limit.min(requested);
    }
    limit
}

/// Bins projected Gaussians into the tiles of `grid` in one pass, when at most `limit` tile
/// intersections ([`pass_limit`]) need it: stage 1 on the device, the read-back of the exact
/// total ([`exact_total`]), stage 2 on the device. Above `limit` nothing is emitted and the
/// counts come back as [`PassOverflow`].
pub fn try_bin(inputs: &SplatInputs, grid: TileGrid, limit: u64) -> Result<Binning, PassOverflow> {
    let n = inputs.len();
    let counts = Dispatch::splat_count(inputs.projected.clone().detach().into_dispatch(), grid);
    // The one read-back per pass: the intersection count sizes the next buffers.
    let exact = exact_total(&counts.sorted_counts, n);
    if exact > limit {
        return Err(PassOverflow {
            needed: exact,
            limit,
        });
    }
    let radii = Tensor::from_dispatch(counts.radii.clone());
    let lists = Dispatch::splat_emit(counts, exact as usize, grid);
    Ok(Binning {
        lists,
        radii,
        num_intersections: exact,
        grid,
    })
}

/// [`try_bin`] at the device's own limit, for callers that bin one image in one pass.
///
/// Panics, naming the counts, when the intersections exceed what one pass holds (one storage
/// binding of keys: [`MAX_INTERSECTIONS`] at 128 MiB; in the deterministic mode one binding of
/// their 9 gradient floats, 3.7 M intersections at 128 MiB). [`crate::render`] splits such an
/// image instead.
pub fn bin(inputs: &SplatInputs, grid: TileGrid) -> Binning {
    let limit = pass_limit(&inputs.projected.device(), &grid, 0);
    try_bin(inputs, grid, limit).unwrap_or_else(|o| {
        panic!(
            "splat: {} tile intersections ({} Gaussians over {}x{} tiles of a {}x{} image) \
             exceed the {} one binning pass holds on this device",
            o.needed,
            inputs.len(),
            grid.width.div_ceil(TILE_SIZE),
            grid.height.div_ceil(TILE_SIZE),
            grid.width,
            grid.height,
            o.limit
        )
    })
}

/// Tensor-level outputs of [`splat`].
pub struct SplatOutput {
    /// `[H,W,5]`: r, g, b, alpha, expected depth.
    pub image: Tensor<3>,
    /// `[N]` number of pixels the Gaussian contributed to (only with stats).
    pub pixel_counts: Tensor<1>,
    /// `[N]` `Σ mask·(α·T)²` over pixels (only with stats).
    pub weight_sq: Tensor<1>,
}

/// Blends `inputs` over the tiles of `binning` (which must be binned from the same inputs for
/// `config`'s image size). `stats_mask` is `[H,W]` when `config.accumulate_stats`.
pub fn splat(
    inputs: SplatInputs,
    binning: &Binning,
    stats_mask: Tensor<2>,
    config: RasterConfig,
) -> SplatOutput {
    assert_eq!(
        (binning.grid.width, binning.grid.height),
        (config.width, config.height),
        "splat: the binning is for another image size"
    );
    assert_eq!(
        binning.radii.dims()[0],
        inputs.len(),
        "splat: the binning is for another number of Gaussians"
    );
    debug_assert_eq!(
        binning.lists.ranges.shape()[0],
        binning.grid.num_tiles() * 2
    );
    let (image, _aux, pixel_counts, weight_sq) = Dispatch::splat_forward(
        inputs.projected.into_dispatch(),
        binning.lists.clone(),
        stats_mask.into_dispatch(),
        config,
    );
    SplatOutput {
        image: Tensor::from_dispatch(image),
        pixel_counts: Tensor::from_dispatch(pixel_counts),
        weight_sq: Tensor::from_dispatch(weight_sq),
    }
}

/// Projects Gaussians with the CubeCL kernel: `[N, PROJECTED_WIDTH]` packed as the `P_*`
/// columns, differentiable w.r.t. every Gaussian parameter tensor.
pub fn project_packed(
    gaussians: &crate::gaussians::GaussianTensors,
    config: ProjectConfig,
) -> Tensor<2> {
    // At degree 0 the kernel reads no rest band: a rank-1 constant stands in, which the
    // launcher tells apart from any `[N,K−1,3]` band tensor.
    let sh_rest = match &gaussians.sh_rest {
        Some(rest) => rest.clone().into_dispatch(),
        None => Tensor::<1>::zeros([1], &gaussians.device()).into_dispatch(),
    };
    Tensor::from_dispatch(Dispatch::project_forward(
        gaussians.means.clone().into_dispatch(),
        gaussians.log_scales.clone().into_dispatch(),
        gaussians.quats.clone().into_dispatch(),
        gaussians.sh_dc.clone().into_dispatch(),
        sh_rest,
        gaussians.opacity_logits.clone().into_dispatch(),
        config,
    ))
}

impl SplatInputs {
    /// The rasterizer inputs of a packed projection (see [`project_packed`]).
    pub fn from_packed(packed: Tensor<2>) -> Self {
        Self { projected: packed }
    }

    /// Number of Gaussians.
    pub fn len(&self) -> usize {
        self.projected.dims()[0]
    }

    /// Whether there are no Gaussians.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The inputs seen from a region of the image whose top-left pixel is (`x0`, `y0`): the
    /// centres moved by (−x0, −y0) pixels, everything else as it is (the conic and depth do
    /// not depend on where the image starts). Differentiable: the centres' gradient passes
    /// through unchanged.
    pub fn shifted(&self, x0: u32, y0: u32) -> Self {
        let mut row = vec![0.0f32; PROJECTED_WIDTH];
        row[P_MEAN2D] = -(x0 as f32);
        row[P_MEAN2D + 1] = -(y0 as f32);
        let shift = Tensor::<2>::from_data(
            burn::tensor::TensorData::new(row, [1, PROJECTED_WIDTH]),
            &self.projected.device(),
        )
        .cast(self.projected.dtype());
        Self {
            projected: self.projected.clone() + shift,
        }
    }

    /// Adds `offset` `[N,2]` (pixels) to the centres: with a zero `offset` that requires a
    /// gradient, its gradient is `∂L/∂μ_2D` (the densification statistic).
    pub fn offset_means2d(self, offset: Tensor<2>) -> Self {
        // The centre is the first pair of columns.
        const _: () = assert!(P_MEAN2D == 0);
        let rest = Tensor::<2>::zeros([self.len(), PROJECTED_WIDTH - 2], &offset.device());
        Self {
            projected: self.projected + Tensor::cat(vec![offset, rest], 1),
        }
    }
}
