//! `SplatBackend` for burn's CubeCL backend: buffer allocation and kernel launches.
//!
//! Binning: [`count_tiles`] (tile bounds → depth radix sort → scan of tile counts), then, once
//! the host has read the total, [`emit_tiles`] (emission → tile-id radix sort → tile ranges).
//! The forward and backward tile kernels read the lists they are given.

use super::{
    AtomicMode, ForwardPrimitives, ProjectConfig, RasterConfig, SplatBackend, TileCounts, TileGrid,
    TileKernel, TileLists,
};
use crate::render::kernel_tuning::{KernelTuning, Refinement};
use burn::backend::TensorMetadata;
use burn::tensor::{DType, Shape};
use burn_cubecl::CubeBackend;
use burn_cubecl::kernel::into_contiguous;
use burn_cubecl::ops::numeric::{empty_device_contiguous_dtype, zeros_client};
use burn_cubecl::tensor::CubeTensor;
use cubecl::client::Client;
use cubecl::prelude::*;
use prisplat_kernels::binning::{
    ImageGridLaunch, emit_intersections, gather_u32, iota_u32, tile_bounds, tile_ranges,
};
use prisplat_kernels::constants::{
    BLOCK, RADIX_BINS, RADIX_BITS, RADIX_BLOCK, TILE_SIZE, WORKGROUP,
};
use prisplat_kernels::project::{
    PROJECTED_WIDTH, ProjectionCameraLaunch, project_backward, project_forward,
};
use prisplat_kernels::radix::{radix_count, radix_scatter};
use prisplat_kernels::rasterize::{
    ENTRY_GRADIENT_WIDTH, cas, fixed_point_to_f32, native, reduce_entry_gradients,
};
use prisplat_kernels::scan::{add_block_offsets, scan_blocks};

/// Largest number of 1024-element blocks one scan / radix launch covers (one cube per block
/// along x, the dispatch limit of WebGPU/Vulkan; `super::MAX_GAUSSIANS` is its scan bound).
const MAX_BLOCKS: usize = 65_535;
/// With `enabled` (`KernelTuning::profile_stages`): waits for the device, prints the time
/// since `start` under `label` and restarts the clock.
fn stage(client: &Client, enabled: bool, label: &str, start: &mut std::time::Instant) {
    if enabled {
        cubecl::future::block_on(client.sync()).expect("sync");
        eprintln!("  {label}: {:.1} ms", start.elapsed().as_secs_f64() * 1e3);
        *start = std::time::Instant::now();
    }
}

/// Pixel columns per thread of a direct tile kernel: 2 (one Gaussian load serves 32 pixels;
/// measured in docs/rasterizer.md), 1 when `refinement` (`TwoColumns` for the forward,
/// `TwoColumnsBackward` for the backward) is off in `kernels`. Read once per launch, so the
/// launch shape and the kernel's comptime argument agree.
fn direct_cols(kernels: &KernelTuning, refinement: Refinement) -> u32 {
    if kernels.is_on(refinement) { 2 } else { 1 }
}

/// Resolves [`AtomicMode::Auto`] for this adapter: `true` means native float atomics.
fn use_native_atomics(mode: AtomicMode, tensor: &CubeTensor) -> bool {
    match mode {
        AtomicMode::Auto => crate::device::has_float_atomic_add(tensor.client.properties()),
        AtomicMode::FloatAdd => true,
        AtomicMode::CompareExchange => false,
    }
}

/// Allocation helper bound to one client/device.
pub(crate) struct Alloc<'a> {
    /// The tensor whose client and device new buffers share.
    pub(crate) like: &'a CubeTensor,
}

impl Alloc<'_> {
    fn empty(&self, shape: Shape, dtype: DType) -> CubeTensor {
        empty_device_contiguous_dtype(
            self.like.client.clone(),
            self.like.device.clone(),
            shape,
            dtype,
        )
    }
    /// Uninitialised `u32` buffer of `len.max(1)` elements (no zero-size bindings).
    pub(crate) fn u32s(&self, len: usize) -> CubeTensor {
        self.empty(Shape::new([len.max(1)]), DType::U32)
    }
    fn zeros(&self, shape: Shape, dtype: DType) -> CubeTensor {
        zeros_client(
            self.like.client.clone(),
            self.like.device.clone(),
            shape,
            dtype,
        )
    }
}

