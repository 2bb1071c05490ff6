//! Scene loading: the real COLMAP and transforms.json data in ../shared/data (skipped with a
//! message when absent), the On-the-go / RobustNeRF layouts on small folders built here, and
//! bad input of every kind the issue lists.

#[path = "../common/mod.rs"]
mod common;
use common::shared;
use glam::{Mat3, Vec3};
use prisplat::camera::Camera;
use prisplat::scene::colmap::write_text_model;
use prisplat::scene::images::{Resolution, load_view};
use prisplat::scene::{PointCloud, Scene, SceneError, Split, SplitRule, load_scene};
use std::path::{Path, PathBuf};

fn temp_dir(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("prisplat_scene_{tag}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn cam(i: usize, w: u32, h: u32) -> Camera {
    let angle = i as f32 * 0.4;
    prisplat::synthetic::look_at(
        Vec3::new(3.0 * angle.cos(), -0.5, 3.0 * angle.sin()),
        Vec3::ZERO,
        w,
        h,
        0.9 * w as f32,
    )
}

/// A COLMAP text layout with `names` (8×6 PNGs) in `dir`.
fn build_layout(dir: &Path, names: &[&str]) -> Vec<(String, Camera)> {
    let views: Vec<(String, Camera)> = names
        .iter()
        .enumerate()
        .map(|(i, n)| (n.to_string(), cam(i, 8, 6)))
        .collect();
    std::fs::create_dir_all(dir.join("images")).unwrap();
    for (name, _) in &views {
        image::RgbImage::from_pixel(8, 6, image::Rgb([200, 100, 50]))
            .save(dir.join("images").join(name))
            .unwrap();
    }
    let points = PointCloud {
        positions: vec![[0.0, 0.0, 0.0], [0.1, 0.2, 0.3]],
        colors: vec![[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
    };
    write_text_model(&dir.join("sparse/0"), &views, &points).unwrap();
    views
}

fn split_of(scene: &Scene) -> (Vec<String>, Vec<String>) {
    let names = |s: Split| {
        scene
            .views
            .iter()
            .filter(|v| v.split == s)
            .map(|v| v.name.clone())
            .collect()
    };
    (names(Split::Train), names(Split::Test))
}

#[test]
fn sacre_coeur_binary_and_text_models_agree() {
    let Some(root) = shared("sacre_coeur") else {
        return;
    };
    use prisplat::scene::colmap::{ModelFiles, load};
    let mut bin = load(
        &ModelFiles {
            dir: root.join("sparse/0"),
            binary: true,
        },
        &root.join("images"),
        &root,
    )
    .unwrap();
    let mut txt = load(
        &ModelFiles {
            dir: root.join("sparse_txt/0"),
            binary: false,
        },
        &root.join("images"),
        &root,
    )
    .unwrap();
    bin.views.sort_by(|a, b| a.name.cmp(&b.name));
    txt.views.sort_by(|a, b| a.name.cmp(&b.name));
    assert_eq!(bin.views.len(), 10);
    assert_eq!(txt.views.len(), 10);
    let (pb, pt) = (bin.points.as_ref().unwrap(), txt.points.as_ref().unwrap());
    assert_eq!(pb.positions.len(), 1517);
    assert_eq!(pt.positions.len(), 1517);
    for (b, t) in bin.views.iter().zip(&txt.views) {
        assert_eq!(b.name, t.name);
        let (cb, ct) = (&b.camera, &t.camera);
        assert_eq!((cb.width, cb.height), (ct.width, ct.height));
        for (x, y) in [
            (cb.fx, ct.fx),
            (cb.fy, ct.fy),
            (cb.cx, ct.cx),
            (cb.cy, ct.cy),
            (b.distortion.k1, t.distortion.k1),
        ] {
            assert!(
                (x - y).abs() <= 1e-4 * x.abs().max(1.0),
                "{} intrinsics {x} vs {y}",
                b.name
            );
        }
        assert!(
            (cb.rotation - ct.rotation).abs_diff_eq(Mat3::ZERO, 1e-5),
            "{} rotation",
            b.name
        );
        assert!(
            cb.translation.abs_diff_eq(ct.translation, 1e-4),
            "{} translation",
            b.name
        );
        assert!(b.distortion.k1 != 0.0, "SIMPLE_RADIAL k must be kept");
    }
    let sorted = |p: &[[f32; 3]]| {
        let mut v = p.to_vec();
        v.sort_by(|a, b| a.partial_cmp(b).unwrap());
        v
    };
    for (a, b) in sorted(&pb.positions).iter().zip(&sorted(&pt.positions)) {
        assert!(a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-4));
    }
    // The scene-level loader finds sparse/0 and gives every image a camera of its own size.
    let scene = load_scene(&root, &SplitRule::AllTrain).unwrap();
    assert_eq!(scene.views.len(), 10);
    let view = &scene.views[0];
    let loaded = load_view(view, Resolution::MaxSide(256), None).unwrap();
    assert_eq!(loaded.camera.width.max(loaded.camera.height), 256);
}

#[test]
fn fox_loads_with_the_seventeen_view_test_split() {
    let Some(root) = shared("fox") else { return };
    let list = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/splits/fox_test.txt");
    let rule = SplitRule::test_names_from(list.to_str().unwrap()).unwrap();
    let scene = load_scene(&root, &rule).unwrap();
    let (train, test) = split_of(&scene);
    assert_eq!((train.len(), test.len()), (50, 17));
    assert!(
        test.contains(&"images/0005.jpg".to_string())
            && test.contains(&"images/0113.jpg".to_string())
    );
    assert!(scene.points.is_none());
    // Frame 0001's camera centre is the translation column of its OpenGL camera-to-world, and
    // its camera z axis (forward, OpenCV) is minus the OpenGL z column.
    let first = scene
        .views
        .iter()
        .find(|v| v.name == "images/0001.jpg")
        .unwrap();
    assert!(
        first
            .camera
            .center()
            .abs_diff_eq(Vec3::new(3.168_359_4, -5.479_49, -0.979_166), 1e-4)
    );
    assert!(
        first
            .camera
            .forward()
            .abs_diff_eq(-Vec3::new(0.442_09, -0.894_069, -0.072_092), 1e-4)
    );
    assert!(
        (first.distortion.k1 - 0.057_842_1).abs() < 1e-7
            && (first.distortion.p2 - 0.000_155_75).abs() < 1e-9
    );
    // Quarter resolution, undistorted, cached: the second load comes from the cache and is equal.
    let cache = temp_dir("fox_cache");
    let a = load_view(first, Resolution::Downscale(4.0), Some(&cache)).unwrap();
    assert_eq!((a.camera.width, a.camera.height), (270, 480));
    assert!((a.camera.fx - 1375.52 / 4.0).abs() < 1e-3);
    assert_eq!(std::fs::read_dir(&cache).unwrap().count(), 1);
    let b = load_view(first, Resolution::Downscale(4.0), Some(&cache)).unwrap();
    assert_eq!(a.rgb, b.rgb);
    let uncached = load_view(first, Resolution::Downscale(4.0), None).unwrap();
    assert_eq!(a.rgb, uncached.rgb);
    std::fs::remove_dir_all(cache).ok();
}

#[test]
fn on_the_go_split_json_picks_clutter_and_extra() {
    let dir = temp_dir("otg");
    build_layout(&dir, &["a.png", "b.png", "c.png", "d.png", "e.png"]);
    std::fs::write(
        dir.join("split.json"),
        r#"{"clutter": [0, 1, 3], "extra": [4]}"#,
    )
    .unwrap();
    let scene = load_scene(&dir, &SplitRule::Auto).unwrap();
    assert_eq!(
        split_of(&scene),
        (
            vec!["a.png".into(), "b.png".into(), "d.png".into()],
            vec!["e.png".into()]
        )
    );
    assert_eq!(scene.points.as_ref().unwrap().positions.len(), 2);
    std::fs::write(
        dir.join("split.json"),
        r#"{"clutter": [0, 9], "extra": [4]}"#,
    )
    .unwrap();
    let err = load_scene(&dir, &SplitRule::Auto).unwrap_err().to_string();
    assert!(
        err.contains("split.json") && err.contains("clutter"),
        "{err}"
    );
    std::fs::remove_dir_all(dir).ok();
}

#[test]
fn train_and_test_lists_are_read() {
    let dir = temp_dir("lists");
    build_layout(&dir, &["x1.png", "x2.png", "x3.png", "x4.png"]);
    std::fs::write(dir.join("train_list.txt"), "x1.png\nx3.png\n").unwrap();
    std::fs::write(dir.join("test_list.txt"), "x4.png\n").unwrap();
    let scene = load_scene(&dir, &SplitRule::Auto).unwrap();
    assert_eq!(
        split_of(&scene),
        (
            vec!["x1.png".into(), "x3.png".into()],
            vec!["x4.png".into()]
        )
    );
    std::fs::remove_dir_all(dir).ok();
}

#[test]
fn robustnerf_names_decide_the_split() {
    let dir = temp_dir("rnerf");
    build_layout(
        &dir,
        &[
            "clean_001.png",
            "clutter_001.png",
            "clutter_002.png",
            "extra_001.png",
        ],
    );
    let scene = load_scene(&dir, &SplitRule::Auto).unwrap();
    assert_eq!(
        split_of(&scene),
        (
            vec!["clutter_001.png".into(), "clutter_002.png".into()],
            vec!["extra_001.png".into()]
        )
    );
    // Without layout hints every 8th view is held out; explicit names must exist.
    let dir2 = temp_dir("plain");
    build_layout(&dir2, &["p0.png", "p1.png", "p2.png"]);
    let scene = load_scene(&dir2, &SplitRule::Auto).unwrap();
    assert_eq!(split_of(&scene).1, vec!["p0.png".to_string()]);
    let err = load_scene(&dir2, &SplitRule::TestNames(vec!["nope".into()]))
        .unwrap_err()
        .to_string();
    assert!(err.contains("nope"), "{err}");
    std::fs::remove_dir_all(dir).ok();
    std::fs::remove_dir_all(dir2).ok();
}

#[test]
fn colmap_text_and_transforms_writers_round_trip() {
    let dir = temp_dir("roundtrip");
    let views = build_layout(&dir, &["r0.png", "r1.png", "r2.png"]);
    let scene = load_scene(&dir, &SplitRule::AllTrain).unwrap();
    for (v, (_, c)) in scene.views.iter().zip(&views) {
        assert!(v.camera.center().abs_diff_eq(c.center(), 1e-4));
        assert!(v.camera.forward().abs_diff_eq(c.forward(), 1e-5));
    }
    let nerf = temp_dir("roundtrip_nerf");
    std::fs::create_dir_all(nerf.join("images")).unwrap();
    let named: Vec<(String, Camera)> = views
        .iter()
        .map(|(n, c)| (format!("images/{n}"), c.clone()))
        .collect();
    for (n, _) in &named {
        std::fs::copy(dir.join(n), nerf.join(n)).unwrap();
    }
    prisplat::scene::nerf::write(&nerf.join("transforms.json"), &named).unwrap();
    let scene = load_scene(&nerf, &SplitRule::AllTrain).unwrap();
    for (v, (_, c)) in scene.views.iter().zip(&views) {
        assert!(v.camera.center().abs_diff_eq(c.center(), 1e-4));
        assert!((v.camera.rotation - c.rotation).abs_diff_eq(Mat3::ZERO, 1e-5));
    }
    std::fs::remove_dir_all(dir).ok();
    std::fs::remove_dir_all(nerf).ok();
}

fn expect_error(dir: &Path, needles: &[&str]) -> SceneError {
    let err = match load_scene(dir, &SplitRule::AllTrain) {
        Ok(scene) => match scene
            .views
            .iter()
            .map(|v| load_view(v, Resolution::Full, None))
            .find_map(Result::err)
        {
            Some(e) => e,
            None => panic!("{} loaded without error", dir.display()),
        },
        Err(e) => e,
    };
    let text = err.to_string();
    for n in needles {
        assert!(text.contains(n), "error `{text}` should mention `{n}`");
    }
    err
}

#[test]
fn bad_input_gets_errors_naming_file_and_entry() {
    // Missing image.
    let dir = temp_dir("bad_missing");
    build_layout(&dir, &["m0.png", "m1.png"]);
    std::fs::remove_file(dir.join("images/m1.png")).unwrap();
    expect_error(&dir, &["m1.png", "not found"]);

    // Unreadable (corrupt) image.
    let dir = temp_dir("bad_corrupt");
    build_layout(&dir, &["c0.png"]);
    std::fs::write(dir.join("images/c0.png"), b"not a png").unwrap();
    expect_error(&dir, &["c0.png", "decode"]);

    // Image size disagreeing with its camera.
    let dir = temp_dir("bad_size");
    build_layout(&dir, &["s0.png"]);
    image::RgbImage::new(9, 6)
        .save(dir.join("images/s0.png"))
        .unwrap();
    expect_error(&dir, &["s0.png", "9x6", "8x6"]);

    // Camera id that does not exist.
    let dir = temp_dir("bad_camid");
    build_layout(&dir, &["k0.png"]);
    let images = std::fs::read_to_string(dir.join("sparse/0/images.txt")).unwrap();
    std::fs::write(
        dir.join("sparse/0/images.txt"),
        images.replace(" 1 k0.png", " 7 k0.png"),
    )
    .unwrap();
    expect_error(&dir, &["images.txt", "k0.png", "camera id 7"]);

    // Finite but invalid poses in transforms.json (valid JSON, so the loader's checks are
    // what is tested, not the parser): a non-orthonormal rotation, NaN written as a number too
    // large for f32 (parses to infinity), a zero focal length.
    let dir = temp_dir("bad_nan");
    std::fs::create_dir_all(dir.join("images")).unwrap();
    image::RgbImage::new(8, 6)
        .save(dir.join("images/n0.png"))
        .unwrap();
    for (focal, matrix, needle) in [
        ("5", "[[2,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]", "rotation"),
        (
            "5",
            "[[1,0,0,0],[0,1,0,1e39],[0,0,1,0],[0,0,0,1]]",
            "n0.png",
        ),
        ("0", "[[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]", "fx"),
    ] {
        std::fs::write(
            dir.join("transforms.json"),
            format!(
                r#"{{"fl_x": {focal}, "w": 8, "h": 6, "frames": [{{"file_path": "images/n0.png",
                "transform_matrix": {matrix}}}]}}"#
            ),
        )
        .unwrap();
        expect_error(&dir, &["transforms.json", needle]);
    }
    std::fs::write(
        dir.join("transforms.json"),
        r#"{"fl_x": 5, "w": 8, "h": 6, "frames": [{"file_path": "images/n0.png",
        "transform_matrix": [[1,0,0,0],[0,1,0],[0,0,1,0],[0,0,0,1]]}]}"#,
    )
    .unwrap();
    expect_error(&dir, &["transforms.json", "frames[0].transform_matrix"]);
    // Two frames of one image name: refused, naming the image.
    std::fs::write(
        dir.join("transforms.json"),
        r#"{"fl_x": 5, "w": 8, "h": 6, "frames": [
        {"file_path": "images/n0.png", "transform_matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]},
        {"file_path": "images/n0.png", "transform_matrix": [[1,0,0,1],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}]}"#,
    )
    .unwrap();
    expect_error(&dir, &["n0.png", "two views"]);

    // Truncated binary model.
    if let Some(root) = shared("sacre_coeur") {
        let dir = temp_dir("bad_trunc");
        std::fs::create_dir_all(dir.join("sparse/0")).unwrap();
        for f in ["cameras.bin", "images.bin", "points3D.bin"] {
            std::fs::copy(root.join("sparse/0").join(f), dir.join("sparse/0").join(f)).unwrap();
        }
        let bytes = std::fs::read(dir.join("sparse/0/images.bin")).unwrap();
        std::fs::write(dir.join("sparse/0/images.bin"), &bytes[..bytes.len() / 2]).unwrap();
        expect_error(&dir, &["images.bin"]);
        std::fs::remove_dir_all(dir).ok();
    }

    // Duplicate ids would silently replace the first record: rejected, naming the id.
    let dir = temp_dir("bad_dup");
    build_layout(&dir, &["d0.png", "d1.png"]);
    let cameras = std::fs::read_to_string(dir.join("sparse/0/cameras.txt")).unwrap();
    let first = cameras
        .lines()
        .find(|l| l.starts_with("1 "))
        .unwrap()
        .to_string();
    std::fs::write(
        dir.join("sparse/0/cameras.txt"),
        format!("{cameras}\n{first}\n"),
    )
    .unwrap();
    expect_error(&dir, &["cameras.txt", "duplicate camera id 1"]);
    build_layout(&dir, &["d0.png", "d1.png"]);
    let images = std::fs::read_to_string(dir.join("sparse/0/images.txt")).unwrap();
    let second = images
        .lines()
        .find(|l| l.starts_with("2 "))
        .unwrap()
        .to_string();
    std::fs::write(
        dir.join("sparse/0/images.txt"),
        images.replace(&second, &format!("1{}", &second[1..])),
    )
    .unwrap();
    expect_error(&dir, &["images.txt", "duplicate image id 1"]);
    // Binary cameras: two PINHOLE records with id 3.
    let mut bytes = 2u64.to_le_bytes().to_vec();
    for _ in 0..2 {
        bytes.extend(3i32.to_le_bytes());
        bytes.extend(1i32.to_le_bytes());
        bytes.extend(8u64.to_le_bytes());
        bytes.extend(6u64.to_le_bytes());
        for p in [5.0f64, 5.0, 4.0, 3.0] {
            bytes.extend(p.to_le_bytes());
        }
    }
    std::fs::write(dir.join("cameras.bin"), bytes).unwrap();
    let err = prisplat::scene::colmap::read_cameras_bin(&dir.join("cameras.bin"))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("cameras.bin") && err.contains("duplicate camera id 3"),
        "{err}"
    );

    // Unsupported camera model and a folder with no scene.
    let dir = temp_dir("bad_model");
    build_layout(&dir, &["f0.png"]);
    std::fs::write(
        dir.join("sparse/0/cameras.txt"),
        "1 OPENCV_FISHEYE 8 6 5 5 4 3 0 0 0 0\n",
    )
    .unwrap();
    expect_error(&dir, &["cameras.txt", "camera 1", "OPENCV_FISHEYE"]);
    let empty = temp_dir("bad_empty");
    expect_error(&empty, &["no scene found"]);
    for tag in [
        "bad_missing",
        "bad_corrupt",
        "bad_size",
        "bad_camid",
        "bad_nan",
        "bad_dup",
        "bad_model",
        "bad_empty",
    ] {
        std::fs::remove_dir_all(temp_dir(tag)).ok();
    }
}

