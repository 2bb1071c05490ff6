//! Rendering Gaussians: `render(&gaussians, &camera, &options) -> RenderOutput`.
//!
//! [`project`] maps Gaussians to screen space in burn tensor ops (differentiated by autodiff);
//! the blending runs either in the custom tile kernels ([`splat`], CubeCL devices) or in the
//! dense [`reference`] rasterizer (any device; the test oracle).

pub mod kernel_tuning;
pub mod project;
pub mod reference;
pub mod regions;
pub mod sh;
pub mod splat;

use crate::camera::Camera;
use crate::gaussians::{GaussianTensors, Gaussians, MAX_SH_DEGREE};
use burn::backend::DispatchDevice;
use burn::tensor::{Device, Tensor, TensorData};
pub use splat::{AtomicMode, RasterConfig, TileKernel};

/// Which blending implementation runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Rasterizer {
    /// The tile kernels on CubeCL devices (wgpu), the reference elsewhere.
    #[default]
    Auto,
    /// The custom CubeCL tile kernels (panics on a device that is not a CubeCL device).
    Kernel,
    /// The dense tensor-op reference.
    Reference,
}

/// Options of one render.
#[derive(Clone, Debug)]
pub struct RenderOptions {
    /// Background RGB in [0,1] composited behind the Gaussians.
    pub background: [f32; 3],
    /// Active SH degree (clamped to the stored degree).
    pub sh_degree: u32,
    /// Blending implementation.
    pub rasterizer: Rasterizer,
    /// Float accumulation strategy of the kernels.
    pub atomics: AtomicMode,
    /// Forward tile kernel variant (`Auto` picks by adapter type).
    pub tile_kernel: TileKernel,
    /// Accumulate per-Gaussian pixel counts and `Σ mask·(α·T)²`.
    pub accumulate_stats: bool,
    /// `[H,W]` pixel weights for `weight_sq` (all ones when `None`); used with stats only.
    pub stats_mask: Option<Tensor<2>>,
    /// Kernel refinements, rows per thread and the stage timer (A/B runs; all on by default).
    pub kernels: kernel_tuning::KernelTuning,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self {
            background: [0.0; 3],
            sh_degree: MAX_SH_DEGREE,
            rasterizer: Rasterizer::Auto,
            atomics: AtomicMode::Auto,
            tile_kernel: TileKernel::Auto,
            accumulate_stats: false,
            stats_mask: None,
            kernels: kernel_tuning::KernelTuning::default(),
        }
    }
}

/// Everything one render produces.
#[derive(Clone, Debug)]
pub struct RenderOutput {
    /// `[H,W,3]` RGB with the background composited.
    pub rgb: Tensor<3>,
    /// `[H,W]` accumulated opacity `1 − T_final`.
    pub alpha: Tensor<2>,
    /// `[H,W]` expected depth `Σ w·z / alpha` (0 where alpha = 0); not differentiated.
    pub depth: Tensor<2>,
    /// `[N]` screen radius in pixels, 0 for culled Gaussians.
    pub radii: Tensor<1>,
    /// `[N]` pixels each Gaussian contributed to (zeros unless `accumulate_stats`).
    pub pixel_counts: Tensor<1>,
    /// `[N]` `Σ mask·(α·T)²` over pixels (zeros unless `accumulate_stats`); times
    /// `n_channels·(D+1)²/(4π)` it is the Fisher density of docs/method.md §6.
    pub weight_sq: Tensor<1>,
    /// `[N,2]` zeros added to the projected centres: its gradient is `∂L/∂μ_2D` in pixels,
    /// the view-space positional gradient that densification thresholds.
    pub means2d_grad_holder: Tensor<2>,
    /// Tile intersections the kernels blended (each covers ≤ 256 pixels); 0 on the reference
    /// path. Divided by the pixel count it is the intersections per pixel of the log.
    pub intersections: u64,
    /// Binning passes of the kernels: 1, or more where the intersections exceeded one pass
    /// and the image was split into tile-aligned regions ([`regions`]); 0 on the reference
    /// path and for an empty scene.
    pub passes: usize,
}

impl RenderOutput {
    /// `[H,W,4]` RGBA (rgb with background, alpha).
    pub fn rgba(&self) -> Tensor<3> {
        let [h, w, _] = self.rgb.dims();
        Tensor::cat(
            vec![self.rgb.clone(), self.alpha.clone().reshape([h, w, 1])],
            2,
        )
    }
}

/// True when `device` (or the device under its autodiff wrapper) is a CubeCL device.
pub fn is_cube_device(device: &Device) -> bool {
    matches!(
        device.clone().inner().as_dispatch(),
        DispatchDevice::Cube(_)
    )
}

/// Renders `gaussians` from `camera`.
///
/// Differentiable w.r.t. every Gaussian parameter through rgb and alpha (depth is not). Works
/// on any device with the reference rasterizer and on CubeCL devices with the kernels.
pub fn render(gaussians: &Gaussians, camera: &Camera, options: &RenderOptions) -> RenderOutput {
    render_tensors(&GaussianTensors::from_module(gaussians), camera, options)
}