/// Launch shape of one thread per element over `n` elements.
pub(crate) fn elementwise(client: &Client, n: usize) -> (CubeCount, CubeDim) {
    let dim = CubeDim::new_1d(WORKGROUP);
    (
        cubecl::calculate_cube_count_elemwise(client, n.max(1), dim),
        dim,
    )
}

/// Cubes of a scan launch over `n` elements (`BLOCK` per cube).
fn blocks(n: usize) -> usize {
    blocks_of(n, BLOCK as usize)
}

/// Cubes of a launch over `n` elements, `block` per cube, within the dispatch limit.
fn blocks_of(n: usize, block: usize) -> usize {
    let count = n.div_ceil(block).max(1);
    assert!(
        count <= MAX_BLOCKS,
        "splat: {n} elements exceed the scan/sort limit of {} elements",
        MAX_BLOCKS * block
    );
    count
}

/// Exclusive scan of the first `n` `u32`s of `input`. Returns the scanned buffer and a
/// one-element buffer holding the total.
pub(crate) fn scan_exclusive(
    alloc: &Alloc,
    input: &CubeTensor,
    n: usize,
) -> (CubeTensor, CubeTensor) {
    let client = &alloc.like.client;
    let num_blocks = blocks(n);
    let output = alloc.u32s(n);
    let sums = alloc.u32s(num_blocks);
    scan_blocks::launch(
        client,
        CubeCount::Static(num_blocks as u32, 1, 1),
        CubeDim::new_1d(WORKGROUP),
        input.clone().into_buffer_arg(),
        output.clone().into_buffer_arg(),
        sums.clone().into_buffer_arg(),
        n as u32,
    );
    if num_blocks == 1 {
        return (output, sums);
    }
    let (offsets, total) = scan_exclusive(alloc, &sums, num_blocks);
    let (count, dim) = elementwise(client, n);
    add_block_offsets::launch(
        client,
        count,
        dim,
        output.clone().into_buffer_arg(),
        offsets.into_buffer_arg(),
        n as u32,
    );
    (output, total)
}

/// Stable LSD radix sort of `n` (key, value) pairs on the low `bits` bits of the keys.
pub(crate) fn radix_sort(
    alloc: &Alloc,
    mut keys: CubeTensor,
    mut values: CubeTensor,
    n: usize,
    bits: u32,
) -> (CubeTensor, CubeTensor) {
    let client = &alloc.like.client;
    let num_blocks = blocks_of(n, RADIX_BLOCK as usize);
    for pass in 0..bits.div_ceil(RADIX_BITS) {
        let shift = pass * RADIX_BITS;
        let hist_len = RADIX_BINS as usize * num_blocks;
        let hist = alloc.u32s(hist_len);
        radix_count::launch(
            client,
            CubeCount::Static(num_blocks as u32, 1, 1),
            CubeDim::new_1d(WORKGROUP),
            keys.clone().into_buffer_arg(),
            hist.clone().into_buffer_arg(),
            n as u32,
            shift,
            num_blocks as u32,
        );
        let (offsets, _) = scan_exclusive(alloc, &hist, hist_len);
        let keys_out = alloc.u32s(n);
        let values_out = alloc.u32s(n);
        radix_scatter::launch(
            client,
            CubeCount::Static(num_blocks as u32, 1, 1),
            CubeDim::new_1d(WORKGROUP),
            keys.into_buffer_arg(),
            values.into_buffer_arg(),
            keys_out.clone().into_buffer_arg(),
            values_out.clone().into_buffer_arg(),
            offsets.into_buffer_arg(),
            n as u32,
            shift,
            num_blocks as u32,
        );
        keys = keys_out;
        values = values_out;
    }
    (keys, values)
}

/// Tile grid of an image.
#[derive(Clone, Copy, Debug)]
struct Grid {
    width: u32,
    height: u32,
    profile: bool,
    deterministic: bool,
    tiles_x: u32,
    tiles_y: u32,
}

