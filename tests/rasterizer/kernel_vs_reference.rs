//! The tile kernels against the dense reference: images and every parameter gradient on random
//! scenes, odd image sizes, both atomic paths.

use crate::common::*;
use prisplat::camera::Camera;
use prisplat::render::{AtomicMode, Rasterizer, RenderOptions, TileKernel};
use prisplat::synthetic::random_gaussians;

/// Error summary of an image comparison: (max, 99.9th percentile, mean) of |a − b|.
fn image_errors(a: &[f64], b: &[f64]) -> (f64, f64, f64) {
    let mut d: Vec<f64> = a.iter().zip(b).map(|(x, y)| (x - y).abs()).collect();
    let mean = d.iter().sum::<f64>() / d.len().max(1) as f64;
    d.sort_by(f64::total_cmp);
    let p999 = d[((d.len() as f64 * 0.999) as usize).min(d.len() - 1)];
    (*d.last().unwrap(), p999, mean)
}

fn camera(width: u32, height: u32) -> Camera {
    front_camera(width, height)
}

#[test]
fn images_match_on_random_scenes_and_odd_sizes() {
    let cases = [
        (0u64, 60usize, 1u32, 1u32, [0.0f32; 3]),
        (1, 400, 17, 33, [0.2, 0.5, 0.9]),
        (2, 2000, 123, 82, [0.0; 3]),
        (3, 3000, 64, 48, [1.0, 1.0, 1.0]),
    ];
    for (seed, n, w, h, bg) in cases {
        let data = random_gaussians(n, 3, seed);
        let cam = camera(w, h);
        let kernel =
            values(render_with(&upload(&data, &wgpu()), &cam, Rasterizer::Kernel, bg).rgba());
        let reference =
            values(render_with(&upload(&data, &cpu64()), &cam, Rasterizer::Reference, bg).rgba());
        let (max, p999, mean) = image_errors(&kernel, &reference);
        eprintln!("seed {seed} N={n} {w}x{h}: max {max:.2e} p99.9 {p999:.2e} mean {mean:.2e}");
        assert!(all_finite(&kernel));
        assert!(
            p999 <= 1e-5 && mean <= 1e-6 && max <= 1e-4,
            "seed {seed}: max {max} p99.9 {p999} mean {mean}"
        );
    }
}

fn relative_l2(a: &[f64], b: &[f64]) -> f64 {
    let num: f64 = a
        .iter()
        .zip(b)
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f64>()
        .sqrt();
    let den: f64 = b.iter().map(|y| y * y).sum::<f64>().sqrt();
    num / den.max(1e-12)
}

fn compare_gradients(
    seed: u64,
    n: usize,
    w: u32,
    h: u32,
    atomics: AtomicMode,
    tile_kernel: TileKernel,
) {
    let data = random_gaussians(n, 3, seed);
    let cam = camera(w, h);
    let options = RenderOptions {
        atomics,
        tile_kernel,
        background: [0.1, 0.2, 0.3],
        ..RenderOptions::default()
    };
    let kernel = gradients(
        &upload(&data, &wgpu().autodiff()),
        &cam,
        Rasterizer::Kernel,
        options.clone(),
    );
    let reference = gradients(
        &upload(&data, &cpu64().autodiff()),
        &cam,
        Rasterizer::Reference,
        options,
    );
    for (name, (k, r)) in PARAM_NAMES.iter().zip(kernel.iter().zip(&reference)) {
        let rel = relative_l2(k, r);
        eprintln!(
            "seed {seed} N={n} {w}x{h} {atomics:?} {name}: relative L2 error {rel:.2e} (|ref|∞ {:.2e})",
            max_abs(r)
        );
        assert!(all_finite(k), "{name}: non-finite kernel gradient");
        assert!(
            max_abs(r) > 0.0,
            "{name}: reference gradient is all zero (test scene too weak)"
        );
        assert!(
            rel <= 1e-4,
            "seed {seed} {name}: relative L2 error {rel:.3e}"
        );
    }
    // Straight to stderr (past the harness's capture): CI's log says which paths ran.
    use std::io::Write;
    let _ = writeln!(
        std::io::stderr().lock(),
        "RAN: backward gradients on the {atomics:?} atomic path, {tile_kernel:?} tile kernel, match the reference"
    );
}

