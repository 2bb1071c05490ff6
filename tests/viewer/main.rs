//! The run folder's `viewer.html` in a real browser (headless Chromium, WebGL2 on SwiftShader):
//! its own PLY loader reads the run's `scene.ply` (an independent reader of the file layout),
//! and a dataset camera seen in the viewer matches the project's own render of it.

#![allow(deprecated)] // TensorData::into_vec, as in the library

#[path = "../common/mod.rs"]
mod common;
use common::{fit_options, temp_dir};
use prisplat::camera::Camera;
use prisplat::fit::{FitOutcome, fit};
use prisplat::train::TrainConfig;
use std::path::{Path, PathBuf};
use std::process::Command;

/// Required agreement between the viewer's screenshot and the rasterizer's render of the same
/// camera: issue 41 asks ≥ 25 dB on the built-in scene; the float target gives 73.6 dB (8-bit
/// rounding only; measured 2026-12-24, SwiftShader), so 40 dB still catches any drift in the
/// projection, the sort or the blending.
const MIN_VIEWER_PSNR_DB: f64 = 40.0;

/// The Chromium binary: `PRISPLAT_CHROMIUM`, or `chromium` / `chromium-browser` on the PATH.
/// Absent: a failure under `CI=true` (`.ci/run` installs Debian's `chromium`), else a skip.
fn chromium() -> Option<PathBuf> {
    let named = std::env::var_os("PRISPLAT_CHROMIUM").map(PathBuf::from);
    let found = named.or_else(|| {
        ["chromium", "chromium-browser"].iter().find_map(|name| {
            let out = Command::new("which").arg(name).output().ok()?;
            out.status
                .success()
                .then(|| PathBuf::from(String::from_utf8_lossy(&out.stdout).trim()))
        })
    });
    if found.is_none() {
        common::missing_data(Path::new("chromium (Debian package `chromium`)"));
    }
    found
}

/// Room around the page's canvas: headless Chromium lays a window smaller than about 500 px
/// out wrongly (a 160×120 window showed only the canvas's top rows), so the window is larger
/// than the canvas and the screenshot is cropped to it.
const WINDOW_MARGIN: u32 = 400;

/// Runs headless Chromium on `url` with a window `WINDOW_MARGIN` larger than `width × height`
/// and `extra` arguments; returns its stdout.
fn run_chromium(
    chromium: &Path,
    url: &str,
    (width, height): (u32, u32),
    extra: &[String],
) -> String {
    let (width, height) = (width + WINDOW_MARGIN, height + WINDOW_MARGIN);
    let profile = temp_dir("chromium_profile");
    let output = Command::new(chromium)
        .args([
            "--headless=new",
            "--no-sandbox",
            "--no-first-run",
            "--disable-dev-shm-usage",
            "--use-angle=swiftshader",
            "--enable-unsafe-swiftshader",
            "--ignore-gpu-blocklist",
            "--hide-scrollbars",
            "--force-device-scale-factor=1",
            "--virtual-time-budget=60000",
            &format!("--user-data-dir={}", profile.display()),
            &format!("--window-size={width},{height}"),
        ])
        .args(extra)
        .arg(url)
        .output()
        .expect("chromium runs");
    std::fs::remove_dir_all(&profile).ok();
    assert!(
        output.status.success(),
        "chromium failed: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    String::from_utf8_lossy(&output.stdout).into_owned()
}

/// The JSON inside the page's `<script id="ID" …>` element.
fn script_text<'a>(page: &'a str, id: &str) -> &'a str {
    let start = page
        .find(&format!("<script id=\"{id}\""))
        .expect("script element");
    let body = &page[start..];
    let open = body.find('>').unwrap() + 1;
    let close = body.find("</script>").unwrap();
    &body[open..close]
}

/// A camera of the page's camera list.
fn camera_of(entry: &serde_json::Value) -> Camera {
    let f = |key: &str| entry[key].as_f64().unwrap() as f32;
    let rows: Vec<f32> = entry["rotation"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap() as f32)
        .collect();
    let t: Vec<f32> = entry["translation"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap() as f32)
        .collect();
    Camera {
        width: entry["width"].as_u64().unwrap() as u32,
        height: entry["height"].as_u64().unwrap() as u32,
        fx: f("fx"),
        fy: f("fy"),
        cx: f("cx"),
        cy: f("cy"),
        rotation: glam::Mat3::from_cols_array(&rows.try_into().unwrap()).transpose(),
        translation: glam::Vec3::from_slice(&t),
    }
}

