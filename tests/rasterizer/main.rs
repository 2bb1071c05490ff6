//! Rasterizer tests: gsplat parity, kernel vs reference (images and gradients), finite
//! differences in f64, numerical extremes, both atomic paths. One binary so the wgpu device and
//! its compiled kernels are shared.
#![allow(deprecated)]

mod common;
mod extremes;
mod finite_difference;
mod kernel_vs_reference;
#[path = "../../benches/common/npz.rs"]
#[allow(dead_code)]
mod npz;
mod parity;
mod split;
#[path = "../common/mod.rs"]
mod test_data;