#[test]
fn gradients_match_reference_float_atomics() {
    if !prisplat::device::float_atomic_add_supported(&wgpu()) {
        use std::io::Write;
        let _ = writeln!(
            std::io::stderr().lock(),
            "SKIPPED: this adapter has no float atomic add; only the compare-and-swap path ran"
        );
        return;
    }
    compare_gradients(10, 300, 123, 82, AtomicMode::FloatAdd, TileKernel::Direct);
    compare_gradients(
        11,
        2000,
        33,
        17,
        AtomicMode::FloatAdd,
        TileKernel::SharedMemory,
    );
}

#[test]
fn gradients_match_reference_compare_and_swap() {
    compare_gradients(
        12,
        300,
        61,
        47,
        AtomicMode::CompareExchange,
        TileKernel::SharedMemory,
    );
    compare_gradients(
        13,
        50,
        1,
        1,
        AtomicMode::CompareExchange,
        TileKernel::Direct,
    );
}

#[test]
fn stats_match_reference() {
    let data = random_gaussians(500, 1, 21);
    let cam = camera(40, 30);
    let opts = |rasterizer| RenderOptions {
        rasterizer,
        accumulate_stats: true,
        ..RenderOptions::default()
    };
    let k = prisplat::render::render(&upload(&data, &wgpu()), &cam, &opts(Rasterizer::Kernel));
    let r = prisplat::render::render(&upload(&data, &cpu64()), &cam, &opts(Rasterizer::Reference));
    let (kc, rc) = (values(k.pixel_counts), values(r.pixel_counts));
    let (kw, rw) = (values(k.weight_sq), values(r.weight_sq));
    let (kr, rr) = (values(k.radii), values(r.radii));
    let count_diff = kc
        .iter()
        .zip(&rc)
        .filter(|(a, b)| (*a - *b).abs() > 0.5)
        .count();
    eprintln!(
        "stats: {count_diff} of {} pixel counts differ; weight_sq rel L2 {:.2e}",
        kc.len(),
        relative_l2(&kw, &rw)
    );
    assert!(count_diff <= 5, "{count_diff} pixel counts differ");
    assert!(relative_l2(&kw, &rw) < 1e-3);
    assert!(
        rc.iter().sum::<f64>() > 100.0,
        "scene covers too few pixels"
    );
    // Radii agree up to float rounding at the ceil.
    let radius_diff = kr
        .iter()
        .zip(&rr)
        .filter(|(a, b)| (*a - *b).abs() > 1.0)
        .count();
    assert!(
        radius_diff <= 2,
        "{radius_diff} radii differ by more than a pixel"
    );
}

/// The backward normally reuses its forward's binning; when other renders have pushed that
/// binning out it recomputes it. Both must give the same gradients (up to the order of atomic
/// additions).
#[test]
fn gradients_are_the_same_with_a_reused_or_a_recomputed_binning() {
    use prisplat::render::render;
    use prisplat::render::splat::{KEPT_BINNINGS, binnings_reused};
    let data = random_gaussians(400, 3, 21);
    let cam = camera(70, 45);
    let device = wgpu().autodiff();
    let options = RenderOptions {
        rasterizer: Rasterizer::Kernel,
        ..RenderOptions::default()
    };
    let weights = loss_weights(45, 70, &device);
    let grads_of = |evict: bool| {
        let g = upload(&data, &device);
        let out = render(&g, &cam, &options);
        if evict {
            // Untracked renders of other scenes in between: each leaves its own binning and
            // together they push this render's out.
            for seed in 0..KEPT_BINNINGS as u64 {
                let other = upload(&random_gaussians(50, 3, 100 + seed), &wgpu());
                let _ = values(render(&other, &cam, &options).rgb);
            }
        }
        let before = binnings_reused();
        let grads = (out.rgba() * weights.clone()).sum().backward();
        let means = values(g.means.grad(&grads).expect("means grad"));
        let opacity = values(g.opacity_logits.grad(&grads).expect("opacity grad"));
        let reused = binnings_reused() > before;
        (means, opacity, reused)
    };
    let (means_kept, opacity_kept, reused_kept) = grads_of(false);
    // Other tests render concurrently, so only the reuse is asserted: the recompute is
    // certain (this thread's renders alone fill the store).
    let (means_new, opacity_new, _) = grads_of(true);
    assert!(
        reused_kept,
        "the backward right after its forward should reuse the binning"
    );
    assert!(max_abs(&means_kept) > 0.0);
    let (dm, dop) = (
        relative_l2(&means_new, &means_kept),
        relative_l2(&opacity_new, &opacity_kept),
    );
    eprintln!("reused vs recomputed binning: means {dm:.2e}, opacity {dop:.2e}");
    assert!(
        dm <= 1e-6 && dop <= 1e-6,
        "means {dm:.3e} opacity {dop:.3e}"
    );
}
