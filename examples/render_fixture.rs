//! Renders a gsplat-layout fixture with the custom kernels and, when the file holds an upstream
//! gradient `v_out_img [H,W,4]`, writes the vector-Jacobian products for every input.
//!
//! `cargo run --release --example render_fixture -- --input case.safetensors --output out.safetensors`
//! (camera flags default to the basic_case camera).

use anyhow::{Context, Result, ensure};
use burn::tensor::{Tensor, TensorData};
use clap::Parser;
use prisplat::camera::Camera;
use prisplat::fixture::{
    HostTensor, gaussians_from_tensors, read_safetensors, upstream_gradient, write_safetensors,
};
use prisplat::gaussians::Gaussians;
use prisplat::render::{Rasterizer, RenderOptions, render};
use std::collections::BTreeMap;
use std::path::PathBuf;

#[derive(Parser, Debug)]
#[command(about = "Render a gsplat-layout safetensors fixture with the PriSplat kernels")]
struct Args {
    /// Input safetensors with means, scales (log), quats (w,x,y,z), coeffs, opacities (logits)
    /// and optionally v_out_img [H,W,4].
    #[arg(long)]
    input: PathBuf,
    /// Output safetensors: out_img [H,W,4], plus v_means, v_scales, v_quats, v_coeffs,
    /// v_opacities when the input has v_out_img.
    #[arg(long)]
    output: PathBuf,
    /// Focal length x, pixels.
    #[arg(long, default_value_t = 61.5)]
    fx: f32,
    /// Focal length y, pixels.
    #[arg(long, default_value_t = 61.5)]
    fy: f32,
    /// Principal point x, pixels.
    #[arg(long, default_value_t = 61.5)]
    cx: f32,
    /// Principal point y, pixels.
    #[arg(long, default_value_t = 41.0)]
    cy: f32,
    /// Image width, pixels.
    #[arg(long, default_value_t = 123)]
    width: u32,
    /// Image height, pixels.
    #[arg(long, default_value_t = 82)]
    height: u32,
    /// Camera centre in world coordinates, x,y,z.
    #[arg(long, default_value = "0.123,0.456,-8", value_parser = parse_floats::<3>, allow_hyphen_values = true)]
    cam_pos: [f32; 3],
    /// Camera-to-world rotation quaternion w,x,y,z.
    #[arg(long, default_value = "1,0,0,0", value_parser = parse_floats::<4>, allow_hyphen_values = true)]
    cam_quat: [f32; 4],
}

fn parse_floats<const N: usize>(s: &str) -> Result<[f32; N], String> {
    let v: Vec<f32> = s
        .split(',')
        .map(|p| p.trim().parse::<f32>().map_err(|e| format!("`{p}`: {e}")))
        .collect::<Result<_, _>>()?;
    v.try_into()
        .map_err(|v: Vec<f32>| format!("expected {N} comma-separated numbers, got {}", v.len()))
}

fn host<const D: usize>(t: Tensor<D>) -> Result<HostTensor> {
    let shape = t.dims().to_vec();
    let values = t
        .into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    Ok(HostTensor { shape, values })
}

fn main() -> Result<()> {
    // SAFETY: the first statement of `main`, before any thread exists.
    unsafe { prisplat::device::use_private_runtime_dir_if_unset() };
    let args = Args::parse();
    let camera = Camera::from_camera_to_world(
        [args.fx, args.fy, args.cx, args.cy],
        [args.width, args.height],
        args.cam_quat,
        glam::Vec3::from_array(args.cam_pos),
    );
    camera.validate().context("camera flags")?;
    let tensors = read_safetensors(&args.input)?;
    let data = gaussians_from_tensors(&tensors, &args.input)?;
    let (h, w) = (args.height as usize, args.width as usize);
    let v_out = upstream_gradient(&tensors, &args.input, h, w)?;
    ensure!(
        !args.output.is_dir(),
        "--output {} is a directory",
        args.output.display()
    );

    let device = prisplat::device::wgpu_device();
    let device = if v_out.is_some() {
        device.autodiff()
    } else {
        device
    };
    let gaussians = Gaussians::from_data(&data, &device);
    let options = RenderOptions {
        rasterizer: Rasterizer::Kernel,
        ..RenderOptions::default()
    };
    let out = render(&gaussians, &camera, &options);
    let rgba = out.rgba();
    let mut result = BTreeMap::new();
    if let Some(v) = v_out {
        let upstream = Tensor::<3>::from_data(TensorData::new(v.values, [h, w, 4]), &device);
        let grads = (rgba.clone() * upstream).sum().backward();
        let grad = |name: &str, g: Option<Tensor<2>>| -> Result<HostTensor> {
            host(g.with_context(|| format!("no gradient for {name}"))?)
        };
        result.insert(
            "v_means".into(),
            grad("means", gaussians.means.grad(&grads))?,
        );
        result.insert(
            "v_scales".into(),
            grad("scales", gaussians.log_scales.grad(&grads))?,
        );
        result.insert(
            "v_quats".into(),
            grad("quats", gaussians.quats.grad(&grads))?,
        );
        result.insert(
            "v_coeffs".into(),
            host(
                gaussians
                    .sh_coeffs_grad(&grads)
                    .context("no gradient for coeffs")?,
            )?,
        );
        result.insert(
            "v_opacities".into(),
            host(
                gaussians
                    .opacity_logits
                    .grad(&grads)
                    .context("no gradient for opacities")?,
            )?,
        );
    }
    result.insert("out_img".into(), host(rgba.detach())?);
    write_safetensors(&args.output, &result)?;
    println!(
        "rendered {} Gaussians at {}x{} on {} -> {}",
        data.len(),
        args.width,
        args.height,
        prisplat::device::adapter_name(&device),
        args.output.display()
    );
    Ok(())
}