impl Grid {
    fn new(grid: TileGrid) -> Self {
        Self {
            width: grid.width,
            height: grid.height,
            tiles_x: grid.width.div_ceil(TILE_SIZE),
            tiles_y: grid.height.div_ceil(TILE_SIZE),
            profile: grid.profile_stages,
            deterministic: grid.deterministic,
        }
    }
    fn of(config: &RasterConfig) -> Self {
        Self::new(TileGrid {
            width: config.width,
            height: config.height,
            profile_stages: config.kernels.profile_stages,
            deterministic: config.kernels.deterministic,
        })
    }
    fn num_tiles(&self) -> usize {
        (self.tiles_x * self.tiles_y) as usize
    }
    fn launch_arg(&self) -> ImageGridLaunch {
        ImageGridLaunch::new(self.width, self.height, self.tiles_x, self.tiles_y)
    }
    /// Launch shape of the tile kernels: one cube per tile, one thread per pixel (shared-memory
    /// kernels) or per `rows` rows of `cols` columns (direct kernels).
    fn tile_launch(&self, direct: bool, rows: u32, cols: u32) -> (CubeCount, CubeDim) {
        let (rows, cols) = if direct { (rows, cols) } else { (1, 1) };
        (
            CubeCount::Static(self.tiles_x, self.tiles_y, 1),
            CubeDim::new_2d(TILE_SIZE / cols, TILE_SIZE / rows),
        )
    }
}

/// Binning stage 1 of `n` projected Gaussians (see [`TileCounts`]).
fn count_tiles(alloc: &Alloc, projected: &CubeTensor, grid: Grid) -> TileCounts<CubeBackend> {
    let client = &alloc.like.client;
    let n = projected.shape()[0];
    let bounds = alloc.u32s(4 * n);
    let tile_counts = alloc.u32s(n);
    let radii = alloc.empty(Shape::new([n]), DType::F32);
    let depth_keys = alloc.u32s(n);
    let ids = alloc.u32s(n);
    let mut t0 = std::time::Instant::now();
    stage(client, grid.profile, "inputs", &mut t0);
    let (count, dim) = elementwise(client, n);
    tile_bounds::launch(
        client,
        count.clone(),
        dim,
        projected.clone().into_buffer_arg(),
        bounds.clone().into_buffer_arg(),
        tile_counts.clone().into_buffer_arg(),
        radii.clone().into_buffer_arg(),
        depth_keys.clone().into_buffer_arg(),
        ids.clone().into_buffer_arg(),
        grid.launch_arg(),
        n as u32,
    );
    stage(client, grid.profile, "bounds", &mut t0);
    let (_, sorted_ids) = radix_sort(alloc, depth_keys, ids, n, 32);
    stage(client, grid.profile, "depth sort", &mut t0);
    let sorted_counts = alloc.u32s(n);
    gather_u32::launch(
        client,
        count,
        dim,
        tile_counts.into_buffer_arg(),
        sorted_ids.clone().into_buffer_arg(),
        sorted_counts.clone().into_buffer_arg(),
        n as u32,
    );
    let (offsets, total) = scan_exclusive(alloc, &sorted_counts, n);
    stage(client, grid.profile, "offsets", &mut t0);
    TileCounts {
        bounds,
        sorted_ids,
        sorted_counts,
        offsets,
        total,
        radii,
    }
}