/// The value of `data-KEY="…"` on the dumped page's `<body>`.
fn body_data<'a>(dom: &'a str, key: &str) -> Option<&'a str> {
    let body = &dom[dom.find("<body")?..];
    let tag = &body[..body.find('>')?];
    let at = tag.find(&format!("data-{key}=\""))? + key.len() + 7;
    Some(&tag[at..at + tag[at..].find('"')?])
}

#[test]
fn the_viewer_reads_the_runs_ply_and_renders_a_test_camera_like_the_fit() {
    let Some(chromium) = chromium() else {
        return;
    };
    let device = prisplat::device::wgpu_device();
    let out = temp_dir("viewer_run");
    let mut config =
        TrainConfig::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/tiny.toml"))
            .unwrap();
    config.schedule.eval_every = 0;
    let FitOutcome::Finished(metrics) = fit(&fit_options(None, &out, config), &device).unwrap()
    else {
        panic!("the fit did not finish")
    };
    assert!(out.join("report.html").is_file());
    let report = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(report.contains("viewer.html") && report.contains("<table>"));
    let page = std::fs::read_to_string(out.join("viewer.html")).unwrap();
    let cameras: serde_json::Value =
        serde_json::from_str(&script_text(&page, "scene-cameras").replace("<\\/", "</")).unwrap();
    let cameras = cameras["cameras"].as_array().unwrap();
    let test = cameras
        .iter()
        .find(|c| c["split"] == "test")
        .expect("a test camera in the page");
    let camera = camera_of(test);
    let name = test["name"].as_str().unwrap();
    let url = format!(
        "file://{}#camera={name}&ui=0&frusta=0",
        out.join("viewer.html").display()
    );

    // The viewer's own PLY reader: the count and SH degree the page found.
    let dom = run_chromium(
        &chromium,
        &url,
        (camera.width, camera.height),
        &["--dump-dom".into()],
    );
    assert_eq!(body_data(&dom, "error"), None, "the page failed");
    let scene = prisplat::ply::read_ply(&out.join("scene.ply")).unwrap();
    assert_eq!(
        body_data(&dom, "gaussians"),
        Some(scene.len().to_string().as_str())
    );
    assert_eq!(scene.len(), metrics.num_gaussians);
    assert_eq!(
        body_data(&dom, "degree"),
        Some(scene.sh_degree.to_string().as_str())
    );
    let drawn: usize = body_data(&dom, "drawn").unwrap().parse().unwrap();
    assert!(drawn > scene.len() / 10, "only {drawn} splats drawn");

    // The picture: the viewer's screenshot against the rasterizer's render of that camera.
    let shot = out.join("viewer_screenshot.png");
    run_chromium(
        &chromium,
        &url,
        (camera.width, camera.height),
        &[format!("--screenshot={}", shot.display())],
    );
    let screenshot = image::open(&shot).unwrap().to_rgb8();
    assert!(screenshot.width() >= camera.width && screenshot.height() >= camera.height);
    let gaussians = prisplat::gaussians::Gaussians::from_data(&scene, &device);
    let options = prisplat::render::RenderOptions::default();
    let render: Vec<f32> = prisplat::render::render(&gaussians, &camera, &options)
        .rgb
        .into_data()
        .convert::<f32>()
        .into_vec()
        .unwrap();
    let (w, h) = (camera.width as usize, camera.height as usize);
    let mut squared = 0.0f64;
    for y in 0..h {
        for x in 0..w {
            let p = screenshot.get_pixel(x as u32, y as u32).0;
            for c in 0..3 {
                let ours = (render[(y * w + x) * 3 + c].clamp(0.0, 1.0) * 255.0).round() / 255.0;
                let d = p[c] as f64 / 255.0 - ours as f64;
                squared += d * d;
            }
        }
    }
    let psnr = -10.0 * (squared / (w * h * 3) as f64).log10();
    println!("viewer vs rasterizer on {name}: {psnr:.2} dB ({drawn} splats drawn)");
    assert!(
        psnr >= MIN_VIEWER_PSNR_DB,
        "the viewer's {name} is {psnr:.2} dB from the rasterizer's (screenshot {})",
        shot.display()
    );
    std::fs::remove_dir_all(&out).ok();
}
