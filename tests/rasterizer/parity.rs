//! Forward parity with the gsplat reference render `basic_case`.

use crate::common::*;
use prisplat::camera::Camera;
use prisplat::fixture::{gaussians_from_tensors, read_safetensors};
use prisplat::render::Rasterizer;

/// The basic_case camera (../shared/data/README.md).
fn basic_case_camera() -> Camera {
    Camera::from_camera_to_world(
        [61.5, 61.5, 61.5, 41.0],
        [123, 82],
        [1.0, 0.0, 0.0, 0.0],
        glam::Vec3::new(0.123, 0.456, -8.0),
    )
}

fn check(rasterizer: Rasterizer, device: burn::tensor::Device) {
    let Some(dir) = shared_data("gsplat_reference/basic_case.safetensors") else {
        return;
    };
    let path = dir.join("gsplat_reference/basic_case.safetensors");
    let tensors = read_safetensors(&path).unwrap();
    let data = gaussians_from_tensors(&tensors, &path).unwrap();
    let expected: Vec<f64> = tensors["out_img"]
        .values
        .iter()
        .map(|&v| v as f64)
        .collect();
    let g = upload(&data, &device);
    let out = render_with(&g, &basic_case_camera(), rasterizer, [0.0; 3]);
    let got = values(out.rgba());
    let err = max_abs_diff(&got, &expected);
    eprintln!("basic_case {rasterizer:?}: max abs error {err:.3e}");
    assert!(
        err <= 1e-4,
        "{rasterizer:?}: max abs error {err:.3e} > 1e-4"
    );
}

#[test]
fn kernel_matches_gsplat_basic_case() {
    check(Rasterizer::Kernel, wgpu());
}

#[test]
fn reference_matches_gsplat_basic_case() {
    check(Rasterizer::Reference, cpu64());
}
