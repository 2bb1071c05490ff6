//! Shared helpers: devices, data paths, scenes, comparisons.

use burn::tensor::{Device, FloatDType, Tensor, TensorData};
use prisplat::camera::Camera;
use prisplat::gaussians::{GaussianData, Gaussians};
use prisplat::render::{Rasterizer, RenderOptions, RenderOutput, render};
use std::path::PathBuf;
use std::sync::OnceLock;

/// The shared wgpu device (lavapipe on CI).
pub fn wgpu() -> Device {
    static DEVICE: OnceLock<Device> = OnceLock::new();
    DEVICE
        .get_or_init(|| {
            let d = prisplat::device::wgpu_device();
            eprintln!("wgpu adapter: {}", prisplat::device::adapter_name(&d));
            d
        })
        .clone()
}

/// The CPU tensor backend (Flex) configured for f64, the oracle precision; once per process,
/// before any test of this binary creates a tensor on it.
pub fn cpu64() -> Device {
    static DEVICE: OnceLock<Device> = OnceLock::new();
    DEVICE
        .get_or_init(|| {
            let mut d = prisplat::device::cpu_device();
            d.configure(FloatDType::F64)
                .expect("configure Flex f64 before first use");
            d
        })
        .clone()
}

/// `../shared/data` when `what` is in it; otherwise fails under `CI=true` or reports the skip
/// (`tests/common`'s rule).
pub fn shared_data(what: &str) -> Option<PathBuf> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data");
    if dir.join(what).exists() {
        Some(dir)
    } else {
        crate::test_data::missing_data(&dir.join(what));
        None
    }
}

/// Host values of any tensor as f64.
pub fn values<const D: usize>(t: Tensor<D>) -> Vec<f64> {
    t.into_data()
        .convert::<f64>()
        .into_vec::<f64>()
        .expect("readable tensor")
}

/// Largest |a − b|.
pub fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len(), "length mismatch");
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

/// Largest |a|.
pub fn max_abs(a: &[f64]) -> f64 {
    a.iter().map(|x| x.abs()).fold(0.0, f64::max)
}

/// True when every value is finite.
pub fn all_finite(a: &[f64]) -> bool {
    a.iter().all(|v| v.is_finite())
}

/// A camera at the origin looking down +z with the principal point at the centre.
pub fn front_camera(width: u32, height: u32) -> Camera {
    let focal = 0.9 * width.max(height) as f32;
    Camera::from_camera_to_world(
        [focal, focal, width as f32 / 2.0, height as f32 / 2.0],
        [width, height],
        [1.0, 0.0, 0.0, 0.0],
        glam::Vec3::ZERO,
    )
}

/// Renders with the chosen rasterizer.
pub fn render_with(
    g: &Gaussians,
    cam: &Camera,
    rasterizer: Rasterizer,
    background: [f32; 3],
) -> RenderOutput {
    render(
        g,
        cam,
        &RenderOptions {
            rasterizer,
            background,
            ..RenderOptions::default()
        },
    )
}

/// A fixed pseudo-random `[H,W,4]` upstream weight for `loss = Σ rgba · weight`.
pub fn loss_weights(h: usize, w: usize, device: &Device) -> Tensor<3> {
    let v: Vec<f32> = (0..h * w * 4)
        .map(|i| ((i as f32 * 0.618_034).fract() - 0.5) * 2.0)
        .collect();
    Tensor::from_data(TensorData::new(v, [h, w, 4]), device)
}

/// Gradients of `Σ rgba·weight` w.r.t. (means, log_scales, quats, sh_coeffs, opacity_logits),
/// flattened, from an autodiff device.
pub fn gradients(
    g: &Gaussians,
    cam: &Camera,
    rasterizer: Rasterizer,
    options: RenderOptions,
) -> [Vec<f64>; 5] {
    let out = render(
        g,
        cam,
        &RenderOptions {
            rasterizer,
            ..options
        },
    );
    let [h, w, _] = out.rgb.dims();
    let weights = loss_weights(h, w, &out.rgb.device()).cast(out.rgb.dtype());
    let loss = (out.rgba() * weights).sum();
    let grads = loss.backward();
    [
        values(g.means.grad(&grads).expect("means grad")),
        values(g.log_scales.grad(&grads).expect("log_scales grad")),
        values(g.quats.grad(&grads).expect("quats grad")),
        values(g.sh_coeffs_grad(&grads).expect("sh grad")),
        values(g.opacity_logits.grad(&grads).expect("opacity grad")),
    ]
}

/// Parameter names in the order of [`gradients`].
pub const PARAM_NAMES: [&str; 5] = [
    "means",
    "log_scales",
    "quats",
    "sh_coeffs",
    "opacity_logits",
];

/// Uploads Gaussians to a device, tracked for gradients when the device is autodiff.
pub fn upload(data: &GaussianData, device: &Device) -> Gaussians {
    Gaussians::from_data(data, device)
}
