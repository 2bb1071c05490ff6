//! The tile kernels against the dense reference: images and every parameter gradient on random
//! scenes, odd image sizes, both atomic paths.

use crate::common::*;
use burn::tensor::Tensor;
use prisplat::camera::Camera;
use prisplat::gaussians::GaussianData;
use prisplat::render::kernel_tuning::{KernelTuning, Refinement};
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
    compare_gradients_with(seed, n, w, h, atomics, tile_kernel, Default::default());
}

/// [`gradients`] of `data` seen by `cam` with `options` on the kernel path (wgpu) and on the
/// f64 reference (Flex).
fn kernel_and_reference_gradients(
    data: &GaussianData,
    cam: &Camera,
    options: RenderOptions,
) -> ([Vec<f64>; 5], [Vec<f64>; 5]) {
    let kernel = gradients(
        &upload(data, &wgpu().autodiff()),
        cam,
        Rasterizer::Kernel,
        options.clone(),
    );
    let reference = gradients(
        &upload(data, &cpu64().autodiff()),
        cam,
        Rasterizer::Reference,
        options,
    );
    (kernel, reference)
}

fn compare_gradients_with(
    seed: u64,
    n: usize,
    w: u32,
    h: u32,
    atomics: AtomicMode,
    tile_kernel: TileKernel,
    kernels: KernelTuning,
) {
    let data = random_gaussians(n, 3, seed);
    let cam = camera(w, h);
    let deterministic = kernels.deterministic;
    let options = RenderOptions {
        atomics,
        tile_kernel,
        background: [0.1, 0.2, 0.3],
        kernels,
        ..RenderOptions::default()
    };
    let (kernel, reference) = kernel_and_reference_gradients(&data, &cam, options);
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
        "RAN: backward gradients on the {atomics:?} atomic path, {tile_kernel:?} tile kernel \
         (deterministic: {deterministic}), match the reference"
    );
}

/// The kernel's gradients (f32 bits) of [`gradients`]' loss for `data` seen by `cam`.
fn kernel_gradient_bits(data: &GaussianData, cam: &Camera, kernels: &KernelTuning) -> Vec<u32> {
    let options = RenderOptions {
        background: [0.1, 0.2, 0.3],
        kernels: kernels.clone(),
        ..RenderOptions::default()
    };
    let grads = gradients(
        &upload(data, &wgpu().autodiff()),
        cam,
        Rasterizer::Kernel,
        options,
    );
    grads
        .iter()
        .flat_map(|g| g.iter().map(|&v| (v as f32).to_bits()))
        .collect()
}

#[test]
fn deterministic_gradients_match_the_reference_and_repeat_bit_for_bit() {
    let deterministic = KernelTuning {
        deterministic: true,
        ..KernelTuning::default()
    };
    // Every tile kernel request (the mode runs the direct pair), both row layouts.
    for (seed, kernel) in [(21, TileKernel::Auto), (22, TileKernel::SharedMemory)] {
        compare_gradients_with(
            seed,
            300,
            123,
            82,
            AtomicMode::Auto,
            kernel,
            deterministic.clone(),
        );
    }
    compare_gradients_with(
        23,
        300,
        61,
        47,
        AtomicMode::Auto,
        TileKernel::Auto,
        KernelTuning {
            rows_per_thread: 4,
            off: vec![Refinement::TwoColumnsBackward],
            ..deterministic.clone()
        },
    );
    // A crowded scene (thousands of Gaussians over a few tiles: many threads and tiles add
    // into each Gaussian), rendered three times: the same bits every time.
    let data = random_gaussians(3000, 3, 24);
    let cam = camera(96, 64);
    let first = kernel_gradient_bits(&data, &cam, &deterministic);
    for run in 1..3 {
        let again = kernel_gradient_bits(&data, &cam, &deterministic);
        let differing = first.iter().zip(&again).filter(|(a, b)| a != b).count();
        assert_eq!(
            differing,
            0,
            "run {run}: {differing} of {} deterministic gradient values changed",
            first.len()
        );
    }
    let atomic = kernel_gradient_bits(&data, &cam, &KernelTuning::default());
    let moved = first.iter().zip(&atomic).filter(|(a, b)| a != b).count();
    eprintln!(
        "deterministic vs atomic backward: {moved} of {} gradient values differ in their bits",
        first.len()
    );
}

#[test]
fn gradients_match_reference_float_atomics() {
    if !prisplat::device::float_atomic_add_supported(&wgpu()) {
        skip_outside_ci(
            "CI runs on lavapipe, which has float atomic add: the native path must be tested",
            "this adapter has no float atomic add; only the compare-and-swap path ran",
        );
        return;
    }
    compare_gradients(10, 300, 123, 82, AtomicMode::FloatAdd, TileKernel::Direct);
    if plane_ops_available() {
        compare_gradients(
            14,
            300,
            123,
            82,
            AtomicMode::FloatAdd,
            TileKernel::DirectPlanes,
        );
    }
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
    if plane_ops_available() {
        compare_gradients(
            15,
            300,
            61,
            47,
            AtomicMode::CompareExchange,
            TileKernel::DirectPlanes,
        );
    }
}