#[test]
fn a_missing_data_file_fails_under_ci_and_skips_visibly_elsewhere() {
    const CHILD: &str = "PRISPLAT_MISSING_DATA_CHILD";
    if std::env::var_os(CHILD).is_some() {
        // In the child: the data file does not exist.
        assert!(shared("no_such_folder_for_this_test").is_none());
        return;
    }
    let name = "a_missing_data_file_fails_under_ci_and_skips_visibly_elsewhere";
    let run = |ci: &str| {
        std::process::Command::new(std::env::current_exe().unwrap())
            .args([name, "--exact", "--test-threads=1"])
            .env(CHILD, "1")
            .env("CI", ci)
            .output()
            .unwrap()
    };
    let under_ci = run("true");
    assert!(
        !under_ci.status.success(),
        "under CI=true a missing data file must fail the test"
    );
    assert!(String::from_utf8_lossy(&under_ci.stdout).contains("required"));
    let outside = run("false");
    assert!(outside.status.success(), "outside CI it skips");
    assert!(
        String::from_utf8_lossy(&outside.stderr).contains("SKIPPED"),
        "the skip is visible: {}",
        String::from_utf8_lossy(&outside.stderr)
    );
}

#[test]
fn starting_the_device_without_a_runtime_dir_prints_no_mesa_error() {
    const CHILD: &str = "PRISPLAT_RUNTIME_DIR_CHILD";
    if std::env::var_os(CHILD).is_some() {
        // SAFETY: the child runs this one test; no other test thread reads the environment.
        unsafe { prisplat::device::use_private_runtime_dir_if_unset() };
        let device = prisplat::device::wgpu_device();
        let t = burn::tensor::Tensor::<1>::from_floats([1.0, 2.0], &device);
        assert_eq!(t.sum().into_scalar::<f32>(), 3.0);
        assert!(std::env::var_os("XDG_RUNTIME_DIR").is_some());
        return;
    }
    let out = std::process::Command::new(std::env::current_exe().unwrap())
        .args([
            "starting_the_device_without_a_runtime_dir_prints_no_mesa_error",
            "--exact",
            "--nocapture",
        ])
        .env(CHILD, "1")
        .env_remove("XDG_RUNTIME_DIR")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(!stderr.contains("XDG_RUNTIME_DIR is invalid"), "{stderr}");
}