/// [`render`] from the parameter tensors (SH DC and rest apart), as the trainer holds them.
pub fn render_tensors(
    gaussians: &GaussianTensors,
    camera: &Camera,
    options: &RenderOptions,
) -> RenderOutput {
    let device = gaussians.device();
    let n = gaussians.num_gaussians();
    let (w, h) = (camera.width as usize, camera.height as usize);
    if n == 0 {
        return empty_render(camera, options, &device);
    }
    let mut means2d_grad_holder = Tensor::<2>::zeros([n, 2], &device);
    if device.is_autodiff() {
        means2d_grad_holder = means2d_grad_holder.require_grad();
    }
    let use_kernel = match options.rasterizer {
        Rasterizer::Auto => is_cube_device(&device),
        Rasterizer::Kernel => true,
        Rasterizer::Reference => false,
    };
    let degree = options.sh_degree.min(gaussians.sh_degree());
    let (image, radii, pixel_counts, weight_sq, intersections, passes) = if use_kernel {
        let config = RasterConfig {
            width: camera.width,
            height: camera.height,
            background: options.background,
            accumulate_stats: options.accumulate_stats,
            atomics: options.atomics,
            tile_kernel: match options.tile_kernel {
                // The ordered backward exists for the direct kernels only.
                _ if options.kernels.deterministic => TileKernel::Direct,
                TileKernel::Auto if crate::device::is_cpu_adapter(&device) => {
                    if crate::device::fixed_plane_size(&device).is_some()
                        && options.kernels.is_on(kernel_tuning::Refinement::PlaneOps)
                    {
                        TileKernel::DirectPlanes
                    } else {
                        TileKernel::Direct
                    }
                }
                TileKernel::Auto => TileKernel::SharedMemory,
                chosen => chosen,
            },
            kernels: options.kernels.clone(),
        };
        let mask = match (&options.stats_mask, options.accumulate_stats) {
            (Some(mask), true) => mask.clone(),
            (None, true) => Tensor::ones([h, w], &device),
            (_, false) => Tensor::zeros([1, 1], &device),
        };
        let packed = splat::project_packed(gaussians, project_config(camera, degree));
        let inputs = splat::SplatInputs::from_packed(packed);
        // The zero offset only carries a gradient: without autodiff it is left out.
        let inputs = if device.is_autodiff() {
            inputs.offset_means2d(means2d_grad_holder.clone())
        } else {
            inputs
        };
        let grid = splat::TileGrid {
            width: camera.width,
            height: camera.height,
            profile_stages: options.kernels.profile_stages,
            deterministic: options.kernels.deterministic,
        };
        let whole = regions::Region {
            x0: 0,
            y0: 0,
            width: camera.width,
            height: camera.height,
        };
        let requested = options.kernels.max_intersections;
        let out = regions::splat_regions(&inputs, whole, &mask, &config, grid, requested);
        (
            out.image,
            out.radii,
            out.pixel_counts,
            out.weight_sq,
            out.intersections,
            out.passes,
        )
    } else {
        let mut projected = project::project(&gaussians.to_module(), camera, degree);
        projected.means2d = projected.means2d + means2d_grad_holder.clone();
        let radii = reference_radii(&projected);
        let out = reference::rasterize_reference(
            &projected,
            camera.width,
            camera.height,
            options.background,
            options.stats_mask.clone(),
        );
        let (counts, wsq) = if options.accumulate_stats {
            (out.pixel_counts.detach(), out.weight_sq.detach())
        } else {
            (Tensor::zeros([n], &device), Tensor::zeros([n], &device))
        };
        (out.image, radii, counts, wsq, 0, 0)
    };
    let channel = |c: usize| image.clone().slice([0..h, 0..w, c..c + 1]).reshape([h, w]);
    RenderOutput {
        rgb: image.clone().slice([0..h, 0..w, 0..3]),
        alpha: channel(3),
        depth: channel(4).detach(),
        radii: radii.detach(),
        pixel_counts,
        weight_sq,
        means2d_grad_holder,
        intersections,
        passes,
    }
}

/// Host parameters of the projection kernel for `camera` at SH degree `degree`.
pub fn project_config(camera: &Camera, degree: u32) -> splat::ProjectConfig {
    splat::ProjectConfig {
        rotation: camera.rotation.transpose().to_cols_array(),
        translation: camera.translation.to_array(),
        center: camera.center().to_array(),
        intrinsics: [camera.fx, camera.fy, camera.cx, camera.cy],
        size: [camera.width as f32, camera.height as f32],
        sh_used: crate::gaussians::sh_coeff_count(degree) as u32,
    }
}

/// Radii the kernel's binning would compute, in tensor ops (reference path only).
fn reference_radii(projected: &Projected) -> Tensor<1> {
    use prisplat_kernels::constants::{ALPHA_THRESHOLD, MAX_EXTENT_SIGMA};
    let n = projected.opacities.dims()[0];
    let opacity = projected.opacities.clone().detach();
    let extent = opacity
        .clone()
        .div_scalar(ALPHA_THRESHOLD)
        .clamp_min(1.0)
        .log()
        .mul_scalar(2.0)
        .sqrt()
        .clamp_max(MAX_EXTENT_SIGMA);
    let cov = projected.cov2d.clone().detach();
    let var = |i: usize| cov.clone().slice([0..n, i..i + 1]).reshape([n]);
    let radius = (var(0).max_pair(var(2))).sqrt().mul(extent).ceil();
    radius.mask_fill(opacity.lower_elem(ALPHA_THRESHOLD), 0.0)
}

use project::Projected;

fn empty_render(camera: &Camera, options: &RenderOptions, device: &Device) -> RenderOutput {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let bg: Vec<f32> = (0..w * h).flat_map(|_| options.background).collect();
    RenderOutput {
        rgb: Tensor::from_data(TensorData::new(bg, [h, w, 3]), device),
        alpha: Tensor::zeros([h, w], device),
        depth: Tensor::zeros([h, w], device),
        radii: Tensor::zeros([0], device),
        pixel_counts: Tensor::zeros([0], device),
        weight_sq: Tensor::zeros([0], device),
        means2d_grad_holder: Tensor::zeros([0, 2], device),
        intersections: 0,
        passes: 0,
    }
}