/// Whether the adapter has a fixed plane size, so `TileKernel::DirectPlanes` can run; says so
/// on stderr when it cannot. Lavapipe (8 lanes) has one, so under `CI=true` its absence fails.
fn plane_ops_available() -> bool {
    let available = prisplat::device::fixed_plane_size(&wgpu()).is_some();
    if !available {
        skip_outside_ci(
            "CI runs on lavapipe, whose 8-lane planes the DirectPlanes kernels use",
            "this adapter has no fixed plane size; the DirectPlanes kernels did not run",
        );
    }
    available
}

/// A check this adapter cannot run: under `CI=true` (lavapipe, which can) a failure saying
/// `in_ci`, elsewhere a `SKIPPED: skipped` line straight to stderr (past the harness's
/// capture).
fn skip_outside_ci(in_ci: &str, skipped: &str) {
    assert!(std::env::var("CI").as_deref() != Ok("true"), "{in_ci}");
    use std::io::Write;
    let _ = writeln!(std::io::stderr().lock(), "SKIPPED: {skipped}");
}

/// On a CPU adapter with fixed-size planes, `TileKernel::Auto` renders with the plane kernels:
/// the same image as `DirectPlanes` named explicitly, and within float rounding of `Direct`.
#[test]
fn auto_picks_the_plane_kernels_where_the_adapter_has_them() {
    if !plane_ops_available() {
        return;
    }
    if !prisplat::device::is_cpu_adapter(&wgpu()) {
        skip_outside_ci(
            "CI runs on lavapipe, a CPU adapter",
            "not a CPU adapter; Auto's choice there is measured, not fixed",
        );
        return;
    }
    let data = random_gaussians(800, 3, 31);
    let cam = camera(57, 40);
    let image = |tile_kernel| {
        let options = RenderOptions {
            rasterizer: Rasterizer::Kernel,
            tile_kernel,
            ..RenderOptions::default()
        };
        values(prisplat::render::render(&upload(&data, &wgpu()), &cam, &options).rgba())
    };
    let auto = image(TileKernel::Auto);
    let planes = image(TileKernel::DirectPlanes);
    let direct = image(TileKernel::Direct);
    assert_eq!(auto, planes, "Auto should render with DirectPlanes here");
    let (max, _, _) = image_errors(&planes, &direct);
    assert!(max <= 1e-6, "DirectPlanes vs Direct: max {max:.2e}");
}

#[test]
fn stats_match_reference() {
    check_stats(TileKernel::Direct);
    if plane_ops_available() {
        check_stats(TileKernel::DirectPlanes);
    }
    // The deterministic mode's fixed-point weight_sq: the reference's values, the same bits on
    // every run.
    let deterministic = KernelTuning {
        deterministic: true,
        ..KernelTuning::default()
    };
    let first = check_stats_with(TileKernel::Auto, deterministic.clone());
    let again = check_stats_with(TileKernel::SharedMemory, deterministic);
    assert_eq!(first, again, "deterministic weight_sq changed between runs");
}

fn check_stats(tile_kernel: TileKernel) {
    check_stats_with(tile_kernel, KernelTuning::default());
}