#[test]
fn user_masks_come_from_masks_or_alpha_and_bad_ones_name_the_file() {
    use prisplat::scene::images::scale_camera;
    use prisplat::scene::user_masks;
    let dir = temp_dir("user_masks");
    build_layout(&dir, &["a.jpg", "b.png", "c.png"]);
    // a: a masks/ file ignoring the left half (0 = ignore).
    let mut left = image::GrayImage::from_pixel(8, 6, image::Luma([255]));
    for y in 0..6 {
        for x in 0..4 {
            left.put_pixel(x, y, image::Luma([0]));
        }
    }
    std::fs::create_dir_all(dir.join("masks")).unwrap();
    left.save(dir.join("masks/a.png")).unwrap();
    // b: an RGBA photo, its alpha 0 on the top row.
    let mut rgba = image::RgbaImage::from_pixel(8, 6, image::Rgba([200, 100, 50, 255]));
    for x in 0..8 {
        rgba.put_pixel(x, 0, image::Rgba([200, 100, 50, 0]));
    }
    rgba.save(dir.join("images/b.png")).unwrap();
    let scene = load_scene(&dir, &SplitRule::EveryNth(100)).unwrap();
    let view = |name: &str| scene.views.iter().find(|v| v.name == name).unwrap();
    let full = |name: &str| view(name).camera.clone();

    let a = user_masks::load(&dir, view("a.jpg"), &full("a.jpg"))
        .unwrap()
        .unwrap();
    assert_eq!(a.iter().filter(|&&v| v == 0.0).count(), 24, "{a:?}");
    assert!((0..6).all(|y| a[y * 8] == 0.0 && a[y * 8 + 7] == 1.0));
    let b = user_masks::load(&dir, view("b.png"), &full("b.png"))
        .unwrap()
        .unwrap();
    assert!(b[..8].iter().all(|&v| v == 0.0) && b[8..].iter().all(|&v| v == 1.0));
    assert!(
        user_masks::load(&dir, view("c.png"), &full("c.png"))
            .unwrap()
            .is_none()
    );
    // At half resolution a pixel is fitted only where every photo pixel under it is.
    let half = scale_camera(&full("a.jpg"), 4, 3);
    let a_half = user_masks::load(&dir, view("a.jpg"), &half)
        .unwrap()
        .unwrap();
    assert!((0..3).all(|y| a_half[y * 4] == 0.0 && a_half[y * 4 + 1] == 0.0));
    assert!((0..3).all(|y| a_half[y * 4 + 3] == 1.0));

    // A wrong-size mask, an undecodable one and one that ignores everything name the file.
    image::GrayImage::from_pixel(7, 6, image::Luma([255]))
        .save(dir.join("masks/c.png"))
        .unwrap();
    let e = user_masks::load(&dir, view("c.png"), &full("c.png"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("masks/c.png") && e.contains("7x6"), "{e}");
    std::fs::write(dir.join("masks/c.png"), b"not a png").unwrap();
    let e = user_masks::load(&dir, view("c.png"), &full("c.png"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("masks/c.png") && e.contains("decode"), "{e}");
    image::GrayImage::from_pixel(8, 6, image::Luma([0]))
        .save(dir.join("masks/c.png"))
        .unwrap();
    let e = user_masks::load(&dir, view("c.png"), &full("c.png"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("masks/c.png") && e.contains("every pixel"),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).ok();
}
