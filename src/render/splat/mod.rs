//! The custom splat op: a burn backend extension whose forward and backward run the CubeCL
//! tile kernels of `prisplat-kernels`.
//!
//! The op takes projected Gaussians (see [`super::project`]) and returns the blended image; the
//! projection itself stays in burn tensor ops, so autodiff differentiates it and the custom
//! backward only has to cover the blending. Backends: `Cube` (wgpu and any other CubeCL
//! runtime), `Fusion` (lazy, generated), `Autodiff` (hand-written backward in [`autodiff`]).

mod autodiff;
mod cube;
mod reuse;

pub use cube::{LAST_INTERSECTIONS, binnings_reused};
pub use reuse::KEPT_BINNINGS;

use burn::backend::fusion::custom::TensorSpec;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Backend, Dispatch, backend_extension};
use burn::tensor::{DType, Shape, Tensor};
pub use prisplat_kernels::project::{
    P_COLOR, P_CONIC, P_DEPTH, P_MEAN2D, P_OPACITY, PROJECTED_WIDTH,
};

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

/// Outputs of [`SplatBackend::splat_forward`], as primitives.
pub type ForwardPrimitives<B> = (
    FloatTensor<B>,
    FloatTensor<B>,
    FloatTensor<B>,
    FloatTensor<B>,
    FloatTensor<B>,
);

/// Gradients of [`SplatBackend::splat_backward`], as primitives.
pub type BackwardPrimitives<B> = (
    FloatTensor<B>,
    FloatTensor<B>,
    FloatTensor<B>,
    FloatTensor<B>,
);

/// Output shapes of the forward op, shared by the fusion metadata and the kernels.
fn forward_specs(num_gaussians: usize, config: &RasterConfig) -> [TensorSpec; 5] {
    let (h, w) = (config.height as usize, config.width as usize);
    [
        TensorSpec::new(Shape::new([h, w, 5]), DType::F32),
        TensorSpec::new(Shape::new([h, w, 2]), DType::F32),
        TensorSpec::new(Shape::new([num_gaussians]), DType::F32),
        TensorSpec::new(Shape::new([num_gaussians]), DType::F32),
        TensorSpec::new(Shape::new([num_gaussians]), DType::F32),
    ]
}

#[allow(clippy::too_many_arguments)]
fn forward_meta(
    means2d: &TensorSpec,
    _conics: &TensorSpec,
    _colors: &TensorSpec,
    _opacities: &TensorSpec,
    _depths: &TensorSpec,
    _stats_mask: &TensorSpec,
    config: &RasterConfig,
) -> (TensorSpec, TensorSpec, TensorSpec, TensorSpec, TensorSpec) {
    let [a, b, c, d, e] = forward_specs(means2d.shape[0], config);
    (a, b, c, d, e)
}

#[allow(clippy::too_many_arguments)]
fn backward_meta(
    means2d: &TensorSpec,
    conics: &TensorSpec,
    colors: &TensorSpec,
    opacities: &TensorSpec,
    _depths: &TensorSpec,
    _aux: &TensorSpec,
    _v_image: &TensorSpec,
    _config: &RasterConfig,
) -> (TensorSpec, TensorSpec, TensorSpec, TensorSpec) {
    (
        means2d.clone(),
        conics.clone(),
        colors.clone(),
        opacities.clone(),
    )
}