/// Binning stage 2: the `num_intersections` tile lists from stage 1's `counts`.
fn emit_tiles(
    alloc: &Alloc,
    counts: TileCounts<CubeBackend>,
    num_intersections: usize,
    grid: Grid,
) -> TileLists<CubeBackend> {
    let client = &alloc.like.client;
    let n = counts.radii.shape()[0];
    let ranges = alloc.zeros(Shape::new([grid.num_tiles() * 2]), DType::U32);
    // The deterministic backward's segments: depth order, offsets and counts as stage 1 left
    // them (1-element placeholders otherwise).
    let (depth_order, depth_offsets, depth_counts) = if grid.deterministic {
        (
            counts.sorted_ids.clone(),
            counts.offsets.clone(),
            counts.sorted_counts.clone(),
        )
    } else {
        (alloc.u32s(1), alloc.u32s(1), alloc.u32s(1))
    };
    if num_intersections == 0 {
        return TileLists {
            gaussian_ids: alloc.u32s(1),
            ranges,
            emission_slots: alloc.u32s(1),
            depth_order,
            depth_offsets,
            depth_counts,
        };
    }
    let mut t0 = std::time::Instant::now();
    let tile_keys = alloc.u32s(num_intersections);
    let emitted_ids = alloc.u32s(num_intersections);
    let (count, dim) = elementwise(client, n);
    emit_intersections::launch(
        client,
        count,
        dim,
        counts.sorted_ids.into_buffer_arg(),
        counts.offsets.into_buffer_arg(),
        counts.bounds.into_buffer_arg(),
        tile_keys.clone().into_buffer_arg(),
        emitted_ids.clone().into_buffer_arg(),
        grid.launch_arg(),
        n as u32,
    );
    stage(client, grid.profile, "emit", &mut t0);
    let tile_bits = u32::BITS - (grid.num_tiles().max(2) as u32 - 1).leading_zeros();
    let (tile_keys, gaussian_ids, emission_slots) = if grid.deterministic {
        // Sort emission slots instead of ids, then gather the ids through them: the slots
        // say where each sorted entry's gradient goes in the ordered backward.
        let (count, dim) = elementwise(client, num_intersections);
        let slots = alloc.u32s(num_intersections);
        iota_u32::launch(
            client,
            count.clone(),
            dim,
            slots.clone().into_buffer_arg(),
            num_intersections as u32,
        );
        let (tile_keys, slots) = radix_sort(alloc, tile_keys, slots, num_intersections, tile_bits);
        let gaussian_ids = alloc.u32s(num_intersections);
        gather_u32::launch(
            client,
            count,
            dim,
            emitted_ids.into_buffer_arg(),
            slots.clone().into_buffer_arg(),
            gaussian_ids.clone().into_buffer_arg(),
            num_intersections as u32,
        );
        (tile_keys, gaussian_ids, slots)
    } else {
        let (tile_keys, gaussian_ids) =
            radix_sort(alloc, tile_keys, emitted_ids, num_intersections, tile_bits);
        (tile_keys, gaussian_ids, alloc.u32s(1))
    };
    stage(client, grid.profile, "tile sort", &mut t0);
    let (count, dim) = elementwise(client, num_intersections);
    tile_ranges::launch(
        client,
        count,
        dim,
        tile_keys.into_buffer_arg(),
        ranges.clone().into_buffer_arg(),
        num_intersections as u32,
    );
    TileLists {
        gaussian_ids,
        ranges,
        emission_slots,
        depth_order,
        depth_offsets,
        depth_counts,
    }
}

/// SH coefficients stored per channel, K: 1 + the bands of a `[N,K−1,3]` rest tensor, 1 for
/// the rank-1 placeholder `project_packed` passes at degree 0.
fn sh_stored(sh_rest: &CubeTensor) -> u32 {
    let shape = sh_rest.shape();
    if shape.num_dims() == 3 {
        1 + shape[1] as u32
    } else {
        1
    }
}

fn camera_arg(config: &ProjectConfig, sh_stored: u32) -> ProjectionCameraLaunch {
    let r = config.rotation;
    let t = config.translation;
    let c = config.center;
    let [fx, fy, cx, cy] = config.intrinsics;
    let [w, h] = config.size;
    ProjectionCameraLaunch::new(
        r[0],
        r[1],
        r[2],
        r[3],
        r[4],
        r[5],
        r[6],
        r[7],
        r[8],
        t[0],
        t[1],
        t[2],
        c[0],
        c[1],
        c[2],
        fx,
        fy,
        cx,
        cy,
        w,
        h,
        sh_stored,
        config.sh_used.min(sh_stored),
    )
}

/// The tensors of one ordered (deterministic) backward.
struct OrderedBackward {
    /// `[N, PROJECTED_WIDTH]` the forward's packed projection.
    projected: CubeTensor,
    /// The forward's deterministic binning (with emission slots and depth segments).
    lists: TileLists<CubeBackend>,
    /// `[H,W,2]` the forward's backward state.
    aux: CubeTensor,
    /// `[H,W,5]` upstream gradient.
    v_image: CubeTensor,
    /// `[N, PROJECTED_WIDTH]` zeroed output.
    v_projected: CubeTensor,
}

