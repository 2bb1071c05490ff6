//! Loading a view's photo: decode, check its size against the camera, undistort, downscale,
//! and cache the result so later runs skip the work.
//!
//! The cache holds 8-bit PNGs (the photos are 8-bit already) keyed by the source file's path,
//! size and modification time, the target size and the lens parameters, so editing a photo or
//! the model invalidates its entry.

use super::distortion::undistort_rgb;
use super::{SceneError, SceneView, Split};
use crate::camera::Camera;
use std::path::{Path, PathBuf};

/// Resolution at which views are fitted.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Resolution {
    /// The photos' own size.
    Full,
    /// Divide both sides by this factor (≥ 1; `--downscale 4`).
    Downscale(f32),
    /// Scale so the longer side is at most this many pixels (never upscales).
    MaxSide(u32),
}

impl Resolution {
    /// Target `(width, height)` for a photo of `width × height`.
    pub fn target_size(&self, width: u32, height: u32) -> (u32, u32) {
        let factor = match *self {
            Resolution::Full => 1.0,
            Resolution::Downscale(f) => f.max(1.0),
            Resolution::MaxSide(side) => (width.max(height) as f32 / side.max(1) as f32).max(1.0),
        };
        let scale = |v: u32| ((v as f32 / factor).round() as u32).max(1);
        (scale(width), scale(height))
    }
}

/// A view ready for fitting: camera at the loaded resolution and its pinhole RGB image.
#[derive(Clone, Debug)]
pub struct LoadedView {
    /// View name (as in the scene).
    pub name: String,
    /// Pinhole camera matching `rgb`.
    pub camera: Camera,
    /// `[H][W][3]` RGB in [0,1], row-major.
    pub rgb: Vec<f32>,
    /// Train or test.
    pub split: Split,
    /// The cache file holding exactly `rgb` (8-bit PNG), when the cache is on and was
    /// written: what `data.image_storage = "disk"` reads back per step.
    pub cached: Option<std::path::PathBuf>,
}

/// `camera` with its image resized to `width × height` (intrinsics scaled per axis).
pub fn scale_camera(camera: &Camera, width: u32, height: u32) -> Camera {
    let sx = width as f32 / camera.width as f32;
    let sy = height as f32 / camera.height as f32;
    Camera {
        width,
        height,
        fx: camera.fx * sx,
        fy: camera.fy * sy,
        cx: camera.cx * sx,
        cy: camera.cy * sy,
        ..camera.clone()
    }
}

/// Decodes an image file to interleaved RGB f32 in [0,1]; returns `(rgb, width, height)`.
pub fn read_rgb(path: &Path) -> Result<(Vec<f32>, u32, u32), SceneError> {
    let bytes = std::fs::read(path).map_err(|e| SceneError::io(path, e))?;
    let image = image::load_from_memory(&bytes)
        .map_err(|e| SceneError::invalid(path, "image data", format!("cannot decode: {e}")))?;
    let rgb = image.to_rgb8();
    let (w, h) = rgb.dimensions();
    Ok((
        rgb.into_raw()
            .into_iter()
            .map(|v| v as f32 / 255.0)
            .collect(),
        w,
        h,
    ))
}

fn cache_path(view: &SceneView, width: u32, height: u32, cache_dir: &Path) -> Option<PathBuf> {
    let meta = std::fs::metadata(&view.image_path).ok()?;
    let modified = meta
        .modified()
        .ok()?
        .duration_since(std::time::UNIX_EPOCH)
        .ok()?;
    let c = &view.camera;
    let d = &view.distortion;
    let key = format!(
        "{}|{}|{}.{}|{width}x{height}|{}x{}|{:?}|{:?}",
        view.image_path.display(),
        meta.len(),
        modified.as_secs(),
        modified.subsec_nanos(),
        c.width,
        c.height,
        [c.fx, c.fy, c.cx, c.cy].map(f32::to_bits),
        [d.k1, d.k2, d.p1, d.p2].map(f32::to_bits),
    );
    let stem: String = view
        .stem()
        .chars()
        .filter(|c| c.is_ascii_alphanumeric() || *c == '_' || *c == '-')
        .collect();
    Some(cache_dir.join(format!(
        "{stem}_{:016x}.png",
        crate::hash::fnv1a(key.as_bytes())
    )))
}

/// Loads `view` at `resolution`: decodes the photo, checks it matches the camera's size,
/// undistorts it at full resolution, resizes it (triangle filter, area-weighted when shrinking)
/// and, with `cache_dir`, reads or writes the cached result.
pub fn load_view(
    view: &SceneView,
    resolution: Resolution,
    cache_dir: Option<&Path>,
) -> Result<LoadedView, SceneError> {
    let (width, height) = resolution.target_size(view.camera.width, view.camera.height);
    let camera = scale_camera(&view.camera, width, height);
    let cached = cache_dir.and_then(|dir| cache_path(view, width, height, dir));
    if let Some(path) = &cached
        && let Ok((rgb, w, h)) = read_rgb(path)
        && (w, h) == (width, height)
    {
        return Ok(LoadedView {
            name: view.name.clone(),
            camera,
            rgb,
            split: view.split,
            cached,
        });
    }
    let (rgb, w, h) = read_rgb(&view.image_path)?;
    if (w, h) != (view.camera.width, view.camera.height) {
        return Err(SceneError::invalid(
            &view.image_path,
            format!("image {}", view.name),
            format!(
                "is {w}x{h} pixels but its camera says {}x{}",
                view.camera.width, view.camera.height
            ),
        ));
    }
    let c = &view.camera;
    let rgb = undistort_rgb(
        &rgb,
        w as usize,
        h as usize,
        [c.fx, c.fy, c.cx, c.cy],
        &view.distortion,
    );
    let rgb = if (width, height) == (w, h) {
        rgb
    } else {
        let buffer = image::Rgb32FImage::from_raw(w, h, rgb).expect("buffer matches its size");
        image::imageops::resize(
            &buffer,
            width,
            height,
            image::imageops::FilterType::Triangle,
        )
        .into_raw()
    };
    if let Some(path) = &cached {
        let bytes: Vec<u8> = rgb
            .iter()
            .map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
            .collect();
        let png = image::RgbImage::from_raw(width, height, bytes).expect("buffer matches its size");
        let mut encoded = Vec::new();
        // A failed cache write only costs the next run a reload; never fail the load for it.
        let written = png
            .write_to(
                &mut std::io::Cursor::new(&mut encoded),
                image::ImageFormat::Png,
            )
            .is_ok()
            && crate::image_io::write_atomic(path, &encoded).is_ok();
        // Return exactly what a cached load would return, so runs do not depend on the cache.
        let rgb = encoded_rgb(&rgb);
        return Ok(LoadedView {
            name: view.name.clone(),
            camera,
            rgb,
            split: view.split,
            cached: written.then(|| path.clone()),
        });
    }
    Ok(LoadedView {
        name: view.name.clone(),
        camera,
        rgb: encoded_rgb(&rgb),
        split: view.split,
        cached: None,
    })
}

/// Quantises to 8 bits and back (the precision of photos, of the cache and of metric PNGs).
fn encoded_rgb(rgb: &[f32]) -> Vec<f32> {
    rgb.iter()
        .map(|v| (v.clamp(0.0, 1.0) * 255.0).round() / 255.0)
        .collect()
}
