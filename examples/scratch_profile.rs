use burn::tensor::Tensor;
use prisplat::gaussians::Gaussians;
use prisplat::render::{RenderOptions, project::project, render};
use std::time::Instant;
fn main() {
    let device = prisplat::device::wgpu_device();
    let n: usize = std::env::args()
        .nth(1)
        .map(|s| s.parse().unwrap())
        .unwrap_or(1000);
    let data = prisplat::synthetic::random_gaussians(n, 3, 0);
    let cam = prisplat::synthetic::look_at(glam::Vec3::ZERO, glam::Vec3::Z, 648, 420, 500.0);
    let g = Gaussians::from_data(&data, &device);
    let ga = Gaussians::from_data(&data, &device.clone().autodiff());
    for rep in 0..4 {
        let t = Instant::now();
        let p = project(&g, &cam, 3);
        let keep = (
            p.means2d.clone(),
            p.conics.clone(),
            p.colors.clone(),
            p.opacities.clone(),
        );
        device.sync().unwrap();
        let t_proj = t.elapsed().as_secs_f64();
        drop(keep);
        let t = Instant::now();
        let out = render(&g, &cam, &RenderOptions::default());
        device.sync().unwrap();
        let t_render = t.elapsed().as_secs_f64();
        drop(out);
        let t = Instant::now();
        let out = render(&ga, &cam, &RenderOptions::default());
        let loss = out.rgba().sum();
        device.sync().unwrap();
        let t_fwd_ad = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let grads = loss.backward();
        let gm: Tensor<2> = ga.means.grad(&grads).unwrap();
        device.sync().unwrap();
        let t_bwd = t.elapsed().as_secs_f64();
        drop(gm);
        println!(
            "rep {rep}: project {t_proj:.3}  render {t_render:.3}  fwd(ad) {t_fwd_ad:.3}  bwd {t_bwd:.3}  isect {}",
            prisplat::render::splat::LAST_INTERSECTIONS.load(std::sync::atomic::Ordering::Relaxed)
        );
    }
}