/// The deterministic backward (`KernelTuning::deterministic`): the direct kernel writes each
/// intersection's tile-summed gradient to its emission slot of `v_entries [M, 9]` (no atomics),
/// then [`reduce_entry_gradients`] sums each Gaussian's slots in emission order. Always the
/// direct kernel (without plane sums), on every adapter; `u32` bindings only, so no float
/// atomics are needed.
fn ordered_backward(alloc: &Alloc, t: OrderedBackward, config: &RasterConfig) -> CubeTensor {
    let client = &t.projected.client.clone();
    let n = t.projected.shape()[0];
    let grid = Grid::of(config);
    let num_entries = t.lists.gaussian_ids.shape()[0];
    assert!(
        t.lists.emission_slots.shape()[0] == num_entries && t.lists.depth_order.shape()[0] == n,
        "splat: the deterministic backward needs a deterministic binning \
         (TileGrid::deterministic, from KernelTuning::deterministic)"
    );
    let v_entries = alloc.zeros(
        Shape::new([num_entries * ENTRY_GRADIENT_WIDTH as usize]),
        DType::F32,
    );
    let cols = direct_cols(&config.kernels, Refinement::TwoColumnsBackward);
    let merged = config.kernels.is_on(Refinement::MergedBuffer);
    let rows = config.kernels.rows_per_thread();
    let (count, dim) = grid.tile_launch(true, rows, cols);
    let [bg_r, bg_g, bg_b] = config.background;
    let mut t0 = std::time::Instant::now();
    cas::rasterize_backward_direct::launch(
        client,
        count,
        dim,
        t.projected.into_buffer_arg(),
        t.lists.gaussian_ids.into_buffer_arg(),
        t.lists.ranges.into_buffer_arg(),
        t.aux.into_buffer_arg(),
        t.v_image.into_buffer_arg(),
        t.v_projected.clone().into_buffer_arg(),
        t.lists.emission_slots.into_buffer_arg(),
        v_entries.clone().into_buffer_arg(),
        grid.launch_arg(),
        bg_r,
        bg_g,
        bg_b,
        rows,
        cols,
        merged,
        false,
        true,
    );
    let (count, dim) = elementwise(client, n);
    reduce_entry_gradients::launch(
        client,
        count,
        dim,
        v_entries.into_buffer_arg(),
        t.lists.depth_order.into_buffer_arg(),
        t.lists.depth_offsets.into_buffer_arg(),
        t.lists.depth_counts.into_buffer_arg(),
        t.v_projected.clone().into_buffer_arg(),
        n as u32,
    );
    stage(
        client,
        config.kernels.profile_stages,
        "rasterize backward (ordered)",
        &mut t0,
    );
    t.v_projected
}

impl SplatBackend for CubeBackend {
    fn project_forward(
        means: CubeTensor,
        log_scales: CubeTensor,
        quats: CubeTensor,
        sh_dc: CubeTensor,
        sh_rest: CubeTensor,
        logits: CubeTensor,
        config: ProjectConfig,
    ) -> CubeTensor {
        let [means, log_scales, quats, sh_dc, sh_rest, logits] =
            [means, log_scales, quats, sh_dc, sh_rest, logits].map(into_contiguous);
        let n = means.shape()[0];
        let alloc = Alloc { like: &means };
        let projected = alloc.empty(Shape::new([n, PROJECTED_WIDTH]), DType::F32);
        let stored = sh_stored(&sh_rest);
        let (count, dim) = elementwise(&means.client, n);
        project_forward::launch(
            &means.client,
            count,
            dim,
            means.clone().into_buffer_arg(),
            log_scales.into_buffer_arg(),
            quats.into_buffer_arg(),
            sh_dc.into_buffer_arg(),
            sh_rest.into_buffer_arg(),
            logits.into_buffer_arg(),
            projected.clone().into_buffer_arg(),
            camera_arg(&config, stored),
            n as u32,
        );
        projected
    }

