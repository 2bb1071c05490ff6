//! The user's own masks of what a fit must ignore (people, a tripod, the sky).
//!
//! Two sources, the conventions of nerfstudio and of RGBA captures:
//! - `masks/` beside `images/`: one grayscale (or RGB) PNG per photo, named like the photo with
//!   `.png` (`images/0005.jpg` → `masks/0005.png`; `masks/0005.jpg.png` and, for photos in
//!   sub-folders, `masks/sub/0005.png` are found too). **0 = ignore**, 255 = fit.
//! - The alpha channel of an RGBA photo: alpha 0 = ignore.
//!
//! A mask must have its photo's size. It is undistorted and resized like the photo; a pixel at
//! training resolution is fitted only where every photo pixel under it is ([`FULL_COVERAGE`]),
//! so no ignored pixel leaks into the loss through the resampling.
//!
//! The distractor benchmark's ground-truth masks mean the opposite (255 = distractor) and live
//! in their own folder ([`super::benchmark::GROUND_TRUTH_MASKS`]), read only for scoring.

use super::distortion::undistort_rgb;
use super::{SceneError, SceneView};
use crate::camera::Camera;
use std::path::{Path, PathBuf};

/// Folder of the user's masks, beside `images/` (nerfstudio's name).
pub const USER_MASKS: &str = "masks";

/// A resampled pixel is fitted only when its mask value is at least this (1 = all photo
/// pixels under it fitted; the margin absorbs the filter's rounding).
const FULL_COVERAGE: f32 = 0.999;

/// A mask value above this (of 255) marks a photo pixel as fitted.
const FIT_THRESHOLD: u8 = 127;

/// The mask files that may belong to `view`, in the order they are tried.
fn candidates(folder: &Path, view: &SceneView) -> Vec<PathBuf> {
    let masks = folder.join(USER_MASKS);
    // The name as written in the model, without a leading `images/`.
    let relative = view.name.strip_prefix("images/").unwrap_or(&view.name);
    let without_ext = relative.rsplit_once('.').map_or(relative, |(stem, _)| stem);
    let mut files = vec![
        masks.join(format!("{without_ext}.png")),
        masks.join(format!("{relative}.png")),
        masks.join(format!("{}.png", view.stem())),
    ];
    files.dedup();
    files
}

/// The fitted-pixel mask of `view` from the user's `masks/` folder in `folder` or from its
/// photo's alpha channel, at `camera`'s resolution: `[H*W]` row-major in {0, 1} (1 = fit).
/// `None` when the view has neither (every pixel fitted). A mask file wins over alpha.
pub fn load(
    folder: &Path,
    view: &SceneView,
    camera: &Camera,
) -> Result<Option<Vec<f32>>, SceneError> {
    let full = match candidates(folder, view).into_iter().find(|p| p.is_file()) {
        Some(file) => Some((read_mask_file(&file, view)?, file)),
        None => read_alpha(&view.image_path)?.map(|m| (m, view.image_path.clone())),
    };
    let Some((mask, file)) = full else {
        return Ok(None);
    };
    let (w, h) = (view.camera.width as usize, view.camera.height as usize);
    let fitted = mask.iter().filter(|&&v| v > 0.5).count();
    if fitted == 0 {
        return Err(SceneError::invalid(
            &file,
            format!("mask of {}", view.name),
            "ignores every pixel (0 = ignore, 255 = fit): nothing of this view would be fitted",
        ));
    }
    let c = &view.camera;
    // Undistort with the photo's lens (three equal channels through the photo's own path).
    let rgb: Vec<f32> = mask.iter().flat_map(|&v| [v, v, v]).collect();
    let undistorted = undistort_rgb(&rgb, w, h, [c.fx, c.fy, c.cx, c.cy], &view.distortion);
    let single: Vec<f32> = undistorted.chunks_exact(3).map(|p| p[0]).collect();
    let (tw, th) = (camera.width, camera.height);
    let resized = if (tw as usize, th as usize) == (w, h) {
        single
    } else {
        let buffer =
            image::ImageBuffer::<image::Luma<f32>, Vec<f32>>::from_raw(w as u32, h as u32, single)
                .expect("buffer matches its size");
        image::imageops::resize(&buffer, tw, th, image::imageops::FilterType::Triangle).into_raw()
    };
    Ok(Some(
        resized
            .into_iter()
            .map(|v| if v >= FULL_COVERAGE { 1.0 } else { 0.0 })
            .collect(),
    ))
}

/// Decodes a mask PNG of `view`'s photo: `[H*W]` in {0, 1} at the photo's size (its first
/// channel; 0 = ignore).
fn read_mask_file(file: &Path, view: &SceneView) -> Result<Vec<f32>, SceneError> {
    let bytes = std::fs::read(file).map_err(|e| SceneError::io(file, e))?;
    let image = image::load_from_memory(&bytes).map_err(|e| {
        SceneError::invalid(
            file,
            format!("mask of {}", view.name),
            format!("cannot decode: {e}"),
        )
    })?;
    let gray = image.to_luma8();
    let (w, h) = gray.dimensions();
    if (w, h) != (view.camera.width, view.camera.height) {
        return Err(SceneError::invalid(
            file,
            format!("mask of {}", view.name),
            format!(
                "is {w}x{h} pixels but its photo {} is {}x{}",
                view.image_path.display(),
                view.camera.width,
                view.camera.height
            ),
        ));
    }
    Ok(gray
        .into_raw()
        .into_iter()
        .map(|v| f32::from(u8::from(v > FIT_THRESHOLD)))
        .collect())
}

/// The alpha channel of an RGBA (or gray + alpha) photo as a fitted-pixel mask, `None` for a
/// photo without alpha or whose alpha is opaque everywhere.
fn read_alpha(photo: &Path) -> Result<Option<Vec<f32>>, SceneError> {
    use image::ImageDecoder;
    let undecodable = |e: image::ImageError| {
        SceneError::invalid(photo, "image data", format!("cannot decode: {e}"))
    };
    // The header says whether there is alpha: JPEG photos are not decoded twice.
    let decoder = image::ImageReader::open(photo)
        .map_err(|e| SceneError::io(photo, e))?
        .with_guessed_format()
        .map_err(|e| SceneError::io(photo, e))?
        .into_decoder()
        .map_err(undecodable)?;
    if !decoder.color_type().has_alpha() {
        return Ok(None);
    }
    let image = image::DynamicImage::from_decoder(decoder).map_err(undecodable)?;
    let alpha: Vec<u8> = image.to_rgba8().pixels().map(|p| p.0[3]).collect();
    if alpha.iter().all(|&a| a > FIT_THRESHOLD) {
        return Ok(None);
    }
    Ok(Some(
        alpha
            .into_iter()
            .map(|a| f32::from(u8::from(a > FIT_THRESHOLD)))
            .collect(),
    ))
}
