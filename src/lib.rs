//! PriSplat-rs: distractor-free 3D Gaussian Splatting on burn + CubeCL.
//!
//! ```no_run
//! use prisplat::{camera::Camera, gaussians::Gaussians, render::{render, RenderOptions}};
//! # fn demo(gaussians: &Gaussians, camera: &Camera) {
//! let out = render(gaussians, camera, &RenderOptions::default());
//! let rgb = out.rgb; // [H, W, 3], differentiable w.r.t. every Gaussian parameter
//! # }
//! ```

pub mod camera;
pub mod device;
pub mod fit;
pub mod fixture;
pub mod fused_ssim;
pub mod gaussians;
pub mod harmonizer;
pub mod hash;
pub mod host;
pub mod image_io;
pub mod init;
pub mod lpips;
pub mod mask;
pub mod metrics;
pub mod optim;
pub mod plot;
pub mod ply;
pub mod random;
pub mod render;
pub mod row_order;
pub mod scene;
pub mod synthetic;
pub mod train;
pub mod viewer;
pub mod weights;