    fn project_backward(
        means: CubeTensor,
        log_scales: CubeTensor,
        quats: CubeTensor,
        sh_dc: CubeTensor,
        sh_rest: CubeTensor,
        logits: CubeTensor,
        v_projected: CubeTensor,
        config: ProjectConfig,
    ) -> (
        CubeTensor,
        CubeTensor,
        CubeTensor,
        CubeTensor,
        CubeTensor,
        CubeTensor,
    ) {
        let [
            means,
            log_scales,
            quats,
            sh_dc,
            sh_rest,
            logits,
            v_projected,
        ] = [
            means,
            log_scales,
            quats,
            sh_dc,
            sh_rest,
            logits,
            v_projected,
        ]
        .map(into_contiguous);
        let n = means.shape()[0];
        let alloc = Alloc { like: &means };
        let [v_means, v_log_scales, v_quats, v_sh_dc, v_sh_rest, v_logits] =
            [&means, &log_scales, &quats, &sh_dc, &sh_rest, &logits]
                .map(|t| alloc.empty(t.shape(), DType::F32));
        let stored = sh_stored(&sh_rest);
        let (count, dim) = elementwise(&means.client, n);
        project_backward::launch(
            &means.client,
            count,
            dim,
            means.clone().into_buffer_arg(),
            log_scales.into_buffer_arg(),
            quats.into_buffer_arg(),
            sh_dc.into_buffer_arg(),
            sh_rest.into_buffer_arg(),
            logits.into_buffer_arg(),
            v_projected.into_buffer_arg(),
            v_means.clone().into_buffer_arg(),
            v_log_scales.clone().into_buffer_arg(),
            v_quats.clone().into_buffer_arg(),
            v_sh_dc.clone().into_buffer_arg(),
            v_sh_rest.clone().into_buffer_arg(),
            v_logits.clone().into_buffer_arg(),
            camera_arg(&config, stored),
            n as u32,
        );
        (v_means, v_log_scales, v_quats, v_sh_dc, v_sh_rest, v_logits)
    }

    fn splat_count(projected: CubeTensor, grid: TileGrid) -> TileCounts<Self> {
        let projected = into_contiguous(projected);
        let alloc = Alloc { like: &projected };
        count_tiles(&alloc, &projected, Grid::new(grid))
    }

    fn splat_emit(
        counts: TileCounts<Self>,
        num_intersections: usize,
        grid: TileGrid,
    ) -> TileLists<Self> {
        let like = counts.radii.clone();
        let alloc = Alloc { like: &like };
        emit_tiles(&alloc, counts, num_intersections, Grid::new(grid))
    }

    fn splat_forward(
        projected: CubeTensor,
        lists: TileLists<Self>,
        stats_mask: CubeTensor,
        config: RasterConfig,
    ) -> ForwardPrimitives<Self> {
        let projected = into_contiguous(projected);
        let stats_mask = into_contiguous(stats_mask);
        let alloc = Alloc { like: &projected };
        let client = &projected.client;
        let n = projected.shape()[0];
        let grid = Grid::of(&config);
        let (h, w) = (config.height as usize, config.width as usize);
        let image = alloc.empty(Shape::new([h, w, 5]), DType::F32);
        let aux = alloc.empty(Shape::new([h, w, 2]), DType::F32);
        let pixel_counts = alloc.zeros(Shape::new([n]), DType::F32);
        let weight_sq = alloc.zeros(Shape::new([n]), DType::F32);
        // The deterministic mode's fixed-point statistics exist in the direct kernel without
        // plane sums only.
        let deterministic = config.kernels.deterministic;
        let direct = config.tile_kernel.is_direct() || deterministic;
        let planes = config.tile_kernel == TileKernel::DirectPlanes && !deterministic;
        let cols = direct_cols(&config.kernels, Refinement::TwoColumns);
        let rows = config.kernels.rows_per_thread();
        let (count, dim) = grid.tile_launch(direct, rows, cols);
        let [bg_r, bg_g, bg_b] = config.background;
        let fixed_point = config.kernels.deterministic && config.accumulate_stats;
        let weight_sq_fixed = if fixed_point {
            alloc.zeros(Shape::new([2 * n]), DType::U32)
        } else {
            alloc.u32s(1)
        };
        macro_rules! launch_forward {
            ($module:ident, $kernel:ident; $($buffer:ident),*; $($extra:expr),*) => {
                $module::$kernel::launch(
                    client,
                    count,
                    dim,
                    projected.clone().into_buffer_arg(),
                    lists.gaussian_ids.into_buffer_arg(),
                    lists.ranges.into_buffer_arg(),
                    image.clone().into_buffer_arg(),
                    aux.clone().into_buffer_arg(),
                    stats_mask.into_buffer_arg(),
                    pixel_counts.clone().into_buffer_arg(),
                    weight_sq.clone().into_buffer_arg(),
                    $($buffer.clone().into_buffer_arg(),)*
                    grid.launch_arg(),
                    bg_r,
                    bg_g,
                    bg_b,
                    config.accumulate_stats,
                    $($extra,)*
                )
            };
        }
        let native = use_native_atomics(config.atomics, &projected);
        let mut t0 = std::time::Instant::now();

        macro_rules! launch_forward_in {
            ($module:ident) => {
                if direct {
                    launch_forward!(
                        $module,
                        rasterize_forward_direct;
                        weight_sq_fixed;
                        rows,
                        cols,
                        planes,
                        fixed_point
                    )
                } else {
                    launch_forward!($module, rasterize_forward;;)
                }
            };
        }
        if native {
            launch_forward_in!(native)
        } else {
            launch_forward_in!(cas)
        }
        if fixed_point {
            let (count, dim) = elementwise(client, n);
            fixed_point_to_f32::launch(
                client,
                count,
                dim,
                weight_sq_fixed.into_buffer_arg(),
                weight_sq.clone().into_buffer_arg(),
                n as u32,
            );
        }
        stage(
            client,
            config.kernels.profile_stages,
            "rasterize forward",
            &mut t0,
        );
        (image, aux, pixel_counts, weight_sq)
    }