/// Compares the kernel's statistics with the reference's; returns the kernel's `weight_sq`
/// bits.
fn check_stats_with(tile_kernel: TileKernel, kernels: KernelTuning) -> Vec<u32> {
    let data = random_gaussians(500, 1, 21);
    let cam = camera(40, 30);
    let opts = |rasterizer| RenderOptions {
        rasterizer,
        tile_kernel,
        accumulate_stats: true,
        kernels: kernels.clone(),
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
        "stats ({tile_kernel:?}): {count_diff} of {} pixel counts differ; weight_sq rel L2 {:.2e}",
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
    kw.iter().map(|&v| (v as f32).to_bits()).collect()
}

/// Each backward blends over its own forward's tile lists (kept in the autodiff node), so two
/// renders in flight whose backwards run in the reverse order give the same gradients as each
/// render differentiated alone (up to the order of atomic additions).
#[test]
fn two_renders_in_flight_keep_their_own_binnings() {
    use prisplat::render::render;
    let scenes = [random_gaussians(400, 3, 21), random_gaussians(250, 3, 22)];
    let cam = camera(70, 45);
    let device = wgpu().autodiff();
    let options = RenderOptions {
        rasterizer: Rasterizer::Kernel,
        ..RenderOptions::default()
    };
    let weights = loss_weights(45, 70, &device);
    let grads_alone = |data: &GaussianData| {
        let g = upload(data, &device);
        let out = render(&g, &cam, &options);
        assert!(out.intersections > 0, "the scene should touch tiles");
        let grads = (out.rgba() * weights.clone()).sum().backward();
        values(g.means.grad(&grads).expect("means grad"))
    };
    let alone: Vec<Vec<f64>> = scenes.iter().map(grads_alone).collect();
    let tracked: Vec<_> = scenes.iter().map(|d| upload(d, &device)).collect();
    let outs: Vec<_> = tracked.iter().map(|g| render(g, &cam, &options)).collect();
    let mut in_flight = vec![Vec::new(); 2];
    for i in [1, 0] {
        let grads = (outs[i].rgba() * weights.clone()).sum().backward();
        in_flight[i] = values(tracked[i].means.grad(&grads).expect("means grad"));
    }
    for i in 0..2 {
        assert!(max_abs(&alone[i]) > 0.0);
        let d = relative_l2(&in_flight[i], &alone[i]);
        eprintln!("scene {i}: in flight vs alone, means grad rel L2 {d:.2e}");
        assert!(d <= 1e-6, "scene {i}: {d:.3e}");
    }
}

/// A binning can only serve the render it was made for: another image size or another number
/// of Gaussians is refused before any kernel runs.
#[test]
fn a_binning_for_other_inputs_is_refused() {
    use prisplat::render::splat::{self, RasterConfig, SplatInputs, TileGrid};
    let cam = camera(70, 45);
    let device = wgpu();
    let inputs_of = |n: usize, seed: u64| {
        let g = upload(&random_gaussians(n, 0, seed), &device);
        let tensors = prisplat::gaussians::GaussianTensors::from_module(&g);
        SplatInputs::from_packed(splat::project_packed(
            &tensors,
            prisplat::render::project_config(&cam, 0),
        ))
    };
    let config = RasterConfig {
        width: cam.width,
        height: cam.height,
        background: [0.0; 3],
        accumulate_stats: false,
        atomics: Default::default(),
        tile_kernel: splat::TileKernel::Direct,
        kernels: Default::default(),
    };
    let grid = TileGrid {
        width: cam.width,
        height: cam.height,
        profile_stages: false,
        deterministic: false,
    };
    let binning = splat::bin(&inputs_of(100, 1), grid);
    let mask = Tensor::<2>::zeros([1, 1], &device);
    let other_count = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        splat::splat(inputs_of(120, 2), &binning, mask.clone(), config.clone())
    }));
    let message = panic_text(other_count.err().expect("other N must be refused"));
    assert!(message.contains("another number of Gaussians"), "{message}");
    let other_size = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        let mut wide = config.clone();
        wide.width += 16;
        splat::splat(inputs_of(100, 1), &binning, mask.clone(), wide)
    }));
    let message = panic_text(other_size.err().expect("other size must be refused"));
    assert!(message.contains("another image size"), "{message}");
}

fn panic_text(payload: Box<dyn std::any::Any + Send>) -> String {
    payload
        .downcast_ref::<String>()
        .cloned()
        .or_else(|| payload.downcast_ref::<&str>().map(|s| s.to_string()))
        .unwrap_or_default()
}

#[test]
fn gaussians_centred_outside_the_image_get_the_references_gradients() {
    // Large Gaussians whose centres project left of, right of, above and below the image (up
    // to twice its size away) while their footprints reach into it: at an image's border a
    // fit holds many.
    let mut data = random_gaussians(40, 3, 77);
    for i in 0..40 {
        let t = i as f32 * 0.754_877_7;
        let (side, depth) = (i % 4, 3.0 + (i % 5) as f32 * 0.4);
        let reach = 0.6 + 0.6 * t.sin().abs();
        let along = 0.5 * t.cos();
        let (x, y) = match side {
            0 => (-reach, along),
            1 => (reach, along),
            2 => (along, -reach),
            _ => (along, reach),
        };
        data.means[3 * i..3 * i + 3].copy_from_slice(&[x * depth, y * depth, depth]);
        data.log_scales[3 * i..3 * i + 3].copy_from_slice(&[-0.7, -1.0, -0.9]);
    }
    let cam = camera(64, 48);
    // The projection's frustum clamp (1.3× the half-extent, `FRUSTUM_MARGIN`) acts on some.
    let limit_x = cam.cx / cam.fx + 0.3 * 0.5 * cam.width as f32 / cam.fx;
    let clamped = (0..40)
        .filter(|&i| (data.means[3 * i] / data.means[3 * i + 2]).abs() > limit_x)
        .count();
    assert!(clamped >= 5, "{clamped} Gaussians beyond the clamp");
    let options = RenderOptions {
        background: [0.1, 0.2, 0.3],
        ..RenderOptions::default()
    };
    let (kernel, reference) = kernel_and_reference_gradients(&data, &cam, options);
    for (name, (k, r)) in PARAM_NAMES.iter().zip(kernel.iter().zip(&reference)) {
        let rel = relative_l2(k, r);
        eprintln!(
            "outside the image, {name}: relative L2 {rel:.2e} (|ref|∞ {:.2e})",
            max_abs(r)
        );
        assert!(
            max_abs(r) > 0.0,
            "{name}: the Gaussians must reach the image"
        );
        // 2e-3 as for the random scenes (docs/rasterizer.md): two of the 40, at the left
        // edge, read 7e-4 each (f32 sums over the few border pixels they reach), the rest
        // 1e-5; a wrong clamp or a dropped channel reads 1e-1 and more.
        assert!(rel <= 2e-3, "{name}: relative L2 error {rel:.3e}");
    }
}