/// Backend extension of the tile rasterizer.
///
/// Shapes: `means2d [N,2]` pixels, `conics [N,3]`, `colors [N,3]`, `opacities [N]`, `depths [N]`
/// (camera z, not differentiated), `stats_mask [H,W]` (read only when
/// `config.accumulate_stats`; any shape otherwise).
// The extension macro needs output tuples spelled out (no type aliases).
#[allow(clippy::type_complexity)]
#[backend_extension(Cube, Fusion, Autodiff)]
pub trait SplatBackend: Backend {
    /// Forward blending. Returns `image [H,W,5]` (rgb with background, alpha, expected depth),
    /// `aux [H,W,2]` (backward state), `radii [N]`, `pixel_counts [N]`, `weight_sq [N]`.
    #[fusion(meta = forward_meta)]
    #[allow(clippy::too_many_arguments)]
    fn splat_forward(
        means2d: FloatTensor<Self>,
        conics: FloatTensor<Self>,
        colors: FloatTensor<Self>,
        opacities: FloatTensor<Self>,
        depths: FloatTensor<Self>,
        stats_mask: FloatTensor<Self>,
        config: RasterConfig,
    ) -> (
        FloatTensor<Self>,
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

    /// Backward blending: gradients of the loss w.r.t. `means2d`, `conics`, `colors`,
    /// `opacities`, given `v_image [H,W,5]` (depth channel ignored).
    #[fusion(meta = backward_meta)]
    #[allow(clippy::too_many_arguments)]
    fn splat_backward(
        means2d: FloatTensor<Self>,
        conics: FloatTensor<Self>,
        colors: FloatTensor<Self>,
        opacities: FloatTensor<Self>,
        depths: FloatTensor<Self>,
        aux: FloatTensor<Self>,
        v_image: FloatTensor<Self>,
        config: RasterConfig,
    ) -> (
        FloatTensor<Self>,
        FloatTensor<Self>,
        FloatTensor<Self>,
        FloatTensor<Self>,
    );
}

/// Projected Gaussians handed to the rasterizer (see [`super::project::Projected`]).
pub struct SplatInputs {
    /// `[N,2]` pixel positions of the centres.
    pub means2d: Tensor<2>,
    /// `[N,3]` upper triangle `(a,b,c)` of the inverse 2D covariance.
    pub conics: Tensor<2>,
    /// `[N,3]` view-dependent RGB.
    pub colors: Tensor<2>,
    /// `[N]` opacity in [0,1]; 0 for rejected Gaussians.
    pub opacities: Tensor<1>,
    /// `[N]` camera-space depth (positive in front of the camera).
    pub depths: Tensor<1>,
}

/// Tensor-level outputs of [`splat`].
pub struct SplatOutput {
    /// `[H,W,5]`: r, g, b, alpha, expected depth.
    pub image: Tensor<3>,
    /// `[N]` screen radius in pixels (0 = culled).
    pub radii: Tensor<1>,
    /// `[N]` number of pixels the Gaussian contributed to (only with stats).
    pub pixel_counts: Tensor<1>,
    /// `[N]` `Σ mask·(α·T)²` over pixels (only with stats).
    pub weight_sq: Tensor<1>,
}

/// Runs the custom op. `stats_mask` is `[H,W]` when `config.accumulate_stats`.
pub fn splat(inputs: SplatInputs, stats_mask: Tensor<2>, config: RasterConfig) -> SplatOutput {
    let (image, _aux, radii, pixel_counts, weight_sq) = Dispatch::splat_forward(
        inputs.means2d.into_dispatch(),
        inputs.conics.into_dispatch(),
        inputs.colors.into_dispatch(),
        inputs.opacities.into_dispatch(),
        inputs.depths.into_dispatch(),
        stats_mask.into_dispatch(),
        config,
    );
    SplatOutput {
        image: Tensor::from_dispatch(image),
        radii: Tensor::from_dispatch(radii),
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
    /// Splits a packed projection (see [`project_packed`]) into the rasterizer inputs.
    pub fn from_packed(packed: Tensor<2>) -> Self {
        let n = packed.dims()[0];
        let cols = |start: usize, len: usize| packed.clone().slice([0..n, start..start + len]);
        Self {
            means2d: cols(P_MEAN2D, 2),
            conics: cols(P_CONIC, 3),
            colors: cols(P_COLOR, 3),
            opacities: cols(P_OPACITY, 1).reshape([n]),
            depths: cols(P_DEPTH, 1).reshape([n]).detach(),
        }
    }
}