    fn splat_backward(
        projected: CubeTensor,
        lists: TileLists<Self>,
        aux: CubeTensor,
        v_image: CubeTensor,
        config: RasterConfig,
    ) -> CubeTensor {
        let [projected, aux, v_image] = [projected, aux, v_image].map(into_contiguous);
        let alloc = Alloc { like: &projected };
        let client = &projected.client;
        let n = projected.shape()[0];
        let grid = Grid::of(&config);
        // One row per Gaussian in the projection's layout (depth column left 0).
        let v_projected = alloc.zeros(Shape::new([n, PROJECTED_WIDTH]), DType::F32);
        let direct = config.tile_kernel.is_direct();
        let planes = config.tile_kernel == TileKernel::DirectPlanes;
        let cols = direct_cols(&config.kernels, Refinement::TwoColumnsBackward);
        let merged = config.kernels.is_on(Refinement::MergedBuffer);
        let rows = config.kernels.rows_per_thread();
        let (count, dim) = grid.tile_launch(direct, rows, cols);
        let [bg_r, bg_g, bg_b] = config.background;
        let native = use_native_atomics(config.atomics, &projected);
        if config.kernels.deterministic {
            return ordered_backward(
                &alloc,
                OrderedBackward {
                    projected: projected.clone(),
                    lists,
                    aux,
                    v_image,
                    v_projected,
                },
                &config,
            );
        }
        let dummy_slots = alloc.u32s(1);
        let dummy_entries = alloc.empty(Shape::new([1]), DType::F32);
        macro_rules! launch_backward {
            ($module:ident, $kernel:ident; $($buffer:ident),*; $($extra:expr),*) => {
                $module::$kernel::launch(
                    client,
                    count,
                    dim,
                    projected.clone().into_buffer_arg(),
                    lists.gaussian_ids.into_buffer_arg(),
                    lists.ranges.into_buffer_arg(),
                    aux.into_buffer_arg(),
                    v_image.into_buffer_arg(),
                    v_projected.clone().into_buffer_arg(),
                    $($buffer.clone().into_buffer_arg(),)*
                    grid.launch_arg(),
                    bg_r,
                    bg_g,
                    bg_b,
                    $($extra,)*
                )
            };
        }
        let mut t0 = std::time::Instant::now();
        macro_rules! launch_backward_in {
            ($module:ident) => {
                if direct {
                    launch_backward!(
                        $module,
                        rasterize_backward_direct;
                        dummy_slots,
                        dummy_entries;
                        rows,
                        cols,
                        merged,
                        planes,
                        false
                    )
                } else {
                    launch_backward!($module, rasterize_backward;;)
                }
            };
        }
        if native {
            launch_backward_in!(native)
        } else {
            launch_backward_in!(cas)
        }
        stage(
            client,
            config.kernels.profile_stages,
            "rasterize backward",
            &mut t0,
        );
        v_projected
    }
}
